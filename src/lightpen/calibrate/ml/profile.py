"""The profile likelihood of the joint fit: its objective, its refits, and each tip coordinate's
interval where the profiled objective rises by a level.

The objective is the joint fit's SSR / sigma^2 plus the priors' chi^2 (the layout's shape under
the target file's ``led_std``, the camera's intrinsics under the camera file's
``intrinsics_std``); a refit minimises it over any subset of the unknowns' free directions with
the others held (:func:`_refit`), by the joint fit's own Schur-reduced Levenberg-Marquardt
steps (:func:`~lightpen.calibrate.ml.solver._solve_damped`). Used by :mod:`.intervals`
(the profile interval) and :mod:`.intrinsics_marginal` (the tip's marginal over the intrinsics).

Written by hand: no library profiles this arrow-shaped problem at this cost.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...camera import Camera
from ...geometry import rotvec_to_matrix
from ...model import lm
from ...model.budget import _intrinsics_jacobian
from ...model.bundle import Linearization, NormalBlocks, normal_blocks
from .intrinsics_prior import camera_at
from .layout_prior import _widened, _with_prior
from .options import MLOptions
from .solver import _solve_damped

__all__ = ["profile_interval"]

_PROFILE_STEPS = 4  # refits per end of an interval (the secant converges in 2-3)
_PROFILE_TOL = 1e-7  # relative cost decrease at which a profile refit stops
_WALK = 3.0  # where the rise stops growing, the profile is followed to this many half-widths
_WALK_STEPS = 4  # ... in at most this many more refits
_BETTER = 0.5  # a profile this share of the level below the fit's optimum: not the optimum
# below this noise the images are exact to rounding (a pixel coordinate of 1e3 carries 1e-13)
# and a lower objective is rounding, not another optimum
_EXACT_PX = 1e-9


def _pinv_gauge(S: np.ndarray, T: np.ndarray) -> np.ndarray:
    """T (T^T S T)^+ T^T, scaled to unit diagonal for the inverse."""
    Sr = T.T @ S @ T
    d = np.sqrt(np.maximum(np.diag(Sr), 1e-300))
    return (
        T
        @ (np.linalg.pinv(Sr / np.outer(d, d), hermitian=True, rcond=1e-12) / np.outer(d, d))
        @ T.T
    )


def _reduced(blk: NormalBlocks, prior: np.ndarray | None = None):
    """The shared unknowns' information with every frame's rotation reduced out (the Schur
    complement, unit noise, plus ``prior``), and the rotations' inverse blocks (K, 3, 3)."""
    Ainv = np.linalg.pinv(blk.A, hermitian=True)
    S = blk.C.sum(axis=0) - np.einsum("kai,kab,kbj->ij", blk.B, Ainv, blk.B)
    return (S if prior is None else S + prior), Ainv


def _frame_covariances(blk: NormalBlocks, T: np.ndarray, prior: np.ndarray | None):
    """Per frame, the covariance (unit noise) of (its rotation, the shared unknowns).

    Returns
    -------
    ndarray of shape (K, 3 + n, 3 + n)
    P : ndarray of shape (n, n)
        The shared unknowns' covariance.
    Ainv : ndarray of shape (K, 3, 3)
    """
    S, Ainv = _reduced(blk, prior)
    P = _pinv_gauge(S, T)
    AB = Ainv @ blk.B  # (K, 3, n)
    K, n = blk.B.shape[0], P.shape[0]
    out = np.empty((K, 3 + n, 3 + n))
    out[:, :3, :3] = Ainv + AB @ P @ np.swapaxes(AB, 1, 2)
    out[:, :3, 3:] = -AB @ P
    out[:, 3:, :3] = np.swapaxes(out[:, :3, 3:], 1, 2)
    out[:, 3:, 3:] = P
    return out, P, Ainv


# --- the profile likelihood -------------------------------------------------------------------


