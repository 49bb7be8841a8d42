"""The measuring report's figures (matplotlib, Agg), each built from a run's own arrays.

As in :mod:`lightpen.report.figures` (whose figure factory and PNG renderer these share), each
``fig_*`` returns an unrendered :class:`matplotlib.figure.Figure` (or None when the run has
nothing for it), so that tests can read the plotted data back from the artists. Artists that
tests look up carry a ``gid``: ``window:<point>``, ``point:<point>``, ``frames:<point>``,
``band:<point>`` and ``ellipse:<point>``.

Frames are placed on the horizontal axis by their sequence number in the run (0-based): frames
carry no time stamps, and a live camera's frames come at its own rate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Ellipse

from ..measuring.run import MeasureResult
from .figures import _figure, _plain

__all__ = [
    "KIND_STYLE",
    "PLANES",
    "RunFrames",
    "frame_kinds",
    "ellipse_magnification",
    "fig_tip_trace",
    "fig_point_scatter",
    "fig_points_planes",
    "fig_frame_rms",
]

# What became of each frame, and how it is drawn (label, colour, marker).
KIND_STYLE = {
    "point": ("in a point", "C0", "o"),
    "moving": ("moving (in no point)", "C1", "^"),
    "outlier": ("outlier (dropped)", "C6", "D"),
    "held": ("held (point already taken)", "0.55", "."),
    "other": ("in no point (other reason)", "C8", "s"),
    "rejected": ("rejected (no tip)", "C3", "|"),
}
_AXES = "xyz"
_WINDOW_COLOURS = ("C0", "C9")
_MAX_POINT_LABELS = 40  # past this many points, names over the windows would overlap


@dataclass(frozen=True)
class RunFrames:
    """Each frame's place in the run, in frame order.

    Parameters
    ----------
    names : tuple of str
    kinds : tuple of str
        Keys of :data:`KIND_STYLE`.
    point : tuple of str or None
        Name of the point a frame went into (None for the others).
    tips : ndarray of shape (K, 3)
        Tip in the camera frame, mm (NaN for rejected frames).
    std : ndarray of shape (K, 3)
        Its image-noise std per axis, mm (NaN for rejected frames).
    rms_px : ndarray of shape (K,)
        RMS reprojection error of the frame's pose, px (NaN for rejected frames).
    """

    names: tuple
    kinds: tuple
    point: tuple
    tips: np.ndarray
    std: np.ndarray
    rms_px: np.ndarray

    def index(self) -> dict:
        """Frame name -> sequence number."""
        return {n: i for i, n in enumerate(self.names)}

    def mask(self, kind: str) -> np.ndarray:
        return np.array([k == kind for k in self.kinds], dtype=bool)


def _skip_kind(reason: str) -> str:
    # The still-window averager's reasons (lightpen.measuring.still) by their first word.
    if reason.startswith(("moving", "moved")):
        return "moving"
    if reason.startswith("outlier"):
        return "outlier"
    if reason.startswith("held"):
        return "held"
    return "other"


def frame_kinds(result: MeasureResult) -> RunFrames:
    """Classify every frame of a run: in a point, moving, outlier, held, other, rejected."""
    in_point = {name: p.name for p in result.points for name in p.frames}
    kinds, owner = [], []
    k = len(result.frames)
    tips, std, rms = np.full((k, 3), np.nan), np.full((k, 3), np.nan), np.full(k, np.nan)
    for i, f in enumerate(result.frames):
        owner.append(in_point.get(f.name))
        if not f.ok:
            kinds.append("rejected")
            continue
        tips[i], std[i], rms[i] = f.tip.tip_in_camera, f.tip.std, f.tip.rms_px
        if f.name in in_point:
            kinds.append("point")
        else:
            kinds.append(_skip_kind(str(result.skipped.get(f.name, ""))))
    names = tuple(f.name for f in result.frames)
    return RunFrames(names, tuple(kinds), tuple(owner), tips, std, rms)


def _windows(result: MeasureResult, fk: RunFrames) -> list[tuple]:
    """(point, first index, last index) of every point's frames."""
    where = fk.index()
    out = []
    for p in result.points:
        idx = [where[n] for n in p.frames if n in where]
        if idx:
            out.append((p, min(idx), max(idx)))
    return out


