"""Is ``lightpen demo`` as honest from its pixels as from its points, per method? Error / total std.

The demo's session (the paper's experiment on a real pen, seeded as ``lightpen demo --seed K``
seeds it, K = ``--seed``, ``--seed`` + 1, ...) calibrated with the methods ``--methods`` names
(default ml, the default method; ``refine``: ml with ``--refine-target``; two-step, ref8,
pivot; ``all``: the five, as ``lightpen demo`` runs them), the files as given, side by side in
one run on the same sessions:

- **points**: the simulated image points (``lightpen demo --points``: no rendering);
- **pixels**: the frames rendered as the demo renders them (a reflection, hot pixels, 1 % pixel
  non-uniformity, 0.04 px centring jitter, LED centres that move with the view), detected and
  identified, with the rendered LEDs' diameter and apparent depth in the target file
  (``lightpen demo``);
- **exact points** (``--exact``; two-step, ref8 and pivot only): each LED the session saw at
  its exact image point (the real layout and camera, no noise): what the files' errors alone
  (the layout's, the intrinsics') make of the tip, against the method's total std (whose
  image-noise part is then near 0: the declared inputs' part). ml's adequacy test refuses a
  session without noise whose files are off, rightly, so ml is not run on it;
- **pixels, depth not declared** (``--undeclared``): the same images detected with a target
  file that declares the LEDs' diameter but not their apparent depth (``led_depth``), as the
  demo did before the target file had it;
- **pixels' errors as Gaussian** (``--gaussian``): a control. The renderer's truth of the LEDs
  detection found, plus independent Gaussian noise of the detected centres' own std (per image
  axis, over the session): the same sessions, LEDs and noise level as **pixels**, without
  whatever else the detected errors carry (bias, correlation, heteroscedasticity). If the pixel
  path holds something the model lacks, **pixels** differs from this row beyond sampling error;
- **pixels, offsets at the true pose** (``--true-pose``): the detected spot centres with the
  LEDs' image offsets (the disc's perspective offset, the emitting centre's motion) subtracted
  at the true pose with the real layout and camera, instead of at the identification's pose
  with the files' (which a bar nearly on one line turns about its axis by degrees): what the
  offsets' pose costs.

Per variant, method and axis of the target frame: the sessions refused, the axes not reported
(ref8's z), the mean and the RMS of error / total std (0 and 1 if honest; the total std is the
uncertainty budget's: image noise, the declared layout and intrinsics) and the coverage of
tip -/+ 1.96 total std (95 % if honest). With two or more methods, per variant and axis: how
many sessions have 0, 1, ... of the methods out of their 95 % interval together (and how many
would have all out if the methods erred independently), the seeds where all are out, and the
correlation of the methods' error / total std over the sessions. For the rendered
variants also the detected LED centres against the renderer's truth: their RMS error (px), the
mean error of the LEDs seen more than 20 deg off their axis along the image direction in which
their emitting centre moves (px), and the apparent depth the centres still carry (mm, the
least-squares factor of the emitting centres' image motion; the renderer draws 0.02 mm).
The structure of the detected errors (``--structure``): their mean and std per image axis, by
view angle, by distance from the image centre and per LED; the variance of each frame's mean
error over that of independent errors (1 if the LEDs of a frame err independently: above 1 for
a shift common to a frame's LEDs), the same for each LED's mean over a session's frames (above
1 for a bias an LED keeps from frame to frame), and the dispersion of the frames' mean squared
errors (1 if every frame is as noisy: above 1 if some are noisier), each with its standard
error under independent Gaussian errors.

Over N sessions the mean of an honest ratio has a standard error of 1 / sqrt(N) (0.14 at 50),
its RMS a relative one of about 1 / sqrt(2 N) (10 % at 50), a coverage sqrt(0.95 0.05 / N)
(3 % at 50).

Usage::

    .venv/bin/python benchmarks/demo_pixels.py [--seeds 13] [--seed 0] [--render-seed 1]
        [--methods ml|refine|two-step|ref8|pivot|all ...] [--exact] [--undeclared]
        [--gaussian] [--true-pose] [--structure]

``--render-seed R`` renders session K with ``np.random.default_rng([K, R])`` (1: as
``lightpen demo``), another draw of the same sessions' image noise.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
from scipy.spatial.transform import Rotation

from lightpen.calibrate import METHODS, calibrate_target, screen_frames
from lightpen.errors import LightpenError
from lightpen.model.led_image import perspective_offsets
from lightpen.simulate.imperfect import REALISTIC
from lightpen.simulate.render import render_camera, render_session
from lightpen.workflows.simulation import (
    build_session,
    demo_render_options,
    detect_rendered,
    rendered_target,
)

Z95 = 1.959963984540054
TILTED_COS = np.cos(np.deg2rad(20.0))


REFUSALS: list = []  # (seed, variant, why) of every session refused
GAUSSIAN = "pixels' errors as Gaussian"
TRUE_POSE = "pixels, offsets at true pose"
EXACT = "exact points"
METHOD_NAMES = ("ml", "refine", "two-step", "ref8", "pivot")
"""``--methods``' names: ``refine`` is ml with ``--refine-target``, the others :data:`METHODS`'."""
TIP_ONLY = ("two-step", "ref8", "pivot")  # the methods whose x seed 0 puts outside together


def _one(method, camera, target, frames):
    """One method's result on a session's frames, as ``lightpen demo`` runs it (without the
    Cramer-Rao bound, which is not used here)."""
    if method == "refine":
        return calibrate_target(camera, target, [frames]).results[0]
    kept, _ = screen_frames(camera, frames)
    return METHODS[method](camera, target, kept)


def _ratio(camera, target, frames, tip, methods, where=None) -> dict:
    """Per method: error / total std per axis on one session's frames (all NaN where the
    method refused the session, NaN on an axis it does not report)."""
    out = {}
    for m in methods:
        try:
            r = _one(m, camera, target, frames)
        except LightpenError as exc:
            REFUSALS.append((*where, m, str(exc)))
            out[m] = np.full(3, np.nan)
            continue
        total = getattr(r.details, "tip_std_total", None)
        std = np.asarray(r.tip_std if total is None else total, dtype=float)
        ok = np.asarray(r.observable) & np.isfinite(std) & (std > 0)
        out[m] = np.where(ok, (r.tip - tip) / np.where(ok, std, 1.0), np.nan)
    return out


def _exact(session) -> list:
    """The session's frames with each seen LED at its exact image point (the real layout and
    camera, no noise): what the files' errors alone make of the tip (``--exact``)."""
    spec, truth = session.spec, session.truth
    X = np.einsum("kij,nj->kni", truth.rotations, spec.real_leds) + truth.translations[:, None]
    uv = spec.real_camera.project(X)
    frames = []
    for f, points in zip(session.frames, uv, strict=True):
        points = points.copy()
        points[~np.isfinite(f.points[:, 0])] = np.nan
        frames.append(dataclasses.replace(f, points=points))
    return frames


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


