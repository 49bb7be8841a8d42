"""Does ml's 95 % interval hold 95 %? Coverage per axis on setups beyond the benchmarks' three.

Each setup's sessions are simulated with their own seeds (``numpy.random.SeedSequence(seed)``
spawned per session) and calibrated by default ``ml``; where a layout error is simulated, the
target file declares it (``led_std``) and the layout's shape is fitted under it. Printed per
setup and axis of the target frame:

- the coverage of the linearised interval, tip -/+ 1.96 x the budget's total std without the
  nonlinearity item (what ml reported before ``tip_interval95``);
- the coverage of ``tip_interval95`` (the profile likelihood,
  :mod:`lightpen.calibrate.ml.intervals`);
- the share of misses below and above it, the RMS of error / total std before and after, and
  the mean error in units of the total std (a bias shows there).

A coverage over N sessions has a sampling error of sqrt(0.95 * 0.05 / N): 0.7 % at N = 1000,
so 93-97 % holds a true 95 % with a margin of 3 sampling errors; an RMS ratio has 1 / sqrt(2 N)
(2.2 % at 1000).

Usage::

    .venv/bin/python benchmarks/interval_coverage.py [--sessions 1000] [--seed 0] [--setup NAME]...
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import numpy as np

from lightpen.calibrate import calibrate_ml
from lightpen.calibrate.ml.intervals import NONLINEARITY, NOT_OPTIMAL
from lightpen.errors import LightpenError
from lightpen.planning import BIAS_LIMIT, plan_poses
from lightpen.simulate import preset, simulate_session
from lightpen.simulate.imperfect import Imperfections, imperfect_files, perturbed_layout
from tip_calibration import _wide_cross

Z95 = 1.959963984540054


# a camera calibration's error (the real pen of ``method_honesty.py``): 0.03 % in fx and fy,
# 1 px in the principal point, declared as the camera file's ``intrinsics_std``
CAMERA_ERROR = Imperfections(focal_error=3e-4, centre_error_px=1.0)


def _scene(base, noise, drop, led_error, distance=1.0, camera=False):
    """A setup's scene maker: ``base`` (rng -> SceneSpec) at this noise, share of LEDs missing,
    layout error (declared), distance (the pivot scaled from the camera) and, with ``camera``,
    the camera a calibration's error off its file (declared)."""

    def make(rng):
        spec = base(rng)
        changes = {"pixel_noise": noise, "drop_prob": drop}
        if distance != 1.0:
            changes["pivot"] = np.asarray(spec.pivot) * distance
        if led_error:
            changes["true_leds"] = perturbed_layout(spec.target.leds, led_error, rng=rng)
            changes["target"] = dataclasses.replace(spec.target, led_std=led_error)
        if camera:
            _, changes["camera"], _, changes["true_camera"] = imperfect_files(
                spec.target, spec.camera, CAMERA_ERROR, rng
            )
        return dataclasses.replace(spec, **changes)

    return make


def _experiment(rng):
    return preset("paper-experiment", rng)


def _mixed(rng):
    """The paper's bar at 1250-2600 mm, 0.05-0.3 px, 0-15 % missing, layout 0.02 mm off (declared),
    each drawn per session."""
    make = _scene(
        _experiment, rng.uniform(0.05, 0.3), rng.uniform(0.0, 0.15), 0.02, rng.uniform(0.65, 1.35)
    )
    return make(rng)


