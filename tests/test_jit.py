from __future__ import annotations

import numba
import numpy as np
import pytest

from lightpen.detect import _jit


def test_jit_compiles_without_a_cache_folder(monkeypatch):
    # Where no folder can hold numba's cache (a read-only install, no writable home), the
    # loops must still compile, afresh in each process, instead of failing at import.
    calls = []
    real = numba.njit

    def njit(*args, **kwargs):
        if args:  # numba's own use of njit while compiling
            return real(*args, **kwargs)
        calls.append(kwargs.get("cache", False))
        if kwargs.get("cache"):
            raise RuntimeError("cannot cache function 'f': no locator available")
        return real(**kwargs)

    monkeypatch.setattr(_jit.numba, "njit", njit)

    def f(x):
        return x.sum() / 0.0  # NumPy's division semantics: inf, not an exception

    g = _jit._njit(f)
    assert calls == [True, False]
    assert g(np.ones(3)) == np.inf


_ONE_FRAME = """
import importlib, numba
from lightpen.detect import DetectOptions, detect_frame
from lightpen.simulate.render import RenderOptions, render_session
from tests.render_scenes import small_session

s = small_session(seed=5)
(_, image, _), *_ = render_session(s, RenderOptions(), rng=6)
for options in (DetectOptions(), DetectOptions(centring="disc")):
    assert detect_frame(image, s.spec.target, s.spec.camera, options).ok
for name in ("spots", "hypotheses", "posefit", "centroid", "identify"):
    module = importlib.import_module(f"lightpen.detect.{name}")
    for attr, f in vars(module).items():
        if isinstance(f, numba.core.registry.CPUDispatcher) and len(f.signatures) > 1:
            print(f"{name}.{attr}: {f.signatures}")
"""


@pytest.mark.slow  # a cold compile of every loop: half a minute on an idle machine
def test_one_compiled_version_of_each_loop_serves_a_frame(tmp_path):
    # numba compiles a function once per combination of argument types; each combination costs
    # seconds on a fresh install. A frame detected and identified (both centrings, 8-bit) must
    # use one version of every compiled loop of detection: counted in a fresh process (this
    # one's other tests call them with other pixel types too) with an empty cache, as on a
    # fresh install (from a warm cache a compiled caller brings its callees' versions along
    # unseen: an int64 version of hypotheses._set_row passed unnoticed that way).
    import os
    import subprocess
    import sys

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path), LIGHTPEN_JIT="compile")
    run = subprocess.run([sys.executable, "-c", _ONE_FRAME], capture_output=True, text=True,
                         cwd=root, timeout=600, env=env)  # fmt: skip
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout == ""


def test_short_median_is_the_median():
    # It replaced a sort (to spare that sort's compilation): the middle order statistics,
    # exactly, also on the many equal values of 8-bit pixels.
    from lightpen.detect.centroid import short_median

    rng = np.random.default_rng(0)
    for n in (1, 2, 3, 8, 57, 64):
        for values in (rng.integers(0, 3, n), rng.normal(size=n)):
            assert short_median(values.astype(np.float64)) == np.median(values)


# The plain loops (a first run's, while the background compile runs) against the compiled ones.


