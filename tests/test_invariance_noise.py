"""The image noise's covariance of the position-invariance fits (ref8's LM, two-step's step 1)
against Monte-Carlo copies of the noise on the simulator's exact image points
(:mod:`lightpen.calibrate.two_step_noise`)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.optimize import least_squares

from lightpen.calibrate import ref8, two_step
from lightpen.model.prepare import prepare_frames
from lightpen.observations import Frame
from lightpen.simulate import preset, simulate_session
from lightpen.simulate.imperfect import REALISTIC, imperfect_spec


@pytest.fixture(scope="module")
def far_exact():
    """Far session 2 of ``benchmarks/conditional_coverage.py --setup far`` (the paper's bar at
    1900 mm, 8 % of the LEDs missing, the layout 0.02 mm off its file): group 1's frames with
    their image points exact (no centring noise; the real layout's residuals stay), the file's
    LEDs, and ref8's LM solved on them."""
    rng = np.random.default_rng(2)
    spec = dataclasses.replace(preset("paper-experiment", rng), pixel_noise=0.15, drop_prob=0.08)
    spec = imperfect_spec(spec, REALISTIC, rng)
    s = simulate_session(spec, rng)
    exact = [
        Frame(f.name, np.where(np.isfinite(f.points), s.truth.points[k], np.nan), f.group)
        for k, f in enumerate(s.frames)
    ]
    prepared, _ = prepare_frames(spec.camera, exact, spec.target)
    g1 = [f for f in prepared if f.group == 1]
    xy = spec.target.leds[:, :2] - spec.target.tip[:2]
    start = np.r_[0.0, 0.0, 0.0, two_step.planar_poses(g1[:1], xy, (0, 0), "homography")[0].t]

    def residuals(X):
        return (ref8._positions(g1, xy, X, "homography")[0] - X[3:]).ravel()

    sol = least_squares(
        residuals, start, method="lm", x_scale="jac", xtol=1e-15, ftol=1e-15, gtol=1e-15
    )
    return g1, xy, sol


def test_ref8_image_noise_holds_on_the_bar_at_a_distance(far_exact):
    """ref8's y was 1.10 of its total std on the far sessions (92.5 % covered). Its image-noise
    covariance was the Gauss-Newton sandwich of each frame's position's covariance: it leaves
    out the Jacobian's own move, which the frames' depth residuals (about 1 mm here, the real
    layout's) turn into a first-order term through each homography's roll about the bar. At
    these exact points with 120 copies of the pooled noise (0.115 px) the LM's y spreads by
    0.52 mm: the Gauss-Newton sandwich said 0.11 mm (x0.22), the full one 0.46 mm. Bounds:
    y within 25 % of the Monte-Carlo spread (its own sampling error 6.5 %), x within 40 %."""
    g1, xy, sol = far_exact
    cov = ref8._noise_cov(g1, xy, sol, "homography")
    sigma2, _ = two_step.image_noise_var(g1, xy, sol.x[:2], "homography")
    rng = np.random.default_rng(0)
    sd = np.sqrt(sigma2)
    copies = [
        [dataclasses.replace(f, xn=f.xn + sd * rng.standard_normal(f.xn.shape)) for f in g1]
        for _ in range(120)
    ]
    X = two_step.invariance_solve(copies, xy, sol.x, True)
    spread = X[:, :2].std(axis=0, ddof=1)  # mm
    ratio = np.sqrt(np.diag(cov)[:2]) / spread
    assert 0.75 < ratio[1] < 1.25, (ratio, spread)
    assert 0.6 < ratio[0] < 1.4, (ratio, spread)
