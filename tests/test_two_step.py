import dataclasses

import numpy as np
import pytest

from lightpen.calibrate import TwoStepOptions, calibrate_two_step
from lightpen.errors import DegenerateError, InputError, ModelError
from lightpen.observations import Frame
from lightpen.simulate import preset, simulate_session
from lightpen.target import Target

from .conftest import noise_free, session


@pytest.mark.parametrize("name", ["paper-simulation", "paper-experiment"])
@pytest.mark.parametrize("pose", ["homography", "pnp"])
def test_noise_free_gives_true_tip(name, pose):
    s = noise_free(name)
    r = calibrate_two_step(s.spec.camera, s.spec.target, s.frames, TwoStepOptions(pose))
    assert np.abs(r.tip - s.truth.tip).max() < 1e-6  # mm
    assert np.abs(r.pivot - s.truth.pivot).max() < 1e-6
    assert abs(r.details["dz_eq8"] - s.truth.tip[2]) < 1e-6
    assert r.rms_px < 1e-6 and not r.warnings


@pytest.mark.parametrize("tip", [(2.0, -3.0, 1.5), (-20.0, 0.5, -4.0), (0.0, 0.0, 0.0)])
def test_sign_conventions_with_known_tip(tip):
    spec = dataclasses.replace(
        preset("paper-experiment", 0), true_tip=np.array(tip), pixel_noise=0.0, angle_noise_deg=0
    )
    s = simulate_session(spec, 0)
    r = calibrate_two_step(spec.camera, spec.target, s.frames)
    assert np.abs(r.tip - tip).max() < 1e-6
    # the paper's corrections: tip = (-dx, -dy, dz) relative to the nominal tip (origin)
    assert r.details["dx"] == pytest.approx(-tip[0], abs=1e-6)
    assert r.details["dy"] == pytest.approx(-tip[1], abs=1e-6)
    assert r.details["dz"] == pytest.approx(tip[2], abs=1e-6)


def test_nominal_tip_and_led_plane_offset_are_honoured():
    s = noise_free("paper-experiment")
    leds = s.spec.target.leds.copy()
    # same physical target described in a frame shifted by (5, -2, 3): LEDs at z = 3
    shift = np.array([5.0, -2.0, 3.0])
    t2 = Target("shifted", leds + shift, np.array([4.0, 1.0, 9.0]))
    r = calibrate_two_step(s.spec.camera, t2, s.frames)
    assert np.abs(r.tip - (s.truth.tip + shift)).max() < 1e-6


def test_paper_noise_statistics():
    # 40 sessions of the paper's simulation (0.05 px, 2 deg angle noise). Bands: the errors are
    # unbiased (|mean| < 3 standard errors) and the reported std matches the observed RMS error
    # within 0.6-1.6 (40 samples estimate an RMS to ~11 %; the rest allows for the first-order
    # covariance of a nonlinear fit).
    errs, stds, rep, dz8 = [], [], [], []
    for seed in range(40):
        s = session("paper-simulation", seed)
        r = calibrate_two_step(s.spec.camera, s.spec.target, s.frames)
        errs.append(r.tip - s.truth.tip)
        stds.append(r.tip_std)
        rep.append(r.details["repeatability_mm"])
        dz8.append(r.details["dz_eq8"])
    errs, stds = np.array(errs), np.array(stds)
    rms = np.sqrt((errs**2).mean(axis=0))
    assert np.all(np.abs(errs.mean(axis=0)) < 3 * rms / np.sqrt(40))
    ratio = stds.mean(axis=0) / rms
    assert np.all((ratio > 0.6) & (ratio < 1.6)), ratio
    # x, y to better than 0.1 mm, z (from 11 tilts up to 30 deg) to better than 0.15 mm
    assert np.all(rms < [0.1, 0.1, 0.15])
    # the corrected tips of group 1 scatter as 0.05 px at 1500 mm allows: in-plane well under
    # 0.1 mm, depth (f = 10500 px, 250 mm baseline) 0.1-0.4 mm; the paper: 0.044, 0.026, 0.122
    rep = np.mean(rep, axis=0)
    assert np.all(rep[:2] < 0.1) and 0.1 < rep[2] < 0.4
    # eq (8) from two frames is unbiased for dz = -1 mm but noisier than the slope
    assert abs(np.mean(dz8) + 1.0) < 3 * np.std(dz8) / np.sqrt(40)


