"""Candidate LED assignments for identification, from the target's geometry.

* :func:`target_layout`: the target's longest line of LEDs (the paper's bar: 6 of 8) and its
  4-LED sets in general position, best conditioned first.
* :func:`bar_hypotheses`: for targets with a line of at least 4 LEDs. Image lines through at
  least 4 spots; every 4 spots of a line whose cross-ratio matches that of 4 bar LEDs (a table
  per target) propose a 1D projective map (order kept or reversed, as a perspective view of a
  line keeps it) that predicts the bar's other LEDs on the line; then homographies fitted to
  every bar LED found and two off-line LEDs (least squares: a homography exact through the
  bar's two end LEDs and the two off-line ones magnifies a layout error 35 times on the
  paper's bar), scored by how many LEDs they predict onto spots.
* :func:`basis_hypotheses`: for other planar targets, homographies from every ordered 4-tuple of
  spots onto the best-conditioned 4-LED sets.

Each hypothesis is the assignment of every LED its homography predicts onto a spot, with that
count; the caller verifies it (:mod:`lightpen.detect.identify`). There is no library for these
projective-invariant searches. The steps every frame takes (the line search and its line fit,
the whole-line check, the homographies of the bar and two off-line spots, the
scoring of every homography) are compiled loops
(:mod:`lightpen.detect._jit`): on a few dozen points each NumPy step costs more to set up than
to run. The rest is batched NumPy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import combinations, permutations

import numpy as np

from ..pose import in_general_position
from ..target import Target
from ._jit import jit

__all__ = [
    "TargetLayout",
    "target_layout",
    "bar_hypotheses",
    "bar_line_assignments",
    "basis_hypotheses",
    "line_misfits",
    "line_search_tolerances",
]


@dataclass(frozen=True)
class TargetLayout:
    """Geometric structure of a target used by identification.

    Parameters
    ----------
    line : ndarray of shape (L,)
        Indices of the LEDs on the target's longest line (L >= 3), sorted along it; empty if no
        three LEDs are collinear.
    s : ndarray of shape (L,)
        Their coordinate along the line from the first, mm.
    off : ndarray of shape (N - L,)
        The other LEDs.
    basis : tuple of tuple of int
        4-LED sets in general position, best conditioned first (planar targets).
    """

    line: np.ndarray
    s: np.ndarray
    off: np.ndarray
    basis: tuple


_LAYOUTS: dict = {}


def target_layout(target: Target) -> TargetLayout:
    """The target's longest line of LEDs and its best 4-LED bases (cached per LED layout)."""
    key = target.leds.tobytes()
    if key not in _LAYOUTS:
        _LAYOUTS[key] = _layout(target)
    return _LAYOUTS[key]


def _layout(target: Target) -> TargetLayout:
    X = target.leds
    n = len(X)
    extent = float(np.ptp(X, axis=0).max()) or 1.0
    tol = 1e-6 * extent
    best = np.zeros(0, int)
    for i, j in combinations(range(n), 2):
        d = (X[j] - X[i]) / np.linalg.norm(X[j] - X[i])
        r = X - X[i]
        members = np.flatnonzero(np.linalg.norm(r - np.outer(r @ d, d), axis=1) <= tol)
        if len(members) > len(best):
            best = members
    if len(best) >= 3:
        d = X[best[-1]] - X[best[0]]
        s = (X[best] - X[best[0]]) @ (d / np.linalg.norm(d))
        order = np.argsort(s)
        line, s = best[order], s[order] - s[order][0]
    else:
        line, s = np.zeros(0, int), np.zeros(0)
    bases = []
    if target.is_planar:
        xy = X[:, :2]
        for quad in combinations(range(n), 4):
            q = xy[list(quad)]
            areas = [
                abs(_cross2(q[b] - q[a], q[c] - q[a])) / 2 for a, b, c in combinations(range(4), 3)
            ]
            score = min(areas) / extent**2
            if score > 1e-6:
                bases.append((score, quad))
        bases.sort(key=lambda t: -t[0])
    return TargetLayout(line, s, np.setdiff1d(np.arange(n), line), tuple(q for _, q in bases))


def _cross2(a: np.ndarray, b: np.ndarray) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


@jit
def _line_fit(Q, members):
    """Centroid (cx, cy) and direction angle of the total least-squares line through the points
    ``Q[members]`` (the 2 x 2 scatter matrix's eigenvector in closed form)."""
    K = len(members)
    cx = cy = 0.0
    for i in range(K):
        cx += Q[members[i], 0]
        cy += Q[members[i], 1]
    cx, cy = cx / K, cy / K
    sxx = sxy = syy = 0.0
    for i in range(K):
        ux, uy = Q[members[i], 0] - cx, Q[members[i], 1] - cy
        sxx += ux * ux
        sxy += ux * uy
        syy += uy * uy
    return cx, cy, 0.5 * np.arctan2(2.0 * sxy, sxx - syy)


def line_sets(Q: np.ndarray, tol: float, min_count: int) -> list[np.ndarray]:
    """Sets of at least ``min_count`` points of ``Q`` (M, 2) on one line, largest first.

    Every pair of points proposes a line; its inliers (distance <= ``tol``) are refitted by
    total least squares and taken again.
    """
    if len(Q) < min_count:
        return []
    return [np.flatnonzero(row) for row in _line_sets(Q, float(tol), int(min_count))]


@dataclass(frozen=True)
class _QuadTable:
    """The image-independent part of :func:`line_maps` for L bar LEDs and K points on a line."""

    points: np.ndarray  # (A, 4) every 4 of the K points, in order along the line
    points3: np.ndarray  # (A, 3) points 1, 2, 4 of each quadruple
    log_cr: np.ndarray  # (B,) log cross-ratio of every 4 of the L bar LEDs, in order
    led3: np.ndarray  # (B, 2) LED 4 of each quadruple (order kept), LED 1 (reversed)
    ratio: np.ndarray  # (L, B, 2) cross-ratio factor of every LED for LEDs 1, 2, 4 / 4, 3, 1
    weights: np.ndarray  # (L,) int64 radix weights that code an assignment as one integer
    slots: np.ndarray  # (L,) -1 - arange(L): distinct fillers for LEDs without a spot


