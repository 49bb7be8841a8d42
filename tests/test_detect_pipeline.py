"""Per-frame and sequence detection: seeding, tracking mode, lens distortion, bad arrays."""

from __future__ import annotations

import dataclasses

import numpy as np

from lightpen.detect import DetectOptions, FrameDetector, detect_frame
from lightpen.simulate import PoseSpec, simulate_session
from lightpen.simulate.render import RenderOptions, render_session

from .render_scenes import clear_of_border, small_session, small_spec

# See test_detect_spots.TOL_PX: 7.5 px spots, measured RMS centring error 0.009 px.
TOL_PX = 0.05


def _smooth_sequence(n=8):
    # A slow hand: 0.5 deg per frame in-plane, a fixed 10 deg tilt.
    poses = tuple(PoseSpec(None, float(g), 10.0) for g in np.linspace(-2.0, 2.0, n))
    spec = dataclasses.replace(small_spec(), poses=poses, angle_noise_deg=0.0)
    session = simulate_session(spec, 0)
    return session, render_session(session, RenderOptions(second_lights=1, hot_pixels=10), 1)


def test_tracking_mode_matches_full_search():
    session, frames = _smooth_sequence()
    cam, tgt = session.spec.camera, session.spec.target
    tracker = FrameDetector(tgt, cam, DetectOptions(track=True))
    for k, (_, image, pts) in enumerate(frames):
        fast = tracker(image)
        cold = detect_frame(image, tgt, cam)
        assert fast.ok and cold.ok
        assert fast.tracked == (k > 0) and fast.identification.seeded == (k > 0)
        # Tracking reuses the previous frame's threshold, so each spot's centring region may
        # differ by a pixel ring of tail pixels: centres agree to ~1e-3 px, not exactly.
        assert np.allclose(fast.points, cold.points, atol=0.01, equal_nan=True)
        found = np.isfinite(fast.points[:, 0])
        assert np.all(np.hypot(*(fast.points[found] - pts[found]).T) < TOL_PX)


def test_tracking_falls_back_after_a_jump():
    session, frames = _smooth_sequence()
    far = small_session(seed=2)
    _, jump, jump_pts = render_session(far, RenderOptions(), 3)[-1]  # another pose entirely
    cam, tgt = session.spec.camera, session.spec.target
    tracker = FrameDetector(tgt, cam, DetectOptions(track=True))
    assert tracker(frames[0][1]).ok
    r = tracker(jump)
    assert r.ok and not r.tracked
    found = np.isfinite(r.points[:, 0])
    assert np.all(np.hypot(*(r.points[found] - jump_pts[found]).T) < TOL_PX)


def test_rendered_lens_distortion_is_handled_with_the_camera():
    # Barrel distortion of 2-3 px at the frame's corners: the renderer draws through it, the
    # detector identifies on undistorted points and reports raw pixels.
    session = small_session(seed=5, dist=[-0.25, 0.1, 0.0005, -0.0005, 0.0])
    ro = RenderOptions()
    n_ok = 0
    for k, (_, image, pts) in enumerate(render_session(session, ro, 6)):
        r = detect_frame(image, session.spec.target, session.spec.camera)
        if not r.ok:
            continue
        n_ok += 1
        assert r.identification.max_px < 0.1
        found = np.isfinite(r.points[:, 0])
        assert np.all(found <= clear_of_border(session, k, ro))
        assert np.all(np.hypot(*(r.points[found] - pts[found]).T) < TOL_PX)
    assert n_ok >= 6


def test_bad_arrays_are_rejected_with_reasons():
    session = small_session()
    tgt, cam = session.spec.target, session.spec.camera
    assert "2D grey" in detect_frame(np.zeros((720, 512, 3), np.uint8), tgt, cam).reason
    assert "pixel type" in detect_frame(np.zeros((720, 512), np.float32), tgt, cam).reason
    assert "camera file" in detect_frame(np.zeros((100, 100), np.uint8), tgt, cam).reason
    r = detect_frame(np.full((720, 512), 255, np.uint8), tgt, cam)
    assert not r.ok and "saturated" in r.reason and r.spots is None


def test_tracking_follows_motion_faster_than_its_radius():
    # 1 deg per frame about the tip moves the far LEDs about 9 px per frame in these scenes;
    # with track_radius_px=4 only the constant-velocity prediction from the last two frames
    # keeps them inside (its error here: about 0.2 px). The first two frames are searched
    # whole (no velocity yet after the first), the rest tracked.
    poses = tuple(PoseSpec(None, float(g), 10.0) for g in np.linspace(-4.0, 4.0, 9))
    spec = dataclasses.replace(small_spec(), poses=poses, angle_noise_deg=0.0)
    session = simulate_session(spec, 0)
    frames = render_session(session, RenderOptions(hot_pixels=10), 1)
    det = FrameDetector(spec.target, spec.camera, DetectOptions(track=True, track_radius_px=4))
    for k, (_, image, pts) in enumerate(frames):
        r = det(image)
        assert r.ok and r.tracked == (k >= 2), (k, r.tracked)
        found = np.isfinite(r.points[:, 0])
        assert np.all(np.hypot(*(r.points[found] - pts[found]).T) < TOL_PX)
