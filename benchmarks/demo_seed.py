"""What puts one ``lightpen demo`` session's tip where it is: refitted on the simulator's truth.

``lightpen demo --seed K`` (K = ``--seed``, default 0: what a new user sees first) calibrates
a real pen's session (the paper's experiment, its LEDs 0.02 mm off the target file and its
intrinsics off by a calibration's error, both declared) with every method. Here the same
session is refitted, per method (ml, ``--refine-target``, two-step, ref8, pivot), with one of
its inputs replaced by the simulator's truth, to find what moves each tip:

- **as given**: the demo's frames (``--source pixels``: rendered, detected and identified as
  ``lightpen demo`` does; ``points``: the simulated image points, ``lightpen demo --points``)
  with the files;
- **true camera**: the real camera in place of the camera file (its declared
  ``intrinsics_std`` kept);
- **true layout**: the real LED layout in place of the target file's (its declared
  ``led_std`` kept); two-step and ref8 read a planar layout, so they get its in-plane part
  (**true in-plane layout**) and keep the file's heights;
- **exact points from ...**: the frames' LEDs at their exact image points (no noise, the LEDs
  each frame saw) made of a layout and camera that are the file's but for one part, which is
  the real pen's: everything (**the real pen**), the layout, its in-plane part, its heights,
  the camera, one LED. Fitted with the files, each gives what that part of the real pen
  alone does to the tip (its error, against the method's std from that source: the budget's
  item, or its total);
- **pixels, offsets at the true pose** (``--source pixels``): the detected centres with the
  LEDs' image offsets (the disc's perspective, the emitting centre's 0.02 mm motion with the
  view) subtracted at the true pose with the real layout and camera, as
  ``benchmarks/demo_pixels.py --true-pose`` does;
- **leave one frame out**: the tip without each frame in turn: the largest change over the
  method's std and the frame, and error / std without that frame.

The layout's draw itself: its squared Mahalanobis length under the declared ``led_std`` (a
chi-square with 3N - 7 degrees of freedom if drawn as declared, the similarity being no error
of the file) and its part along each method's own response (the ``exact points from the
real layout`` row over the method's layout std: standard normal under the declared prior).

Usage::

    .venv/bin/python benchmarks/demo_seed.py [--seed 0] [--source pixels|points]
        [--methods ml refine two-step ref8 pivot] [--no-leave-out]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # demo_pixels' helpers

from demo_pixels import METHOD_NAMES, Z95, _at_true_pose, _one  # noqa: E402
from lightpen.errors import LightpenError  # noqa: E402
from lightpen.simulate.imperfect import REALISTIC  # noqa: E402
from lightpen.stats import chi2_sf  # noqa: E402
from lightpen.workflows.simulation import (  # noqa: E402
    build_session,
    demo_render_options,
    detect_rendered,
    rendered_target,
)

PLANAR = ("two-step", "ref8")  # methods that read the file's plane only
NOISE_ALONE = "the file's pen, the session's noise"


def _std(r) -> np.ndarray:
    total = getattr(r.details, "tip_std_total", None)
    return np.asarray(r.tip_std if total is None else total, dtype=float)


def _budget(r) -> dict:
    """The result's budget: source -> tip std per axis, mm (empty without one)."""
    return {b["source"]: np.asarray(b["tip_std"], float) for b in r.details.get("budget") or []}


def _images(frames, truth, leds, camera) -> np.ndarray:
    """The exact image points (K, N, 2) of ``leds`` through ``camera`` in the true pose of
    each of ``frames`` (by name), NaN where the frame did not see the LED."""
    index = {n: k for k, n in enumerate(truth.names)}
    out = []
    for f in frames:
        k = index[f.name]
        points = camera.project((leds @ truth.rotations[k].T + truth.translations[k])[None])[0]
        points[~np.isfinite(f.points[:, 0])] = np.nan
        out.append(points)
    return np.array(out)