def _ratio_factor(s, s1, s2, s3):
    """(s - s1)(s2 - s3) / ((s - s3)(s2 - s1)): the part of the cross-ratio of (s, s1, s2, s3)
    that depends on the target alone (NaN at s = s3, 0 / 0)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return (s - s1) * (s2 - s3) / ((s - s3) * (s2 - s1))


def _map_through(ratio, t1, t2, t3):
    """The 1D projective map through (s1, t1), (s2, t2), (s3, t3) at the LEDs of factors
    ``ratio`` (:func:`_ratio_factor`): it keeps the cross-ratio, so (t - t1)(t2 - t3) /
    ((t - t3)(t2 - t1)) equals ``ratio``, solved for t in closed form (NaN at s3, which the
    caller sets to t3). Broadcasts; the caller holds the error state."""
    k = ratio * ((t2 - t1) / (t2 - t3))
    return (t1 - k * t3) / (1.0 - k)


_QUAD_TABLES: dict = {}


def _quad_table(s: np.ndarray, k: int, m: int) -> _QuadTable:
    key = (s.tobytes(), k, m)
    if key not in _QUAD_TABLES:
        pts = np.array(list(combinations(range(k), 4)), dtype=np.intp).reshape(-1, 4)
        leds = np.array(list(combinations(range(len(s)), 4)), dtype=np.intp).reshape(-1, 4)
        a, b, c, d = s[leds].T
        leds3 = np.stack([leds[:, [0, 1, 3]], leds[:, [3, 2, 0]]], axis=1)  # (B, 2, 3)
        ratio = _ratio_factor(s, *(s[leds3[..., i]][..., None] for i in range(3)))  # (B, 2, L)
        _QUAD_TABLES[key] = _QuadTable(
            pts,
            pts[:, [0, 1, 3]],
            np.log((c - a) * (d - b) / ((c - b) * (d - a))),
            leds3[..., 2],
            np.ascontiguousarray(ratio.transpose(2, 0, 1)),
            (m + 1) ** np.arange(len(s), dtype=np.int64),
            -1 - np.arange(len(s)),
        )
    return _QUAD_TABLES[key]


def line_maps(
    Q: np.ndarray, members: np.ndarray, s: np.ndarray, tol: float, keep: int
) -> tuple[np.ndarray, np.ndarray]:
    """1D projective maps of the bar's LED coordinates ``s`` (L,) onto an image line.

    Every 4 spots of the line whose cross-ratio matches that of 4 bar LEDs (within what
    ``tol`` on each spot allows, to first order, bounded and doubled) propose the map through
    three of the pairs, in the bar's order and reversed; each map predicts every bar LED on the
    line, and counts the LEDs within ``tol`` of a spot. (The cross-ratio of points a < b < c < d
    is (c - a)(d - b) / ((c - b)(d - a)), the same for d, c, b, a: a perspective view keeps it,
    in either order.)

    Returns
    -------
    counts : ndarray of shape (n,)
        LEDs matched within ``tol`` (at least 4), most first (ties in a fixed order).
    assignments : ndarray of shape (n, L)
        The spot (index into Q) of each bar LED or -1, distinct; at most ``keep``.
    """
    none = np.zeros(0, int), np.zeros((0, len(s)), int)
    if len(members) < 4:
        return none
    cx, cy, a = _line_fit(Q, members)
    t = (Q[members] - (cx, cy)) @ (math.cos(a), math.sin(a))
    order = t.argsort()
    members, t = members[order], t[order]
    tab = _quad_table(s, len(t), len(Q))
    L = len(s)
    # Small arrays, many steps: one error state for all (coincident points, 0 / 0 at s3 and
    # NaN comparisons give no match, by construction).
    with np.errstate(divide="ignore", invalid="ignore"):
        a, b, cc, d = t[tab.points].T
        ca, cb, db = cc - a, cc - b, d - b
        # |d log cr / d t| of the 4 points, summed, is at most 1/ca + 2/cb + 1/db.
        slack = (2.0 * tol) * (1.0 / ca + 2.0 / cb + 1.0 / db)
        gap = np.abs(np.log(ca * db / (cb * (d - a)))[:, None] - tab.log_cr)
        qi, qj = (gap <= slack[:, None]).nonzero()
        if len(qi) == 0:
            return none
        # Points 1, 2, 4 of each quadruple onto LEDs 1, 2, 4 (order kept) or 4, 3, 1
        # (reversed): columns alternate kept, reversed. LED-major arrays (L, maps): NumPy
        # reduces over a short last axis slowly, over the first fast.
        t1, t2, t3 = t[tab.points3[qi]].T[..., None]  # (n, 1) each, for both orders
        j3 = tab.led3[qj].reshape(-1)
        pred = _map_through(tab.ratio[:, qj], t1, t2, t3).reshape(L, -1)  # (L, n, 2) first
        pred[j3, np.arange(len(j3))] = np.repeat(t3, 2)  # 0 / 0 in the closed form
        # A view of a line in front of the camera is monotone (no vanishing point between
        # LEDs).
        step = pred[1:] - pred[:-1]
        pred = pred[:, (step > 0).all(axis=0) | (step < 0).all(axis=0)]
        if pred.shape[1] == 0:
            return none
        # The spot nearest each predicted LED: t is sorted, so it is one of the two around
        # the prediction (the lower one on a tie, as argmin).
        i = np.searchsorted(t[1:-1], pred) + 1  # in 1 .. K - 1
        dl, dr = np.abs(pred - t[i - 1]), np.abs(t[i] - pred)
        near = i - (dr >= dl)
        hit = np.minimum(dl, dr) <= tol
    counts = hit.sum(axis=0)
    enough = counts >= 4
    if not enough.any():
        return none
    assign = np.where(hit[:, enough], members[near[:, enough]], -1).T
    counts = counts[enough]
    # Distinct assignments, most LEDs first, ties by their code (equal codes, equal counts).
    codes = (assign + 1) @ tab.weights
    order = np.lexsort((codes, -counts))
    codes = codes[order]
    first = order[np.concatenate(([True], codes[1:] != codes[:-1]))]
    assign, counts = assign[first], counts[first]
    # A spot may serve one LED only.
    srt = np.where(assign >= 0, assign, tab.slots)
    srt.sort(axis=1)
    injective = (srt[:, 1:] != srt[:, :-1]).all(axis=1)
    return counts[injective][:keep], assign[injective][:keep]


_WHOLE_RATIOS: dict = {}


def whole_line(
    Q: np.ndarray, members: np.ndarray, s: np.ndarray, tol: float
) -> tuple[np.ndarray, np.ndarray] | None:
    """The bar's L LEDs on a line of exactly L spots, in order or reversed, if that fits.

    The shortcut of :func:`line_maps` for the common case (every bar LED seen, no extra spot on
    its line): a view of the bar keeps or reverses its order, so the only assignments that use
    every spot are those two. Each is kept if the 1D projective map through its first, middle
    and last pairs predicts every LED within ``tol`` of its spot.

    Returns
    -------
    (counts, assignments) as :func:`line_maps`, or None if neither order fits.
    """
    key = s.tobytes()
    if key not in _WHOLE_RATIOS:
        _WHOLE_RATIOS[key] = _ratio_factor(s, s[0], s[len(s) // 2], s[-1])
    members, fits = _whole_line(Q, members, _WHOLE_RATIOS[key], float(tol))
    if not fits.any():
        return None
    assign = np.array([members, members[::-1]])[fits]
    return np.full(len(assign), len(s)), assign


def score_homographies(
    H: np.ndarray,
    det: np.ndarray,
    leds_h: np.ndarray,
    Q: np.ndarray,
    tol: float,
    facing: str,
    sig: float = 0.0,
    cap: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """How many LEDs each homography (K, 3, 3) predicts within tolerance of a spot of Q (M, 2).

    A homography that puts the line at infinity between LEDs, or shows the target from the side
    its LEDs do not face (see :func:`facing_sign`), counts 0. The tolerance of a homography is
    sqrt(tol^2 + (sig * J)^2), J the largest image displacement per mm of LED displacement
    in the plane over its LEDs (the largest singular value of its Jacobian there): ``sig``,
    mm, is the part of the layout's error a prediction must allow for (0: ``tol`` alone), and
    ``sig * J`` is at most ``cap`` (the units of Q: what the spots' own scale allows, so that
    a homography that puts an LED next to the camera does not widen its tolerance).

    Parameters
    ----------
    det : ndarray of shape (K,)
        det(H).
    leds_h : ndarray of shape (3, N)
        The LEDs' (x, y, 1).

    Returns
    -------
    counts : ndarray of shape (K,)
    dist2 : ndarray of shape (M, K, N)
        Squared distance of each spot from each predicted LED (inf where the prediction is not
        finite), times (``tol`` / the homography's tolerance)^2: ``tol`` is then every
        homography's threshold. Spot-major: NumPy reduces over a short last axis slowly, over
        the first fast.
    """
    H = np.ascontiguousarray(H, dtype=np.float64)
    det = np.ascontiguousarray(det, dtype=np.float64)
    return _score_all(H, det, leds_h, Q, float(tol), float(sig), float(cap), _FACING[facing])


@jit
def _score_all(H, det, leds_h, Q, tol, sig, cap, facing):
    """:func:`score_homographies`, compiled."""
    K = len(H)
    counts = np.zeros(K, np.int64)
    D2 = np.empty((Q.shape[0], K, leds_h.shape[1]))
    P = np.empty((3, leds_h.shape[1]))
    for c in range(K):
        counts[c] = _score(H[c], det[c], leds_h, Q, tol, sig, cap, facing, D2, c, P)
    return counts, D2


@jit
def _score(H, det, leds_h, Q, tol, sig, cap, facing, D2, c, P):
    """The count of :func:`score_homographies` for one homography H (3, 3) of determinant
    ``det`` (``facing``: 0 any, 1 +z, -1 -z), its scaled squared distances written to
    D2[:, c]; P (3, N) is scratch."""
    n, m = leds_h.shape[1], Q.shape[0]
    ahead = behind = True  # every LED on one side of the horizon (NaN: neither)
    for j in range(n):
        for i in range(3):
            P[i, j] = H[i, 0] * leds_h[0, j] + H[i, 1] * leds_h[1, j] + H[i, 2] * leds_h[2, j]
        ahead = ahead and P[2, j] > 0
        behind = behind and P[2, j] < 0
    valid = ahead or behind
    if facing != 0:
        jac = np.sign(P[2, 0]) * det
        valid = valid and (jac < 0 if facing > 0 else jac > 0)
    tol2 = tol * tol
    if sig > 0.0:
        big = 0.0  # the largest squared singular value of d(image)/d(x, y) over the LEDs
        for j in range(n):
            u, v, w = P[0, j] / P[2, j], P[1, j] / P[2, j], P[2, j]
            a, b = (H[0, 0] - u * H[2, 0]) / w, (H[0, 1] - u * H[2, 1]) / w
            cc, d = (H[1, 0] - v * H[2, 0]) / w, (H[1, 1] - v * H[2, 1]) / w
            T, D = a * a + b * b + cc * cc + d * d, a * d - b * cc
            big = max(big, 0.5 * (T + np.sqrt(max(T * T - 4.0 * D * D, 0.0))))
        if big == big:  # (NaN: tol alone)
            tol2 = tol2 + min(sig * sig * big, cap * cap)
    shrink = tol * tol / tol2
    hits = 0
    taken = 0  # bit s: spot s already counted for an LED (at most 63 spots are told apart)
    for j in range(n):
        u, v = P[0, j] / P[2, j], P[1, j] / P[2, j]
        near = np.inf
        nearest = -1
        for s in range(m):
            du, dv = u - Q[s, 0], v - Q[s, 1]
            d2 = du * du + dv * dv
            if not d2 == d2:
                d2 = np.inf  # NaN: not finite
            D2[s, c, j] = d2 * shrink
            if d2 < near:
                near, nearest = d2, s
        if near <= tol2:
            # One spot counts for one LED: a homography that folds two LEDs onto one spot
            # (nearly degenerate bases, e.g. along a line of LEDs) must not outscore the truth.
            bit = np.int64(1) << (nearest % 63)
            if nearest >= 63 or not taken & bit:
                hits += 1
                taken |= bit
    return hits if valid else 0


def greedy_assign(pred: np.ndarray, Q: np.ndarray, tol: float) -> np.ndarray:
    """Assign each predicted LED (N, 2) to the nearest free spot of Q (M, 2) within ``tol``,
    closest pairs first; -1 where none."""
    if len(Q) == 0:
        return np.full(len(pred), -1)
    pred = np.ascontiguousarray(pred, dtype=np.float64)
    Q = np.ascontiguousarray(Q, dtype=np.float64)
    return _greedy_points(pred, Q, float(tol) * float(tol))


@jit
def _greedy_points(pred, Q, tol2):
    """:func:`greedy_assign`, compiled: the squared distances, then :func:`_greedy`."""
    D2 = np.empty((pred.shape[0], Q.shape[0]))
    for i in range(pred.shape[0]):
        for j in range(Q.shape[0]):
            du, dv = pred[i, 0] - Q[j, 0], pred[i, 1] - Q[j, 1]
            D2[i, j] = du * du + dv * dv
    return _greedy(D2, tol2)


@jit
def _greedy(D2, tol2):
    """:func:`greedy_assign` from the squared distances D2 (N, M) (NaN: never within),
    compiled: the pairs within ``tol2`` in row-major order; if no LED or spot has two, each LED
    takes its own, else the pairs are taken closest first (a stable sort: ties in row-major
    order) while both are free."""
    N, M = D2.shape
    out = np.full(N, -1, np.intp)
    ii = np.empty(N * M, np.intp)
    jj = np.empty(N * M, np.intp)
    K = 0
    for i in range(N):
        for j in range(M):
            if D2[i, j] <= tol2:  # False for NaN
                ii[K], jj[K] = i, j
                K += 1
    row = np.zeros(N, np.bool_)
    col = np.zeros(M, np.bool_)
    unique = True
    for k in range(K):
        if row[ii[k]] or col[jj[k]]:
            unique = False
            break
        row[ii[k]] = col[jj[k]] = True
    if unique:  # no LED or spot with two candidates: nothing to choose
        for k in range(K):
            out[ii[k]] = jj[k]
        return out
    d = np.empty(K)
    for k in range(K):
        d[k] = D2[ii[k], jj[k]]
    used = np.zeros(M, np.bool_)
    for k in np.argsort(d, kind="mergesort"):
        i, j = ii[k], jj[k]
        if out[i] < 0 and not used[j]:
            out[i] = j
            used[j] = True
    return out


def facing_sign(jac_det, facing: str):
    """The view sees the side the LEDs face.

    ``jac_det`` has the sign of the determinant of d(image)/d(target x, y) (image v down). It
    equals ``r3 . P / Z**3`` in normalized coordinates (r3 the target's z axis in the camera
    frame, P the point), so it is negative when the target's +z side faces the camera.
    """
    if facing == "any":
        return np.ones_like(np.asarray(jac_det), dtype=bool)
    return np.asarray(jac_det) < 0 if facing == "+z" else np.asarray(jac_det) > 0


def bar_hypotheses(
    leds: np.ndarray,
    layout: TargetLayout,
    Q: np.ndarray,
    line_tol: float,
    match_tol: float,
    facing: str,
    whole_lines: bool = False,
    sig: float = 0.0,
    line_sig: tuple[float, float] = (0.0, 0.0),
) -> tuple[list[tuple[int, np.ndarray]], int, bool]:
    """Starting assignments for a bar target (see the module notes), best first.

    Parameters
    ----------
    leds : ndarray of shape (N, 3)
    layout : TargetLayout
        With a line of at least 4 LEDs and at least 2 LEDs off it.
    Q : ndarray of shape (M, 2)
        Spots (identification coordinates).
    line_tol, match_tol : float
        In the units of Q; the line search widens them by the layout's error
        (:func:`line_search_tolerances`).
    facing : str
    whole_lines : bool
        A line of exactly as many spots as the bar has LEDs, fitted by them all in order or
        reversed (:func:`whole_line`), proposes only those: the hypotheses that assign every
        LED, the others left out. The caller must search again without it unless it verifies
        an assignment of every LED.
    sig : float
        The part of the layout's error, mm, the homographies' predictions allow for
        (:func:`score_homographies`).
    line_sig : (float, float)
        The parts, mm, the line search allows for across the line and along it
        (:func:`line_search_tolerances`).

    Returns
    -------
    hypotheses : list of (count, assignment of shape (N,))
    bar_count : int
        Most bar LEDs matched on one image line (0 if no line of 4 spots matches the bar).
    shortcut : bool
        A whole line was taken.
    """
    xy = leds[:, :2]
    maps, shortcut = [], False
    across, along = line_search_tolerances(Q, xy, line_tol, match_tol, line_sig)
    for members in line_sets(Q, across, 4)[:6]:
        whole = None
        if whole_lines and len(members) == len(layout.s):
            whole = whole_line(Q, members, layout.s, along)
        shortcut |= whole is not None
        maps.append(whole if whole is not None else line_maps(Q, members, layout.s, along, 12))
    if len(maps) > 1:
        counts, on_line = np.concatenate([c for c, _ in maps]), np.vstack([a for _, a in maps])
    elif maps:
        counts, on_line = maps[0]
    if not maps or len(counts) == 0 or len(layout.off) < 2:
        return [], 0, shortcut
    best_line = int(counts.max())
    on_line = on_line[counts >= best_line - 1]  # (h, L) spots
    tab = _bar_table(xy, layout, facing)
    spots4, counts, D2 = _offline_scores(
        on_line, Q, tab.general, tab.side1, tab.side2, tab.bar_s, tab.off_sw, tab.to_bar,
        tab.homogeneous, float(match_tol), float(sig), _layout_cap(Q, xy, sig), _FACING[facing],
    )  # fmt: skip
    if len(spots4) == 0:
        return [], best_line, shortcut
    return _best(counts, D2, match_tol, 5, 24), best_line, shortcut


def line_search_tolerances(
    Q: np.ndarray,
    xy: np.ndarray,
    line_tol: float,
    match_tol: float,
    line_sig: tuple[float, float] = (0.0, 0.0),
) -> tuple[float, float]:
    """The line search's tolerances, across the line and along it, for the spots Q (M, 2)
    of a target whose LEDs are at ``xy`` (N, 2): ``line_tol`` and ``match_tol`` (the units of
    Q: the centring's part) each with the layout's part added in quadrature, ``line_sig``
    (mm, across and along: multiples of the declared layout std) times the spots' scale (the
    RMS distance of the spots from their centroid over that of the LEDs: the image's scale per
    mm at the spots' depth; distractors can only raise it); ``line_tol`` and ``match_tol``
    themselves where ``line_sig`` is 0.

    Before any pose, the spots' scale is what tells the depth: an LED's image moves by its
    displacement's part across the line of sight times f / Z, in any image direction, so
    across the bar's image line and along it alike; the spots' scale is f / Z foreshortened
    by the view (cos of the bar's angle to the image plane), which the multiples cover. Not
    the larger bound of the hypotheses' scores (:func:`_layout_cap`, twice the spots' scale):
    the LEDs off the bar (5 mm on the paper's bar) must stay off its line, or their lines
    crowd out the rivals of the one-off search."""
    across, along = line_sig
    if across == 0.0 and along == 0.0:
        return line_tol, match_tol
    image = np.sqrt(np.mean(np.sum((Q - Q.mean(axis=0)) ** 2, axis=1)))
    target = np.sqrt(np.mean(np.sum((xy - xy.mean(axis=0)) ** 2, axis=1)))
    scale = float(image / target) if target > 0 else 0.0
    return math.hypot(line_tol, across * scale), math.hypot(match_tol, along * scale)


def bar_line_assignments(
    layout: TargetLayout, Q: np.ndarray, line_tol: float, match_tol: float, keep: int = 12
) -> tuple[np.ndarray, np.ndarray]:
    """The bar's LEDs matched on image lines by cross-ratios alone (:func:`line_maps` on every
    line of at least 4 spots), most LEDs first, then the best fit (:func:`line_misfits`); the
    tolerances as given (the caller widens them by the layout's error:
    :func:`line_search_tolerances`).

    Among as many LEDs, the best fit first: a wide tolerance takes spots near the bar's line
    (an LED off the bar seen nearly edge-on, a reflection) into it, and their assignments
    must not come before the bar's own, nor before a rival of it (the bar shifted by one LED),
    where the caller takes only the first few.

    Returns
    -------
    counts : ndarray of shape (n,)
    assignments : ndarray of shape (n, L)
        The spot of each bar LED (in the order of ``layout.line``) or -1.
    """
    maps = [line_maps(Q, m, layout.s, match_tol, keep) for m in line_sets(Q, line_tol, 4)[:6]]
    maps = [(c, a) for c, a in maps if len(c)]
    if not maps:
        return np.zeros(0, int), np.zeros((0, len(layout.s)), int)
    counts, assign = np.concatenate([c for c, _ in maps]), np.vstack([a for _, a in maps])
    order = np.lexsort((line_misfits(Q, assign, layout.s), -counts))
    return counts[order], assign[order]


def line_misfits(Q: np.ndarray, assign: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Mean squared distance of each assignment's spots from the bar it fits: the total
    least-squares line through them and the 1D projective map t = (a s + b) / (c s + 1) of
    the bar coordinates ``s`` (L,) along it, by linear least squares (as :func:`_bar_map`).

    Parameters
    ----------
    Q : ndarray of shape (M, 2)
    assign : ndarray of shape (n, L)
        The spot of each bar LED or -1; at least 3 in a row.

    Returns
    -------
    ndarray of shape (n,)
        In the units of Q, squared.
    """
    found = assign >= 0
    w = found.astype(np.float64)
    k = w.sum(axis=1)
    P = Q[np.where(found, assign, 0)]  # (n, L, 2)
    C = np.einsum("nl,nld->nd", w, P) / k[:, None]
    D = (P - C[:, None, :]) * w[..., None]
    sxx, syy = np.sum(D[..., 0] ** 2, axis=1), np.sum(D[..., 1] ** 2, axis=1)
    ang = 0.5 * np.arctan2(2.0 * np.sum(D[..., 0] * D[..., 1], axis=1), sxx - syy)
    c, sn = np.cos(ang)[:, None], np.sin(ang)[:, None]
    t = D[..., 0] * c + D[..., 1] * sn  # (n, L), 0 where not found
    across = D[..., 1] * c - D[..., 0] * sn
    X = np.stack([np.broadcast_to(s, t.shape), np.ones_like(t), -s * t], axis=-1) * w[..., None]
    sol = np.einsum("nij,nj->ni", np.linalg.pinv(X), t)  # (n, 3): a, b, c
    with np.errstate(divide="ignore", invalid="ignore"):
        along = t - (sol[:, :1] * s + sol[:, 1:2]) / (sol[:, 2:] * s + 1.0)
    return np.sum(w * (across**2 + along**2), axis=1) / k


_FACING = {"any": 0, "+z": 1, "-z": -1}


def _layout_cap(Q: np.ndarray, xy: np.ndarray, sig: float) -> float:
    """The largest layout part of a hypothesis' tolerance (:func:`score_homographies`):
    ``sig`` times twice the spots' scale (the RMS distance of all spots Q (M, 2) from their
    centroid over the LEDs' ``xy`` (N, 2): distractors can only raise it; the factor 2 allows
    a view 60 deg off the target's axis); 0 if ``sig`` is."""
    if sig == 0.0:
        return 0.0
    image = np.sqrt(np.mean(np.sum((Q - Q.mean(axis=0)) ** 2, axis=1)))
    target = np.sqrt(np.mean(np.sum((xy - xy.mean(axis=0)) ** 2, axis=1)))
    return float(2.0 * sig * image / target) if target > 0 else 0.0


@jit
def _line_sets(Q, tol, min_count):
    """:func:`line_sets` as rows of a (S, M) membership matrix, compiled (see the module
    notes)."""
    m = Q.shape[0]
    n_pairs = m * (m - 1) // 2
    inl = np.zeros((n_pairs, m), np.bool_)
    counts = np.zeros(n_pairs, np.int64)
    p = 0
    for i in range(m):
        for j in range(i + 1, m):
            dx, dy = Q[j, 0] - Q[i, 0], Q[j, 1] - Q[i, 1]
            norm = np.sqrt(dx * dx + dy * dy)
            if norm > 0:
                limit = tol * norm
                for k in range(m):
                    if abs((Q[k, 0] - Q[i, 0]) * dy - (Q[k, 1] - Q[i, 1]) * dx) <= limit:
                        inl[p, k] = True
                        counts[p] += 1
            p += 1
    # (as float64: the one argsort compiled for this module, exact for these counts)
    order = np.argsort(-counts.astype(np.float64), kind="mergesort")
    refit = np.zeros((n_pairs, m), np.bool_)
    out = np.zeros((n_pairs, m), np.bool_)
    # (int64 counters: starting as the literal 0 got _has_row and _set_row compiled twice on a
    # fresh install, for the literal and for int64)
    n_refit = n_out = np.int64(0)
    for p in order:
        if counts[p] < min_count:
            break  # sorted: no later pair has enough inliers
        if _has_row(refit, n_refit, inl[p]):
            continue
        _set_row(refit, n_refit, inl[p])
        n_refit += 1
        cx, cy, a = _line_fit(Q, np.flatnonzero(inl[p]))
        nx, ny = -np.sin(a), np.cos(a)
        row = np.zeros(m, np.bool_)
        n_members = 0
        for k in range(m):
            if abs((Q[k, 0] - cx) * nx + (Q[k, 1] - cy) * ny) <= tol:
                row[k] = True
                n_members += 1
        if n_members >= min_count and not _has_row(out, n_out, row):
            _set_row(out, n_out, row)
            n_out += 1
    return out[:n_out]


@jit
def _set_row(rows, n, row):
    """``rows[n] = row``, written out: numba compiles an array assignment's shape check, with
    its error message, for several seconds on a fresh install."""
    for k in range(len(row)):
        rows[n, k] = row[k]


@jit
def _has_row(rows, n, row):
    """``row`` is one of ``rows[:n]``."""
    for s in range(n):
        same = True
        for k in range(len(row)):
            if rows[s, k] != row[k]:
                same = False
                break
        if same:
            return True
    return False


@jit
def _offline_scores(on_line, Q, general, side1, side2, bar_s, off_sw, to_bar, leds_h, tol, sig,
                    cap, facing):  # fmt: skip
    """Scores of the homographies of every bar line and two off-line LEDs (see
    :func:`bar_hypotheses`), compiled: a few dozen 3 x 3 homographies per frame cost far less
    as loops than as some fifty NumPy steps.

    Each row's bar LEDs found fix the bar's image (its line and the 1D projective map along
    it, fitted to them all by :func:`_bar_map`); the two off-line spots p, q then fix the rest
    (:func:`_off_column`, least squares: 3 unknowns, 4 image coordinates). Built on every bar
    LED found, a layout error of a few hundredths of a millimetre moves the predictions by
    about as much as it moves the LEDs' images; the homography through the bar's two end
    LEDs and p, q (exact through 4 points) put the bar's middle LEDs 35 times that far off on
    the paper's bar, where its off-line LEDs are 5 mm off a 250 mm bar.

    ``on_line`` (h, L): the spots of the bar's LEDs (-1: none); ``general``, ``side1``,
    ``side2``, ``bar_s``, ``off_sw``, ``to_bar``: the :class:`_BarTable` arrays; ``leds_h``
    (3, N); ``sig``, ``cap``: the scoring tolerance's layout part, mm, and its largest value
    (:func:`score_homographies`); ``facing``: 0
    any, 1 +z, -1 -z. Returns the spots (K, 4) of each homography (e1, e2, p, q: the bar's
    first and last LEDs found, then the off-line spots, in the order of ``np.nonzero`` over
    (pair, row, p, q)), its count of LEDs within tolerance of a spot (0 if not valid: the
    horizon between LEDs, or the wrong side facing) and the squared distances (M, K, N) of
    every spot from its LEDs (inf where not finite), scaled by (``tol`` / the homography's
    tolerance)^2.
    """
    h, L = on_line.shape
    m = Q.shape[0]
    n_pairs = general.shape[0]
    n = leds_h.shape[1]
    first = np.empty(h, np.int64)
    last = np.empty(h, np.int64)
    free = np.ones((h, m), np.bool_)
    side = np.empty((h, m))
    maps = np.empty((h, 6))  # each row's bar map: columns h_s and h_1 of its homography
    fitted = np.zeros(h, np.bool_)
    for r in range(h):
        first[r], last[r] = -1, -1
        for a in range(L):
            s = on_line[r, a]
            if s >= 0:
                free[r, s] = False
                if first[r] < 0:
                    first[r] = a
                last[r] = a
        e1, e2 = on_line[r, first[r]], on_line[r, last[r]]
        dx, dy = Q[e2, 0] - Q[e1, 0], Q[e2, 1] - Q[e1, 1]
        for s in range(m):
            side[r, s] = dx * (Q[s, 1] - Q[e1, 1]) - dy * (Q[s, 0] - Q[e1, 0])
        fitted[r] = _bar_map(Q, on_line[r], bar_s, maps[r])
    # The hypotheses, in the order of np.nonzero over (pair, row, p, q).
    spots = np.empty((n_pairs * h * m * m, 4), np.int64)
    rows = np.empty((n_pairs * h * m * m, 2), np.int64)
    K = 0
    for k in range(n_pairs):
        for r in range(h):
            f, g = first[r], last[r]
            if not (general[k, f, g] and fitted[r]):
                continue
            for p in range(m):
                if not free[r, p] or (facing != 0 and not side[r, p] * side1[k, f, g] > 0):
                    continue
                for q in range(m):
                    if q == p or not free[r, q]:
                        continue
                    if facing != 0 and not side[r, q] * side2[k, f, g] > 0:
                        continue
                    spots[K, 0], spots[K, 1] = on_line[r, f], on_line[r, g]
                    spots[K, 2], spots[K, 3] = p, q
                    rows[K, 0], rows[K, 1] = k, r
                    K += 1
    counts = np.zeros(K, np.int64)
    D2 = np.empty((m, K, n))
    Hb = np.empty((3, 3))
    H = np.empty((3, 3))
    P = np.empty((3, n))
    for c in range(K):
        k, r = rows[c, 0], rows[c, 1]
        for i in range(3):
            Hb[i, 0], Hb[i, 2] = maps[r, i], maps[r, 3 + i]
        if not _off_column(Q, spots[c, 2], spots[c, 3], off_sw[k], maps[r], Hb):
            continue
        for i in range(3):
            for j in range(3):
                H[i, j] = (
                    Hb[i, 0] * to_bar[0, j] + Hb[i, 1] * to_bar[1, j] + Hb[i, 2] * to_bar[2, j]
                )
        det = (
            H[0, 0] * (H[1, 1] * H[2, 2] - H[1, 2] * H[2, 1])
            - H[0, 1] * (H[1, 0] * H[2, 2] - H[1, 2] * H[2, 0])
            + H[0, 2] * (H[1, 0] * H[2, 1] - H[1, 1] * H[2, 0])
        )
        counts[c] = _score(H, det, leds_h, Q, tol, sig, cap, facing, D2, c, P)
    return spots[:K], counts, D2


@jit
def _bar_map(Q, row, bar_s, out):
    """The bar's image from its LEDs found, ``row`` (L,) their spots (-1: none) at bar
    coordinates ``bar_s`` (L,): the total least-squares line through the spots (centroid C,
    direction u) and the 1D projective map t = (a s + b) / (c s + 1) of the bar coordinate
    onto the spots' place t along it, by linear least squares on a s + b - c s t = t. Writes
    the homography's columns h_s = c C + a u (with its third element c) and h_1 = C + b u
    (third element 1) into ``out`` (6,); False if fewer than 3 LEDs or the fit is singular."""
    L = len(row)
    k = 0
    for a in range(L):
        if row[a] >= 0:
            k += 1
    if k < 3:
        return False
    members = np.empty(k, np.int64)
    k = 0
    for a in range(L):
        if row[a] >= 0:
            members[k] = row[a]
            k += 1
    cx, cy, ang = _line_fit(Q, members)
    ux, uy = np.cos(ang), np.sin(ang)
    M = np.zeros((3, 3))
    g = np.zeros(3)
    x = np.empty(3)
    for a in range(L):
        if row[a] < 0:
            continue
        t = (Q[row[a], 0] - cx) * ux + (Q[row[a], 1] - cy) * uy
        x[0], x[1], x[2] = bar_s[a], 1.0, -bar_s[a] * t
        _add_row(M, g, x, t)
    sol = np.empty(3)
    if not _solve3(M, g, sol):
        return False
    a_, b_, c_ = sol[0], sol[1], sol[2]
    out[0], out[1], out[2] = c_ * cx + a_ * ux, c_ * cy + a_ * uy, c_
    out[3], out[4], out[5] = cx + b_ * ux, cy + b_ * uy, 1.0
    return True


@jit
def _off_column(Q, p, q, sw, bar, Hb):
    """The homography's middle column h_w (into Hb[:, 1]) from two off-line LEDs at bar
    coordinates ``sw`` (2, 2) (s, w) seen at spots p and q, the bar's columns ``bar`` (6,)
    (:func:`_bar_map`) fixed: (u, v, 1) x (h_s s + h_1 + h_w w) = 0 gives two equations
    linear in h_w per LED, solved by least squares (4 equations, 3 unknowns); False if
    singular."""
    M = np.zeros((3, 3))
    g = np.zeros(3)
    x = np.empty(3)
    for o in range(2):
        spot = p if o == 0 else q
        s, w = sw[o, 0], sw[o, 1]
        u, v = Q[spot, 0], Q[spot, 1]
        gx, gy, gz = bar[0] * s + bar[3], bar[1] * s + bar[4], bar[2] * s + bar[5]
        for e in range(2):
            if e == 0:
                x[0], x[1], x[2] = 0.0, -w, w * v
                rhs = gy - v * gz
            else:
                x[0], x[1], x[2] = w, 0.0, -w * u
                rhs = u * gz - gx
            _add_row(M, g, x, rhs)
    sol = np.empty(3)
    if not _solve3(M, g, sol):
        return False
    for i in range(3):
        Hb[i, 1] = sol[i]
    return True


@jit
def _add_row(M, g, x, rhs):
    """Add one equation x . sol = rhs to the normal equations M sol = g (in place)."""
    n = len(x)
    for i in range(n):
        g[i] += x[i] * rhs
        for j in range(n):
            M[i, j] += x[i] * x[j]


@jit
def _solve3(M, g, out):
    """Solve the 3 x 3 system M out = g by Cramer's rule; False if M is singular (its
    determinant below 1e-14 of the product of its diagonal: the normal equations of a
    rank-deficient fit)."""
    d = (
        M[0, 0] * (M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1])
        - M[0, 1] * (M[1, 0] * M[2, 2] - M[1, 2] * M[2, 0])
        + M[0, 2] * (M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0])
    )
    if not abs(d) > 1e-14 * abs(M[0, 0] * M[1, 1] * M[2, 2]):
        return False
    for c in range(3):
        A = M.copy()
        for i in range(3):
            A[i, c] = g[i]
        out[c] = (
            A[0, 0] * (A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1])
            - A[0, 1] * (A[1, 0] * A[2, 2] - A[1, 2] * A[2, 0])
            + A[0, 2] * (A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0])
        ) / d
    return True