def _as_gaussian(rendered, rng) -> list:
    """The identified frames with each found LED at the renderer's truth plus Gaussian noise
    of the session's detected-centre std per image axis (the ``--gaussian`` control)."""
    e = rendered.errors[np.all(np.isfinite(rendered.errors), axis=-1)]
    std = e.std(axis=0)
    index = {name: k for k, name in enumerate(rendered.names)}
    frames = []
    for f in rendered.frames:
        truth = rendered.true_points[index[f.name]]
        noisy = truth + std * rng.standard_normal(truth.shape)
        noisy[~np.isfinite(f.points[:, 0])] = np.nan
        frames.append(dataclasses.replace(f, points=noisy))
    return frames


def _at_true_pose(session, rendered, target, options):
    """The identified frames with the LEDs' image offsets subtracted at the true pose, with the
    real layout and camera, instead of at the identification's (``--true-pose``); their errors
    against the renderer's truth (as ``rendered.errors``) and the turn of each identification
    pose from the true one about the target's x, y, z axes, deg, shape (frames, 3)."""
    spec, truth = session.spec, session.truth
    camera = render_camera(spec.real_camera, options.size)
    index = {name: k for k, name in enumerate(rendered.names)}
    d, h = target.led_diameter_mm, target.led_depth_mm
    frames, errors, turns = [], np.full_like(rendered.errors, np.nan), []
    for f, pose in zip(rendered.frames, rendered.poses, strict=True):
        k = index[f.name]
        applied = perspective_offsets(spec.camera, pose.R, pose.t, target.leds, d, h)
        R, t = truth.rotations[k], truth.translations[k]
        true = perspective_offsets(camera, R, t, spec.real_leds, d, h)
        frames.append(dataclasses.replace(f, points=f.points + applied - true))
        errors[k] = frames[-1].points - rendered.true_points[k]
        turns.append(R.T @ Rotation.from_matrix(pose.R @ R.T).as_rotvec(degrees=True))
    return frames, errors, np.array(turns)