def _part_rows(spec, truth, frames) -> list:
    """(label, camera, target, frames) of the rows that keep the session's noise and put one
    part of the real pen into its images: each frame's points less the real pen's exact
    image plus that of a pen that is the files' but for the part (the file's pen: the noise
    alone), and the real pen's exact points without noise."""
    file_leds, real = spec.target.leds, spec.real_leds
    in_plane = np.column_stack([real[:, :2], file_leds[:, 2]])
    heights = np.column_stack([file_leds[:, :2], real[:, 2]])
    parts = [
        (NOISE_ALONE, file_leds, spec.camera),
        ("the noise, the real layout", real, spec.camera),
        ("the noise, its in-plane part", in_plane, spec.camera),
        ("the noise, its heights", heights, spec.camera),
        ("the noise, the real camera", file_leds, spec.real_camera),
    ]
    for i in range(len(file_leds)):
        one = file_leds.copy()
        one[i] = real[i]
        parts.append((f"the noise, LED {i + 1} alone", one, spec.camera))
    pen = _images(frames, truth, real, spec.real_camera)
    rows = []
    for label, leds, camera in parts:
        moved = _images(frames, truth, leds, camera) - pen
        shifted = [dataclasses.replace(f, points=f.points + d) for f, d in zip(frames, moved)]
        rows.append((label, spec.camera, spec.target, shifted))
    exact = [dataclasses.replace(f, points=p) for f, p in zip(frames, pen)]
    rows.append(("the real pen, no noise", spec.camera, spec.target, exact))
    return rows


def _rows(session, target, frames, args, extra) -> list:
    """Every refit's (label, camera, target, frames) for one session."""
    spec = session.spec
    true_camera = dataclasses.replace(spec.real_camera, intrinsics_std=spec.camera.intrinsics_std)
    real, file_z = spec.real_leds, spec.target.leds[:, 2]
    rows = [
        ("as given", spec.camera, target, frames),
        ("true camera", true_camera, target, frames),
        ("true layout", spec.camera, dataclasses.replace(target, leds=real), frames),
        ("true in-plane layout", spec.camera,
         dataclasses.replace(target, leds=np.column_stack([real[:, :2], file_z])), frames),
    ]  # fmt: skip
    rows += extra
    rows += _part_rows(spec, session.truth, frames)
    return rows


def _line(label, r, tip) -> str:
    err, std = r.tip - tip, _std(r)
    z = err / std
    out = " ".join("OUT" if abs(v) > Z95 else "in" for v in z[np.isfinite(z)])
    return (f"  {label:<36} error {_vec(err, 4)} mm, std {_vec(std, 4)}, error/std "
            f"{_vec(z, 2)} ({out}), {len(r.frames_used)} frames")  # fmt: skip


def _vec(v, d) -> str:
    return "(" + ", ".join("-" if not np.isfinite(x) else f"{x:+.{d}f}" for x in v) + ")"


def _part_std(label: str, given) -> tuple[str, np.ndarray | None]:
    """The source a part row puts in and its std in the method's budget as given; the total
    for ml (which fits the layout and the intrinsics with the images: its budget's items are
    what the images leave of them, not what the file's error moves) and for a method without
    a budget."""
    budget = _budget(given)
    if given.method == "ml" or not budget:
        return "total", _std(given)
    if "camera" in label:
        source = "camera intrinsics"
    elif "pen" in label:
        parts = [v for k, v in budget.items() if k in ("LED layout", "camera intrinsics")]
        return "layout and intrinsics", np.sqrt(sum(v**2 for v in parts)) if parts else None
    else:
        source = "LED layout"
    return source, budget.get(source)


def _part(label, r, tip, given, noise_alone) -> str:
    """What the row's part of the real pen moves the tip by (its error less the noise alone's;
    for the real pen's exact points, its error), mm, and that over its std in the budget as
    given ("" where the result as given, or the noise alone's, is missing)."""
    base = tip if "no noise" in label else getattr(noise_alone, "tip", None)
    if given is None or base is None:
        return ""
    move = r.tip - base
    source, std = _part_std(label, given)
    text = f"  {'':<36} its part moves the tip {_vec(move, 4)} mm"
    if std is not None:
        text += f": {_vec(move / std, 2)} its {source} std as given"
    return text


