"""Is ``lightpen demo``'s ml honest from the pixels as it is from the points? Error / total std.

The demo's session (the paper's experiment on a real pen, seeded as ``lightpen demo --seed K``
seeds it, K = ``--seed``, ``--seed`` + 1, ...) calibrated with the default method (ml, the
files as given), side by side in one run on the same sessions:

- **points**: the simulated image points (``lightpen demo --points``: no rendering);
- **pixels**: the frames rendered as the demo renders them (a reflection, hot pixels, 1 % pixel
  non-uniformity, 0.04 px centring jitter, LED centres that move with the view), detected and
  identified, with the rendered LEDs' diameter and apparent depth in the target file
  (``lightpen demo``);
- **pixels, depth not declared** (``--undeclared``): the same images detected with a target
  file that declares the LEDs' diameter but not their apparent depth (``led_depth``), as the
  demo did before the target file had it.

Per variant and axis of the target frame: the mean and the RMS of error / total std (0 and 1
if honest; the total std is the uncertainty budget's: image noise, the declared layout and
intrinsics) and the coverage of tip -/+ 1.96 total std (95 % if honest). For the rendered
variants also the detected LED centres against the renderer's truth: their RMS error (px), the
mean error of the LEDs seen more than 20 deg off their axis along the image direction in which
their emitting centre moves (px), and the apparent depth the centres still carry (mm, the
least-squares factor of the emitting centres' image motion; the renderer draws 0.02 mm).

Over N sessions the mean of an honest ratio has a standard error of 1 / sqrt(N) (0.14 at 50),
its RMS a relative one of about 1 / sqrt(2 N) (10 % at 50), a coverage sqrt(0.95 0.05 / N)
(3 % at 50).

Usage::

    .venv/bin/python benchmarks/demo_pixels.py [--seeds 13] [--seed 0] [--undeclared]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from lightpen.calibrate import DEFAULT_METHOD, calibrate
from lightpen.errors import LightpenError
from lightpen.simulate.imperfect import REALISTIC
from lightpen.simulate.render import render_session
from lightpen.workflows.simulation import (
    build_session,
    demo_render_options,
    detect_rendered,
    rendered_target,
)

Z95 = 1.959963984540054
TILTED_COS = np.cos(np.deg2rad(20.0))


REFUSALS: list = []  # (seed, variant, why) of every session refused


def _ratio(camera, target, frames, tip, where=None):
    """ml's error / total std per axis on one session's frames (NaN where refused)."""
    try:
        r = calibrate(DEFAULT_METHOD, camera, target, frames)
    except LightpenError as exc:
        REFUSALS.append((*where, str(exc)))
        return np.full(3, np.nan)
    std = np.asarray(getattr(r.details, "tip_std_total", r.tip_std), dtype=float)
    return (r.tip - tip) / std


def _centres(rendered, centre):
    """RMS error, mean error of the tilted LEDs along their depth offset (px), residual depth;
    and per LED found: (du, dv, along, view angle deg, distance from the image centre px)."""
    e, g = rendered.errors, rendered.depth_offsets
    found = np.all(np.isfinite(e), axis=-1)
    unit = g[found] / np.maximum(np.linalg.norm(g[found], axis=1, keepdims=True), 1e-12)
    along = np.sum(e[found] * unit, axis=1)
    view = np.degrees(np.arccos(np.clip(rendered.cos_view[found], -1, 1)))
    radius = np.linalg.norm(rendered.true_points[found] - centre, axis=1)
    leds = np.column_stack([e[found], along, view, radius])
    tilted = along[rendered.cos_view[found] < TILTED_COS]
    depth, depth_std = rendered.residual_depth()
    summary = rendered.rms_px, float(tilted.mean()) if len(tilted) else np.nan, depth, depth_std
    return summary, leds


def run_seed(seed: int, undeclared: bool, options) -> dict:
    """Every variant's ratios and centre figures on the demo's session ``seed``."""
    session = build_session("paper-experiment", seed, imperfections=REALISTIC)
    spec, tip = session.spec, session.truth.tip
    ratio = _ratio(spec.camera, spec.target, session.frames, tip, (seed, "points"))
    out = {"points": (ratio, None)}
    target = rendered_target(spec.target, options)
    images = render_session(session, options, np.random.default_rng([seed, 1]))
    variants = [("pixels", target)]
    if undeclared:
        variants.append(("pixels, depth not declared", dataclasses.replace(target, led_depth_mm=0)))
    centre = spec.real_camera.camera_matrix[:2, 2]
    for name, tgt in variants:
        rendered = detect_rendered(session, tgt, options, rendered=images)
        ratio = _ratio(spec.camera, tgt, rendered.frames, tip, (seed, name))
        out[name] = (ratio, _centres(rendered, centre))
    return out


def _table(results: list[dict]) -> None:
    print(f"{'variant':<28} {'refused':>7}  {'mean error / total std':>22}  "
          f"{'RMS error / total std':>21}  {'coverage %':>17}")  # fmt: skip
    for name in results[0]:
        z = np.array([r[name][0] for r in results])
        ok = np.all(np.isfinite(z), axis=1)
        z = z[ok]
        mean, rms = z.mean(axis=0), np.sqrt(np.mean(z**2, axis=0))
        cover = 100 * np.mean(np.abs(z) <= Z95, axis=0)
        print(
            f"{name:<28} {int((~ok).sum()):>7}  " + " ".join(f"{v:+6.2f}" for v in mean)
            + "   " + " ".join(f"{v:6.2f}" for v in rms)
            + "   " + " ".join(f"{v:5.1f}" for v in cover)
        )  # fmt: skip
    print()
    print(f"{'variant':<28} {'centres RMS px':>14}  {'tilted LEDs along px':>20}  "
          f"{'depth left mm':>14}")  # fmt: skip
    for name in results[0]:
        c = np.array([r[name][1][0] for r in results if r[name][1] is not None])
        if not len(c):
            continue
        w = 1.0 / c[:, 3] ** 2  # the sessions' depths, weighted by their variance
        depth, depth_std = float(np.sum(w * c[:, 2]) / w.sum()), float(1 / np.sqrt(w.sum()))
        print(
            f"{name:<28} {np.mean(c[:, 0]):>14.4f}  {np.mean(c[:, 1]):>+20.4f}  "
            f"{depth:>+8.4f} +- {depth_std:.4f}"
        )


BINS = (("view angle", 3, (0, 10, 20, 30, 90), "deg"),
        ("distance from the image centre", 4, (0, 400, 800, 1200, 4000), "px"))  # fmt: skip


def _residuals(results: list[dict]) -> None:
    """Mean detected minus true centre per bin of view angle and of image position, with its
    standard error: du, dv and the component along the emitting centre's image motion."""
    for name in results[0]:
        if results[0][name][1] is None:
            continue
        leds = np.concatenate([r[name][1][1] for r in results])
        print(f"\n{name}: detected minus true LED centre, px (mean +- its standard error)")
        for label, col, edges, unit in BINS:
            print(f"  {label:<32} {'LEDs':>6}  {'du':>16}  {'dv':>16}  {'along the motion':>16}")
            for lo, hi in zip(edges[:-1], edges[1:]):
                sel = leds[(leds[:, col] >= lo) & (leds[:, col] < hi)]
                if not len(sel):
                    continue
                se = sel[:, :3].std(axis=0) / np.sqrt(len(sel))
                cells = "  ".join(f"{m:+.4f} +- {s:.4f}" for m, s in zip(sel[:, :3].mean(0), se))
                print(f"  {f'{lo:g}-{hi:g} {unit}':<32} {len(sel):>6}  {cells}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=13, help="sessions (default 13)")
    parser.add_argument("--seed", type=int, default=0, help="first demo seed (default 0)")
    parser.add_argument(
        "--undeclared", action="store_true", help="also detect with led_depth not declared"
    )
    args = parser.parse_args(argv)
    options = demo_render_options()
    t0 = time.perf_counter()
    results = [run_seed(args.seed + k, args.undeclared, options) for k in range(args.seeds)]
    print(
        f"lightpen demo's sessions, seeds {args.seed}..{args.seed + args.seeds - 1}: "
        f"{DEFAULT_METHOD} per axis (x, y, z) of the target frame; the renderer's LED depth "
        f"{options.led_depth_mm:g} mm"
    )
    _table(results)
    _residuals(results)
    for seed, name, why in REFUSALS:
        print(f"\nrefused: seed {seed}, {name}: {why[:300]}")
    print(f"({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
