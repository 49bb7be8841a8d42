"""A real pen: the LED layout off its file, and what each method's numbers are then worth.

Each session of the three setups of ``tip_calibration.py`` is simulated with a real LED layout
``--led-error`` mm (std per coordinate, 0.02 by default) away from the target file, the
difference carrying no shift, rotation or scale of the layout. The same frames then go through

- ``two-step`` and ``ml`` with the nominal layout, as if the file were exact;
- ``ml`` with the layout's std declared in the target file (``led_std``): the layout's shape
  fitted with the images under that std, the interval from its budget's ``tip_std_total``;
- ``ml --refine-target``: the layout calibrated from the same frames.

Printed per setup and axis of the target frame: the RMS tip error of each divided by the RMS
Cramer-Rao bound of the self-calibrating problem at the truth (layout unknown, known noise), the
pooled ratio over the three axes, the coverage of each reported 95 % interval, the refined LEDs'
RMS error divided by their bound, and the bound with the layout known for comparison. Then the
same on an exact layout (``--led-error 0``): what refining costs when there is nothing to fix.
Last, the time of ``--refine-target`` for 20 to 1000 frames on one core.

An RMS over N sessions has a relative sampling error of about 1 / sqrt(2 N) (5 % at N = 200);
a coverage, sqrt(0.95 * 0.05 / N) (1.5 % at N = 200).

Usage::

    .venv/bin/python benchmarks/layout_selfcal.py [--sessions 200] [--seed 0] [--led-error 0.02]
        [--no-timing | --timing-only] [--no-exact] [--setup NAME]...
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import numpy as np

from lightpen.calibrate import calibrate_ml, calibrate_two_step
from lightpen.calibrate.layout import calibrate_target, layout_crlb
from lightpen.calibrate.result import Z95
from lightpen.errors import LightpenError
from lightpen.model.bounds import crlb
from lightpen.simulate import PoseSpec, preset, simulate_session
from lightpen.simulate.imperfect import perturbed_layout
from tip_calibration import SETUPS

COLUMNS = ("two-step", "ml", "ml+led_std", "ml refine")


def run_setup(make, n: int, seed: int, led_error: float):
    err = {c: [] for c in COLUMNS}
    std = {c: [] for c in COLUMNS}
    bound, bound_known, led_err, led_bound, refused = [], [], [], [], 0
    for child in np.random.SeedSequence(seed).spawn(n):
        rng = np.random.default_rng(child)
        spec = make(rng)
        real = perturbed_layout(spec.target.leds, led_error, rng=rng) if led_error else None
        spec = dataclasses.replace(spec, true_leds=real)
        s = simulate_session(spec, rng)
        cam, tgt, fr, truth = spec.camera, spec.target, s.frames, s.truth
        declared = dataclasses.replace(tgt, led_std=led_error) if led_error else tgt
        try:
            two = calibrate_two_step(cam, tgt, fr)
            ml = calibrate_ml(cam, tgt, fr)
            mld = calibrate_ml(cam, declared, fr)
            ref = calibrate_target(cam, tgt, [fr])
        except LightpenError:
            refused += 1
            continue
        r = ref.results[0]
        for c, res, sd in (
            ("two-step", two, two.tip_std),
            ("ml", ml, ml.tip_std),
            ("ml+led_std", mld, mld.details["tip_std_total"]),
            ("ml refine", r, r.details["tip_std_total"]),
        ):
            err[c].append(res.tip - truth.tip)
            std[c].append(sd)
        seen = np.all(np.isfinite(truth.points), axis=-1)
        R = truth.rotations
        leds = spec.real_leds
        cov, lstd = layout_crlb(
            cam, leds, tgt.leds, truth.tip, truth.pivot, R, spec.pixel_noise, seen
        )
        bound.append(np.sqrt(np.diag(cov)))
        known = dataclasses.replace(tgt, leds=leds)
        bk = crlb(cam, known, truth.tip, truth.pivot, R, spec.pixel_noise, seen=seen)
        bound_known.append(np.sqrt(np.diag(bk)))
        led_err.append(ref.target.leds - leds)
        led_bound.append(lstd)
    return err, std, np.array(bound), np.array(bound_known), led_err, led_bound, refused


def _rms(a, axis=0):
    return np.sqrt(np.mean(np.square(a), axis=axis))


def report(name, n, seed, led_error):
    err, std, bound, bound_known, led_err, led_bound, refused = run_setup(
        SETUPS[name], n, seed, led_error
    )
    m = len(bound)
    b = _rms(bound)
    print(f"\n{name}: {m} sessions, LED layout {led_error:g} mm off its file")
    if refused:
        print(f"  {refused} sessions refused by a method (not counted)")
    print(f"  bound, layout unknown (x, y, z) mm: {_fmt(b, 4)}; layout known: "
          f"{_fmt(_rms(bound_known), 4)} ({_fmt(b / _rms(bound_known), 2)}x)")  # fmt: skip
    print(f"  {'':<12} {'RMS error / bound (x, y, z)':<28} {'pooled':>7}  "
          f"{'95 % coverage of its std (x, y, z)':<36} RMS error / its std")  # fmt: skip
    for c in COLUMNS:
        e, s = np.array(err[c]), np.array(std[c])
        ratio = _rms(e) / b
        pooled = np.sqrt(np.sum(np.mean(e**2, axis=0)) / np.sum(b**2))
        with np.errstate(invalid="ignore", divide="ignore"):
            cover = np.mean(np.abs(e) <= Z95 * s, axis=0) * 100
            z = _rms(e / s)
        print(f"  {c:<12} {_fmt(ratio, 2):<28} {pooled:>7.2f}  {_fmt(cover, 1) + ' %':<36} "
              f"{_fmt(z, 2)}")  # fmt: skip
    le, lb = np.array(led_err), np.array(led_bound)
    in_plane = _rms(le[..., :2].ravel()) / _rms(lb[..., :2].ravel())
    height = _rms(le[..., 2].ravel()) / _rms(lb[..., 2].ravel())
    print(f"  refined LEDs: RMS error / bound {in_plane:.2f} in-plane, {height:.2f} in height "
          f"(bound {1000 * _rms(lb[..., :2].ravel()):.1f} um in-plane, "
          f"{1000 * _rms(lb[..., 2].ravel()):.1f} um in height)")  # fmt: skip


def _fmt(v, d):
    return "(" + ", ".join(f"{x:.{d}f}" for x in v) + ")"


def timing(frames_list=(20, 100, 1000), repeat: int = 3):
    print("\ntime of ml --refine-target on one core (paper-experiment geometry, best of "
          f"{repeat}), beside ml with the nominal layout on the same frames:")  # fmt: skip
    base = preset("paper-experiment", 0)
    for k in frames_list:
        half = k // 2
        g1 = [PoseSpec(1, float(g), 0.0) for g in np.linspace(-28, 28, half)]
        g2 = [PoseSpec(2, 0.0, float(b)) for b in np.linspace(0, 30, k - half)]
        real = perturbed_layout(base.target.leds, 0.02, rng=1)
        spec = dataclasses.replace(base, poses=tuple(g1 + g2), true_leds=real)
        fr = simulate_session(spec, 1).frames
        declared = dataclasses.replace(spec.target, led_std=0.02)
        t_ref, t_ml, t_mld = [], [], []
        for _ in range(repeat):
            t0 = time.perf_counter()
            calibrate_target(spec.camera, spec.target, [fr])
            t1 = time.perf_counter()
            calibrate_ml(spec.camera, spec.target, fr)
            t2 = time.perf_counter()
            calibrate_ml(spec.camera, declared, fr)
            t3 = time.perf_counter()
            t_ref.append(t1 - t0)
            t_ml.append(t2 - t1)
            t_mld.append(t3 - t2)
        a, c, d = min(t_ref), min(t_ml), min(t_mld)
        print(f"  {k:>5} frames: {a:.3f} s ({1000 * a / k:.2f} ms a frame), ml alone {c:.3f} s, "
              f"ratio {a / c:.2f}; ml with led_std declared {d:.3f} s ({d / c:.2f}x)")  # fmt: skip


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sessions", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--led-error", type=float, default=0.02)
    ap.add_argument("--no-timing", action="store_true")
    ap.add_argument("--no-exact", action="store_true", help="skip the exact-layout runs")
    short = {name.split()[0]: name for name in SETUPS}  # paper-simulation, paper-experiment, cross
    ap.add_argument("--setup", choices=tuple(short), action="append",
                    help="only this setup (repeatable; default: all)")  # fmt: skip
    ap.add_argument("--timing-only", action="store_true", help="only the time of --refine-target")
    args = ap.parse_args()
    setups = [short[k] for k in args.setup] if args.setup else tuple(SETUPS)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})  # one core, as the issue asks
    if args.timing_only:
        timing()
        return
    for name in setups:
        report(name, args.sessions, args.seed, args.led_error)
    if args.led_error and not args.no_exact:
        print("\nthe same sessions with an exact layout (what refining costs when nothing is off):")
        for name in setups:
            report(name, args.sessions, args.seed, 0.0)
    if not args.no_timing:
        timing()


if __name__ == "__main__":
    main()
