"""Are the ball-compensated features, the verification tests and the alignment honest?

Coverage of the 95 % interval against simulated truth, over many runs (each run: the paper's
camera and Table 1 target with a 3 mm ball, 0.05 px image noise, the whole chain from LED
points through ``measure``'s still windows to the fits):

- ``features``: a 25.4 mm ball from outside (12 points), a 40 mm cup from inside (12), a 20 mm
  bore (a cylinder, 14 points) and a plane (8 points): the truth's diameter (the plane's
  position along its normal) within +-1.96 std of the compensated fit;
- ``verify length``: the 200 mm bar in VDI/VDE 2634's 7 positions x 3: each measurement's E
  (the truth's E is 0) within +-2u; and the share of runs that "do not conform" at an MPE of
  0.3 mm with the right camera and with a camera 1 % off in focal length;
- ``verify sphere``: the size error within +-2u (the sphere runs above, 25 points);
- ``verify spat``: pivot sessions of ``paper-simulation`` with the true tip, an exact pen and a
  realistic one (``REALISTIC``: layout and camera off their files by their declared std): the
  share whose scatter passes the test at 5 % (95 % expected);
- ``align``: a part of 8 points in random poses: the transform's chi-square(6) under its 95 %
  quantile, and each deviation's x within +-1.96 std.

Each coverage prints beside its nominal 95 % and its binomial standard error.

Each point is the average of ``STILL_FRAMES`` still frames (the bar's ``BAR_FRAMES``): the
coverage of an honest interval does not hang on the number of frames, and the run's cost does.
NumPy's BLAS runs on one thread (``OPENBLAS_NUM_THREADS`` and the like, unless set): its small
matrices gain nothing from more, and on a shared 2-core machine threads fight.

Run: ``.venv/bin/python -P benchmarks/verify_honesty.py [--runs 50] [--length-runs 200]
[--spat-runs 200] [--wrong-runs 10] [--seed 0] [--only features|length|spat|align ...]``.
"""

from __future__ import annotations

# ruff: noqa: E402 (the BLAS threads are set before NumPy is imported)
import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # before NumPy is imported

import argparse
import dataclasses
import platform
import time

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from lightpen import features as F
from lightpen.align import best_fit_alignment, to_part
from lightpen.camera import Camera
from lightpen.measuring import measure_observations
from lightpen.points_io import PointSet
from lightpen.simulate import artefacts as A
from lightpen.simulate import preset, simulate_session
from lightpen.simulate.imperfect import REALISTIC, imperfect_spec
from lightpen.verify import Artefact, verify_length, verify_spat_session, verify_sphere

CENTRE = np.array([0.0, 100.0, 1600.0])
BALL = 3.0
STILL_FRAMES = 4  # frames per touched point of the features
BAR_FRAMES = 4  # frames per seat of the bar


def _points(res):
    P = np.array([p.point for p in res.points])
    C = np.array([p.cov for p in res.points])
    X = np.array([p.axis for p in res.points])
    return P, C, X


def _line(name: str, hits, extra: str = "") -> None:
    k, n = int(np.sum(hits)), len(hits)
    se = 100 * np.sqrt(0.95 * 0.05 / max(n, 1))
    print(f"  {name:<38s} {100 * k / n:5.1f} % of {n:4d}  (nominal 95 %, se {se:.1f}){extra}")


