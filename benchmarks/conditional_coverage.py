"""Is a method's 95 % interval honest at one session's own poses? Its noise redrawn, poses kept.

A user has one session: its poses are fixed, and what is random for them is the centring noise
and the declared inputs (the layout and the camera as they really are, within their files'
``led_std`` and ``intrinsics_std``). This takes one session of a setup of
``method_honesty.py`` (``demo``: the session ``lightpen demo --points --seed K`` calibrates;
``far``, ``experiment``, ``cross``, ``experiment-layout``, ``experiment-camera``: that setup's scene
drawn from ``default_rng(K)``), keeps its
poses (each frame's rotation, the tip, the pivot) and the LEDs it saw, and redraws N times:

- ``centring``: the centring noise only (the session's real layout and camera kept): the spread
  of the tip over the redraws against the method's image-noise std (``tip_std``);
- ``inputs``: the real layout and camera only (off the files by the setup's errors, drawn as
  ``lightpen simulate --realistic`` draws them), the session's own centring noise kept: the
  spread against the budget's declared-input part (total minus image noise, in quadrature);
- ``both``: both redrawn: the conditional coverage, what a user's interval must hold;
- ``unconditional``: N sessions of the setup with everything redrawn, poses too (beside it).

Printed per mode, method and axis of the target frame: the coverage of tip -/+ 1.96 total std
(and of ml's ``tip_interval95``), the mean and the RMS of error / total std, the spread of the
error (its std over the redraws) over the mean reported std of the part redrawn, the share of
redraws whose |error| / total std is at least the session's own (how far in the tail the
session's own draw is), and the sessions refused. Over N redraws a coverage has a sampling
error of sqrt(0.95 * 0.05 / N) (1.5 % at 200), an RMS ratio about 1 / sqrt(2 N) (5 %), a mean
error / std 1 / sqrt(N) (0.07).

Usage::

    .venv/bin/python benchmarks/conditional_coverage.py [--setup demo] [--seed 5] [--redraws 200]
        [--mode centring --mode inputs --mode both --mode unconditional] [--methods ml ...]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
import warnings

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from lightpen.calibrate import METHODS  # noqa: E402
from lightpen.errors import LightpenError  # noqa: E402
from lightpen.observations import Frame  # noqa: E402
from lightpen.simulate import simulate_session  # noqa: E402
from lightpen.simulate.imperfect import REALISTIC, imperfect_files  # noqa: E402
from method_honesty import CAMERA_ONLY, LAYOUT_ONLY, SETUPS  # noqa: E402

Z95 = 1.959963984540054
MODES = ("centring", "inputs", "both", "unconditional")
IMPERFECTIONS = {
    "demo": REALISTIC,
    "experiment": REALISTIC,
    "far": REALISTIC,
    "cross": REALISTIC,
    "experiment-layout": LAYOUT_ONLY,
    "experiment-camera": CAMERA_ONLY,
}
"""The real pen's errors each setup of ``method_honesty.py`` draws (the files declare them)."""


def session_of(setup: str, seed: int):
    """The setup's session at ``seed`` (``default_rng(seed)`` draws scene, pen and noise, as
    ``lightpen demo --seed`` draws the demo's), and the file's nominal target and camera."""
    rng = np.random.default_rng(seed)
    spec = SETUPS[setup][1](rng)
    return simulate_session(spec, rng)


def redraw(session, rng, centring: bool, inputs: bool, imperfections=REALISTIC) -> list:
    """The session's frames at its own poses with the centring noise and/or the real pen redrawn.

    Parameters
    ----------
    session : lightpen.simulate.Session
    rng : numpy.random.Generator
    centring : bool
        Draw new centring noise (else keep the session's own, frame by frame).
    inputs : bool
        Draw a new real layout and camera off the files (else keep the session's).
    imperfections : lightpen.simulate.imperfect.Imperfections
        The real pen's errors the setup draws (the files' declared std).

    Returns
    -------
    list of Frame
        The LEDs the session saw, and only those.
    """
    spec, t = session.spec, session.truth
    points = t.points
    if inputs:
        nominal = dataclasses.replace(spec.target, led_std=None)
        _, _, leds, cam = imperfect_files(nominal, spec.camera, imperfections, rng)
        P = np.einsum("kij,nj->kni", t.rotations, leds) + t.translations[:, None, :]
        points = np.where(np.isfinite(points), cam.project(P), np.nan)
    own = np.array([f.points for f in session.frames]) - t.points
    noise = spec.pixel_noise * rng.standard_normal(points.shape) if centring else own
    return [Frame(f.name, points[k] + noise[k], f.group) for k, f in enumerate(session.frames)]


def _stds(r) -> tuple:
    """The result's total std, image-noise std and ml's profile interval (or None)."""
    total = getattr(r.details, "tip_std_total", None)
    total = np.asarray(r.tip_std if total is None else total, dtype=float)
    ok = np.asarray(r.observable) & np.isfinite(total) & (total > 0)
    total = np.where(ok, total, np.nan)
    noise = np.where(ok, np.asarray(r.tip_std, dtype=float), np.nan)
    iv = getattr(r.details, "tip_interval95", None)
    return total, noise, None if iv is None else np.asarray(iv, dtype=float)