@dataclass(frozen=True)
class _Intrinsics:
    """The camera's intrinsics among the profile's unknowns, held to the camera file.

    ``camera`` is the file's; the unknowns are the offsets of the intrinsics ``index`` (into
    :data:`lightpen.model.budget.INTRINSIC_NAMES`) from its values, under the prior
    information ``L`` (nk, nk), per px^2 (unitless for distortion).
    """

    camera: Camera
    index: np.ndarray
    L: np.ndarray

    @property
    def jac_n(self) -> int:
        return int(self.index.max()) + 1


@dataclass(frozen=True)
class _Problem:
    """The joint fit's objective at a fixed noise: SSR / sigma^2 + z^T Lz z (+ k^T L k with the
    intrinsics among the unknowns), unit noise.

    ``basis`` (3N, nz) spans the layout's fitted shape (nz = 0: the file's layout held);
    ``intrinsics`` None: the camera ``camera`` held. The shared unknowns are, in this order,
    the tip, the pivot, the shape coordinates z and the intrinsics' offsets k
    (:meth:`split`).
    """

    camera: Camera
    leds: np.ndarray
    basis: np.ndarray
    Lz: np.ndarray
    uv: np.ndarray
    weights: np.ndarray
    sigma: float
    opt: MLOptions
    intrinsics: _Intrinsics | None = None

    @property
    def nk(self) -> int:
        return 0 if self.intrinsics is None else self.intrinsics.index.size

    def split(self, x: np.ndarray):
        """(p, q, z, k) of a vector of the shared unknowns."""
        nz = self.basis.shape[1]
        return x[:3], x[3:6], x[6 : 6 + nz], x[6 + nz : 6 + nz + self.nk]

    def prior(self) -> np.ndarray:
        """The priors' information on the shared unknowns, in the units of J^T J."""
        nz, nk = self.basis.shape[1], self.nk
        H = np.zeros((6 + nz + nk, 6 + nz + nk))
        H[6 : 6 + nz, 6 : 6 + nz] = self.sigma**2 * self.Lz
        if self.intrinsics is not None:
            H[6 + nz :, 6 + nz :] = self.sigma**2 * self.intrinsics.L
        return H

    def linearize(self, p, q, R, z, k) -> Linearization:
        """The model at (p, q, R, z, k), ``J_pq`` widened by z and k."""
        if self.intrinsics is None:
            return _widened(self.camera, self.leds, self.basis, z, p, q, R, self.uv)
        ki = self.intrinsics
        camera = camera_at(ki.camera, ki.index, k)
        lin = _widened(camera, self.leds, self.basis, z, p, q, R, self.uv)
        X = self.leds + (self.basis @ z).reshape(-1, 3)
        P = (X - p) @ np.swapaxes(R, 1, 2) + q[None, None, :]
        Jk = _intrinsics_jacobian(camera, P, ki.jac_n)[..., ki.index]
        return Linearization(
            lin.residuals, lin.J_rot, np.concatenate([lin.J_pq, Jk], axis=-1), lin.in_front
        )


def _objective(pb: _Problem, lin, z, k) -> float:
    ssr = float(np.sum(pb.weights * np.sum(lin.residuals**2, axis=-1)))
    out = ssr / pb.sigma**2 + float(z @ pb.Lz @ z)
    if pb.intrinsics is not None:
        out += float(k @ pb.intrinsics.L @ k)
    return out


def _refit(pb: _Problem, state, T: np.ndarray):
    """Minimise the objective over the free directions T (of tip, pivot, layout, intrinsics),
    in place of ``state`` = (p, q, R, z, k); returns the new state and its objective."""
    H = pb.prior()
    mask = pb.weights > 0

    def cost(lin, z, k):
        return pb.sigma**2 * _objective(pb, lin, z, k)

    def normal(s):
        p, q, R, z, k, lin = s
        x = np.concatenate([np.zeros(6), z, k])
        return _with_prior(normal_blocks(lin, pb.weights), H, x)

    def propose(s, lam, blk):
        p, q, R, z, k, lin = s
        dx, drot = _solve_damped(blk, lam, T)
        dp, dq, dz, dk = pb.split(dx)
        p1, q1, z1, k1 = p + dp, q + dq, z + dz, k + dk
        R1 = rotvec_to_matrix(drot) @ R
        lin1 = pb.linearize(p1, q1, R1, z1, k1)
        same = np.array_equal(lin1.in_front & mask, lin.in_front & mask)
        return (p1, q1, R1, z1, k1, lin1), (cost(lin1, z1, k1) if same else np.inf)

    lin = pb.linearize(*state)
    s, c, _, _, _ = lm.minimize(
        (*state, lin), cost(lin, state[3], state[4]), normal, propose, pb.opt.max_iterations,
        _PROFILE_TOL,
    )  # fmt: skip
    return s[:5], c / pb.sigma**2


