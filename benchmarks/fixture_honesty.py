"""Calibration on a fixture, honest or not: simulated tracker and light-pen sessions with truth.

For each pose source (``tracker``: marker2tracker poses with AR(1) noise of 0.1 mm per axis
and lag-1 correlation 0.9, 90 poses a point; ``light-pen``: the paper's camera and target,
0.05 px, 24 frames a point) and each contact (``fixed``; ``slide``: 1 mm per radian of the
stylus's turn, about the contact's mean), ``--runs`` simulated calibrations, cycling over the
fixtures ``plate`` (4 cones), ``phantom`` (8 landmarks) and ``scale-bar`` (6 positions of a
120 mm bar), with the stylus leaning 10-25 deg a different way at each point (drawn per run).
Every run is the library's fixture calibration (:func:`lightpen.tracked.fixture.
calibrate_on_fixture`, :func:`lightpen.calibrate.fixture.calibrate_light_pen_on_fixture`).

Printed per pose source, contact and fixture (and over all fixtures):

- ``runs``: every run, refused or not;
- ``cover x y z``: over the runs accepted, how often the truth lies within the result's 95 %
  interval per axis (tip +/- 1.96 tip_std_total);
- ``consist.``, ``incons.``, ``refused``: the shares of all the runs whose verdict is
  ``consistent``, ``inconsistent``, or that the library refused (an adequacy test: on these
  clean simulated sessions, a false alarm; their messages are in the log); they add up to
  100 % (wanted: ``incons.`` >= 95 % with the slide, ``consist.`` >= 98 % fixed);
- ``ratio x y z``: over the runs accepted, the median of the fixture tip's std over the
  pivot-only tip's std (side by side in each run: what the fixture costs in precision);
- ``along mm``: over the runs accepted, the RMS error of the result along the stylus, mm.

Then per pose source, the fixture's tip alone (the result where the verdict is
``inconsistent``), over the runs of both contacts: a slide about the mean leaves it as it was
(``tests/test_fixture_fit.py``), so both contacts' runs measure its coverage. ``cover``: truth
within its own 95 % interval; ``no Birge``: the same with neither the Birge ratio's widening
nor the part for a slide over the poses left out; ``no left-out``: without that part only (a
run whose verdict is ``inconsistent`` and whose sessions left poses out has it); ``z sd``: the
std over runs of its error over its std per axis (1 for an honest std).

A tracker session's robust pivot draws 100 RANSAC samples (the command line 500: no outliers
here).

Run: ``.venv/bin/python benchmarks/fixture_honesty.py [--runs 200] [--seed 0]
[--sources tracker light-pen]`` (one core; 200 runs of each take about 4 min for the tracker,
20 min for the light pen).
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np

from lightpen.calibrate.fixture import calibrate_light_pen_on_fixture
from lightpen.errors import LightpenError
from lightpen.simulate.fixture import (
    fixture_preset,
    simulate_light_pen_fixture,
    simulate_tracker_fixture,
)
from lightpen.tracked.fixture import UNBALANCED, calibrate_on_fixture, session_from_poses

FIXTURES = ("plate", "phantom", "scale-bar")
CONTACTS = {"fixed": 0.0, "slide": 1.0}
TRIALS = 100  # RANSAC samples a tracker session (no outliers simulated: they change nothing)


def one_run(source: str, fixture_name: str, slide: float, rng: np.random.Generator):
    """(z per axis, inconsistent, std ratio per axis, along-stylus error) of one calibration."""
    fixture = fixture_preset(fixture_name)
    lean = float(rng.uniform(10.0, 25.0))
    if source == "tracker":
        sessions, truth = simulate_tracker_fixture(
            fixture, rng, lean_deg=lean, slide_mm_per_rad=slide
        )
        points = {
            n: session_from_poses(n, R, t, rng=0, trials=TRIALS) for n, (R, t) in sessions.items()
        }
        result = calibrate_on_fixture(fixture, points)
    else:
        camera, target, frames, truth = simulate_light_pen_fixture(
            fixture, rng, lean_deg=lean, slide_mm_per_rad=slide
        )
        result, _ = calibrate_light_pen_on_fixture(camera, target, fixture, frames)
    z = (result.tip - truth.tip) / result.tip_std_total
    ratio = np.sqrt(np.diag(result.fixture.tip_cov) / np.diag(result.pivot_cov))
    along = float((result.tip - truth.tip) @ result.axis)
    return z, not result.consistent, ratio, along, _diagnostics(result, truth)


def _diagnostics(result, truth) -> dict:
    """Each estimate's own error and covariance (the log's ``diag``: the fixture's tip alone,
    its Birge ratio, chi2 and dof, and the pivot-only tip), to study their coverage apart."""
    f = result.fixture
    return {
        "fixture_err": (f.tip - truth.tip).tolist(),
        "fixture_cov": f.tip_cov.tolist(),
        "birge": f.birge,
        "chi2": f.chi2,
        "dof": f.dof,
        "pivot_err": (result.pivot_tip - truth.tip).tolist(),
        "pivot_cov": result.pivot_cov.tolist(),
        "axis": result.axis.tolist(),
        "left_out_cov": f.budget[UNBALANCED].tolist() if UNBALANCED in f.budget else None,
        "poses_left_out": sum((s.poses_given or s.poses_used) - s.poses_used
                              for s in result.sessions),
    }  # fmt: skip


HEAD = (
    f"{'source / contact / fixture':<32} {'runs':>5}  {'cover x':>6} {'y':>6} {'z':>6}  "
    f"{'consist.':>8} {'incons.':>7} {'refused':>7}   {'ratio x':>6} {'y':>6} {'z':>6}  "
    f"{'along mm':>8}"
)


def _line(label: str, rows) -> str:
    """Coverage, ratio and along-stylus error over the accepted runs; the verdicts' and the
    refusals' shares over all of them (a refused run is neither consistent nor inconsistent)."""
    refused = sum(isinstance(r, str) for r in rows)
    n = len(rows)
    rows = [r for r in rows if not isinstance(r, str)]
    if not rows:
        return f"{label:<32} {n:>5}  (every run refused)"
    z = np.array([r[0] for r in rows])
    cover = np.mean(np.abs(z) <= 1.96, axis=0)
    inc = sum(bool(r[1]) for r in rows)
    ratio = np.median(np.array([r[2] for r in rows]), axis=0)
    along = np.sqrt(np.mean(np.square([r[3] for r in rows])))
    return (
        f"{label:<32} {n:>5}  {cover[0]:6.1%} {cover[1]:6.1%} {cover[2]:6.1%}  "
        f"{(len(rows) - inc) / n:8.1%} {inc / n:7.1%} {refused / n:7.1%}   "
        f"{ratio[0]:6.2f} {ratio[1]:6.2f} {ratio[2]:6.2f}  {along:8.3f}"
    )