SETUPS = {
    "far": (
        "paper's bar at 1900 mm, 0.15 px, 8 % of LEDs missing, layout 0.02 mm off (declared)",
        _scene(_experiment, 0.15, 0.08, 0.02),
    ),
    "experiment": (
        "paper's experiment, 1900 mm, 0.05 px, layout 0.02 mm off (declared)",
        _scene(_experiment, 0.05, 0.0, 0.02),
    ),
    "far-real": (
        "paper's bar at 1900 mm, 0.15 px, 8 % of LEDs missing, layout 0.02 mm off and the camera "
        "0.03 % (fx, fy) and 1 px (cx, cy) off, both declared",
        _scene(_experiment, 0.15, 0.08, 0.02, camera=True),
    ),
    "near-real": (
        "paper's bar at 1250 mm, 0.15 px, 8 % of LEDs missing, layout 0.02 mm off and the camera "
        "0.03 % (fx, fy) and 1 px (cx, cy) off, both declared",
        _scene(_experiment, 0.15, 0.08, 0.02, distance=0.65, camera=True),
    ),
    "far-noisy": (
        "paper's bar at 1900 mm, 0.3 px, 8 % missing, exact layout",
        _scene(_experiment, 0.3, 0.08, 0.0),
    ),
    "farther": (
        "paper's bar at 2500 mm, 0.1 px, 15 % missing, layout 0.02 mm off (declared)",
        _scene(_experiment, 0.1, 0.15, 0.02, distance=1.3),
    ),
    "near": (
        "paper's bar at 1250 mm, 0.1 px, 8 % missing, layout 0.02 mm off (declared)",
        _scene(_experiment, 0.1, 0.08, 0.02, distance=0.65),
    ),
    "cross": (
        "cross target at 800 mm, 0.15 px, 5 % missing, layout 0.02 mm off (declared)",
        _scene(_wide_cross, 0.15, 0.05, 0.02),
    ),
    "near-noisy": (
        "paper's bar at 1250 mm, 0.2 px, 10 % missing, layout 0.02 mm off (declared)",
        _scene(_experiment, 0.2, 0.10, 0.02, distance=0.65),
    ),
    "mixed": (
        "paper's bar at 1250-2600 mm, 0.05-0.3 px, 0-15 % missing, layout 0.02 mm off (declared), "
        "drawn per session",
        _mixed,
    ),
}


def predicted_bias(spec) -> np.ndarray:
    """The bias over the bound that ``lightpen plan`` predicts for the session, per axis (it
    warns above ``BIAS_LIMIT``): from the planned poses, pivot and centring noise, and the pen's
    tip (known from an earlier calibration to a fraction of a mm; the truth here)."""
    plan = plan_poses(
        spec.camera, spec.target, spec.poses, pivot=spec.pivot, sigma_px=spec.pixel_noise,
        tip=spec.true_tip, base_rotation=spec.base_rotation,
    )  # fmt: skip
    return np.asarray(plan.tip_bias) / np.asarray(plan.crlb_tip_std)


def advice_flags(spec) -> bool:
    """Whether the plan's advice flags the session (:func:`predicted_bias` over the limit)."""
    return bool(np.any(np.abs(predicted_bias(spec)) > BIAS_LIMIT))


def advice_only(name: str, n: int, seed: int) -> None:
    """The plan's prediction for each session of a setup, without simulating or calibrating it
    (the same sessions as the full run's: the scene is drawn first from each session's rng)."""
    title, make = SETUPS[name]
    t0 = time.perf_counter()
    ratio = np.array([
        predicted_bias(make(np.random.default_rng(c)))
        for c in np.random.SeedSequence(seed).spawn(n)
    ])  # fmt: skip
    flag = np.any(np.abs(ratio) > BIAS_LIMIT, axis=1)
    print(f"\n{name}: {title}\n  {n} sessions (seed {seed}); {time.perf_counter() - t0:.0f} s")
    print(f"  plan's predicted bias / bound, mean (x, y, z): {_fmt(ratio.mean(axis=0), 2)}")
    print(f"  plan's advice (bias over {BIAS_LIMIT:g} std) flags {int(flag.sum())} of {n} "
          f"({100 * np.mean(flag):.1f} %)")  # fmt: skip