def _frames(s, groups):
    return [f for f in s.frames if f.group in groups]


def test_too_few_frames_in_a_group():
    s = noise_free("paper-experiment")
    frames = _frames(s, {1}) + _frames(s, {2})[:2]
    with pytest.raises(DegenerateError, match="group 2 .* 2 usable frames"):
        calibrate_two_step(s.spec.camera, s.spec.target, frames)


def test_frames_with_too_few_leds_are_rejected_and_named():
    s = noise_free("paper-experiment")
    f0 = s.frames[0]
    pts = f0.points.copy()
    pts[3:] = np.nan
    frames = [Frame(f0.name, pts, 1)] + s.frames[1:]
    r = calibrate_two_step(s.spec.camera, s.spec.target, frames)
    assert "only 3 LEDs seen" in r.frames_rejected[f0.name]
    assert f0.name not in r.frames_used
    assert np.abs(r.tip - s.truth.tip).max() < 1e-6


def test_small_tilt_span_is_an_error():
    spec = preset("paper-experiment", 0)
    poses = tuple(
        dataclasses.replace(p, beta_deg=p.beta_deg * 0.2) if p.group == 2 else p for p in spec.poses
    )
    s = simulate_session(dataclasses.replace(spec, poses=poses, angle_noise_deg=0.0), 0)
    with pytest.raises(DegenerateError, match="group 2 tilts span only [56]\\.[0-9] deg"):
        calibrate_two_step(spec.camera, spec.target, s.frames)


def test_no_in_plane_rotation_is_an_error():
    spec = preset("paper-experiment", 0)
    poses = tuple(
        dataclasses.replace(p, gamma_deg=0.05 * p.gamma_deg) if p.group == 1 else p
        for p in spec.poses
    )
    s = simulate_session(dataclasses.replace(spec, poses=poses, angle_noise_deg=0.0), 0)
    with pytest.raises(DegenerateError, match="group 1 in-plane rotations span only 2\\.[6-9] deg"):
        calibrate_two_step(spec.camera, spec.target, s.frames)


def test_frames_without_groups_are_an_error():
    s = noise_free("paper-experiment")
    frames = [Frame(f.name, f.points, None) for f in s.frames]
    with pytest.raises(DegenerateError, match="needs frames marked group 1"):
        calibrate_two_step(s.spec.camera, s.spec.target, frames)


def test_non_planar_target_is_refused():
    s = noise_free("paper-experiment")
    leds = s.spec.target.leds.copy()
    leds[0, 2] = 4.0
    with pytest.raises(InputError, match="needs a planar target"):
        calibrate_two_step(s.spec.camera, Target("t", leds), s.frames)


def test_std_is_honest_over_seeded_sessions():
    # Issue 12. z: T''_y's noise grows several-fold from beta = 0 to 30 deg (the homography's
    # depth leaks into it), most at the frames that weigh most on the slope, so the
    # residual-based variance of the least-squares slope was too small: RMS error / std 1.42
    # over 100 sessions. x: the residual-based step-1 covariance of 11 frames missed the tilt
    # scatter of group 1 (1.18-1.29). Both are now propagated (benchmarks/method_honesty.py).
    # 30 sessions estimate an RMS ratio to 1 / sqrt(60) = 13 %: the band 0.75-1.3 is about two
    # of those either side of 1 (here the code before gave 1.35, 0.91, 1.39).
    z = []
    for seed in range(100, 130):
        spec = preset("paper-experiment", seed)
        s = simulate_session(spec, 20_000 + seed)
        r = calibrate_two_step(spec.camera, spec.target, s.frames)
        z.append((r.tip - s.truth.tip) / r.tip_std)
        assert r.details["std_z_widening"] == 1.0 and not r.warnings
        # the pooled image noise is the simulated 0.05 px (176 degrees of freedom: +- 5 %)
        assert r.details["image_noise_px"] == pytest.approx(0.05, rel=0.2)
    rms = np.sqrt(np.mean(np.square(z), axis=0))
    assert np.all((rms > 0.75) & (rms < 1.3)), rms


