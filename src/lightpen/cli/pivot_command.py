"""``lightpen pivot``: pivot calibration from poses recorded by an optical tracker."""

from __future__ import annotations

import argparse
import sys

import numpy as np

from ..errors import InputError
from ..fileio import write_json
from ..tracked.fixture import SLIDE_STEP_MM, contact_note, slide_sensitivity
from ..tracked.pivot import solve_pivot
from ..tracked.poses import FORMATS, read_poses, reinterpret_quaternions
from ..tracked.robust import MAHALANOBIS_THRESHOLD, MIN_SPREAD_DEG, rejected_blocks, robust_pivot
from ..tracked.segment import TOLERANCE_MM
from . import COMMANDS
from ._common import add_force_argument, check_outputs, fmt_vec, plural, report_written, seed_type

__all__ = ["add_parser", "run"]

MAX_TRIALS = 1_000_000
_ORDER_RATIO = 0.2  # the other quaternion order must fit 5x better to be suggested
FIXTURE_HINT = "lightpen pivot --fixture F.yaml NAME=POSES ..., docs/guide/fixtures.md"
_ORDER_NAMES = {
    "quat": "scalar-last (x y z qx qy qz qw)",
    "quat-wxyz": "scalar-first (x y z qw qx qy qz)",
}


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "pivot",
        help=COMMANDS["pivot"],
        description=(
            "Pivot calibration from marker-to-tracker poses (X_tracker = R X_marker + t, mm). "
            "POSES is a text file with one pose a line: 'x y z qx qy qz qw' (quat, scalar last), "
            "'x y z qw qx qy qz' (quat-wxyz), 12 numbers of a 3 x 4 matrix or 16 of a 4 x 4, "
            "row-major, or a 4 x 4 matrix over four lines; whitespace or commas; '#' comments. "
            "Or a folder of such files (one matrix a file, as NifTK and scikit-surgery record "
            "NDI trackers), a PLUS/IGSIO sequence file (.igs.mha, .seq.mha, .mha, .igs.nrrd; "
            "frames whose TransformStatus is not OK are skipped) or an NDI Track/ToolBox CSV "
            "export (Q0 Qx Qy Qz Tx Ty Tz columns; missing rows skipped). "
            "Least squares on the poses that RANSAC (least median of "
            "squares over 3-pose samples) and a chi-square(3) 99.9 % Mahalanobis threshold "
            "keep. Prints a summary; --out writes the result JSON."
        ),
    )
    p.add_argument(
        "poses",
        metavar="POSES",
        nargs="*",
        help="pose file, folder of pose files or sequence; with --fixture, NAME=POSES for each "
        "point of the fixture (a session pivoting on it)",
    )
    p.add_argument(
        "--fixture",
        metavar="F.yaml",
        help="calibrate on a fixture's points (docs/guide/fixtures.md): the tip from each "
        "point's mean contact, checked against the pivot-only tip of the same sessions",
    )
    p.add_argument(
        "--segment",
        metavar="RECORDING",
        help="with --fixture: one continuous recording of every point in turn, split into its "
        "still-tip segments (named in the fixture's order)",
    )
    p.add_argument(
        "--still-tolerance",
        type=float,
        default=TOLERANCE_MM,
        metavar="MM",
        help=f"with --segment: how far the tip may move in a segment (default {TOLERANCE_MM:g})",
    )
    p.add_argument(
        "--format",
        choices=FORMATS,
        default="auto",
        help=(
            "pose format (default auto: sequence files by name or header, NDI CSV by its "
            "header, else 7 numbers = quat, 12 = matrix34, 16 or 4 a line = matrix44)"
        ),
    )
    p.add_argument(
        "--transform",
        metavar="NAME",
        help=(
            "the transform of a sequence file (e.g. StylusToReference) or the tool of an NDI "
            "CSV export to read; needed when the file holds several (the error lists them)"
        ),
    )
    p.add_argument("--out", metavar="RESULT.json", help="write the calibration result here")
    p.add_argument(
        "--report",
        metavar="R.html",
        help=(
            "write a self-contained HTML page: residual per pose over time with the rejected "
            "blocks, and the orientation coverage; with --fixture, the fixture calibration's "
            "page (verdict, both tips and their ellipses, residual per point, budget)"
        ),
    )
    add_force_argument(p)
    robust = p.add_mutually_exclusive_group()
    robust.add_argument(
        "--threshold",
        type=float,
        metavar="MM",
        help="reject poses whose residual exceeds MM (default: automatic, from the noise)",
    )
    robust.add_argument(
        "--no-robust", action="store_true", help="plain least squares over every pose"
    )
    p.add_argument(
        "--min-spread",
        type=float,
        default=MIN_SPREAD_DEG,
        metavar="DEG",
        help=f"refuse below this orientation spread (default {MIN_SPREAD_DEG:g} deg)",
    )
    p.add_argument("--trials", type=int, default=500, help="RANSAC samples (default 500)")
    p.add_argument("--seed", type=seed_type, default=0, help="RANSAC random seed (default 0)")
    p.add_argument("--residuals", action="store_true", help="also print every pose's residual")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    if args.fixture is None:
        if args.segment:
            raise InputError("needs --fixture (the points the segments are on)", "--segment")
        if len(args.poses) != 1:
            raise InputError(
                f"expected one pose file, got {len(args.poses)} (several sessions: --fixture)",
                "POSES",
            )
        args.poses = args.poses[0]
    _check_options(args)
    if args.fixture is not None:
        from .fixture_pivot import run_fixture

        return run_fixture(args)
    check_outputs({"--out": args.out, "--report": args.report}, [args.poses], force=args.force)
    poses = read_poses(args.poses, args.format, transform=args.transform)
    result = robust_pivot(
        poses.rotations,
        poses.translations,
        robust=not args.no_robust,
        threshold=args.threshold,
        min_spread_deg=args.min_spread,
        trials=args.trials,
        rng=args.seed,
        source=args.poses,
    )
    warnings = list(result.warnings)
    hint = _quaternion_order_hint(poses, result.inliers)
    if hint:
        warnings.append(hint)
    sensitivity = slide_sensitivity(poses.rotations[result.inliers], result.tip)
    contact, slide_warning = contact_note(sensitivity, FIXTURE_HINT)
    if slide_warning:
        warnings.append(slide_warning)
    if args.out:
        extra = {"source": args.poses, "pose_format": poses.format, "poses_total": len(poses)}
        if poses.unit != "line":
            extra["pose_unit"] = poses.unit
            extra["pose_labels"] = list(poses.labels)
        if poses.transform is not None:
            extra["transform"] = poses.transform
        if poses.skipped:
            extra["skipped"] = [{"pose": lab, "reason": why} for lab, why in poses.skipped]
        doc = result.to_json(poses.lines, extra=extra)
        doc["contact"] = contact
        doc["warnings"] = warnings
        write_json(args.out, doc)
    if args.report:
        from ..report.pivot import write_pivot_report  # matplotlib: only when a report is asked

        write_pivot_report(args.report, poses, result, warnings, contact)
    _print_summary(args, poses, result)
    print(
        f"tip std assumes a contact that holds still: a slide of {SLIDE_STEP_MM:g} mm in the "
        f"divot moves the tip {sensitivity:.2f} mm along the stylus, unseen in rms and std"
    )
    if args.residuals:
        _print_residuals(poses, result)
    for w in warnings:
        print(f"lightpen pivot: warning: {w}", file=sys.stderr)
    report_written([args.out, args.report])
    return 0


