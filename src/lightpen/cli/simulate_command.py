"""``lightpen simulate``: write a simulated pivot session with its ground truth."""

from __future__ import annotations

import dataclasses
import os
import sys

import numpy as np

from ..camera import save_camera
from ..errors import InputError
from ..fileio import write_image, write_json
from ..observations import save_observations
from ..simulate import PRESETS
from ..target import save_target
from ..workflows.simulation import SESSION_FILES, build_session, render_options, write_session
from ._common import (
    add_force_argument,
    check_folder_entries,
    check_output_folder,
    folder_name,
    seed_type,
    staged_folder,
)
from .progress import Progress
from .simulate_fixture import add_fixture_arguments, run_fixture_simulation

OUTPUT_FILES = SESSION_FILES
MEASURE_OUTPUTS = ("truth-points.csv", "artefact.yaml")
# The paper's calibrated tip (its Table 2): the tip of a simulated measuring run's pen.
PAPER_TIP = (-19.271, -0.234, -0.967)
IMAGE_OUTPUTS = ("group1", "group2", "frames", "images-truth.json", "images-camera.yaml")


def add_parser(sub) -> None:
    p = sub.add_parser(
        "simulate",
        help="simulate a pivot session or a measuring run, with ground truth",
        description="Simulate a pivot session (--preset) or a measuring run, the pen touching "
        "known points (--measure), and write camera.yaml, target.yaml, observations.json and "
        "truth.json into a folder. A measuring run's target.yaml carries the true tip (a "
        "calibrated pen) and truth-points.csv the touched points: run 'lightpen measure "
        "--observations DIR/observations.json' on it and compare.",
    )
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--preset", choices=sorted(PRESETS), help="pivot-session preset")
    what.add_argument(
        "--measure",
        metavar="square|bar|sphere|cup|bore|plane|POINTS.csv",
        help="a measuring run: 'square' (the corners of a square, see --side, --distance, "
        "--tilt), the points of a name,x,y,z CSV (camera frame, mm), touched in order, or a "
        "calibrated artefact probed with a 3 mm ball (truth.json, artefact.yaml): 'bar' (a "
        "200 mm scale bar with cones at both ends in VDI/VDE 2634's 7 positions x 3), "
        "'sphere' (25.4 mm, 25 points), 'cup' (a 40 mm spherical cup, 25 points), 'bore' "
        "(20 mm, 20 points), 'plane' (10 points)",
    )
    add_fixture_arguments(p, what)
    m = p.add_argument_group("measuring run (--measure)")
    m.add_argument("--side", type=float, default=100.0, metavar="MM", help="square side (100)")
    m.add_argument(
        "--distance", type=float, default=1700.0, metavar="MM", help="square depth (1700)"
    )
    m.add_argument(
        "--tilt", type=float, default=30.0, metavar="DEG",
        help="the square's plane turned about the camera x axis (default 30: two sides in depth)",
    )  # fmt: skip
    m.add_argument("--frames", type=int, default=5, help="still frames per point (default 5)")
    p.add_argument("--seed", type=seed_type, default=0, help="random seed (default 0)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--pixel-noise", type=float, metavar="PX", help="override image noise std")
    p.add_argument("--angle-noise", type=float, metavar="DEG", help="override pose angle noise")
    p.add_argument("--drop-prob", type=float, metavar="P", help="probability an LED is unseen")
    p.add_argument(
        "--images",
        action="store_true",
        help="also render the frames (8-bit PNG) into group1/ and group2/",
    )
    add_imperfection_arguments(p)
    add_force_argument(p)
    p.set_defaults(func=run)


