"""``lightpen simulate --fixture NAME``: fixture sessions (one pivot a point) with their truth."""

from __future__ import annotations

import os

import numpy as np
from scipy.spatial.transform import Rotation

from ..camera import save_camera
from ..errors import InputError
from ..fileio import atomic_write_text, write_json
from ..observations import save_observations
from ..simulate.fixture import (
    FIXTURE_PRESETS,
    fixture_preset,
    simulate_light_pen_fixture,
    simulate_tracker_fixture,
)
from ..target import save_target
from ._common import check_folder_entries, report_written

__all__ = ["add_fixture_arguments", "run_fixture_simulation"]


def add_fixture_arguments(p, what) -> None:
    """``--fixture`` in the command's choice of what to simulate, and its options."""
    what.add_argument(
        "--fixture",
        choices=sorted(FIXTURE_PRESETS),
        help="fixture sessions, one pivot a point, the stylus leaning a different way at each "
        "(on the scale bar along the bar, outward at both cones; see --pose-source, --slide): "
        "calibrate them with pivot/calibrate --fixture",
    )
    g = p.add_argument_group("fixture sessions (--fixture)")
    g.add_argument(
        "--pose-source",
        choices=("tracker", "light-pen"),
        default="tracker",
        help="tracker poses (one quaternion file a point) or light-pen observations (default "
        "tracker)",
    )
    g.add_argument(
        "--slide",
        type=float,
        default=0.0,
        metavar="MM_PER_RAD",
        help="the contact slides this far per radian of the stylus's turn (default 0: fixed)",
    )


def run_fixture_simulation(args) -> int:
    """Write fixture.yaml, truth.json and each point's session into ``args.out``."""
    if not (np.isfinite(args.slide) and abs(args.slide) <= 100.0):
        raise InputError(f"must be a number of mm/rad within +/-100, got {args.slide}", "--slide")
    fixture = fixture_preset(args.fixture)
    light = args.pose_source == "light-pen"
    ext = ".json" if light else ".txt"
    names = ["fixture.yaml", "truth.json", *(n + ext for n in fixture.names)]
    names += ["camera.yaml", "target.yaml"] if light else []
    check_folder_entries(args.out, names, [])
    existing = [f for f in names if os.path.exists(os.path.join(args.out, f))]
    if existing and not args.force:
        raise InputError(
            f"already holds {', '.join(existing)}; use --force to replace them", args.out
        )
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join  # noqa: E731 - short for the many joins below
    if light:
        camera, target, sessions, truth = simulate_light_pen_fixture(
            fixture, args.seed, slide_mm_per_rad=args.slide
        )
        save_camera(camera, path(args.out, "camera.yaml"))
        save_target(target, path(args.out, "target.yaml"))
        for name, frames in sessions.items():
            save_observations(frames, path(args.out, name + ext))
    else:
        poses, truth = simulate_tracker_fixture(fixture, args.seed, slide_mm_per_rad=args.slide)
        for name, (R, t) in poses.items():
            q = Rotation.from_matrix(R).as_quat()
            rows = "\n".join(" ".join(f"{x:.10g}" for x in row) for row in np.hstack([t, q]))
            atomic_write_text(path(args.out, name + ext), "# x y z qx qy qz qw\n" + rows + "\n")
    atomic_write_text(path(args.out, "fixture.yaml"), FIXTURE_PRESETS[args.fixture].lstrip())
    write_json(path(args.out, "truth.json"), truth.to_json())
    sessions_args = " ".join(f"{n}={path(args.out, n + ext)}" for n in fixture.names)
    if light:
        flags = " ".join(f"--observations {n}={path(args.out, n + ext)}" for n in fixture.names)
        cmd = (
            f"lightpen calibrate --camera {path(args.out, 'camera.yaml')} --target "
            f"{path(args.out, 'target.yaml')} --fixture {path(args.out, 'fixture.yaml')} {flags} "
            "--out tip.json"
        )
    else:
        cmd = f"lightpen pivot --fixture {path(args.out, 'fixture.yaml')} {sessions_args}"
    print(
        f"{len(fixture.names)} {args.pose_source} sessions on {fixture.name!r}, contact "
        f"{'sliding ' + format(args.slide, 'g') + ' mm/rad' if args.slide else 'fixed'}; "
        f"true tip {np.array2string(truth.tip, precision=3)} mm"
    )
    print(f"calibrate: {cmd}")
    report_written([path(args.out, n) for n in names])
    return 0
