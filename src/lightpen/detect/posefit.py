"""Least-squares refinement of a target pose on undistorted normalized image points.

Identification verifies every hypothesis by a refined pose, many times per frame, so the
refinement must be cheap: :func:`refine_pose` is Levenberg-Marquardt on the rotation vector and
translation with the Jacobian from OpenCV's ``projectPoints`` (one call per step), the target's
points taken about their centroid (rotation and translation then decouple: 2-5 steps from
IPPE's solution or the last frame's pose). OpenCV's ``solvePnPRefineLM`` minimizes the same sum
of squares but takes 10-15 steps of about 15 us each here (about 200 us per pose, more than the
rest of a frame's identification); hence this loop, written by hand.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["refine_pose"]

_EYE = np.eye(3)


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
        the next Gauss-Newton step would move no point by more than this, or a step lowers the
        cost by less than 1e-4 of itself (the RMS by 5e-5 of itself). A Gauss-Newton step that
        moves no point by more than ``100 tol`` is the last one: taken without the cost
        evaluation that would confirm it.

    Returns
    -------
    (R, t, cost) or None
        The refined pose and its sum of squared residuals (normalized units); None if a point is
        behind the camera at the start.
    """
    X = np.asarray(X, dtype=np.float64)
    R = np.asarray(R, dtype=np.float64)
    c = X.sum(axis=0) / len(X)
    Xc = X - c
    obj = Xc.reshape(-1, 1, 3)
    target = np.asarray(xn, dtype=np.float64).reshape(-1)
    rv = cv2.Rodrigues(R)[0]
    tv = (np.asarray(t, dtype=np.float64).reshape(3) + R @ c).reshape(3, 1)
    if not (Xc @ R[2]).min() + tv[2, 0] > 0:
        return None
    proj, J = cv2.projectPoints(obj, rv, tv, _EYE, None)
    r = proj.reshape(-1) - target
    cost = float(r @ r)
    floor = len(X) * tol * tol
    lam = 0.0
    fresh = True  # the normal equations need (re)building after each accepted step
    for _ in range(max_iter):
        if fresh:
            Jp = J[:, :6]
            JTJ = Jp.T @ Jp
            g = -(Jp.T @ r).reshape(6, 1)
            fresh = False
        if lam == 0.0:
            M = JTJ
        else:
            M = JTJ.copy()
            M.flat[::7] *= 1.0 + lam
        ok, step = cv2.solve(M, g, flags=cv2.DECOMP_LU)
        if ok and lam == 0.0:
            move = float(np.abs(Jp @ step).max())
            if move <= tol:
                break  # the Gauss-Newton step would move no point by more than tol: converged
            if move <= 100.0 * tol:
                # So small a step lands on the minimum to second order in its size (1e-12 for
                # 1e-6): taken without evaluating it, its cost the linear model's.
                rv, tv = rv + step[:3], tv + step[3:]
                cost = max(cost - float(g.ravel() @ step.ravel()), 0.0)
                break
        if ok:
            rv2, tv2 = rv + step[:3], tv + step[3:]
            proj2, J2 = cv2.projectPoints(obj, rv2, tv2, _EYE, None)
            r2 = proj2.reshape(-1) - target
            cost2 = float(r2 @ r2)
            if cost2 <= cost:  # False for NaN
                done = cost - cost2 <= 1e-4 * cost or cost2 <= floor
                rv, tv, r, J, cost = rv2, tv2, r2, J2, cost2
                lam = 0.0 if lam < 1e-5 else lam / 10.0
                fresh = True
                if done:
                    break
                continue
        if lam > 1e8:
            break  # no step lowers the cost: at the minimum (to rounding)
        lam = 1e-3 if lam == 0.0 else 10.0 * lam
    R = cv2.Rodrigues(rv)[0]
    t = tv.reshape(3) - R @ c
    if not (X @ R[2]).min() + t[2] > 0:
        return None
    return R, t, cost