def _shade_windows(ax, windows, label_points: bool) -> None:
    for j, (p, i0, i1) in enumerate(windows):
        ax.axvspan(i0 - 0.5, i1 + 0.5, color=_WINDOW_COLOURS[j % 2], alpha=0.13, lw=0,
                   gid=f"window:{p.name}")  # fmt: skip
        if label_points:
            ax.text(0.5 * (i0 + i1), 1.01, _plain(p.name), transform=ax.get_xaxis_transform(),
                    ha="center", va="bottom", fontsize=8)  # fmt: skip


def _rug_rejected(ax, fk: RunFrames) -> None:
    rej = np.flatnonzero(fk.mask("rejected"))
    if rej.size:
        label, colour, marker = KIND_STYLE["rejected"]
        ax.plot(rej, np.full(rej.size, 0.03), marker, color=colour, ms=14, mew=1.5, ls="none",
                transform=ax.get_xaxis_transform(), label=f"{label} ({rej.size})")  # fmt: skip


def fig_tip_trace(result: MeasureResult) -> Figure | None:
    """The tip per frame over the run: x, y and z panels (camera frame, mm).

    Each point's frames are shaded (first to last frame of its window) with the point drawn as a
    black segment across them; frames in no point are marked by what became of them (moving,
    outlier, held); rejected frames, which have no tip, are ticks along the bottom.
    None if no frame gave a tip.
    """
    fk = frame_kinds(result)
    if not np.any(np.isfinite(fk.rms_px)):
        return None
    windows = _windows(result, fk)
    fig = _figure(11.0, 7.6)
    axes = fig.subplots(3, 1, sharex=True)
    for i, ax in enumerate(axes):
        _shade_windows(ax, windows, i == 0 and len(windows) <= _MAX_POINT_LABELS)
        for j, (p, i0, i1) in enumerate(windows):
            ax.plot([i0 - 0.5, i1 + 0.5], [p.point[i]] * 2, "-", color="k", lw=1.6,
                    gid=f"point:{p.name}",
                    label="measured point (over its window)" if j == 0 else None)  # fmt: skip
        for kind, (label, colour, marker) in KIND_STYLE.items():
            m = fk.mask(kind)
            if kind == "rejected" or not m.any():
                continue
            ax.plot(np.flatnonzero(m), fk.tips[m, i], marker, color=colour, ls="none",
                    ms=5 if kind != "held" else 7, label=f"{label} ({int(m.sum())})")  # fmt: skip
        _rug_rejected(ax, fk)
        ax.set_ylabel(f"tip {_AXES[i]} (mm)")
    _frame_axes(fig, axes, len(fk.names), 4)
    return fig


def fig_point_scatter(result: MeasureResult) -> Figure | None:
    """Each point's frames as deviations from the point, x, y and z panels, mm.

    Per frame: its tip minus the point with error bars of 2 std (the frame's image noise alone).
    Per point: a band of 2 reported std (the point's uncertainty). Frames that scatter beyond
    their bars are what raises a point's scatter ratio. None without points.
    """
    fk = frame_kinds(result)
    windows = _windows(result, fk)
    if not windows:
        return None
    where = fk.index()
    fig = _figure(11.0, 7.0)
    axes = fig.subplots(3, 1, sharex=True)
    for i, ax in enumerate(axes):
        _shade_windows(ax, windows, i == 0 and len(windows) <= _MAX_POINT_LABELS)
        for j, (p, i0, i1) in enumerate(windows):
            idx = np.array([where[n] for n in p.frames if n in where])
            dev = fk.tips[idx, i] - p.point[i]
            s2 = 2.0 * float(p.std[i])
            ax.fill_between([i0 - 0.5, i1 + 0.5], [-s2, -s2], [s2, s2], color="k", alpha=0.12,
                            lw=0, gid=f"band:{p.name}",
                            label="point's ±2 std (reported)" if j == 0 else None)  # fmt: skip
            label = "frame minus point, ±2 std (frame)" if j == 0 else None
            eb = ax.errorbar(idx, dev, yerr=2.0 * fk.std[idx, i], fmt="o", ms=3.5, color="C0",
                             ecolor="C0", elinewidth=1, capsize=2, label=label)  # fmt: skip
            eb.lines[0].set_gid(f"frames:{p.name}")
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_ylabel(f"{_AXES[i]} - point (mm)")
    _frame_axes(fig, axes, len(fk.names), 2)
    return fig