@jit
def _whole_line(Q, members, ratio, tol):
    """:func:`whole_line`, compiled: the members sorted along the line, and whether the bar's
    order and its reverse fit."""
    K = len(members)
    cx, cy, a = _line_fit(Q, members)
    ux, uy = np.cos(a), np.sin(a)
    t = np.empty(K)
    for i in range(K):
        t[i] = (Q[members[i], 0] - cx) * ux + (Q[members[i], 1] - cy) * uy
    order = np.argsort(t, kind="mergesort")  # (the argsort compiled for _greedy)
    members, t = members[order], t[order]
    mid = K // 2
    fits = np.ones(2, np.bool_)
    for o in range(2):
        T = t if o == 0 else t[::-1]
        t1, t2, t3 = T[0], T[mid], T[K - 1]
        for i in range(K - 1):  # the last LED is t3 itself (0 / 0 in the closed form)
            k = ratio[i] * ((t2 - t1) / (t2 - t3))
            if not abs((t1 - k * t3) / (1.0 - k) - T[i]) <= tol:
                fits[o] = False
                break
    return members, fits


@dataclass(frozen=True)
class _BarTable:
    """The target side of :func:`bar_hypotheses`' homographies, for every pair (first, last)
    of bar LEDs found (by their place on the line, L x L) and every pair of LEDs off it (P)."""

    homogeneous: np.ndarray  # (3, N) the LEDs' (x, y, 1)
    general: np.ndarray  # (P, L, L) the 4 LEDs are in general position
    side1: np.ndarray  # (P, L, L) sign an image triangle (first, last, off LED 1) must have
    side2: np.ndarray  # (P, L, L) the same for off LED 2
    bar_s: np.ndarray  # (L,) the bar LEDs' coordinate along the bar (layout.s), mm
    off_sw: np.ndarray  # (P, 2, 2) each pair's off-line LEDs in bar coordinates (s, w), mm
    to_bar: np.ndarray  # (3, 3) target (x, y, 1) to bar coordinates (s, w, 1): a rotation


