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

A second table (``--conditions``; run after the first by default) takes what real frames hold,
each condition alone, on the paper's bar and on a five-LED target with a line of three LEDs
(``TRIPLE``), both with the camera:

* spot lists (as above, 0.02 px noise): extra spots on the extensions of the target's lines
  (past either end of the bar or of the triple, 0.2-1.5 LED spacings out, 1 px off the line),
  between LEDs on those lines, near-duplicates (reflections 4-8 px beside an LED), and one LED
  off the bar hidden (the bar then keeps its pose flip open);
* rendered frames, detected from pixels (``detect_frame``, disc centring), the paper's bar at
  1200 mm seen by a 512 x 720 px camera with f = 1800 px (7.5 px spots): blooming (LEDs at 3
  times full scale with a halo of 8 px std at 4 % of their level), JPEG at quality 70, 80 and
  95 (8-bit), motion blur (a 7 px line in a random direction) and partly occluded spots (a
  chord cut off two LEDs per frame, up to 40 % of the diameter).

Printed per condition: frames, frames identified (and those with all their LEDs), wrong
identities (a point more than 0.2 px from its LED's spot in spot lists, more than 2 px in
rendered frames, where a cut spot's centre moves by up to 1.1 px while LEDs are 17 px apart or
more) and the first words of the commonest reason for the others.

