"""Does a linear propagation of the image noise hold for the homography methods' tip? Against
Monte-Carlo copies of the noise at one session's own poses.

ref8's LM and two-step's step 1 fit the frames' homography positions to one pivot (the
position-invariance least squares, :func:`lightpen.calibrate.two_step.invariance_solve`). Their
image-noise std is a sandwich propagation at the session's data and estimate. This takes one
session of a setup of ``method_honesty.py`` (as ``conditional_coverage.py`` draws it:
``default_rng(seed)``), its group-1 frames with their image points exact (the real layout
kept: its residuals stay), and prints for (dx, dy), the LEDs' shift, i.e. minus the tip's x, y:

- **spread**: the LM's std over ``--copies`` Monte-Carlo copies of the setup's centring noise
  added to the exact points (the truth, for the session's poses and real layout);
- **Gauss-Newton at exact / full at exact**: the two propagations at the exact points, over that
  spread: the Gauss-Newton sandwich of each frame's position's covariance (what ref8 and
  two-step report) and the full sandwich (the Hessian of the sum of squares and each frame's
  move of the gradient, the Jacobian's own move dJ^T r included);
- **Gauss-Newton at copies / full at copies**: the RMS of the same over the first ``--at``
  copies (each at its own data and estimate, as a user's session has them), over the spread;
- per frame (``--frames``): its LEDs seen, and its own share of the spread (the noise on that
  frame alone, the others exact) against the two propagations at the exact points;
- with ``--weighted``, the same least squares weighted by each frame's position covariance
  (each residual whitened by the inverse of its Cholesky factor, the covariance propagated
  from the noise through the frame's homography at the copy's own data and unweighted
  estimate): its spread, its mean less its value at the exact points (the noise's bias), its
  Gauss-Newton sandwich (J^T W J)^-1 at the copies over the spread, and the RMS and coverage
  at -/+ 1.96 of each copy's error (about the exact points' value) over that sandwich.

The noise is the setup's own (``--noise`` overrides it, px); the propagations use it too (not
the pooled residuals: this is the propagation alone, not the noise's estimate). Over N copies a
std has a sampling error of about 1 / sqrt(2 N) (5 % at 200).

Usage::

    .venv/bin/python benchmarks/invariance_linearisation.py [--setup far] [--seed 2]
        [--method ref8] [--copies 200] [--at 20] [--frames] [--weighted]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from conditional_coverage import IMPERFECTIONS, session_of  # noqa: E402
from lightpen.calibrate import two_step as ts  # noqa: E402
from lightpen.model.prepare import prepare_frames  # noqa: E402
from lightpen.observations import Frame  # noqa: E402

HESSIAN_STEP_MM = 1e-2
"""Central-difference step of the unknowns (mm) for the full sandwich's Hessian."""


def _gradients(frames, xn, leds_xy, x, with_dz):
    """Each frame's gradient J_k^T r_k (P, n), Jacobian J_k (P, 3, n) at ``x``, points ``xn``."""
    h = ts.SHIFT_STEP_MM
    shifts = x[:2] + np.array([[0.0, 0.0], [h, 0.0], [-h, 0.0], [0.0, h], [0.0, -h]])
    P = len(frames)
    xy = [leds_xy[f.index] + s for s in shifts for f in frames]
    poses = ts.homography_poses(xy, list(xn) * len(shifts))
    t = np.array([p.t for p in poses]).reshape(len(shifts), P, 3)
    normal = np.array([p.R[:, 2] for p in poses]).reshape(len(shifts), P, 3)
    pos = t - (x[2] if with_dz else 0.0) * normal
    r = pos[0] - x[-3:]
    cols = [(pos[1] - pos[2]) / (2 * h), (pos[3] - pos[4]) / (2 * h)]
    if with_dz:
        cols.append(-normal[0])
    J = np.concatenate([np.stack(cols, axis=-1), np.broadcast_to(-np.eye(3), (P, 3, 3))], -1)
    return np.einsum("pin,pi->pn", J, r), J


