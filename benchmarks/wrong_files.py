"""Never confidently wrong: every method on sessions whose files are wrong, and on clean ones.

Two tables, measured in one run:

1. **Wrong files** (issue 23's classes, tests/wrong_sessions.py): LED heights off (+-0.5..2 mm,
   alternating), one LED off (0.5..2 mm in the plane), the distortion's sign flipped (a
   wide-angle lens), the focal length off (2..5 %), the probe knocked between group 1 and group
   2 (0.5..2 mm), a measuring run given to calibrate, fx and fy off in opposite ways (the
   pixels' aspect, 0.05..0.2 % each); several setups and seeds each. Per class
   and method (ml, ml --refine-target, pivot, two-step, ref8): how many runs were refused naming
   the right cause, refused naming another, honest (the truth within 3 reported total std on
   every axis it reports; a knocked probe's truth is its tip before the knock or after it) and
   **wrong** (neither: a tip far off with a small std, the bug).
2. **Clean sessions** (the paper's simulation, its experiment, the cross on a wide-angle lens,
   and a realistic pen with ``led_std`` declared): the share refused per method (goal <= 1 %),
   the sessions that exit 0 with the truth more than 3 total std off on an axis (Gaussian
   chance: 0.27 % an axis), and the RMS of error / total std (1 if honest).

Usage::

    .venv/bin/python benchmarks/wrong_files.py [--runs 6] [--clean 80] [--seed 0]
        [--methods ml refine pivot two-step ref8] [--focal N]

``--runs 0`` or ``--clean 0`` leaves a table out. ``--focal N`` prints only a third table: ml
on focal lengths 0.5-2 % off (the cross and the experiment, N sessions of each), with the
camera file declaring no ``intrinsics_std`` and declaring the error as 1 std.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))  # the tests' session builders: tests/wrong_sessions.py

from tests import wrong_sessions as ws  # noqa: E402

from lightpen.calibrate import calibrate  # noqa: E402
from lightpen.calibrate.layout import calibrate_target  # noqa: E402
from lightpen.errors import LightpenError  # noqa: E402

METHODS = ("ml", "refine", "pivot", "two-step", "ref8")

# what a refusal must say for each cause
RIGHT = {
    "layout": r"LED layout|LEDs' z|planar",
    "led": r"LED \d",
    "distortion": r"distortion",
    "camera": r"camera",
    "moved": r"tip moved",
    "pivot": r"do not share one pivot point|tip moved",
}


def _classes(rng):
    """(class, builder) pairs of one run: random sizes and setups."""
    u = rng.uniform
    exp_or_sim = ("paper-experiment", "paper-simulation")
    return [
        ("layout heights", lambda r: ws.wrong_heights(r, exp_or_sim[r.integers(2)], u(0.5, 2))),
        (
            "one LED",
            lambda r: ws.wrong_led(r, ("paper-experiment", "cross")[r.integers(2)], u(0.5, 2)),
        ),  # fmt: skip
        (
            "distortion sign",
            lambda r: ws.wrong_distortion_sign(r, ("cross", "paper-experiment")[r.integers(2)]),
        ),  # fmt: skip
        (
            "focal length",
            lambda r: ws.wrong_focal(
                r, ("cross", "paper-experiment")[r.integers(2)], u(0.02, 0.05)
            ),
        ),  # fmt: skip
        (
            "knocked probe",
            lambda r: ws.knocked(r, ("paper-experiment", "cross")[r.integers(2)], u(0.5, 2)),
        ),  # fmt: skip
        ("measuring run", lambda r: ws.measuring_run(r, u(1500, 2200))),
        (
            "pixel aspect",
            lambda r: ws.wrong_aspect(
                r, ("cross", "paper-experiment")[r.integers(2)], u(0.0005, 0.002)
            ),
        ),  # fmt: skip
    ]


def run_method(method, camera, target, frames):
    """The result of ``method`` (``refine``: ml with the layout refined), or the refusal."""
    if method == "refine":
        return calibrate_target(camera, target, [frames]).results[0]
    return calibrate(method, camera, target, frames)


def total_std(r) -> np.ndarray:
    d = r.details
    return np.asarray(d["tip_std_total"] if "tip_std_total" in d else r.tip_std, dtype=float)


def outcome(method, w) -> str:
    """``right``, ``other`` (refused, another cause), ``honest`` or ``wrong``."""
    try:
        r = run_method(method, w.camera, w.target, w.frames)
    except LightpenError as exc:
        return "right" if re.search(RIGHT[w.cause], exc.message) else "other"
    std = total_std(r)
    ok = np.isfinite(std) & r.observable
    if not np.all(np.isfinite(w.tip)):  # no true tip (a measuring run): any tip is wrong
        return "wrong" if ok.any() else "honest"
    for tip in (w.tip, w.other_tip):  # (a knocked probe: its tip before or after)
        if tip is not None and np.all(np.abs(r.tip - tip)[ok] <= 3.0 * std[ok]):
            return "honest"
    return "wrong"


def wrong_table(runs: int, seed: int, methods=METHODS) -> dict:
    counts: dict = {}
    for child in np.random.SeedSequence([seed, 23]).spawn(runs):
        rng = np.random.default_rng(child)
        for name, build in _classes(rng):
            w = build(rng)
            for m in methods:
                c = counts.setdefault((name, m), {"right": 0, "other": 0, "honest": 0, "wrong": 0})
                c[outcome(m, w)] += 1
    return counts


def clean_table(n: int, seed: int, methods=METHODS) -> dict:
    out: dict = {}
    for setup in ws.CLEAN:
        for i, child in enumerate(np.random.SeedSequence([seed, 7, len(setup)]).spawn(n)):
            rng = np.random.default_rng(child)
            camera, target, frames, tip = ws.clean(rng, setup)
            for m in methods:
                rec = out.setdefault((setup, m), {"refused": 0, "z": [], "why": [], "far": []})
                try:
                    r = run_method(m, camera, target, frames)
                except LightpenError as exc:
                    rec["refused"] += 1
                    rec["why"].append(exc.message[:90])
                    continue
                std = total_std(r)
                ok = np.isfinite(std) & r.observable
                z = np.where(ok, (r.tip - tip) / np.where(ok, std, 1.0), np.nan)
                rec["z"].append(z)
                if np.nanmax(np.abs(z), initial=0.0) > 3.0:  # exit 0, the truth > 3 std off
                    rec["far"].append((i, z))
    return out


FOCAL_ERRORS = (0.005, 0.01, 0.015, 0.02)


def focal_table(n: int, seed: int) -> dict:
    """ml on focal lengths 0.5..2 % off, undeclared and with the error declared as 1 std of
    ``intrinsics_std``: per (setup, error, declared) the counts of :func:`outcome`."""
    out: dict = {}
    for setup in ("cross", "paper-experiment"):
        for rel in FOCAL_ERRORS:
            for child in np.random.SeedSequence([seed, 11, int(1e4 * rel)]).spawn(n):
                for declared in (None, rel):
                    w = ws.wrong_focal(np.random.default_rng(child), setup, rel, declared)
                    c = out.setdefault((setup, rel, declared is not None), {})
                    o = outcome("ml", w)
                    c[o] = c.get(o, 0) + 1
    return out


def print_focal(n: int, seed: int) -> None:
    print(f"\n## ml on a focal length 0.5-2 % off: {n} sessions of each (seed {seed})")
    print(f"{'setup':<18}{'off':>6}  {'intrinsics_std':<15}{'refused':>8}{'honest':>8}{'WRONG':>7}")
    for (setup, rel, declared), c in focal_table(n, seed).items():
        refused = c.get("right", 0) + c.get("other", 0)
        print(f"{setup:<18}{100 * rel:>5.1f}%  {'= the error' if declared else 'none':<15}"
              f"{refused:>8}{c.get('honest', 0):>8}{c.get('wrong', 0):>7}")  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=6, help="runs of each wrong-file class")
    ap.add_argument("--clean", type=int, default=80, help="clean sessions of each setup")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    ap.add_argument(
        "--focal", type=int, default=0, metavar="N",
        help="only the table of ml on focal lengths 0.5-2 %% off, N sessions of each",
    )  # fmt: skip
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    if a.focal:
        print_focal(a.focal, a.seed)
        print(f"\n({time.perf_counter() - t0:.0f} s)")
        return 0
    counts = wrong_table(a.runs, a.seed, a.methods)
    print(f"## wrong files: {a.runs} runs of each class (random size and setup, seed {a.seed})")
    print(f"{'class':<16}{'method':<10}{'refused, right':>15}{'refused, other':>15}"
          f"{'honest':>8}{'WRONG':>7}")  # fmt: skip
    bad = 0
    for (name, m), c in counts.items():
        bad += c["wrong"]
        print(f"{name:<16}{m:<10}{c['right']:>15}{c['other']:>15}{c['honest']:>8}{c['wrong']:>7}")
    total = sum(sum(c.values()) for c in counts.values())
    print(f"confidently wrong: {bad} of {total} runs")
    n_all = sum(a.clean for _ in ws.CLEAN)
    if n_all == 0:
        print(f"\n({time.perf_counter() - t0:.0f} s)")
        return 0
    clean = clean_table(a.clean, a.seed, a.methods)
    print(f"\n## clean sessions: {a.clean} of each setup ({n_all} sessions), every method")
    print(f"{'setup':<18}{'method':<10}{'refused':>9}{'> 3 std':>9}   "
          "RMS error / total std x, y, z")  # fmt: skip
    refused = {m: 0 for m in a.methods}
    far = {m: 0 for m in a.methods}
    for (setup, m), rec in clean.items():
        refused[m] += rec["refused"]
        far[m] += len(rec["far"])
        z = np.array(rec["z"]).reshape(-1, 3)
        rms = [np.sqrt(np.nanmean(z[:, k] ** 2)) if np.isfinite(z[:, k]).any() else np.nan
               for k in range(3)]  # fmt: skip
        print(f"{setup:<18}{m:<10}{rec['refused']:>9}{len(rec['far']):>9}   "
              + ", ".join(f"{x:.2f}" for x in rms))  # fmt: skip
        for why in rec["why"][:2]:
            print(f"{'':<28}refused: {why}")
        for i, z in rec["far"][:8]:
            print(f"{'':<28}session {i}: error / total std " + ", ".join(f"{x:+.1f}" for x in z))
    for m in a.methods:
        print(f"{m:<10} refused {refused[m]} of {n_all} clean sessions "
              f"({100 * refused[m] / n_all:.1f} %, goal <= 1 %); exit 0 with the truth > 3 total "
              f"std off on an axis: {far[m]} (Gaussian chance 0.8 % of sessions)")  # fmt: skip
    print(f"\n({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
