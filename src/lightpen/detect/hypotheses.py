"""Candidate LED assignments for identification, from the target's geometry.

* :func:`target_layout`: the target's longest line of LEDs (the paper's bar: 6 of 8) and its
  4-LED sets in general position, best conditioned first.
* :func:`bar_hypotheses`: for targets with a line of at least 4 LEDs. Image lines through at
  least 4 spots; 1D projective maps from 3 spot / LED pairs (order kept or reversed, as a
  perspective view of a line keeps it) that predict the bar's other LEDs on the line (the
  cross-ratio test, vectorized over all triples); then homographies through the two outermost
  bar LEDs found and two off-line LEDs, scored by how many LEDs they predict onto spots.
* :func:`basis_hypotheses`: for other planar targets, homographies from every ordered 4-tuple of
  spots onto the best-conditioned 4-LED sets.

Each hypothesis is the assignment of every LED its homography predicts onto a spot, with that
count; the caller verifies it (:mod:`lightpen.detect.identify`). Everything is batched NumPy:
there is no library for these projective-invariant searches.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations, permutations

import numpy as np

from ..pose import in_general_position
from ..target import Target

__all__ = ["TargetLayout", "target_layout", "bar_hypotheses", "basis_hypotheses"]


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


def line_sets(Q: np.ndarray, tol: float, min_count: int) -> list[np.ndarray]:
    """Sets of at least ``min_count`` points of ``Q`` (M, 2) on one line, largest first.

    Every pair of points proposes a line; its inliers (distance <= ``tol``) are refitted by
    total least squares and taken again.
    """
    m = len(Q)
    if m < min_count:
        return []
    i, j = np.triu_indices(m, 1)
    d = Q[j] - Q[i]
    norm = np.hypot(d[:, 0], d[:, 1])
    keep = norm > 0
    i, d, norm = i[keep], d[keep], norm[keep]
    nrm = np.column_stack([-d[:, 1], d[:, 0]]) / norm[:, None]
    dist = np.abs(np.einsum("pk,pmk->pm", nrm, Q[None, :, :] - Q[i][:, None, :]))
    inl = dist <= tol
    counts = inl.sum(axis=1)
    seen, refit, out = set(), set(), []
    for p in np.argsort(-counts, kind="stable"):
        if counts[p] < min_count:
            break
        members = np.flatnonzero(inl[p])
        if members.tobytes() in refit:
            continue
        refit.add(members.tobytes())
        c = Q[members].mean(axis=0)
        _, _, vt = np.linalg.svd(Q[members] - c)
        members = np.flatnonzero(np.abs((Q - c) @ vt[1]) <= tol)
        key = members.tobytes()
        if len(members) >= min_count and key not in seen:
            seen.add(key)
            out.append(members)
    return out


def line_maps(
    Q: np.ndarray, members: np.ndarray, s: np.ndarray, tol: float, keep: int
) -> list[tuple[int, np.ndarray]]:
    """1D projective maps of the bar's LED coordinates ``s`` (L,) onto an image line.

    Returns
    -------
    list of (count, assignment)
        ``assignment`` of shape (L,): the spot (index into Q) of each bar LED or -1; at least 4
        LEDs matched within ``tol``, most first, distinct.
    """
    c = Q[members].mean(axis=0)
    _, _, vt = np.linalg.svd(Q[members] - c)
    t = (Q[members] - c) @ vt[0]
    order = np.argsort(t)
    members, t = members[order], t[order]
    it = np.array(list(combinations(range(len(t)), 3)))
    js = np.array(list(combinations(range(len(s)), 3)))
    ii = np.repeat(it, len(js), axis=0)
    jj = np.tile(js, (len(it), 1))
    ii = np.concatenate([ii, ii])
    jj = np.concatenate([jj, jj[:, ::-1]])  # order kept, then reversed
    t1, t2, t3 = t[ii].T
    s1, s2, s3 = s[jj].T
    # The cross-ratio is kept: (t - t1)(t2 - t3) / ((t - t3)(t2 - t1)) equals the same of s,
    # solved for t at every bar LED's s (closed form, vectorized over all triple pairs).
    with np.errstate(divide="ignore", invalid="ignore"):
        r = ((s[None, :] - s1[:, None]) * (s2 - s3)[:, None]) / (
            (s[None, :] - s3[:, None]) * (s2 - s1)[:, None]
        )
        k = r * ((t2 - t1) / (t2 - t3))[:, None]
        pred = (t1[:, None] - k * t3[:, None]) / (1.0 - k)
    # Exact at the 3 LEDs that define it (r is 0/0 at s3).
    rows = np.arange(len(ii))
    pred[rows, jj[:, 0]], pred[rows, jj[:, 1]], pred[rows, jj[:, 2]] = t1, t2, t3
    # A view of a line in front of the camera is monotone (no vanishing point between LEDs).
    steps = np.diff(pred, axis=1)
    ok = np.all(np.isfinite(pred), axis=1) & (np.all(steps > 0, axis=1) | np.all(steps < 0, axis=1))
    pred = pred[ok]
    if len(pred) == 0:
        return []
    near, dist = _nearest_sorted(t, pred)
    hit = dist <= tol
    assign = np.where(hit, members[near], -1)
    counts = hit.sum(axis=1)
    enough = counts >= 4
    if not np.any(enough):
        return []
    assign, counts = assign[enough], counts[enough]
    codes = (assign + 1) @ (len(Q) + 1) ** np.arange(assign.shape[1], dtype=np.int64)
    _, first = np.unique(codes, return_index=True)
    assign, counts = assign[first], counts[first]
    # A spot may serve one LED only.
    srt = np.sort(np.where(assign >= 0, assign, -np.arange(1, assign.shape[1] + 1)), axis=1)
    injective = np.all(srt[:, 1:] != srt[:, :-1], axis=1)
    assign, counts = assign[injective], counts[injective]
    order = np.argsort(-counts, kind="stable")[:keep]
    return [(int(counts[k]), assign[k]) for k in order]


def _nearest_sorted(t: np.ndarray, x: np.ndarray):
    """Index into sorted ``t`` of the nearest value to each ``x``, and the distance."""
    j = np.clip(np.searchsorted(t, x), 1, len(t) - 1)
    left, right = t[j - 1], t[j]
    use_left = (x - left) < (right - x)
    near = np.where(use_left, j - 1, j)
    return near, np.abs(x - t[near])


def homographies(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Batched homographies from 4 correspondences.

    Parameters
    ----------
    src, dst : ndarray of shape (K, 4, 2)

    Returns
    -------
    ndarray of shape (K, 3, 3)
        By the direct linear transform with h33 = 1; NaN where singular.
    """
    K = len(src)
    x, y = src[..., 0], src[..., 1]
    u, v = dst[..., 0], dst[..., 1]
    A = np.zeros((K, 8, 8))
    b = np.zeros((K, 8))
    A[:, 0::2, 0], A[:, 0::2, 1], A[:, 0::2, 2] = x, y, 1
    A[:, 0::2, 6], A[:, 0::2, 7] = -x * u, -y * u
    A[:, 1::2, 3], A[:, 1::2, 4], A[:, 1::2, 5] = x, y, 1
    A[:, 1::2, 6], A[:, 1::2, 7] = -x * v, -y * v
    b[:, 0::2], b[:, 1::2] = u, v
    H = np.full((K, 9), np.nan)
    ok = np.abs(np.linalg.det(A)) > 1e-300
    if np.any(ok):
        H[ok, :8] = np.linalg.solve(A[ok], b[ok][..., None])[..., 0]
        H[ok, 8] = 1.0
    return H.reshape(K, 3, 3)


