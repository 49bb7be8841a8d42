"""The measuring library: rendered runs of the pen touching a square's corners, still windows,
the uncertainty rule, frame sources."""

from __future__ import annotations

import sys
import types

import cv2
import numpy as np
import pytest

from lightpen.errors import InputError
from lightpen.features import distance
from lightpen.measuring import (
    GenICamCamera,
    ImageFiles,
    LiveCamera,
    SourceFrame,
    StillAverager,
    StillConfig,
    VideoFile,
    average_measurements,
    measure_images,
    measure_observations,
    measure_points,
    to_grey,
)
from lightpen.measuring.still import SCATTER_LEVEL
from lightpen.measuring.tip import TipMeasurement
from lightpen.observations import Frame
from lightpen.pose import Pose
from lightpen.simulate.touches import square_corners

from .measure_scenes import CORNERS, PAIRS, rendered_run, touch_run, true_distance


@pytest.fixture(scope="module")
def rendered():
    """One rendered run: 4 corners x 5 still frames, 2 transit frames between corners."""
    camera, target, session, images = rendered_run(seed=3)
    frames = [SourceFrame(n, im) for n, im in images]
    outcomes = list(measure_images(frames, camera, target))
    return camera, target, session, outcomes


def _corner_frames(session, i):
    return [n for n, k in zip(session.names, session.touched) if k == i]


def test_rendered_square_comes_back_within_its_uncertainty(rendered):
    camera, target, session, outcomes = rendered
    assert all(o.ok for o in outcomes), [o.reason for o in outcomes if not o.ok]
    result = measure_points(outcomes, StillConfig(window=None))
    assert len(result.points) == 4
    for i, p in enumerate(result.points):
        # The window splits at the motion: each point holds exactly its corner's frames.
        assert p.frames == tuple(_corner_frames(session, i))
        assert p.closed_by == ("end" if i == 3 else "motion")
        # The absolute corner (true tip known, no calibration error): within 4.5 reported stds
        # per axis (a 2e-5 chance per axis for an honest normal error).
        assert np.all(np.abs(p.point - CORNERS[i]) < 4.5 * p.std), (p.point - CORNERS[i], p.std)
    moving = {n for n, k in zip(session.names, session.touched) if k < 0}
    assert set(result.skipped) == moving
    assert all(r.startswith("moving") for r in result.skipped.values())
    P = result.points
    for a, b in PAIRS:
        d = distance(P[a].point, P[b].point, P[a].cov, P[b].cov)
        err = d.distance - true_distance(a, b)
        # Reported: 0.003 mm along x (image plane), 0.02-0.07 mm for sides and diagonals with
        # depth (per-frame depth std 0.1-0.4 mm at 1700 mm, 5 frames). Both checks: the error
        # within 4 reported stds, and the std itself under 0.1 mm, so no inflated uncertainty
        # can pass: every distance is right within 0.4 mm, most within a few hundredths.
        assert abs(err) < 4 * d.std, (a, b, err, d.std)
        assert d.std < 0.1


def test_window_of_n_frames_and_hold(rendered):
    _, _, session, outcomes = rendered
    result = measure_points(outcomes, StillConfig(window=3))
    assert len(result.points) == 4
    for i, p in enumerate(result.points):
        frames = _corner_frames(session, i)
        assert p.frames == tuple(frames[:3]) and p.closed_by == "window"
        for name in frames[3:]:  # the pen still rests on the corner: held, not a new point
            assert result.skipped[name].startswith("held")
    # Without hold a long still period gives one point per window (the fifth frame is left over).
    result = measure_points(outcomes, StillConfig(window=2, min_frames=2, hold=False))
    assert [p.frames for p in result.points[:2]] == [
        tuple(_corner_frames(session, 0)[:2]),
        tuple(_corner_frames(session, 0)[2:4]),
    ]
    assert len(result.points) == 8
    assert result.skipped[_corner_frames(session, 0)[4]].startswith("moving: still for 1 frame")


def test_max_std_closes_early(rendered):
    _, _, session, outcomes = rendered
    loose = measure_points(outcomes, StillConfig(window=None, max_std_mm=5.0))
    assert [p.n_frames for p in loose.points] == [3, 3, 3, 3]  # min_frames: 3
    assert all(p.closed_by == "max-std" for p in loose.points)
    tight = measure_points(outcomes, StillConfig(window=None, max_std_mm=1e-4))
    assert [p.n_frames for p in tight.points] == [5, 5, 5, 5]  # never reached: closed by motion