def run_seed(seed: int, args, options) -> dict:
    """Every variant's ratios and centre figures on the demo's session ``seed``."""
    session = build_session("paper-experiment", seed, imperfections=REALISTIC)
    spec, tip = session.spec, session.truth.tip
    methods = args.methods
    ratio = _ratio(spec.camera, spec.target, session.frames, tip, methods, (seed, "points"))
    out = {"points": (ratio, None)}
    if args.exact:
        exact = [m for m in methods if m not in ("ml", "refine")]
        out[EXACT] = (_ratio(spec.camera, spec.target, _exact(session), tip, exact, (seed, EXACT)),
                      None)  # fmt: skip
    target = rendered_target(spec.target, options)
    images = render_session(session, options, np.random.default_rng([seed, args.render_seed]))
    variants = [("pixels", target)]
    if args.undeclared:
        variants.append(("pixels, depth not declared", dataclasses.replace(target, led_depth_mm=0)))
    centre = spec.real_camera.camera_matrix[:2, 2]
    for name, tgt in variants:
        rendered = detect_rendered(session, tgt, options, rendered=images)
        ratio = _ratio(spec.camera, tgt, rendered.frames, tip, methods, (seed, name))
        out[name] = (ratio, _centres(rendered, centre))
        if name == "pixels":
            out[name] += ({"errors": rendered.errors},)
            if args.gaussian:
                frames = _as_gaussian(rendered, np.random.default_rng([seed, args.render_seed, 3]))
                ratio = _ratio(spec.camera, tgt, frames, tip, methods, (seed, GAUSSIAN))
                out[GAUSSIAN] = (ratio, None)
            if args.true_pose:
                frames, errors, turns = _at_true_pose(session, rendered, tgt, options)
                ratio = _ratio(spec.camera, tgt, frames, tip, methods, (seed, TRUE_POSE))
                out[TRUE_POSE] = (ratio, None)
                out[name][2].update(true_errors=errors, turns=turns)
    return out


def _z(results: list[dict], name: str, method: str) -> np.ndarray:
    """Error / total std of ``method`` on variant ``name`` over the sessions, (sessions, 3)."""
    return np.array([r[name][0][method] for r in results]).reshape(-1, 3)


def _ratio_row(z: np.ndarray) -> str:
    """Refused, flagged per axis, then the mean, RMS and coverage per axis over the sessions
    the method calibrated (an axis it did not report: -)."""
    refused = np.all(np.isnan(z), axis=1)
    z = z[~refused]
    ok = np.isfinite(z)
    cells = []
    for stat in (
        lambda v: f"{v.mean():+6.2f}",
        lambda v: f"{np.sqrt(np.mean(v**2)):6.2f}",
        lambda v: f"{100 * np.mean(np.abs(v) <= Z95):5.1f}",
    ):
        cells.append(" ".join(stat(z[ok[:, k], k]) if ok[:, k].any() else "     -"[-6:]
                              for k in range(3)))  # fmt: skip
    flagged = ",".join(str(int(v)) for v in (~ok).sum(axis=0))
    return f"{int(refused.sum()):>7} {flagged:>8}  " + "   ".join(cells)