def _without(T: np.ndarray, j) -> np.ndarray:
    """An orthonormal basis of the directions of span(T) that keep coordinate(s) j (an index
    or an array of them)."""
    Tj = T.copy()
    Tj[j] = 0.0
    U, sv, _ = np.linalg.svd(Tj, full_matrices=False)
    return U[:, sv > 1e-9 * max(sv.max(initial=0.0), 1e-300)]


def _profile_end(pb, state, F0, T, j, std, level, sign):
    """Where the profile of coordinate j rises by ``level`` on side ``sign``: secant steps on
    the signed root of the rise, which is linear in the coordinate for a linear model, from the
    linearised end.

    Where the rise stops growing, the search walks on outward (to ``_WALK`` linearised
    half-widths): a profile that falls there has found a lower objective than the fit's, whose
    state is returned with the end (None otherwise) and the end is not to be used.
    """
    Tj = _without(T, j)
    x0 = state[0][j]
    root = np.sqrt(level)
    ts, rs = [0.0], [0.0]
    t, cur = sign * root * std, state
    for _ in range(_PROFILE_STEPS + _WALK_STEPS):
        p = cur[0].copy()
        p[j] = x0 + t
        cur, F = _refit(pb, (p, *cur[1:]), Tj)
        if F < F0 - _BETTER * level and pb.sigma > _EXACT_PX:
            return x0 + t, (cur, F)
        ts.append(t)
        rs.append(sign * np.sqrt(max(F - F0, 0.0)))
        slope = (rs[-1] - rs[-2]) / (ts[-1] - ts[-2])
        if not (np.isfinite(slope) and slope > 0):
            if abs(t) >= _WALK * root * std:
                break
            t = ts[-1] + (ts[-1] - ts[-2])  # on outward by the last step
            continue
        t = ts[-1] + (sign * root - rs[-1]) / slope
        if abs(rs[-1] - sign * root) <= 0.01 * root:
            break
    return x0 + t, None


def profile_interval(pb: _Problem, state, T, tip_std, level: float):
    """Each tip coordinate's interval where the profiled objective rises by at most ``level``.

    Parameters
    ----------
    pb : _Problem
    state : tuple
        (p, q, R, z, k) at the objective's optimum.
    T : ndarray of shape (6 + nz + nk, m)
        The fit's free directions.
    tip_std : ndarray of shape (3,)
        The linearised std of the tip at unit noise scale (the first guess), mm.
    level : float
        The rise, in units of sigma^2 (3.84 for 95 % with a known noise).

    Returns
    -------
    ends : ndarray of shape (3, 2)
        Lower and upper ends, mm (inf where the tip coordinate is not free).
    better : tuple or None
        A state (p, q, R, z, k) whose objective is lower than ``state``'s by more than
        ``_BETTER`` x ``level``, found on a profile (the ends are then not to be used).
    """
    F0 = _objective(pb, pb.linearize(*state), state[3], state[4])
    out = np.full((3, 2), np.nan)
    for j in range(3):
        if not np.isfinite(tip_std[j]) or tip_std[j] <= 0:
            out[j] = (-np.inf, np.inf)
            continue
        for col, sign in ((0, -1.0), (1, 1.0)):
            out[j, col], better = _profile_end(pb, state, F0, T, j, tip_std[j], level, sign)
            if better is not None:
                return out, better[0]
    return out, None
