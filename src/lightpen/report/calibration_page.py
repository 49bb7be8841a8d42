"""The calibration report: one self-contained HTML page for a :class:`CalibrationResult`.

Sections: warnings (first, boxed), the numbers (tip, std, 95 % interval, pivot, rms, frames used
and rejected with reasons, method details), the paper's Fig. 3 analogue (group-1 tip per frame
before and after the correction), the Figs. 6/7 analogue (T''_y against the tilt with the fitted
slope), per-frame reprojection residuals and the pose coverage with the precision it predicts.
Sections a method has no data for are left out or say so.
"""

from __future__ import annotations

import os

import numpy as np

from .. import __version__
from ..calibrate.details import DETAILS, LayoutDetails, TwoStepDetails
from ..calibrate.fixture import SLIDE_STEP_MM
from ..calibrate.result import CalibrationResult
from ..camera import Camera
from ..fileio import atomic_write_text
from ..observations import Frame
from ..target import Target
from . import html as H
from .figures import fig_coverage, fig_residuals, fig_tilt_slope, fig_tip_per_frame, to_png
from .html import NOT_OBSERVABLE, fmt_num
from .pose_figures import (
    fig_pivot_agreement,
    fig_tilt_slope_poses,
    fig_tip_per_frame_poses,
    frame_tips,
    tilt_slope,
)
from .residuals import SessionResiduals, frame_angles_deg, frame_residuals
from .thumbnails import overlay_thumbnails

__all__ = ["calibration_report", "write_calibration_report", "fmt_num", "truth_tip_pivot"]


def truth_tip_pivot(truth):
    """(tip, pivot) from a simulator Truth, a mapping with "tip"/"pivot", or a tip array."""
    if truth is None:
        return None, None
    if isinstance(truth, dict):
        tip, pivot = truth.get("tip"), truth.get("pivot")
    elif hasattr(truth, "tip"):
        tip, pivot = truth.tip, getattr(truth, "pivot", None)
    else:
        tip, pivot = truth, None
    tip = None if tip is None else np.asarray(tip, dtype=np.float64).reshape(3)
    pivot = None if pivot is None else np.asarray(pivot, dtype=np.float64).reshape(3)
    return tip, pivot


def _detail_value(key: str, value):
    """Text for a details entry, or None to leave it out of the table."""
    spec = DETAILS.get(key)
    if key == "model_misfit" and isinstance(value, dict):
        return (
            f"{fmt_num(value['ratio'])}x each frame alone (p = {value['p_value']:.2g}); "
            f"std widened by {fmt_num(value['std_factor'])}"
        )
    if (spec is not None and spec.shown != "table") or isinstance(value, dict):
        return None
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return fmt_num(value)
    if isinstance(value, str):
        return value
    if isinstance(value, (list, tuple, np.ndarray)):
        if key == "rejected_points":
            return str(len(value))
        if len(value) and all(isinstance(v, str) for v in value):
            return ", ".join(value) if len(value) <= 6 else f"{len(value)} names"
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            return f"{len(value)} entries"
        if arr.ndim == 1 and arr.size <= 6:
            return "(" + ", ".join(fmt_num(v) for v in arr) + ")"
        return None
    return None


def contact_row(contact: dict | None) -> list:
    """The key-value row of what the tip's std assumes of the contact (none without a note)."""
    if contact is None:
        return []
    return [
        [
            "contact in the cone",
            f"the std assumes it holds still: {SLIDE_STEP_MM:g} mm of slide moves the tip "
            f"{fmt_num(contact['tip_per_0.1mm_slide_mm'], 2)} mm along the stylus, unseen in "
            "the rms and the std (check it on a fixture)",
        ]
    ]


