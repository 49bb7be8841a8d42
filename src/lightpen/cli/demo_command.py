"""``lightpen demo``: the main job on the built-in example, with no arguments.

Simulates the paper's experiment, renders its 22 frames, finds and identifies the LEDs in the
pixels, calibrates the tip with every method and prints each result beside the truth.
"""

from __future__ import annotations

import os
import time

import numpy as np

from ..calibrate import DEFAULT_METHOD, METHODS, calibrate
from ..calibrate.layout import calibrate_target
from ..calibrate.result import Z95
from ..errors import DegenerateError, InputError
from ..fileio import write_json
from ..workflows.simulation import (
    SESSION_FILES,
    build_session,
    demo_render_options,
    detect_rendered,
    rendered_target,
    write_session,
)
from . import COMMANDS
from ._common import (
    add_force_argument,
    check_output_folder,
    fmt_vec,
    folder_name,
    seed_type,
    staged_folder,
)
from .progress import Progress


def add_parser(sub) -> None:
    p = sub.add_parser(
        "demo",
        help=COMMANDS["demo"],
        description="Simulate the paper's Section 4 experiment (1900 mm, 11 + 11 images), render "
        "the frames, detect and identify the LEDs, calibrate the tip with every method and "
        "print each beside the truth.",
    )
    p.add_argument("--seed", type=seed_type, default=0, help="random seed (default 0)")
    p.add_argument(
        "--points",
        action="store_true",
        help="skip the images: calibrate the simulated image points (0.05 px noise)",
    )
    p.add_argument("--out", metavar="DIR", help="also write the session and results here")
    add_force_argument(p)
    p.add_argument(
        "--ideal",
        action="store_true",
        help="a perfect pen: the LED layout and camera exactly as their files say, LED images "
        "with photon noise only (default: a real pen's errors, see simulate --realistic)",
    )
    p.set_defaults(func=run)


def _from_pixels(session, target, options, seed: int):
    """Render the session, detect every frame; frames, rejections, centring error (px), shape.

    ``target`` is the session's target carrying the rendered LEDs' diameter and apparent depth:
    detection takes them from there to correct the offsets of the LEDs' images from their
    centres' projections, as ``calibrate`` does from a target file.
    """
    bars = {"render": Progress("render"), "detect": Progress("detect")}
    try:
        rendered = detect_rendered(
            session, target, options, [seed, 1], lambda stage, k, n: bars[stage](k, n)
        )
    finally:
        for bar in bars.values():
            bar.close()
    return rendered.frames, rendered.rejected, rendered.rms_px, rendered.shape


DEMO_OUTPUTS = SESSION_FILES


def _check_out(args) -> None:
    if not args.out:
        return
    check_output_folder(args.out, [])
    results = [f"result-{m}.json" for m in (*METHODS, "ml-refine-target")]
    existing = [f for f in (*DEMO_OUTPUTS, *results) if os.path.lexists(os.path.join(args.out, f))]
    if existing and not args.force:
        raise InputError(
            f"already holds {', '.join(existing)}; use --force to replace them", args.out
        )


def run(args) -> int:
    from ..simulate.imperfect import REALISTIC

    t0 = time.perf_counter()
    _check_out(args)
    session = build_session(
        "paper-experiment", args.seed, imperfections=None if args.ideal else REALISTIC
    )
    spec, truth = session.spec, session.truth
    options = None if args.points else demo_render_options(args.ideal)
    # the rendered LEDs' size and depth go into the target, as `simulate --images` writes it
    target = spec.target if options is None else rendered_target(spec.target, options)
    # the paper's nominal 1900 mm; the pivot of its calibrated result lies 1932 mm deep and
    # 1952 mm from the camera (it sits 280 mm off the axis)
    distance = f"{truth.pivot[2]:.0f} mm deep (the paper's 1900 mm setup)"
    if args.points:
        frames, rejected = session.frames, {}
        print(
            f"simulated the paper's experiment: {len(frames)} frames, pivot {distance}, "
            f"{spec.pixel_noise} px image-point noise (seed {args.seed})"
        )
    else:
        frames, rejected, rms, shape = _from_pixels(session, target, options, args.seed)
        print(
            f"rendered the paper's experiment: {len(session.frames)} frames of {shape[1]} x "
            f"{shape[0]} px, pivot {distance}, with a reflection and hot pixels (seed "
            f"{args.seed})"
        )
        if not args.ideal:
            print(
                "           a real pen: LEDs 0.02 mm off the target file, intrinsics off by "
                "a calibration's error (both declared in the files), LED centres that move "
                "with the view (their apparent depth declared in the target file), 1 % pixel "
                "non-uniformity (--ideal: a perfect pen)"
            )
        print(
            f"detected   {len(frames)} of {len(session.frames)} frames identified; LED centres "
            f"{rms:.4f} px RMS from the renderer's truth"
        )
        for name, why in rejected.items():
            print(f"           rejected {name}: {why}")
    print(f"true tip             {fmt_vec(truth.tip)} mm")
    print(f"{'':<21}error / std per axis (std: the total of the uncertainty budget where the")
    print(f"{'':<21}method has one; OUT: the truth lies outside the 95 % interval)")
    if not args.ideal:
        print(f"{'':<21}two-step, ref8 and pivot take the LED layout from the target file: one")
        print(f"{'':<21}error of it (declared, in their std) moves all three at once, so they")
        print(f"{'':<21}tend to be in or OUT together; ml fits the layout with the images")
    results = {}
    order = [DEFAULT_METHOD] + [m for m in METHODS if m != DEFAULT_METHOD]
    runs = [(m, m + (" (default)" if m == DEFAULT_METHOD else "")) for m in order]
    runs.insert(1, ("refine", "ml --refine-target"))
    reference = None  # the default ml result: the bound of every method is evaluated there
    for m, label in runs:
        try:
            if m == "refine":
                r = calibrate_target(spec.camera, target, [frames]).results[0]
            else:
                r = calibrate(m, spec.camera, target, frames, reference=reference)
                reference = r if m == "ml" else reference
        except DegenerateError as exc:
            print(f"{label:<20} failed: {exc.message}")
            continue
        std = np.asarray(getattr(r.details, "tip_std_total", r.tip_std), dtype=float)
        z = (r.tip - truth.tip) / std
        inside = " ".join(
            f"{a}:n/a" if not np.isfinite(v) else a if abs(v) <= Z95 else f"{a}:OUT"
            for a, v in zip("xyz", z)
        )
        print(
            f"{label:<20} {fmt_vec(r.tip)} mm, error {fmt_vec(r.tip - truth.tip)}, "
            f"std {fmt_vec(std)}, error/std {fmt_vec(z, 1)} ({inside})"
        )
        for w in r.warnings:
            print(f"{'':<21}warning: {w}")
        results["ml-refine-target" if m == "refine" else m] = r
    if args.out:  # all at once at the end, through a hidden folder: never a half demo folder
        with staged_folder(args.out) as tmp:
            write_session(session, tmp, target.led_diameter_mm, target.led_depth_mm)
            for name, r in results.items():
                write_json(os.path.join(tmp, f"result-{name}.json"), r.to_json())
        print(f"wrote {folder_name(args.out)}")
    print(f"({time.perf_counter() - t0:.1f} s)")
    return 0