_BAR_TABLES: dict = {}


def _bar_table(xy: np.ndarray, layout: TargetLayout, facing: str) -> _BarTable:
    # Looked up per frame: by the layout object (cached per target, so never collected while
    # its table is here) and the LED positions it belongs to.
    key = (id(layout), facing)
    entry = _BAR_TABLES.get(key)
    if entry is None or entry[0] is not layout or entry[1] != xy.tobytes():
        entry = (layout, xy.tobytes(), _make_bar_table(xy, layout, facing))
        _BAR_TABLES[key] = entry
    return entry[2]


def _make_bar_table(xy: np.ndarray, layout: TargetLayout, facing: str) -> _BarTable:
    pairs = list(combinations(layout.off.tolist(), 2))
    n_line = len(layout.line)
    shape = (len(pairs), n_line, n_line)
    general = np.zeros(shape, bool)
    side1, side2 = np.zeros(shape), np.zeros(shape)
    # An image triangle's orientation is the target's times sign(det) of the map: with
    # image v down, -1 when the LEDs' +z side faces the camera (see facing_sign).
    want = -1.0 if facing == "+z" else 1.0
    for k, (o1, o2) in enumerate(pairs):
        for a, i in enumerate(layout.line.tolist()):
            for b, j in enumerate(layout.line.tolist()):
                leds4 = [i, j, o1, o2]
                if i == j or not in_general_position(xy[leds4]):
                    continue
                general[k, a, b] = True
                u = xy[j] - xy[i]
                for out, o in ((side1, o1), (side2, o2)):
                    v = xy[o] - xy[i]
                    out[k, a, b] = want * np.sign(u[0] * v[1] - u[1] * v[0])
    origin = xy[layout.line[0]]
    e = xy[layout.line[-1]] - origin
    e = e / np.linalg.norm(e)
    rot = np.array([e, [-e[1], e[0]]])  # rows: along the bar, across it (det +1)
    to_bar = np.eye(3)
    to_bar[:2, :2], to_bar[:2, 2] = rot, -rot @ origin
    off_sw = np.array([[rot @ (xy[o] - origin) for o in pair] for pair in pairs]).reshape(-1, 2, 2)
    return _BarTable(
        _homogeneous(xy), general, side1, side2, np.ascontiguousarray(layout.s, dtype=float),
        off_sw, to_bar,
    )  # fmt: skip


