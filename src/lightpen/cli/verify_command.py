"""``lightpen verify``: the acceptance tests of VDI/VDE 2634 Part 1 with ISO 14253-1 decisions."""

from __future__ import annotations

import argparse
import math

from ..errors import InputError
from ..fileio import to_jsonable, write_json
from . import COMMANDS
from ._common import add_force_argument, check_outputs, report_written

__all__ = ["add_parser", "run"]


def _mm(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of mm: {text!r}") from None
    if not (v >= 0 and (math.isfinite(v) or v == math.inf)):
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return v


def add_parser(sub) -> None:
    p = sub.add_parser(
        "verify",
        help=COMMANDS["verify"],
        description="Acceptance and re-verification of the pen by VDI/VDE 2634 Part 1: the length "
        "measurement error (a calibrated length in 7 positions x 3), the probing error (a "
        "calibrated sphere: form and size) and the single-point articulation test (a pivot "
        "session). Each error E gets its standard uncertainty u from the points' covariances "
        "and the artefact's u; with an MPE, ISO 14253-1 decides with U = 2u: conforms when "
        "|E| <= MPE - U, does not conform when |E| >= MPE + U, else undecided.",
    )
    tests = p.add_subparsers(dest="test", metavar="TEST", parser_class=type(p))
    tests.required = True
    out = argparse.ArgumentParser(add_help=False)
    out.add_argument("--out", metavar="V.json", help="write the result as JSON")
    out.add_argument("--report", metavar="V.html", help="write the HTML report")
    add_force_argument(out)
    length = tests.add_parser("length", parents=[out], help="length measurement error")
    length.add_argument("points", metavar="POINTS.csv", help="pairs of points 1-2, 3-4, ...")
    length.add_argument("--artefact", required=True, metavar="BAR.yaml",
                        help="kind: length, name, length (mm), u (mm)")  # fmt: skip
    length.add_argument("--mpe", nargs=2, type=float, metavar=("MM", "K"),
                        help="MPE = A + L / K: A in mm, then K (inf: a constant A)")  # fmt: skip
    sphere = tests.add_parser("sphere", parents=[out], help="probing error: form and size")
    sphere.add_argument("points", metavar="POINTS.csv", help="the points on the sphere")
    sphere.add_argument("--artefact", required=True, metavar="SPHERE.yaml",
                        help="kind: sphere, name, diameter (mm), u (mm)")  # fmt: skip
    sphere.add_argument("--mpe-form", type=_mm, metavar="MM", help="MPE of the form error")
    sphere.add_argument("--mpe-size", type=_mm, metavar="MM", help="MPE of the size error")
    sphere.add_argument("--ball-diameter", type=_mm, metavar="MM",
                        help="the probe ball (default: the points file's)")  # fmt: skip
    sphere.add_argument("--ball-diameter-std", type=_mm, default=0.0, metavar="MM")
    sphere.add_argument("--side", choices=("outside", "inside"),
                        help="default: from the points' stylus directions")  # fmt: skip
    spat = tests.add_parser("spat", parents=[out], help="single-point articulation test")
    spat.add_argument("session", metavar="SESSION.json",
                      help="observations of the probe held in a cone, the pen turned")  # fmt: skip
    spat.add_argument("--camera", required=True, metavar="FILE", help="camera YAML/JSON")
    spat.add_argument("--target", required=True, metavar="CALIBRATED.yaml",
                      help="the target with the calibrated tip")  # fmt: skip
    spat.add_argument("--mpe", type=_mm, metavar="MM", help="MPE of the largest deviation")
    p.set_defaults(func=run)


def _test(args):
    from ..points_io import read_points_csv
    from ..verify import load_artefact, verify_length, verify_sphere

    if args.test == "length":
        art = load_artefact(args.artefact, "length")
        return verify_length(read_points_csv(args.points), art, args.mpe), args.points
    if args.test == "sphere":
        art = load_artefact(args.artefact, "sphere")
        ball = None if args.ball_diameter is None else (args.ball_diameter, args.ball_diameter_std)
        if ball is not None and not ball[0] > 0:
            raise InputError("must be > 0 mm", "--ball-diameter")
        pts = read_points_csv(args.points)
        test = verify_sphere(pts, art, args.mpe_form, args.mpe_size, ball, args.side)
        return test, args.points
    from ..camera import load_camera
    from ..observations import load_observations
    from ..target import load_target
    from ..verify import verify_spat_session

    camera, target = load_camera(args.camera), load_target(args.target)
    frames = load_observations(args.session, target.n_leds)
    try:
        return verify_spat_session(frames, camera, target, args.mpe), args.session
    except InputError as exc:
        raise InputError(exc.message, args.session) from None


def run(args) -> int:
    inputs = [getattr(args, k, None) for k in ("points", "session", "artefact", "camera", "target")]
    check_outputs({"--out": args.out, "--report": args.report}, [i for i in inputs if i],
                  force=args.force)  # fmt: skip
    test, source = _test(args)
    doc = test.to_json()
    if args.out:
        write_json(args.out, to_jsonable({"format": "lightpen-verify", "version": 1,
                                          "source": source, **doc}))  # fmt: skip
    if args.report:
        from ..verify.report import write_verification_report

        write_verification_report(args.report, test, source)
    _print(doc)
    report_written([args.out, args.report])
    return 0


def _um(v) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{1e3 * v:.1f} um"


def _print(doc: dict) -> None:
    import sys

    if doc["test"] == "length":
        a = doc["artefact"]
        print(f"length test: {len(doc['errors'])} measurements of {a['name']} "
              f"(L = {a['length']:.4f} mm, u = {_um(a['u'])})")  # fmt: skip
        decisions = doc["decisions"] or [None] * len(doc["errors"])
        labels = doc["positions"] or [""] * len(doc["errors"])
        for k, (pair, e, u, dec) in enumerate(zip(doc["pairs"], doc["errors"], doc["u"],
                                                 decisions)):  # fmt: skip
            where = f" {labels[k]}" if labels[k] else ""
            print(f"  {k + 1:2d}{where} {pair[0]}-{pair[1]}: E {_um(e)}  U {_um(2 * u)}"
                  + (f"  {dec}" if dec else ""))  # fmt: skip
    elif doc["test"] == "sphere":
        print(f"probing test: D = {doc['diameter']:.4f} mm for {doc['artefact']['diameter']:.4f}")
        print(f"  form P_F {_um(doc['form_error'])}  U {_um(doc['form_U'])}"
              + (f"  {doc['decisions'][0]}" if doc["decisions"][0] else ""))  # fmt: skip
        print(f"  size P_S {_um(doc['size_error'])}  U {_um(doc['size_U'])}"
              + (f"  {doc['decisions'][1]}" if doc["decisions"][1] else ""))  # fmt: skip
    else:
        print(f"articulation test: {len(doc['frames'])} frames, largest deviation "
              f"{_um(doc['max_deviation'])}, range {_um(doc['range'])}, 2 RMS "
              f"{_um(doc['two_rms'])} ({_um(doc['two_rms_expected'])} from images)")  # fmt: skip
    print(f"max |E| {_um(doc['max_error'])}; decision: {doc['decision'] or 'none (no MPE given)'}")
    for w in doc["warnings"]:
        print(f"lightpen verify: warning: {w}", file=sys.stderr)