ALONE_HEAD = (
    f"{'fixture tip alone / fixture':<32} {'runs':>5}  {'cover x':>6} {'y':>6} {'z':>6}  "
    f"{'no Birge x':>11} {'y':>6} {'z':>6}  {'no left-out x':>14} {'y':>6} {'z':>6}  "
    f"{'z sd x':>6} {'y':>6} {'z':>6}"
)


def _alone_line(label: str, diags: list) -> str:
    """The fixture tip's own coverage (with and without the Birge widening, and without the
    part for a slide over the poses left out where the verdict gave it one) and its z sd."""
    err = np.array([d["fixture_err"] for d in diags])
    cov = np.array([d["fixture_cov"] for d in diags])
    std = np.sqrt(np.einsum("kii->ki", cov))
    z = err / std
    birge = np.array([d["birge"] for d in diags])
    left = np.array([d.get("left_out_cov") or np.zeros((3, 3)) for d in diags])
    raw = err / np.sqrt(np.einsum("kii->ki", cov - left) / birge[:, None])
    kept = err / np.sqrt(np.einsum("kii->ki", cov - left))
    cover, unwidened, no_left, sd = (
        np.mean(np.abs(z) <= 1.96, axis=0), np.mean(np.abs(raw) <= 1.96, axis=0),
        np.mean(np.abs(kept) <= 1.96, axis=0), np.std(z, axis=0),
    )  # fmt: skip
    return (
        f"{label:<32} {len(diags):>5}  {cover[0]:6.1%} {cover[1]:6.1%} {cover[2]:6.1%}  "
        f"{unwidened[0]:11.1%} {unwidened[1]:6.1%} {unwidened[2]:6.1%}  "
        f"{no_left[0]:14.1%} {no_left[1]:6.1%} {no_left[2]:6.1%}  "
        f"{sd[0]:6.2f} {sd[1]:6.2f} {sd[2]:6.2f}"
    )


