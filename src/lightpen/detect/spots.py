"""Bright spots in a grey frame: threshold from background statistics, components, centres.

Steps, each a pass over as little of the frame as it can:

1. :func:`background_stats`: robust background level and noise from a sub-sampled grid of the
   frame (about 4000 pixels): a plane through the medians of 8 x 8 tiles models the
   background (and its gradient); the threshold is the plane's highest value plus
   ``threshold_sigma`` robust noise stds (1.4826 x the median absolute deviation about the
   plane).
2. :func:`candidate_windows`: one pass of ``cv2.compare`` + ``cv2.findNonZero`` over every
   ``scan_rows``-th row finds the bright pixels; they are grouped into windows by the connected
   components of a coarse grid of ``cell`` x ``cell`` px cells.
3. In each window, OpenCV's ``connectedComponentsWithStats`` at full resolution gives the spots;
   spots too small (hot pixels, noise), too large (glare), too elongated (streaks) or cut by the
   image border are dropped and counted by reason.
4. Each kept spot is centred (:mod:`lightpen.detect.centroid`) in a patch around it, with the
   local background from the patch's outer ring.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from .centroid import fit_disc, fit_gauss, ring_background, second_moments, weighted_centroid
from .options import DetectOptions

__all__ = [
    "FrameRejected",
    "BackgroundStats",
    "Spots",
    "background_stats",
    "candidate_windows",
    "find_spots",
]


class FrameRejected(Exception):
    """A frame that cannot be used; ``reason`` says why (one line)."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True)
class BackgroundStats:
    """Robust background of a frame, DN.

    Parameters
    ----------
    level : float
        Highest value of the fitted background plane.
    noise : float
        Robust std of the background noise.
    threshold : float
        Pixels strictly above it are spot pixels.
    saturation : float
        Pixel value counted as saturated.
    """

    level: float
    noise: float
    threshold: float
    saturation: float


@dataclass(frozen=True)
class Spots:
    """The spots of one frame with a quality record per spot.

    Parameters
    ----------
    xy : ndarray of shape (M, 2)
        Sub-pixel centres, px (frame coordinates).
    area : ndarray of shape (M,)
        Pixels above the threshold.
    peak : ndarray of shape (M,)
        Brightest pixel, DN.
    flux : ndarray of shape (M,)
        Background-subtracted sum, DN.
    saturated : ndarray of shape (M,)
        Number of saturated pixels (a saturated spot is centred less precisely).
    elongation : ndarray of shape (M,)
        Ratio of the principal axes of the intensity distribution.
    background : ndarray of shape (M,)
        Local background, DN.
    fit_ok : ndarray of shape (M,), bool
        The model fit converged (always True for the centroid).
    stats : BackgroundStats
    dropped : dict of str to int
        Components dropped, by reason.
    """

    xy: np.ndarray
    area: np.ndarray
    peak: np.ndarray
    flux: np.ndarray
    saturated: np.ndarray
    elongation: np.ndarray
    background: np.ndarray
    fit_ok: np.ndarray
    stats: BackgroundStats
    dropped: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.xy)

    def subset(self, index) -> Spots:
        """The spots at ``index`` (array of indices or mask)."""
        return Spots(
            self.xy[index],
            self.area[index],
            self.peak[index],
            self.flux[index],
            self.saturated[index],
            self.elongation[index],
            self.background[index],
            self.fit_ok[index],
            self.stats,
            dict(self.dropped),
        )


def _saturation_level(image: np.ndarray, options: DetectOptions) -> float:
    if options.saturation is not None:
        return float(options.saturation)
    if np.issubdtype(image.dtype, np.integer):
        return float(np.iinfo(image.dtype).max)
    return float("inf")