def _influences(frames, leds_xy, x, with_dz):
    """Per frame, the move of the fit's gradient per unit move of its image points: the full
    one B_k (n, 2 M_k) and the Gauss-Newton one J_k^T G_k; and the two Hessians (n, n)."""
    n, xn = x.size, [f.xn for f in frames]
    _, J = _gradients(frames, xn, leds_xy, x, with_dz)
    H = np.zeros((n, n))
    for j in range(n):
        e = HESSIAN_STEP_MM * np.eye(n)[j]
        plus = _gradients(frames, xn, leds_xy, x + e, with_dz)[0].sum(axis=0)
        minus = _gradients(frames, xn, leds_xy, x - e, with_dz)[0].sum(axis=0)
        H[:, j] = (plus - minus) / (2 * HESSIAN_STEP_MM)
    full, gn = [], []
    dz = x[2] if with_dz else 0.0
    for k, f in enumerate(frames):
        steps = ts.FD_STEP * np.eye(f.xn.size)
        variants = [f.xn + s.reshape(-1, 2) for s in steps] + [
            f.xn - s.reshape(-1, 2) for s in steps
        ]
        g, _ = _gradients([f] * len(variants), variants, leds_xy, x, with_dz)
        m = f.xn.size
        full.append((g[:m] - g[m:]).T / (2 * ts.FD_STEP))
        G = ts._frame_gradient(f, leds_xy + x[:2], "homography", lambda p: p.t - dz * p.R[:, 2])
        gn.append(J[k].T @ G)
    JtJ = np.einsum("kin,kil->nl", J, J)
    return full, gn, 0.5 * (H + H.T), JtJ


def _std(B_list, H, sigma2, which=None) -> np.ndarray:
    """The (dx, dy) std of the sandwich H^-1 (sigma2 sum_k B_k B_k^T) H^-1 (frames ``which``)."""
    which = range(len(B_list)) if which is None else which
    meat = sigma2 * sum(B_list[k] @ B_list[k].T for k in which)
    Hi = np.linalg.pinv(H, rcond=1e-12, hermitian=True)
    return np.sqrt(np.abs(np.diag(Hi @ meat @ Hi))[:2])


def _weighted(frames, leds_xy, x, with_dz, sd):
    """The least squares weighted by each frame's position covariance at ``frames``' own data,
    from the unweighted estimate ``x``: the estimate and its Gauss-Newton (dx, dy) std."""
    x = ts.invariance_solve([frames], leds_xy, x, with_dz, tol=1e-12, max_iter=50)[0]
    dz = x[2] if with_dz else 0.0
    C = np.array([
        sd**2 * G @ G.T
        for G in (ts._frame_gradient(f, leds_xy + x[:2], "homography",
                                     lambda p: p.t - dz * p.R[:, 2]) for f in frames)
    ])  # fmt: skip
    A = np.linalg.inv(np.linalg.cholesky(C))
    xw = ts.invariance_solve([frames], leds_xy, x, with_dz, tol=1e-12, max_iter=50, weights=A)[0]
    _, J = _gradients(frames, [f.xn for f in frames], leds_xy, xw, with_dz)
    AJ = A @ J
    H = np.einsum("kin,kil->nl", AJ, AJ)
    cov = np.linalg.pinv(H, rcond=1e-12, hermitian=True)
    return xw, np.sqrt(np.abs(np.diag(cov))[:2])


