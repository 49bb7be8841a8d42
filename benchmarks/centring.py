"""Centring accuracy of LED spots against the Cramer-Rao bound, side by side with baselines.

For each spot configuration (diameter, brightness, noise), ``--trials`` spots are rendered with
the renderer's own model (uniform ellipse, Gaussian PSF, pixel integration, Poisson shot noise,
Gaussian read noise, 16-bit quantization) at random sub-pixel positions, orientations and
foreshortening (tilt up to 40 deg). Printed: the RMS radial centre error of

* ``centroid``, ``gauss``, ``disc``: lightpen's spot finder with each centring method;
* ``SBD``: OpenCV's ``SimpleBlobDetector`` (8-bit input: the frame scaled to 8 bits);
* ``plain``: the intensity-weighted centroid of the spot's pixels above the same threshold
  (its largest connected component), without background subtraction (what many trackers do);

each as a ratio to the CRLB: sqrt(trace(F^-1)) with F the Fisher information of the centre,
``sum (d mu / d c)^2 / var`` over the pixels, from the noise-free expected image (finite
differences), ``var = mu + read^2 + 1 / (12 gain^2)`` in electrons. For a spot symmetric about
its centre the centre is decoupled from brightness, background and size, so this 2 x 2 bound
is the bound with those unknown too.

Run: ``.venv/bin/python benchmarks/centring.py [--trials 200] [--seed 0]`` (one core).
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from lightpen.detect import DetectOptions, find_spots
from lightpen.simulate.render import spot_expected

FULL_WELL = 20000.0
GAIN = 65535.0 / FULL_WELL  # DN per electron, 16-bit
PSF = 1.0

# (diameter px, flat-top e-, background e-, read noise e-)
CONFIGS = [
    (3.0, 4000.0, 100.0, 10.0),
    (3.0, 1000.0, 100.0, 10.0),
    (6.0, 4000.0, 100.0, 10.0),
    (6.0, 1000.0, 300.0, 20.0),
    (12.0, 4000.0, 100.0, 10.0),
    (12.0, 1000.0, 300.0, 20.0),
    (27.0, 8000.0, 300.0, 10.0),
    (27.0, 2000.0, 300.0, 20.0),
]


def _spot(rng, diameter):
    tilt = np.deg2rad(rng.uniform(0.0, 40.0))
    ang = rng.uniform(0.0, np.pi)
    rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    return rot @ np.diag([0.5 * diameter, 0.5 * diameter * np.cos(tilt)])


def _expected(c, A, level, bg, size):
    return bg + level * spot_expected(c, A, PSF, 4, 0, 0, size, size)


def crlb(c, A, level, bg, read, size, h=1e-3) -> float:
    mu = _expected(c, A, level, bg, size)
    var = mu + read**2 + 1.0 / (12.0 * GAIN**2)
    dx = _expected(c + [h, 0], A, level, bg, size) - _expected(c - [h, 0], A, level, bg, size)
    dy = _expected(c + [0, h], A, level, bg, size) - _expected(c - [0, h], A, level, bg, size)
    dx, dy = dx / (2 * h), dy / (2 * h)
    F = np.array([[np.sum(dx * dx / var), np.sum(dx * dy / var)],
                  [np.sum(dx * dy / var), np.sum(dy * dy / var)]])  # fmt: skip
    return float(np.sqrt(np.trace(np.linalg.inv(F))))


def _blob_detector():
    p = cv2.SimpleBlobDetector_Params()
    p.filterByColor, p.blobColor = True, 255
    p.filterByArea, p.minArea, p.maxArea = True, 2, 1e6
    p.filterByCircularity = p.filterByConvexity = p.filterByInertia = False
    p.minThreshold, p.maxThreshold, p.thresholdStep = 30, 230, 10
    p.minDistBetweenBlobs = 2
    return cv2.SimpleBlobDetector_create(p)


def _nearest(points, c):
    if len(points) == 0:
        return None
    d = np.hypot(*(np.asarray(points) - c).T)
    return np.asarray(points)[int(np.argmin(d))]


def run(trials: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    sbd = _blob_detector()
    methods = ("centroid", "gauss", "disc")
    # Small patches: a spot covers a large part of one, so no over-exposure test.
    options = {m: DetectOptions(centring=m, min_area=3, max_bright_fraction=1.0) for m in methods}
    header = (
        f"{'diam':>5} {'level':>6} {'bg':>4} {'read':>4} {'CRLB px':>8}  "
        + "  ".join(f"{m:>8}" for m in (*methods, "SBD", "plain"))
        + "   (RMS error / CRLB; misses)"
    )
    print(header)
    worst = {m: 0.0 for m in (*methods, "SBD", "plain")}
    t0 = time.perf_counter()
    for diam, level, bg, read in CONFIGS:
        size = int(3 * diam + 8 * PSF + 30)  # the spot covers < 10 % of the patch
        errs = {m: [] for m in worst}
        misses = {m: 0 for m in worst}
        bounds = []
        for _ in range(trials):
            A = _spot(rng, diam)
            c = np.array([size / 2, size / 2]) + rng.uniform(-0.5, 0.5, 2)
            mu = _expected(c, A, level, bg, size)
            bounds.append(crlb(c, A, level, bg, read, size))
            e = rng.poisson(mu) + read * rng.standard_normal(mu.shape)
            img = np.clip(np.rint(e * GAIN), 0, 65535).astype(np.uint16)
            for m in methods:
                spots = find_spots(img, options[m])
                p = _nearest(spots.xy, c)
                if p is None or np.hypot(*(p - c)) > 2:
                    misses[m] += 1
                else:
                    errs[m].append(p - c)
            # 8 bits for SBD, scaled as an exposure would be: the flat top at about 200 DN.
            img8 = np.clip(img * (200.0 / ((bg + level) * GAIN)), 0, 255).astype(np.uint8)
            kp = sbd.detect(img8)
            p = _nearest([k.pt for k in kp], c)
            if p is None or np.hypot(*(p - c)) > 2:
                misses["SBD"] += 1
            else:
                errs["SBD"].append(p - c)
            T = find_spots(img, options["centroid"]).stats.threshold
            n, lab, st, _ = cv2.connectedComponentsWithStats((img > T).astype(np.uint8), 8)
            if n > 1:
                big = 1 + int(np.argmax(st[1:, cv2.CC_STAT_AREA]))
                w = np.where(lab == big, img.astype(float), 0.0)
                ys, xs = np.mgrid[0 : img.shape[0], 0 : img.shape[1]]
                errs["plain"].append(np.array([(w * xs).sum(), (w * ys).sum()]) / w.sum() - c)
            else:
                misses["plain"] += 1
        bound = float(np.sqrt(np.mean(np.square(bounds))))
        cells = []
        for m in worst:
            e = np.array(errs[m])
            rms = float(np.sqrt(np.mean(np.sum(e * e, axis=1)))) if len(e) else float("nan")
            ratio = rms / bound
            worst[m] = max(worst[m], ratio)
            miss = f"/{misses[m]}" if misses[m] else ""
            cells.append(f"{ratio:>6.2f}{miss:<2}")
        print(
            f"{diam:>5.0f} {level:>6.0f} {bg:>4.0f} {read:>4.0f} {bound:>8.4f}  " + "  ".join(cells)
        )
    print("worst ratio: " + ", ".join(f"{m} {r:.2f}" for m, r in worst.items()))
    print(f"({trials} spots per row, seed {seed}, {time.perf_counter() - t0:.0f} s)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    run(args.trials, args.seed)


if __name__ == "__main__":
    main()