def _numbers(result: CalibrationResult, truth_tip, frames=(), contact=None) -> list:
    ci = result.tip_ci95
    rows = [
        ["tip, target frame"] + [fmt_num(v) for v in result.tip] + ["mm"],
        ["standard deviation (image noise)"] + [fmt_num(v) for v in result.tip_std] + ["mm"],
        ["95 % interval (image noise)"]
        + [
            f"{fmt_num(lo)} ... {fmt_num(hi)}" if np.isfinite([lo, hi]).all() else NOT_OBSERVABLE
            for lo, hi in ci
        ]
        + ["mm"],
        ["pivot point, camera frame"] + [fmt_num(v, 3) for v in result.pivot] + ["mm"],
    ]
    total = getattr(result.details, "tip_std_total", None)
    if total is not None and len(getattr(result.details, "budget", None) or ()) > 1:
        rows.insert(2, ["total std (the budget below)"] + [fmt_num(v) for v in total] + ["mm"])
        half = 1.959963984540054 * np.asarray(total, dtype=np.float64)
        rows.insert(
            4,
            ["95 % interval (total)"]
            + [
                f"{fmt_num(t - h)} ... {fmt_num(t + h)}" if np.isfinite(h) else NOT_OBSERVABLE
                for t, h in zip(result.tip, half)
            ]
            + ["mm"],
        )
    if (iv := getattr(result.details, "tip_interval95", None)) is not None:  # replaces it
        rows = [r for r in rows if r[0] != "95 % interval (total)"]
        rows.insert(
            [r[0] for r in rows].index("95 % interval (image noise)") + 1,
            ["95 % interval (profile likelihood, every source)"]
            + [
                f"{fmt_num(lo)} ... {fmt_num(hi)}"
                if np.isfinite([lo, hi]).all()
                else NOT_OBSERVABLE
                for lo, hi in np.asarray(iv, dtype=np.float64)
            ]
            + ["mm"],
        )
    if truth_tip is not None:
        err = np.asarray(result.tip) - truth_tip
        rows.append(["true tip (simulation)"] + [fmt_num(v) for v in truth_tip] + ["mm"])
        rows.append(["error = tip - truth"] + [fmt_num(v) for v in err] + ["mm"])
        with np.errstate(divide="ignore", invalid="ignore"):
            z = err / np.asarray(result.tip_std)
            rows.append(["error / std (image noise)"] + [fmt_num(v, 2) for v in z] + [""])
            if total is not None and len(getattr(result.details, "budget", None) or ()) > 1:
                # the honest comparison when inputs are declared: the total std
                z = err / np.asarray(total, dtype=np.float64)
                rows.append(["error / total std"] + [fmt_num(v, 2) for v in z] + [""])
    blocks = [H.table(["", "x", "y", "z", "unit"], rows, num_cols=(1, 2, 3))]
    blocks += budget_blocks(result.details)
    blocks += layout_blocks(result.details)
    used = list(result.frames_used)
    kv = [
        ["method", result.method],
        ["RMS reprojection error", f"{fmt_num(result.rms_px, 3)} px"],
        ["frames used", f"{len(used)}"],
        ["frames rejected", f"{len(result.frames_rejected)}"],
        *contact_row(contact),
    ]
    flips = [f.name for f in frames if f.pose_ambiguous and f.name in set(used)]
    if flips:
        kv.append(["frames with two fitting poses (one LED off the bar)", f"{len(flips)}"])
    blocks.append(H.table(None, kv, cls="kv"))
    if used:
        blocks.append(H.paragraph("Frames used: " + ", ".join(used), cls="names"))
    if result.frames_rejected:
        blocks.append(H.Raw("<h3>Rejected frames</h3>"))
        blocks.append(H.reasons_table(result.frames_rejected))
    else:
        blocks.append(H.paragraph("No frame was rejected."))
    details = []
    for key, value in result.details.items():
        text = _detail_value(key, value)
        if text is None:
            continue
        spec = DETAILS.get(key)
        label, unit = (spec.label, spec.unit) if spec else (key, "")
        details.append([label, text, unit])
    if details:
        blocks.append(H.Raw(f"<h3>Details of the {H.esc(result.method)} method</h3>"))
        blocks.append(H.table(["quantity", "value", "unit"], details, "details", num_cols=(1,)))
    return blocks


def budget_blocks(details) -> list:
    """The uncertainty budget as a table: each source, its declared input and its part of the
    tip's std, and the total (empty without a budget: a method other than ml)."""
    budget = getattr(details, "budget", None)
    if not budget:
        return []
    rows = [[b["source"], b["input_std"]] + [fmt_num(v) for v in b["tip_std"]] for b in budget]
    total = getattr(details, "tip_std_total", None)
    if total is not None:
        rows.append(["total", "sum of the variances"] + [fmt_num(v) for v in total])
    text = (
        "The image-noise part is what the frames determine; each declared input (the target "
        "file's led_std, the camera file's intrinsics_std, --pivot-play) adds its own part, "
        "propagated through the same fit (GUM). Inputs not declared are taken as exact."
    )
    return [
        H.Raw("<h3>Uncertainty budget of the tip (std, mm)</h3>"),
        H.paragraph(text),
        H.table(["source", "declared input", "x", "y", "z"], rows, num_cols=(2, 3, 4)),
    ]


