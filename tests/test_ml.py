"""Joint maximum-likelihood tip calibration against simulated sessions with known truth."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lightpen.calibrate.ml import MLOptions, calibrate_ml
from lightpen.camera import Camera
from lightpen.errors import DegenerateError, InputError, ModelError
from lightpen.model.bounds import crlb
from lightpen.observations import Frame
from lightpen.simulate import PoseSpec, paper_camera, preset, simulate_session

# A lens with every term of OpenCV's 5-coefficient model (radial k1, k2, k3 and decentring p1,
# p2), strong for a 52.5 mm lens: about 1 % of the radius (over 10 px) at the image's edge.
DIST = np.array([-0.8, 3.0, 5e-3, -5e-3, -5.0])


def _session(name="paper-simulation", seed=0, **changes):
    spec = preset(name, rng=seed)
    spec = dataclasses.replace(spec, **changes)
    return spec, simulate_session(spec, rng=seed + 1000)


@pytest.mark.parametrize("name", ["paper-simulation", "paper-experiment"])
def test_noise_free_gives_true_tip(name):
    # The angle noise stays (poses are not on a grid); only the pixel noise is zero. Round-off
    # of the pixel model is ~1e-12 px, i.e. ~1e-13 mm at the pivot: 1e-6 mm is a loose bound.
    spec, s = _session(name, seed=3, pixel_noise=0.0)
    r = calibrate_ml(spec.camera, spec.target, s.frames)
    assert r.method == "ml"
    np.testing.assert_allclose(r.tip, s.truth.tip, atol=1e-6)
    np.testing.assert_allclose(r.pivot, s.truth.pivot, atol=1e-6)
    assert r.rms_px < 1e-6
    assert not r.frames_rejected and not r.warnings
    assert len(r.frames_used) == len(s.frames)


def test_noise_free_with_distortion():
    spec = preset("paper-experiment", rng=1)
    cam = paper_camera(dist=DIST)
    spec = dataclasses.replace(spec, camera=cam, pixel_noise=0.0)
    s = simulate_session(spec, rng=2)
    # the distortion is large: ignoring it would move the LEDs by many pixels
    ideal = Camera(cam.camera_matrix, np.zeros(5), cam.width, cam.height)
    shift = np.nanmax(np.abs(ideal.project(_camera_points(s)) - s.truth.points))
    assert shift > 3.0
    r = calibrate_ml(spec.camera, spec.target, s.frames)
    np.testing.assert_allclose(r.tip, s.truth.tip, atol=1e-6)
    np.testing.assert_allclose(r.pivot, s.truth.pivot, atol=1e-6)


def _camera_points(s):
    leds = s.spec.target.leds
    return np.einsum("kij,nj->kni", s.truth.rotations, leds) + s.truth.translations[:, None]


def test_frames_with_one_off_line_led_are_used():
    # Without LEDs 7 and 8 (six LEDs, only LED 3 off the bar's line: IPPE may find no pose, see
    # test_measure) the frames still count, and noise-free data give the tip to 1e-6 mm.
    spec, s = _session(seed=5, pixel_noise=0.0)
    frames = list(s.frames)
    for k in (0, 7, 15):
        pts = frames[k].points.copy()
        pts[[6, 7]] = np.nan
        frames[k] = Frame(frames[k].name, pts, frames[k].group)
    r = calibrate_ml(spec.camera, spec.target, frames)
    assert not r.frames_rejected
    np.testing.assert_allclose(r.tip, s.truth.tip, atol=1e-6)


def test_any_poses_without_groups():
    # 40 random poses, no groups, LEDs dropped at random (frames with < 4 LEDs are rejected)
    rng = np.random.default_rng(5)
    poses = tuple(
        PoseSpec(None, float(g), float(b))
        for g, b in zip(rng.uniform(-35, 35, 40), rng.uniform(-25, 25, 40))
    )
    spec, s = _session(poses=poses, pixel_noise=0.0, drop_prob=0.3)
    r = calibrate_ml(spec.camera, spec.target, s.frames)
    np.testing.assert_allclose(r.tip, s.truth.tip, atol=1e-6)
    few = [f.name for f in s.frames if f.n_seen < 4]
    assert set(few) <= set(r.frames_rejected)
    assert len(r.frames_used) + len(r.frames_rejected) == 40


def test_noise_errors_match_reported_std_and_bound():
    # 30 sessions at the paper's 0.05 px. If tip_std is honest, error/std is N(0, 1): the RMS of
    # 30 such values has a relative std of 1/sqrt(60) = 0.13, so [0.65, 1.4] is a 3-sigma band.
    # The same band holds for the RMS error over the RMS Cramer-Rao bound at the truth.
    z, err, bound = [], [], []
    for seed in range(30):
        spec, s = _session(seed=seed)
        r = calibrate_ml(spec.camera, spec.target, s.frames)
        z.append((r.tip - s.truth.tip) / r.tip_std)
        err.append(r.tip - s.truth.tip)
        b = crlb(spec.camera, spec.target, s.truth.tip, s.truth.pivot, s.truth.rotations, 0.05)
        bound.append(np.diag(b))
        assert 0.04 < r.details["sigma_px"] < 0.06  # fitted noise, 280 dof: 4 % std
        np.testing.assert_allclose(r.details["crlb_tip_std"], r.tip_std, rtol=1e-6)
    z = np.array(z)
    rms_z = np.sqrt(np.mean(z**2, axis=0))
    assert np.all((rms_z > 0.65) & (rms_z < 1.4)), rms_z
    ratio = np.sqrt(np.mean(np.square(err), axis=0) / np.mean(bound, axis=0))
    assert np.all((ratio > 0.65) & (ratio < 1.4)), ratio
    # 95 % intervals: 90 axis-samples, expected 95 % inside (binomial std 2.3 %)
    assert np.mean(np.abs(z) <= 1.96) > 0.85


def test_ci95_and_details():
    spec, s = _session(seed=7)
    r = calibrate_ml(spec.camera, spec.target, s.frames)
    ci = r.tip_ci95
    np.testing.assert_allclose(ci[:, 1] - ci[:, 0], 2 * 1.959963984540054 * r.tip_std)
    d = r.details
    for key in ("pivot_std", "sigma_px", "iterations", "crlb_tip_std", "frame_rms_px"):
        assert key in d
    assert set(d["frame_rms_px"]) == {f.name for f in s.frames}
    assert d["dof"] == 2 * d["n_points"] - 3 * d["n_frames"] - 6
    doc = r.to_json()
    assert doc["method"] == "ml" and len(doc["tip_std"]) == 3


def test_in_plane_only_flags_z():
    # Group 1 alone: rotations about the target's z plus 2 deg of tilt noise. z is reported
    # with an infinite std and a warning naming the missing tilt; x and y stay unbiased
    # (within 4 std of the truth) with finite std.
    spec, s = _session(seed=11)
    g1 = [f for f in s.frames if f.group == 1]
    r = calibrate_ml(spec.camera, spec.target, g1)
    assert np.isinf(r.tip_std[2]) and np.all(np.isfinite(r.tip_std[:2]))
    assert not r.observable[2]
    assert any("z of the tip is not observable" in w and "tilt" in w for w in r.warnings)
    assert np.all(np.abs(r.tip[:2] - s.truth.tip[:2]) < 4 * r.tip_std[:2])
    assert r.to_json()["tip_std"][2] is None


def test_exact_in_plane_holds_z_at_nominal():
    # No tilt at all: z carries no information; it keeps the target file's value, x and y are
    # exact (noise-free data).
    spec = preset("paper-simulation", rng=2)
    poses = tuple(p for p in spec.poses if p.group == 1)
    spec = dataclasses.replace(spec, poses=poses, angle_noise_deg=0.0, pixel_noise=0.0)
    s = simulate_session(spec, rng=3)
    r = calibrate_ml(spec.camera, spec.target, s.frames)
    np.testing.assert_allclose(r.tip[:2], s.truth.tip[:2], atol=1e-6)
    assert r.tip[2] == spec.target.tip[2]
    assert np.isinf(r.tip_std[2])
    assert any("held at the target file's nominal value" in w for w in r.warnings)


def test_nearly_identical_frames_flag_every_axis():
    spec = preset("paper-simulation", rng=0)
    spec = dataclasses.replace(spec, poses=(PoseSpec(1, 10.0, 5.0),) * 12, angle_noise_deg=0.3)
    s = simulate_session(spec, rng=1)
    r = calibrate_ml(spec.camera, spec.target, s.frames)
    assert np.all(np.isinf(r.tip_std))
    assert any("nearly all the same" in w for w in r.warnings)


def contaminate(spec, s, sim_seed, frac_slip, frac_reflection, seed):
    """Frames where the tip slipped in the cone (pivot moved by 0.5-2 mm) and frames where one
    LED point is a reflection 10-100 px away. ``sim_seed`` is the seed that simulated ``s``.
    Returns frames, slipped names, [(name, led)]."""
    rng = np.random.default_rng(seed)
    K = len(s.frames)
    order = rng.permutation(K)
    n_slip, n_refl = round(frac_slip * K), round(frac_reflection * K)
    frames = list(s.frames)
    for k in order[:n_slip]:
        d = rng.normal(size=3)
        d *= rng.uniform(0.5, 2.0) / np.linalg.norm(d)
        moved = simulate_session(dataclasses.replace(spec, pivot=spec.pivot + d), rng=sim_seed)
        frames[k] = moved.frames[k]  # same angles and noise draws, pivot moved
    reflections = []
    for k in order[n_slip : n_slip + n_refl]:
        pts = frames[k].points.copy()
        i = int(rng.integers(pts.shape[0]))
        a = rng.uniform(0, 2 * np.pi)
        pts[i] += rng.uniform(10, 100) * np.array([np.cos(a), np.sin(a)])
        frames[k] = Frame(frames[k].name, pts, frames[k].group)
        reflections.append((frames[k].name, i + 1))
    return frames, {s.frames[k].name for k in order[:n_slip]}, reflections


@pytest.mark.parametrize("loss", ["huber", "cauchy"])
@pytest.mark.parametrize("frac_slip, frac_refl", [(0.1, 0.1), (0.15, 0.15)])
def test_outlier_frames_and_points_rejected(loss, frac_slip, frac_refl):
    # Every slipped frame is named in frames_rejected, every reflection is rejected (its point,
    # or its frame), and the tip is within 4 reported std of the truth on every axis.
    n_ok = 0
    for seed in range(4):
        spec = preset("paper-simulation", rng=seed)
        s = simulate_session(spec, rng=seed + 50)
        frames, slipped, refl = contaminate(spec, s, seed + 50, frac_slip, frac_refl, seed)
        r = calibrate_ml(spec.camera, spec.target, frames, MLOptions(loss=loss))
        assert slipped <= set(r.frames_rejected), (slipped, r.frames_rejected)
        pts = {(p["frame"], p["led"]) for p in r.details["rejected_points"]}
        for name, led in refl:
            assert (name, led) in pts or name in r.frames_rejected
        for name in slipped:
            assert "slipped" in r.frames_rejected[name]
        # at most one clean frame lost per session (the tests' false-rejection rate is 1 %)
        clean_lost = set(r.frames_rejected) - slipped - {n for n, _ in refl}
        assert len(clean_lost) <= 1
        assert np.all(np.abs(r.tip - s.truth.tip) < 4 * r.tip_std), (r.tip, r.tip_std)
        n_ok += 1
    assert n_ok == 4


def test_a_third_of_the_frames_slipped_is_refused_not_rejected():
    # Issue 23: 7 of 22 frames slipped (a quarter or more) are a session the pivot model does not
    # explain, whatever rejection would keep; refused with the frames named.
    spec = preset("paper-simulation", rng=0)
    s = simulate_session(spec, rng=50)
    frames, slipped, _ = contaminate(spec, s, 50, 0.3, 0.0, 0)
    with pytest.raises(ModelError, match="do not fit the pivot of the others"):
        calibrate_ml(spec.camera, spec.target, frames)


# plain least squares, no rejection, and the fitted noise let through (it is refused above 0.5 px)
PLAIN = MLOptions(loss="linear", reject=False, max_noise_px=100.0)


def test_a_quiet_real_pen_keeps_frames_its_declared_layout_explains():
    # A realistic pen at 1900 mm (LEDs 0.02 mm off the file, led_std 0.02 declared) centred to
    # 0.02 px: at the file's layout its frames fit at 0.11-0.2 px, the images of the layout's
    # error. The frame test weighed them by the robust noise alone (about 0.07 px) while the
    # point test adds the declared layout's share; 19 of 22 frames were rejected as slipped and
    # the clean session refused as "only 3 of 22 frames are usable".
    from lightpen.simulate.imperfect import REALISTIC, imperfect_spec

    rng = np.random.default_rng([3, 5])
    spec = imperfect_spec(preset("paper-experiment", rng), REALISTIC, rng)
    spec = dataclasses.replace(spec, pixel_noise=0.02)
    s = simulate_session(spec, rng)
    r = calibrate_ml(spec.camera, spec.target, s.frames)
    assert not r.frames_rejected
    std = np.asarray(r.details["tip_std_total"])
    assert np.all(np.abs(r.tip - s.truth.tip) < 3.0 * std), (r.tip - s.truth.tip) / std


def test_outliers_pull_plain_least_squares():
    # The same contamination without rejection moves the tip by many std: the test above is
    # not passing by luck.
    spec = preset("paper-simulation", rng=1)
    s = simulate_session(spec, rng=51)
    frames, _, _ = contaminate(spec, s, 51, 0.2, 0.1, 1)
    clean = calibrate_ml(spec.camera, spec.target, s.frames)
    with pytest.raises(ModelError, match="fitted image noise"):  # refused, not warned
        calibrate_ml(spec.camera, spec.target, frames, MLOptions(loss="linear", reject=False))
    r = calibrate_ml(spec.camera, spec.target, frames, PLAIN)
    assert np.max(np.abs(r.tip - s.truth.tip) / clean.tip_std) > 10


def test_linear_loss_on_clean_data_matches_robust():
    spec, s = _session(seed=4)
    a = calibrate_ml(spec.camera, spec.target, s.frames, MLOptions(loss="linear"))
    b = calibrate_ml(spec.camera, spec.target, s.frames)
    # both end with the same least-squares fit on the same inliers
    np.testing.assert_allclose(a.tip, b.tip, atol=1e-7)


def test_many_frames():
    # 300 random poses: the solver is vectorized over frames; the error stays within 4 std.
    rng = np.random.default_rng(9)
    poses = tuple(
        PoseSpec(None, float(g), float(b))
        for g, b in zip(rng.uniform(-30, 30, 300), rng.uniform(0, 30, 300))
    )
    spec, s = _session(poses=poses)
    r = calibrate_ml(spec.camera, spec.target, s.frames)
    assert np.all(np.abs(r.tip - s.truth.tip) < 4 * r.tip_std)
    assert np.all(r.tip_std < 0.004)  # ~sqrt(300/22) better than 22 frames


def test_too_few_frames():
    spec, s = _session(seed=0)
    with pytest.raises(DegenerateError, match="at least 5"):
        calibrate_ml(spec.camera, spec.target, s.frames[:2])
    # 4 frames: below the honest minimum (their linearised std would be 1.4x too small)
    with pytest.raises(DegenerateError, match="only 4 of 4 frames are usable, at least 5"):
        calibrate_ml(spec.camera, spec.target, s.frames[::6])
    blind = [Frame(f.name, np.where(np.arange(8)[:, None] < 3, f.points, np.nan)) for f in s.frames]
    with pytest.raises(DegenerateError, match="only 3 LEDs seen"):
        calibrate_ml(spec.camera, spec.target, blind)


def test_bad_input():
    spec, s = _session(seed=0)
    bad = [Frame("x", np.zeros((5, 2)))] + s.frames
    with pytest.raises(InputError, match="has 5 points"):
        calibrate_ml(spec.camera, spec.target, bad)
    with pytest.raises(InputError, match="loss"):
        MLOptions(loss="l1")
    with pytest.raises(InputError, match="false_rejection_rate"):
        MLOptions(false_rejection_rate=0)
    with pytest.raises(InputError, match="point_threshold"):
        MLOptions(point_threshold=-1.0)


def test_robust_loss_without_rejection_resists_outliers():
    # With reject=False the Huber fit itself is the estimate: slipped frames pull it far less
    # than plain least squares (which the previous test shows moved by > 10 std).
    spec = preset("paper-simulation", rng=1)
    s = simulate_session(spec, rng=51)
    frames, _, _ = contaminate(spec, s, 51, 0.2, 0.1, 1)
    clean = calibrate_ml(spec.camera, spec.target, s.frames)
    plain = calibrate_ml(spec.camera, spec.target, frames, PLAIN)
    robust = calibrate_ml(spec.camera, spec.target, frames, MLOptions(loss="cauchy", reject=False))
    assert not robust.frames_rejected and not robust.details["rejected_points"]
    e_plain = np.max(np.abs(plain.tip - s.truth.tip) / clean.tip_std)
    e_robust = np.max(np.abs(robust.tip - s.truth.tip) / clean.tip_std)
    assert e_robust < e_plain / 3
    assert np.all(np.isfinite(robust.tip_std))


def _far_session_with_a_collective_flip():
    # The paper's experiment at 1900 mm, 0.1 px, a distorted lens and the LED layout 0.02 mm off
    # its file (benchmarks/layout_selfcal.py's second setup): a seeded session whose group-1
    # frames, each with two IPPE solutions a few degrees of tilt apart that fit about equally,
    # settled together on their other solutions when fitted frame by frame.
    from lightpen.simulate.imperfect import perturbed_layout

    rng = np.random.default_rng(np.random.SeedSequence(41).spawn(371)[370])
    spec = preset("paper-experiment", rng)
    cam = paper_camera(dist=[-0.8, 3.0, 0.005, -0.005, -5.0])
    spec = dataclasses.replace(spec, camera=cam, pixel_noise=0.1)
    real = perturbed_layout(spec.target.leds, 0.02, rng=rng)
    spec = dataclasses.replace(spec, true_leds=real)
    return spec, simulate_session(spec, rng)


def test_frames_that_flip_together_reach_the_lower_minimum():
    import copy

    from lightpen.calibrate.ml.estimator import _JointFit, fit_ml
    from lightpen.calibrate.ml.solver import _residual_lengths

    spec, s = _far_session_with_a_collective_flip()
    target = dataclasses.replace(spec.target, led_std=0.02)

    def ssr(st):
        k = np.flatnonzero(st.active)
        _, sl, ok = _residual_lengths(
            spec.camera, st.leds, st.p, st.q, st.R[k], st.uv[k], st.mask[k]
        )
        return float(np.sum(sl[ok] ** 2))

    opt = MLOptions()
    fit = fit_ml(spec.camera, target, s.frames, opt)
    from_truth = copy.deepcopy(fit.st)
    from_truth.R = s.truth.rotations.copy()
    from_truth.p, from_truth.q = s.truth.tip.copy(), s.truth.pivot.copy()
    _JointFit(spec.camera, from_truth, opt, target.tip, len(s.frames), {}).refit("linear")
    # the fit is the minimum the truth's start finds (before: 0.22 px^2, 9 sigma^2, above it)
    assert ssr(fit.st) <= ssr(from_truth) * (1 + 1e-9)
    r = calibrate_ml(spec.camera, target, s.frames)
    # and its x within 3 of its total std (before: -0.30 mm, far outside it)
    assert abs(r.tip[0] - s.truth.tip[0]) < 3 * r.details.tip_std_total[0]