def _table(results: list[dict], first_seed: int) -> None:
    print(f"{'variant':<28} {'method':<9}{'refused':>7} {'flagged':>8}  "
          f"{'mean error / total std':>20}  {'RMS error / total std':>20}  "
          f"{'coverage %':>17}")  # fmt: skip
    for name in results[0]:
        for m in results[0][name][0]:
            print(f"{name:<28} {m:<9}{_ratio_row(_z(results, name, m))}")
    _joint(results, first_seed)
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


def _joint(results: list[dict], first_seed: int) -> None:
    """Per variant of two or more methods: how many sessions have k methods out of their 95 %
    interval on an axis together (over the sessions where every method reports that axis),
    beside the count of all out if the methods erred independently, and the correlation of
    the methods' error / total std over the sessions, per axis (a method that reports the
    axis in no session, ref8's z, is left out of its counts)."""
    for name in results[0]:
        ms = list(results[0][name][0])
        if len(ms) < 2:
            continue
        z = np.stack([_z(results, name, m) for m in ms], axis=1)  # (sessions, methods, 3)
        print(f"\n{name}: methods out of their 95 % interval together ({', '.join(ms)})")
        print(f"  {'axis':<5}{'sessions':>9}  " + " ".join(f"{f'{k} out':>6}" for k in
              range(len(ms) + 1)) + "  all out if independent")  # fmt: skip
        for k, axis in enumerate("xyz"):
            some = np.any(np.isfinite(z[:, :, k]), axis=0)  # the methods that report the axis
            seen = np.all(np.isfinite(z[:, some, k]), axis=1) & some.any()
            if not seen.any():
                continue
            out = np.abs(z[seen][:, some, k]) > Z95
            counts = np.bincount(out.sum(axis=1), minlength=len(ms) + 1)
            independent = seen.sum() * np.prod(out.mean(axis=0))
            seeds = first_seed + np.flatnonzero(seen)[np.all(out, axis=1)]
            listed = ", ".join(map(str, seeds)) or "-"
            print(f"  {axis:<5}{seen.sum():>9}  " + " ".join(f"{c:>6d}" for c in counts)
                  + f"  {independent:>22.2f}   all out: seeds {listed}")  # fmt: skip
        for k, axis in enumerate("xyz"):
            print(f"  correlation of error / total std, {axis}: " + _correlation(z[:, :, k], ms))


def _correlation(z: np.ndarray, ms: list) -> str:
    """The pairwise correlations of the columns of ``z`` (sessions, methods) over the sessions
    where both are finite, as "a/b r" pairs."""
    pairs = []
    for i in range(len(ms)):
        for j in range(i + 1, len(ms)):
            ok = np.isfinite(z[:, i]) & np.isfinite(z[:, j])
            if ok.sum() > 2:
                r = np.corrcoef(z[ok, i], z[ok, j])[0, 1]
                pairs.append(f"{ms[i]}/{ms[j]} {r:+.2f}")
    return ", ".join(pairs) or "-"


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


GROSS_PX = 1.0  # an error beyond this is a misidentified LED, not centring


def _without_gross(errors: np.ndarray) -> np.ndarray:
    """``errors`` (K, N, 2) with every frame that has an error over GROSS_PX set to NaN."""
    out = errors.copy()
    out[np.nanmax(np.abs(np.nan_to_num(errors)), axis=(1, 2)) > GROSS_PX] = np.nan
    return out


def _ratio_stat(values: list) -> str:
    """Mean of per-item statistics that are 1 on average for independent Gaussian errors, with
    the standard error of that mean (from their own scatter)."""
    v = np.asarray(values, dtype=float)
    return f"{v.mean():.3f} +- {v.std() / np.sqrt(len(v)):.3f}"