def layout_blocks(details) -> list:
    """The refined LED layout (``--refine-target``): each LED, its std and its change."""
    if not isinstance(details, LayoutDetails):
        return []
    leds = np.asarray(details.leds, dtype=np.float64)
    std = np.asarray(details.led_std, dtype=np.float64)
    change = np.asarray(details.led_change_mm, dtype=np.float64)
    rows = [
        [str(i + 1)]
        + [fmt_num(v) for v in leds[i]]
        + [NOT_OBSERVABLE if not np.isfinite(v) else f"{1000 * v:.1f}" for v in std[i]]
        + [f"{1000 * np.linalg.norm(change[i]):.1f}"]
        for i in range(len(leds))
    ]
    head = ["LED", "x (mm)", "y (mm)", "z (mm)", "std x (um)", "std y (um)", "std z (um)",
            "moved (um)"]  # fmt: skip
    return [
        H.Raw("<h3>LED layout, refined from these frames</h3>"),
        H.paragraph(
            "Its centroid, orientation and scale are the target file's (or the scale bar's): "
            "the tip stays in the frame the file defines."
        ),
        H.table(head, rows, num_cols=tuple(range(1, 8))),
    ]


def _warnings(result: CalibrationResult) -> list:
    out = []
    missing = [a for a, ok in zip("xyz", result.observable) if not ok]
    if missing:
        out.append(
            H.notice(
                f"Not observable: {', '.join(missing)} of the tip",
                [
                    "these frames do not determine "
                    + " and ".join(missing)
                    + "; the result gives no number for it (see the warnings and the pose "
                    "coverage below)"
                ],
                kind="error",
            )
        )
    if result.warnings:
        n = len(result.warnings)
        out.append(H.notice(f"Warnings ({n})", list(result.warnings), kind="warn"))
    elif not missing:
        out.append(H.notice("No warnings", [], kind="ok"))
    return out


def _residual_table(res: SessionResiduals) -> H.Raw:
    rows = []
    for f in res.fits:
        rows.append(
            [
                f.name,
                "-" if f.group is None else str(f.group),
                str(f.index.size),
                fmt_num(f.pivot_rms_px, 3) if res.constrained else "-",
                fmt_num(f.free_rms_px, 3),
            ]
        )
    tab = H.table(
        ["frame", "group", "LEDs", "RMS implied pose (px)", "RMS own PnP pose (px)"],
        rows,
        num_cols=(2, 3, 4),
    )
    return H.Raw(f"<details><summary>Per-frame table</summary>{tab.html}</details>")


def _coverage_text(res: SessionResiduals, result: CalibrationResult) -> str:
    ang = frame_angles_deg(res.rotations)
    spans = {k: float(np.ptp(v)) for k, v in ang.items()}
    if res.implied_fits:
        source = "the poses implied by the result"
    else:
        source = "the frames' own PnP poses" + (
            " (the poses implied by the result fit the images more than twice as badly)"
            if res.constrained
            else ""
        )
    std = ", ".join(fmt_num(v) for v in result.tip_std)
    bound = ""
    if (crlb_std := getattr(result.details, "crlb_tip_std", None)) is not None:
        crlb = ", ".join(fmt_num(v) for v in crlb_std)
        # the layout's calibration has no rule: its bound is its own, at its estimate
        rule = getattr(result.details, "crlb_rule", None) or (
            "at this estimate, with the LED layout unknown but for the target file's led_std"
        )
        bound = (
            f" The Cramer-Rao bound for these frames, ({crlb}) mm, is evaluated once, "
            f"{rule}: it is the least std any unbiased method can reach with "
            "these frames, not a precision this method is shown to reach."
        )
        if result.method != "ml":
            bound += (
                f" The {result.method} std is the method's own estimate of its precision; on "
                "simulated sessions the actual error of two-step, ref8 and pivot is several times "
                "the bound (README, 'How close to the bound')."
            )
    return (
        f"The frames span {spans['in_plane']:.1f} deg of rotation about the target's z axis "
        f"(gamma), {spans['tilt_y']:.1f} deg of tilt about its y axis (beta) and "
        f"{spans['tilt_x']:.1f} deg about its x axis (the bar). A tip coordinate is determined "
        "only by rotations about the other two axes: x by gamma and beta, y by gamma and the tilt "
        "about x, z by beta and the tilt about x. The result "
        f"reports a tip std of ({std}) mm.{bound} Orientations are those of {source}."
    )