def test_observations_path_is_honest_over_many_runs():
    # 30 runs of the same square from noisy LED points (0.05 px, sigma fitted per frame): the
    # distance errors over their reported stds. The propagated covariance (the observed scatter
    # only where the frames fail their test at 0.001) gives E[z^2] about 0.9 (the larger of
    # propagated and observed per direction, always, gave 0.73 with 5 frames: conservative). A
    # std under-reported by 1.5x would give about 1.6-2; 180 z values (6 per run, correlated)
    # know the mean to about +-0.15.
    z = []
    for seed in range(30):
        camera, target, session = touch_run(seed, noise=0.05)
        result = measure_points(measure_observations(session.frames, camera, target))
        assert len(result.points) == 4
        P = result.points
        for a, b in PAIRS:
            d = distance(P[a].point, P[b].point, P[a].cov, P[b].cov)
            z.append((d.distance - true_distance(a, b)) / d.std)
    z = np.array(z)
    assert 0.45 < np.mean(z**2) < 1.2, np.mean(z**2)
    assert np.max(np.abs(z)) < 4.5


def test_outlier_frame_is_dropped_not_a_new_point():
    camera, target, session = touch_run(5, still=7, noise=0.05)
    frames = list(session.frames)
    k = _corner_frames(session, 1)[3]
    j = session.names.index(k)
    frames[j] = Frame(k, frames[j].points + [4.0, 0.0])  # every LED 4 px off: a wrong frame
    result = measure_points(measure_observations(frames, camera, target), StillConfig(window=None))
    assert len(result.points) == 4
    assert k not in result.points[1].frames and result.points[1].n_frames == 6
    assert result.skipped[k].startswith("outlier")
    # Without confirmation the same frame splits the corner into two points.
    split = measure_points(
        measure_observations(frames, camera, target), StillConfig(window=None, confirm=False)
    )
    assert len(split.points) == 5


def test_rejected_frames_are_listed():
    camera, target, session = touch_run(2, noise=0.05)
    frames = list(session.frames)
    pts = frames[1].points.copy()
    pts[:5] = np.nan
    frames[1] = Frame(frames[1].name, pts)
    result = measure_points(measure_observations(frames, camera, target))
    assert result.rejected == {frames[1].name: "only 3 LEDs seen, at least 4 needed"}
    assert result.points[0].n_frames == 4 and frames[1].name not in result.points[0].frames


# -- the averaging rule on hand-made measurements ---------------------------------------------


def _m(x, cov, sigma=0.05, n=8, R=None):
    R = np.eye(3) if R is None else R
    return TipMeasurement(np.asarray(x, float), np.asarray(cov, float), sigma, n, Pose(R, x), sigma)


def test_average_of_equal_covariances():
    rng = np.random.default_rng(0)
    C = np.diag([0.01, 0.02, 0.3]) ** 2
    xs = rng.multivariate_normal([1.0, 2.0, 1500.0], C, size=12)
    p = average_measurements(range(12), [_m(x, C) for x in xs])
    np.testing.assert_allclose(p.point, xs.mean(axis=0), rtol=0, atol=1e-9)
    np.testing.assert_allclose(p.cov_propagated, C / 12, rtol=1e-9)
    np.testing.assert_allclose(p.cov_empirical, np.cov(xs.T) / 12, rtol=1e-9)
    assert p.scatter_ratio == pytest.approx(
        np.sqrt(np.linalg.eigvals(np.linalg.solve(p.cov_propagated, p.cov_empirical)).real.max())
    )
    # Frames that scatter as their covariances say: the propagated covariance stands, even
    # where the noisy scatter of 12 frames happens to exceed it in some direction.
    assert p.scatter_p_value > SCATTER_LEVEL and p.scatter_ratio > 1.0
    np.testing.assert_allclose(p.cov, p.cov_propagated, rtol=1e-12)


def test_honest_points_keep_the_propagated_covariance():
    # 400 honest points of 5 frames: the propagated covariance is reported for all but about
    # one in a thousand (the scatter test's level); its coverage of the truth is 95 %. Taking
    # the larger of it and the 5 frames' noisy scatter, direction by direction, covered 97-98 %
    # (binomial se over 1200 coordinates: 0.6 %).
    rng = np.random.default_rng(3)
    C = np.diag([0.01, 0.02, 0.3]) ** 2
    truth = np.array([1.0, 2.0, 1500.0])
    hits, kept = [], []
    for _ in range(400):
        xs = rng.multivariate_normal(truth, C, size=5)
        p = average_measurements(range(5), [_m(x, C, n=25) for x in xs])
        z = (p.point - truth) / p.std
        hits.append(np.abs(z) <= 1.96)
        kept.append(np.allclose(p.cov, p.cov_propagated, rtol=1e-12))
    assert np.mean(kept) > 0.99
    assert abs(np.mean(hits) - 0.95) < 0.015  # 1200 coordinates: se 0.6 % (the old rule: 97.2 %)