def run_mode(session, mode: str, methods, n: int, seed: int, setup: str) -> dict:
    """Per method: the errors, total std, image-noise std, profile-interval hits, refusals."""
    out = {m: {"err": [], "total": [], "noise": [], "in_iv": [], "refused": 0} for m in methods}
    children = np.random.SeedSequence([seed, MODES.index(mode)]).spawn(n)
    for child in children:
        rng = np.random.default_rng(child)
        if mode == "unconditional":
            s = simulate_session(SETUPS[setup][1](rng), rng)
            frames, spec, tip = s.frames, s.spec, s.truth.tip
        else:
            centring, inputs = mode in ("centring", "both"), mode in ("inputs", "both")
            frames = redraw(session, rng, centring, inputs, IMPERFECTIONS[setup])
            spec, tip = session.spec, session.truth.tip
        for m in methods:
            rec = out[m]
            try:
                r = METHODS[m](spec.camera, spec.target, frames)
            except LightpenError:
                rec["refused"] += 1
                continue
            total, noise, iv = _stds(r)
            rec["err"].append(r.tip - tip)
            rec["total"].append(total)
            rec["noise"].append(noise)
            hit = np.full(3, np.nan) if iv is None else (iv[:, 0] <= tip) & (tip <= iv[:, 1])
            rec["in_iv"].append(hit.astype(float))
    return out


def _fmt(v, d=2) -> str:
    return ", ".join("-" if not np.isfinite(x) else f"{x:.{d}f}" for x in v)


def _row(mode: str, m: str, rec: dict, own: np.ndarray) -> str:
    with warnings.catch_warnings():  # (an axis a method never reports: "-")
        warnings.simplefilter("ignore", RuntimeWarning)
        return _row_figures(mode, m, rec, own)


def _row_figures(mode: str, m: str, rec: dict, own: np.ndarray) -> str:
    e, tot, noi = (np.array(rec[k]).reshape(-1, 3) for k in ("err", "total", "noise"))
    if not len(e):
        return f"{mode:<14}{m:<10}(all {rec['refused']} refused)"
    z = e / tot
    cover = 100 * np.nanmean(np.where(np.isfinite(z), np.abs(z) <= Z95, np.nan), axis=0)
    in_iv = 100 * np.nanmean(np.array(rec["in_iv"]), axis=0) if m == "ml" else [np.nan] * 3
    if mode == "centring":
        part = np.sqrt(np.nanmean(noi**2, axis=0))
    elif mode == "inputs":
        part = np.sqrt(np.clip(np.nanmean(tot**2 - noi**2, axis=0), 0.0, None))
    else:
        part = np.sqrt(np.nanmean(tot**2, axis=0))
    spread = np.std(e, axis=0, ddof=1) / part if len(e) > 1 else [np.nan] * 3
    beyond = 100 * np.nanmean(np.where(np.isfinite(z), np.abs(z) >= np.abs(own), np.nan), axis=0)
    return (
        f"{mode:<14}{m:<10}{_fmt(cover, 1):<20}{_fmt(in_iv, 1):<20}{_fmt(np.nanmean(z, 0)):<20}"
        f"{_fmt(np.sqrt(np.nanmean(z**2, 0))):<20}{_fmt(spread):<20}{_fmt(beyond, 1):<20}"
        f"{rec['refused']}"
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--setup", default="demo", choices=sorted(IMPERFECTIONS))
    ap.add_argument("--seed", type=int, default=5, help="the session's seed (the demo's --seed)")
    ap.add_argument("--redraws", type=int, default=200, help="redraws per mode")
    ap.add_argument("--mode", action="append", choices=MODES, help="default: all four")
    ap.add_argument("--methods", nargs="+", default=["ml"], choices=sorted(METHODS))
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    session = session_of(a.setup, a.seed)
    print(f"## {a.setup} session, seed {a.seed}: {SETUPS[a.setup][0]}; {a.redraws} redraws a mode")
    print("   its own error / total std (the session as drawn):")
    own = {}
    for m in a.methods:
        try:
            r = METHODS[m](session.spec.camera, session.spec.target, session.frames)
        except LightpenError as exc:
            print(f"   {m:<10}refused: {exc}")
            own[m] = np.full(3, np.nan)
            continue
        own[m] = (r.tip - session.truth.tip) / _stds(r)[0]
        print(f"   {m:<10}{_fmt(own[m])}")
    print(f"{'mode':<14}{'method':<10}{'covered 95 % (x,y,z)':<20}{'tip_interval95':<20}"
          f"{'mean error/std':<20}{'RMS error/std':<20}{'spread/its std':<20}"
          f"{'as far as own, %':<20}refused")  # fmt: skip
    for mode in a.mode or MODES:
        res = run_mode(session, mode, a.methods, a.redraws, a.seed, a.setup)
        for m in a.methods:
            print(_row(mode, m, res[m], own[m]), flush=True)
    print(f"({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