def _frame_axes(fig: Figure, axes, n_frames: int, max_columns: int) -> None:
    """The common finish of the x, y, z panels over the run's frames: plain tick labels, grid,
    the frame axis, and the first panel's legend below them in up to ``max_columns``."""
    for ax in axes:
        ax.ticklabel_format(axis="y", useOffset=False)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("frame (sequence number in the run)")
    axes[-1].set_xlim(-1, n_frames)
    handles, labels = axes[0].get_legend_handles_labels()
    ncol = min(len(labels), max_columns)
    fig.legend(handles, labels, loc="outside lower center", ncol=ncol, fontsize=8)


def _ellipse(cov2: np.ndarray, k: float) -> tuple[float, float, float]:
    """(width, height, angle in degrees) of the k-sigma ellipse of a 2 x 2 covariance."""
    vals, vecs = np.linalg.eigh(0.5 * (cov2 + cov2.T))
    vals = np.maximum(vals, 0.0)
    major = vecs[:, 1]
    angle = float(np.degrees(np.arctan2(major[1], major[0])))
    return 2.0 * k * float(np.sqrt(vals[1])), 2.0 * k * float(np.sqrt(vals[0])), angle


PLANES = ((0, 1, "(a) seen from the camera: x-y plane"), (0, 2, "(b) seen from above: x-z plane"))


def ellipse_magnification(points, plane: tuple = (0, 1), k: float = 2.0) -> float:
    """Scale factor for drawing the error ellipses on one plane: the largest of 1, 2, 5, 10,
    20, ... that keeps the typical (median) point's largest semi-axis under 10 % of the points'
    extent there and the largest one under 30 % (so that one shaky point does not shrink the
    others out of sight); 1 when they are visible as they are, or for one point.

    Parameters
    ----------
    points : sequence of AveragedPoint
    plane : tuple of int
        The two camera axes of the plane (0 x, 1 y, 2 z).
    k : float
        Ellipses are k-sigma.
    """
    a, b = plane
    pts = np.array([p.point for p in points], dtype=np.float64).reshape(-1, 3)
    if len(pts) < 2:
        return 1.0
    span = max(float(np.ptp(pts[:, a])), float(np.ptp(pts[:, b])))
    semi = []
    for p in points:
        sub = np.asarray(p.cov, dtype=np.float64)[np.ix_([a, b], [a, b])]
        if np.all(np.isfinite(sub)):
            semi.append(k * float(np.sqrt(max(np.linalg.eigvalsh(sub)[-1], 0.0))))
    if span <= 0 or not semi or max(semi) <= 0:
        return 1.0
    med = float(np.median(semi))
    raw = 0.3 * span / max(semi)
    if med > 0:
        raw = min(raw, 0.1 * span / med)
    if raw <= 1.0:
        return 1.0
    decade = 10.0 ** np.floor(np.log10(raw))
    return float(next(m * decade for m in (5.0, 2.0, 1.0) if m * decade <= raw))


_LABEL_MERGE = 0.03  # points closer than this share of the panel's span share one label


def _label_groups(xy: np.ndarray, names: list) -> list:
    """Labels of points that would print on top of each other, merged: ``[((x, y), names)]``.

    Two points closer than :data:`_LABEL_MERGE` of the panel's larger span (the x-z view of
    points that differ only in y, say) get one label listing both, at the first one.
    """
    span = float(max(np.ptp(xy[:, 0]), np.ptp(xy[:, 1]), 1e-9))
    groups: list = []
    for j, name in enumerate(names):
        for anchor, members in groups:
            if np.hypot(*(xy[j] - anchor)) < _LABEL_MERGE * span:
                members.append(name)
                break
        else:
            groups.append((xy[j], [name]))
    return [((float(a[0]), float(a[1])), m) for a, m in groups]