def _structure(results: list[dict]) -> None:
    """The detected errors' structure (the pixels variant): see the module notes."""
    errors = [_without_gross(r["pixels"][2]["errors"]) for r in results]
    gross = sum(int(np.sum(np.isnan(a[..., 0]) & np.isfinite(r["pixels"][2]["errors"][..., 0])))
                for a, r in zip(errors, results))  # fmt: skip
    leds = np.concatenate([r["pixels"][1][1] for r in results])
    leds = leds[np.all(np.abs(leds[:, :2]) <= GROSS_PX, axis=1)]
    e = leds[:, :2]
    mean = e.mean(axis=0)
    var = e.var(axis=0)
    print(f"\npixels: structure of the detected minus true LED centres, px; {gross} LEDs in frames "
          f"with an error over {GROSS_PX:g} px (misidentified) left out")  # fmt: skip
    se = np.sqrt(var / len(e))
    print(f"  {len(e)} LEDs: mean du, dv {mean[0]:+.4f} +- {se[0]:.4f}, {mean[1]:+.4f} +- "
          f"{se[1]:.4f}; std {np.sqrt(var[0]):.4f}, {np.sqrt(var[1]):.4f}")  # fmt: skip
    frames, persist, spread = _correlations(errors, mean, var)
    print("  (1 +- its standard error if the errors are independent and alike)")
    print(f"  a frame's mean error, its variance / independent LEDs'   du {_ratio_stat(frames[0])}"
          f"   dv {_ratio_stat(frames[1])}")  # fmt: skip
    print(f"  an LED's mean over a session, the same                   du {_ratio_stat(persist[0])}"
          f"   dv {_ratio_stat(persist[1])}")  # fmt: skip
    print(f"  the frames' mean squared errors, their dispersion        {_ratio_stat(spread)}")
    if "turns" in results[0]["pixels"][2]:
        _true_pose_structure(results)
    _std_table(leds, errors)


def _true_pose_structure(results: list[dict]) -> None:
    """The identification poses' turn from the truth and the errors with the offsets subtracted
    at the true pose (``--true-pose``)."""
    turns = np.concatenate([r["pixels"][2]["turns"] for r in results])
    rms = np.sqrt(np.mean(turns**2, axis=0))
    print(f"  the identification's pose turned from the true one, RMS deg about the target's "
          f"x {rms[0]:.3f}, y {rms[1]:.3f}, z {rms[2]:.3f}")  # fmt: skip
    errors = [_without_gross(r["pixels"][2]["true_errors"]) for r in results]
    e = np.concatenate([x[np.all(np.isfinite(x), axis=-1)] for x in errors])
    mean, var = e.mean(axis=0), e.var(axis=0)
    frames, _, _ = _correlations(errors, mean, var)
    print(f"  offsets at the true pose: mean du, dv {mean[0]:+.4f}, {mean[1]:+.4f}; std "
          f"{np.sqrt(var[0]):.4f}, {np.sqrt(var[1]):.4f}")  # fmt: skip
    print(f"  offsets at the true pose: a frame's mean error, as above  du {_ratio_stat(frames[0])}"
          f"   dv {_ratio_stat(frames[1])}")  # fmt: skip


def _correlations(errors: list, mean: np.ndarray, var: np.ndarray):
    """Per frame (du, dv) and per LED and session (du, dv): the squared mean error over the
    variance of a mean of independent errors; per frame: the mean squared error's dispersion
    (each 1 on average for independent Gaussian errors of one variance)."""
    frames, persist, spread = ([], []), ([], []), []
    for err in errors:
        found = np.all(np.isfinite(err), axis=-1)
        d = np.where(found[..., None], err - mean, 0.0)
        n = found.sum(axis=1)  # LEDs per frame
        for k in np.flatnonzero(n >= 2):
            m = d[k].sum(axis=0) / n[k]
            for a in (0, 1):
                frames[a].append(m[a] ** 2 / (var[a] / n[k]))
            spread.append((np.sum(d[k] ** 2 / var) / (2 * n[k]) - 1) ** 2 * n[k])
        c = found.sum(axis=0)  # frames per LED
        for i in np.flatnonzero(c >= 2):
            m = d[:, i].sum(axis=0) / c[i]
            for a in (0, 1):
                persist[a].append(m[a] ** 2 / (var[a] / c[i]))
    return frames, persist, spread


