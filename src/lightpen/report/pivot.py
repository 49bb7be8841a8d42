"""The pivot-calibration report: one self-contained HTML page for ``lightpen pivot --report``.

What a user needs to judge a robust pivot fit on recorded tracker poses: the numbers (tip, pivot,
their std, the rejection rule and what plain least squares over every pose would have given),
the residual of every pose over time with the rejected poses and their contiguous blocks shaded
(a tip that left the divot for a while shows as a block), the blocks in a table, and the
orientation coverage (each pose's rotation away from the mean, about the principal axes of the
spread: the tip is least determined along the axis the pointer was turned about least).
"""

from __future__ import annotations

import os

import numpy as np
from matplotlib.figure import Figure
from scipy.spatial.transform import Rotation

from .. import __version__
from ..fileio import atomic_write_text
from ..tracked.poses import PoseSet
from ..tracked.robust import MAHALANOBIS_THRESHOLD, RobustPivotResult, rejected_blocks
from . import html as H
from .calibration_page import contact_row
from .figures import _figure, to_png

__all__ = [
    "fig_pivot_residuals",
    "fig_orientation_coverage",
    "pivot_report",
    "write_pivot_report",
]

_USED = {"color": "C0", "marker": ".", "label": "used"}
_REJECTED = {"color": "C3", "marker": "x", "label": "rejected"}
_BLOCK_COLOR = "#f6c9c4"


def _time_axis(poses: PoseSet) -> tuple[np.ndarray, str]:
    if poses.times is not None and np.all(np.diff(poses.times) >= 0):
        return poses.times - poses.times[0], "time since the first pose (s)"
    return np.arange(1, len(poses) + 1, dtype=float), f"pose (in {poses.unit} order)"


def fig_pivot_residuals(poses: PoseSet, result: RobustPivotResult) -> Figure:
    """Residual length (and Mahalanobis distance, when the threshold is automatic) per pose.

    Parameters
    ----------
    poses : PoseSet
        The poses, in recording order.
    result : RobustPivotResult

    Returns
    -------
    Figure
        One or two panels; x is the time stamp when the file has them, else the pose index;
        rejected blocks are shaded.
    """
    x, xlabel = _time_axis(poses)
    dist = result.mahalanobis
    fig = _figure(11.0, 5.6 if dist is not None else 3.4)
    axes = fig.subplots(2 if dist is not None else 1, 1, sharex=True, squeeze=False)[:, 0]
    norms = result.residual_norms
    ok = result.inliers
    series = [(axes[0], norms, "|residual| (mm)")]
    if dist is not None:
        series.append((axes[1], dist, "Mahalanobis distance"))
    step = float(np.median(np.diff(x))) if x.size > 1 else 1.0
    for ax, values, label in series:
        for a, b in rejected_blocks(ok):
            ax.axvspan(x[a] - step / 2, x[b] + step / 2, color=_BLOCK_COLOR, lw=0, zorder=0)
        ax.plot(x[ok], values[ok], ls="none", ms=4, **_USED, gid="used")
        ax.plot(x[~ok], values[~ok], ls="none", ms=5, **_REJECTED, gid="rejected")
        ax.set_ylabel(label)
        ax.set_yscale("log")
        ax.grid(True, which="major", alpha=0.3)
    if dist is not None:
        axes[1].axhline(MAHALANOBIS_THRESHOLD, color="k", lw=1, ls="--", gid="threshold")
        axes[1].text(
            x[0], MAHALANOBIS_THRESHOLD * 1.08, f"threshold {MAHALANOBIS_THRESHOLD:.2f}", fontsize=8
        )
    elif result.threshold_mm is not None:
        axes[0].axhline(result.threshold_mm, color="k", lw=1, ls="--", gid="threshold")
    axes[0].legend(loc="lower right", bbox_to_anchor=(1.0, 1.0), ncol=2, fontsize=8,
                   frameon=False)  # fmt: skip
    axes[-1].set_xlabel(xlabel)
    return fig


