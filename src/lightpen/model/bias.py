"""The second-order bias of the pivot bundle's maximum-likelihood fit (Box, 1971).

With Gaussian image noise of std sigma, the least-squares estimate of a nonlinear model is
biased by b = -1/2 (J^T J)^-1 J^T a to order sigma^2, where a_i = tr(C H_i) is the curvature of
residual i (its Hessian H_i) over the covariance C = sigma^2 (J^T J)^-1 of every unknown, each
frame's rotation included. The bias shrinks more slowly than the std as frames are added:
each frame brings its own rotation, whose uncertainty does not fall with the number of frames
(the incidental parameters of Neyman and Scott), while the tip's std does. Its ratio to the std
therefore grows with the number of frames, and with the image noise over the target's size in
the image.

It is a function of the geometry (the true tip, pivot and rotations) and the noise only. At the
truth it predicts the mean error of the fit (checked in ``tests/test_bias.py``); at a fit's own
estimate it does not, where the rotations' errors are large enough to change it
(``benchmarks/bias_at_estimate.py``): it is a planning figure
(:func:`lightpen.planning.plan_poses`), evaluated at the planned poses.

Written by hand: the Hessians are never formed; a_i is a sum of second differences of the
predictions along the columns of each frame's square root of C, the frame's own 3 + 6 unknowns.
"""

from __future__ import annotations

import numpy as np

from ..camera import Camera
from ..geometry import rotvec_to_matrix
from .bundle import linearize, normal_blocks

__all__ = ["second_order_bias"]

_STEP = 0.1  # second differences at 0.1 of the std: the bias is unchanged from 0.01 to 1


def _unit_covariances(blk):
    """Per frame, the covariance (unit noise) of (its rotation, tip, pivot); and of (tip, pivot).

    Returns
    -------
    cov : ndarray of shape (K, 9, 9)
    P : ndarray of shape (6, 6)
    Ainv : ndarray of shape (K, 3, 3)
    """
    Ainv = np.linalg.pinv(blk.A, hermitian=True)
    S = blk.C.sum(axis=0) - np.einsum("kai,kab,kbj->ij", blk.B, Ainv, blk.B)
    d = np.sqrt(np.maximum(np.diag(S), 1e-300))
    P = np.linalg.pinv(S / np.outer(d, d), hermitian=True, rcond=1e-12) / np.outer(d, d)
    AB = Ainv @ blk.B  # (K, 3, 6)
    K = blk.A.shape[0]
    cov = np.empty((K, 9, 9))
    cov[:, :3, :3] = Ainv + AB @ P @ np.swapaxes(AB, 1, 2)
    cov[:, :3, 3:] = -AB @ P
    cov[:, 3:, :3] = np.swapaxes(cov[:, :3, 3:], 1, 2)
    cov[:, 3:, 3:] = P
    return cov, P, Ainv


def _curvatures(camera, leds, tip, pivot, R, L) -> np.ndarray:
    """a = sum over columns c of L of the predictions' second differences along L[k, :, c].

    Parameters
    ----------
    L : ndarray of shape (K, 9, m)
        Per frame, columns whose outer products sum to the covariance of (rotation, tip, pivot).

    Returns
    -------
    ndarray of shape (K, N, 2)
        px.
    """

    def project(d):
        X = leds[None] - (tip + d[:, 3:6])[:, None]
        Y = np.einsum("kij,knj->kni", rotvec_to_matrix(d[:, :3]) @ R, X)
        Y = Y + (pivot + d[:, 6:9])[:, None]
        Y[..., 2] = np.where(Y[..., 2] > 0, Y[..., 2], 1.0)
        return camera.project(Y)

    base = project(np.zeros(L.shape[:2]))
    out = np.zeros_like(base)
    for c in range(L.shape[2]):
        out += project(_STEP * L[:, :, c]) + project(-_STEP * L[:, :, c]) - 2.0 * base
    return out / _STEP**2


def second_order_bias(
    camera: Camera,
    leds: np.ndarray,
    tip: np.ndarray,
    pivot: np.ndarray,
    rotations: np.ndarray,
    sigma_px: float,
    seen: np.ndarray | None = None,
) -> np.ndarray:
    """The ML fit's bias of (tip, pivot) to order sigma^2, at this geometry.

    Parameters
    ----------
    camera : Camera
    leds : ndarray of shape (N, 3)
        Target frame, mm.
    tip : ndarray of shape (3,)
        Target frame, mm.
    pivot : ndarray of shape (3,)
        Camera frame, mm.
    rotations : ndarray of shape (K, 3, 3)
    sigma_px : float
        Image noise per coordinate, px.
    seen : ndarray of shape (K, N), bool, optional
        The points the fit uses (default: all in front of the camera).

    Returns
    -------
    ndarray of shape (6,)
        E[estimate] - truth of (tip, pivot), mm (NaN where the information is singular).
    """
    leds = np.asarray(leds, dtype=np.float64)
    tip, pivot = np.asarray(tip, dtype=np.float64), np.asarray(pivot, dtype=np.float64)
    R = np.asarray(rotations, dtype=np.float64)
    lin = linearize(camera, leds, tip, pivot, R)
    w = lin.in_front if seen is None else np.asarray(seen, bool) & lin.in_front
    blk = normal_blocks(lin, w.astype(float))
    cov, P, Ainv = _unit_covariances(blk)
    ev, V = np.linalg.eigh(sigma_px**2 * cov)
    L = V * np.sqrt(np.clip(ev, 0.0, None))[:, None, :]
    a = 0.5 * _curvatures(camera, leds, tip, pivot, R, L)
    a = np.where(w[..., None], a, 0.0)
    g_rot = np.einsum("knai,kna->ki", lin.J_rot, a)
    g_pq = np.einsum("knai,kna->ki", lin.J_pq, a)
    rhs = g_pq.sum(axis=0) - np.einsum("kai,kab,kb->i", blk.B, Ainv, g_rot)
    b = -P @ rhs
    info = np.linalg.eigvalsh(P)
    return b if np.all(np.isfinite(b)) and info.min() > 0 else np.full(6, np.nan)