def run(args) -> int:
    check_output_folder(args.out, _measure_inputs(args))
    if args.fixture is not None:
        return run_fixture_simulation(args)
    if args.measure is not None:
        return run_measure(args)
    names = OUTPUT_FILES + (IMAGE_OUTPUTS if args.images else ())
    existing = [f for f in names if os.path.exists(os.path.join(args.out, f))]
    if existing and not args.force:
        raise InputError(
            f"already holds {', '.join(existing)}; use --force to replace them", args.out
        )
    for name, value, lo, hi in (
        ("--pixel-noise", args.pixel_noise, 0.0, 100.0),
        ("--angle-noise", args.angle_noise, 0.0, 90.0),
        ("--drop-prob", args.drop_prob, 0.0, 1.0),
    ):
        if value is not None and not (lo <= value <= hi):
            raise InputError(f"must be between {lo:g} and {hi:g}, got {value:g}", name)
    imperfections = imperfections_from_args(args)
    session = build_session(
        args.preset, args.seed, args.pixel_noise, args.angle_noise, args.drop_prob, imperfections
    )
    outside_note = None
    if args.images:
        from ..simulate.render import leds_outside_image, write_session_images

        outside = leds_outside_image(session)
        if outside:
            n_leds = sum(len(v) for v in outside.values())
            per_group: dict[object, list] = {}
            for f in session.frames:
                if f.name in outside:
                    per_group.setdefault(f.group, []).append(f.name)
            where = "; ".join(
                f"{len(names)} of {sum(fr.group == g for fr in session.frames)} frames of "
                + (f"group {g}" if g else "no group")
                + f" ({', '.join(names[:3])}{', ...' if len(names) > 3 else ''})"
                for g, names in per_group.items()
            )
            outside_note = (
                f"{n_leds} LEDs fall outside the {session.spec.camera.width} x "
                f"{session.spec.camera.height} image and are not drawn: {where}. "
                "Detection loses them; a frame left without enough LEDs is rejected "
                "(images-truth.json lists them under outside_image)"
            )

    with staged_folder(args.out) as tmp:  # a run killed half-way leaves no half session
        if args.images:
            options = render_options(args.realistic, args.pixel_noise)
            # target.yaml carries the rendered LEDs' size and depth: detection corrects both
            write_session(session, tmp, options.led_diameter_mm, options.led_depth_mm)
            rng = np.random.default_rng([args.seed, 1])
            with Progress("render") as progress:
                write_session_images(session, tmp, options, rng=rng, fmt="png", progress=progress)
        else:
            write_session(session, tmp)
    n1 = sum(f.group == 1 for f in session.frames)
    n2 = sum(f.group == 2 for f in session.frames)
    print(
        f"wrote {folder_name(args.out)}: {n1} + {n2} frames of preset {args.preset} "
        f"(seed {args.seed})"
        + (", rendered into group1/ and group2/" if args.images else "")
        + "; "
        f"true tip {tuple(round(float(x), 4) for x in session.truth.tip)} mm"
    )
    if args.drop_prob:
        from ..simulate.render import leds_dropped

        dropped = leds_dropped(session)
        n_dropped = sum(len(v) for v in dropped.values())
        print(
            f"{n_dropped} LEDs dropped at random in {len(dropped)} of {len(session.frames)} "
            f"frames (--drop-prob {args.drop_prob:g}): left out of observations.json"
            + (" and not drawn" if args.images else "")
        )
    if outside_note:
        print(f"lightpen simulate: warning: {outside_note}", file=sys.stderr)
    return 0


def add_imperfection_arguments(p) -> None:
    """A real pen's imperfections: ``--realistic`` and the errors one by one."""
    g = p.add_argument_group("a real pen (the files keep the nominal values, with these std)")
    g.add_argument(
        "--realistic",
        action="store_true",
        help="LEDs 0.02 mm off the target file, intrinsics off by a calibration's error "
        "(0.03 %% focal, 1 px centre), both declared in the files; rendered LEDs whose centre "
        "moves with the viewing angle, 1 %% pixel response non-uniformity, 0.04 px centring "
        "jitter",
    )
    g.add_argument("--led-error", type=float, metavar="MM", help="LED error std, mm (in-plane)")
    g.add_argument("--led-height-error", type=float, metavar="MM", help="LED height error, mm")
    g.add_argument("--focal-error", type=float, metavar="REL", help="relative fx, fy error std")
    g.add_argument("--centre-error", type=float, metavar="PX", help="cx, cy error std, px")
    g.add_argument(
        "--undeclared",
        action="store_true",
        help="do not write the errors' std into the files (led_std, intrinsics_std)",
    )


# each error's option, its largest std (a pen far worse is not a calibrated one) and unit
IMPERFECTION_RANGES = (
    ("--led-error", 10.0, " mm"),
    ("--led-height-error", 10.0, " mm"),
    ("--focal-error", 0.1, " (relative: 10 %)"),
    ("--centre-error", 500.0, " px"),
)


def imperfections_from_args(args):
    """The Imperfections the options ask for (None: a perfect pen)."""
    from ..simulate.imperfect import REALISTIC, Imperfections

    base = REALISTIC if args.realistic else Imperfections()
    given = {
        "led_error_mm": args.led_error,
        "led_height_error_mm": args.led_height_error,
        "focal_error": args.focal_error,
        "centre_error_px": args.centre_error,
    }
    for (flag, hi, unit), v in zip(IMPERFECTION_RANGES, given.values(), strict=True):
        if v is not None and not (np.isfinite(v) and 0 <= v <= hi):
            raise InputError(f"must be between 0 and {hi:g}{unit}, got {v:g}", flag)
    changes = {k: v for k, v in given.items() if v is not None}
    if args.undeclared:
        changes["declare"] = False
    imp = dataclasses.replace(base, **changes)
    return None if imp == Imperfections(declare=imp.declare) else imp


