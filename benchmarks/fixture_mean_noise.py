"""The fixture's residuals against their covariances: PlusLibData's recording and the simulator.

The fixture fit weighs each point's mean contact by a covariance from its session's pivot
residuals, modelled as AR(1) noise in time (:func:`lightpen.tracked.fixture.pooled_noise`). On
PlusLibData's stylus pivoted on the fCal 2.0 phantom's eight landmarks (tests/data/README.md)
the weighted residuals' chi-square is far below its degrees of freedom; on the simulator's
tracker sessions (AR(1) noise of 0.1 mm, lag-1 0.9) it matches them. Printed:

- per session of the recording: poses used, the pivot residuals' RMS and lag-1 correlation, the
  share of them (``R2``) that a linear function of the stylus's orientation explains (the nine
  entries of ``R_k - Rbar`` and a constant, per axis: what averages out of the mean contact
  exactly) and the lag-1 correlation of what it leaves, and the mean contact's std the model
  gives;
- the fixture's chi-square with both parts of the covariance, with the pose-noise part alone
  and with the fixture's declared ``point_std`` alone, against its degrees of freedom;
- the same chi-square and ``R2`` over ``--runs`` simulated phantom sessions (tracker, fixed
  contact, the stylus leaning 10-25 deg).

Run: ``.venv/bin/python benchmarks/fixture_mean_noise.py [--runs 20]`` (about 1 s a run).
"""

from __future__ import annotations

import argparse
import os

import numpy as np

from lightpen.fixtures import load_fixture
from lightpen.simulate.fixture import fixture_preset, simulate_tracker_fixture
from lightpen.tracked.fixture import calibrate_on_fixture, session_from_poses
from lightpen.tracked.poses import read_poses
from lightpen.tracked.robust import serial_correlation
from lightpen.tracked.segment import still_segments

DATA = os.path.join(os.path.dirname(__file__), "..", "tests", "data", "plus-phantom-landmarks")


def orientation_share(rotations: np.ndarray, residuals: np.ndarray) -> tuple[float, float]:
    """(R2, lag-1 of the rest): the residuals' share a linear function of the orientation
    explains, and the lag-1 correlation of what it leaves."""
    n = rotations.shape[0]
    X = np.hstack([(rotations - rotations.mean(axis=0)).reshape(n, 9), np.ones((n, 1))])
    rest = residuals - X @ np.linalg.lstsq(X, residuals, rcond=None)[0]
    centred = residuals - residuals.mean(axis=0)
    return 1.0 - float(np.sum(rest**2) / np.sum(centred**2)), serial_correlation(rest)


def chi2_parts(result) -> tuple[float, float, float]:
    """The fixture's chi-square with both parts, the pose noise alone, the point_std alone."""
    f = result.fixture
    names = list(f.residual_vectors)
    r = np.concatenate([f.residual_vectors[n] for n in names])
    pose = np.zeros((r.size, r.size))
    for i, s in enumerate(result.sessions):
        pose[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] = s.mean_cov
    point = np.eye(r.size) * f.fixture_std**2
    return (f.chi2, float(r @ np.linalg.solve(pose, r)), float(r @ np.linalg.solve(point, r)))


def real() -> None:
    poses = read_poses(os.path.join(DATA, "stylus-to-reference.txt"))
    fixture = load_fixture(os.path.join(DATA, "fcal-2.0-landmarks.yaml"))
    segments, _ = still_segments(poses.rotations, poses.translations)
    sessions = {
        n: session_from_poses(n, poses.rotations[s.start : s.stop],
                              poses.translations[s.start : s.stop], rng=0)
        for n, s in zip(fixture.names, segments)
    }  # fmt: skip
    result = calibrate_on_fixture(fixture, sessions)
    print("PlusLibData, fCal 2.0 phantom, eight landmarks")
    print(f"{'point':>6} {'poses':>5} {'rms mm':>7} {'lag-1':>6} {'R2':>6} {'rest lag-1':>10}  "
          f"{'mean std x y z (mm)':>22}")  # fmt: skip
    for s in result.sessions:
        r2, rest = orientation_share(s.rotations, s.residuals[s.used])
        std = np.sqrt(np.diag(s.mean_cov))
        lag = serial_correlation(s.residuals, s.used)
        print(f"{s.name:>6} {s.poses_used:>5} {s.rms_mm:7.3f} {lag:6.3f} {r2:6.3f} {rest:10.3f}  "
              f"{std[0]:7.3f} {std[1]:6.3f} {std[2]:6.3f}")  # fmt: skip
    both, pose, point = chi2_parts(result)
    f = result.fixture
    print(
        f"chi2 on {f.dof} dof: {both:.1f} (pose noise alone {pose:.1f}, point_std "
        f"{f.fixture_std:g} mm alone {point:.1f}); residuals {f.rms_mm:.3f} mm RMS"
    )


def simulated(runs: int) -> None:
    fixture = fixture_preset("phantom")
    rng = np.random.default_rng(0)
    rows = []
    for _ in range(runs):
        lean = float(rng.uniform(10.0, 25.0))
        sessions, _ = simulate_tracker_fixture(fixture, rng, lean_deg=lean)
        points = {n: session_from_poses(n, R, t, rng=0, trials=100)
                  for n, (R, t) in sessions.items()}  # fmt: skip
        result = calibrate_on_fixture(fixture, points)
        r2 = [orientation_share(s.rotations, s.residuals[s.used])[0] for s in result.sessions]
        rows.append((*chi2_parts(result), float(np.mean(r2)), result.fixture.dof))
    a = np.array(rows)
    print(
        f"\nsimulated tracker, phantom, fixed contact ({runs} runs): mean chi2 "
        f"{a[:, 0].mean():.1f} on {int(a[0, 4])} dof (pose noise alone {a[:, 1].mean():.1f}, "
        f"point_std alone {a[:, 2].mean():.1f}); mean R2 {a[:, 3].mean():.2f}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20, help="simulated phantom runs")
    args = ap.parse_args()
    real()
    simulated(args.runs)


if __name__ == "__main__":
    main()