def _alone_table(source: str, by_contact: dict) -> None:
    """:func:`_alone_line` per fixture and over all, the runs of every contact together."""
    diags = {
        f: [
            r[4] for rows in by_contact.values() for r in rows[f] if not isinstance(r, str) and r[4]
        ]
        for f in FIXTURES
    }
    if not any(diags.values()):
        return
    print(f"\n{source}, the fixture's tip alone ({' and '.join(by_contact)} contacts together)")
    print(ALONE_HEAD)
    for name in FIXTURES:
        if diags[name]:
            print(_alone_line(f"  {name}", diags[name]))
    print(_alone_line("  all", [d for f in FIXTURES for d in diags[f]]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200, help="runs per pose source and contact")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sources", nargs="+", default=["tracker", "light-pen"])
    ap.add_argument("--contacts", nargs="+", default=list(CONTACTS), choices=list(CONTACTS))
    ap.add_argument(
        "--log", help="append each run's figures to this file as a JSON line, as it ends"
    )
    ap.add_argument(
        "--from-log",
        nargs="+",
        metavar="LOG",
        help="print the tables of the runs these --log files hold (as many as were done), "
        "instead of running",
    )
    args = ap.parse_args()
    if args.from_log:
        return _tables_from_logs(args.from_log)
    print(f"# fixture_honesty --runs {args.runs} --seed {args.seed}, {time.strftime('%Y-%m-%d')}")
    print(f"# {platform.processor() or platform.machine()}, Python {platform.python_version()}")
    for source in args.sources:
        by_contact: dict = {}
        for contact in args.contacts:
            slide = CONTACTS[contact]
            rng = np.random.default_rng([args.seed, len(source), int(slide * 10)])
            rows: dict = {f: [] for f in FIXTURES}
            t0 = time.perf_counter()
            for k in range(args.runs):
                name = FIXTURES[k % len(FIXTURES)]
                try:
                    rows[name].append(one_run(source, name, slide, rng))
                except LightpenError as exc:  # a refusal: counted, its message logged
                    rows[name].append(str(exc))
                if args.log:
                    line = {"source": source, "contact": contact, "fixture": name, "run": k,
                            "s": time.perf_counter() - t0}  # fmt: skip
                    line.update(_log_entry(rows[name][-1]))
                    with open(args.log, "a", encoding="utf-8") as fh:
                        fh.write(json.dumps(line) + "\n")
            _table(f"{source}, {contact} contact ({time.perf_counter() - t0:.0f} s)", rows)
            by_contact[contact] = rows
        _alone_table(source, by_contact)


def _log_entry(row) -> dict:
    if isinstance(row, str):
        return {"refused": row}
    z, inc, ratio, along, diag = row
    return {"z": z.tolist(), "inconsistent": bool(inc), "ratio": ratio.tolist(),
            "along_mm": along, "diag": diag}  # fmt: skip


def _table(title: str, rows: dict) -> None:
    print(f"\n{title}")
    print(HEAD)
    for name in FIXTURES:
        if rows[name]:
            print(_line(f"  {name}", rows[name]))
    print(_line("  all", [r for f in FIXTURES for r in rows[f]]))


def _tables_from_logs(paths: list[str]) -> None:
    """The tables of the logged runs, per pose source and contact, with their wall time."""
    runs: dict = {}
    for path in paths:
        with open(path, encoding="utf-8") as fh:
            for line in fh:
                d = json.loads(line)
                runs.setdefault((d["source"], d["contact"]), []).append(d)
    by_source: dict = {}
    for (source, contact), done in runs.items():
        rows: dict = {f: [] for f in FIXTURES}
        for d in done:
            if "refused" in d:
                rows[d["fixture"]].append(d["refused"])
                continue
            rows[d["fixture"]].append(
                (np.array(d["z"]), d["inconsistent"], np.array(d["ratio"]), d["along_mm"],
                 d.get("diag"))
            )  # fmt: skip
        wall = max(d["s"] for d in done)
        _table(f"{source}, {contact} contact ({len(done)} runs logged, {wall:.0f} s)", rows)
        by_source.setdefault(source, {})[contact] = rows
    for source, by_contact in by_source.items():
        _alone_table(source, by_contact)


if __name__ == "__main__":
    main()