A third table (``--layout-error``; run last by default) takes a real pen: pivot sessions whose
LEDs are off the target file by 0.02-0.5 mm per coordinate (declared in the file as
``led_std``, as ``lightpen demo``'s pen is), the camera off by a calibration's error (0.03 % in
focal length, 1 px in the principal point), at 1500, 1900 and 2500 mm; each frame's spots are
the exact image points of the real layout, those with the demo's 0.04 px centring noise, and
those with a reflection 30-75 px beside a random LED. Printed per row: frames identified and
misidentified (a frame with a point more than 2 px from its LED's truth).

``--why`` prints, for the layout table's frames that are rejected, what the simulator's
truth says of them: how far a bar LED's image lies off the bar's line, and which tolerance
raised alone (``line_tol_px``, ``match_tol_px``) would identify each right (run it on a
baseline with ``PYTHONPATH=DIR/src``).

``--demo-seeds N`` prints ``lightpen demo``'s detection over N seeds from ``--seed`` (its
rendering, reflection and hot pixels; frames identified, and misidentified against the
renderer's truth). ``--baseline-src DIR`` runs the layout table (or the demo's) also on another
commit's library, in a subprocess, and prints both side by side: ``mkdir -p /tmp/base && git
archive COMMIT src | tar -x -C /tmp/base``, then ``--baseline-src /tmp/base/src``.

Run: ``.venv/bin/python benchmarks/identify_stress.py [--sessions 12] [--seed 0] [--conditions |
--layout-error | --why | --demo-seeds N] [--baseline-src DIR]`` (``--conditions`` prints only
the second table, ``--layout-error`` only the third).
"""

from __future__ import annotations

import os

# The compiled loops (as benchmarks/detect_throughput.py; the baseline's subprocess inherits it):
# the plain ones, which detection runs while a background compile is under way after a
# change to their source, took 20-60 times longer a frame with distractors.
os.environ.setdefault("LIGHTPEN_JIT", "compile")

import argparse  # noqa: E402
import collections  # noqa: E402
import dataclasses  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from lightpen.camera import Camera  # noqa: E402
from lightpen.detect import DetectOptions, detect_frame, identify  # noqa: E402
from lightpen.simulate import PoseSpec, SceneSpec, preset, simulate_session  # noqa: E402
from lightpen.simulate.detections import detected_spots  # noqa: E402
from lightpen.simulate.render import RenderOptions, render_frame  # noqa: E402
from lightpen.target import Target, builtin_target  # noqa: E402

NOISE_PX = 0.02
SAME_SPOT_PX = 0.2
HEXA = np.array(
    [[0, 0, 0], [120, 10, 0], [60, 90, 0], [-30, 70, 0], [150, 80, 0], [40, 40, 0]], float
)


TRIPLE = np.array([[0, 0, 0], [30, 0, 0], [100, 0, 0], [20, 60, 0], [90, 70, 0]], float)
IMAGE_SAME_SPOT_PX = 2.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sessions", type=int, default=12, help="sessions per stress level")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--conditions", action="store_true", help="only the real-frame conditions")
    ap.add_argument(
        "--layout-error", action="store_true", help="only the real layout's error table"
    )
    ap.add_argument(
        "--demo-seeds", type=int, default=0,
        help="only lightpen demo's detection over this many seeds from --seed",
    )  # fmt: skip
    ap.add_argument(
        "--baseline-src", default=None,
        help="a copy of another commit's src/ folder (git archive COMMIT src | tar -x -C DIR: "
        "give DIR/src): the --layout-error and --demo-seeds tables are also run on it, in a "
        "subprocess, and printed beside this checkout's",
    )  # fmt: skip
    ap.add_argument(
        "--why", action="store_true",
        help="only the layout table's rejected frames, on the truth: which tolerance drops them",
    )  # fmt: skip
    ap.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.why:
        why_table(args)
        return
    if args.layout_error or args.demo_seeds:
        side_by_side(args)
        return
    if not args.conditions:
        levels_table(args)
    conditions_table(args)
    side_by_side(args)


def levels_table(args) -> None:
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


# -- real-frame conditions ----------------------------------------------------------------------


def _line_spots(rng, pts, line, kind):
    """Extra spots on the line of LEDs ``line`` (indices, in order): past its ends or between
    its LEDs, 1 px off it."""
    a, b = pts[line[0]], pts[line[-1]]
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        return np.zeros((0, 2))
    step = np.linalg.norm(b - a) / (len(line) - 1)
    u = (b - a) / np.linalg.norm(b - a)
    n = np.array([-u[1], u[0]])
    out = []
    for _ in range(2):
        if kind == "extension":
            s = rng.uniform(0.2, 1.5) * step
            q = (b + s * u) if rng.random() < 0.5 else (a - s * u)
        else:
            i = int(rng.integers(len(line) - 1))
            p0, p1 = pts[line[i]], pts[line[i + 1]]
            q = p0 + rng.uniform(0.3, 0.7) * (p1 - p0)
        q = q + rng.uniform(-1.0, 1.0) * n
        if np.nanmin(np.hypot(*(pts - q).T)) > 4.0:
            out.append(q)
    return np.array(out).reshape(-1, 2)


def _spot_condition(rng, kind, pts, line, off):
    """The spots of one frame for a spot-list condition, and the truth they hold."""
    p = pts.copy()
    if kind == "one LED off the bar hidden":
        p[off[int(rng.integers(len(off)))]] = np.nan
    P, _ = detected_spots(p, rng, NOISE_PX, 0.0, 0)
    if kind in ("extension", "between"):
        P = np.vstack([P, _line_spots(rng, pts, line, kind)])
    elif kind == "near-duplicates":
        seen = np.flatnonzero(np.isfinite(p[:, 0]))
        i = rng.choice(seen, 2, replace=False)
        ang = rng.uniform(0, 2 * np.pi, 2)
        P = np.vstack([P, p[i] + rng.uniform(4, 8, (2, 1)) * np.c_[np.cos(ang), np.sin(ang)]])
    return P[rng.permutation(len(P))], p


def _small_spec(rng, n) -> SceneSpec:
    """The paper's bar at 1200 mm, 512 x 720 px, f = 1800 px; gamma -30..30, beta 0..30."""
    K = np.array([[1800.0, 0, 255.5], [0, 1800.0, 359.5], [0, 0, 1]])
    poses = tuple(PoseSpec(None, float(g), float(b)) for g, b in
                  zip(rng.uniform(-30, 30, n), rng.uniform(0, 30, n)))  # fmt: skip
    return SceneSpec(Camera(K, np.zeros(5), 512, 720), builtin_target("paper-table1"),
                     np.array([-19.271, -0.234, -0.967]), np.array([0.0, 210.0, 1200.0]),
                     poses, angle_noise_deg=1.0)  # fmt: skip


def _bloom(image, pts, rng):
    """A halo (8 px std, 4 % of the saturated LEDs' level: 12 % of full scale) about every
    LED."""
    img = image.astype(np.float32)
    H, W = img.shape
    ys, xs = np.mgrid[0:H, 0:W]
    for x, y in pts[np.isfinite(pts[:, 0])]:
        x0, x1, y0, y1 = (
            int(max(x - 40, 0)),
            int(min(x + 41, W)),
            int(max(y - 40, 0)),
            int(min(y + 41, H)),
        )
        d2 = (xs[y0:y1, x0:x1] - x) ** 2 + (ys[y0:y1, x0:x1] - y) ** 2
        img[y0:y1, x0:x1] += 0.04 * 3.0 * 255 * np.exp(-0.5 * d2 / 64.0)
    return np.clip(img, 0, 255).astype(np.uint8)


def _jpeg(image, quality):
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    return cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)