def _tip_sections(
    result: CalibrationResult, res: SessionResiduals, target: Target, truth_pivot
) -> list:
    """The tip per frame (paper Fig. 3): the method's own positions, else each frame's pose."""
    sections: list = []
    fig = fig_tip_per_frame(result, truth_pivot)
    if fig is not None:
        if isinstance(result.details, TwoStepDetails):
            cap = (
                "Paper Fig. 3 analogue: the tip centre in the camera frame from each group-1 image "
                "(the paper's homography position T_k), with the nominal LED coordinates (before) "
                "and with the corrected ones (after, T'_k). By position invariance the corrected "
                "points should agree; their std is the repeatability."
            )
        else:
            cap = (
                "Per-frame tip position in the camera frame with the fitted corrections "
                "(Ref. [8] extended to a planar target). By position invariance they should agree."
            )
    else:
        fig = fig_tip_per_frame_poses(res, result, target.tip, truth_pivot)
        cap = (
            "Paper Fig. 3 analogue: the tip centre in the camera frame from each frame's own PnP "
            "pose of the LEDs (independent of the calibration), T_k = R_k tip + t_k, with the "
            "target file's nominal tip (before) and with the calibrated tip (after). By position "
            "invariance the calibrated points agree on the pivot point; what is left is the "
            "single-image pose noise (largest in depth, z)."
        )
    if fig is not None:
        sections.append(
            H.section(
                "Tip per frame (paper Fig. 3)",
                [H.image(to_png(fig), "tip per frame before and after correction", cap)],
                "fig3",
            )
        )
    return sections


def _slope_sections(result: CalibrationResult, res: SessionResiduals) -> list:
    """T''_y against the tilt (paper Figs. 6 and 7)."""
    sections: list = []
    fig = fig_tilt_slope(result)
    if fig is not None:
        d = result.details
        cap = (
            "Paper Figs. 6/7 analogue: T''_y (the group-2 tip position with the corrected LEDs, "
            "along the bar's image direction) against the tilt beta. Its least-squares slope on "
            f"sin(beta) is dz = {fmt_num(getattr(d, 'dz', np.nan))} mm (eq 7); eq (8) with the "
            f"two circled frames gives {fmt_num(getattr(d, 'dz_eq8', np.nan))} mm."
        )
    else:
        fig = fig_tilt_slope_poses(res, result)
        fit = tilt_slope(res, result)
        cap = (
            ""
            if fit is None
            else (
                "Paper Figs. 6/7 analogue: T''_y, the camera y of the tip's in-plane foot "
                "R_k (tip_x, tip_y, 0) + t_k from each frame's own pose, against the tilt beta "
                "about the target's y axis (group 2, or every frame without groups). Eq (7): "
                f"T''_y = dz sin(beta) + c. Its least-squares slope, dz = {fit[2]:.3f} mm, "
                "estimates the tip's height one image at a time (the two-step method's way); "
                f"the dashed line has the slope of the calibrated tip z, {result.tip[2]:.3f} mm."
            )
        )
    if fig is not None:
        sections.append(
            H.section(
                "T''_y against the tilt (paper Figs. 6 and 7)",
                [H.image(to_png(fig), "T''_y against tilt with fitted slope", cap)],
                "fig67",
            )
        )
    return sections


def _agreement_sections(result: CalibrationResult, res: SessionResiduals) -> list:
    """Each frame against the common pivot."""
    sections: list = []
    fig = fig_pivot_agreement(res, result)
    if fig is not None:
        dist = np.linalg.norm(frame_tips(res, result.tip) - result.pivot, axis=1)
        worst = int(np.argmax(dist))
        cap = (
            "Each frame against the common pivot: (a) the distance of its tip T_k (own pose, "
            "calibrated tip) from the fitted pivot point, mm; (b) how much worse its LEDs "
            "reproject when its pose is tied to the common tip and pivot (t = pivot - R tip) "
            "than with its own free pose: near 1 for a frame that agrees, far above for one "
            f"that slipped in the cone. Farthest: {res.names[worst]} at {dist[worst]:.3f} mm. "
            "Bar colours: group."
        )
        sections.append(
            H.section(
                "Agreement of each frame with the common pivot",
                [H.image(to_png(fig), "per-frame agreement with the common pivot", cap)],
                "agreement",
            )
        )
    return sections


