"""The fit's second-order bias (:mod:`lightpen.model.bias`) and the plan's advice on it.

The bias is checked against simulator truth: noise pairs +e and -e cancel the fit's odd-order
errors exactly, so their mean error is the bias plus a fluctuation of the same (second) order,
small over a few hundred pairs. The fits are the joint fit's own Levenberg-Marquardt
(:func:`lightpen.calibrate.ml.solver._lm`, plain least squares from the truth), the estimate
whose bias it is. Coverage over thousands of sessions is ``benchmarks/interval_coverage.py``'s.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lightpen.calibrate.ml.options import MLOptions
from lightpen.calibrate.ml.solver import _lm, _State
from lightpen.errors import InputError
from lightpen.model.bias import second_order_bias
from lightpen.planning import BIAS_LIMIT, plan_poses
from lightpen.simulate.scene import preset, simulate_session


def _far(noise: float):
    # the paper's experiment (the bar at 1900 mm, 11 + 11 poses), the true tip in the plan
    spec = preset("paper-experiment", rng=5)
    return dataclasses.replace(spec, pixel_noise=noise)


def _fit_tip(spec, truth, uv) -> np.ndarray:
    K, N = uv.shape[:2]
    st = _State(
        leds=spec.target.leds.copy(), uv=uv, names=[str(k) for k in range(K)],
        cands=[[r] for r in truth.rotations], choice=np.zeros(K, int),
        R=truth.rotations.copy(), p=truth.tip.copy(), q=truth.pivot.copy(),
        mask=np.isfinite(uv[..., 0]), active=np.ones(K, bool),
    )  # fmt: skip
    _lm(spec.camera, st, "linear", np.inf, MLOptions(), tol=1e-12)
    return st.p


@pytest.fixture(scope="module")
def pairs():
    spec = _far(0.0)
    s = simulate_session(spec, 7)
    clean = np.array([f.points for f in s.frames])
    rng = np.random.default_rng(11)
    tips = []
    for _ in range(40):
        e = 0.3 * rng.standard_normal(clean.shape)
        tips.append([_fit_tip(spec, s.truth, clean + sign * e) for sign in (1.0, -1.0)])
    return spec, s, np.array(tips)


def test_the_bias_at_the_truth_is_the_mean_error_of_noise_pairs(pairs):
    # 0.3 px at 1900 mm: the fit's x is biased by about -0.04 mm (0.4 of its std, 0.1 mm);
    # the mean of 40 pairs has a standard error of about 0.008 mm: a sign or a factor 2 off fails
    spec, s, tips = pairs
    t = s.truth
    seen = np.isfinite(np.array([f.points[:, 0] for f in s.frames]))
    b = second_order_bias(spec.camera, spec.target.leds, t.tip, t.pivot, t.rotations, 0.3, seen)
    mean = tips.mean(axis=1) - t.tip  # (pairs, 3)
    se = mean.std(axis=0, ddof=1) / np.sqrt(len(mean))
    assert b[0] < -0.02  # a bias the interval must not ignore
    np.testing.assert_array_less(np.abs(mean.mean(axis=0) - b[:3]), 4 * se + 0.002)
    std = tips[:, 0].std(axis=0)  # the fit's own spread (one of each pair)
    assert abs(b[0]) / std[0] > BIAS_LIMIT


def test_the_bias_grows_as_the_square_of_the_noise():
    spec = _far(0.0)
    s = simulate_session(spec, 7)
    t = s.truth
    b1, b3 = (
        second_order_bias(spec.camera, spec.target.leds, t.tip, t.pivot, t.rotations, sig)
        for sig in (0.1, 0.3)
    )
    np.testing.assert_allclose(b3, 9 * b1, rtol=1e-4)


def _plan(noise: float, **kw):
    spec = _far(noise)
    return plan_poses(
        spec.camera, spec.target, spec.poses, pivot=spec.pivot, sigma_px=noise,
        tip=spec.true_tip, base_rotation=spec.base_rotation, **kw,
    )  # fmt: skip


def test_plan_warns_where_the_bias_is_beyond_the_limit_and_says_what_to_change():
    noisy = _plan(0.3)
    ratio = np.abs(noisy.tip_bias) / noisy.crlb_tip_std
    assert ratio[0] > BIAS_LIMIT
    (w,) = [w for w in noisy.warnings if "biased" in w]
    assert "on x at 0.3 px" in w and "95 % interval would hold about 93 %" in w
    assert "centre the LEDs to 0.2 px or better" in w
    assert "more images of these poses make it worse" in w
    quiet = _plan(0.15)  # half the noise: half the ratio, under the limit
    np.testing.assert_allclose(quiet.tip_bias, noisy.tip_bias / 4, rtol=1e-4)
    assert not [w for w in quiet.warnings if "biased" in w]


def test_the_plan_json_keeps_the_bias():
    from lightpen.planning import PosePlan

    plan = _plan(0.3)
    back = PosePlan.from_json(plan.to_json())
    np.testing.assert_allclose(back.tip_bias, plan.tip_bias)
    old = {k: v for k, v in plan.to_json().items() if k != "tip_bias"}  # a plan file of before
    assert np.all(np.isnan(PosePlan.from_json(old).tip_bias))


def test_plan_says_which_suggested_poses_bring_the_bias_under_the_limit():
    # the paper's protocol at 1900 mm and 0.3 px: two poses that turn and tilt the bar at
    # once halve the bias over the std (the closer pivot would take LEDs out of the image)
    from lightpen.planning import paper_protocol, plan_session

    spec = _far(0.3)
    plan = plan_session(
        spec.camera, spec.target, paper_protocol(), pivot=spec.pivot, sigma_px=0.3,
        tip=spec.true_tip, suggest=3,
    )  # fmt: skip
    (w,) = [w for w in plan.warnings if "biased" in w]
    assert "adding the first 2 suggested poses brings it to 0.19" in w
    extra = tuple(s.pose for s in plan.suggestions[:2])
    after = plan_poses(
        spec.camera, spec.target, paper_protocol() + extra, pivot=spec.pivot, sigma_px=0.3,
        tip=spec.true_tip,
    )  # fmt: skip
    assert np.max(np.abs(after.tip_bias) / after.crlb_tip_std) <= BIAS_LIMIT


def test_the_plan_command_prints_the_bias_and_takes_a_tip(tmp_path, capsys):
    import argparse

    from lightpen.camera import save_camera
    from lightpen.cli import plan_command

    save_camera(_far(0.3).camera, tmp_path / "camera.yaml")
    parser = argparse.ArgumentParser(prog="lightpen")
    plan_command.add_parser(parser.add_subparsers())
    argv = ["plan", "--camera", str(tmp_path / "camera.yaml"), "--target", "paper-table1",
            "--preset", "paper-protocol", "--pivot", "-16.319", "280.036", "1931.738",
            "--sigma-px", "0.3", "--suggest", "0"]  # fmt: skip
    args = parser.parse_args([*argv, "--tip", "-19.271", "-0.234", "-0.967"])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "bias       x -0.0364 mm (0.40 std)" in out
    assert "warning    the calibrated tip will be biased by 0.40 of its std on x" in out
    args = parser.parse_args([*argv, "--tip", "nan", "0", "0"])
    with pytest.raises(InputError, match="--tip"):
        args.func(args)


def test_more_images_of_the_same_poses_make_the_bias_over_the_std_worse():
    # each frame brings its own rotation: twice the frames, the std falls by sqrt(2), the bias
    # by much less (0.83 here), so their ratio grows (0.37 -> 0.43 on x)
    once = _plan(0.3)
    spec = _far(0.3)
    twice = plan_poses(
        spec.camera, spec.target, spec.poses + spec.poses, pivot=spec.pivot, sigma_px=0.3,
        tip=spec.true_tip, base_rotation=spec.base_rotation,
    )  # fmt: skip
    np.testing.assert_allclose(twice.crlb_tip_std, once.crlb_tip_std / np.sqrt(2), rtol=1e-6)
    assert 0.75 < twice.tip_bias[0] / once.tip_bias[0] < 0.9
    ratio = [abs(p.tip_bias[0]) / p.crlb_tip_std[0] for p in (once, twice)]
    assert ratio[1] > 1.1 * ratio[0]