def test_plain_scan_bands_is_the_compiled_one():
    from lightpen.detect.spots import _scan_bands, _scan_bands_numpy

    rng = np.random.default_rng(1)
    for dtype, top in ((np.uint8, 255), (np.uint16, 65535)):
        for shape in ((97, 131), (256, 64), (33, 7)):
            image = rng.integers(0, top, shape, endpoint=True).astype(dtype)
            for r, threshold, cell in ((1, top - 40, 16), (4, top // 2, 8), (3, -1, 5)):
                want = _scan_bands(image, r, threshold, 8, cell)
                got = _scan_bands_numpy(image, r, threshold, 8, cell)
                for a, b in zip(got, want):
                    np.testing.assert_array_equal(a, b)
                    assert np.asarray(a).dtype == np.asarray(b).dtype


def test_plain_boxes_are_the_compiled_ones():
    import cv2

    from lightpen.detect.spots import (
        _NO_WEIGHTS,
        _bright_boxes,
        _bright_boxes_numpy,
        _component_boxes_numpy,
        _component_boxes_weighted,
    )

    rng = np.random.default_rng(2)
    for _ in range(5):
        image = (rng.random((120, 90)) > 0.93).astype(np.uint8)
        n, labels = cv2.connectedComponents(image, connectivity=8, ltype=cv2.CV_32S)
        weights = rng.integers(0, 9, labels.shape).astype(np.int64)
        np.testing.assert_array_equal(
            _component_boxes_numpy(labels, n, _NO_WEIGHTS, False),
            _component_boxes_weighted(labels, n, _NO_WEIGHTS, False),
        )
        np.testing.assert_array_equal(
            _component_boxes_numpy(labels, n, weights, True),
            _component_boxes_weighted(labels, n, weights, True),
        )
        view = rng.integers(0, 255, (40, 90)).astype(np.uint8)
        cells = _component_boxes_weighted(labels[:5, :11], n, _NO_WEIGHTS, False)
        cells = cells[(cells[:, 2] > 0) | (np.arange(len(cells)) == 0)]
        np.testing.assert_array_equal(
            _bright_boxes_numpy(view, cells, 200, 8, 8), _bright_boxes(view, cells, 200, 8, 8)
        )


def test_plain_spot_moments_are_the_compiled_ones():
    # The same region (the spot dilated by the element, also where the spot has several runs
    # in a row) and sums: centres to 1e-9 px.
    import cv2

    from lightpen.detect.centroid import _spot_moments_numpy, grow_rows, spot_moments

    rng = np.random.default_rng(3)
    for margin in (0, 1, 2):
        size = 2 * margin + 1
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))
        lo, hi = grow_rows(kernel)
        for _ in range(10):
            patch = rng.integers(5, 40, (21, 23)).astype(np.uint8)
            spot = np.zeros(patch.shape, np.uint8)
            spot[6:15, 5:17] = rng.random((9, 12)) > 0.3
            patch[spot > 0] += 150
            _, labels = cv2.connectedComponents(spot, connectivity=8, ltype=cv2.CV_32S)
            label = int(labels[spot > 0].max())
            want = spot_moments(patch, labels, label, lo, hi, 180.0)
            got = _spot_moments_numpy(patch, labels, label, lo, hi, 180.0)
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9)


