"""``lightpen pivot --fixture F.yaml NAME=POSES ...`` (or ``--segment RECORDING``): the tip of a
tracked stylus on a fixture's points, checked against the pivot-only tip of the same sessions."""

from __future__ import annotations

import sys

import numpy as np

from ..errors import InputError
from ..fileio import write_json
from ..fixtures import Fixture, fixture_truth_tip, load_fixture
from ..tracked.fixture import FixtureResult, check_sessions, session_from_poses
from ..tracked.poses import read_poses
from ..tracked.segment import still_segments
from ._common import check_outputs, fmt_vec, plural, report_written

__all__ = ["run_fixture", "parse_named", "print_fixture_summary"]


def parse_named(items: list[str], fixture: Fixture, flag: str) -> dict:
    """``NAME=PATH`` arguments by name, each name a point of the fixture, none twice."""
    out: dict = {}
    for item in items:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise InputError(
                f"expected NAME=FILE (a fixture point and its session), got {item!r}", flag
            )
        fixture.index(name)
        if name in out:
            raise InputError(f"point {name} is given twice", flag)
        out[name] = path
    return out


def _sessions(args, fixture: Fixture):
    """Point name -> (rotations, translations, label, source) of each session."""
    if args.segment:
        if args.poses:
            raise InputError(
                "with --segment the recording holds every point; give no NAME=POSES",
                args.poses[0],
            )
        poses = read_poses(args.segment, args.format, transform=args.transform)
        segments, _ = still_segments(
            poses.rotations, poses.translations, tolerance_mm=args.still_tolerance,
            source=args.segment,
        )  # fmt: skip
        if len(segments) != len(fixture.names):
            runs = ", ".join(
                f"{poses.labels[s.start]}-{poses.labels[s.stop - 1].split(' ')[-1]}"
                for s in segments
            )
            raise InputError(
                f"{len(segments)} still-tip segments ({runs}) for the {len(fixture.names)} "
                f"points of {fixture.name!r}; give each point's session as NAME=POSES "
                "(or change --still-tolerance)",
                args.segment,
            )
        return {
            name: (
                poses.rotations[s.indices],
                poses.translations[s.indices],
                f"{poses.labels[s.start]}-{poses.labels[s.stop - 1].split(' ')[-1]}",
                args.segment,
            )
            for name, s in zip(fixture.names, segments)
        }
    if not args.poses:
        raise InputError("give NAME=POSES for each point of the fixture, or --segment", "--fixture")
    named = parse_named(args.poses, fixture, "POSES")
    check_sessions(fixture, named)
    out = {}
    for name, path in named.items():
        poses = read_poses(path, args.format, transform=args.transform)
        out[name] = (poses.rotations, poses.translations, plural(len(poses), poses.unit), path)
    return out


def run_fixture(args) -> int:
    """The ``--fixture`` branch of ``lightpen pivot``."""
    from ..tracked.fixture import calibrate_on_fixture

    inputs = [args.fixture, args.segment, *[p.partition("=")[2] for p in args.poses]]
    outputs = {"--out": args.out, "--report": args.report}
    check_outputs(outputs, [p for p in inputs if p], force=args.force)
    fixture = load_fixture(args.fixture)
    raw = _sessions(args, fixture)
    sessions = {
        name: session_from_poses(
            name, R, t, rng=args.seed, trials=args.trials, robust=not args.no_robust,
            threshold=args.threshold, min_spread_deg=args.min_spread, source=src,
        )
        for name, (R, t, _, src) in raw.items()
    }  # fmt: skip
    result = calibrate_on_fixture(fixture, sessions)
    if args.out:
        extra = {
            "fixture_file": args.fixture,
            "fixture_name": fixture.name,
            "sessions_from": {n: {"source": v[3], "poses": v[2]} for n, v in raw.items()},
        }
        write_json(args.out, result.to_json(extra))
    truth = fixture_truth_tip(args.fixture)
    if args.report:
        from ..report.fixture_page import write_fixture_report  # matplotlib only when asked

        write_fixture_report(
            args.report, result, fixture, what={n: f"{v[3]}: {v[2]}" for n, v in raw.items()},
            truth_tip=truth[1] if truth else None, warnings=result.warnings,
        )  # fmt: skip
    print_fixture_summary(fixture, result, {n: v[2] for n, v in raw.items()}, truth=truth)
    for w in result.warnings:
        print(f"lightpen pivot: warning: {w}", file=sys.stderr)
    if not result.consistent:
        print(f"lightpen pivot: warning: {result.verdict}", file=sys.stderr)
    report_written([args.out, args.report])
    return 0


def print_fixture_summary(
    fixture: Fixture, result: FixtureResult, what: dict, unit="", truth=None
) -> None:
    """The printed summary of a fixture calibration (tracker or light pen); ``truth``: the
    ``(path, tip)`` of simulated sessions (:func:`lightpen.fixtures.fixture_truth_tip`)."""
    f = result.fixture
    print(f"fixture calibration on {fixture.name!r} ({plural(len(fixture.names), 'point')})")
    width = max(len(n) for n in fixture.names)
    for s in result.sessions:
        key = s.name
        res = f.residuals.get(key)
        shown = f"residual {res:.3f} mm" if res is not None else ""
        print(
            f"  {key:<{width}}  {what.get(key, '')}: {s.poses_used} used, pivot rms "
            f"{s.rms_mm:.3f} mm{unit}  {shown}"
        )
    if fixture.kind != "points":
        for key, e in f.residuals.items():
            print(f"  distance {key}: residual {e:+.3f} mm")
    std_note = "estimated" if f.fixture_std_estimated else "declared"
    print(
        f"fixture rms {f.rms_mm:.3f} mm (chi2 {f.chi2:.1f} on {f.dof} dof; fixture std "
        f"{1000 * f.fixture_std:.0f} um, {std_note})"
    )
    print(f"fixture tip:     {fmt_vec(f.tip)} mm  std {fmt_vec(np.sqrt(np.diag(f.tip_cov)))} mm")
    print(
        f"pivot-only tip:  {fmt_vec(result.pivot_tip)} mm  std "
        f"{fmt_vec(np.sqrt(np.diag(result.pivot_cov)))} mm  (assumes a contact that holds still)"
    )
    print(f"consistency:     {result.verdict}")
    print(
        f"tip:             {fmt_vec(result.tip)} mm  std total {fmt_vec(result.tip_std_total)} mm"
        f"  ({'fixture and pivot' if result.consistent else 'the fixture alone'}; pose noise and "
        "the fixture's std)"
    )
    if truth is not None:
        err = result.tip - truth[1]
        print(
            f"truth:           error {fmt_vec(err)} mm = tip - the tip of {truth[0]} "
            f"({fmt_vec(err / result.tip_std_total, 1)} std)"
        )