def _touched_points(args):
    """Names and camera-frame points of the run (``--measure``)."""
    from ..simulate.touches import square_corners

    if args.measure == "square":
        for name, v in (("--side", args.side), ("--distance", args.distance)):
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"must be a positive number of mm, got {v:g}", name)
        if not (np.isfinite(args.tilt) and abs(args.tilt) < 80):
            raise InputError(f"must be below 80 deg, got {args.tilt:g}", "--tilt")
        pts = square_corners([0.0, 100.0, args.distance], args.side, args.tilt)
        return [f"p{k + 1}" for k in range(4)], pts
    from ..points_io import read_points_csv

    points = read_points_csv(args.measure)
    if np.any(points.points[:, 2] <= 0):
        raise InputError("every point must lie in front of the camera (z > 0)", args.measure)
    return list(points.names), points.points


ARTEFACTS = ("bar", "sphere", "cup", "bore", "plane")
BALL_MM = 3.0  # the simulated probe's ball
BALL_STD_MM = 0.001
ARTEFACT_U_MM = 0.0005  # the artefacts' calibration uncertainty (their values are exact here)


def _artefact_points(kind: str, seed: int):
    """``--measure bar|sphere|...``: names, surface points, normals, styli and the truth."""
    from ..simulate import artefacts as A

    rng = np.random.default_rng([seed, 7])
    centre = np.array([0.0, 100.0, 1600.0])
    styli = None
    truth: dict = {"kind": kind, "ball_diameter": BALL_MM}
    if kind == "bar":
        names, seats = [], []
        for pos, a, b in A.scale_bar_positions(centre, 200.0):
            for rep in range(1, 4):
                names += [f"{pos}-{rep}a", f"{pos}-{rep}b"]
                seats.append(A.bar_touches(a, b, BALL_MM))
        truth |= {"length": 200.0, "u": ARTEFACT_U_MM, "repeats": 3, "positions": [
            {"name": pos, "direction": (b - a) / np.linalg.norm(b - a)}
            for pos, a, b in A.scale_bar_positions(centre, 200.0)]}  # fmt: skip
        pts_bar = np.concatenate([p2 for p2, _ in seats])
        return names, pts_bar, np.concatenate([n2 for _, n2 in seats]), styli, truth
    if kind in ("sphere", "cup"):
        d = 25.4 if kind == "sphere" else 40.0
        pts, normals = A.sphere_touches(centre, d, 25, rng, inside=kind == "cup")
        truth |= {"diameter": d, "centre": centre, "u": ARTEFACT_U_MM}
    elif kind == "bore":
        axis = np.array([1.0, 0.0, 0.2]) / np.linalg.norm([1.0, 0.0, 0.2])
        pts, normals, styli = A.cylinder_touches(centre, axis, 20.0, 30.0, 20, rng, inside=True)
        truth |= {"diameter": 20.0, "point": centre, "direction": axis}
    else:
        normal = np.array([0.0, -0.5, -0.8]) / np.linalg.norm([0.0, -0.5, -0.8])
        pts, normals = A.plane_touches(centre, normal, 80.0, 10, rng)
        truth |= {"point": centre, "normal": normal}
    return [f"p{k + 1}" for k in range(len(pts))], pts, normals, styli, truth


def _save_artefact(folder: str, truth: dict) -> None:
    from ..verify.artefact import Artefact, save_artefact

    if truth["kind"] == "bar":
        where = tuple((p["name"], p["direction"]) for p in truth["positions"])
        art = Artefact("length", "bar-200", truth["length"], truth["u"], where, truth["repeats"])
    elif truth["kind"] in ("sphere", "cup"):
        art = Artefact("sphere", f"{truth['kind']}-{truth['diameter']:g}", truth["diameter"],
                       truth["u"])  # fmt: skip
    else:
        return
    save_artefact(art, os.path.join(folder, "artefact.yaml"))


def _measure_inputs(args) -> list:
    """The points CSV that ``--measure`` reads (none for 'square' or a pivot session)."""
    return [] if args.measure in (None, "square") + ARTEFACTS else [args.measure]


def _measure_truth(frames, run, labels, pts, target, noise, artefact) -> dict:
    """truth.json of a measuring run: the touched points, each frame's true pose and tip."""
    return {
        "format": "lightpen-measure-truth",
        "tip": target.tip,
        "pixel_noise": noise,
        "points": [{"name": n, "xyz": p} for n, p in zip(labels, pts)],
        "artefact": artefact,
        "frames": [
            {
                "name": f.name,
                "touched": labels[k] if k >= 0 else None,
                "tip_in_camera": tip,
                "R": R,
                "t": t,
            }
            for f, k, tip, R, t in zip(
                frames, run.touched, run.tips, run.rotations, run.translations
            )
        ],
    }