def _relative_rotvecs_deg(rotations: np.ndarray, inliers: np.ndarray, axes: np.ndarray):
    """Each pose's rotation from the inliers' mean rotation, marker frame, about ``axes`` (deg)."""
    mean = Rotation.from_matrix(rotations[inliers]).mean()
    rel = mean.inv() * Rotation.from_matrix(rotations)  # R_mean^T R_k: marker-frame rotation
    return np.degrees(rel.as_rotvec()) @ axes.T


def fig_orientation_coverage(poses: PoseSet, result: RobustPivotResult) -> Figure:
    """The poses' rotations away from the mean, about the principal axes of the spread.

    Parameters
    ----------
    poses : PoseSet
    result : RobustPivotResult

    Returns
    -------
    Figure
        Two panels: principal axis 1 against 2 and 1 against 3 (degrees, marker frame).
    """
    spread = result.spread
    c = _relative_rotvecs_deg(poses.rotations, result.inliers, spread.principal_axes)
    ok = result.inliers
    fig = _figure(11.0, 4.6)
    axes = fig.subplots(1, 2)
    for ax, (i, j) in zip(axes, ((0, 1), (0, 2))):
        ax.plot(c[ok, i], c[ok, j], ls="none", ms=4, alpha=0.7, **_USED, gid=f"used-{i}{j}")
        ax.plot(c[~ok, i], c[~ok, j], ls="none", ms=5, **_REJECTED, gid=f"rejected-{i}{j}")
        ax.set_xlabel(f"about principal axis {i + 1} (deg; RMS {spread.principal_deg[i]:.1f})")
        ax.set_ylabel(f"about principal axis {j + 1} (deg; RMS {spread.principal_deg[j]:.1f})")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="lower right", bbox_to_anchor=(1.0, 1.0), ncol=2, fontsize=8,
                   frameon=False)  # fmt: skip
    return fig


def _vec(v, digits=3) -> str:
    return "(" + ", ".join(H.fmt_num(x, digits) for x in v) + ")"


def _result_rows(poses: PoseSet, result: RobustPivotResult) -> list:
    """The result table's rows: tip, pivot, rms, the rejection rule, least squares, the
    serial correlation."""
    n = len(poses)
    ok = result.inliers
    ls = result.least_squares
    shift = float(np.linalg.norm(result.tip - ls.tip))
    rule = (
        "no outlier rejection"
        if result.method == "least-squares"
        else (
            f"RANSAC ({result.method}, {result.trials} samples), then Mahalanobis distance > "
            f"{MAHALANOBIS_THRESHOLD:.2f} (chi-square(3) at 99.9 %) under the fitted noise"
            if result.threshold_mm is None
            else f"RANSAC ({result.method}), then |residual| > {result.threshold_mm:g} mm"
        )
    )
    rows = [
        ["source", f"{poses.source} (format {poses.format})"],
        ["poses", f"{n} given, {int(ok.sum())} used, {int((~ok).sum())} rejected"],
        ["tip (marker frame)", f"{_vec(result.tip)} mm, std {_vec(result.tip_std)} mm"],
        ["pivot (tracker frame)", f"{_vec(result.pivot)} mm, std {_vec(result.pivot_std)} mm"],
        ["rms residual", f"{result.rms_mm:.3f} mm over the used poses"],
        ["rejection", rule],
        [
            "plain least squares, every pose",
            f"tip {_vec(ls.tip)} mm, rms {ls.rms:.3f} mm: {shift:.3f} mm from the robust tip",
        ],
        [
            "serial correlation",
            f"lag-1 {result.serial_rho:.2f}: std inflated {result.std_inflation:.2f}x",
        ],
    ]
    if poses.transform:
        rows.insert(1, ["transform", poses.transform])
    if poses.skipped:
        rows.insert(2, ["skipped", f"{len(poses.skipped)} {poses.unit}s without a usable pose"])
    return rows