def refit(method, rows, tip) -> object:
    """Print each row's refit of ``method``; return its result as given (or None)."""
    print(f"\n{method}")
    given, noise_alone = None, None
    for label, camera, target, frames in rows:
        if method in PLANAR and label == "true layout":
            continue
        if method not in PLANAR and label == "true in-plane layout":
            continue
        try:
            r = _one(method, camera, target, frames)
        except LightpenError as exc:
            print(f"  {label:<36} refused: {str(exc)[:160]}")
            continue
        print(_line(label, r, tip))
        if label == "as given":
            given = r
            for source, std in _budget(r).items():
                print(f"  {'':<36} its budget: {source:<24} {_vec(std, 4)} mm")
        elif label == NOISE_ALONE:
            noise_alone = r
        elif label.startswith("the "):
            part = _part(label, r, tip, given, noise_alone)
            if part:
                print(part)
    return given


def leave_one_out(method, camera, target, frames, given, tip) -> None:
    """The largest change of the tip, over the method's std, when one frame is left out."""
    if given is None:
        return
    std = _std(given)
    worst, worst_name, worst_r = np.zeros(3), [""] * 3, [None] * 3
    for k, f in enumerate(frames):
        try:
            r = _one(method, camera, target, frames[:k] + frames[k + 1 :])
        except LightpenError:
            continue
        move = np.abs(r.tip - given.tip) / std
        for a in range(3):
            if np.isfinite(move[a]) and move[a] > worst[a]:
                worst[a], worst_name[a], worst_r[a] = move[a], f.name, r
    for a, axis in enumerate("xyz"):
        if worst_r[a] is None:
            continue
        z = (worst_r[a].tip[a] - tip[a]) / _std(worst_r[a])[a]
        print(f"  leave one frame out, {axis}: the largest move {worst[a]:.2f} std (without "
              f"{worst_name[a]}), then error/std {z:+.2f}")  # fmt: skip


def layout_draw(spec) -> None:
    """The real layout's error under the declared led_std: its chi-square, per LED."""
    e = spec.real_leds - spec.target.leds
    std = np.broadcast_to(np.asarray(spec.target.led_std, float), e.shape)
    chi2, dof = float(np.sum((e / std) ** 2)), e.size - 7
    print(f"the real layout's error: {e.size} coordinates, chi-square {chi2:.1f} on {dof} degrees "
          f"of freedom under the declared led_std (P = {chi2_sf(chi2, dof):.2f})")  # fmt: skip
    for i, row in enumerate(e):
        print(f"  LED {i + 1}: {_vec(row * 1000, 1)} um")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=0, help="the demo's seed (default 0)")
    ap.add_argument("--source", choices=("pixels", "points"), default="pixels")
    ap.add_argument("--methods", nargs="+", default=list(METHOD_NAMES), choices=METHOD_NAMES)
    ap.add_argument("--no-leave-out", action="store_true", help="skip leaving frames out")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    session = build_session("paper-experiment", a.seed, imperfections=REALISTIC)
    spec, truth = session.spec, session.truth
    target, frames, extra = spec.target, session.frames, []
    if a.source == "pixels":
        options = demo_render_options()
        target = rendered_target(spec.target, options)
        rendered = detect_rendered(session, target, options, [a.seed, 1])
        frames = rendered.frames
        true_pose = _at_true_pose(session, rendered, target, options)[0]
        extra = [("pixels, offsets at the true pose", spec.camera, target, true_pose)]
    print(f"lightpen demo --seed {a.seed}{' --points' if a.source == 'points' else ''}: "
          f"{len(frames)} frames; true tip {_vec(truth.tip, 4)} mm; error / std per axis of "
          f"the target frame (std: the method's total)")  # fmt: skip
    layout_draw(spec)
    rows = _rows(session, target, frames, a, extra)
    for m in a.methods:
        given = refit(m, rows, truth.tip)
        if not a.no_leave_out:
            leave_one_out(m, spec.camera, target, frames, given, truth.tip)
    print(f"({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