def _copies(frames, sd, n, rng, only=None):
    return [
        [
            dataclasses.replace(f, xn=f.xn + sd * rng.standard_normal(f.xn.shape))
            if only is None or k == only
            else f
            for k, f in enumerate(frames)
        ]
        for _ in range(n)
    ]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--setup", default="far", choices=sorted(IMPERFECTIONS))
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--method", default="ref8", choices=("ref8", "two-step"))
    ap.add_argument("--copies", type=int, default=200, help="Monte-Carlo copies of the noise")
    ap.add_argument("--at", type=int, default=20, help="copies the propagations are run at")
    ap.add_argument("--noise", type=float, default=None, help="centring noise, px")
    ap.add_argument("--frames", action="store_true", help="each frame's own share too")
    ap.add_argument("--weighted", action="store_true",
                    help="the least squares weighted by each frame's covariance too")  # fmt: skip
    a = ap.parse_args(argv)
    if a.copies < 2 or not 1 <= a.at <= a.copies:
        ap.error("--copies must be at least 2 and --at between 1 and --copies")
    t0 = time.perf_counter()
    s = session_of(a.setup, a.seed)
    cam, target = s.spec.camera, s.spec.target
    exact = [
        Frame(f.name, np.where(np.isfinite(f.points), s.truth.points[k], np.nan), f.group)
        for k, f in enumerate(s.frames)
    ]
    prepared, _ = prepare_frames(cam, exact, target)
    g1 = [f for f in prepared if f.group == 1] or prepared
    xy = target.leds[:, :2] - target.tip[:2]
    with_dz = a.method == "ref8"
    first = ts.planar_poses(g1[:1], xy, (0, 0), "homography")[0].t
    x = np.r_[0.0, 0.0, [0.0] * with_dz, first]
    for _ in range(2):
        x = ts.invariance_solve([g1], xy, x, with_dz, tol=1e-12, max_iter=50)[0]
    px = s.spec.pixel_noise if a.noise is None else a.noise
    sd = px / cam.pixel_scale()
    rng = np.random.default_rng([a.seed, 1])
    sets = _copies(g1, sd, a.copies, rng)
    X = ts.invariance_solve(sets, xy, x, with_dz, tol=1e-12, max_iter=50)
    spread = X[:, :2].std(axis=0, ddof=1)
    full, gn, H, JtJ = _influences(g1, xy, x, with_dz)
    at = np.array(
        [
            np.concatenate([_std(b, h, sd**2), _std(g, j, sd**2)])
            for b, g, h, j in (_influences(d, xy, xk, with_dz) for d, xk in zip(sets, X[: a.at]))
        ]
    )
    rms = np.sqrt(np.mean(at**2, axis=0))
    print(f"## {a.setup} session {a.seed}, {a.method}'s LM over {len(g1)} group-1 frames, "
          f"{px:g} px, {a.copies} copies (propagations at the first {a.at})")  # fmt: skip
    print(f"{'':<28}{'dx':>9}{'dy':>9}")
    print(f"{'spread, mm':<28}{spread[0]:>9.4f}{spread[1]:>9.4f}")
    for name, v in (
        ("Gauss-Newton at exact", _std(gn, JtJ, sd**2) / spread),
        ("full at exact", _std(full, H, sd**2) / spread),
        ("Gauss-Newton at copies", rms[2:] / spread),
        ("full at copies", rms[:2] / spread),
    ):
        print(f"{name + ' / spread':<28}{v[0]:>9.2f}{v[1]:>9.2f}")
    if a.weighted:
        xw0 = _weighted(g1, xy, x, with_dz, sd)[0]
        W = [_weighted(d, xy, xk, with_dz, sd) for d, xk in zip(sets, X)]
        XW, SW = np.array([w[0][:2] for w in W]), np.array([w[1] for w in W])
        wspread = XW.std(axis=0, ddof=1)
        z = (XW - xw0[:2]) / SW
        rows = (
            ("weighted: spread, mm", wspread, 4),
            ("weighted: mean - exact, mm", XW.mean(axis=0) - xw0[:2], 4),
            ("weighted GN / spread", np.sqrt(np.mean(SW**2, axis=0)) / wspread, 2),
            ("weighted: RMS error/GN", np.sqrt(np.mean(z**2, axis=0)), 2),
            ("weighted: covered, %", 100 * np.mean(np.abs(z) <= 1.959964, axis=0), 1),
        )
        for name, v, d in rows:
            print(f"{name:<28}{v[0]:>9.{d}f}{v[1]:>9.{d}f}")
    if a.frames:
        print(f"{'frame':<10}{'LEDs':>5}{'own dy spread':>15}{'GN / it':>9}{'full / it':>10}")
        for k, f in enumerate(g1):
            Xk = ts.invariance_solve(_copies(g1, sd, a.copies, rng, only=k), xy, x, with_dz,
                                     tol=1e-12, max_iter=50)  # fmt: skip
            own = Xk[:, 1].std(ddof=1)
            print(f"{f.name:<10}{f.index.size:>5}{own:>15.4f}"
                  f"{_std(gn, JtJ, sd**2, [k])[1] / own:>9.2f}"
                  f"{_std(full, H, sd**2, [k])[1] / own:>10.2f}")  # fmt: skip
    print(f"({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