def _check_options(args) -> None:
    if args.threshold is not None and not (
        np.isfinite(args.threshold) and 0 < args.threshold <= 1000
    ):
        raise InputError(
            f"must be a positive number of mm up to 1000, got {args.threshold}", "--threshold"
        )
    if not 1 <= args.trials <= MAX_TRIALS:
        raise InputError(f"must be between 1 and {MAX_TRIALS}, got {args.trials}", "--trials")
    if not (np.isfinite(args.min_spread) and 0 <= args.min_spread <= 180):
        raise InputError(
            f"must be a non-negative number of degrees up to 180, got {args.min_spread}",
            "--min-spread",
        )
    if not (np.isfinite(args.still_tolerance) and args.still_tolerance > 0):
        raise InputError(
            f"must be a positive number of mm, got {args.still_tolerance}", "--still-tolerance"
        )


def _quaternion_order_hint(poses, used) -> str | None:
    """Suggest the other quaternion order when it fits the same poses far better."""
    if poses.format not in ("quat", "quat-wxyz"):
        return None
    other = reinterpret_quaternions(poses)
    ours = solve_pivot(poses.rotations[used], poses.translations[used]).rms
    theirs = solve_pivot(other.rotations[used], other.translations[used]).rms
    if theirs < _ORDER_RATIO * ours:
        return (
            f"the quaternions look {_ORDER_NAMES[other.format]}: --format {other.format} fits with "
            f"rms {theirs:.2f} mm instead of {ours:.2f} mm"
        )
    return None