def fig_points_planes(points, k: float = 2.0) -> Figure | None:
    """The measured points on two planes of the camera frame with their k-sigma error ellipses.

    (a) x-y (as the camera sees them, y down), (b) x-z (from above, depth up). Ellipses are the
    k-sigma contours of each point's covariance projected on the plane (its 2 x 2 block), drawn
    magnified by :func:`ellipse_magnification` (said in each panel's title) when they would be
    too small to see; consecutive points are joined in the order taken. None without points.
    """
    points = list(points)
    if not points:
        return None
    pts = np.array([p.point for p in points], dtype=np.float64)
    fig = _figure(11.0, 5.4)
    axes = fig.subplots(1, 2)
    for ax, (a, b, title) in zip(axes, PLANES):
        mag = ellipse_magnification(points, (a, b), k)
        if len(pts) > 1:
            ax.plot(pts[:, a], pts[:, b], "-", color="0.6", lw=0.8, label="order taken")
        ax.plot(pts[:, a], pts[:, b], "+", color="k", ms=8, label="measured point")
        ell_label = f"{k:g} sigma ellipse" + (f" x{mag:g}" if mag > 1 else " (to scale)")
        for j, p in enumerate(points):
            sub = np.asarray(p.cov, dtype=np.float64)[np.ix_([a, b], [a, b])]
            if np.all(np.isfinite(sub)):
                w, h, ang = _ellipse(sub, k)
                ax.add_patch(Ellipse((pts[j, a], pts[j, b]), w * mag, h * mag, angle=ang,
                                     fc="C0", ec="C0", alpha=0.35, gid=f"ellipse:{p.name}",
                                     label=ell_label if j == 0 else None))  # fmt: skip
        if len(points) <= _MAX_POINT_LABELS:
            for (x, y), names in _label_groups(pts[:, [a, b]], [p.name for p in points]):
                ax.annotate(_plain(", ".join(names)), (x, y), xytext=(6, 6),
                            textcoords="offset points", fontsize=9)  # fmt: skip
        ax.set_xlabel("x (mm, camera frame)")
        ax.set_ylabel(f"{_AXES[b]} (mm, camera frame)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.margins(0.12)
        ax.ticklabel_format(useOffset=False)
        ax.grid(alpha=0.3)
        ax.set_title(title + (f"\nellipses magnified x{mag:g}" if mag > 1 else ""))
        ax.legend(fontsize=8)
    axes[0].invert_yaxis()  # image y grows downwards
    return fig


def fig_frame_rms(result: MeasureResult) -> Figure | None:
    """Per-frame RMS reprojection error of the frame's pose (bars by what became of the frame),
    with the median; rejected frames as ticks along the bottom. None if no frame gave a tip."""
    fk = frame_kinds(result)
    ok = np.isfinite(fk.rms_px)
    if not ok.any():
        return None
    windows = _windows(result, fk)
    fig = _figure(11.0, 3.8)
    ax = fig.subplots()
    _shade_windows(ax, windows, len(windows) <= _MAX_POINT_LABELS)
    for kind, (label, colour, _) in KIND_STYLE.items():
        m = fk.mask(kind)
        if kind == "rejected" or not m.any():
            continue
        ax.bar(np.flatnonzero(m), fk.rms_px[m], 0.8, color=colour,
               label=f"{label} ({int(m.sum())})")  # fmt: skip
    med = float(np.median(fk.rms_px[ok]))
    ax.axhline(med, color="k", ls="--", lw=1, label=f"median {med:.3f} px")
    _rug_rejected(ax, fk)
    ax.set_xlim(-1, len(fk.names))
    ax.set_ylim(0, max(1.25 * float(np.max(fk.rms_px[ok])), 1e-3))
    ax.set_xlabel("frame (sequence number in the run)")
    ax.set_ylabel("RMS reprojection error (px)")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    return fig
