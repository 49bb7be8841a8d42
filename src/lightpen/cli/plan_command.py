"""``lightpen plan``: the precision a planned pivot session will reach, before any image.

The poses file (``--poses``) is read by :func:`lightpen.session_poses.load_poses`, which says its
format.
"""

from __future__ import annotations

import math

import numpy as np

from ..camera import load_camera
from ..errors import InputError
from ..fileio import write_json
from ..planning import plan_session, repeat_counts
from ..pose import in_general_position
from ..session_poses import load_poses, paper_protocol
from ..target import load_target
from . import COMMANDS
from ._common import add_force_argument, check_outputs, fmt_vec, report_written

__all__ = ["add_parser", "run", "load_poses", "PRESETS"]


def _paper_group1() -> tuple:
    return tuple(p for p in paper_protocol() if p.group == 1)


PRESETS = {
    "paper-protocol": paper_protocol,  # the paper's experiment: 11 in-plane + 11 tilts
    "paper-group1": _paper_group1,  # its in-plane rotations alone (z not observable)
}


def add_parser(sub) -> None:
    p = sub.add_parser(
        "plan",
        help=COMMANDS["plan"],
        description="Print the Cramer-Rao bound of the calibrated tip, per axis of the target "
        "frame, for a planned set of (gamma, beta) pivot poses, and the extra poses that would "
        "lower it most. No images needed.",
    )
    p.add_argument("--camera", required=True, metavar="FILE", help="camera YAML/JSON")
    p.add_argument("--target", required=True, metavar="FILE", help="target YAML")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--poses", metavar="FILE", help="CSV of group,gamma_deg,beta_deg")
    src.add_argument("--preset", choices=sorted(PRESETS), help="a built-in pose protocol")
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        "--pivot", nargs=3, type=float, metavar=("X", "Y", "Z"), help="pivot point, camera mm"
    )
    where.add_argument(
        "--distance",
        type=float,
        metavar="MM",
        help="pivot depth with the LEDs centred in the image (default 1500)",
    )
    p.add_argument(
        "--sigma-px",
        type=float,
        default=0.05,
        metavar="S",
        help="image noise per coordinate, px (default 0.05, the paper's)",
    )
    p.add_argument(
        "--tip",
        nargs=3,
        type=float,
        metavar=("X", "Y", "Z"),
        help="the probe tip, target frame mm (default the target file's; give a calibrated "
        "one for the bias prediction)",
    )
    p.add_argument(
        "--suggest", type=int, default=3, metavar="N", help="extra poses to suggest (default 3)"
    )
    p.add_argument("--out", metavar="FILE.json", help="write the plan as JSON")
    add_force_argument(p)
    p.set_defaults(func=run)


MAX_DISTANCE_MM = 1e5  # a pivot 100 m from the camera is not a light-pen session


def _check_args(args) -> None:
    if not (math.isfinite(args.sigma_px) and 0 < args.sigma_px <= 100):
        raise InputError(f"must be a positive number of px, got {args.sigma_px:g}", "--sigma-px")
    if args.distance is not None and not (
        math.isfinite(args.distance) and 0 < args.distance <= MAX_DISTANCE_MM
    ):
        raise InputError(
            f"must be a positive number of mm up to {MAX_DISTANCE_MM:g}, got {args.distance:g}",
            "--distance",
        )
    if args.pivot is not None:
        if not all(math.isfinite(v) and abs(v) <= MAX_DISTANCE_MM for v in args.pivot):
            raise InputError("must be three finite numbers", "--pivot")
        if args.pivot[2] <= 0:
            raise InputError(
                f"Z must be positive (in front of the camera), got {args.pivot[2]:g}", "--pivot"
            )
    if args.tip is not None and not all(math.isfinite(v) and abs(v) <= 1e4 for v in args.tip):
        raise InputError("must be three finite numbers of mm (up to 1e4)", "--tip")
    if not 0 <= args.suggest <= 100:
        raise InputError(f"must be between 0 and 100, got {args.suggest}", "--suggest")


def run(args) -> int:
    _check_args(args)
    check_outputs({"--out": args.out}, [args.camera, args.target, args.poses], force=args.force)
    camera = load_camera(args.camera)
    target = load_target(args.target)
    if target.is_planar and not in_general_position(target.leds[:, :2]):
        raise InputError(
            "the LEDs are all on one line but one: no frame of them determines the target's "
            "pose (a planar target needs 4 LEDs with no 3 on a line), so no bound exists",
            args.target,
        )
    poses = load_poses(args.poses) if args.poses else PRESETS[args.preset]()
    plan = plan_session(
        camera,
        target,
        poses,
        pivot=None if args.pivot is None else np.array(args.pivot),
        distance=args.distance,
        sigma_px=args.sigma_px,
        suggest=args.suggest,
        tip=None if args.tip is None else np.array(args.tip),
    )
    if plan.n_poses == 0:
        raise InputError("no planned pose sees 4 LEDs in the image", args.poses or args.preset)
    if args.out:
        doc = plan.to_json()
        doc["poses"] = [
            {"group": p.group, "gamma_deg": p.gamma_deg, "beta_deg": p.beta_deg} for p in poses
        ]
        for entry, count in zip(doc["suggestions"], repeat_counts(poses, plan.suggestions)):
            entry["images_at_this_pose"] = count  # 2: a second image at a pose already taken
        write_json(args.out, doc)
    print(summary(plan, len(poses), poses))
    report_written([args.out])
    return 0


def _std(v) -> str:
    return "  ".join(
        f"{a} {x:.4f} mm" if np.isfinite(x) else f"{a} not observable" for a, x in zip("xyz", v)
    )


_ORDINAL = {2: "second", 3: "third", 4: "fourth", 5: "fifth"}


def summary(plan, n_planned: int, poses=()) -> str:
    lines = [
        f"plan       {plan.n_poses} of {n_planned} poses usable, pivot "
        f"{fmt_vec(plan.pivot, 1)} mm, image noise {plan.sigma_px:g} px",
        f"tip bound  {_std(plan.tip_std)}  (Cramer-Rao, 1 sigma, target frame)",
        "rotation   RMS spread seen by the target's x, y, z: "
        + ", ".join(f"{x:.1f}" for x in plan.rotation_spread_deg)
        + " deg",
    ]
    bias = np.asarray(plan.tip_bias, dtype=np.float64)
    if np.all(np.isfinite(bias)):
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = np.abs(bias) / np.asarray(plan.crlb_tip_std, dtype=np.float64)
        lines.append(
            "bias       "
            + "  ".join(f"{a} {b:+.4f} mm ({r:.2f} std)" for a, b, r in zip("xyz", bias, ratio))
            + "  (the fit's, second order)"
        )
    lines += [f"warning    {w}" for w in plan.warnings]
    if plan.suggestions:
        lines.append("suggested  extra poses, best first (each with the bound once added):")
        counts = repeat_counts(poses, plan.suggestions)
        for i, (s, c) in enumerate(zip(plan.suggestions, counts), start=1):
            where = f"gamma {s.pose.gamma_deg:6.1f} deg, beta {s.pose.beta_deg:6.1f} deg"
            if c > 1:
                nth = _ORDINAL.get(c, f"{c}th")
                where = f"a {nth} image at {where}"
            lines.append(f"  {i:2d}. {where}  ->  {_std(s.tip_std)}")
    return "\n".join(lines)
