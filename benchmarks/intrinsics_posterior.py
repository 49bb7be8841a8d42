"""Is ml's posterior of the camera's pixel aspect honest, and how much of the tip's x error is it?

On a real pen whose camera file is off by a calibration's error (declared as
``intrinsics_std``, the layout exact), ml fits fx, fy, cx, cy under their declared std
(:mod:`lightpen.calibrate.ml.intrinsics_prior`). On the paper's bar the tip's x (along the
bar) responds strongly to the aspect fx - fy, which the images partly see. Per session this
prints nothing; over the sessions it prints:

- the RMS and mean of (fitted - real aspect) / its posterior std (1 and 0 if honest);
- the RMS of the tip's error / total std per axis;
- the correlation between the aspect's standardised error and the tip's x one.

Usage::

    .venv/bin/python benchmarks/intrinsics_posterior.py [--sessions 60] [--noise 0.15]
        [--drop 0.08] [--seed 6]

The setup is ``method_honesty.py``'s experiment (``--noise 0.05 --drop 0``) or far
(``--noise 0.15 --drop 0.08``) with only the intrinsics off (the principal point exact).
Over N sessions an honest RMS has a relative standard error of about 1 / sqrt(2 N).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import lightpen.calibrate.ml.estimator as estimator  # noqa: E402
from lightpen.calibrate.ml import calibrate_ml  # noqa: E402
from lightpen.errors import LightpenError  # noqa: E402
from lightpen.simulate import simulate_session  # noqa: E402
from method_honesty import CAMERA_ONLY, _experiment, _real  # noqa: E402


def run(sessions: int, noise: float, drop: float, seed: int) -> dict:
    """The aspect's and the tip's standardised errors over ``sessions`` sessions."""
    fitted: dict = {}
    original = estimator.fit_intrinsics

    def spy(*args, **kwargs):
        out = original(*args, **kwargs)
        fitted["fit"] = out[0]
        return out

    estimator.fit_intrinsics = spy
    imp = dataclasses.replace(CAMERA_ONLY, centre_error_px=0.0)
    make = _real(_experiment, imperfections=imp, pixel_noise=noise, drop_prob=drop)
    aspect, tip, refused = [], [], 0
    try:
        for child in np.random.SeedSequence([seed, 42]).spawn(sessions):
            rng = np.random.default_rng(child)
            spec = make(rng)
            s = simulate_session(spec, rng)
            try:
                r = calibrate_ml(spec.camera, spec.target, s.frames)
            except LightpenError:
                refused += 1
                continue
            f = fitted["fit"]
            K, Kt = spec.camera.camera_matrix, spec.true_camera.camera_matrix
            a = np.zeros(f.index.size)
            a[0], a[1] = 1.0, -1.0
            real = (Kt[0, 0] - K[0, 0]) - (Kt[1, 1] - K[1, 1])
            aspect.append((a @ f.offset - real) / np.sqrt(a @ f.cov @ a))
            tip.append((r.tip - s.truth.tip) / np.asarray(r.details["tip_std_total"]))
    finally:
        estimator.fit_intrinsics = original
    return {"aspect": np.array(aspect), "tip": np.array(tip), "refused": refused}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sessions", type=int, default=60)
    ap.add_argument("--noise", type=float, default=0.15, help="centring noise, px")
    ap.add_argument("--drop", type=float, default=0.08, help="share of LEDs missing")
    ap.add_argument("--seed", type=int, default=6)
    a = ap.parse_args(argv)
    if a.sessions < 2:
        ap.error(f"--sessions must be at least 2, got {a.sessions}")
    if not (a.noise > 0 and 0 <= a.drop < 1):
        ap.error(f"--noise must be > 0 px and --drop in [0, 1), got {a.noise:g} and {a.drop:g}")
    t0 = time.perf_counter()
    out = run(a.sessions, a.noise, a.drop, a.seed)
    za, zt = out["aspect"], out["tip"]
    if len(za) < 2:
        print(f"only {len(za)} of {a.sessions} sessions calibrated ({out['refused']} refused)")
        return 1
    print(f"{len(za)} sessions calibrated, {out['refused']} refused "
          f"(noise {a.noise:g} px, {100 * a.drop:g} % of LEDs missing, seed {a.seed})")  # fmt: skip
    print(f"aspect (fitted - real) / posterior std: RMS {np.sqrt(np.mean(za**2)):.2f}, "
          f"mean {za.mean():+.2f}")  # fmt: skip
    rms = np.sqrt(np.mean(zt**2, axis=0))
    print("tip error / total std, RMS x, y, z: " + ", ".join(f"{v:.2f}" for v in rms))
    print(f"correlation of the aspect's and the tip's x standardised errors: "
          f"{np.corrcoef(za, zt[:, 0])[0, 1]:.2f}")  # fmt: skip
    print(f"({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
