import numpy as np
import pytest

from lightpen.pose import homography_pose, in_general_position, pnp_candidates, pnp_pose

from .conftest import noise_free


@pytest.fixture(scope="module")
def clean():
    return noise_free("paper-experiment", angle_noise=2.0)


def _check(pose, R, t, tol_mm):
    assert np.abs(pose.t - t).max() < tol_mm
    assert np.abs(pose.R - R).max() < 1e-9
    assert np.allclose(pose.R @ pose.R.T, np.eye(3), atol=1e-12)


@pytest.mark.parametrize("k", [0, 5, 10, 11, 21])
def test_both_solvers_exact_on_clean_points(clean, k):
    s = clean
    cam, tgt = s.spec.camera, s.spec.target
    f = s.frames[k]
    seen = f.seen
    xn = cam.normalize(f.points[seen])
    R, t = s.truth.rotations[k], s.truth.translations[k]
    # noise-free points: both recover the pose to round-off (1e-9 mm at 2 m)
    _check(homography_pose(tgt.leds[seen, :2], xn), R, t, 1e-8)
    _check(pnp_pose(tgt.leds[seen], xn), R, t, 1e-8)


def test_any_subset_of_four_in_general_position(clean):
    s = clean
    cam, tgt = s.spec.camera, s.spec.target
    k = 3
    idx = np.array([0, 2, 5, 6])  # LEDs 1, 3, 6, 7: no three collinear
    xn = cam.normalize(s.frames[k].points[idx])
    R, t = s.truth.rotations[k], s.truth.translations[k]
    _check(homography_pose(tgt.leds[idx, :2], xn), R, t, 1e-7)
    _check(pnp_pose(tgt.leds[idx], xn), R, t, 1e-7)


def test_ippe_returns_both_flips_best_first(clean):
    s = clean
    f = s.frames[0]
    cands = pnp_candidates(s.spec.target.leds, s.spec.camera.normalize(f.points))
    assert 1 <= len(cands) <= 2
    assert all(a.rms <= b.rms for a, b in zip(cands, cands[1:]))


def test_general_position():
    leds = np.array([[85, 0], [135, 0], [175, -5], [185, 0], [235, 0], [285, 0], [325, 5]], float)
    assert in_general_position(leds)
    assert not in_general_position(np.delete(leds, 6, axis=0))  # only LED 3 off the line
    assert not in_general_position(np.delete(leds, [2, 6], axis=0))
    assert not in_general_position(leds[:3])