def test_pnp_poses_find_the_tip_on_noisy_sessions():
    # With --pose pnp, step 1 differentiated PnP refitted on shifted LEDs, whose answer to a
    # small shift is its own stopping tolerance: the fit stayed at (dx, dy) = (0, 0) and gave
    # the file's nominal tip, 19 mm off the truth with a std of 1e-4 mm. With 0.05 px of noise
    # the tip's std is 0.02 mm in x and y, 0.2-0.3 mm in z: an honest session crosses 4 std
    # with a chance of 2e-4 (and the nominal tip is 1000 std off).
    for seed in (0,):
        spec = preset("paper-experiment", seed)
        s = simulate_session(spec, seed)
        r = calibrate_two_step(spec.camera, spec.target, s.frames, TwoStepOptions("pnp"))
        assert np.all(np.abs(r.tip - s.truth.tip) < 4 * r.tip_std), (r.tip, s.truth.tip, r.tip_std)
        assert np.all(r.tip_std[:2] > 0.005)  # mm: a real std, not a stalled solver's


def _slipped(shift_mm: float, seed: int = 3):
    """A session whose pivot moves by ``shift_mm`` (camera x) in the second half of group 2."""
    spec = preset("paper-experiment", seed)
    s = simulate_session(spec, seed)
    moved = simulate_session(
        dataclasses.replace(spec, pivot=spec.pivot + [shift_mm, shift_mm, 0.0]), seed
    )
    g2 = [k for k, f in enumerate(s.frames) if f.group == 2]
    frames = list(s.frames)
    for k in g2[len(g2) // 2 :]:
        frames[k] = moved.frames[k]
    return spec, frames


def test_a_slipped_pivot_is_refused_naming_where_the_tip_moved():
    # Issue 23: the pivot moved by 0.5 mm half-way through group 2. The z std used to be
    # widened and a number given; the session is refused, naming the frames before and after.
    spec, frames = _slipped(0.0)
    calibrate_two_step(spec.camera, spec.target, frames)
    spec, frames = _slipped(0.5)
    with pytest.raises(ModelError, match="tip moved between frames 'g2-04' and 'g2-05'"):
        calibrate_two_step(spec.camera, spec.target, frames)


def test_without_redundant_leds_the_z_std_comes_from_the_scatter():
    # 4 LEDs in general position (1, 3, 7, 8): the homography fits them exactly, so no frame
    # measures the image noise; the std falls back to the slope's residuals, with a warning
    s = session("paper-experiment", 0)
    keep = np.zeros(8, bool)
    keep[[0, 2, 6, 7]] = True
    frames = [Frame(f.name, np.where(keep[:, None], f.points, np.nan), f.group) for f in s.frames]
    r = calibrate_two_step(s.spec.camera, s.spec.target, frames)
    assert r.details["image_noise_dof"] == 0
    assert r.tip_std[2] == pytest.approx(r.details["std_z_residual_based_mm"])
    assert any("image noise is not measured" in w for w in r.warnings)


def _one_bad_led(shift_px: float, led: int = 4):
    """A paper-experiment session whose LED ``led`` is ``shift_px`` off in every frame (u)."""
    s = session("paper-experiment", 2)
    frames = []
    for f in s.frames:
        pts = f.points.copy()
        pts[led - 1, 0] += shift_px
        frames.append(Frame(f.name, pts, f.group))
    return s, frames


def test_one_bad_led_is_named_not_reported_as_too_little_tilt():
    # Issue 12: one LED 100 px off (a wrong LED in the target file, or misidentified) bends
    # every homography, and the error said the tilts span too little. Issue 23: every method
    # refuses it, naming LED 4, at 100 px and at 5 px alike.
    from lightpen.calibrate import calibrate_ref8

    for shift in (100.0, 5.0):
        s, frames = _one_bad_led(shift)
        for method in (calibrate_two_step, calibrate_ref8):
            with pytest.raises(ModelError, match="LED 4"):
                method(s.spec.camera, s.spec.target, frames)
    # a good session has no such warning (its fit is the 0.05 px noise)
    r = calibrate_two_step(s.spec.camera, s.spec.target, s.frames)
    assert not any("fit their LEDs" in w for w in r.warnings)


def test_poor_fit_note_names_the_led():
    # the note the degenerate-tilt messages carry (when the adequacy test is not reached)
    from lightpen.calibrate.two_step import poor_fit_note
    from lightpen.model.prepare import prepare_frames

    s, frames = _one_bad_led(100.0)
    prepared, _ = prepare_frames(s.spec.camera, frames, s.spec.target)
    assert "without LED 4" in poor_fit_note(s.spec.camera, s.spec.target, prepared)