def score_homographies(
    H: np.ndarray, xy: np.ndarray, Q: np.ndarray, tol: float, facing: str
) -> tuple[np.ndarray, np.ndarray]:
    """How many LEDs ``xy`` (N, 2) each homography (K, 3, 3) predicts within ``tol`` of a spot.

    A homography that puts the line at infinity between LEDs, or shows the target from the side
    its LEDs do not face (see :func:`facing_sign`), counts 0.

    Returns
    -------
    counts : ndarray of shape (K,)
    pred : ndarray of shape (K, N, 2)
        Predicted LED points.
    """
    p = np.einsum("kij,nj->kni", H, np.column_stack([xy, np.ones(len(xy))]))
    w = p[..., 2]
    sign = np.sign(w[:, 0])
    valid = np.all(w * sign[:, None] > 0, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        if facing != "any":
            valid &= facing_sign(sign * np.linalg.det(np.nan_to_num(H)), facing)
        pred = p[..., :2] / w[..., None]
        D = np.hypot(
            pred[..., None, 0] - Q[None, None, :, 0], pred[..., None, 1] - Q[None, None, :, 1]
        )
        hit = np.nan_to_num(D.min(axis=2), nan=np.inf) <= tol
    return np.where(valid, hit.sum(axis=1), 0), pred


def greedy_assign(pred: np.ndarray, Q: np.ndarray, tol: float) -> np.ndarray:
    """Assign each predicted LED (N, 2) to the nearest free spot of Q (M, 2) within ``tol``,
    closest pairs first; -1 where none."""
    out = np.full(len(pred), -1)
    if len(Q) == 0:
        return out
    with np.errstate(invalid="ignore"):
        D = np.hypot(pred[:, None, 0] - Q[None, :, 0], pred[:, None, 1] - Q[None, :, 1])
        ii, jj = np.nonzero(D <= tol)
    used = set()
    for k in np.argsort(D[ii, jj], kind="stable"):
        i, j = ii[k], jj[k]
        if out[i] < 0 and j not in used:
            out[i] = j
            used.add(j)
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
) -> list[tuple[int, np.ndarray]]:
    """Starting assignments for a bar target (see the module notes), best first.

    Parameters
    ----------
    leds : ndarray of shape (N, 3)
    layout : TargetLayout
        With a line of at least 4 LEDs and at least 2 LEDs off it.
    Q : ndarray of shape (M, 2)
        Spots (identification coordinates).
    line_tol, match_tol : float
        In the units of Q.
    facing : str

    Returns
    -------
    hypotheses : list of (count, assignment of shape (N,))
    bar_count : int
        Most bar LEDs matched on one image line (0 if no line of 4 spots matches the bar).
    """
    n = len(leds)
    xy = leds[:, :2]
    line_hyps = []
    for members in line_sets(Q, line_tol, 4)[:6]:
        for count, a in line_maps(Q, members, layout.s, match_tol, keep=12):
            full = np.full(n, -1)
            full[layout.line] = a
            line_hyps.append((count, full))
    if not line_hyps or len(layout.off) < 2:
        return [], 0
    best_line = max(c for c, _ in line_hyps)
    src, dst = [], []
    for count, a in line_hyps:
        if count < best_line - 1:
            continue
        found = layout.line[a[layout.line] >= 0]
        used = np.zeros(len(Q), bool)
        used[a[a >= 0]] = True
        free = np.flatnonzero(~used)
        if len(free) < 2:
            continue
        pairs = free[_PAIRS(len(free))]  # (P, 2) ordered pairs of free spots
        for o1, o2 in combinations(layout.off, 2):
            leds4 = np.array([found[0], found[-1], o1, o2])
            if not _general(xy, leds4):
                continue
            spots4 = np.column_stack(
                [np.full(len(pairs), a[found[0]]), np.full(len(pairs), a[found[-1]]), pairs]
            )
            src.append(np.broadcast_to(xy[leds4], (len(pairs), 4, 2)))
            dst.append(Q[spots4])
    if not src:
        return [], best_line
    H = homographies(np.concatenate(src), np.concatenate(dst))
    counts, pred = score_homographies(H, xy, Q, match_tol, facing)
    return _best(counts, pred, Q, match_tol, 5, 24), best_line


