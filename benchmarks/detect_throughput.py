"""Throughput of LED detection + identification on full-size 8-bit frames, one core.

Frames: the paper's camera (5.2 Mpx, 2048 x 2560 portrait as lightpen's paper scene mounts it,
the same pixel count as 2560 x 2048), the Table 1 target at 1900 mm, rendered in memory with a
reflection and 20 hot pixels per frame. Two sequences:

* ``pivot``: the paper's experiment (11 + 11 frames, 6 deg apart: every frame identified afresh);
* ``smooth``: 60 frames of a slow hand motion (0.3 deg per frame), where the previous frame's
  identities seed the next and tracking mode searches only near the last LEDs.

Timed side by side, in one run, each best of ``--repeat`` passes over the frames:
``cv2.minMaxLoc`` (one plain pass over the frame), ``cv2.SimpleBlobDetector`` (spots only, no
identities) and lightpen's ``detect_frame`` (cold), ``FrameDetector`` (seeded) and
``FrameDetector`` with ``track=True``. Every lightpen result is checked against the renderer's
truth (identified frames, largest centre error).

Run: ``.venv/bin/python benchmarks/detect_throughput.py [--repeat 3]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import cv2
import numpy as np

from lightpen.detect import DetectOptions, FrameDetector, detect_frame
from lightpen.simulate import PoseSpec, preset, simulate_session
from lightpen.simulate.render import RenderOptions, render_session


def _frames(spec, rng):
    session = simulate_session(spec, rng)
    opt = RenderOptions(reflections=1, hot_pixels=20)
    return [(img, pts) for _, img, pts in render_session(session, opt, rng)], session


def _best(fn, frames, repeat):
    best = np.inf
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn(frames)
        best = min(best, time.perf_counter() - t0)
    return best / len(frames), out


def _check(results, frames):
    ok = [r for r in results if r.ok]
    err = 0.0
    for r, (_, truth) in zip(results, frames):
        if r.ok:
            found = np.isfinite(r.points[:, 0])
            err = max(err, float(np.max(np.hypot(*(r.points[found] - truth[found]).T))))
    return len(ok), err


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    rng = np.random.default_rng(args.seed)
    pivot_spec = preset("paper-experiment", rng)
    smooth_spec = dataclasses.replace(
        pivot_spec,
        poses=tuple(
            PoseSpec(None, float(g), float(b))
            for g, b in zip(np.linspace(-9, 9, 60), 5 + 5 * np.sin(np.linspace(0, 3, 60)))
        ),  # fmt: skip
        angle_noise_deg=0.0,
    )
    sequences = {"pivot": _frames(pivot_spec, rng), "smooth": _frames(smooth_spec, rng)}
    cam, tgt = pivot_spec.camera, pivot_spec.target
    params = cv2.SimpleBlobDetector_Params()
    params.filterByColor, params.blobColor = True, 255
    params.filterByArea, params.minArea, params.maxArea = True, 6, 40000
    params.filterByCircularity = params.filterByConvexity = params.filterByInertia = False
    params.minThreshold, params.maxThreshold = 20, 220
    sbd = cv2.SimpleBlobDetector_create(params)
    opt = DetectOptions()

    def plain(frames):
        return [cv2.minMaxLoc(img) for img, _ in frames]

    def blobs(frames):
        return [sbd.detect(img) for img, _ in frames]

    def cold(frames):
        return [detect_frame(img, tgt, cam, opt) for img, _ in frames]

    def seeded(frames):
        det = FrameDetector(tgt, cam, opt)
        return [det(img) for img, _ in frames]

    def tracked(frames):
        det = FrameDetector(tgt, cam, dataclasses.replace(opt, track=True))
        return [det(img) for img, _ in frames]

    h, w = sequences["pivot"][0][0][0].shape
    print(f"frames {w} x {h} px, 8-bit, one core (cv2.setNumThreads(1)), best of {args.repeat}")
    print(f"{'sequence':<8} {'method':<32} {'ms/frame':>9} {'frames/s':>9} {'x minMaxLoc':>12}"
          "  check")  # fmt: skip
    for name, (frames, _) in sequences.items():
        base, _ = _best(plain, frames, args.repeat)
        rows = [("cv2.minMaxLoc (one plain pass)", plain), ("cv2.SimpleBlobDetector", blobs),
                ("lightpen detect_frame (cold)", cold), ("lightpen FrameDetector (seeded)", seeded),
                ("lightpen FrameDetector track=True", tracked)]  # fmt: skip
        for label, fn in rows:
            t, out = (base, None) if fn is plain else _best(fn, frames, args.repeat)
            check = ""
            if fn not in (plain, blobs):
                n_ok, err = _check(out, frames)
                check = f"{n_ok}/{len(frames)} identified, max err {err:.3f} px"
            print(f"{name:<8} {label:<32} {1e3 * t:>9.2f} {1 / t:>9.0f} {t / base:>12.1f}  {check}")


if __name__ == "__main__":
    main()
