"""Pose of the target in one frame: ``target2camera`` (R, t) with X_cam = R X_target + t.

Two solvers, both on undistorted, normalized image points (see :meth:`Camera.normalize`) and on
any subset of at least 4 seen LEDs:

* :func:`homography_pose`, the paper's planar solution, eqs (2)-(4): a homography with a33 = 1 by
  linear least squares, then T from the first column's norm and a rotation by orthonormalizing.
* :func:`pnp_pose`, OpenCV's IPPE (made for planar targets) refined by Levenberg-Marquardt.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = [
    "Pose",
    "homography_pose",
    "pnp_pose",
    "pnp_candidates",
    "in_general_position",
    "MIN_LEDS",
]

MIN_LEDS = 4


@dataclass(frozen=True)
class Pose:
    """A target2camera pose.

    Parameters
    ----------
    R : ndarray of shape (3, 3)
    t : ndarray of shape (3,)
        Position of the target-frame origin in the camera frame, mm.
    rms : float
        RMS reprojection error in normalized image units (multiply by f for pixels); for
        :func:`homography_pose` that of the homography itself, the paper's model.
    """

    R: np.ndarray
    t: np.ndarray
    rms: float = float("nan")

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Map target-frame points of shape (N, 3) to the camera frame."""
        return np.asarray(points) @ self.R.T + self.t


def _reproj_rms(R, t, obj, xn) -> float:
    P = obj @ R.T + t
    d = P[:, :2] / P[:, 2:3] - xn
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def homography_pose(leds_xy: np.ndarray, xn: np.ndarray) -> Pose:
    """The paper's planar pose, eqs (2)-(4).

    Parameters
    ----------
    leds_xy : ndarray of shape (N, 2)
        LED coordinates in the target plane (z = 0), mm, N >= 4.
    xn : ndarray of shape (N, 2)
        Undistorted normalized image points (the paper's (U, V) / f).

    Returns
    -------
    Pose
        T = (T_x, T_y, T_z) of eq (4) and the rotation from the homography's columns,
        orthonormalized by SVD.
    """
    X, Y = leds_xy[:, 0], leds_xy[:, 1]
    U, V = xn[:, 0], xn[:, 1]
    n = len(X)
    A = np.zeros((2 * n, 8))
    A[0::2, 0], A[0::2, 1], A[0::2, 2] = X, Y, 1.0
    A[0::2, 6], A[0::2, 7] = -X * U, -Y * U
    A[1::2, 3], A[1::2, 4], A[1::2, 5] = X, Y, 1.0
    A[1::2, 6], A[1::2, 7] = -X * V, -Y * V
    b = np.empty(2 * n)
    b[0::2], b[1::2] = U, V
    # Column equilibration only conditions the solve; the least-squares solution (a33 = 1, the
    # paper's normalization) is unchanged by it.
    scale = np.linalg.norm(A, axis=0)
    scale[scale == 0] = 1.0
    a, *_ = np.linalg.lstsq(A / scale, b, rcond=None)
    a = a / scale
    a1, a2, a3, a4, a5, a6, a7, a8 = a
    # eq (4) with f = 1 (normalized coordinates)
    Tz = 1.0 / np.sqrt(a1 * a1 + a4 * a4 + a7 * a7)
    t = np.array([a3 * Tz, a6 * Tz, Tz])
    r1 = Tz * np.array([a1, a4, a7])
    r2 = Tz * np.array([a2, a5, a8])
    M = np.column_stack([r1, r2, np.cross(r1, r2)])
    Uo, _, Vt = np.linalg.svd(M)
    R = Uo @ np.diag([1.0, 1.0, np.linalg.det(Uo @ Vt)]) @ Vt
    H = np.append(a, 1.0).reshape(3, 3)
    proj = np.column_stack([leds_xy, np.ones(n)]) @ H.T
    d = proj[:, :2] / proj[:, 2:3] - xn
    return Pose(R, t, float(np.sqrt(np.mean(np.sum(d * d, axis=1)))))


