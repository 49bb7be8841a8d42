"""How often clean light-pen fixture sessions have their camera file suspected: alone or together.

Simulated fixture runs (``lightpen.simulate.fixture``: the paper's camera and target, the camera
file exact, 0.05 px, 24 frames a point, the stylus leaning 10-25 deg a different way at each
point, a fixed contact), cycling over ``plate``, ``phantom`` and ``scale-bar``. Each session's
joint fit gathers the adequacy test's evidence (:mod:`lightpen.calibrate.ml.adequacy`); the
camera file's candidates (focal length, aspect, distortion) are scored against the pivot
model's residuals of each session alone, and of the run's sessions together
(:func:`lightpen.calibrate.adequacy.joint_camera_suspects`). Printed:

- per candidate, the share of the score tests whose p-value falls below 0.1, 0.01 and 0.001
  (a calibrated test: 10 %, 1 %, 0.1 %), for the sessions alone and for the runs;
- per fixture, the runs in which a session alone would refuse the camera file at its share of
  the false-alarm rate (``false_alarm / n`` split among its four suspects: the code before the
  joint test), and those the joint test refuses (at half of ``false_alarm``, split between its
  two), and the runs refused for another cause (their first message).

Run: ``.venv/bin/python benchmarks/fixture_false_alarm.py [--runs 60] [--seed 0]`` (one core,
about 2 s a run on an idle machine).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from lightpen.calibrate.adequacy import (
    CAMERA_CAUSES,
    FALSE_ALARM,
    JOINT_CAMERA_SHARE,
    joint_camera_suspects,
)
from lightpen.calibrate.ml import MLOptions
from lightpen.calibrate.ml.estimator import fit_ml
from lightpen.errors import LightpenError
from lightpen.simulate.fixture import fixture_preset, simulate_light_pen_fixture

FIXTURES = ("plate", "phantom", "scale-bar")
LEVELS = (0.1, 0.01, 0.001)


def one_run(name: str, rng: np.random.Generator) -> dict:
    """The camera candidates' p-values of each session alone and of the run, and refusals."""
    fixture = fixture_preset(name)
    lean = float(rng.uniform(10.0, 25.0))
    camera, target, frames, _ = simulate_light_pen_fixture(fixture, rng, lean_deg=lean)
    opt = MLOptions(false_alarm=FALSE_ALARM / len(frames), joint_camera=True)
    alone, scores, alone_refuses, other = [], [], False, None
    for point, session in frames.items():
        try:
            fit = fit_ml(camera, target, session, opt)
        except LightpenError as exc:  # another part of a session's test (or too few frames)
            other = other or f"{point}: {exc}"
            continue
        ev = fit.evidence
        if ev is None or ev.camera_scores is None:
            continue
        keep = np.flatnonzero(~ev.flagged)
        found = [s for s in ev.pivot_suspects(keep) if s.cause in CAMERA_CAUSES]
        alone += [(s.cause, s.log_p) for s in found]
        alone_refuses |= any(s.significant and s.big for s in found)
        scores.append(ev.camera_scores(keep))
    joint = joint_camera_suspects(scores, FALSE_ALARM * JOINT_CAMERA_SHARE)
    return {
        "alone": alone,
        "joint": [(s.cause, s.log_p) for s in joint],
        "alone_refuses": alone_refuses,
        "joint_refuses": any(s.significant and s.big for s in joint),
        "other": other,
    }


def _shares(pairs: list, cause: str) -> str:
    p = np.exp([lp for c, lp in pairs if c == cause])
    if p.size == 0:
        return f"{'-':>8}" * len(LEVELS) + f"{0:>7}"
    return "".join(f"{np.mean(p < a):8.1%}" for a in LEVELS) + f"{p.size:>7}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=60)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng([args.seed, 27])
    t0 = time.perf_counter()
    runs = {f: [] for f in FIXTURES}
    for k in range(args.runs):
        name = FIXTURES[k % len(FIXTURES)]
        runs[name].append(one_run(name, rng))
    every = [r for f in FIXTURES for r in runs[f]]
    print(f"# fixture_false_alarm --runs {args.runs} --seed {args.seed}: "
          f"{time.perf_counter() - t0:.0f} s")  # fmt: skip
    print(f"\n{'candidate / tested':<32}" + "".join(f"{'p<' + str(a):>8}" for a in LEVELS)
          + f"{'tests':>7}")  # fmt: skip
    for cause in ("focal", "aspect", "distortion"):
        print(f"{cause + ', each session alone':<32}"
              + _shares([x for r in every for x in r["alone"]], cause))  # fmt: skip
        print(f"{cause + ', the run together':<32}"
              + _shares([x for r in every for x in r["joint"]], cause))  # fmt: skip
    print(f"\n{'fixture':<12} {'runs':>5} {'alone refuses':>14} {'joint refuses':>14} "
          f"{'other refusal':>14}")  # fmt: skip
    for name in (*FIXTURES, "all"):
        rows = every if name == "all" else runs[name]
        print(f"{name:<12} {len(rows):>5} {sum(r['alone_refuses'] for r in rows):>14} "
              f"{sum(r['joint_refuses'] for r in rows):>14} "
              f"{sum(r['other'] is not None for r in rows):>14}")  # fmt: skip
    for r in every:
        if r["other"]:
            print("  other:", r["other"][:160])


if __name__ == "__main__":
    main()