def _blur(image, rng):
    k = np.zeros((9, 9), np.float32)
    ang = rng.uniform(0, np.pi)
    for s in np.linspace(-3.0, 3.0, 25):
        k[int(round(4 + s * np.sin(ang))), int(round(4 + s * np.cos(ang)))] += 1.0
    return cv2.filter2D(image, -1, k / k.sum(), borderType=cv2.BORDER_REPLICATE)


def _cut(image, pts, rng, background):
    """Cover a chord of two LEDs' spots (up to 40 % of the 7.5 px diameter) with background."""
    img = image.copy()
    H, W = img.shape
    seen = np.flatnonzero(np.isfinite(pts[:, 0]))
    for i in rng.choice(seen, min(2, len(seen)), replace=False):
        x, y = pts[i]
        ang = rng.uniform(0, 2 * np.pi)
        d = 3.75 - rng.uniform(0.0, 0.4) * 7.5  # the chord's distance from the centre, px
        x0, x1, y0, y1 = (
            int(max(x - 8, 0)),
            int(min(x + 9, W)),
            int(max(y - 8, 0)),
            int(min(y + 9, H)),
        )
        ys, xs = np.mgrid[y0:y1, x0:x1]
        far = (xs - x) * np.cos(ang) + (ys - y) * np.sin(ang) > d
        img[y0:y1, x0:x1][far] = background
    return img


def _image_condition(rng, kind, cam, R, t, leds, visible):
    """A rendered frame for an image condition and its true LED points."""
    opts = RenderOptions(led_level=3.0 if kind == "blooming" else 0.6)
    image, pts = render_frame(cam, R, t, leds, visible, opts, rng)
    if kind == "blooming":
        image = _bloom(image, pts, rng)
    elif kind.startswith("JPEG"):
        image = _jpeg(image, int(kind.split("q")[1]))
    elif kind == "motion blur":
        image = _blur(image, rng)
    elif kind == "partly occluded":
        image = _cut(image, pts, rng, int(np.median(image)))
    return image, pts