def test_plain_background_fit_is_the_compiled_one():
    from lightpen.detect.spots import _background_fit, _background_fit_numpy

    rng = np.random.default_rng(4)
    ty, tx, by, bx = 6, 5, 7, 9
    ny, nx = ty * by, tx * bx
    xs, ys = (np.arange(nx) + 0.5) / nx, (np.arange(ny) + 0.5) / ny
    cx, cy = (np.arange(tx) + 0.5) / tx, (np.arange(ty) + 0.5) / ty
    design = np.column_stack(
        [np.ones(ty * tx), np.tile(cx, ty), np.repeat(cy, tx)]
    )  # (tiles in rows of tx)
    for k in range(4):
        sample = 20 + 8 * xs[None, :] - 5 * ys[:, None] + rng.normal(0, 2, (ny, nx))
        if k == 1:
            sample[:by, :bx] += 100  # a tile far off the plane
        if k == 2:
            sample = np.rint(sample)  # many equal values
        want = _background_fit(sample, design, xs, ys, ty, tx, by, bx)
        got = _background_fit_numpy(sample, design, xs, ys, ty, tx, by, bx)
        np.testing.assert_allclose(got[0], want[0], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(got[1], want[1], rtol=1e-9, atol=1e-9)


def test_plain_short_median_is_the_compiled_one():
    from lightpen.detect.centroid import _short_median_numpy, short_median

    rng = np.random.default_rng(5)
    for n in (1, 2, 5, 64):
        values = rng.integers(0, 4, n).astype(np.float64)
        assert _short_median_numpy(values) == short_median(values)


def test_plain_loops_detect_what_the_compiled_ones_do():
    # A whole sequence (both centrings, seeded and tracking) with every kernel's plain version
    # bound in every detection module, then the compiled ones again: the same identities, the
    # same centres to 1e-9 px (the sums' order differs).
    from lightpen.detect import DetectOptions, FrameDetector
    from lightpen.simulate.render import RenderOptions, render_session
    from tests.render_scenes import small_session

    s = small_session(seed=7)
    images = [image for _, image, _ in render_session(s, RenderOptions(), rng=8)]
    images.append(images[1].astype(np.uint16) * 257)
    runs = {}
    for plain in (True, False):
        _jit.use(lambda name, plain=plain: not plain)
        try:
            out = []
            for opts in (DetectOptions(), DetectOptions(centring="disc", track=True)):
                det = FrameDetector(s.spec.target, s.spec.camera, opts)
                out += [det(image) for image in images]
        finally:
            _jit.use(lambda name: True)
        runs[plain] = out
    assert sum(d.ok for d in runs[False]) >= len(runs[False]) - 2
    for a, b in zip(runs[True], runs[False]):
        assert a.ok == b.ok and a.reason == b.reason
        np.testing.assert_array_equal(a.identification.index, b.identification.index)
        np.testing.assert_allclose(a.points, b.points, rtol=0, atol=1e-9)


def test_the_record_of_a_compile_is_keyed_by_numba_and_the_cpu(monkeypatch):
    # A cache compiled by another numba version or for another CPU is never taken as ready.
    from numba.core.registry import cpu_target

    key = _jit.ready_key()
    monkeypatch.setattr(_jit.numba, "__version__", "0.0.1")
    assert _jit.ready_key() != key
    monkeypatch.undo()
    codegen = cpu_target.target_context.codegen()
    real = codegen.magic_tuple
    monkeypatch.setattr(type(codegen), "magic_tuple", lambda self: real()[:-1] + ("+other",))
    assert _jit.ready_key() != key
    monkeypatch.undo()
    assert _jit.ready_key() == key


_FIRST_RUN = """
import json, sys, numba
from lightpen.detect import DetectOptions, detect_frame, _jit
from lightpen.simulate.render import RenderOptions, render_session
from tests.render_scenes import small_session

s = small_session(seed=5)
(_, image, _), *_ = render_session(s, RenderOptions(), rng=6)
assert detect_frame(image, s.spec.target, s.spec.camera, DetectOptions(centring="disc")).ok
compiled = sum(len(k.dispatcher.signatures) for k in _jit._KERNELS)
misses = sum(sum(k.dispatcher.stats.cache_misses.values()) for k in _jit._KERNELS)
hits = sum(sum(k.dispatcher.stats.cache_hits.values()) for k in _jit._KERNELS)
print(json.dumps({"compiled": compiled, "misses": misses, "hits": hits}))
"""


@pytest.mark.slow
def test_a_first_run_compiles_nothing_and_the_next_loads_the_background_compile(tmp_path):
    # With an empty cache (a fresh install), a run detects with the plain loops and compiles
    # nothing itself; the background compile it starts records what it compiled; the next
    # run loads the compiled loops from the cache, compiling none.
    import json
    import os
    import subprocess
    import sys
    import time

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path), LIGHTPEN_JIT="auto")

    def run():
        done = subprocess.run([sys.executable, "-c", _FIRST_RUN], capture_output=True,
                              text=True, cwd=root, timeout=600, env=env)  # fmt: skip
        assert done.returncode == 0, done.stderr[-2000:]
        return json.loads(done.stdout)

    assert run() == {"compiled": 0, "misses": 0, "hits": 0}
    start = time.monotonic()
    while time.monotonic() - start < 600:
        if list(tmp_path.rglob("lightpen-compiled-*.json")) and not list(
            tmp_path.rglob("lightpen-compiling.lock")
        ):
            break
        time.sleep(0.5)
    else:
        raise AssertionError("the background compile did not finish within 600 s")
    second = run()
    assert second["compiled"] > 0 and second["misses"] == 0 and second["hits"] > 0


def test_the_background_compile_starts_when_its_starter_has_already_exited():
    # A quick first command exits before the background compile's imports are done: the
    # compile then has init as its parent and must start at once, not wait its 300 s
    # (it waited, so the next run still found no compiled kernels).
    import os

    from lightpen.detect._warm import wait_for_parent

    assert wait_for_parent(os.getppid() + 10**6, 30.0) < 1.0  # a starter gone: no wait
    assert 0.3 <= wait_for_parent(os.getppid(), 0.4) < 2.0  # a starter still there: waits