def test_scatter_beyond_the_model_inflates_the_std():
    # Frames scattered 3x more than their covariances say (e.g. a probe error turning with the
    # pen): the reported std follows the scatter, not the optimistic propagation.
    rng = np.random.default_rng(1)
    C = np.diag([0.01, 0.01, 0.1]) ** 2
    xs = rng.multivariate_normal([0.0, 0.0, 1500.0], 9 * C, size=40)
    p = average_measurements(range(40), [_m(x, C) for x in xs])
    ratio = p.std / np.sqrt(np.diag(p.cov_propagated))
    assert np.all(ratio > 2.3) and np.all(ratio < 3.7)  # 3 +- 4 sampling stds of 40 frames
    assert 2.5 < p.scatter_ratio < 4.0
    # Scatter smaller than the model: the propagated covariance stands.
    xs = rng.multivariate_normal([0.0, 0.0, 1500.0], C / 9, size=40)
    q = average_measurements(range(40), [_m(x, C) for x in xs])
    np.testing.assert_allclose(q.cov, q.cov_propagated, rtol=1e-9, atol=1e-18)


def test_pooled_sigma_weights_and_single_frame():
    C = np.diag([0.01, 0.02, 0.3]) ** 2
    a = _m([0, 0, 0], C, sigma=0.05)
    b = _m([0, 0, 0.3], 4 * C, sigma=0.10)  # same geometry, twice the noise
    p = average_measurements(["a", "b"], [a, b])
    # Pooled over equal degrees of freedom: s^2 = (0.05^2 + 0.1^2) / 2, equal weights.
    assert p.sigma_px == pytest.approx(np.sqrt((0.05**2 + 0.1**2) / 2))
    np.testing.assert_allclose(p.point, [0, 0, 0.15], atol=1e-12)
    one = average_measurements(["a"], [a])
    np.testing.assert_allclose(one.cov, C)
    assert np.isnan(one.scatter_ratio) and np.all(np.isnan(one.cov_empirical))


def test_calibration_covariance_is_added_once():
    C = np.diag([0.01, 0.01, 0.1]) ** 2
    T = np.diag([0.02, 0.03, 0.05]) ** 2
    Rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    ms = [_m([0, 0, 0], C, R=Rz) for _ in range(10)]
    p = average_measurements(range(10), ms, tip_cov=T)
    q = average_measurements(range(10), ms)
    # Same rotation for every frame: the systematic share is R T R^T, not R T R^T / 10.
    np.testing.assert_allclose(p.cov - q.cov, Rz @ T @ Rz.T, atol=1e-15)
    with pytest.raises(InputError, match="positive semi-definite"):
        average_measurements(range(10), ms, tip_cov=-T)


def test_still_config_and_averager_refuse_bad_values():
    for kw, word in (
        ({"window": 0}, "window"),
        ({"window": 2.5}, "whole number"),
        ({"min_frames": 0}, "min_frames"),
        ({"window": 3, "min_frames": 4}, "exceed"),
        ({"max_std_mm": -1.0}, "max_std"),
        ({"motion_alpha": 1.0}, "motion_alpha"),
        ({"min_motion_mm": float("nan")}, "min_motion"),
    ):
        with pytest.raises(InputError, match=word):
            StillConfig(**kw)
    with pytest.raises(InputError, match="pixel noise is 0"):
        StillAverager().add("f", _m([0, 0, 0], np.eye(3), sigma=0.0))
    with pytest.raises(InputError, match="no frames"):
        average_measurements([], [])


def test_square_corners_geometry():
    c = square_corners([0, 0, 1000], 100, 90)
    np.testing.assert_allclose(np.linalg.norm(np.roll(c, -1, axis=0) - c, axis=1), 100)
    np.testing.assert_allclose(c[:, 1], 0, atol=1e-12)  # turned into the x-z plane


# -- frame sources ----------------------------------------------------------------------------


def test_image_files_and_problems(tmp_path):
    img = np.zeros((20, 30), np.uint8)
    cv2.imwrite(str(tmp_path / "a.png"), img)
    (tmp_path / "b.png").write_bytes(b"not an image")
    src = ImageFiles([str(tmp_path)])
    items = list(src)
    assert [i.name for i in items] == ["a", "b"]
    assert items[0].image.shape == (20, 30) and items[1].image is None
    assert "cannot decode" in items[1].reason
    with pytest.raises(InputError, match="no such file"):
        ImageFiles([str(tmp_path / "a.png"), str(tmp_path / "missing.png")])
    with pytest.raises(InputError, match="pattern matches no file"):
        ImageFiles([str(tmp_path / "*.tif")])


