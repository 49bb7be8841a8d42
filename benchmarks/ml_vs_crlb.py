"""Joint ML tip calibration against the Cramer-Rao bound: error, coverage and run time.

Prints, measured side by side in one run:

* per axis, the RMS tip error of ``calibrate_ml`` over N sessions, the RMS of the CRLB std at the
  truth (known noise), and their ratio;
* the coverage of the reported 95 % interval (per axis and jointly) and the RMS of the normalized
  errors (error / reported std, 1 if the std is honest);
* the time of one calibration of K frames for several K (time per frame should stay constant).

Usage::

    .venv/bin/python benchmarks/ml_vs_crlb.py [--sessions 50] [--coverage 200] [--preset NAME]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from lightpen.calibrate.bounds import crlb
from lightpen.calibrate.ml import calibrate_ml
from lightpen.simulate import PoseSpec, preset, simulate_session


def error_vs_crlb(name: str, n: int, seed: int):
    errs, bounds, stds = [], [], []
    for i in range(n):
        spec = preset(name, rng=seed + i)
        s = simulate_session(spec, rng=10_000 + seed + i)
        r = calibrate_ml(spec.camera, spec.target, s.frames)
        b = crlb(
            spec.camera,
            spec.target,
            s.truth.tip,
            s.truth.pivot,
            s.truth.rotations,
            spec.pixel_noise,
            seen=np.all(np.isfinite(s.truth.points), axis=-1),
        )
        errs.append(r.tip - s.truth.tip)
        bounds.append(np.diag(b))
        stds.append(r.tip_std)
    errs, bounds, stds = np.array(errs), np.array(bounds), np.array(stds)
    rms = np.sqrt(np.mean(errs**2, axis=0))
    bound = np.sqrt(np.mean(bounds, axis=0))
    z = errs / stds
    inside = np.abs(z) <= 1.959963984540054
    return rms, bound, z, inside


def timing(n_frames: int, repeats: int = 3) -> float:
    spec = preset("paper-simulation", rng=0)
    rng = np.random.default_rng(n_frames)
    g = rng.uniform(-30, 30, n_frames)
    b = rng.uniform(0, 30, n_frames)
    poses = tuple(PoseSpec(None, float(gg), float(bb)) for gg, bb in zip(g, b))
    spec = dataclasses.replace(spec, poses=poses)
    s = simulate_session(spec, rng=1)
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        calibrate_ml(spec.camera, spec.target, s.frames)
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sessions", type=int, default=50)
    ap.add_argument("--coverage", type=int, default=200)
    ap.add_argument("--preset", default="paper-simulation")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    rms, bound, _, _ = error_vs_crlb(args.preset, args.sessions, args.seed)
    print(f"{args.preset}, {args.sessions} sessions: ML RMS error vs Cramer-Rao bound (mm)")
    print(f"{'axis':>6} {'ml rms':>10} {'crlb':>10} {'ratio':>7}")
    for a, e, c in zip("xyz", rms, bound):
        print(f"{a:>6} {e:10.5f} {c:10.5f} {e / c:7.3f}")

    _, _, z, inside = error_vs_crlb(args.preset, args.coverage, args.seed + 100_000)
    print(f"\n{args.coverage} sessions: coverage of the reported 95 % interval")
    for j, a in enumerate("xyz"):
        print(
            f"{a:>6} coverage {100 * inside[:, j].mean():5.1f} %   "
            f"RMS(error / std) {np.sqrt(np.mean(z[:, j] ** 2)):.3f}"
        )
    print(f"   all three axes inside at once: {100 * inside.all(axis=1).mean():.1f} %")

    print("\ntime of one calibration (best of 3)")
    for k in (20, 100, 300, 1000):
        t = timing(k)
        print(f"{k:6d} frames  {t:7.3f} s   {1e3 * t / k:6.2f} ms/frame")


if __name__ == "__main__":
    main()