def in_general_position(xy: np.ndarray, tol: float = 1e-6) -> bool:
    """True if the 2D points include 4 with no 3 collinear (a homography is then determined).

    That fails exactly when all points but at most one lie on one line, as for the paper's bar
    target when one of its two off-line LEDs is not seen.

    Parameters
    ----------
    xy : ndarray of shape (N, 2)
        Points in the target plane, mm.
    tol : float
        Distance from a line, relative to the point set's extent, counted as on it.
    """
    xy = np.asarray(xy, dtype=np.float64)
    n = len(xy)
    if n < 4:
        return False
    c = xy - xy.mean(axis=0)
    extent = float(np.abs(c).max()) or 1.0
    for i in range(n):
        for j in range(i + 1, n):
            d = c[j] - c[i]
            norm = np.hypot(*d)
            if norm == 0:
                continue
            dist = np.abs((c[:, 0] - c[i, 0]) * d[1] - (c[:, 1] - c[i, 1]) * d[0]) / norm
            if np.sum(dist <= tol * extent) >= n - 1:
                return False
    return True


_LM_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15)


def _is_coplanar(obj: np.ndarray) -> bool:
    c = obj - obj.mean(axis=0)
    s = np.linalg.svd(c, compute_uv=False)
    return bool(s[2] <= 1e-9 * max(s[0], 1.0))


def pnp_candidates(
    leds: np.ndarray, xn: np.ndarray, pixel_scale: float = 1e4, refine: bool = True
) -> list[Pose]:
    """All PnP solutions, each refined by Levenberg-Marquardt, best first.

    For a planar LED set these are IPPE's two solutions (one of them the mirror-flip that a
    nearly fronto-parallel planar target makes ambiguous); otherwise, or where IPPE finds none,
    SQPnP's one. IPPE goes through a homography, which the paper's bar does not determine when
    one of its two off-line LEDs is missing (6 collinear LEDs and 1 off the line), although the
    pose is determined.

    Parameters
    ----------
    leds : ndarray of shape (N, 3)
        LED coordinates in the target frame, mm, N >= 4.
    xn : ndarray of shape (N, 2)
        Undistorted normalized image points.
    pixel_scale : float
        Focal length (px) of the ideal camera the solve runs in. OpenCV's LM refinement stops on
        absolute thresholds: run on normalized coordinates (residuals ~1e-5) it stops far short
        of the minimum (0.3 px RMS instead of 0.06 px on the paper's target), so the points are
        scaled to pixel-like units first. Any value near the camera's focal length works.
    refine : bool
        Refine each solution with OpenCV's LM (200 iterations: most of the cost). False for
        callers that refine the starts themselves, in raw pixels, for many frames at once.
    """
    obj = np.ascontiguousarray(leds, dtype=np.float64).reshape(-1, 1, 3)
    img = np.ascontiguousarray(xn * pixel_scale, dtype=np.float64).reshape(-1, 1, 2)
    K = np.diag([pixel_scale, pixel_scale, 1.0])
    rvecs: Sequence = ()
    tvecs: Sequence = ()
    flags = [cv2.SOLVEPNP_IPPE] if _is_coplanar(leds) else []
    for flag in flags + [cv2.SOLVEPNP_SQPNP]:
        try:
            _, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, img, K, None, flags=flag)
        except cv2.error:
            continue
        if len(rvecs):
            break
    out = []
    for rv, tv in zip(rvecs, tvecs):
        if refine:
            rv, tv = cv2.solvePnPRefineLM(obj, img, K, None, rv.copy(), tv.copy(), _LM_CRITERIA)
        R, _ = cv2.Rodrigues(rv)
        t = tv.ravel()
        if t[2] <= 0:
            continue
        out.append(Pose(R, t, _reproj_rms(R, t, leds, xn)))
    out.sort(key=lambda p: p.rms)
    return out


def pnp_pose(leds: np.ndarray, xn: np.ndarray, pixel_scale: float = 1e4) -> Pose | None:
    """The best refined PnP pose (see :func:`pnp_candidates`), or None if PnP fails."""
    c = pnp_candidates(leds, xn, pixel_scale)
    return c[0] if c else None
