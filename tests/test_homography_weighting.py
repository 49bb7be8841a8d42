"""The position-invariance least squares weighted by each frame's position covariance
(:func:`lightpen.calibrate.two_step.invariance_solve` with ``weights``), the measurement behind
``benchmarks/invariance_linearisation.py --weighted``.

Unweighted (the paper's eq 6, what two-step's step 1 and ref8 fit), the frames' depths, read by
a homography far worse than their lateral positions, carry the tip's y on the paper's bar at
1900 mm through each frame's poorly seen roll about the bar (docs/benchmarks/method-honesty.md).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.optimize import least_squares

from lightpen.calibrate import two_step
from lightpen.model.prepare import prepare_frames
from lightpen.simulate import preset, simulate_session
from lightpen.simulate.imperfect import REALISTIC, imperfect_spec


def _far_group1(k: int):
    """``method_honesty.py``'s far session k (setup index 2: the paper's bar at 1900 mm, 0.15
    px, 8 % of the LEDs missing, a real pen), its group-1 frames with their image points exact
    (the real layout kept), the LEDs in the plane and the centring noise in normalized units."""
    rng = np.random.default_rng(np.random.SeedSequence([0, 2]).spawn(k + 1)[k])
    spec = dataclasses.replace(preset("paper-experiment", rng), pixel_noise=0.15, drop_prob=0.08)
    spec = imperfect_spec(spec, REALISTIC, rng)
    s = simulate_session(spec, rng)
    exact = [
        dataclasses.replace(f, points=np.where(np.isfinite(f.points), s.truth.points[i], np.nan))
        for i, f in enumerate(s.frames)
    ]
    prepared, _ = prepare_frames(spec.camera, exact, spec.target)
    xy = spec.target.leds[:, :2] - spec.target.tip[:2]
    g1 = [f for f in prepared if f.group == 1]
    return g1, xy, spec.pixel_noise / spec.camera.pixel_scale()


@pytest.fixture(scope="module")
def far():
    return _far_group1(31)


def _unweighted(frames, xy):
    start = np.r_[0.0, 0.0, two_step.planar_poses(frames[:1], xy, (0, 0), "homography")[0].t]
    return two_step.invariance_solve([frames], xy, start, False)[0]


def _whitening(frames, xy, x):
    """Each frame's A_k with A_k C_k A_k^T = I, C_k its foot's covariance (one noise variance)."""
    G = [two_step._frame_gradient(f, xy + x[:2], "homography", lambda p: p.t) for f in frames]
    return np.linalg.inv(np.linalg.cholesky(np.array([g @ g.T for g in G])))


def _whitened_residuals(frames, xy, A):
    def fun(X):
        T = np.array([p.t for p in two_step.planar_poses(frames, xy, X[:2], "homography")])
        return np.einsum("kij,kj->ki", A, T - X[2:]).ravel()

    return fun


def test_the_weighted_solve_is_the_whitened_least_squares(far):
    """Its solution is SciPy's least squares of the whitened residuals (to 1e-6 mm), and it
    differs from the unweighted one (by 0.03 mm in y here, at the exact points)."""
    g1, xy, _ = far
    x = _unweighted(g1, xy)
    A = _whitening(g1, xy, x)
    xw = two_step.invariance_solve([g1], xy, x, False, weights=A)[0]
    ref = least_squares(_whitened_residuals(g1, xy, A), x, method="lm", x_scale="jac",
                        xtol=1e-15, ftol=1e-15, gtol=1e-15).x  # fmt: skip
    assert np.allclose(xw, ref, atol=1e-6), (xw, ref)
    assert abs(xw[1] - x[1]) > 0.01, (xw, x)


def test_weighted_y_is_ten_times_as_precise_and_its_std_holds(far):
    """30 copies of the session's centring noise on its exact image points (the simulator's
    truth): the weighted fit's y spreads a tenth of the unweighted fit's or less, and its
    Gauss-Newton std (J^T W J)^-1 at each copy, the weights from the copy's own data, is its
    spread within 30 % (a 30-copy std has a 13 % sampling error)."""
    g1, xy, sd = far
    x0 = _unweighted(g1, xy)
    rng = np.random.default_rng(5)
    sets = [[dataclasses.replace(f, xn=f.xn + sd * rng.standard_normal(f.xn.shape)) for f in g1]
            for _ in range(30)]  # fmt: skip
    X = two_step.invariance_solve(sets, xy, x0, False)
    XW, std = [], []
    for d, x in zip(sets, X):
        A = _whitening(d, xy, x)
        xw = two_step.invariance_solve([d], xy, x, False, weights=A)[0]
        fun = _whitened_residuals(d, xy, A)
        J = np.column_stack([(fun(xw + h) - fun(xw - h)) / 2e-4 for h in 1e-4 * np.eye(5)])
        std.append(sd * np.sqrt(np.diag(np.linalg.inv(J.T @ J)))[:2])
        XW.append(xw[:2])
    spread = np.std(XW, axis=0, ddof=1)
    ratio = np.sqrt(np.mean(np.square(std), axis=0)) / spread
    assert np.all((ratio > 0.7) & (ratio < 1.3)), ratio
    assert spread[1] * 10 < X[:, 1].std(ddof=1), (spread, X[:, :2].std(axis=0))
