"""Least-squares refinement of a target pose on undistorted normalized image points.

Identification verifies every hypothesis by a refined pose, many times per frame, so the
refinement must be cheap: :func:`refine_pose` is Levenberg-Marquardt with the analytic Jacobian
of the pinhole projection (rotation updates about the points' centroid), 2-4 iterations
from IPPE's solution or the last frame's pose. OpenCV's ``solvePnPRefineLM`` minimizes the same
sum of squares but takes 10-15 iterations of about 15 us each here (about 200 us per pose,
more than the rest of a frame's identification); hence this one, written by hand.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["refine_pose"]


def _project(X: np.ndarray, R: np.ndarray, t: np.ndarray):
    """Camera-frame points A = R X, 1 / depth of A + t, and the projections (K, 2)."""
    A = X @ R.T
    P = A + t
    iz = 1.0 / P[:, 2]
    return A, iz, P[:, :2] * iz[:, None]


def refine_pose(
    X: np.ndarray,
    xn: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    max_iter: int = 30,
    tol: float = 1e-8,
) -> tuple[np.ndarray, np.ndarray, float] | None:
    """Refine a target2camera pose by Levenberg-Marquardt on the reprojection error.

    Gauss-Newton steps while they lower the cost, Marquardt's damping (the normal matrix's
    diagonal times lambda) when they do not.

    Parameters
    ----------
    X : ndarray of shape (K, 3)
        Points in the target frame, K >= 3.
    xn : ndarray of shape (K, 2)
        Their undistorted normalized image points.
    R : ndarray of shape (3, 3)
    t : ndarray of shape (3,)
        Starting pose (all points in front of the camera).
    max_iter : int
        Most cost evaluations.
    tol : float
        Stop when the RMS residual is below this (normalized units: 1e-8 is about 1e-4 px),
        or a step lowers the cost by less than 1e-4 of itself (the RMS by 5e-5 of itself).

    Returns
    -------
    (R, t, cost) or None
        The refined pose and its sum of squared residuals (normalized units); None if a point is
        behind the camera at the start.
    """
    X = np.asarray(X, dtype=np.float64)
    xn = np.asarray(xn, dtype=np.float64)
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64).reshape(3)
    A, iz, proj = _project(X, R, t)
    if not iz.min() > 0:
        return None
    r = (proj - xn).ravel()
    cost = float(r @ r)
    K = len(X)
    floor = K * tol * tol
    J = np.empty((2 * K, 6))
    lam = 0.0
    fresh = True  # J is stale after each accepted step
    for _ in range(max_iter):
        if fresh:
            # d(x, y)/dP with P = A + t, and dP/dw = -[A - a]x for the update that rotates the
            # points about their centroid a (decoupled from the translation, well conditioned).
            a = A.mean(axis=0)
            x, y = proj[:, 0], proj[:, 1]
            ax, ay, az = (A - a).T
            c, d = -x * iz, -y * iz
            J[0::2, 0], J[0::2, 1], J[0::2, 2] = c * ay, iz * az - c * ax, -iz * ay
            J[0::2, 3], J[0::2, 4], J[0::2, 5] = iz, 0.0, c
            J[1::2, 0], J[1::2, 1], J[1::2, 2] = -iz * az + d * ay, -d * ax, iz * ax
            J[1::2, 3], J[1::2, 4], J[1::2, 5] = 0.0, iz, d
            JTJ = J.T @ J
            g = -(J.T @ r).reshape(6, 1)
            fresh = False
        M = JTJ.copy()
        M.flat[::7] *= 1.0 + lam
        ok, step = cv2.solve(M, g, flags=cv2.DECOMP_LU)
        if ok:
            step = step.ravel()
            E = cv2.Rodrigues(step[:3])[0]
            R2 = E @ R
            t2 = t + step[3:] + a - E @ a
            A2, iz2, proj2 = _project(X, R2, t2)
            r2 = (proj2 - xn).ravel()
            cost2 = float(r2 @ r2)
            if iz2.min() > 0 and cost2 <= cost:  # False for NaN
                done = cost - cost2 <= 1e-4 * cost or cost2 <= floor
                R, t, A, iz, proj, r, cost = R2, t2, A2, iz2, proj2, r2, cost2
                lam = 0.0 if lam < 1e-5 else lam / 10.0
                fresh = True
                if done:
                    break
                continue
        if lam > 1e8:
            break  # no step lowers the cost: at the minimum (to rounding)
        lam = 1e-3 if lam == 0.0 else 10.0 * lam
    return R, t, cost
