"""Identification under stress: wrong identities, frames identified and why the others are not.

Spots are the true LED images of simulated pivot sessions (the paper's experiment: the Table 1
bar at 1900 mm, and a six-LED planar target in general position at 1500 mm) with 0.02 px of
centring noise, minus occluded LEDs (0, 15 or 30 % of them), plus distractors (0 to 16 per
frame, half of them near the bar's line, the hard case: reflections off the probe or the
target, kept 30 px from every LED), in random order. Each frame is identified from scratch,
with the camera and without it (the bar is then not verifiable and must be rejected, never
guessed).

A reported identity is wrong if its point is not the LED's own spot (more than 0.2 px from its
true image: distractors are 30 px away, noise is 0.02 px). The figure that matters is the
first: wrong identities, which must be 0. A frame is expected to be identified when the camera
is given and both LEDs off the bar are seen; the rest are rejected with a reason, counted here.

Run: ``.venv/bin/python benchmarks/identify_stress.py [--sessions 12] [--seed 0]``.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import time

import numpy as np

from lightpen.detect import identify
from lightpen.simulate import preset, simulate_session
from lightpen.simulate.spots import detected_spots
from lightpen.target import Target

NOISE_PX = 0.02
SAME_SPOT_PX = 0.2
HEXA = np.array(
    [[0, 0, 0], [120, 10, 0], [60, 90, 0], [-30, 70, 0], [150, 80, 0], [40, 40, 0]], float
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sessions", type=int, default=12, help="sessions per stress level")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    levels = [(occ, nd) for occ in (0.0, 0.15, 0.3) for nd in (0, 4, 8, 16)]
    rows = []
    for target_name in ("paper bar", "six LEDs"):
        for occ, nd in levels:
            stats = collections.Counter()
            reasons = collections.Counter()
            elapsed = 0.0
            for _ in range(args.sessions):
                spec = preset("paper-experiment", rng)
                if target_name == "six LEDs":
                    spec = dataclasses.replace(
                        spec,
                        target=Target("hexa", HEXA),
                        true_tip=np.zeros(3),
                        pivot=np.array([0.0, 0.0, 1500.0]),
                        clip_to_image=False,
                    )
                s = simulate_session(spec, rng)
                cam, tgt = s.spec.camera, s.spec.target
                for pts in s.truth.points:
                    P, seen = detected_spots(pts, rng, NOISE_PX, occ, nd, (cam.width, cam.height))
                    for camera in (cam, None):
                        t0 = time.perf_counter()
                        r = identify(P, tgt, camera)
                        elapsed += time.perf_counter() - t0
                        key = "with camera" if camera is not None else "no camera"
                        stats[key, "frames"] += 1
                        if r.ok:
                            err = np.hypot(*(r.points - pts).T)
                            stats[key, "identified"] += 1
                            stats["wrong"] += int(np.sum((r.index >= 0) & ~(err < SAME_SPOT_PX)))
                            stats[key, "all seen found"] += int(r.n_found == seen.sum())
                        else:
                            reasons[key, r.reason.split(":")[0].split(",")[0][:60]] += 1
            rows.append((target_name, occ, nd, stats, reasons, elapsed))
    total = collections.Counter()
    print(f"{'target':<10} {'occl':>5} {'distr':>5}  {'with camera: identified':>24}  "
          f"{'no camera':>10}  {'wrong':>5}  {'ms/frame':>8}")  # fmt: skip
    for target_name, occ, nd, st, _, elapsed in rows:
        n = st["with camera", "frames"]
        total.update(st)
        ok, whole = st["with camera", "identified"], st["with camera", "all seen found"]
        print(
            f"{target_name:<10} {100 * occ:4.0f}% {nd:5d}  {ok:>10} / {n:<4} ({whole:>3} whole)"
            f"  {st['no camera', 'identified']:>4} / {n:<4} {st['wrong']:>5}  "
            f"{1e3 * elapsed / (2 * n):8.2f}"
        )
    frames = total["with camera", "frames"] + total["no camera", "frames"]
    print(f"total: {frames} identifications, {total['wrong']} wrong identities")
    print("why frames were rejected (all levels):")
    why = collections.Counter()
    for *_, reasons, _ in rows:
        why.update(reasons)
    for (key, reason), n in why.most_common():
        print(f"  {n:6d}  {key}: {reason}")


if __name__ == "__main__":
    main()
