"""Can the fit's second-order bias be taken off its own estimate? At the truth, against the mean
error; at each session's estimate (its fitted tip, pivot and rotations).

One geometry of ``interval_coverage.py``'s far-noisy setup (the paper's bar at 1900 mm, 0.3 px,
the poses as planned, every LED seen), sessions that differ only by their noise, each fitted by
``ml``'s joint fit (:func:`lightpen.calibrate.ml.estimator.fit_ml`, default options, not judged:
the fit is studied, not its adequacy). Printed per axis, in
units of the fit's linearised std at the truth:

- the mean error of the sessions (the bias, with its sampling error);
- :func:`lightpen.model.bias.second_order_bias` at the truth (what ``lightpen plan`` predicts);
- the same at each session's estimate, averaged, and at the true tip and pivot with each
  session's fitted rotations (which of the unknowns moves it);
- the correlation of the bias at the estimate with the session's error.

Usage::

    .venv/bin/python benchmarks/bias_at_estimate.py [--sessions 40] [--seed 0]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from interval_coverage import SETUPS
from lightpen.calibrate.ml.estimator import fit_ml
from lightpen.calibrate.ml.options import MLOptions
from lightpen.model.bias import second_order_bias
from lightpen.model.bounds import covariance_from_information, fisher_information
from lightpen.simulate import simulate_session


def _fmt(v) -> str:
    return ", ".join(f"{x:+.2f}" for x in v)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sessions", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    spec = SETUPS["far-noisy"][1](np.random.default_rng(args.seed))
    spec = dataclasses.replace(spec, angle_noise_deg=0.0, drop_prob=0.0)  # one geometry
    clean = simulate_session(dataclasses.replace(spec, pixel_noise=0.0), args.seed)
    t, sigma, leds = clean.truth, spec.pixel_noise, spec.target.leds
    seen = np.isfinite(np.array([f.points[:, 0] for f in clean.frames]))
    info = fisher_information(spec.camera, spec.target, t.tip, t.pivot, t.rotations, sigma, seen)
    std = np.sqrt(np.diag(covariance_from_information(info))[:3])
    at_truth = second_order_bias(spec.camera, leds, t.tip, t.pivot, t.rotations, sigma, seen)[:3]
    rows = []
    for child in np.random.SeedSequence(args.seed).spawn(args.sessions):
        s = simulate_session(spec, np.random.default_rng(child))
        st = fit_ml(spec.camera, spec.target, s.frames, MLOptions(), judge=False).st
        idx = np.flatnonzero(st.active)
        R, ok = st.R[idx], st.mask[idx]
        at_est = second_order_bias(spec.camera, st.leds, st.p, st.q, R, sigma, ok)[:3]
        mixed = second_order_bias(spec.camera, st.leds, s.truth.tip, s.truth.pivot, R, sigma, ok)
        rows.append(np.concatenate([st.p - s.truth.tip, at_est, mixed[:3]]))
    a = np.array(rows) / np.tile(std, 3)
    err, est, mixed = a[:, :3], a[:, 3:6], a[:, 6:9]
    n = len(a)
    print(f"far-noisy geometry (seed {args.seed}), {n} sessions; {time.perf_counter() - t0:.0f} s")
    print("in units of the linearised std at the truth, x, y, z:")
    print(f"  mean error (the bias):                 {_fmt(err.mean(axis=0))}"
          f"  (+-{_fmt(err.std(axis=0, ddof=1) / np.sqrt(n))})")  # fmt: skip
    print(f"  second-order bias at the truth:        {_fmt(at_truth / std)}")
    print(f"  at each estimate, mean:                {_fmt(est.mean(axis=0))}")
    print(f"  true tip and pivot, fitted rotations:  {_fmt(mixed.mean(axis=0))}")
    corr = [np.corrcoef(err[:, j], est[:, j])[0, 1] for j in range(3)]
    print(f"  correlation of the estimate's with the error: {_fmt(corr)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
