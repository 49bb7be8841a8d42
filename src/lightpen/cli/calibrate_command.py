"""``lightpen calibrate``: calibrate the probe tip from a pivot session."""

from __future__ import annotations

import dataclasses
import os

import numpy as np

from ..calibrate import DEFAULT_METHOD, METHODS, TwoStepOptions, calibrate
from ..camera import load_camera
from ..errors import InputError
from ..fileio import write_json
from ..sessions import load_frames
from ..target import load_target, save_target
from ._common import (
    add_led_diameter_arguments,
    check_outputs,
    fmt_vec,
    led_diameter,
)


def add_parser(sub) -> None:
    p = sub.add_parser(
        "calibrate",
        help="calibrate the probe tip from a pivot session",
        description="Calibrate the probe-tip centre from frames taken while the tip rests in a "
        "cone. Writes the result JSON; optionally a target file carrying the calibrated tip.",
    )
    p.add_argument("--camera", required=True, metavar="FILE", help="camera YAML/JSON")
    p.add_argument("--target", required=True, metavar="FILE", help="target YAML")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument(
        "--observations",
        metavar="FILE|DIR",
        help="observations JSON, or an image folder (with group1/ and group2/ for two groups)",
    )
    src.add_argument("--group1", metavar="FILE|DIR", help="group 1 (in-plane rotations)")
    p.add_argument("--group2", metavar="FILE|DIR", help="group 2 (tilts); with --group1")
    p.add_argument("--method", choices=sorted(METHODS), default=DEFAULT_METHOD)
    p.add_argument(
        "--pose",
        choices=("homography", "pnp"),
        default="homography",
        help="per-frame pose of two-step/ref8: the paper's homography (default) or IPPE+LM",
    )
    p.add_argument(
        "--sigma-beta",
        type=float,
        default=2.0,
        metavar="DEG",
        help="tilt-angle std used by eq (9) of two-step (default 2, the paper's)",
    )
    p.add_argument("--out", required=True, metavar="RESULT.json", help="result JSON")
    p.add_argument("--write-target", metavar="CALIBRATED.yaml", help="target with calibrated tip")
    p.add_argument("--report", metavar="FILE.html", help="self-contained HTML report with figures")
    add_led_diameter_arguments(
        p,
        "image folders: LED diameter, to correct the perspective offset of tilted LEDs "
        "(default: the target file's led_diameter)",
    )
    p.set_defaults(func=run)


def load_session(args, target, camera):
    """The frames named on the command line (files or image folders) and the images rejected."""
    opts = None
    diameter, _ = led_diameter(args, target)
    if diameter is not None:
        from ..detect import DetectOptions

        opts = DetectOptions(centring="disc", led_diameter_mm=diameter)
    if args.observations:
        if args.group2:
            raise InputError("use --group2 with --group1, not with --observations", "--group2")
        return load_frames(args.observations, target, camera, detect_options=opts)
    if not args.group2:
        raise InputError("--group1 needs --group2", "--group1")
    frames, rejected = load_frames(args.group1, target, camera, 1, opts)
    frames2, rejected2 = load_frames(args.group2, target, camera, 2, opts)
    names = {f.name for f in frames}
    clash = [f.name for f in frames2 if f.name in names]
    if clash:
        raise InputError(f"frame name {clash[0]!r} is also in {args.group1}", args.group2)
    return frames + frames2, {**rejected, **rejected2}


def _options(method, args):
    if method in ("two-step", "ref8"):
        if not (0 <= args.sigma_beta <= 45):
            raise InputError(
                f"must be between 0 and 45 deg, got {args.sigma_beta:g}", "--sigma-beta"
            )
        return TwoStepOptions(pose_method=args.pose, sigma_beta_deg=args.sigma_beta)
    return None


def run(args) -> int:
    inputs = [args.camera, args.target, args.observations, args.group1, args.group2]
    outputs = {"--out": args.out, "--write-target": args.write_target, "--report": args.report}
    check_outputs(outputs, inputs)
    camera = load_camera(args.camera)
    target = load_target(args.target)
    frames, not_detected = load_session(args, target, camera)
    result = calibrate(args.method, camera, target, frames, _options(args.method, args))
    if not_detected:
        rejected = {**not_detected, **result.frames_rejected}
        result = dataclasses.replace(result, frames_rejected=rejected)
    write_json(args.out, result.to_json())
    if args.report:
        from ..report import write_calibration_report  # matplotlib only when asked

        write_calibration_report(args.report, result, camera, target, frames)
    images = any(p and os.path.isdir(p) for p in (args.observations, args.group1, args.group2))
    print(summary(result, args, led_diameter(args, target)[1] if images else None))
    missing = [a for a, ok in zip("xyz", result.observable) if not ok]
    if missing:
        hint = next(
            (w for w in result.warnings if "not observable" in w),
            f"{', '.join(missing)} of the tip is not observable from these frames",
        )
        raise InputError(
            f"{hint}; result written to {args.out} without {'/'.join(missing)}",
            args.observations or args.group1,
        )
    if args.write_target:
        note = (
            f"calibrated by lightpen ({result.method}); tip std "
            f"{fmt_vec(result.tip_std, 4)} mm; from {len(result.frames_used)} frames"
        )
        save_target(target.with_tip(result.tip), args.write_target, comment=note)
    return 0


def summary(result, args, perspective: str | None = None) -> str:
    """The printed summary; ``perspective``: how detected LED centres were corrected, if any."""
    lines = [
        f"method     {result.method}",
        f"tip        {fmt_vec(np.where(result.observable, result.tip, np.nan))} mm  (target frame)",
        f"tip std    {fmt_vec(result.tip_std)} mm",
        f"pivot      {fmt_vec(result.pivot, 3)} mm  (camera frame)",
        f"rms        {result.rms_px:.3f} px",
        f"frames     {len(result.frames_used)} used, {len(result.frames_rejected)} rejected",
    ]
    by_reason = {}
    for name, why in result.frames_rejected.items():
        by_reason.setdefault(why, []).append(name)
    for why, names in by_reason.items():
        shown = ", ".join(names) if len(names) <= 3 else f"{names[0]} ... {names[-1]}"
        lines.append(f"  rejected {shown}: {why}")
    if perspective is not None:
        lines.append(f"detection  perspective correction: {perspective}")
    d = result.details
    if result.method == "two-step":
        lines.append(
            f"two-step   dx, dy = {d['dx']:.4f}, {d['dy']:.4f} mm; dz = {d['dz']:.4f} mm (slope), "
            f"{d['dz_eq8']:.4f} mm (eq 8)"
        )
        lines.append(
            f"           repeatability {fmt_vec(d['repeatability_mm'])} mm; z resolution "
            f"{d['resolution_z_mm']:.3f} mm; sigma_z (eq 9) {d['sigma_z_eq9_mm']:.3f} mm"
        )
    if "crlb_tip_std" in d:
        lines.append(
            f"bound      {fmt_vec(d['crlb_tip_std'])} mm  (Cramer-Rao std for these frames at "
            "this estimate)"
        )
    for w in result.warnings:
        lines.append(f"warning: {w}")
    written = [args.out] + [p for p in (args.write_target, args.report) if p]
    lines.append("wrote " + ", ".join(written))
    return "\n".join(lines)


__all__ = ["add_parser", "run", "summary", "load_session"]