def _homogeneous(xy: np.ndarray) -> np.ndarray:
    """(3, N) rows x, y, 1 of the points ``xy`` (N, 2)."""
    return np.vstack([xy.T, np.ones(len(xy))])


_TRIANGLES = np.array([[3, 1, 2], [0, 3, 2], [0, 1, 3], [0, 1, 2]])


def _basis(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Projective basis of 4 points P (..., 4, 2), batched over the leading axes.

    The 3 x 3 matrix B with columns lambda_i (x_i, y_i, 1) for points 1 to 3 maps the canonical
    frame (e1, e2, e3, e1 + e2 + e3) onto the 4 points if B lambda = point 4: by Cramer's rule
    lambda_i is the signed area of the triangle of points 1 to 3 with point 4 in place of point
    i, over that of points 1 to 3. The common divisor is dropped (a homography does not see a
    scale), so no division: B is 0 nowhere, and its determinant, the product of the 4 triangles'
    areas, is 0 exactly when 3 of the points are collinear (no homography through them).

    Returns
    -------
    B : ndarray of shape (..., 3, 3)
    det : ndarray of shape (...)
        det(B).
    """
    x, y = P[..., 0], P[..., 1]
    X, Y = x[..., _TRIANGLES], y[..., _TRIANGLES]  # (..., 4, 3)
    area = (X[..., 1] - X[..., 0]) * (Y[..., 2] - Y[..., 0]) - (X[..., 2] - X[..., 0]) * (
        Y[..., 1] - Y[..., 0]
    )
    lam = area[..., :3]
    B = np.empty(lam.shape[:-1] + (3, 3))
    np.multiply(x[..., :3], lam, out=B[..., 0, :])
    np.multiply(y[..., :3], lam, out=B[..., 1, :])
    B[..., 2, :] = lam
    return B, lam.prod(axis=-1) * area[..., 3]


def _best(counts, D2, tol, min_count: int, limit: int):
    """The top hypotheses as full assignments (every LED its homography put on a spot).

    ``D2`` (M, K, N): each spot's squared distances from each hypothesis' LEDs. Where every LED
    has at most one spot within ``tol`` and no spot is within ``tol`` of two LEDs, the greedy
    assignment is that one-to-one match; otherwise :func:`greedy_assign`'s (compiled:
    :func:`_top_assignments`). Equal assignments are kept once, the first.
    """
    top, assign = _top_assignments(
        np.ascontiguousarray(counts, dtype=np.int64), D2, float(tol) * float(tol),
        int(min_count), int(limit),
    )  # fmt: skip
    out, seen = [], set()
    for k, a in zip(top.tolist(), assign):
        key = a.tobytes()
        if key not in seen:
            seen.add(key)
            out.append((int(counts[k]), a))
    return out


@jit
def _top_assignments(counts, D2, tol2, min_count, limit):
    """The ``limit`` hypotheses with the most LEDs (a stable order), those with at least
    ``min_count``, and their assignments (T, N) (see :func:`_best`)."""
    order = np.argsort(-counts.astype(np.float64), kind="mergesort")[:limit]  # see _line_sets
    top = order[counts[order] >= min_count]
    M, N = D2.shape[0], D2.shape[2]
    assign = np.full((len(top), N), -1, np.intp)
    per_spot = np.zeros(M, np.int64)
    for t in range(len(top)):
        k = top[t]
        easy = True
        per_spot[:] = 0
        for j in range(N):
            n_near = 0
            for s in range(M):
                if D2[s, k, j] <= tol2:  # False for NaN
                    n_near += 1
                    per_spot[s] += 1
                    if n_near == 1:
                        assign[t, j] = s
            if n_near > 1:
                easy = False
        for s in range(M):
            if per_spot[s] > 1:
                easy = False
        if not easy:
            Dt = np.empty((N, M))
            for j in range(N):
                for s in range(M):
                    Dt[j, s] = D2[s, k, j]
            best = _greedy(Dt, tol2)
            for j in range(N):  # (not _set_row: a second, int64 version of it to compile)
                assign[t, j] = best[j]
    return top, assign


MAX_BASIS_SPOTS = 12  # more spots: the M^4 ordered quadruples are not searched


def basis_hypotheses(
    leds: np.ndarray,
    layout: TargetLayout,
    Q: np.ndarray,
    match_tol: float,
    facing: str,
    max_bases: int = 4,
    max_spots: int = MAX_BASIS_SPOTS,
    calibrated: bool = False,
    sig: float = 0.0,
) -> list[tuple[int, np.ndarray]]:
    """Starting assignments from every ordered spot 4-tuple onto the best 4-LED bases.

    Tries the first ``max_bases`` bases (so that some LEDs may be missing); with more than
    ``max_spots`` spots the search (M^4 tuples) is not attempted. Arguments as
    :func:`bar_hypotheses`; ``calibrated``: Q are normalized points (a camera is known), which
    ranks the orderings of a 4-LED target (:func:`_rigid_best`); ``sig``: as
    :func:`bar_hypotheses`.
    """
    m = len(Q)
    if m < 4 or m > max_spots or not layout.basis:
        return []
    xy = leds[:, :2]
    xy_h = _homogeneous(xy)
    tuples = np.array(list(permutations(range(m), 4)))
    # The spots' side of every homography once, each basis' side per basis: a homography
    # through 4 points in general position is B_dst B_src^-1 (B their projective bases).
    B, det = _basis(Q[tuples])
    out = []
    n = len(leds)
    for quad in layout.basis[:max_bases]:
        src, src_det = _basis(xy[list(quad)])
        H = B @ np.linalg.inv(src)
        cap = _layout_cap(Q, xy, sig)
        counts, D2 = score_homographies(H, det / src_det, xy_h, Q, match_tol, facing, sig, cap)
        if n == 4:
            out += _rigid_best(H, counts, tuples, quad, calibrated)
        else:
            out += _best(counts, D2, match_tol, 5, 10)
    out.sort(key=lambda h: -h[0])
    return out


def _rigid_best(H, counts, tuples, quad, calibrated: bool, limit: int = 12):
    """A 4-LED target: every ordered 4 spots fit its homography exactly, so rank them by how
    close the homography is to a view of a rigid plane (on normalized points, its first two
    columns orthogonal and of equal length); without a camera (``calibrated`` False) there is
    nothing to rank by, and every ordering is as good (the caller then rejects the frame)."""
    valid = np.flatnonzero(counts >= 4)
    if len(valid) == 0:
        return []
    if calibrated:
        h1, h2 = H[valid, :, 0], H[valid, :, 1]
        n1, n2 = np.linalg.norm(h1, axis=1), np.linalg.norm(h2, axis=1)
        err = np.abs(np.sum(h1 * h2, axis=1)) / (n1 * n2) + np.abs(n1 - n2) / (n1 + n2)
        valid = valid[np.argsort(err, kind="stable")]
    out = []
    for k in valid[:limit].tolist():
        a = np.full(4, -1)
        a[list(quad)] = tuples[k]
        out.append((4, a))
    return out