def conditions_table(args) -> None:
    rng = np.random.default_rng(args.seed + 1)
    n = max(2, args.sessions // 2)
    print(f"\n{'condition':<28} {'target':<10} {'frames':>6} {'identified':>16} {'wrong':>5}"
          "  reason for the others (commonest)")  # fmt: skip
    spot_kinds = ("extension", "between", "near-duplicates", "one LED off the bar hidden")
    for kind in spot_kinds:
        for name in (
            ("paper bar", "triple") if kind != "one LED off the bar hidden" else ("paper bar",)
        ):
            st, why = collections.Counter(), collections.Counter()
            for _ in range(n):
                spec = preset("paper-experiment", rng)
                if name == "triple":
                    spec = dataclasses.replace(spec, target=Target("triple", TRIPLE),
                                               true_tip=np.zeros(3), clip_to_image=False,
                                               pivot=np.array([0.0, 0.0, 1500.0]))  # fmt: skip
                s = simulate_session(spec, rng)
                cam, tgt = s.spec.camera, s.spec.target
                line = [0, 1, 3, 4, 5, 7] if name == "paper bar" else [0, 1, 2]
                for pts in s.truth.points:
                    if not np.isfinite(pts).all():
                        continue
                    P, seen = _spot_condition(rng, kind, pts, line, [2, 6])
                    _tally(st, why, identify(P, tgt, cam), pts, SAME_SPOT_PX, seen)
            _row(f"spots: {kind}", name, st, why)
    for kind in ("clean", "blooming", "JPEG q95", "JPEG q80", "JPEG q70", "motion blur",
                 "partly occluded"):  # fmt: skip
        st, why = collections.Counter(), collections.Counter()
        for _ in range(n):
            s = simulate_session(_small_spec(rng, 22), rng)
            cam, tgt = s.spec.camera, s.spec.target
            opts = DetectOptions(centring="disc")
            for k in range(len(s.truth.names)):
                visible = np.isfinite(s.truth.points[k, :, 0])
                R, t = s.truth.rotations[k], s.truth.translations[k]
                image, pts = _image_condition(rng, kind, cam, R, t, tgt.leds, visible)
                r = detect_frame(image, tgt, cam, opts)
                _tally(st, why, r.identification, pts, IMAGE_SAME_SPOT_PX)
        _row(f"image: {kind}", "paper bar", st, why)


def _tally(st, why, r, pts, same_px, seen=None):
    """Count one identification; ``seen``: the true points of the LEDs in view (default
    ``pts``)."""
    seen = pts if seen is None else seen
    st["frames"] += 1
    if r.ok:
        st["ok"] += 1
        err = np.hypot(*(r.points - pts).T)
        st["wrong"] += int(np.sum((r.index >= 0) & ~(err < same_px)))
        st["whole"] += int(r.n_found == np.isfinite(seen[:, 0]).sum())
    else:
        why[r.reason.split(":")[0].split(";")[0].split("(")[0].strip()[:60]] += 1


def _row(kind, name, st, why):
    common = why.most_common(1)[0][0] if why else ""
    print(f"{kind:<28} {name:<10} {st['frames']:>6} {st['ok']:>6} ({st['whole']:>3} whole)"
          f" {st['wrong']:>5}  {common}")  # fmt: skip


# -- a real layout's error, and lightpen demo's frames -------------------------------------------

# (name, preset, LED error std mm (declared as led_std), distance of the pivot mm or None: the
# preset's). The paper's experiment at 1900 mm with the demo's 0.02 mm is the case of issue 23;
# 0.5 mm, last (each row's seed is its place), where refusing is right and identifying wrongly
# is not.
LAYOUT_CASES = (
    ("file layout exact", "paper-experiment", 0.0, None),
    ("0.02 mm off, 1900 mm", "paper-experiment", 0.02, None),
    ("0.05 mm off, 1900 mm", "paper-experiment", 0.05, None),
    ("0.1 mm off, 1900 mm", "paper-experiment", 0.1, None),
    ("0.2 mm off, 1900 mm", "paper-experiment", 0.2, None),
    ("0.3 mm off, 1900 mm", "paper-experiment", 0.3, None),
    ("0.02 mm off, 1500 mm", "paper-simulation", 0.02, None),
    ("0.05 mm off, 1500 mm", "paper-simulation", 0.05, None),
    ("0.02 mm off, 2500 mm", "paper-experiment", 0.02, 2500.0),
    ("0.5 mm off, 1900 mm", "paper-experiment", 0.5, None),
)
LAYOUT_NOISE_PX = 0.04  # the demo's centring jitter
MISIDENTIFIED_PX = 2.0  # a reported point this far from its LED's truth is another spot


def _layout_session(rng, preset_name, led_error, distance):
    """A pivot session of a real pen whose LEDs are ``led_error`` mm off the target file (std
    per coordinate, declared as ``led_std``), the camera off by a calibration's error."""
    from lightpen.simulate.imperfect import Imperfections, imperfect_spec

    spec = preset(preset_name, rng)
    if distance is not None:
        spec = dataclasses.replace(spec, pivot=spec.pivot * (distance / spec.pivot[2]))
    spec = imperfect_spec(spec, Imperfections(led_error, led_error, 3e-4, 1.0, 0.0), rng)
    return simulate_session(spec, rng)


def _layout_frames(args):
    """The layout table's frames, row by row: (row index, case, spot kind, spots as identified
    (M, 2), the LEDs' true image points (N, 2), target, camera)."""
    row = 0
    for name, preset_name, led_error, distance in LAYOUT_CASES:
        for kind in ("exact points", f"{LAYOUT_NOISE_PX} px noise", "noise + reflection"):
            rng = np.random.default_rng([args.seed, row])
            for _ in range(args.sessions):
                s = _layout_session(rng, preset_name, led_error, distance)
                cam, tgt = s.spec.camera, s.spec.target
                for pts in s.truth.points:
                    P = pts[np.isfinite(pts[:, 0])]
                    if kind != "exact points":
                        P = P + LAYOUT_NOISE_PX * rng.standard_normal(P.shape)
                    if kind == "noise + reflection":
                        P = np.vstack([P, _reflection(rng, P)])
                    yield row, name, kind, P[rng.permutation(len(P))], pts, tgt, cam
            row += 1


def _misidentified(r, pts) -> bool:
    """An identified frame with a point more than MISIDENTIFIED_PX from its LED's truth."""
    err = np.hypot(*(r.points - pts).T)
    return bool(np.any((r.index >= 0) & ~(err < MISIDENTIFIED_PX)))


def layout_rows(args) -> list:
    """Per case and spot kind (exact points, centring noise, noise and a reflection): frames,
    identified, misidentified (a frame with any point more than MISIDENTIFIED_PX from its
    LED's truth), and the commonest reason of the others."""
    stats: dict = {}
    for row, name, kind, P, pts, tgt, cam in _layout_frames(args):
        st, why = stats.setdefault(row, (collections.Counter(name=name, kind=kind),
                                         collections.Counter()))  # fmt: skip
        r = identify(P, tgt, cam)
        st["frames"] += 1
        if r.ok:
            st["ok"] += 1
            st["wrong"] += _misidentified(r, pts)
        else:
            why[r.reason.split(":")[0].split("(")[0].strip()[:50]] += 1
    rows = []
    for st, why in stats.values():
        common = why.most_common(1)[0][0] if why else ""
        rows.append([st["name"], st["kind"], st["frames"], st["ok"], st["wrong"], common])
    return rows


WHY_STEPS_PX = (2.5, 3.0, 3.5, 4.0, 5.0, 6.0, 8.0, 10.0)


def why_table(args) -> None:
    """For every frame of the layout table this library rejects, on the simulator's truth:
    the largest distance, px, of a bar LED's true image from the line fitted to the bar's
    true images (all 6 seen), and which tolerance raised alone identifies it right, at the
    smallest of WHY_STEPS_PX above its default (a frame may count for both): ``line_tol_px``
    (across the line), ``match_tol_px`` (along it and the re-assignment), or neither (the
    reason then counted)."""
    layout_line = np.array([0, 1, 3, 4, 5, 7])  # the paper's bar
    base = DetectOptions()
    print(f"\nrejected frames of the layout table ({args.sessions} sessions a row), on the truth:"
          f" the tolerance that identifies each right raised alone (default line_tol_px "
          f"{base.line_tol_px:g}, match_tol_px {base.match_tol_px:g})")  # fmt: skip
    rows: dict = {}
    tols: dict = {}
    for row, name, kind, P, pts, tgt, cam in _layout_frames(args):
        tol = _line_search_px(P, tgt, cam, base)
        if tol is not None:
            lo, hi = tols.get(name, (tol, tol))
            tols[name] = (np.minimum(lo, tol), np.maximum(hi, tol))
        r = identify(P, tgt, cam)
        if r.ok:
            continue
        st = rows.setdefault(row, collections.Counter(name=name, kind=kind))
        st["rejected"] += 1
        bar = pts[layout_line]
        if np.isfinite(bar).all():
            c = bar.mean(axis=0)
            u = np.linalg.svd(bar - c)[2][0]
            across = float(np.abs((bar - c) @ np.array([-u[1], u[0]])).max())
            st["across_min"] = min(st.get("across_min", np.inf), across)
            st["across_max"] = max(st.get("across_max", 0.0), across)
        recovered = False
        for field in ("line_tol_px", "match_tol_px"):
            for tol in [t for t in WHY_STEPS_PX if t > getattr(base, field)]:
                got = identify(P, tgt, cam, dataclasses.replace(base, **{field: tol}))
                if got.ok and not _misidentified(got, pts):
                    st[field, tol] += 1
                    recovered = True
                    break
        if not recovered:
            st["neither: " + r.reason.split(":")[0].split("(")[0].strip()[:40]] += 1
    for st in rows.values():
        parts = [f"{k[0]} {k[1]:g}: {n}" for k, n in sorted(st.items(), key=str)
                 if isinstance(k, tuple)]  # fmt: skip
        parts += [
            f"{k}: {n}" for k, n in st.items() if isinstance(k, str) and k.startswith("neither")
        ]
        span = (f"a bar LED {st['across_min']:.1f}-{st['across_max']:.1f} px off the bar's line"
                if "across_max" in st else "")  # fmt: skip
        print(
            f"{st['name']:<22} {st['kind']:<20} {st['rejected']:>4} rejected; {span}; "
            + "; ".join(parts)
        )
    if not rows:
        print("none rejected")
    if tols:
        print("the line search's tolerances, px, across the line and along it (min-max a case):")
        for name, (lo, hi) in tols.items():
            print(f"  {name:<22} {lo[0]:.2f}-{hi[0]:.2f} across, {lo[1]:.2f}-{hi[1]:.2f} along")


def _line_search_px(P, tgt, cam, options):
    """The line search's tolerances (across, along), px, for the spots P (M, 2) of a frame
    (``lightpen.detect.hypotheses.line_search_tolerances``), or None where the library has
    none (a baseline before it)."""
    import importlib

    hyp = importlib.import_module("lightpen.detect.hypotheses")
    ident = importlib.import_module("lightpen.detect.identify")
    if not hasattr(hyp, "line_search_tolerances"):
        return None
    geo = ident._geometry(tgt, cam, options)
    tol = hyp.line_search_tolerances(
        geo.normalize(P), tgt.leds[:, :2], geo.line_tol, geo.match_tol, geo.line_sig
    )
    return np.array(tol) * geo.scale


def _reflection(rng, P):
    """One reflection beside a random spot, as the demo renders them: 30-75 px from it (the
    LEDs' images are about 28 px wide at 1900 mm)."""
    ang = rng.uniform(0, 2 * np.pi)
    return P[rng.integers(len(P))] + rng.uniform(30, 75) * np.array([np.cos(ang), np.sin(ang)])


def demo_rows(args) -> list:
    """``lightpen demo --seed K``'s detection (its rendering, reflection and hot pixels, the
    real pen's errors) for K in --seed .. --seed + --demo-seeds - 1: frames identified and
    misidentified (a frame with an LED centre more than MISIDENTIFIED_PX from the renderer's
    truth) per seed."""
    from lightpen.simulate.imperfect import REALISTIC
    from lightpen.workflows.simulation import (
        build_session,
        demo_render_options,
        detect_rendered,
        rendered_target,
    )

    rows = []
    options = demo_render_options(False)
    for seed in range(args.seed, args.seed + args.demo_seeds):
        session = build_session("paper-experiment", seed, imperfections=REALISTIC)
        target = rendered_target(session.spec.target, options)
        rendered = detect_rendered(session, target, options, [seed, 1])
        err = np.hypot(*np.moveaxis(rendered.errors, -1, 0))
        wrong = int(np.sum(np.any(np.nan_to_num(err) > MISIDENTIFIED_PX, axis=1)))
        rows.append([seed, len(rendered.names), len(rendered.frames), wrong])
    return rows


def side_by_side(args) -> None:
    """The real layout's table and lightpen demo's (with --demo-seeds), for this checkout and,
    with --baseline-src, beside the same tables of the baseline, run in a subprocess."""
    import json
    import subprocess
    import sys

    t0 = time.perf_counter()
    mine = {"layout": layout_rows(args) if not args.demo_seeds else [],
            "demo": demo_rows(args) if args.demo_seeds else []}  # fmt: skip
    mine["seconds"] = time.perf_counter() - t0
    if args.json:
        print(json.dumps(mine))
        return
    base = None
    if args.baseline_src:
        cmd = [
            sys.executable,
            os.path.abspath(__file__),
            "--json",
            "--seed",
            str(args.seed),
            "--sessions",
            str(args.sessions),
            "--demo-seeds",
            str(args.demo_seeds),
        ]
        cmd += [] if args.demo_seeds else ["--layout-error"]  # fmt: skip
        env = dict(os.environ, PYTHONPATH=os.path.abspath(args.baseline_src))
        out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True).stdout
        base = json.loads(out.strip().splitlines()[-1])
    label = f"baseline {args.baseline_src}" if base else ""
    if mine["layout"]:
        side = f" (this checkout | {label})" if base else ""
        print(f"\nA real layout's error, declared (led_std); {args.sessions} sessions a row; "
              f"identified / misidentified frames{side}")  # fmt: skip
        cols = "   | identified  wrong" if base else ""
        print(f"{'layout, distance':<22} {'spots':<20} {'frames':>6} {'identified':>10} "
              f"{'wrong':>5}{cols}  reason for the others")  # fmt: skip
        for k, (name, kind, n, ok, wrong, why) in enumerate(mine["layout"]):
            extra = f"   | {base['layout'][k][3]:>10} {base['layout'][k][4]:>6}" if base else ""
            print(f"{name:<22} {kind:<20} {n:>6} {ok:>10} {wrong:>5}{extra}  {why}")
    if mine["demo"]:
        print("\nlightpen demo --seed K: frames identified, misidentified"
              + (f" (this checkout | {label})" if base else ""))  # fmt: skip
        tot = np.zeros(4, int)
        for k, (seed, n, ok, wrong) in enumerate(mine["demo"]):
            b = base["demo"][k] if base else None
            tot += [n, ok, wrong, 0]
            extra = f"   | {b[2]:>3} {b[3]:>3}" if b else ""
            print(f"  seed {seed:>4}: {ok:>3} of {n} identified, {wrong} misidentified{extra}")
        print(f"  total: {tot[1]} of {tot[0]} identified, {tot[2]} misidentified"
              + (f"   | {sum(b[2] for b in base['demo'])} identified, "
                 f"{sum(b[3] for b in base['demo'])} misidentified" if base else ""))  # fmt: skip
    print(f"({mine['seconds']:.0f} s" + (f"; baseline {base['seconds']:.0f} s)" if base else ")"))


if __name__ == "__main__":
    main()