_PAIR_CACHE: dict = {}


def _PAIRS(m: int) -> np.ndarray:
    """Ordered pairs of distinct indices below m, shape (m (m - 1), 2)."""
    if m not in _PAIR_CACHE:
        _PAIR_CACHE[m] = np.array(list(permutations(range(m), 2)), dtype=int).reshape(-1, 2)
    return _PAIR_CACHE[m]


_GENERAL_CACHE: dict = {}


def _general(xy: np.ndarray, leds4: np.ndarray) -> bool:
    key = (xy.tobytes(), leds4.tobytes())
    if key not in _GENERAL_CACHE:
        _GENERAL_CACHE[key] = in_general_position(xy[leds4])
    return _GENERAL_CACHE[key]


def _best(counts, pred, Q, tol, min_count: int, limit: int):
    """The top hypotheses as full assignments (every LED its homography put on a spot)."""
    out, seen = [], set()
    for k in np.argsort(-counts, kind="stable")[:limit]:
        if counts[k] < min_count:
            break
        a = greedy_assign(pred[k], Q, tol)
        if a.tobytes() not in seen:
            seen.add(a.tobytes())
            out.append((int(counts[k]), a))
    return out


def basis_hypotheses(
    leds: np.ndarray,
    layout: TargetLayout,
    Q: np.ndarray,
    match_tol: float,
    facing: str,
    max_bases: int = 4,
    max_spots: int = 12,
) -> list[tuple[int, np.ndarray]]:
    """Starting assignments from every ordered spot 4-tuple onto the best 4-LED bases.

    Tries the first ``max_bases`` bases (so that some LEDs may be missing); with more than
    ``max_spots`` spots the search (M^4 tuples) is not attempted. Arguments as
    :func:`bar_hypotheses`.
    """
    m = len(Q)
    if m < 4 or m > max_spots or not layout.basis:
        return []
    xy = leds[:, :2]
    tuples = np.array(list(permutations(range(m), 4)))
    out = []
    for quad in layout.basis[:max_bases]:
        quad = list(quad)
        src = np.ascontiguousarray(np.broadcast_to(xy[quad], (len(tuples), 4, 2)))
        counts, pred = score_homographies(homographies(src, Q[tuples]), xy, Q, match_tol, facing)
        out += _best(counts, pred, Q, match_tol, 5, 10)
    out.sort(key=lambda h: -h[0])
    return out