def background_stats(image: np.ndarray, options: DetectOptions) -> BackgroundStats:
    """Background level, noise and spot threshold of a frame (see the module notes).

    The background is modelled as a plane fitted to the medians of 8 x 8 tiles of a sub-sampled
    grid (tiles far off the plane, such as glare, left out); the level is the plane's highest
    value in the frame and the noise the robust std of the samples about the plane.

    Raises
    ------
    FrameRejected
        If most of the frame is saturated, or the threshold reaches the saturation level.
    """
    H, W = image.shape
    step = max(1, int(np.sqrt(H * W / 4096.0)))  # about 4096 samples: the MAD to 2 %
    s = image[step // 2 :: step, step // 2 :: step].astype(np.float32)
    ny, nx = s.shape
    sat = _saturation_level(image, options)
    if np.mean(s >= sat) > 0.5:
        raise FrameRejected("over-exposed: most of the frame is saturated")
    ty, tx = max(1, min(8, ny // 8)), max(1, min(8, nx // 8))
    by, bx = ny // ty, nx // tx
    tiles = s[: ty * by, : tx * bx].reshape(ty, by, tx, bx).transpose(0, 2, 1, 3)
    med = np.median(tiles.reshape(ty * tx, by * bx), axis=1)
    # Tile centres in frame pixels, a plane through the medians (robust refit without outliers).
    cy = (np.arange(ty) * by + (by - 1) / 2) * step + step // 2
    cx = (np.arange(tx) * bx + (bx - 1) / 2) * step + step // 2
    gy, gx = np.meshgrid(cy, cx, indexing="ij")
    A = np.column_stack([np.ones(ty * tx), gx.ravel() / W, gy.ravel() / H])
    coef = np.array([np.median(med), 0.0, 0.0])  # start flat, at the median tile
    for _ in range(3):
        r = med - A @ coef
        spread = 1.4826 * np.median(np.abs(r - np.median(r)))
        keep = np.abs(r) <= max(3.0 * spread, 1.0)
        if keep.sum() >= 3:
            coef, *_ = np.linalg.lstsq(A[keep], med[keep], rcond=None)
    ys = (np.arange(ny) * step + step // 2) / H
    xs = (np.arange(nx) * step + step // 2) / W
    resid = s - (coef[0] + coef[1] * xs[None, :] + coef[2] * ys[:, None])
    noise = 1.4826 * float(np.median(np.abs(resid - np.median(resid))))
    level = float(coef[0] + max(coef[1], 0.0) + max(coef[2], 0.0))  # highest corner
    threshold = level + max(options.threshold_sigma * noise, options.min_contrast)
    if threshold >= sat:
        raise FrameRejected(
            f"background too bright (level {level:g}, threshold {threshold:g} at or above "
            f"saturation {sat:g}): no LED can stand out"
        )
    return BackgroundStats(level, noise, threshold, sat)


def candidate_windows(
    image: np.ndarray, threshold: float, options: DetectOptions
) -> list[tuple[int, int, int, int]]:
    """Windows (x0, y0, x1, y1) around groups of bright pixels (see the module notes).

    Raises
    ------
    FrameRejected
        If more than ``max_bright_fraction`` of the scanned pixels are above the threshold.
    """
    H, W = image.shape
    r = int(options.scan_rows)
    view = image[::r] if r > 1 else image
    mask = cv2.compare(view, float(threshold), cv2.CMP_GT)
    pts = cv2.findNonZero(mask)
    if pts is None:
        return []
    pts = pts.reshape(-1, 2)
    if len(pts) > options.max_bright_fraction * view.size:
        frac = len(pts) / view.size
        raise FrameRejected(
            f"over-exposed: {100 * frac:.1f} % of the frame is above the spot threshold"
        )
    c = int(options.cell)
    cx, cy = pts[:, 0] // c, (pts[:, 1] * r) // c
    grid = np.zeros(((H + c - 1) // c, (W + c - 1) // c), np.uint8)
    grid[cy, cx] = 1
    n, lab, st, _ = cv2.connectedComponentsWithStats(grid, connectivity=8)
    counts = np.bincount(lab[cy, cx], minlength=n)
    m = max(c, int(np.ceil(options.margin_px)) + 2)
    out = []
    for j in range(1, n):
        if counts[j] * r < options.min_area:
            continue  # too few bright pixels for an LED: skip the window altogether
        gx, gy, gw, gh = st[j, :4]
        out.append(
            (
                max(gx * c - m, 0),
                max(gy * c - m, 0),
                min((gx + gw) * c + m, W),
                min((gy + gh) * c + m, H),
            )
        )
    return out


def _merge_windows(search, W: int, H: int) -> list[tuple[int, int, int, int]]:
    """Clip windows to the frame and merge overlapping ones (each spot is then seen once)."""
    boxes = []
    for x0, y0, x1, y1 in search:
        x0, y0 = max(int(np.floor(x0)), 0), max(int(np.floor(y0)), 0)
        x1, y1 = min(int(np.ceil(x1)), W), min(int(np.ceil(y1)), H)
        if x1 > x0 and y1 > y0:
            boxes.append([x0, y0, x1, y1])
    merged = True
    while merged:
        merged = False
        out = []
        for b in boxes:
            for m in out:
                if b[0] < m[2] and m[0] < b[2] and b[1] < m[3] and m[1] < b[3]:
                    m[0], m[1] = min(m[0], b[0]), min(m[1], b[1])
                    m[2], m[3] = max(m[2], b[2]), max(m[3], b[3])
                    merged = True
                    break
            else:
                out.append(list(b))
        boxes = out
    return [tuple(b) for b in boxes]


def _disc_kernel(radius: float) -> np.ndarray:
    r = int(np.ceil(radius))
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def find_spots(
    image: np.ndarray,
    options: DetectOptions | None = None,
    search: list | None = None,
    stats: BackgroundStats | None = None,
) -> Spots:
    """Find and centre the spots of a grey frame.

    Parameters
    ----------
    image : ndarray of shape (H, W), uint8 or uint16
    options : DetectOptions, optional
    search : list of (x0, y0, x1, y1), optional
        Search only these windows (tracking); default: the whole frame.
    stats : BackgroundStats, optional
        Background statistics, if already known.

    Raises
    ------
    FrameRejected
        Over-exposed or saturated frame.
    """
    options = options or DetectOptions()
    H, W = image.shape
    stats = stats or background_stats(image, options)
    T = stats.threshold
    if search is None:
        windows = candidate_windows(image, T, options)
    else:
        windows = _merge_windows(search, W, H)
    dropped: dict[str, int] = {}

    def drop(reason):
        dropped[reason] = dropped.get(reason, 0) + 1

    grow = _disc_kernel(options.margin_px) if options.margin_px > 0 else None
    pad = int(np.ceil(options.margin_px)) + 1
    rows = []
    for wx0, wy0, wx1, wy1 in windows:
        sub = image[wy0:wy1, wx0:wx1]
        mask = cv2.compare(sub, float(T), cv2.CMP_GT)
        # Grana's block-based labelling: 2.5x faster than the default on small windows.
        n, lab, st, _ = cv2.connectedComponentsWithStatsWithAlgorithm(
            mask, 8, cv2.CV_32S, cv2.CCL_GRANA
        )
        wh, ww = sub.shape
        for j in range(1, n):
            bx, by, bw, bh, area = (int(v) for v in st[j])
            if area < options.min_area:
                drop("too small")
                continue
            if area > options.max_area:
                drop("too large")
                continue
            if bx + wx0 == 0 or by + wy0 == 0 or bx + bw + wx0 == W or by + bh + wy0 == H:
                drop("cut by the image border")
                continue
            if bx == 0 or by == 0 or bx + bw == ww or by + bh == wh:
                # Part of a neighbouring window's spot (a group's window holds all of its own
                # spots' pixels), or of a spot only partly inside a tracking window: skip.
                continue
            px0, py0 = max(bx - pad, 0), max(by - pad, 0)
            px1, py1 = min(bx + bw + pad, ww), min(by + bh + pad, wh)
            if (px0, py0, px1, py1) != (bx - pad, by - pad, bx + bw + pad, by + bh + pad):
                if wx0 + px0 == 0 or wy0 + py0 == 0 or wx0 + px1 == W or wy0 + py1 == H:
                    drop("too close to the image border")
                    continue
            row = _centre_one(
                sub[py0:py1, px0:px1], lab[py0:py1, px0:px1] == j, stats, grow, options
            )
            if isinstance(row, str):
                drop(row)
                continue
            x, y = row[0] + wx0 + px0, row[1] + wy0 + py0
            rows.append((x, y, area) + row[2:])
    if rows:
        a = np.array(rows, dtype=np.float64)
        # Overlapping tracking windows can hold the same spot twice.
        if search is not None and len(a) > 1:
            keep = np.ones(len(a), bool)
            for i in range(len(a)):
                if keep[i]:
                    d = np.hypot(a[i + 1 :, 0] - a[i, 0], a[i + 1 :, 1] - a[i, 1])
                    keep[i + 1 :] &= d > 1.0
            a = a[keep]
    else:
        a = np.zeros((0, 9))
    return Spots(
        xy=a[:, 0:2].copy(),
        area=a[:, 2].astype(np.int64),
        peak=a[:, 3].copy(),
        flux=a[:, 4].copy(),
        saturated=a[:, 5].astype(np.int64),
        elongation=a[:, 6].copy(),
        background=a[:, 7].copy(),
        fit_ok=a[:, 8].astype(bool),
        stats=stats,
        dropped=dropped,
    )


def _centre_one(raw, comp, stats: BackgroundStats, grow, options: DetectOptions):
    """Centre one component; a tuple (x, y, peak, flux, saturated, elongation, bg, ok) in patch
    coordinates, or the reason (str) it is dropped."""
    patch = raw.astype(np.float64)
    bg = ring_background(patch)
    if grow is not None:
        region = cv2.dilate(comp.view(np.uint8), grow).astype(bool)
    else:
        region = comp
    x, y, flux = weighted_centroid(patch, region, bg)
    if not flux > 0:
        return "no flux above the local background"
    moments = second_moments(patch, region, bg, x, y)
    cxx, cxy, cyy = moments
    tr, det = cxx + cyy, cxx * cyy - cxy * cxy
    disc = np.sqrt(max(tr * tr / 4 - det, 0.0))
    l1, l2 = tr / 2 + disc, tr / 2 - disc
    elong = float(np.sqrt(l1 / l2)) if l2 > 0 else float("inf")
    if elong > options.max_elongation:
        return "too elongated"
    peak = float(patch[comp].max())
    nsat = int(np.count_nonzero(patch[comp] >= stats.saturation))
    ok = True
    if options.centring != "centroid":
        valid = region & (patch < stats.saturation)
        if options.centring == "gauss":
            x, y, ok = fit_gauss(patch, valid, x, y, bg, moments)
        else:
            x, y, ok = fit_disc(patch, valid, x, y, bg, moments)
    return (x, y, peak, flux, nsat, elong, bg, float(ok))
