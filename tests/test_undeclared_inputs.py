"""Two-step, ref8 and pivot propagate what the files declare (the target's ``led_std``, the
camera's ``intrinsics_std``) into a total std and budget (:mod:`lightpen.calibrate.declared_inputs`)
instead of reporting the image noise's std alone with a warning: on a real pen (the built-in
example, ``lightpen demo --points``) they were 4-5 of that std off the truth."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

import lightpen.calibrate.pnp_pivot as pnp_pivot
import lightpen.calibrate.two_step as two_step
from lightpen.calibrate import METHODS, calibrate
from lightpen.calibrate.declared_inputs import _moved_frames
from lightpen.camera import Camera
from lightpen.model.prepare import prepare_frames
from lightpen.observations import Frame
from lightpen.simulate import PoseSpec, SceneSpec, preset, simulate_session
from lightpen.simulate.imperfect import REALISTIC, imperfect_spec
from lightpen.target import Target
from lightpen.workflows.simulation import build_session

BASELINES = ("two-step", "ref8", "pivot")


@pytest.fixture(scope="module")
def real_pen():
    """The demo's session: the paper's experiment on a real pen (LEDs 0.02 mm off the target
    file, intrinsics off by a calibration's error, both declared), seed 0."""
    s = build_session("paper-experiment", 0, imperfections=REALISTIC)
    return s.spec.camera, s.spec.target, s.frames, s.truth.tip


@pytest.fixture(scope="module")
def results(real_pen):
    camera, target, frames, _ = real_pen
    return {m: METHODS[m](camera, target, frames) for m in BASELINES}  # (without the bound)


@pytest.mark.parametrize("method", BASELINES)
def test_a_real_pen_is_within_3_total_std(real_pen, results, method):
    """Before: two-step x 4.1 and z 3.5 std off, ref8 x 5.2, pivot 4.3-4.9 on every axis (the
    std of the image noise alone, 0.03-1.2 mm, beside layout errors that move the tip by 0.15
    mm to 5 mm)."""
    *_, truth = real_pen
    r = results[method]
    total = getattr(r.details, "tip_std_total", None)
    assert total is not None, f"{method} reports no total std"
    ok = r.observable
    assert ok[:2].all()
    z = np.abs(r.tip - truth)[ok] / np.asarray(total)[ok]
    assert np.all(z <= 3.0), f"{method}: error / total std {z}"
    assert np.all(np.asarray(total)[ok] >= r.tip_std[ok])


@pytest.mark.parametrize("method", BASELINES)
def test_the_budget_names_the_declared_inputs(results, method):
    r = results[method]
    items = {b["source"]: b for b in r.details.budget}
    assert list(items) == ["image noise", "LED layout", "camera intrinsics"]
    assert "0.02 mm per LED coordinate" in items["LED layout"]["input_std"]
    assert f"{method}'s tip's response" in items["LED layout"]["input_std"]
    assert "fx 3.15 px" in items["camera intrinsics"]["input_std"]
    assert "net of the declared inputs" in items["image noise"]["input_std"]
    # the total is the budget summed, and its image-noise item is the reported tip_std
    var = sum(np.asarray(b["tip_std"]) ** 2 for b in r.details.budget)
    ok = r.observable
    assert np.allclose(np.sqrt(var)[ok], np.asarray(r.details.tip_std_total)[ok], rtol=1e-9)
    assert np.allclose(np.asarray(items["image noise"]["tip_std"])[ok], r.tip_std[ok])
    assert not [w for w in r.warnings if "image noise's only" in w]
    assert r.to_json()["budget"][1]["source"] == "LED layout"


def test_nothing_declared_the_total_is_the_image_noise(real_pen):
    camera, target, frames, _ = real_pen
    camera = dataclasses.replace(camera, intrinsics_std=None)
    target = dataclasses.replace(target, led_std=None)
    r = calibrate("two-step", camera, target, frames)
    assert [b["source"] for b in r.details.budget] == ["image noise"]
    assert np.allclose(r.details.tip_std_total, r.tip_std)


def _captured(module, monkeypatch):
    """Record the response and frames each method hands to :func:`declared_budget`."""
    seen = {}
    real = module.declared_budget

    def spy(response, camera, target, prepared, poses, *args, **kwargs):
        seen.update(response=response, prepared=prepared, poses=poses)
        return real(response, camera, target, prepared, poses, *args, **kwargs)

    monkeypatch.setattr(module, "declared_budget", spy)
    return seen


@pytest.mark.parametrize(("method", "module"), [("two-step", two_step), ("pivot", pnp_pivot)])
def test_the_response_is_the_method_redone(real_pen, monkeypatch, method, module):
    """The linear response (one Newton step) to LED 3's height 0.01 mm off the file is what
    the method gives when run again from the start on the moved pixels, to 2 %. (Not ref8
    here: on these frames its z is not observed, and its LM's end along that flat direction
    moves x and y by more than the response.) The image noise's bias correction is left out
    (two-step's :func:`~lightpen.calibrate.two_step.noise_bias`): it scales with the noise
    the residuals show, which the moved LED changes too, by 5 % of this response on z."""
    axis = 2
    camera, target, frames, _ = real_pen
    monkeypatch.setattr(two_step, "NOISE_BIAS_PAIRS", 0)
    seen = _captured(module, monkeypatch)
    base = METHODS[method](camera, target, frames)
    first = dict(seen)  # (the run below records its own)
    moved = _moved_frames(camera, target.leds, first["prepared"], first["poses"], 2, axis, 0.01)
    by = {f.name: f for f in moved}
    again = []
    for f in frames:
        points = f.points.copy()
        if f.name in by:
            points[by[f.name].index] = by[f.name].uv
        again.append(Frame(f.name, points, f.group))
    full = METHODS[method](camera, target, again).tip - base.tip
    linear = first["response"](camera, moved)[0] - first["response"](camera, first["prepared"])[0]
    ok = base.observable
    assert np.linalg.norm(full[ok]) > 5e-5  # mm: a height the method sees
    assert np.allclose(linear[ok], full[ok], rtol=0.02, atol=0.02 * np.linalg.norm(full[ok]))


def _cross_session(seed: int, pixel_noise: float):
    """A 6-LED cross target on a wide-angle lens at 800 mm (benchmarks/method_honesty.py's
    ``cross``), poses without hand noise, the files exact."""
    K = np.array([[2400.0, 0, 639.5], [0, 2400.0, 511.5], [0, 0, 1]])
    camera = Camera(K, np.array([-0.25, 0.12, 0.0008, -0.0005, 0.0]), 1280, 1024)
    leds = [[60, 0, 0], [100, 0, 0], [140, 0, 0], [180, 0, 0], [120, -40, 0], [120, 40, 0]]
    poses = [PoseSpec(1, float(g), 0.0) for g in np.linspace(-35, 35, 15)]
    poses += [PoseSpec(2, 0.0, float(b)) for b in np.linspace(0, 30, 15)]
    spec = SceneSpec(
        camera=camera, target=Target("cross", np.array(leds, dtype=float)),
        true_tip=np.array([1.2, -0.6, -2.0]), pivot=np.array([5.0, 60.0, 800.0]),
        poses=tuple(poses), pixel_noise=pixel_noise,
    )  # fmt: skip
    rng = np.random.default_rng(seed)
    return spec, simulate_session(spec, rng)


def test_two_step_is_not_biased_by_the_image_noise():
    """The image noise biases the paper's step 1 on a 6-LED cross (each frame's tilt and depth
    noise correlated): x was 1.1 std off on average at 0.1 px (1000 Monte-Carlo copies of one
    session: +0.059 mm at a std of 0.055 mm). Over 6 sessions at 0.2 px the mean of x's
    error / std is within 1 of 0 (its own sampling std 0.41); before: 1.47."""
    z = []
    for seed in range(6):
        spec, s = _cross_session(seed, 0.2)
        r = two_step.calibrate_two_step(spec.camera, spec.target, s.frames)
        z.append((r.tip - s.truth.tip) / r.tip_std)
    assert abs(np.mean(z, axis=0)[0]) < 1.0, np.array(z)


def test_noise_bias_is_the_monte_carlo_bias():
    """The antithetic estimate of step 1's bias on the noise-free cross (64 pairs) is the bias
    of 400 noisy copies at 0.1 px (their mean, to 3 standard errors of the two: 0.011 mm)."""
    spec, s = _cross_session(0, 0.0)
    prepared, _ = prepare_frames(spec.camera, s.frames, spec.target)
    g1 = [f for f in prepared if f.group == 1]
    xy = spec.target.leds[:, :2] - spec.target.tip[:2]
    start = np.r_[0.0, 0.0, two_step.planar_poses(g1[:1], xy, (0, 0), "homography")[0].t]
    x0 = two_step.invariance_solve([g1], xy, start, with_dz=False)[0]
    assert np.allclose(x0[:2], [-1.2, 0.6], atol=1e-6)  # (the tip at minus the shift)

    def solve(sets):
        return two_step.invariance_solve(sets, xy, x0, with_dz=False)

    sd = 0.1 / 2400.0  # normalized units
    rng = np.random.default_rng(1)
    copies = [[dataclasses.replace(f, xn=f.xn + sd * rng.standard_normal(f.xn.shape))
               for f in g1] for _ in range(400)]  # fmt: skip
    X = solve(copies)
    mc, se = X.mean(axis=0) - x0, X.std(axis=0) / np.sqrt(len(X))
    assert abs(mc[0]) > 10 * se[0]  # a bias the estimate must find: -0.053 mm
    _, bias = two_step.noise_bias(solve, g1, sd**2, pairs=64)
    assert np.all(np.abs(bias[:2] - mc[:2]) < 3 * np.sqrt(2) * se[:2]), (bias, mc, se)


def test_ref8_z_is_refused_where_its_normals_are_noise():
    """Session 155 of benchmarks/method_honesty.py's experiment: the PnP poses' normals put
    their noise at 4.7 % of the tilt spread (z passed), the homographies' that ref8 fits with
    at 170 %; z was -0.15 mm against a true -0.97 at a total std of 0.12 mm (6.8 std off).
    Now z is refused (or within 3 total std)."""
    child = np.random.SeedSequence([0, 0]).spawn(200)[155]
    rng = np.random.default_rng(child)
    spec = imperfect_spec(preset("paper-experiment", rng), REALISTIC, rng)
    s = simulate_session(spec, rng)
    r = METHODS["ref8"](spec.camera, spec.target, s.frames)
    assert r.observable[:2].all()
    if r.observable[2]:
        assert abs(r.tip[2] - s.truth.tip[2]) <= 3 * r.details.tip_std_total[2]
    else:
        assert r.details.tilt_noise_share > 1.0  # (the homographies' normals: 1.7)
        assert any("z of the tip is not observable" in w for w in r.warnings)


def test_the_image_noise_is_not_taken_for_the_declared_inputs():
    """The files declare a real pen's std but are exact: the homographies' residuals are
    the image noise alone, and the image-noise part is what it is without the declaration.
    Before: x0.64 here (a direction of the layout the homographies absorb to first order
    responded with the residuals themselves, and was fitted out of them), and the cross's
    two-step was 1.3 of its std off on x and y."""
    spec, s = _cross_session(0, 0.1)
    declared_target = dataclasses.replace(spec.target, led_std=0.02)
    std = spec.camera.camera_matrix[[0, 1, 0, 1], [0, 1, 2, 2]] * [3e-4, 3e-4, 0, 0] + [0, 0, 1, 1]
    declared_camera = dataclasses.replace(spec.camera, intrinsics_std=std)
    plain = two_step.calibrate_two_step(spec.camera, spec.target, s.frames)
    declared = two_step.calibrate_two_step(declared_camera, declared_target, s.frames)
    ratio = declared.tip_std / plain.tip_std
    assert np.allclose(ratio, ratio[0]) and 0.93 < ratio[0] < 1.07, ratio


def test_ref8_image_noise_is_the_image_noise():
    """ref8's image-noise part was the frames' positions' own scatter about the pivot (which a
    layout 0.02 mm off barely fills) made net of the declared inputs by their share of the
    homographies' residuals (which it does fill): x0.54 on this session of the paper's
    experiment (seed 1, the layout off and declared), x0.29-0.61 over seeds 0-5; ref8's y was
    1.2-1.4 of its total std on the bar (docs/benchmarks/method-honesty.md). It is now each
    frame's position through its pose from the pooled image noise, net of the inputs in the
    same residuals (as two-step's step 1). The same poses and noise with the layout as the
    file says and nothing declared give the image noise's std with no input in the
    residuals: within 20 % of it (0.98, 0.95 here; 0.82-1.23 over seeds 0-3, the layout's
    share of 88 degrees of freedom subtracted on average)."""
    rng = np.random.default_rng(1)
    layout_only = dataclasses.replace(REALISTIC, focal_error=0.0, centre_error_px=0.0)
    spec = imperfect_spec(preset("paper-experiment", rng), layout_only, rng)
    same = copy.deepcopy(rng)
    real = simulate_session(spec, rng)
    exact = simulate_session(dataclasses.replace(spec, true_leds=None), same)
    assert np.allclose(np.nan_to_num(real.truth.rotations), np.nan_to_num(exact.truth.rotations))
    r = METHODS["ref8"](spec.camera, spec.target, real.frames)
    plain = METHODS["ref8"](
        spec.camera, dataclasses.replace(spec.target, led_std=None), exact.frames
    )
    ratio = r.tip_std[:2] / plain.tip_std[:2]
    assert np.all((ratio > 0.8) & (ratio < 1.2)), ratio