def _std_table(leds: np.ndarray, errors: list) -> None:
    """The detected errors' std by view angle, by image position and per LED (with its mean)."""
    e = leds[:, :2]
    print(f"  {'std by':<32} {'LEDs':>6}  {'du':>7}  {'dv':>7}")
    for label, col, edges, unit in BINS:
        for lo, hi in zip(edges[:-1], edges[1:]):
            sel = e[(leds[:, col] >= lo) & (leds[:, col] < hi)]
            if len(sel):
                sd = sel.std(axis=0)
                print(f"  {f'{label.split()[0]} {lo:g}-{hi:g} {unit}':<32} {len(sel):>6}  "
                      f"{sd[0]:.4f}   {sd[1]:.4f}")  # fmt: skip
    per_led = np.concatenate([err for err in errors], axis=0)  # (frames, N, 2)
    for i in range(per_led.shape[1]):
        x = per_led[:, i][np.all(np.isfinite(per_led[:, i]), axis=-1)]
        if len(x):
            m, sd = x.mean(axis=0), x.std(axis=0)
            print(f"  {f'LED {i + 1}':<32} {len(x):>6}  {sd[0]:.4f}   {sd[1]:.4f}   mean "
                  f"{m[0]:+.4f}, {m[1]:+.4f} (+- {sd.mean() / np.sqrt(len(x)):.4f})")  # fmt: skip


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=13, help="sessions (default 13)")
    parser.add_argument("--seed", type=int, default=0, help="first demo seed (default 0)")
    parser.add_argument(
        "--render-seed", type=int, default=1, help="the renderer's second seed (default 1)"
    )
    parser.add_argument(
        "--methods",
        nargs="+",
        default=["ml"],
        choices=(*METHOD_NAMES, "all"),
        help="methods to run (default ml; refine: ml --refine-target; all: every one)",
    )
    parser.add_argument(
        "--exact",
        action="store_true",
        help="also the exact image points (no noise): the files' errors alone (not ml's)",
    )
    parser.add_argument(
        "--undeclared", action="store_true", help="also detect with led_depth not declared"
    )
    parser.add_argument(
        "--gaussian", action="store_true", help="also the pixels' errors as Gaussian (control)"
    )
    parser.add_argument(
        "--true-pose", action="store_true", help="also the offsets subtracted at the true pose"
    )
    parser.add_argument(
        "--structure", action="store_true", help="also the detected errors' structure"
    )
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error(f"--seeds must be at least 1, got {args.seeds}")
    if "all" in args.methods:
        args.methods = list(METHOD_NAMES)
    args.methods = [m for m in METHOD_NAMES if m in args.methods]
    options = demo_render_options()
    t0 = time.perf_counter()
    results = []
    for k in range(args.seeds):
        results.append(run_seed(args.seed + k, args, options))
        print(f"seed {args.seed + k} done ({time.perf_counter() - t0:.0f} s)", flush=True)
    print(
        f"lightpen demo's sessions, seeds {args.seed}..{args.seed + args.seeds - 1}, rendered "
        f"with seeds [K, {args.render_seed}]: {', '.join(args.methods)} per axis (x, y, z) of the "
        f"target frame; the renderer's LED depth {options.led_depth_mm:g} mm"
    )
    _table(results, args.seed)
    _residuals(results)
    if args.structure:
        _structure(results)
    for seed, name, method, why in REFUSALS:
        print(f"\nrefused: seed {seed}, {name}, {method}: {why[:300]}")
    print(f"({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