def run_setup(make, n: int, seed: int):
    """Per session: error, the linearised total std, the interval's ends (relative to the
    truth), the total std with the nonlinearity and whether the plan's advice flags it; and the
    sessions refused."""
    rows, refused = [], 0
    for child in np.random.SeedSequence(seed).spawn(n):
        rng = np.random.default_rng(child)
        spec = make(rng)
        flagged = advice_flags(spec)
        s = simulate_session(spec, rng)
        try:
            r = calibrate_ml(spec.camera, spec.target, s.frames)
        except LightpenError:
            refused += 1
            continue
        d = r.details
        total = np.asarray(d.tip_std_total)
        extra = sum(
            (np.asarray(b["tip_std"]) ** 2 for b in d.budget if b["source"] == NONLINEARITY),
            np.zeros(3),
        )
        linear = np.sqrt(total**2 - extra)
        ends = np.asarray(d.tip_interval95) - s.truth.tip[:, None]
        several = NOT_OPTIMAL in r.warnings
        rows.append(
            np.concatenate([r.tip - s.truth.tip, linear, ends.ravel(), total, [flagged, several]])
        )
    return np.array(rows).reshape(-1, 17), refused


def _fmt(v, d=1):
    return ", ".join(f"{x:.{d}f}" for x in v)


def report(name: str, n: int, seed: int) -> None:
    title, make = SETUPS[name]
    t0 = time.perf_counter()
    a, refused = run_setup(make, n, seed)
    e, lin, ends, tot = a[:, :3], a[:, 3:6], a[:, 6:12].reshape(-1, 3, 2), a[:, 12:15]
    ok = np.all(np.isfinite(lin), axis=1)
    e, lin, ends, tot, flag = e[ok], lin[ok], ends[ok], tot[ok], a[ok, 15] > 0
    several = a[ok, 16] > 0
    m = len(e)
    old = 100 * np.mean(np.abs(e) <= Z95 * lin, axis=0)
    new = 100 * np.mean((ends[..., 0] <= 0) & (ends[..., 1] >= 0), axis=0)
    below = 100 * np.mean(ends[..., 1] < 0, axis=0)  # the truth above the interval
    above = 100 * np.mean(ends[..., 0] > 0, axis=0)  # the truth below it
    print(f"\n{name}: {title}")
    took = time.perf_counter() - t0
    print(f"  {m} sessions (seed {seed}), {refused} refused, "
          f"{int(np.sum(~ok))} with an axis not observable; {took:.0f} s")  # fmt: skip
    print(f"  95 % coverage, linearised (x, y, z):  {_fmt(old)} %")
    print(f"  95 % coverage, tip_interval95:        {_fmt(new)} %")
    print(f"  truth above / below tip_interval95:   {_fmt(below)} / {_fmt(above)} %")
    print(f"  RMS error / total std, before, after: {_fmt(np.sqrt(np.mean((e / lin) ** 2, 0)), 2)}"
          f" / {_fmt(np.sqrt(np.mean((e / tot) ** 2, 0)), 2)}")  # fmt: skip
    print(f"  mean error / total std (+-{1 / np.sqrt(max(m, 1)):.2f}):  "
          f"{_fmt(np.mean(e / lin, 0), 2)}")  # fmt: skip
    inside = (ends[..., 0] <= 0) & (ends[..., 1] >= 0)
    print(f"  warned of several optima (the linearised interval): {int(several.sum())} of {m}, "
          f"{int(np.sum(several & ~np.all(inside, axis=1)))} of them missing an axis")  # fmt: skip
    print(f"  plan's advice (bias over {BIAS_LIMIT:g} std) flags {int(flag.sum())} of {m} "
          f"({100 * np.mean(flag):.1f} %)")  # fmt: skip
    for label, sel in (("passed", ~flag), ("flagged", flag)):
        if sel.any():
            print(f"  tip_interval95 coverage, {label} ({int(sel.sum())}):{'':<{9 - len(label)}}"
                  f"{_fmt(100 * np.mean(inside[sel], axis=0))} %")  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sessions", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--setup", choices=tuple(SETUPS), action="append",
                    help="only this setup (repeatable; default: all)")  # fmt: skip
    ap.add_argument("--advice-only", action="store_true",
                    help="only the plan's prediction and flags, no session calibrated")  # fmt: skip
    args = ap.parse_args(argv)
    if args.advice_only:
        for name in args.setup or tuple(SETUPS):
            advice_only(name, args.sessions, args.seed)
        return 0
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})  # one core
    print(f"{args.sessions} sessions per setup, default ml; one core")
    for name in args.setup or tuple(SETUPS):
        report(name, args.sessions, args.seed)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
