"""The tip's uncertainty budget and model adequacy, against simulated imperfect pens.

Coverage checks run over 40 seeded sessions: the RMS of error / std over 40 x 3 values has a
sampling error of about 0.07, so [0.75, 1.3] fails a std that is off by a third either way.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lightpen.calibrate.ml import MLOptions, calibrate_ml
from lightpen.calibrate.ml.estimator import fit_ml, result_of_fit
from lightpen.camera import Camera
from lightpen.errors import ModelError
from lightpen.geometry import rot_y, rot_z
from lightpen.measuring.tip import tip_in_camera
from lightpen.observations import Frame
from lightpen.simulate.imperfect import perturbed_layout
from lightpen.simulate.scene import PoseSpec, preset, simulate_session


def _layout_sessions(n: int):
    """The first ``n`` sessions of a pen whose LEDs are 0.02 mm off its file (declared), each
    with its ml fit."""
    spec0 = preset("paper-experiment", rng=0)
    target = dataclasses.replace(spec0.target, led_std=0.02)
    out = []
    for seed in range(n):
        real = perturbed_layout(spec0.target.leds, 0.02, rng=100 + seed)
        spec = dataclasses.replace(spec0, target=target, true_leds=real)
        s = simulate_session(spec, seed)
        out.append((s, calibrate_ml(spec.camera, spec.target, s.frames)))
    return out


@pytest.fixture(scope="module")
def layout_sessions():
    # (40 fits: the slow set's, on one worker: tests/conftest.py SHARED_FIXTURES)
    return _layout_sessions(40)


def test_the_total_std_covers_a_layout_off_its_file(layout_sessions):
    err = np.array([r.tip - s.truth.tip for s, r in layout_sessions])
    total = np.array([r.details["tip_std_total"] for _, r in layout_sessions])
    z_total = np.sqrt(np.mean((err / total) ** 2))
    assert 0.75 < z_total < 1.3
    r = layout_sessions[0][1]
    sources = [b["source"] for b in r.details["budget"]]
    assert sources == ["image noise", "LED layout"]
    assert "fitted with the images" in r.details["budget"][1]["input_std"]


def test_a_declared_layout_std_lets_the_images_correct_the_layout(layout_sessions):
    # The file's layout held, the same frames' tip is off by what the 0.02 mm layout errors
    # cause (2-3x the image noise's share on this bar). Fitted with the images under its
    # declared std, the layout's shape follows the frames where they see it: the pooled RMS
    # tip error fell to 0.36x over these 40 sessions (sampling error of a pooled RMS over
    # 120 values ~7 %), so 0.6 fails a fit that does not use the images to correct the layout.
    nominal = dataclasses.replace(layout_sessions[0][0].spec.target, led_std=None)
    err = np.array([r.tip - s.truth.tip for s, r in layout_sessions])
    held = np.array(
        [
            calibrate_ml(s.spec.camera, nominal, s.frames).tip - s.truth.tip
            for s, _ in layout_sessions
        ]
    )
    assert np.sqrt(np.sum(err**2) / np.sum(held**2)) < 0.6


def test_the_image_noise_is_fitted_apart_from_this_sessions_layout_error(layout_sessions):
    # Each session's layout error is one draw of its 24 coordinates: what it adds to that
    # session's residuals scatters far around its average, and subtracting the average left the
    # fitted image noise 70 % off session to session (this test on that code). Fitted from the
    # residuals outside the layout's subspace, it scatters as a std of ~250 degrees of freedom
    # does, 1 / sqrt(2 * 250) = 4.5 %: 10 % is twice that, with the 40 sessions' sampling error.
    true_px = layout_sessions[0][0].spec.pixel_noise
    fitted = np.array([r.details["sigma_image_px"] for _, r in layout_sessions]) / true_px
    assert abs(np.mean(fitted) - 1.0) < 0.04
    assert np.std(fitted) < 0.10


def test_the_bound_is_at_the_image_noise_not_the_inputs_share():
    # The report sets each method's std beside the bound: the bound is the known layout's at
    # the images' own noise. The image-noise part of a fit that also fits the layout is at
    # least that (the layout's unknowns cost information: 3-23 % more on these sessions), and
    # its fitted noise is the images' (the file's layout held, the residuals hold the layout's
    # errors too: 1.8-2.5x the 0.05 px).
    five = _layout_sessions(5)
    true_px = five[0][0].spec.pixel_noise
    for _, r in five:
        ratio = r.tip_std / r.details.crlb_tip_std
        assert np.all(ratio >= 1.0 - 1e-6) and np.all(ratio < 1.3)
        assert abs(r.details.sigma_px / true_px - 1.0) < 0.2


def test_no_declared_input_no_budget_beyond_image_noise():
    spec = preset("paper-experiment", rng=1)
    r = calibrate_ml(spec.camera, spec.target, simulate_session(spec, 1).frames)
    np.testing.assert_allclose(r.details["tip_std_total"], r.tip_std)
    assert [b["source"] for b in r.details["budget"]] == ["image noise"]


def test_intrinsics_sensitivity_matches_a_recalibration():
    # the same frames through a camera file whose fx is off by 0.01 %: the plain least-squares
    # tip moves by the budget's sensitivity times that error (linear to within 8 % for so small
    # a change: at 0.05 % the depth's response is already 50 % off linear)
    spec = preset("paper-experiment", rng=2)
    s = simulate_session(spec, 2)
    K = spec.camera.camera_matrix.copy()
    dfx = 1e-4 * K[0, 0]
    K[0, 0] += dfx
    off = Camera(K, spec.camera.dist_coeffs, spec.camera.width, spec.camera.height)
    plain = MLOptions(loss="linear", reject=False)
    base = calibrate_ml(spec.camera, spec.target, s.frames, plain).tip
    moved = calibrate_ml(off, spec.target, s.frames, plain).tip - base
    std = np.zeros(9)
    std[0] = dfx
    declared = dataclasses.replace(spec.camera, intrinsics_std=std)
    # the linear propagation of the declared std (the intrinsics held at the file's)
    fit = fit_ml(declared, spec.target, s.frames, plain)
    r = result_of_fit(declared, spec.target, fit, plain, intrinsics=False)
    item = next(b for b in r.details["budget"] if b["source"] == "camera intrinsics")
    np.testing.assert_allclose(np.abs(moved), item["tip_std"], rtol=0.08)
    # calibrate_ml fits fx with the images: the same sensitivity times fx's posterior std
    # (0.63 px of the 1.05 declared on this session)
    r = calibrate_ml(declared, spec.target, s.frames, plain)
    item = next(b for b in r.details["budget"] if b["source"] == "camera intrinsics")
    post = float(item["input_std"].rsplit("fx ", 1)[1].split(" px")[0])
    assert 0.3 * dfx < post < 0.9 * dfx
    np.testing.assert_allclose(np.abs(moved) * post / dfx, item["tip_std"], rtol=0.1)


def test_pivot_play_enters_the_budget():
    spec = preset("paper-experiment", rng=3)
    s = simulate_session(spec, 3)
    r = calibrate_ml(spec.camera, spec.target, s.frames, MLOptions(pivot_play_mm=0.01))
    play = next(b for b in r.details["budget"] if b["source"] == "pivot play")
    # a 0.01 mm play per frame over 22 frames moves the tip by a few micrometres
    assert np.all(play["tip_std"] > 0.0005) and np.all(play["tip_std"] < 0.05)
    assert np.all(r.details["tip_std_total"] > r.tip_std)


def _four_points(seed: int):
    spec = preset("paper-experiment", rng=0)
    rng = np.random.default_rng(seed)
    frames = []
    for j, dq in enumerate([(0, 0, 0), (60, 0, 0), (0, 50, 0), (40, 40, 20)]):
        g, b = rng.uniform(-10, 10, 8), rng.uniform(0, 15, 8)
        poses = tuple(PoseSpec(None, float(x), float(y)) for x, y in zip(g, b))
        sp = dataclasses.replace(
            spec, pivot=spec.pivot + np.array(dq), pixel_noise=0.02, poses=poses
        )
        sim = simulate_session(sp, 10 * seed + j)
        frames += [dataclasses.replace(f, name=f"p{j}-{f.name}") for f in sim.frames]
    return spec, frames


@pytest.mark.parametrize("seed", [1])
def test_frames_of_four_points_are_refused(seed):
    spec, frames = _four_points(seed)
    with pytest.raises(ModelError, match="do not share one pivot point"):
        calibrate_ml(spec.camera, spec.target, frames)


def test_clean_sessions_are_not_flagged():
    spec = preset("paper-experiment", rng=5)
    for seed in range(8):
        r = calibrate_ml(spec.camera, spec.target, simulate_session(spec, seed).frames)
        assert not any("pivot model" in w or "implausible" in w for w in r.warnings)
        assert r.details["model_misfit"]["std_factor"] == 1.0


def test_a_measurement_carries_the_declared_layout_uncertainty():
    # the tip in the camera frame over 150 real layouts off the file by 0.02 mm, noise-free, in
    # a pose tilted by 20 deg: its scatter is what cov_inputs says (RMS of the standardized
    # error 0.8-1.25). (Facing the camera squarely, the planar pose is at its two-fold flip and
    # the linear propagation understates x and y by up to 1.9x; README, "Uncertainty budget".)
    spec = preset("paper-experiment", rng=6)
    target = dataclasses.replace(spec.target.with_tip(np.array([-19.3, -0.2, -1.0])), led_std=0.02)
    R = spec.base_rotation @ rot_z(0.3) @ rot_y(np.deg2rad(20.0))
    q = spec.pivot
    z = []
    for seed in range(150):
        real = perturbed_layout(target.leds, 0.02, rng=seed)
        P = (real - target.tip) @ R.T + q
        m = tip_in_camera(spec.camera, target, Frame("f", spec.camera.project(P)), sigma_px=0.05)
        z.append((m.tip_in_camera - q) / np.sqrt(np.diag(m.cov_inputs)))
    # per axis (the covariance is nearly singular across x-y: whitening would weigh the
    # second-order error there; sampling error of each RMS over 150 draws: about 0.06)
    assert np.all(
        (0.8 < np.sqrt(np.mean(np.square(z), axis=0)))
        & (np.sqrt(np.mean(np.square(z), axis=0)) < 1.25)
    )
    plain = tip_in_camera(
        spec.camera,
        spec.target.with_tip(target.tip),
        Frame("f", spec.camera.project((target.leds - target.tip) @ R.T + q)),
    )
    np.testing.assert_array_equal(plain.cov_inputs, 0.0)


def test_measured_points_carry_the_declared_inputs_once():
    from lightpen.measuring import measure_observations, measure_points
    from tests.measure_scenes import touch_run

    camera, target, session = touch_run(1, noise=0.02)
    frames = session.frames
    plain = measure_points(measure_observations(frames, camera, target, 0.02)).points
    declared = dataclasses.replace(target, led_std=0.02)
    points = measure_points(measure_observations(frames, camera, declared, 0.02)).points
    assert len(points) == len(plain) == 4
    for p, q in zip(points, plain):
        np.testing.assert_allclose(p.point, q.point)
        assert not np.any(q.cov_inputs)
        b = p.budget
        assert np.all(b["inputs"] > 0.2 * b["images"])  # 0.02 mm LEDs matter at 1700 mm
        np.testing.assert_allclose(
            b["total"] ** 2, b["images"] ** 2 + b["inputs"] ** 2 + b["calibration"] ** 2
        )


def test_a_layout_std_declared_unknown_is_said_so():
    # `.inf` for the LED heights: those coordinates are fitted without a prior, and the budget's
    # words say how many are unknown instead of printing "inf-inf" or dropping them
    spec = preset("paper-experiment", rng=4)
    s = simulate_session(spec, 4)
    heights = dataclasses.replace(spec.target, led_std=[0.02, 0.02, np.inf])
    r = calibrate_ml(spec.camera, heights, s.frames)
    words = next(b for b in r.details["budget"] if b["source"] == "LED layout")["input_std"]
    assert words.startswith("0.02 mm per LED coordinate, 8 unknown (inf)"), words
    free = dataclasses.replace(spec.target, led_std=np.inf)
    r = calibrate_ml(spec.camera, free, s.frames)
    words = next(b for b in r.details["budget"] if b["source"] == "LED layout")["input_std"]
    assert words.startswith("unknown (inf) mm per LED coordinate"), words
    assert np.all(np.isfinite(r.details["tip_std_total"]))
    assert np.all(np.abs(r.tip - s.truth.tip) < 4 * r.details["tip_std_total"])