def _residual_section(poses: PoseSet, result: RobustPivotResult):
    """The residual per pose: its figure and the blocks of rejected poses."""
    ok = result.inliers
    blocks = rejected_blocks(ok)
    norms = result.residual_norms
    fig = fig_pivot_residuals(poses, result)
    caption = (
        "Residual of every pose, R_k tip + t_k - pivot (mm, log scale), in recording order; "
        "rejected poses are red crosses and their contiguous blocks are shaded. A block is a "
        "stretch of the recording the pivot model does not explain (the tip lifted or slid "
        "in the divot, or the tracker lost the marker)."
    )
    block_rows = [
        [
            poses.labels[a],
            poses.labels[b],
            str(b - a + 1),
            f"{np.median(norms[a : b + 1]):.3f}",
            f"{norms[a : b + 1].max():.3f}",
        ]
        for a, b in blocks
    ]
    parts = [H.image(to_png(fig), "residual per pose", caption)]
    if block_rows:
        parts.append(
            H.table(
                ["first", "last", "poses", "median |r| mm", "max |r| mm"],
                block_rows,
                num_cols=(2, 3, 4),
            )
        )
        parts.append(
            H.paragraph(
                f"{len(blocks)} block{'s' if len(blocks) != 1 else ''} of rejected poses; "
                f"used poses: median |r| {np.median(norms[ok]):.3f} mm.",
                cls="caption",
            )
        )
    else:
        parts.append(H.paragraph("No pose rejected.", cls="caption"))
    return H.section("Residual per pose", parts)


def pivot_report(
    poses: PoseSet, result: RobustPivotResult, warnings=(), contact: dict | None = None
) -> str:
    """The HTML page of a pivot calibration on tracker poses.

    Parameters
    ----------
    poses : PoseSet
        The poses given (after the entries without a pose were skipped).
    result : RobustPivotResult
        The fit on them.
    warnings : sequence of str
        Shown first (the command's warnings: the result's and its own).
    contact : dict, optional
        What the tip's std assumes of the contact (the result JSON's ``contact``): a row of
        the result.

    Returns
    -------
    str
    """
    n = len(poses)
    body = []
    if warnings:
        body.append(H.notice("Warnings", list(warnings)))
    rows = _result_rows(poses, result) + contact_row(contact)
    body.append(H.section("Result", [H.table(None, rows, cls="kv")]))
    body.append(_residual_section(poses, result))

    s = result.spread
    cov_fig = fig_orientation_coverage(poses, result)
    cov_caption = (
        "Each pose's rotation away from the used poses' mean rotation, as a rotation vector in "
        "the marker frame, about the principal axes of the spread (degrees). Minimum spread "
        f"{s.min_deg:.1f} deg (refused below 2, warned below 10): the tip is least determined "
        f"along ({', '.join(f'{v:.2f}' for v in s.weakest_direction)}) in the marker frame."
    )
    axes_rows = [
        [f"axis {i + 1}", _vec(s.principal_axes[i], 3), f"{s.principal_deg[i]:.1f}"]
        for i in range(3)
    ]
    body.append(
        H.section(
            "Orientation coverage",
            [
                H.image(to_png(cov_fig), "orientation coverage", cov_caption),
                H.table(["principal axis", "marker frame", "RMS deg"], axes_rows, num_cols=(2,)),
            ],
        )
    )
    if poses.skipped:
        body.append(
            H.section(
                f"Skipped {poses.unit}s",
                [H.reasons_table(dict(poses.skipped), max_names=12)],
            )
        )
    return H.page(
        "Pivot calibration from tracker poses",
        body,
        subtitle=f"{poses.source}: {n} poses",
        footer=f"lightpen {__version__}",
    )


def write_pivot_report(
    path: str | os.PathLike, poses: PoseSet, result: RobustPivotResult, warnings=(),
    contact: dict | None = None,
) -> None:  # fmt: skip
    """Write :func:`pivot_report` to ``path`` atomically (UTF-8)."""
    atomic_write_text(path, pivot_report(poses, result, warnings, contact))
