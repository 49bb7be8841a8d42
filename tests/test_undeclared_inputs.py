"""Two-step, ref8 and pivot propagate what the files declare (the target's ``led_std``, the
camera's ``intrinsics_std``) into a total std and budget (:mod:`lightpen.calibrate.declared_inputs`)
instead of reporting the image noise's std alone with a warning: on a real pen (the built-in
example, ``lightpen demo --points``) they were 4-5 of that std off the truth."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import lightpen.calibrate.pnp_pivot as pnp_pivot
import lightpen.calibrate.two_step as two_step
from lightpen.calibrate import METHODS, calibrate
from lightpen.calibrate.declared_inputs import _moved_frames
from lightpen.observations import Frame
from lightpen.simulate.imperfect import REALISTIC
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