def _residual_sections(result: CalibrationResult, res: SessionResiduals) -> list:
    """The reprojection residuals, their table and notes."""
    sections: list = []
    fig = fig_residuals(res, result)
    blocks = []
    if fig is not None:
        cap = (
            "Reprojection residuals in raw pixels (projected minus detected). 'Own PnP pose': "
            "the frame's free 6-parameter pose of the LEDs (independent of the tip): the "
            "detection noise floor."
        )
        if res.constrained:
            cap += (
                " 'Implied pose': each frame's rotation fitted with its translation held to "
                "t = pivot - R tip, so that the calibrated tip sits on the calibrated pivot "
                "point; it grows when tip and pivot do not fit the images. Bar colours: group."
            )
        blocks += [H.image(to_png(fig), "per-frame reprojection residuals", cap)]
        blocks.append(_residual_table(res))
    else:
        blocks.append(H.paragraph("No frame has a pose: no residuals to show."))
    if res.notes:
        blocks.append(H.notice("Notes on the residuals", list(res.notes), kind="info"))
    sections.append(H.section("Reprojection residuals", blocks, "residuals"))

    return sections


def calibration_report(
    result: CalibrationResult,
    camera: Camera,
    target: Target,
    frames: list[Frame],
    truth=None,
    residuals: SessionResiduals | None = None,
    overlays: str | None = None,
    page_dir: str | None = None,
    contact: dict | None = None,
) -> str:
    """The HTML report of a calibration.

    Parameters
    ----------
    result : CalibrationResult
        Any method's result; sections without data for it are left out.
    camera : Camera
    target : Target
        The target file the calibration started from (its LEDs; ``result.tip`` is in its frame).
    frames : list of Frame
        The session's frames (all of them: rejected ones are listed with their reasons).
    truth : optional
        Ground truth of a simulation: a :class:`lightpen.simulate.Truth`, a mapping with
        ``tip`` (and ``pivot``), or a tip array of shape (3,). Adds error rows and lines.
    residuals : SessionResiduals, optional
        :func:`frame_residuals` of this result and these frames, when already computed.
    overlays : str, optional
        The folder of detection overlays (``--overlay``): thumbnails of the rejected frames and
        of those that fitted worst are added, each a link to its full overlay.
    page_dir : str, optional
        The folder the report goes to, for those links (default: the working folder).
    contact : dict, optional
        What the tip's std assumes of the contact (the result JSON's ``contact``,
        :func:`lightpen.calibrate.fixture.contact_for`): a row of the result.

    Returns
    -------
    str
        A self-contained HTML document (figures embedded as PNG data URIs, inline CSS, no
        scripts, no network references); only the overlay thumbnails link to files, the full
        overlays.
    """
    truth_tip, truth_pivot = truth_tip_pivot(truth)
    res = residuals if residuals is not None else frame_residuals(result, camera, target, frames)
    K = camera.camera_matrix
    body = list(_warnings(result))
    body.append(H.section("Result", _numbers(result, truth_tip, frames, contact), "numbers"))

    body += _tip_sections(result, res, target, truth_pivot)
    body += _slope_sections(result, res)
    body += _agreement_sections(result, res)
    body += _residual_sections(result, res)

    fig = fig_coverage(res, result, truth_tip)
    if fig is not None:
        body.append(
            H.section(
                "Pose coverage, the method's std and the bound",
                [H.image(to_png(fig), "pose coverage", _coverage_text(res, result))],
                "coverage",
            )
        )
    ranked = sorted(
        ((f.name, float(np.sqrt(np.mean(np.sum(f.free_residuals**2, axis=1))))) for f in res.fits),
        key=lambda nr: -nr[1],
    )
    thumbs = overlay_thumbnails(overlays, dict(result.frames_rejected), ranked, page_dir)
    if thumbs is not None:
        body.append(thumbs)
    n_given = len({f.name for f in frames} | set(result.frames_rejected))  # images too
    subtitle = (
        f"target {target.name} ({target.n_leds} LEDs); camera "
        f"{camera.width} x {camera.height} px, f = {K[0, 0]:.1f} px; {n_given} frames given"
    )
    footer = (
        f"lightpen {__version__}. Units: mm and px. Tip in the target file's frame; pivot and "
        "T in the camera frame (OpenCV: x right, y down, z forward). 95 % interval: tip -/+ "
        "1.96 std (normal approximation)."
    )
    return H.page(
        f"Probe-tip calibration report: {result.method}", body, subtitle=subtitle, footer=footer
    )


def write_calibration_report(
    path: str | os.PathLike,
    result: CalibrationResult,
    camera: Camera,
    target: Target,
    frames: list[Frame],
    truth=None,
    overlays: str | None = None,
    contact: dict | None = None,
) -> None:
    """Write :func:`calibration_report` to ``path`` atomically (UTF-8)."""
    atomic_write_text(
        path,
        calibration_report(
            result,
            camera,
            target,
            frames,
            truth,
            overlays=overlays,
            page_dir=os.path.dirname(os.path.abspath(path)),
            contact=contact,
        ),
    )
