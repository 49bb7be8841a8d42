"""The image noise's covariance of a position-invariance fit (two-step's step 1, ref8's LM).

The fit's unknowns X = (dx, dy, [dz,] x0, y0, z0) zero its gradient g = sum_k J_k^T r_k (J_k
the Jacobian of frame k's residuals r_k, its position less the pivot). Moved image points of
frame k move its gradient by B_k = d(J_k^T r_k) / d(points); the estimate moves by
-H^-1 B_k d(points), with H the Hessian of the sum of squares, so the covariance is the
sandwich H^-1 (sum_k sigma^2 B_k B_k^T) H^-1.

The Gauss-Newton sandwich (J^T J)^-1 (sum_k J_k^T C_k J_k) (J^T J)^-1, with C_k the covariance of
frame k's position, leaves out the Jacobian's own move (dJ_k^T r_k) and the residuals'
curvature in H. Both are first order in the noise where the residuals are not small: on the
paper's bar at 1900 mm the frames' depths scatter by about 1 mm about the pivot, and the
direction the LEDs' shift dy moves a frame's position (the target's y axis in the camera) is
the bar's roll, which a homography of LEDs within 5 mm of one line reads poorly (worst where
the LEDs off the line are missing). A roll error turns the frame's depth residual into the
gradient's dy component: on far session 2 of ``benchmarks/method_honesty.py`` the Gauss-Newton
sandwich gave each frame's share of the tip's y std 3-10 times too small against Monte-Carlo
copies of its noise (the session's other frames exact), the full one 0.95-1.10 of it.
"""

from __future__ import annotations

import numpy as np

from ..model.prepare import PreparedFrame
from .two_step import FD_STEP, SHIFT_STEP_MM, homography_poses

__all__ = ["invariance_noise_cov"]

HESSIAN_STEP_MM = 1e-2
"""Central-difference step of the unknowns (mm) for the Hessian: the gradient is quadratic in
dz and linear in the pivot, and smooth in the shift (the homography's position is linear in it
to 1e-5 relative)."""


def _gradients(frames: list, xn: list, leds_xy: np.ndarray, x: np.ndarray, with_dz: bool):
    """Each frame's gradient J_k^T r_k at ``x`` with its image points ``xn``.

    Parameters
    ----------
    frames : list of PreparedFrame
        P frames (repeats allowed: one per image-point variant).
    xn : list of ndarray of shape (M_k, 2)
        Their normalized image points.
    leds_xy : ndarray of shape (N, 2)
    x : ndarray of shape (n,)
        (dx, dy, [dz,] x0, y0, z0).
    with_dz : bool

    Returns
    -------
    g : ndarray of shape (P, n)
    J : ndarray of shape (P, 3, n)
        Each frame's Jacobian of its residuals.
    """
    h = SHIFT_STEP_MM
    shifts = x[:2] + np.array([[0.0, 0.0], [h, 0.0], [-h, 0.0], [0.0, h], [0.0, -h]])
    P = len(frames)
    xy = [leds_xy[f.index] + s for s in shifts for f in frames]
    poses = homography_poses(xy, list(xn) * len(shifts))
    t = np.array([p.t for p in poses]).reshape(len(shifts), P, 3)
    normal = np.array([p.R[:, 2] for p in poses]).reshape(len(shifts), P, 3)
    dz = x[2] if with_dz else 0.0
    pos = t - dz * normal
    r = pos[0] - x[-3:]
    cols = [(pos[1] - pos[2]) / (2 * h), (pos[3] - pos[4]) / (2 * h)]
    if with_dz:
        cols.append(-normal[0])
    J = np.concatenate([np.stack(cols, axis=-1), np.broadcast_to(-np.eye(3), (P, 3, 3))], axis=-1)
    return np.einsum("pin,pi->pn", J, r), J


def invariance_noise_cov(
    frames: list[PreparedFrame],
    leds_xy: np.ndarray,
    x: np.ndarray,
    with_dz: bool,
    sigma2: float,
    position_cov: np.ndarray | None = None,
) -> np.ndarray:
    """The image noise's covariance of a position-invariance fit's unknowns, full sandwich.

    Parameters
    ----------
    frames : list of PreparedFrame
        The fit's frames (K).
    leds_xy : ndarray of shape (N, 2)
        The LEDs in the plane, relative to the nominal tip, mm (the file's: ``x`` shifts them).
    x : ndarray of shape (5,) or (6,)
        The estimate (dx, dy, [dz,] x0, y0, z0), mm.
    with_dz : bool
        Whether ``x`` holds dz (ref8).
    sigma2 : float
        The image noise's variance per normalized image coordinate.
    position_cov : ndarray of shape (K, 3, 3), optional
        A further covariance of each frame's position that the image points do not carry
        (two-step's residual tilt of group 1), propagated through J_k.

    Returns
    -------
    ndarray of shape (n, n)
        Infinite rows and columns for unknowns the Hessian does not determine.
    """
    x = np.asarray(x, dtype=np.float64)
    n = x.size
    g0, J = _gradients(frames, [f.xn for f in frames], leds_xy, x, with_dz)
    H = np.zeros((n, n))
    for j in range(n):
        e = np.zeros(n)
        e[j] = HESSIAN_STEP_MM
        gp = _gradients(frames, [f.xn for f in frames], leds_xy, x + e, with_dz)[0].sum(axis=0)
        gm = _gradients(frames, [f.xn for f in frames], leds_xy, x - e, with_dz)[0].sum(axis=0)
        H[:, j] = (gp - gm) / (2 * HESSIAN_STEP_MM)
    H = 0.5 * (H + H.T)
    meat = np.zeros((n, n))
    variants, owners = [], []
    for k, f in enumerate(frames):
        steps = FD_STEP * np.eye(f.xn.size)
        variants += [f.xn + s.reshape(-1, 2) for s in steps]
        variants += [f.xn - s.reshape(-1, 2) for s in steps]
        owners += [k] * (2 * f.xn.size)
    g, _ = _gradients([frames[k] for k in owners], variants, leds_xy, x, with_dz)
    start = 0
    for k, f in enumerate(frames):
        m = f.xn.size
        B = (g[start : start + m] - g[start + m : start + 2 * m]).T / (2 * FD_STEP)
        meat += sigma2 * B @ B.T
        if position_cov is not None:
            meat += J[k].T @ position_cov[k] @ J[k]
        start += 2 * m
    return _sandwich(H, meat)


def _sandwich(H: np.ndarray, meat: np.ndarray) -> np.ndarray:
    """H^-1 meat H^-1 on the scaled Hessian; unknowns in its null space (or where it is not
    positive definite: no minimum along them) get infinite variance."""
    d = np.sqrt(np.abs(np.diag(H)))
    d[d == 0] = 1.0
    Hs = H / np.outer(d, d)
    w, V = np.linalg.eigh(Hs)
    keep = w > w.max() * 1e-10
    inv = (V[:, keep] / w[keep]) @ V[:, keep].T
    cov = inv @ (meat / np.outer(d, d)) @ inv / np.outer(d, d)
    null = V[:, ~keep]
    bad = np.any(np.abs(null) > 1e-6, axis=1) if null.size else np.zeros(H.shape[0], bool)
    cov[bad, :] = np.inf
    cov[:, bad] = np.inf
    return cov