def features_runs(runs: int, rng) -> dict:
    target = A.ball_target(BALL, 0.001)
    hits: dict = {"ball 25.4 mm (outside)": [], "cup 40 mm (inside)": [],
                  "bore 20 mm (cylinder)": [], "plane (offset)": [],
                  "verify sphere: size error": []}  # fmt: skip
    for _ in range(runs):
        pts, nn = A.sphere_touches(CENTRE, 25.4, 25, rng)
        P, C, X = _points(A.measure_touches(pts, nn, target, rng, still_frames=STILL_FRAMES))
        f = F.compensate_ball(F.fit_sphere(P, C), P, X, BALL, 0.001)
        hits["ball 25.4 mm (outside)"].append(abs(f.diameter - 25.4) <= 1.96 * f.diameter_std)
        n = len(P)
        probe = {"ball_diameter": ("3",) * n, "ball_diameter_std": ("0.001",) * n}
        probe |= {f"axis_{c}": tuple(map(str, X[:, k])) for k, c in enumerate("xyz")}
        ps = PointSet(tuple(f"p{k}" for k in range(n)), P, C, np.arange(n), probe)
        t = verify_sphere(ps, Artefact("sphere", "s", 25.4, 0.0))
        hits["verify sphere: size error"].append(abs(t.size_error) <= 2 * t.size_u)
        pts, nn = A.sphere_touches(CENTRE, 40.0, 12, rng, inside=True)
        P, C, X = _points(A.measure_touches(pts, nn, target, rng, still_frames=STILL_FRAMES))
        f = F.compensate_ball(F.fit_sphere(P, C), P, X, BALL, 0.001)
        hits["cup 40 mm (inside)"].append(abs(f.diameter - 40.0) <= 1.96 * f.diameter_std)
        axis = np.array([1.0, 0.0, 0.2]) / np.linalg.norm([1.0, 0.0, 0.2])
        pts, nn, st = A.cylinder_touches(CENTRE, axis, 20.0, 30.0, 14, rng)
        P, C, X = _points(A.measure_touches(pts, nn, target, rng, STILL_FRAMES, styli=st,
                                             cone_deg=12.0))  # fmt: skip
        f = F.compensate_ball(F.fit_cylinder(P, C), P, X, BALL, 0.001)
        hits["bore 20 mm (cylinder)"].append(abs(f.diameter - 20.0) <= 1.96 * f.diameter_std)
        normal = np.array([0.0, -0.5, -0.8]) / np.linalg.norm([0.0, -0.5, -0.8])
        pts, nn = A.plane_touches(CENTRE, normal, 80.0, 8, rng)
        P, C, X = _points(A.measure_touches(pts, nn, target, rng, still_frames=STILL_FRAMES))
        f = F.compensate_ball(F.fit_plane(P, C), P, X, BALL, 0.001)
        off = float((CENTRE - f.point) @ f.normal)
        hits["plane (offset)"].append(abs(off) <= 1.96 * f.offset_std_at(CENTRE))
    return hits


def _bar_points(target, rng):
    seats, names = [], []
    for pos, a, b in A.scale_bar_positions(CENTRE, 200.0):
        for rep in range(3):
            seats.append(A.bar_touches(a, b, BALL))
            names += [f"{pos}{rep}a", f"{pos}{rep}b"]
    pts = np.concatenate([s[0] for s in seats])
    nn = np.concatenate([s[1] for s in seats])
    return names, pts, nn


def length_runs(runs: int, wrong_runs: int, rng) -> tuple:
    from lightpen.measuring import StillConfig, measure_points
    from lightpen.simulate.scene import paper_camera
    from lightpen.simulate.touches import TouchSpec, camera_around, simulate_touches

    target = A.ball_target(BALL, 0.001)
    art = Artefact("length", "bar", 200.0, 0.0)
    hits, dnc, dnc_wrong, worst_u, skipped = [], [], [], [], []
    for r in range(runs):
        names, pts, nn = _bar_points(target, rng)
        seed = int(rng.integers(2**62))
        spec = TouchSpec(paper_camera(), target, pts, still_frames=BAR_FRAMES,
                         pixel_noise=0.05, normals=nn)  # fmt: skip
        spec = dataclasses.replace(spec, camera=camera_around(spec, 10500.0, rng=seed))
        run = simulate_touches(spec, seed)
        cams = [spec.camera]
        if r < wrong_runs:
            K = spec.camera.camera_matrix.copy()
            K[0, 0] *= 1.01
            K[1, 1] *= 1.01
            cams.append(Camera(K, spec.camera.dist_coeffs, spec.camera.width, spec.camera.height))
        for j, cam in enumerate(cams):
            # the wrong camera makes the tip wander as the pen pivots: moves under 5 mm are
            # kept still, and a seat of 2 frames is a point
            cfg = StillConfig(window=None, min_motion_mm=0.1 if j == 0 else 5.0,
                              min_frames=3 if j == 0 else 2)  # fmt: skip
            res = measure_points(measure_observations(run.frames, cam, target), cfg,
                                 stylus=target.stylus)  # fmt: skip
            P, C, _ = _points(res)
            if len(P) != len(pts):  # a seat not taken as one point: counted, not used
                skipped.append((r, j))
                continue
            ps = PointSet(tuple(names), P, C, np.arange(len(P)))
            t = verify_length(ps, art, (0.3, np.inf))
            if j == 0:
                hits += list(np.abs(t.errors) <= 2 * t.u)
                dnc.append(t.decision == "does not conform")
                worst_u.append(float(t.u.max()))
            else:
                dnc_wrong.append(t.decision == "does not conform")
    return hits, dnc, dnc_wrong, worst_u, skipped