def run_measure(args) -> int:
    """``simulate --measure``: a measuring run with its truth (observations, optional frames)."""
    from ..points_io import write_points_csv
    from ..simulate import paper_camera
    from ..simulate.touches import TouchSpec, camera_around, simulate_touches
    from ..target import builtin_target

    names = OUTPUT_FILES + MEASURE_OUTPUTS + (("frames",) if args.images else ())
    check_folder_entries(args.out, names, _measure_inputs(args))
    existing = [f for f in names if os.path.exists(os.path.join(args.out, f))]
    if existing and not args.force:
        raise InputError(
            f"already holds {', '.join(existing)}; use --force to replace them", args.out
        )
    if args.frames < 1:
        raise InputError(f"must be at least 1, got {args.frames}", "--frames")
    for name, value, lo, hi in (("--pixel-noise", args.pixel_noise, 0.0, 100.0),):
        if value is not None and not (lo <= value <= hi):
            raise InputError(f"must be between {lo:g} and {hi:g}, got {value:g}", name)
    target = builtin_target("paper-table1").with_tip(np.array(PAPER_TIP))
    noise = 0.05 if args.pixel_noise is None else args.pixel_noise
    artefact = None
    if args.measure in ARTEFACTS:
        labels, pts, normals, styli, artefact = _artefact_points(args.measure, args.seed)
        target = dataclasses.replace(target, ball_diameter_mm=BALL_MM,
                                     ball_diameter_std_mm=BALL_STD_MM)  # fmt: skip
        spec = TouchSpec(paper_camera(), target, pts, still_frames=args.frames,
                         pixel_noise=noise, normals=normals, styli=styli,
                         stylus_cone_deg=12.0 if styli is not None else 30.0)  # fmt: skip
    else:
        labels, pts = _touched_points(args)
        spec = TouchSpec(paper_camera(), target, pts, still_frames=args.frames, pixel_noise=noise)
    # the paper's lens (f = 10500 px) on a sensor window that holds the whole run: no LED leaves
    # the image, and rendering costs what a small frame costs
    camera = camera_around(spec, float(spec.camera.camera_matrix[0, 0]), rng=args.seed)
    spec = dataclasses.replace(spec, camera=camera)
    run = simulate_touches(spec, args.seed)
    seen = np.isfinite(run.true_points).all(axis=2).sum(axis=1)
    short = [f.name for f, n in zip(run.frames, seen) if n < 4]
    with staged_folder(args.out) as tmp:  # a run killed half-way leaves no half run
        save_camera(spec.camera, os.path.join(tmp, "camera.yaml"))
        if args.images:
            from ..simulate.render import RenderOptions
            from ..simulate.touches import render_touches

            options = RenderOptions()
            target = target.with_led_diameter(options.led_diameter_mm)
        save_target(target, os.path.join(tmp, "target.yaml"),
                    comment="the simulated pen, calibrated: its tip is the true tip")  # fmt: skip
        frames = [
            type(f)(f.name.replace(f"-p{k + 1}", f"-{labels[k]}") if k >= 0 else f.name, f.points)
            for f, k in zip(run.frames, run.touched)
        ]
        save_observations(frames, os.path.join(tmp, "observations.json"))
        truth = _measure_truth(frames, run, labels, pts, target, noise, artefact)
        write_json(os.path.join(tmp, "truth.json"), truth)
        write_points_csv(os.path.join(tmp, "truth-points.csv"), labels, pts)
        if artefact is not None:
            _save_artefact(tmp, artefact)
        if args.images:
            folder = os.path.join(tmp, "frames")
            os.makedirs(folder, exist_ok=True)
            with Progress("render") as progress:
                images = render_touches(run, options, np.random.default_rng([args.seed, 1]))
                for j, (name, image) in enumerate(zip([f.name for f in frames], images)):
                    write_image(os.path.join(folder, f"{name}.png"), image[1])
                    progress(j + 1, len(images))
    print(
        f"wrote {folder_name(args.out)}: a measuring run touching {len(labels)} points "
        f"({len(frames)} frames, {args.frames} still per point; observations.json with "
        f"{noise:g} px image noise"
        + (", frames/ rendered" if args.images else "")
        + f", seed {args.seed}); true points in truth-points.csv"
    )
    if short:
        print(
            f"lightpen simulate: warning: {len(short)} frames see fewer than 4 LEDs in the "
            f"image ({', '.join(short[:3])}{', ...' if len(short) > 3 else ''})",
            file=sys.stderr,
        )
    return 0
