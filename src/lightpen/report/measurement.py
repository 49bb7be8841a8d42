"""The measuring-run report: one self-contained HTML page for a ``lightpen measure`` run.

Sections: warnings (first, boxed), the measured points (coordinates, std, frames, scatter ratio,
how each closed), the distances between consecutive points with their std, the figures (tip per
frame over the run with the points' windows, each point's frames around it, the points on two
planes with their error ellipses, per-frame reprojection RMS), the frames (rejected ones and
measured ones in no point, grouped by reason; every frame in a folded table) and the settings.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from .. import __version__
from ..camera import Camera
from ..errors import DegenerateError
from ..features import distance
from ..fileio import atomic_write_text
from ..measuring.run import MeasureResult
from ..measuring.still import SCATTER_LEVEL, StillConfig
from ..stats import chi2_sf, f_sf
from ..target import Target
from . import html as H
from .figures import to_png
from .html import fmt_num
from .measure_figures import (
    KIND_STYLE,
    PLANES,
    ellipse_magnification,
    fig_frame_rms,
    fig_point_scatter,
    fig_points_planes,
    fig_tip_trace,
    frame_kinds,
)
from .thumbnails import overlay_thumbnails

__all__ = ["RunInfo", "measurement_report", "write_measurement_report", "scatter_p_value"]

# A point is flagged when its frames fail the scatter test of scatter_p_value at this level:
# one honest point in a thousand. Measured on honest simulated runs (the measure_scenes square,
# 0.05 px, sigma fitted per frame; 398 points of 5 frames, 120 of 30, 68 of 30 from one long
# run): p-values under 0.5 for 50 %, 48 %, 49 % of them, under 0.01 for 1.5 %, 0 %, 1.5 %,
# under 0.001 for none. (The trace of P^-1 E, the sandwich estimate, flagged 0.5 % at 0.001:
# with unequal frame covariances its distribution is not chi-square.) A point that fails it
# carries the observed scatter in its covariance (lightpen.measuring.still.SCATTER_LEVEL).
# More than this share of frames without a tip is worth a look (lighting, occlusion, focus).
REJECTED_WARN = 0.25
ELLIPSE_SIGMA = 2.0
_MAX_NAMES = 12


@dataclass(frozen=True)
class RunInfo:
    """What a measuring run was given, as the report names it.

    Parameters
    ----------
    source : str
        The frame source, e.g. ``"images: frames/"`` or ``"live: 0"``.
    camera_file, target_file, calibration_file : str or None
        Files the run read (the calibration result whose tip covariance was added).
    sigma_px : float or None
        Image noise given per coordinate, px (None: fitted per frame).
    led_diameter_mm : float or None
        LED diameter for the perspective correction of spot centres (None: no correction).
    interrupted : bool
        The run was stopped (Ctrl-C) before its source ended.
    warnings : tuple of str
        Warnings of the run (shown with the report's own).
    overlays : str or None
        The folder of detection overlays (``--overlay``): thumbnails of the rejected frames
        and of those that fitted worst are shown.
    """

    source: str = ""
    camera_file: str | None = None
    target_file: str | None = None
    calibration_file: str | None = None
    sigma_px: float | None = None
    led_diameter_mm: float | None = None
    interrupted: bool = False
    warnings: tuple = ()
    overlays: str | None = None


def scatter_p_value(tips, unit_covs, mean, sigma_px: float, noise_dof: float | None) -> float:
    """Test that a point's frames scatter no more than their image noise says.

    The point is the generalized least-squares mean of its frames, x = A^-1 sum W_k x_k with
    W_k = U_k^-1 (U_k: frame k's tip covariance for unit pixel noise). Under that noise the
    weighted residual sum Q = sum (x_k - x)^T W_k (x_k - x) / s^2 is chi-square with 3 (n - 1)
    degrees of freedom for any U_k; with s the pixel noise fitted from ``noise_dof`` degrees of
    freedom, Q / (3 (n - 1)) is F(3 (n - 1), noise_dof) instead.

    Parameters
    ----------
    tips : ndarray of shape (n, 3)
        Each frame's tip, mm.
    unit_covs : ndarray of shape (n, 3, 3)
        Each frame's tip covariance divided by its pixel noise squared, mm^2 / px^2.
    mean : ndarray of shape (3,)
        The point (their GLS mean), mm.
    sigma_px : float
        Pixel noise s: the window's pooled one, or the known one.
    noise_dof : float or None
        Degrees of freedom behind ``sigma_px`` (the frames' 2 n_leds - 6, summed); None if it
        was given (known).

    Returns
    -------
    float
        The p-value (small: the frames scatter more than their noise says); NaN for a single
        frame or non-finite input.
    """
    x = np.asarray(tips, dtype=np.float64).reshape(-1, 3)
    U = np.asarray(unit_covs, dtype=np.float64).reshape(-1, 3, 3)
    n = len(x)
    if n < 2 or not (np.all(np.isfinite(x)) and np.all(np.isfinite(U)) and sigma_px > 0):
        return float("nan")
    r = x - np.asarray(mean, dtype=np.float64)
    q = float(np.einsum("ki,ki->", r, np.linalg.solve(U, r[..., None])[..., 0])) / sigma_px**2
    df = 3 * (n - 1)
    if noise_dof is None:
        return float(chi2_sf(q, df))
    return float(f_sf(q / df, df, noise_dof))


def _point_p_value(p, by_name: dict, sigma_known: bool) -> float:
    """:func:`scatter_p_value` of a point from its frames' measurements."""
    ms = [by_name[n].tip for n in p.frames if n in by_name and by_name[n].ok]
    if len(ms) != p.n_frames:
        return float("nan")
    tips = np.array([m.tip_in_camera for m in ms])
    U = np.array([np.asarray(m.cov) / m.sigma_px**2 for m in ms])
    dof = None if sigma_known else float(sum(2 * m.n_leds - 6 for m in ms))
    return scatter_p_value(tips, U, p.point, p.sigma_px, dof)


def _flagged(result: MeasureResult, info: RunInfo) -> dict:
    """Point name -> p-value of the points whose frames fail the scatter test."""
    by_name = {f.name: f for f in result.frames}
    out = {}
    for p in result.points:
        pv = _point_p_value(p, by_name, info.sigma_px is not None)
        if np.isfinite(pv) and pv < SCATTER_LEVEL:
            out[p.name] = pv
    return out


def _closed_text(p, config: StillConfig) -> str:
    if p.closed_by == "window":
        return f"window full ({config.window} frames)"
    if p.closed_by == "max-std" and config.max_std_mm is not None:
        return f"std at most {config.max_std_mm:g} mm"
    return {"motion": "the pen moved", "end": "end of the run"}.get(p.closed_by, p.closed_by)


def _distances(points) -> list[tuple]:
    """(first, second, Distance or None) for consecutive points (None: they coincide)."""
    out = []
    for a, b in zip(points[:-1], points[1:]):
        try:
            d = distance(a.point, b.point, a.cov, b.cov, names=(a.name, b.name))
        except DegenerateError:
            d = None
        out.append((a, b, d))
    return out


def _warnings(
    result: MeasureResult, config: StillConfig, info: RunInfo, dists, flagged: dict
) -> list[str]:
    out = list(info.warnings)
    n = len(result.frames)
    if info.interrupted:
        out.append(
            "the run was interrupted: the points are those taken before it stopped (an open "
            "window was closed as it was, see 'closed by')"
        )
    if not result.measured:
        out.append(f"no frame gave a tip ({n} frames)")
    elif not result.points:
        out.append(f"no point taken: no still period of {config.min_frames} frames or more")
    if n and len(result.rejected) > REJECTED_WARN * n:
        out.append(
            f"{len(result.rejected)} of {n} frames gave no tip "
            f"({100.0 * len(result.rejected) / n:.0f} %): see 'Rejected frames'"
        )
    for p in result.points:
        if p.name in flagged:
            out.append(
                f"{p.name}: its frames scatter more than their image noise explains, up to "
                f"{p.scatter_ratio:.1f} times in the worst direction (test of the scatter: "
                f"p = {flagged[p.name]:.1e}, below {SCATTER_LEVEL:g}): the pen slipped or shook, "
                "a probe error turns with the pen, or the noise model is too kind; its std is "
                "the observed scatter"
            )
        elif p.n_frames == 1:
            out.append(f"{p.name} is a single frame: its scatter cannot be checked")
        others = [q.n_frames for q in result.points if q is not p]
        short = info.interrupted or not others or p.n_frames < min(others)
        # The last point of a run ends with the run; it is as complete as the points closed
        # by motion unless it has fewer frames than every other point (or the run was cut).
        if (
            p.closed_by == "end"
            and config.window is not None
            and p.n_frames < config.window
            and short
        ):
            out.append(
                f"{p.name} has {p.n_frames} frames, fewer than the window of {config.window}: "
                "the run ended while it was open"
            )
    noted = [d for _, _, d in dists if d is None or d.distance < 3.0 * d.std]
    if noted:
        out.append(
            f"{len(noted)} of the {len(dists)} distances between consecutive points are too "
            "short to trust their std (under 3 std, or the points coincide): see their notes"
        )
    return list(dict.fromkeys(out))  # once each, in order


def _points_section(result: MeasureResult, config: StillConfig, tip_cov, flagged) -> H.Raw:
    points = result.points
    if not points:
        return H.section("Measured points", [H.paragraph("No point was taken.")], "points")
    rows = []
    for p in points:
        r = p.scatter_ratio
        ratio: str | H.Raw = "-" if not np.isfinite(r) else f"{r:.2f}"
        if p.name in flagged:
            ratio = H.Raw(f'<span class="bad">{H.esc(ratio)}</span>')
        rows.append(
            [p.name]
            + [fmt_num(v) for v in p.point]
            + [fmt_num(v) for v in p.std]
            + [str(p.n_frames), ratio, fmt_num(p.sigma_px, 3), _closed_text(p, config)]
            + [
                H.Raw(f"{H.esc(p.frames[0])} ...<br>{H.esc(p.frames[-1])}")
                if p.n_frames > 1
                else p.frames[0]
            ]
        )
    header = ["point", "x", "y", "z", "std x", "std y", "std z", "frames", "scatter ratio"]
    header += ["sigma (px)", "closed by", "first ... last frame"]
    blocks = [H.table(header, rows, num_cols=range(1, 10))]
    share = (
        "The std includes the calibration's tip uncertainty, added once per point (it is common "
        "to all of a point's frames)."
        if tip_cov is not None
        else "The std is from the images alone: no calibration covariance was given, so the "
        "calibrated tip's own error (common to every point) is not in it."
    )
    blocks.append(
        H.paragraph(
            "Camera frame, mm (x right, y down, z forward). Each point is the generalized "
            "least-squares mean of its frames; its std is the propagated image noise, or, where "
            "the frames fail a test of their scatter (weighted residuals against the noise) at "
            f"the {SCATTER_LEVEL:g} level (flagged), the larger of it and the frames' observed "
            "scatter, direction by direction. The scatter ratio is observed / propagated in the "
            "worst direction. "
            f"sigma: the window's pooled image noise per coordinate. {share}",
            cls="caption",
        )
    )
    blocks += _budget_blocks(points)
    return H.section("Measured points", blocks, "points")


def _budget_blocks(points) -> list:
    """Each point's std split by source, when anything beyond the images is in it."""
    if not any(np.any(p.cov_inputs) or np.any(p.cov_calibration) for p in points):
        return []
    rows = []
    for p in points:
        b = p.budget
        rows.append(
            [p.name]
            + [
                "(" + ", ".join(fmt_num(v) for v in b[k]) + ")"
                for k in ("images", "inputs", "calibration", "total")
            ]
        )
    header = ["point", "images (x, y, z)", "declared inputs", "calibration", "total"]
    text = (
        "Uncertainty budget of each point, std per camera axis (mm): the images (image noise or "
        "the frames' scatter), the declared inputs (the target file's led_std and the camera "
        "file's intrinsics_std, systematic over a point's frames) and the tip calibration "
        "(--calibration: its budget's total where it has one)."
    )
    return [H.Raw("<h3>Uncertainty budget</h3>"), H.paragraph(text), H.table(header, rows)]


def _distances_section(dists) -> H.Raw | None:
    if not dists:
        return None
    rows = []
    for a, b, d in dists:
        if d is None:
            rows.append([a.name, b.name, fmt_num(0.0), "-", "the points coincide"])
        else:
            # features.distance's own warning is a sentence; the table's note says it short.
            short = d.distance < 3.0 * d.std
            note = "under 3 std: biased upwards, std approximate" if short else ""
            rows.append([a.name, b.name, fmt_num(d.distance), fmt_num(d.std), note])
    blocks = [
        H.table(["from", "to", "distance (mm)", "std (mm)", "note"], rows, num_cols=(2, 3)),
        H.paragraph(
            "Consecutive points in the order taken. std by first-order propagation of the two "
            "points' covariances, taken as independent (as lightpen features does).",
            cls="caption",
        ),
    ]
    return H.section("Distances between consecutive points", blocks, "distances")


def _figures(result: MeasureResult) -> list:
    out = []
    fig = fig_tip_trace(result)
    if fig is not None:
        cap = (
            "The tip in the camera frame in every frame, in the order taken. Shaded: each "
            "point's window (its first to last frame), with the point as a black segment. "
            "Markers: what became of each frame; rejected frames (no tip) are red ticks along "
            "the bottom."
        )
        out.append(
            H.section("Tip per frame", [H.image(to_png(fig), "tip per frame", cap)], "trace")
        )
    fig = fig_point_scatter(result)
    if fig is not None:
        cap = (
            "Each point's frames as deviations from the point (mm), with error bars of 2 std "
            "from the frame's image noise alone; grey band: the point's reported 2 std. Frames "
            "scattering beyond their bars are what a scatter ratio above 1 says."
        )
        out.append(
            H.section(
                "Frames around each point",
                [H.image(to_png(fig), "frames around each point", cap)],
                "scatter",
            )
        )
    fig = fig_points_planes(result.points, ELLIPSE_SIGMA)
    if fig is not None:
        mags = [ellipse_magnification(result.points, pl[:2], ELLIPSE_SIGMA) for pl in PLANES]
        how = ", ".join(
            f"{'ab'[i]}: " + (f"magnified {m:g} times to be seen" if m > 1 else "to scale")
            for i, m in enumerate(mags)
        )
        cap = (
            f"The measured points on two planes of the camera frame, joined in the order taken, "
            f"with their {ELLIPSE_SIGMA:g}-sigma error ellipses (the covariance projected on "
            f"the plane; in 2D the {ELLIPSE_SIGMA:g}-sigma ellipse holds 86 % of the "
            f"probability), drawn ({how})."
        )
        out.append(
            H.section(
                "Points and their error ellipses",
                [H.image(to_png(fig), "measured points with error ellipses", cap)],
                "points-figure",
            )
        )
    fig = fig_frame_rms(result)
    if fig is not None:
        cap = (
            "RMS reprojection error of each frame's pose (length of the 2D residual, px), "
            "coloured by what became of the frame; points' windows shaded. A frame far above "
            "the median has a misdetected or partly hidden LED."
        )
        out.append(
            H.section(
                "Reprojection error per frame",
                [H.image(to_png(fig), "per-frame reprojection RMS", cap)],
                "rms",
            )
        )
    return out


def _frames_section(result: MeasureResult, info: RunInfo) -> H.Raw:
    fk = frame_kinds(result)
    counts = {k: int(fk.mask(k).sum()) for k in KIND_STYLE}
    kv = [
        ["frames", str(len(result.frames))],
        ["gave a tip", str(len(result.measured))],
        ["rejected (no tip)", str(len(result.rejected))],
        ["in a point", str(counts["point"])],
    ]
    for kind in ("moving", "outlier", "held", "other"):
        if counts[kind]:
            kv.append([KIND_STYLE[kind][0], str(counts[kind])])
    kv.append(["interrupted", "yes" if info.interrupted else "no"])
    blocks = [H.table(None, kv, cls="kv")]
    blocks.append(H.Raw("<h3>Rejected frames</h3>"))
    if result.rejected:
        blocks.append(H.reasons_table(result.rejected, _MAX_NAMES))
    else:
        blocks.append(H.paragraph("No frame was rejected: every frame gave a tip."))
    if result.skipped:
        blocks.append(H.Raw("<h3>Measured frames in no point</h3>"))
        blocks.append(H.reasons_table(result.skipped, _MAX_NAMES))
    rows = []
    for i, f in enumerate(result.frames):
        if f.ok:
            m = f.tip
            where = fk.point[i] or KIND_STYLE[fk.kinds[i]][0]
            rows.append(
                [str(i), f.name, where]
                + [fmt_num(v) for v in m.tip_in_camera]
                + [fmt_num(v) for v in m.std]
                + [fmt_num(m.rms_px, 3), str(m.n_leds)]
            )
        else:
            rows.append([str(i), f.name, f"rejected: {f.reason}"] + ["-"] * 8)
    tab = H.table(
        ["#", "frame", "went into", "x", "y", "z", "std x", "std y", "std z", "RMS (px)", "LEDs"],
        rows,
        num_cols=(0, *range(3, 11)),
    )
    blocks.append(
        H.Raw(
            "<details><summary>Every frame (tip in the camera frame, mm; std from its image "
            f"noise)</summary>{tab.html}</details>"
        )
    )
    return H.section("Frames", blocks, "frames")


def _settings_section(
    camera: Camera, target: Target, config: StillConfig, info: RunInfo, tip_cov
) -> H.Raw:
    K = camera.camera_matrix
    cam = f"{camera.width} x {camera.height} px, f = {K[0, 0]:.1f} px"
    tgt = f"{target.name}, {target.n_leds} LEDs, tip ({', '.join(fmt_num(v) for v in target.tip)})"
    if tip_cov is not None:
        std = np.sqrt(np.clip(np.diag(np.asarray(tip_cov, dtype=np.float64)), 0.0, None))
        cal = (info.calibration_file or "given") + (
            f": tip std ({', '.join(fmt_num(v) for v in std)}) mm, added once to each point"
        )
    else:
        cal = "not given (points' std from the images alone)"
    rows = [
        ["frame source", info.source or "-"],
        ["camera", (f"{info.camera_file}: " if info.camera_file else "") + cam],
        ["target", (f"{info.target_file}: " if info.target_file else "") + tgt + " mm"],
        ["calibration covariance", cal],
        [
            "window",
            f"{config.window} frames" if config.window is not None else "the whole still period",
        ],
        [
            "close when std at most",
            "-" if config.max_std_mm is None else f"{config.max_std_mm:g} mm",
        ],
        ["fewest frames of a point", str(config.min_frames)],
        [
            "motion test",
            f"chi-square(3) level {config.motion_alpha:g} (d^2 > {config.motion_threshold:.1f}), "
            f"and moves over {config.min_motion_mm:g} mm",
        ],
        ["hold after a point", "yes" if config.hold else "no"],
        ["a move needs the next frame to confirm it", "yes" if config.confirm else "no"],
        ["image noise", "fitted per frame" if info.sigma_px is None else f"{info.sigma_px:g} px"],
        [
            "LED perspective correction",
            "no" if info.led_diameter_mm is None else f"LED diameter {info.led_diameter_mm:g} mm",
        ],
    ]
    return H.section("Settings", [H.table(None, rows, cls="kv")], "settings")


def measurement_report(
    result: MeasureResult,
    camera: Camera,
    target: Target,
    config: StillConfig | None = None,
    info: RunInfo | None = None,
    tip_cov=None,
    page_dir: str | None = None,
) -> str:
    """The HTML report of a measuring run.

    Parameters
    ----------
    result : MeasureResult
        The run: every frame in order (with its tip and covariance or the reason it has none),
        the points, and the measured frames in no point with the reason.
    camera : Camera
    target : Target
        The calibrated target the run measured with.
    config : StillConfig, optional
        How frames were grouped into points (default: the defaults).
    info : RunInfo, optional
        Source, file names, noise and correction settings, interruption, the run's warnings.
    tip_cov : ndarray of shape (3, 3), optional
        The calibration's tip covariance, if it was added to the points.
    page_dir : str, optional
        The folder the report goes to, for the links of its overlay thumbnails to the full
        overlays (default: the working folder).

    Returns
    -------
    str
        A self-contained HTML document (figures embedded as PNG data URIs, inline CSS, no
        scripts, no network references); only the overlay thumbnails link to files, the full
        overlays.
    """
    config = config or StillConfig()
    info = info or RunInfo()
    points = list(result.points)
    dists = _distances(points)
    flagged = _flagged(result, info)
    warnings = _warnings(result, config, info, dists, flagged)
    body = []
    if warnings:
        body.append(H.notice(f"Warnings ({len(warnings)})", warnings, kind="warn"))
    else:
        body.append(H.notice("No warnings", [], kind="ok"))
    body.append(_points_section(result, config, tip_cov, flagged))
    section = _distances_section(dists)
    if section is not None:
        body.append(section)
    body += _figures(result)
    body.append(_frames_section(result, info))
    worst = sorted(((f.name, f.tip.rms_px) for f in result.measured), key=lambda nr: -nr[1])
    thumbs = overlay_thumbnails(info.overlays, dict(result.rejected), worst, page_dir)
    if thumbs is not None:
        body.append(thumbs)
    body.append(_settings_section(camera, target, config, info, tip_cov))
    n = len(result.frames)
    subtitle = (
        f"{len(points)} point{'s' if len(points) != 1 else ''} from {n} frame"
        f"{'s' if n != 1 else ''} ({len(result.measured)} with a tip)"
        + (f"; source {info.source}" if info.source else "")
        + f"; target {target.name}; camera {camera.width} x {camera.height} px"
        + ("; interrupted" if info.interrupted else "")
    )
    footer = (
        f"lightpen {__version__}. Units: mm and px. Points and tips in the camera frame (OpenCV: "
        "x right, y down, z forward); the target's tip in its own frame. Frames are numbered in "
        "the order taken."
    )
    return H.page("Measuring report", body, subtitle=subtitle, footer=footer)


def write_measurement_report(
    path: str | os.PathLike,
    result: MeasureResult,
    camera: Camera,
    target: Target,
    config: StillConfig | None = None,
    info: RunInfo | None = None,
    tip_cov=None,
) -> None:
    """Write :func:`measurement_report` to ``path`` atomically (UTF-8)."""
    page = os.path.dirname(os.path.abspath(path))
    atomic_write_text(
        path, measurement_report(result, camera, target, config, info, tip_cov, page_dir=page)
    )
