"""The tip's interval marginal over the camera's intrinsics, where they move it.

Where the camera file declares ``intrinsics_std``, the intrinsics are unknowns under that
prior (:mod:`.intrinsics_prior`), and the profile likelihood (:mod:`.intervals`) profiles
them: at each trial tip it takes the intrinsics that fit best. That is right while the tip's
response to them is smooth. It is not on the paper's nearly collinear bar at 1900 mm: each
frame's rotation about the bar's axis is weakly seen, and the pixels' aspect (fx against fy)
turns several frames by degrees together, between two optima of the rotations that exist side
by side over a range of the aspect (a fold). The tip's x jumps there by several of its std
(0.2 mm on the far session 9 of ``tests/test_intervals.py``: the camera exactly its file's,
its std declared), and its posterior has two modes; the profile follows one. The
likelihood-ratio interval then misses far more often than 5 %: the data may prefer the wrong
mode by a few chi-square units, as noise does, and the interval about that mode excludes the
other.

The interval here integrates over the intrinsics instead of profiling them (their marginal,
as GUM Supplement 1 propagates an input's distribution; with the intrinsics drawn from their
declared prior it has its nominal coverage). For each tip coordinate that the intrinsics move
(their share of its std at least ``_SHARE``), the one direction v in the intrinsics along
which the tip coordinate varies (the regression of the coordinate on them, scaled to one
posterior std; the other directions do not move it, linearly) is scanned: the intrinsics held
at k0 + t v for t on a grid out to 4, everything else refitted, outward from the fit and back
inward from the ends (which finds the second optimum of a fold). The tip's marginal is the
mixture, over the grid's optima, of the coordinate given the intrinsics (the profile
interval's shape, less the intrinsics' share), weighted by the posterior of the intrinsics at
that point of the line. For a linear model it is the profile interval; the result's interval
is the hull of the two.

That weight integrates out every other unknown (each frame's rotation, the tip, the pivot, the
layout's shape), as the marginal must; the refit only maximises over them. Laplace's method
gives the integral about the refit: exp(-rise / 2) times det(H)^(-1/2), H the information of
those unknowns there. On the far bar the second factor is not a constant: how well each
frame's rotation about the bar is seen changes with the aspect, and log det H with it by
several units along the line. The profile's weight, exp(-rise / 2) alone, leans to the
aspects where the rotations are pinned down hardest (the coverage this costs:
``docs/benchmarks/coverage.md``).

Written by hand: the refits are the profile's own (:func:`.profile._refit`); the mixture's
quantiles are SciPy's root finding on its distribution function.
"""

from __future__ import annotations

import numpy as np
from scipy import optimize, special

from ...model.bundle import normal_blocks
from .profile import (
    _BETTER,
    _EXACT_PX,
    _objective,
    _Problem,
    _reduced,
    _refit,
    _without,
)

__all__ = ["marginal_ends"]

_SHARE = 0.3  # a coordinate whose std the intrinsics' posterior carries this share of
_GRID = np.arange(0.5, 4.01, 0.5)  # points along the line, in posterior std of the line
_SAME_F = 0.05  # two optima at one point of the line this close in chi^2 ...
_SAME_X = 0.1  # ... and in the coordinate (share of its conditional std) are one
_SMOOTH = 0.15  # the least conditional std, in the line's std (the grid is 0.5 apart)


def _scan(pb: _Problem, state, T: np.ndarray, rows: np.ndarray, v: np.ndarray):
    """The optima along the intrinsics k0 + t v: a list of (t, objective, state).

    Outward from the fit on each side, then back inward from that side's end: where two optima
    of the other unknowns coexist at one t, the two passes hold one each.
    """
    Tk = _without(T, rows)
    k0 = state[4]
    out = []
    for sign in (-1.0, 1.0):
        cur = state
        for t in sign * _GRID:
            cur, F = _refit(pb, (*cur[:4], k0 + t * v), Tk)
            out.append((t, F, cur))
        for t in np.append(sign * _GRID[-2::-1], 0.0):
            cur, F = _refit(pb, (*cur[:4], k0 + t * v), Tk)
            out.append((t, F, cur))
    return out


def _distinct(points, j: int, scale: float):
    """The points of ``points`` that are distinct optima, per t: (t, objective, coordinate j,
    state)."""
    kept: list[tuple[float, float, float, tuple]] = []
    for t, F, s in points:
        x = float(s[0][j])
        if not any(
            abs(t - t1) < 1e-9 and abs(F - F1) < _SAME_F and abs(x - x1) < _SAME_X * scale
            for t1, F1, x1, _ in kept
        ):
            kept.append((float(t), float(F), x, s))
    return kept


def _log_det_rest(pb: _Problem, state, Tk: np.ndarray) -> float:
    """log det of the information (unit noise) of every unknown but the intrinsics at ``state``:
    each frame's rotation, and the shared unknowns' free directions ``Tk`` under their priors
    (NaN where it is singular).

    Parameters
    ----------
    Tk : ndarray of shape (6 + nz + nk, m)
        The free directions with the intrinsics held.
    """
    blk = normal_blocks(pb.linearize(*state), pb.weights)
    ev = np.linalg.eigvalsh(blk.A)  # (K, 3): the rotations' blocks
    if not np.all(ev > 1e-12 * max(float(ev.max(initial=0.0)), 1e-300)):
        return float("nan")
    S, _ = _reduced(blk, pb.prior())
    sign, logdet = np.linalg.slogdet(Tk.T @ S @ Tk)
    return float(np.sum(np.log(ev)) + logdet) if sign > 0 else float("nan")


