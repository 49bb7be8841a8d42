from __future__ import annotations

import numba
import numpy as np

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

    g = _jit.jit(f)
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
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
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
