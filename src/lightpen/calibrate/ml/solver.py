"""The joint fit's state and its solver: residuals, the Schur-reduced Levenberg-Marquardt
step on the rotations' manifold, the robust weights, the gauge of unobservable tip directions,
the fitted noise and the covariance."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ...errors import DegenerateError
from ...geometry import rotvec_to_matrix
from ...model import lm
from ...model.bounds import SINGULAR_REL
from ...model.bundle import (
    frame_information,
    linearize,
    normal_blocks,
    point_leverage,
    refine_frames,
    unobservable_directions,
)
from .options import MLOptions

# --- robust loss on the residual length s of a point (px), threshold c (px) -------------------


def _rho(s: np.ndarray, loss: str, c: float) -> np.ndarray:
    if loss == "huber":
        return np.where(s <= c, 0.5 * s * s, c * s - 0.5 * c * c)
    if loss == "cauchy":
        return 0.5 * c * c * np.log1p((s / c) ** 2)
    return 0.5 * s * s


def _irls_weight(s: np.ndarray, loss: str, c: float) -> np.ndarray:
    if loss == "huber":
        return np.minimum(1.0, c / np.maximum(s, 1e-300))
    if loss == "cauchy":
        return 1.0 / (1.0 + (s / c) ** 2)
    return np.ones_like(s)


# --- the problem state ------------------------------------------------------------------------


@dataclass
class _State:
    """Mutable working state of one calibration (internal)."""

    leds: np.ndarray  # (N, 3)
    uv: np.ndarray  # (K, N, 2) raw px, NaN where not seen
    names: list
    cands: list  # per frame: list of candidate rotations (best PnP first)
    choice: np.ndarray  # (K,) index of the chosen candidate
    R: np.ndarray  # (K, 3, 3)
    p: np.ndarray
    q: np.ndarray
    mask: np.ndarray  # (K, N) active points
    active: np.ndarray  # (K,) active frames
    T: np.ndarray = field(default_factory=lambda: np.eye(6))  # free (p, q) directions (6, m)
    unobservable: np.ndarray = field(default_factory=lambda: np.zeros((3, 0)))
    iterations: int = 0
    converged: bool = True
    lam: float = 1e-4  # Levenberg-Marquardt damping carried from one fit to the next
    cand_t: list = field(default_factory=list)  # per frame: each candidate's translation, mm
    cand_rms: list = field(default_factory=list)  # per frame: each candidate's free-pose RMS, px
    led_tol: np.ndarray | None = None  # (N,) each LED's declared std (mm): rejection tolerates it


def _residual_lengths(camera, leds, p, q, R, uv, mask):
    lin = linearize(camera, leds, p, q, R, uv)
    s = np.linalg.norm(lin.residuals, axis=-1)
    ok = mask & lin.in_front
    return lin, s, ok


def solve_damped(blk, lam: float, T: np.ndarray):
    """One damped Gauss-Newton step through the Schur complement (Marquardt's diagonal)."""
    dA = np.einsum("kii->ki", blk.A)
    floor = 1e-12 * (dA.mean(axis=1, keepdims=True) + 1e-300)
    A = blk.A + np.einsum("ki,ij->kij", lam * dA + floor, np.eye(3))
    Ainv = np.linalg.inv(A)
    C = blk.C.sum(axis=0)
    C = C + lam * np.diag(np.diag(C))
    BtAi = np.einsum("kai,kab->kib", blk.B, Ainv)
    S = C - np.einsum("kib,kbj->ij", BtAi, blk.B)
    rhs = blk.g_pq.sum(axis=0) - np.einsum("kib,kb->i", BtAi, blk.g_rot)
    Sr = T.T @ S @ T
    rr = T.T @ rhs
    if Sr.size:
        d = np.sqrt(np.maximum(np.diag(Sr), 1e-300))
        try:
            y = np.linalg.solve(Sr / np.outer(d, d), -rr / d) / d
        except np.linalg.LinAlgError:
            y = np.linalg.lstsq(Sr / np.outer(d, d), -rr / d, rcond=None)[0] / d
        dx = T @ y
    else:
        dx = np.zeros(T.shape[0])
    drot = -np.einsum("kab,kb->ka", Ainv, blk.g_rot + blk.B @ dx)
    return dx, drot


def _lm(camera, st: _State, loss: str, c: float, opt: MLOptions, tol: float | None = None):
    """Levenberg-Marquardt (IRLS for a robust loss) over the active frames, in place, by the
    policy of :mod:`lightpen.model.lm`."""
    idx = np.flatnonzero(st.active)
    uv, mask, leds = st.uv[idx], st.mask[idx], st.leds
    lin, s, ok = _residual_lengths(camera, leds, st.p, st.q, st.R[idx], uv, mask)
    start = (st.p.copy(), st.q.copy(), st.R[idx].copy(), lin, s, ok)

    def normal(state):
        _, _, _, lin, s, ok = state
        return normal_blocks(lin, ok * _irls_weight(s, loss, c))

    def propose(state, lam, blk):
        p, q, R, _, _, ok = state
        dx, drot = solve_damped(blk, lam, st.T)
        p1, q1, R1 = p + dx[:3], q + dx[3:], rotvec_to_matrix(drot) @ R
        lin1, s1, ok1 = _residual_lengths(camera, leds, p1, q1, R1, uv, mask)
        cost1 = float(_rho(s1, loss, c)[ok1].sum()) if np.array_equal(ok1, ok) else np.inf
        return (p1, q1, R1, lin1, s1, ok), cost1

    state, _, lam, iterations, converged = lm.minimize(
        start, float(_rho(s, loss, c)[ok].sum()), normal, propose, opt.max_iterations,
        opt.tolerance if tol is None else tol, lam=st.lam,
    )  # fmt: skip
    st.iterations += iterations
    st.lam = min(max(lam, 1e-8), 1e-2)
    st.p, st.q = state[0], state[1]
    st.R[idx] = state[2]
    st.converged = converged


def _refine_rotations(camera, leds, p, q, R, uv, mask):
    """Per-frame rotation refinement with (p, q) held; returns (R, cost per frame)."""
    Q = np.broadcast_to(q, (len(R), 3))
    R1, _, cost, _ = refine_frames(
        camera, leds, p, Q, R, uv, mask, free_pivot=False, max_iterations=10, tolerance=1e-8
    )
    return R1, cost


# --- observability ----------------------------------------------------------------------------


GAUGE_DEG = 1e-3  # below this RMS rotation a tip direction is numerically undetermined


def _set_gauge(st: _State, nominal_tip: np.ndarray, opt: MLOptions) -> list[str]:
    """Decide the tip directions that are not observable; returns their warnings.

    A direction turned by less than ``min_rotation_spread_deg`` gets an infinite standard
    deviation and a warning, but is still fitted (its weak information keeps the other axes
    unbiased, and their standard deviations include its uncertainty). Only a direction turned
    by less than 1e-3 deg, whose information is zero to rounding (a CRLB 1e4 times the other
    axes' or more), is held at the target file's nominal value.
    """
    R = st.R[st.active]
    U, _, messages, _ = unobservable_directions(R, opt.min_rotation_spread_deg)
    G, V, _, _ = unobservable_directions(R, GAUGE_DEG)
    st.unobservable = U
    st.p = st.p + G @ (G.T @ (nominal_tip - st.p))
    m = V.shape[1]
    T = np.zeros((6, m + 3))
    T[:3, :m] = V
    T[3:, m:] = np.eye(3)
    st.T = T
    if G.shape[1]:
        axes = ", ".join("xyz"[j] for j in np.flatnonzero(np.linalg.norm(G, axis=1) > 0.1))
        messages = messages + [
            f"the tip's {axes} is held at the target file's nominal value: these poses carry "
            "no information on it at all"
        ]
    return messages


# --- rejection --------------------------------------------------------------------------------


def _fit_stats(camera, st: _State, deleted: np.ndarray | None = None):
    """At the current fit, over the active frames: residual lengths s, the active mask, the
    traces h of the points' hat blocks H and the standardized squared residuals
    e = r^T (I - H)^-1 r (sigma^2 chi^2(2) under Gaussian noise).

    ``deleted`` (shape of ``st.mask``) marks points that are in the mask but were left out of
    the fit: their residual is a prediction residual, whose standardized form is
    r^T (I - H) r with H computed as if they were in (Woodbury: (I + J P_(i) J^T)^-1 = I - H).
    """
    idx = np.flatnonzero(st.active)
    lin, s, ok = _residual_lengths(camera, st.leds, st.p, st.q, st.R[idx], st.uv[idx], st.mask[idx])
    H = point_leverage(lin, ok.astype(float), st.T)
    # (I - H) is singular only for a point that alone fixes its own fit; keep it finite.
    Hc = np.eye(2) - H + 1e-9 * np.eye(2)
    r = np.where(ok[..., None], lin.residuals, 0.0)
    e = np.einsum("kna,kna->kn", r, np.linalg.solve(Hc, r[..., None])[..., 0])
    if deleted is not None:
        d = deleted[idx] & ok
        e_del = np.einsum("kna,knab,knb->kn", r, Hc, r)
        e = np.where(d, e_del, e)
    h = np.clip(np.einsum("knaa->kn", H), 0.0, 1.999)
    return idx, s, ok, h, e


_SCALE_K2 = 1.345**2  # clipping of the scale estimate, in sigma^2 units (chi^2(2) variable)


def _robust_sigma(e: np.ndarray, ok: np.ndarray) -> float:
    """Noise sigma per coordinate, robustly, from the standardized squared residuals e.

    Huber's "proposal 2" scale: the fixed point of sigma^2 = mean(min(e, k^2 sigma^2)) /
    E[min(chi^2(2), k^2)] with E[min(chi^2(2), c)] = 2 (1 - exp(-c / 2)). It is consistent at
    Gaussian noise for the residuals of a Huber fit too (the median of those is not: an
    M-estimator fits the central points closer and the median shrinks), and each outlier adds at
    most k^2 sigma^2, so 30 % gross outliers raise it by about 8 % (conservative).
    """
    z = e[ok]
    if z.size == 0:
        return 0.0
    beta = 2.0 * (1.0 - np.exp(-_SCALE_K2 / 2.0))
    s2 = float(np.median(z) / (2.0 * np.log(2.0)))
    for _ in range(100):
        new = float(np.mean(np.minimum(z, _SCALE_K2 * s2)) / beta)
        if abs(new - s2) <= 1e-10 * max(s2, 1e-300):
            s2 = new
            break
        s2 = new
    return float(np.sqrt(max(s2, 0.0)))


def _n_params(st: _State) -> int:
    return 3 * int(st.active.sum()) + st.T.shape[1]


def _sigma_hat(camera, st: _State):
    idx = np.flatnonzero(st.active)
    _, s, ok = _residual_lengths(camera, st.leds, st.p, st.q, st.R[idx], st.uv[idx], st.mask[idx])
    dof = 2 * int(ok.sum()) - _n_params(st)
    if dof <= 0:
        raise DegenerateError(
            f"no degrees of freedom left: {int(ok.sum())} points for {_n_params(st)} unknowns"
        )
    return float(np.sqrt(np.sum(s[ok] ** 2) / dof)), dof


def _covariance(camera, st: _State, sigma: float, weights=None):
    """Covariance of (p, q) at the fit, and the tip axes that are not determined."""
    idx = np.flatnonzero(st.active)
    lin = linearize(camera, st.leds, st.p, st.q, st.R[idx], st.uv[idx])
    w = (st.mask[idx] & lin.in_front).astype(float)
    blk = normal_blocks(lin, w if weights is None else w * weights)
    S = frame_information(blk).sum(axis=0)
    T = st.T
    Sr = T.T @ S @ T
    d = np.sqrt(np.maximum(np.diag(Sr), 1e-300))
    ev, W = np.linalg.eigh(Sr / np.outer(d, d))
    good = ev > SINGULAR_REL * ev.max()
    Wg = W[:, good] / d[:, None]
    cov6 = sigma**2 * (T @ (Wg / ev[good]) @ Wg.T @ T.T)
    # Directions of the tip that are fixed (gauge) or numerically singular.
    U = st.unobservable
    sing = T @ (W[:, ~good] / d[:, None])
    sing_p = sing[:3]
    if sing_p.size:
        sing_p = sing_p / np.maximum(np.linalg.norm(sing_p, axis=0), 1e-300)
    bad_dirs = np.concatenate([U, sing_p], axis=1)
    bad_axes = np.linalg.norm(bad_dirs, axis=1) > 0.1 if bad_dirs.size else np.zeros(3, bool)
    return cov6, bad_axes, sing_p.shape[1]


_solve_damped = solve_damped  # (the name calibrate/ml/intervals.py imports)
