"""``lightpen calibrate --fixture F.yaml --observations NAME=OBS ...``: the light pen's tip on a
fixture's points (one pivot session a point), checked against the pivot-only tip."""

from __future__ import annotations

import sys

from ..calibrate.fixture import calibrate_light_pen_on_fixture
from ..calibrate.ml import MLOptions
from ..camera import load_camera
from ..errors import InputError, LightpenError
from ..fileio import write_json
from ..fixtures import fixture_truth_tip, load_fixture
from ..sessions import load_frames
from ..target import load_target, save_target
from ..tracked.fixture import check_sessions
from ._common import check_outputs, fmt_vec, plural, report_written
from .fixture_pivot import parse_named, print_fixture_summary

__all__ = ["run_fixture"]


def _check(args) -> None:
    if not args.observations:
        raise InputError("give --observations NAME=OBS for each point of the fixture", "--fixture")
    for flag, bad in (
        ("--method", args.method != "ml"),
        ("--refine-target", args.refine_target),
        ("--scale-bar", args.scale_bar),
        ("--same-tip", args.same_tip),
        ("--overlay", args.overlay),
    ):
        if bad:
            raise InputError("is not available with --fixture (the joint ml fit per point)", flag)


def run_fixture(args) -> int:
    """The ``--fixture`` branch of ``lightpen calibrate``."""
    _check(args)
    fixture = load_fixture(args.fixture)
    named = parse_named(args.observations, fixture, "--observations")
    check_sessions(fixture, named)
    inputs = [args.camera, args.target, args.fixture, *named.values()]
    outputs = {"--out": args.out, "--write-target": args.write_target, "--report": args.report}
    check_outputs(outputs, inputs, force=args.force)
    camera = load_camera(args.camera)
    target = load_target(args.target)
    sessions, missed = {}, {}
    for name, path in named.items():
        sessions[name], missed[name] = load_frames(path, target, camera)
    options = MLOptions(pivot_play_mm=args.pivot_play)
    try:
        result, mls = calibrate_light_pen_on_fixture(
            camera, target, fixture, sessions, options, sources=named, camera_source=args.camera
        )
    except LightpenError as exc:
        raise exc if exc.source else type(exc)(exc.message, args.fixture) from None
    extra = {
        "fixture_file": args.fixture,
        "fixture_name": fixture.name,
        "sessions_from": {
            n: {"observations": named[n], "frames_used": len(mls[n].frames_used),
                "frames_rejected": {**missed[n], **mls[n].frames_rejected}}
            for n in named
        },
    }  # fmt: skip
    write_json(args.out, result.to_json(extra))
    written = [args.out]
    if args.write_target:
        note = (
            f"calibrated by lightpen on fixture {fixture.name!r} ({result.verdict.split(':')[0]}); "
            f"tip std total {fmt_vec(result.tip_std_total, 4)} mm"
        )
        save_target(target.with_tip(result.tip), args.write_target, comment=note)
        written.append(args.write_target)
    what = {n: plural(len(sessions[n]), "frame") for n in named}
    truth = fixture_truth_tip(args.fixture)
    if args.report:
        from ..report.fixture_page import write_fixture_report  # matplotlib only when asked

        write_fixture_report(
            args.report, result, fixture, source="light-pen frames", frame="target",
            what={n: f"{named[n]}: {what[n]}, rms {mls[n].rms_px:.3f} px" for n in named},
            truth_tip=truth[1] if truth else None, warnings=result.warnings,
        )  # fmt: skip
        written.append(args.report)
    print_fixture_summary(fixture, result, what, truth=truth)
    for w in result.warnings:
        print(f"lightpen calibrate: warning: {w}", file=sys.stderr)
    if not result.consistent:
        print(f"lightpen calibrate: warning: {result.verdict}", file=sys.stderr)
    report_written(written)
    return 0
