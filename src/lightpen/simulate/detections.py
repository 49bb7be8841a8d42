"""Detected spots with ground truth, without images: the input identification sees.

For testing and benchmarking :func:`lightpen.detect.identify` at volume (rendering frames costs
milliseconds each): the true image points of a session's LEDs with centring noise, some LEDs
occluded, and distractors (reflections, other lights) in random order.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError

__all__ = ["detected_spots"]


def detected_spots(
    points: np.ndarray,
    rng=None,
    noise_px: float = 0.02,
    occlude: float = 0.0,
    n_distractors: int = 0,
    frame_size: tuple[int, int] | None = None,
    min_gap_px: float = 30.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Spots a detector would report for one frame, in random order.

    Parameters
    ----------
    points : ndarray of shape (N, 2)
        True image points of the LEDs, px (NaN where out of view).
    rng : int, numpy.random.Generator or None
        Passed to ``np.random.default_rng``.
    noise_px : float
        Centring noise std per coordinate, px.
    occlude : float
        Probability that an LED in view is hidden.
    n_distractors : int
        Distractors tried: even ones near the line through two random LEDs (15 px scatter, the
        hard case for a bar target), odd ones anywhere in the frame; each is kept only if at
        least ``min_gap_px`` from every LED (a spot that merges with an LED is another matter).
    frame_size : (width, height), optional
        Needed with more than one distractor.

    Returns
    -------
    spots : ndarray of shape (M, 2)
    seen : ndarray of shape (N,), bool
        The LEDs among the spots.
    """
    if n_distractors > 1 and frame_size is None:
        raise InputError("frame_size is needed for distractors anywhere in the frame")
    rng = np.random.default_rng(rng)
    pts = np.asarray(points, dtype=np.float64)
    seen = np.isfinite(pts[:, 0]) & (rng.random(len(pts)) >= occlude)
    spots = [pts[seen] + noise_px * rng.standard_normal((seen.sum(), 2))]
    known = pts[np.isfinite(pts[:, 0])]
    for j in range(n_distractors):
        if j % 2 == 0:
            a, b = rng.choice(len(known), 2, replace=False)
            q = known[a] + rng.uniform(-0.2, 1.2) * (known[b] - known[a]) + rng.normal(0, 15, 2)
        else:
            q = rng.uniform([0, 0], frame_size)
        if np.hypot(*(known - q).T).min() > min_gap_px:
            spots.append(q[None])
    stacked = np.vstack(spots)
    return stacked[rng.permutation(len(stacked))], seen