def _weights(pb: _Problem, points, Tk: np.ndarray) -> np.ndarray:
    """The posterior weight of each distinct optimum (t, F, x, state) of the line: Laplace's
    integral over the other unknowns, exp(-F / 2) det(H)^(-1/2), summing to 1 (the profile's
    exp(-F / 2) alone where an H is singular)."""
    F = np.array([e[1] for e in points])
    logdet = np.array([_log_det_rest(pb, e[3], Tk) for e in points])
    G = F + logdet if np.all(np.isfinite(logdet)) else F
    w = np.exp(-0.5 * (G - G.min()))
    return w / w.sum()


def _mixture_ends(m, w, s_lo, s_hi, p_lo: float) -> tuple[float, float]:
    """The ``p_lo`` and 1 - ``p_lo`` quantiles of a mixture of two-piece normals.

    Parameters
    ----------
    m, w : ndarray of shape (n,)
        The components' medians and weights (summing to 1).
    s_lo, s_hi : ndarray of shape (n,)
        Their std below and above the median.
    """

    def cdf(x):
        z = np.where(x < m, (x - m) / s_lo, (x - m) / s_hi)
        return float(np.sum(w * special.ndtr(z)))

    span = 12.0 * float(max(s_lo.max(), s_hi.max()))
    a, b = float(m.min()) - span, float(m.max()) + span
    lo = optimize.brentq(lambda x: cdf(x) - p_lo, a, b, xtol=1e-9 * span)
    hi = optimize.brentq(lambda x: cdf(x) - (1.0 - p_lo), a, b, xtol=1e-9 * span)
    return lo, hi


def marginal_ends(
    pb: _Problem, state, T: np.ndarray, cov: np.ndarray, ends: np.ndarray, level: float
):
    """The profile interval ``ends`` widened to the tip's marginal over the intrinsics.

    Parameters
    ----------
    pb : _Problem
        With the intrinsics among its unknowns (else ``ends`` is returned unchanged).
    state : tuple
        (p, q, R, z, k) at the objective's optimum.
    T : ndarray of shape (6 + nz + nk, m)
        The free directions.
    cov : ndarray of shape (6 + nz + nk, 6 + nz + nk)
        The shared unknowns' covariance of the linearised objective at ``state``.
    ends : ndarray of shape (3, 2)
        The profile interval, mm.
    level : float
        Its rise, chi^2 units (Student's t of the fit's degrees of freedom, squared).

    Returns
    -------
    ends : ndarray of shape (3, 2)
        The hull of the profile interval and the marginal's, mm.
    better : tuple or None
        A state (p, q, R, z, k) of lower objective than ``state``'s found on a scan: the fit
        is not at its optimum, and ``ends`` are not to be used.
    """
    if pb.intrinsics is None:
        return ends, None
    nz = pb.basis.shape[1]
    rows = np.arange(6 + nz, 6 + nz + pb.nk)
    P = cov
    Pkk = P[np.ix_(rows, rows)]
    if not np.all(np.isfinite(Pkk)) or np.trace(Pkk) <= 0:
        return ends, None
    Pkk_inv = np.linalg.pinv(Pkk, hermitian=True, rcond=1e-12)
    F0 = _objective(pb, pb.linearize(*state), state[3], state[4])
    p_lo = float(special.ndtr(-np.sqrt(level)))
    out = ends.copy()
    for j in range(3):
        if not np.all(np.isfinite(ends[j])):
            continue
        c = P[rows, j]
        s_int2 = float(c @ Pkk_inv @ c)
        if not s_int2 > _SHARE**2 * P[j, j]:
            continue
        s_int = np.sqrt(s_int2)
        v = c / s_int  # the intrinsics' step per unit t, (nk,): v^T Pkk^-1 v = 1
        points = _scan(pb, state, T, rows, v)
        best = min(points, key=lambda e: e[1])
        if best[1] < F0 - _BETTER * level and pb.sigma > _EXACT_PX:
            return ends, best[2]
        x0 = float(state[0][j])
        h = np.array([x0 - ends[j, 0], ends[j, 1] - x0]) / np.sqrt(level)  # profile's std
        cond = np.sqrt(np.maximum(h**2 - s_int2, (_SMOOTH * s_int) ** 2))
        pts = _distinct([(0.0, F0, state), *points], j, float(cond.min()))
        w = _weights(pb, pts, _without(T, rows))
        m = np.array([e[2] for e in pts])
        s_lo, s_hi = np.full(m.size, cond[0]), np.full(m.size, cond[1])
        lo, hi = _mixture_ends(m, w, s_lo, s_hi, p_lo)
        out[j] = (min(ends[j, 0], lo), max(ends[j, 1], hi))
    return out, None
