"""The Monte-Carlo propagation of ref8's and two-step's std (``TwoStepOptions.mc_draws``), against
the simulator's truth; off by default (the linear law is the more honest of the two on the
benchmarks' setups: docs/benchmarks/method-honesty.md)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lightpen.calibrate import METHODS
from lightpen.calibrate import two_step as ts
from lightpen.calibrate.two_step import TwoStepOptions
from lightpen.errors import InputError
from lightpen.model.prepare import prepare_frames
from lightpen.observations import Frame
from lightpen.simulate import preset, simulate_session


@pytest.fixture(scope="module")
def experiment():
    """A paper-experiment session, files exact (seed 3)."""
    rng = np.random.default_rng(3)
    spec = preset("paper-experiment", rng)
    return spec, simulate_session(spec, rng)


def _spread_at_truth(spec, session, names, copies: int = 100) -> np.ndarray:
    """ref8's LM (dz free, as the method's) over ``copies`` draws of the simulator's centring
    noise at the session's exact image points: the std of the tip's x, y, mm (the truth)."""
    exact = [
        Frame(f.name, np.where(np.isfinite(f.points), session.truth.points[k], np.nan), f.group)
        for k, f in enumerate(session.frames)
    ]
    prepared, _ = prepare_frames(spec.camera, exact, spec.target)
    g1 = [f for f in prepared if f.name in names]
    xy = spec.target.leds[:, :2] - spec.target.tip[:2]
    x0 = np.r_[0.0, 0.0, 0.0, ts.planar_poses(g1[:1], xy, (0, 0), "homography")[0].t]
    x = ts.invariance_solve([g1], xy, x0, True, max_iter=50)[0]
    sd = spec.pixel_noise / spec.camera.pixel_scale()
    rng = np.random.default_rng(7)
    sets = [
        [dataclasses.replace(f, xn=f.xn + sd * rng.standard_normal(f.xn.shape)) for f in g1]
        for _ in range(copies)
    ]
    return ts.invariance_solve(sets, xy, x, True)[:, :2].std(axis=0)


def test_the_draws_spread_against_the_truth(experiment):
    """With ``mc_draws`` ref8's image-noise std is the spread of its own LM rerun on draws at
    its estimate. Against the same LM's spread over 100 draws of the simulator's noise at the
    truth on this session: x within 25 % (0.96 here), as the linear law's x and y (1.02, 0.90;
    a 100-draw std has a 7 % sampling error); y over-stated, 1.23 (the reason the draws are not
    the default): the estimate's frames carry the session's noise once, each draw adds it again,
    and y, in part a product of a frame's roll and depth noise, takes it twice."""
    spec, s = experiment
    mc = METHODS["ref8"](spec.camera, spec.target, s.frames, TwoStepOptions(mc_draws=100))
    lin = METHODS["ref8"](spec.camera, spec.target, s.frames)
    truth = _spread_at_truth(spec, s, set(mc.frames_used))
    assert abs(mc.tip_std[0] / truth[0] - 1) < 0.25, mc.tip_std[:2] / truth
    assert 1.1 < mc.tip_std[1] / truth[1] < 1.6, mc.tip_std[:2] / truth
    assert np.all(np.abs(lin.tip_std[:2] / truth - 1) < 0.25), lin.tip_std[:2] / truth
    assert np.array_equal(mc.tip, lin.tip, equal_nan=True)  # the estimate is not touched
    words = mc.details.budget[0]["input_std"]
    assert "Monte-Carlo" in words and "100 draws" in words


def test_two_step_draws_beside_its_linear_law(experiment):
    """two-step's image-noise std by draws beside its linear law on the same session: x and z
    within 25 % (0.98, 1.07 here), y 1.36 of it (the same second-order product as ref8's)."""
    spec, s = experiment
    mc = METHODS["two-step"](spec.camera, spec.target, s.frames, TwoStepOptions(mc_draws=100))
    lin = METHODS["two-step"](spec.camera, spec.target, s.frames)
    ratio = mc.tip_std / lin.tip_std
    assert np.all(np.abs(ratio[[0, 2]] - 1) < 0.25) and 1.1 < ratio[1] < 1.6, ratio
    assert np.array_equal(mc.tip, lin.tip)


def test_the_draws_are_seeded(experiment):
    """The same seed gives the same std (a calibration is a function of its files); another
    seed another std, within the draws' sampling error."""
    spec, s = experiment
    a, b, c = (
        METHODS["ref8"](spec.camera, spec.target, s.frames, TwoStepOptions(mc_draws=20, mc_rng=k))
        for k in (0, 0, 1)
    )
    assert np.array_equal(a.tip_std, b.tip_std, equal_nan=True)
    assert not np.array_equal(a.tip_std[:2], c.tip_std[:2])


@pytest.mark.parametrize("draws", [1, -3, 2.5, True])
def test_mc_draws_is_checked(draws):
    with pytest.raises(InputError, match="mc_draws"):
        TwoStepOptions(mc_draws=draws)