def test_to_grey():
    g = np.arange(12, dtype=np.uint8).reshape(3, 4)
    assert to_grey(g) is g
    np.testing.assert_array_equal(to_grey(np.dstack([g, g, g])), g)
    colour = np.dstack([g, g + 1, g + 2])
    np.testing.assert_array_equal(to_grey(colour), cv2.cvtColor(colour, cv2.COLOR_BGR2GRAY))


def _video(path, frames, fourcc="FFV1"):
    h, w = frames[0].shape
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 10.0, (w, h), False)
    if not writer.isOpened():
        pytest.skip(f"this OpenCV build cannot write {fourcc}")
    for f in frames:
        writer.write(f)
    writer.release()


def test_video_and_live_sources_read_lossless_frames(tmp_path):
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (24, 32), dtype=np.uint8) for _ in range(4)]
    path = tmp_path / "run.avi"
    _video(path, frames)
    with VideoFile(str(path)) as src:
        items = list(src)
    assert [i.name for i in items] == [f"run-{k:05d}" for k in range(4)]
    for item, f in zip(items, frames):  # FFV1 is lossless: the same pixels back
        np.testing.assert_array_equal(item.image, f)
    with VideoFile(str(path), max_frames=2) as src:
        assert len(list(src)) == 2
    # A "live" stream is anything VideoCapture opens; a file stands in for a camera here.
    with LiveCamera(str(path)) as cam:
        items = list(cam)
    assert [i.name for i in items] == [f"live-{k:06d}" for k in range(4)]
    np.testing.assert_array_equal(items[2].image, frames[2])


def test_sources_that_cannot_open(tmp_path):
    bad = tmp_path / "bad.avi"
    bad.write_bytes(b"\0" * 100)
    with pytest.raises(InputError, match="cannot open as a video"):
        VideoFile(str(bad))
    with pytest.raises(InputError, match="no such file"):
        VideoFile(str(tmp_path / "none.avi"))
    with pytest.raises(InputError, match="cannot open"):
        LiveCamera(str(tmp_path / "no-such-stream.mjpg"))


def test_genicam_needs_harvesters(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "harvesters", None)
    monkeypatch.setitem(sys.modules, "harvesters.core", None)
    with pytest.raises(InputError, match="optional package harvesters"):
        GenICamCamera(str(tmp_path / "x.cti"))


def test_genicam_source_with_a_stand_in_harvester(monkeypatch, tmp_path):
    # No GenICam camera here: a stand-in with harvesters' API (Harvester.add_file, update,
    # device_info_list, create -> acquirer with start, fetch(timeout) as a context manager,
    # stop, destroy; buffer.payload.components[0] with data, width, height).
    frames = [np.full((6, 8), k, np.uint16) for k in range(3)]
    log = []

    class Buffer:
        def __init__(self, img):
            comp = types.SimpleNamespace(
                data=img.ravel(), width=8, height=6, num_components_per_pixel=1.0
            )
            self.payload = types.SimpleNamespace(components=[comp])

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            log.append("queued")

    class Acquirer:
        def __init__(self):
            self.left = list(frames)

        def start(self):
            log.append("start")

        def fetch(self, timeout):
            if not self.left:
                raise TimeoutError("no frame")
            return Buffer(self.left.pop(0))

        def stop(self):
            log.append("stop")

        def destroy(self):
            log.append("destroy")

    class Harvester:
        device_info_list = [{"serial_number": "1"}]

        def add_file(self, path):
            log.append(("cti", path))

        def update(self):
            pass

        def create(self, index):
            return Acquirer()

        def reset(self):
            log.append("reset")

    core = types.ModuleType("harvesters.core")
    core.Harvester = Harvester
    monkeypatch.setitem(sys.modules, "harvesters", types.ModuleType("harvesters"))
    monkeypatch.setitem(sys.modules, "harvesters.core", core)
    cti = tmp_path / "producer.cti"
    cti.write_bytes(b"")
    with GenICamCamera(str(cti)) as cam:
        items = list(cam)
    assert [i.name for i in items] == ["genicam-000000", "genicam-000001", "genicam-000002"]
    for item, f in zip(items, frames):
        np.testing.assert_array_equal(item.image, f)
        assert item.image.dtype == np.uint16
    assert log.count("queued") == 3 and log[-2:] == ["destroy", "reset"]
    with pytest.raises(InputError, match="device 2 not found"):
        GenICamCamera(str(cti), device=2)