def spat_runs(runs: int, rng, realistic: bool = False) -> list:
    ok = []
    for _ in range(runs):
        spec = preset("paper-simulation", rng)
        if realistic:
            spec = imperfect_spec(spec, REALISTIC, rng)
        session = simulate_session(spec, rng)
        target = spec.target.with_tip(spec.true_tip)
        t = verify_spat_session(session.frames, spec.camera, target)
        ok.append(t.p_value >= 0.05)
    return ok


def align_runs(runs: int, rng) -> tuple:
    Q = np.array([[0, 0, 0], [100, 0, 0], [100, 60, 0], [0, 60, 0], [0, 0, 40], [100, 0, 40],
                  [50, 30, 20], [20, 50, 40.0]])  # fmt: skip
    tr, dev = [], []
    for _ in range(runs):
        R = Rotation.random(random_state=rng).as_matrix()
        t = rng.uniform(-50, 50, 3) + [0, 0, 1500]
        B = rng.standard_normal((8, 3, 3)) * 0.01
        C = B @ B.transpose(0, 2, 1) + np.diag([1e-4, 1e-4, 2e-3])
        P = Q @ R.T + t + np.array([rng.multivariate_normal(np.zeros(3), c) for c in C])
        al = best_fit_alignment(P, C, Q)
        e = np.concatenate([Rotation.from_matrix(R @ al.rotation.T).as_rotvec(),
                            t - al.translation])  # fmt: skip
        tr.append(float(e @ np.linalg.solve(al.cov, e)) <= chi2.ppf(0.95, 6))
        part = to_part(al, P, C, list("abcdefgh"), Q, np.ones(8, bool))
        dev += list(np.abs(part.deviations[:, 0]) <= 1.96 * np.sqrt(part.covariances[:, 0, 0]))
    return tr, dev


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=50, help="runs per feature, sphere, spat")
    ap.add_argument("--length-runs", type=int, default=200, help="runs of the 7 x 3 bar")
    ap.add_argument("--spat-runs", type=int, default=200, help="spat sessions per pen kind")
    ap.add_argument("--wrong-runs", type=int, default=10, help="of those, with f 1 % off")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", choices=("features", "length", "spat", "align"), action="append",
                    help="run only these parts (repeatable; default all)")  # fmt: skip
    args = ap.parse_args()
    parts = set(args.only or ("features", "length", "spat", "align"))
    rng = np.random.default_rng(args.seed)
    print(f"verify_honesty: {time.strftime('%Y-%m-%d %H:%M')}, {platform.node()}, "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, seed "
          f"{args.seed}, load average {os.getloadavg()[0]:.2f}")  # fmt: skip
    t0 = time.perf_counter()
    if "features" in parts:
        print("features, ball compensated (truth within +-1.96 std):")
        for name, h in features_runs(args.runs, rng).items():
            _line(name, h)
    if "length" in parts:
        hits, dnc, dnc_wrong, worst_u, skipped = length_runs(args.length_runs, args.wrong_runs, rng)
        if skipped:
            print(f"  runs whose seats were not all taken as points (left out): {skipped}")
        print("verify length (7 x 3 bar, 200 mm; truth's E = 0 within +-2u):")
        _line("E within U = 2u", hits, f"; largest u {1e3 * np.median(worst_u):.0f} um (median)")
        print(f"  'does not conform' at MPE 0.3 mm: right camera {sum(dnc)} of {len(dnc)} runs, "
              f"focal length 1 % off {sum(dnc_wrong)} of {len(dnc_wrong)} runs")  # fmt: skip
    if "spat" in parts:
        print("verify spat (paper-simulation, true tip; the scatter's test at 5 %):")
        _line("exact pen", spat_runs(args.spat_runs, rng))
        _line("realistic pen (REALISTIC, declared)", spat_runs(args.spat_runs, rng, True))
    if "align" in parts:
        tr, dev = align_runs(args.runs * 4, rng)
        print("align (best fit, 8 points, random poses):")
        _line("transform chi2(6) <= 95 % quantile", tr)
        _line("deviation x within +-1.96 std", dev)
    print(
        f"time {time.perf_counter() - t0:.0f} s, load average {os.getloadavg()[0]:.2f} at the end"
    )


if __name__ == "__main__":
    main()
