"""The camera's intrinsics fitted with the images, held to the camera file by their declared std.

A camera file that declares ``intrinsics_std`` says how far the real camera may be from it:
one more measurement of fx, fy, cx, cy (and the distortion coefficients it gives a std for),
beside the images. Propagated linearly with the file's values held (GUM's law, as
:mod:`lightpen.model.budget` does for a method without a joint fit), a draw of the intrinsics
a few std off moves the tip by more than its linear response says: on a realistic pen at
1900 mm (``tests/wrong_sessions.clean``, session 41 of the clean table) fx 3.4 of its std off
moved x by 0.32 mm where the linear response says 0.18, and the tip was 4.5 total std off.
Yet the images see most of what such a draw does: fx against fy (the image's aspect) and the
principal point are not the poses' to mimic, only the common focal length against the depth
is. So the estimate fits them, under their prior (the posterior mode), by Gauss-Newton steps
of the finished joint fit: each step solves the intrinsics' part of the linearised problem
(the poses, tip and pivot, and the layout's shape when it is fitted, reduced out), moves the
camera, and refits. Their share of the tip's uncertainty is then their posterior covariance
propagated through the fit, not their prior std: what the images pin down leaves the budget,
what they cannot see (the common focal length) keeps its declared std.

Coordinates declared exact (std 0) are held; unknown (inf) ones are fitted without prior.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass

import numpy as np

from ...camera import Camera
from ...model.budget import (
    INTRINSIC_NAMES,
    _input_gram,
    _intrinsics_jacobian,
    _projector,
    _systematic_part,
)
from ...model.bundle import linearize, normal_blocks
from .layout_prior import _shape_basis, _widened, declares_layout, shape_information
from .options import MLOptions
from .solver import _lm, _sigma_hat, _State

__all__ = ["IntrinsicsFit", "declared_intrinsics", "fit_intrinsics", "camera_at"]

_ROUNDS = 3  # Gauss-Newton steps (each followed by a refit of the joint fit)
_STEP_TOL = 0.01  # stop when a step moves no intrinsic by more than this share of its std


@dataclass(frozen=True)
class IntrinsicsFit:
    """The intrinsics fitted under the camera file's declared std.

    Parameters
    ----------
    camera : Camera
        The camera at the fitted intrinsics (the file's ``intrinsics_std`` kept).
    index : ndarray of int
        The fitted intrinsics, indices into :data:`lightpen.model.budget.INTRINSIC_NAMES`.
    offset : ndarray of shape (n,)
        Fitted minus the file's value, px (fx, fy, cx, cy) or unitless (distortion).
    cov : ndarray of shape (n, n)
        Their posterior covariance (images and the file's std).
    prior_std : ndarray of shape (n,)
        The file's std of each.
    chi2_prior : float
        The offset's squared distance from the file in units of the prior.
    """

    camera: Camera
    index: np.ndarray
    offset: np.ndarray
    cov: np.ndarray
    prior_std: np.ndarray
    chi2_prior: float

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.cov), 0.0, None))

    def words(self) -> str:
        """The budget line's input: the declared std and the posterior std."""
        names = [INTRINSIC_NAMES[j] for j in self.index]
        unit = [" px" if j < 4 else "" for j in self.index]
        declared = ", ".join(f"{n} {s:.3g}{u}" for n, s, u in zip(names, self.prior_std, unit))
        fitted = ", ".join(f"{n} {s:.2g}{u}" for n, s, u in zip(names, self.std, unit))
        return f"std {declared}; fitted with the images to {fitted}"


def declared_intrinsics(camera: Camera) -> np.ndarray:
    """Indices of the intrinsics the camera file gives a std > 0 (finite or inf) for."""
    s = camera.intrinsics_std
    if s is None:
        return np.zeros(0, dtype=int)
    n = min(s.size, 4 + camera.dist_coeffs.size, len(INTRINSIC_NAMES))
    return np.flatnonzero(np.asarray(s[:n]) > 0)


def camera_at(camera: Camera, index: np.ndarray, offset: np.ndarray) -> Camera:
    """The camera file's camera with the intrinsics ``index`` moved by ``offset`` (its declared
    ``intrinsics_std`` kept: the adequacy test's nuisance std)."""
    K = camera.camera_matrix.copy()
    d = camera.dist_coeffs.copy()
    for j, v in zip(index, offset):
        if j < 4:
            r, c = [(0, 0), (1, 1), (0, 2), (1, 2)][j]
            K[r, c] += v
        else:
            d[j - 4] += v
    return Camera(K, d, camera.width, camera.height, camera.intrinsics_std)


def _linearized(camera, st: _State, led_std, sigma: float):
    """The joint fit linearised at ``st``: (lin, w, T, prior), with the layout's shape among
    the shared unknowns under the file's ``led_std`` where it is declared (a nuisance the
    intrinsics must not be credited with)."""
    idx = np.flatnonzero(st.active)
    R = st.R[idx]
    if not declares_layout(led_std):
        lin = linearize(camera, st.leds, st.p, st.q, R, st.uv[idx])
        return lin, (st.mask[idx] & lin.in_front).astype(float), st.T, None
    B = _shape_basis(st.leds, np.ravel(led_std) == 0)
    nz, n6, m = B.shape[1], st.T.shape[0], st.T.shape[1]
    lin = _widened(camera, st.leds, B, np.zeros(nz), st.p, st.q, R, st.uv[idx])
    T = np.zeros((n6 + nz, m + nz))
    T[:n6, :m] = st.T
    T[n6:, m:] = np.eye(nz)
    H = np.zeros((n6 + nz, n6 + nz))
    H[n6:, n6:] = sigma**2 * (B.T @ shape_information(st.leds, led_std) @ B)
    return lin, (st.mask[idx] & lin.in_front).astype(float), T, H


def _image_sigma(camera, st: _State, index, jac_n: int, led_std, floor: float) -> float:
    """The images' noise at the fit ``st``, px: from the residuals orthogonal to what the
    intrinsics (and the layout's shape, where the target file declares ``led_std``) can cause.

    The fit's own sigma holds the residuals of the layout's error too (0.12 px on a realistic
    pen at 1900 mm whose centring noise is 0.05 px: its LEDs 0.02 mm off their file move their
    images by about 0.1 px); weighing the images by it understates what they say of the
    intrinsics by that ratio squared. Net of the subspace those inputs span, with the degrees
    of freedom it leaves, the estimate holds the noise alone whatever their draw is.
    """
    sigma, dof = _sigma_hat(camera, st)
    idx = np.flatnonzero(st.active)
    lin = linearize(camera, st.leds, st.p, st.q, st.R[idx], st.uv[idx])
    w = (st.mask[idx] & lin.in_front).astype(float)
    blk = normal_blocks(lin, w)
    P_T, Ainv = _projector(blk, st.T)
    P = (st.leds - st.p) @ np.swapaxes(st.R[idx], 1, 2) + st.q
    cols = [_intrinsics_jacobian(camera, P, jac_n)[..., index]]
    if declares_layout(led_std):
        B = _shape_basis(st.leds, np.ravel(led_std) == 0)
        N = st.leds.shape[0]
        cols.append(-np.einsum("knab,nbz->knaz", lin.J_pq[..., :3], B.reshape(N, 3, -1)))
    G, u = _input_gram(lin, w, np.concatenate(cols, axis=-1), blk, Ainv, P_T)
    part, rank = _systematic_part(G, u)
    ssr = float(np.sum(w[..., None] * lin.residuals**2))
    if dof - rank <= 0:
        return max(sigma, floor)
    return max(float(np.sqrt(max(ssr - part, 0.0) / (dof - rank))), floor)


def _step(camera, st: _State, index, offset, lam, sigma: float, jac_n: int, led_std):
    """One Gauss-Newton step of the intrinsics at the fit ``st`` (camera at ``offset``):
    the step and the posterior covariance at this linearization."""
    idx = np.flatnonzero(st.active)
    R = st.R[idx]
    lin, w, T, H = _linearized(camera, st, led_std, sigma)
    blk = normal_blocks(lin, w)
    P_T, Ainv = _projector(blk, T, H)
    P = (st.leds - st.p) @ np.swapaxes(R, 1, 2) + st.q
    J_b = _intrinsics_jacobian(camera, P, jac_n)[..., index]
    G, u = _input_gram(lin, w, J_b, blk, Ainv, P_T)
    info = G / sigma**2 + np.diag(lam)
    d = np.sqrt(np.maximum(np.diag(info), 1e-300))  # fx in px and k1 differ by 1e6
    cov = np.linalg.pinv(info / np.outer(d, d), hermitian=True, rcond=1e-12) / np.outer(d, d)
    step = -cov @ (u / sigma**2 + lam * offset)
    return step, cov


def fit_intrinsics(
    camera: Camera, st: _State, sigma: float, opt: MLOptions, led_std=None, start=None
):
    """Fit the declared intrinsics of a finished joint fit under their prior, and refit.

    Parameters
    ----------
    camera : Camera
        The camera file's, with ``intrinsics_std``.
    st : _State
        The finished fit (its active frames and inlier masks are kept).
    sigma : float
        Its fitted sigma, px. Not what weighs the images against the prior: that is their noise
        net of what the intrinsics and the layout's shape can cause (:func:`_image_sigma`),
        refitted after each step.
    opt : MLOptions
    led_std : ndarray of shape (N, 3), optional
        The target file's declared layout std: the layout's shape a nuisance of the step.
    start : ndarray of shape (n,), optional
        The offset to start from (a previous fit's, whose camera ``st`` is fitted at); the
        file's values by default.

    Returns
    -------
    IntrinsicsFit or None
        None when nothing is declared.
    st : _State
        A copy of the fit, refitted at the fitted intrinsics.
    """
    index = declared_intrinsics(camera)
    if index.size == 0:
        return None, st
    std = np.asarray(camera.intrinsics_std, dtype=np.float64)[index]
    lam = np.where(np.isfinite(std), 1.0 / np.maximum(std, 1e-300) ** 2, 0.0)
    jac_n = int(index.max()) + 1
    st = copy.deepcopy(st)
    offset = np.zeros(index.size) if start is None else np.array(start, dtype=np.float64)
    cam = camera_at(camera, index, offset)
    sig = _image_sigma(cam, st, index, jac_n, led_std, opt.sigma_floor_px)
    cov = np.diag(np.where(np.isfinite(std), std, 0.0) ** 2)
    for _ in range(_ROUNDS):
        step, cov = _step(cam, st, index, offset, lam, sig, jac_n, led_std)
        offset = offset + step
        cam = camera_at(camera, index, offset)
        _lm(cam, st, "linear", np.inf, opt)
        sig = _image_sigma(cam, st, index, jac_n, led_std, opt.sigma_floor_px)
        scale = np.where(np.isfinite(std), std, np.sqrt(np.maximum(np.diag(cov), 1e-300)))
        if np.all(np.abs(step) <= _STEP_TOL * scale):
            break
    _, cov = _step(cam, st, index, offset, lam, sig, jac_n, led_std)
    chi2 = float(np.sum(lam * offset**2))
    fit = IntrinsicsFit(cam, index, offset, 0.5 * (cov + cov.T), std, chi2)
    return fit, dataclasses.replace(st)