def _print_summary(args, poses, result) -> None:
    n = len(poses)
    rejected = np.flatnonzero(~result.inliers)
    what = f"format {poses.format}" + (f", transform {poses.transform}" if poses.transform else "")
    print(f"pivot calibration: {plural(n, 'pose')} from {args.poses} ({what})")
    if poses.skipped:
        reasons = sorted({why for _, why in poses.skipped})
        print(
            f"skipped {plural(len(poses.skipped), poses.unit)} without a usable pose "
            f"({'; '.join(reasons[:3])}{'; ...' if len(reasons) > 3 else ''})"
        )
    print(f"tip (marker frame):    {fmt_vec(result.tip)} mm  std {fmt_vec(result.tip_std)} mm")
    print(f"pivot (tracker frame): {fmt_vec(result.pivot)} mm  std {fmt_vec(result.pivot_std)} mm")
    if result.method == "least-squares":
        rule = "no outlier rejection"
    elif result.threshold_mm is None:
        rule = f"{result.method}, Mahalanobis distance > {MAHALANOBIS_THRESHOLD:.2f}"
    else:
        rule = f"{result.method}, residual > {result.threshold_mm:g} mm"
    blocks = rejected_blocks(result.inliers)
    listed = ", ".join(
        _short(poses, a) if a == b else f"{_short(poses, a)}-{_short(poses, b)}"
        for a, b in blocks[:8]
    ) + (", ..." if len(blocks) > 8 else "")
    unit = poses.unit + ("s" if rejected.size > 1 else "")
    print(
        f"rms {result.rms_mm:.3f} mm over {plural(n - rejected.size, 'pose')}; "
        f"{rejected.size} rejected ({rule})" + (f": {unit} {listed}" if rejected.size else "")
    )
    s = result.spread
    print(
        f"orientation spread {s.min_deg:.1f} deg in the tip's least determined direction "
        f"(refused below {args.min_spread:g} deg, --min-spread); RMS rotation about the "
        f"principal axes {', '.join(f'{x:.1f}' for x in s.principal_deg)} deg"
    )
    if rejected.size:
        ls = result.least_squares
        print(f"plain least squares over all poses: tip {fmt_vec(ls.tip)} mm, rms {ls.rms:.3f} mm")


def _short(poses, k: int) -> str:
    """A pose's label without its unit word (``12`` for ``line 12``), for lists."""
    label = poses.labels[k]
    return label.split(" ", 1)[1] if label.startswith(poses.unit + " ") else label


def _print_residuals(poses, result) -> None:
    dist = result.mahalanobis
    width = max(5, max(len(_short(poses, k)) for k in range(len(poses))))
    print(f"{poses.unit:<{width}}      rx        ry        rz     |r| mm  mahal  used")
    for k, r in enumerate(result.residuals):
        m = f"{dist[k]:6.2f}" if dist is not None else "     -"
        used = "yes" if result.inliers[k] else "no"
        print(
            f"{_short(poses, k):>{width}} {r[0]:9.3f} {r[1]:9.3f} {r[2]:9.3f} "
            f"{np.linalg.norm(r):9.3f} {m}  {used}"
        )
