"""Is each calibration method's reported std honest on a real pen? Error / total std per axis.

Every method is run on the same seeded sessions of each setup. A real pen's setups (the
default) have the LED layout 0.02 mm off the target file and the camera's intrinsics off by a
calibration's error (0.03 % in focal length, 1 px in the principal point), both declared in
the files (``led_std``, ``intrinsics_std``: ``lightpen simulate --realistic``):

- ``experiment``: the paper's experiment (its bar at 1900 mm, 11 + 11 frames, 0.05 px);
- ``cross``: a cross target on a wide-angle lens at 800 mm (15 + 15 frames, 0.1 px);
- ``far``: the paper's bar at 1900 mm with 0.15 px centring noise and 8 % of the LEDs missing;
- ``demo`` (asked for with ``--setup demo``): the sessions ``lightpen demo --points --seed K``
  calibrates, K = ``--seed``, ``--seed`` + 1, ...: the experiment's, seeded as the demo seeds
  them (is the demo's first run typical?);
- ``experiment-layout``, ``experiment-camera``: the experiment with only the layout, or only
  the intrinsics, off their files (each declared): which of a real pen's errors a method's
  budget misses.

The clean presets (``paper-experiment``, ``paper-simulation``: the files exact) can be asked
for with ``--setup``. Per setup and method, side by side in one run:

- **total**: the RMS of error / total std per axis of the target frame (1.0 if honest; the
  total std is the method's uncertainty budget summed: image noise and the declared inputs)
  and the coverage of tip -/+ 1.96 total std (95 % if honest);
- **image noise only**: the same RMS with the image-noise std alone (``tip_std``), what two-step,
  ref8 and pivot reported before they propagated the declared inputs;
- how many sessions the method refused, how many flagged an axis not observable (no std), the
  worst |error| / total std and the share beyond 3 total std;
- **tip_interval95 covered**: for ml, the share of sessions whose truth is inside its
  ``tip_interval95`` per axis (the profile likelihood's interval, asymmetric where the fit is
  not linear: the 95 % interval the report and the JSON give); "-" for the other methods.

The RMS of a ratio over N Gaussian errors has a relative sampling error of about 1 / sqrt(2 N)
(5 % at N = 200); a coverage has sqrt(0.95 * 0.05 / N) (1.5 % at N = 200).

Usage::

    .venv/bin/python benchmarks/method_honesty.py [--sessions 200] [--seed 0]
        [--setup experiment --setup cross --setup far] [--methods ml two-step ref8 pivot]
        [--mc-draws 0 100]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # tip_calibration's cross

import lightpen.calibrate.pnp_pivot as pnp_pivot  # noqa: E402
import lightpen.calibrate.ref8 as ref8  # noqa: E402
import lightpen.calibrate.two_step as two_step  # noqa: E402
from lightpen.calibrate import METHODS  # noqa: E402
from lightpen.calibrate.adequacy import MAX_NOISE_PX  # noqa: E402
from lightpen.calibrate.ml.adequacy import check_session  # noqa: E402
from lightpen.errors import LightpenError  # noqa: E402
from lightpen.simulate import preset, simulate_session  # noqa: E402
from lightpen.simulate.imperfect import REALISTIC, imperfect_spec  # noqa: E402
from tip_calibration import _wide_cross  # noqa: E402

Z95 = 1.959963984540054


LAYOUT_ONLY = dataclasses.replace(REALISTIC, focal_error=0.0, centre_error_px=0.0)
CAMERA_ONLY = dataclasses.replace(REALISTIC, led_error_mm=0.0, led_height_error_mm=0.0)


def _real(base, imperfections=REALISTIC, **changes):
    """A setup's scene maker: ``base`` (rng -> SceneSpec) with ``changes``, on a real pen."""

    def make(rng):
        spec = dataclasses.replace(base(rng), **changes)
        return imperfect_spec(spec, imperfections, rng)

    return make


def _experiment(rng):
    return preset("paper-experiment", rng)


SETUPS = {
    "experiment": (
        "the paper's experiment (1900 mm, 0.05 px), real pen", _real(_experiment)
    ),
    "cross": ("cross target, wide-angle lens at 800 mm (0.1 px), real pen", _real(_wide_cross)),
    "far": (
        "the paper's bar at 1900 mm, 0.15 px, 8 % of LEDs missing, real pen",
        _real(_experiment, pixel_noise=0.15, drop_prob=0.08),
    ),
    "demo": ("lightpen demo --points --seed K, K = 0, 1, ...: the experiment, real pen",
             _real(_experiment)),
    "experiment-layout": ("the experiment, the layout off (declared), the camera exact",
                          _real(_experiment, imperfections=LAYOUT_ONLY)),
    "experiment-camera": ("the experiment, the intrinsics off (declared), the layout exact",
                          _real(_experiment, imperfections=CAMERA_ONLY)),
    "paper-experiment": ("the paper's experiment, files exact", _experiment),
    "paper-simulation": (
        "the paper's simulation, files exact", lambda rng: preset("paper-simulation", rng)
    ),
}  # fmt: skip
DEFAULT_SETUPS = ("experiment", "cross", "far")
BY_SEED = ("demo",)
"""Setups whose session K is drawn from ``numpy.random.default_rng(K)`` (``--seed`` + K), as
``lightpen demo --seed K`` draws it (:func:`lightpen.workflows.simulation.build_session`)."""


def _judged_once():
    """The adequacy test of a session, run once for the three methods that each run it on the
    same frames (:func:`lightpen.calibrate.ml.adequacy.check_session` is a pure function of
    them): saves its time, changes no result."""
    last: list = []  # [(camera, target, frames, max_noise), evidence, error]

    def check(camera, target, frames, max_noise_px=MAX_NOISE_PX):
        key = (camera, target, frames, max_noise_px)
        if (
            not last
            or any(a is not b for a, b in zip(last[0][:3], key[:3]))
            or (last[0][3] != max_noise_px)
        ):
            last[:] = [key, None, None]
            try:
                last[1] = check_session(camera, target, frames, max_noise_px)
            except LightpenError as exc:
                last[2] = exc
        if last[2] is not None:
            raise last[2]
        return last[1]

    return check


def _variants(methods, mc_draws) -> dict:
    """Row label -> (method, options): each of two-step and ref8 once per ``mc_draws`` value
    (the draws of :mod:`lightpen.calibrate.monte_carlo`; 0: the linear law), "m (B=k)"; the
    others (and two-step, ref8 without ``mc_draws``) as ``calibrate`` runs them."""
    out: dict = {}
    for m in methods:
        if mc_draws and m in ("two-step", "ref8"):
            for b in mc_draws:
                out[f"{m} (B={b})"] = (m, two_step.TwoStepOptions(mc_draws=b))
        else:
            out[m] = (m, None)
    return out


def run_setup(make, methods, n: int, seed, every: int = 0, show=None, by_seed=False,
              mc_draws=None) -> dict:  # fmt: skip
    """Per method: error / total std and error / image-noise std per session (NaN where an axis
    is not reported), and the sessions refused. The methods run as ``calibrate`` runs them, but
    for the session's Cramer-Rao bound, which is not used here; ``mc_draws`` (a list) runs
    two-step and ref8 once per number of Monte-Carlo draws (:func:`_variants`)."""
    variants = _variants(methods, mc_draws)
    out = {m: {"z": [], "z_noise": [], "inside": [], "refused": 0, "seconds": 0.0}
           for m in variants}  # fmt: skip
    check = _judged_once()
    for module in (pnp_pivot, ref8, two_step):
        module.check_session = check  # type: ignore[attr-defined]
    children = np.random.SeedSequence(seed).spawn(n)  # [--seed, setup index]
    for k, child in enumerate(children):
        if every and k and k % every == 0 and show is not None:
            show(out, k)
        rng = np.random.default_rng(seed[0] + k if by_seed else child)
        spec = make(rng)
        s = simulate_session(spec, rng)
        for m, (method, options) in variants.items():
            rec = out[m]
            t0 = time.perf_counter()
            try:
                if options is None:
                    r = METHODS[method](spec.camera, spec.target, s.frames)
                else:
                    r = METHODS[method](spec.camera, spec.target, s.frames, options)
            except LightpenError:  # degenerate, or a misfit (issue 23)
                rec["refused"] += 1
                continue
            finally:
                rec["seconds"] += time.perf_counter() - t0
            total = getattr(r.details, "tip_std_total", None)
            total = np.asarray(r.tip_std if total is None else total, dtype=float)
            ok = np.asarray(r.observable) & np.isfinite(total) & (total > 0)
            err = r.tip - s.truth.tip
            rec["z"].append(np.where(ok, err / np.where(ok, total, 1.0), np.nan))
            rec["z_noise"].append(np.where(ok, err / np.where(ok, r.tip_std, 1.0), np.nan))
            rec["inside"].append(_inside(getattr(r.details, "tip_interval95", None), s.truth.tip))
    return out


def _inside(interval, truth) -> np.ndarray:
    """Per axis 1.0 where the truth is inside the method's ``tip_interval95`` (ml's profile
    likelihood interval, the one the report and the JSON give), 0.0 outside, NaN where the
    method or the axis has none."""
    if interval is None:
        return np.full(3, np.nan)
    iv = np.asarray(interval, dtype=float)
    ok = np.all(np.isfinite(iv), axis=1)
    return np.where(ok, ((iv[:, 0] <= truth) & (truth <= iv[:, 1])).astype(float), np.nan)


def _rms(z: np.ndarray) -> list:
    return [np.sqrt(np.nanmean(z[:, k] ** 2)) if np.isfinite(z[:, k]).any() else np.nan
            for k in range(3)]  # fmt: skip


def _fmt(v, d=2) -> str:
    return ", ".join("-" if not np.isfinite(x) else f"{x:.{d}f}" for x in v)


def report(name: str, title: str, res: dict, n: int) -> None:
    print(f"\n## {name}: {title}, {n} sessions", flush=True)
    w = max(10, *(len(m) + 2 for m in res))
    print(f"{'method':<{w}}{'RMS error/total std':<22}{'covered 95 %':<20}"
          f"{'image noise only':<19}{'flagged':<9}{'worst':<7}{'>3 std':<8}{'refused':<9}"
          "tip_interval95 covered  s/session")  # fmt: skip
    for m, rec in res.items():
        z = np.array(rec["z"]).reshape(-1, 3)
        zn = np.array(rec["z_noise"]).reshape(-1, 3)
        ok = np.isfinite(z)
        cover = [100 * np.mean(np.abs(z[ok[:, k], k]) <= Z95) if ok[:, k].any() else np.nan
                 for k in range(3)]  # fmt: skip
        worst = np.nanmax(np.abs(z)) if ok.any() else np.nan
        beyond = 100 * np.mean(np.abs(z[ok]) > 3) if ok.any() else np.nan
        flagged = ",".join(str(int(f)) for f in (~ok).sum(axis=0))
        inside = np.array(rec["inside"]).reshape(-1, 3)
        iv = [100 * np.nanmean(inside[:, k]) if np.isfinite(inside[:, k]).any() else np.nan
              for k in range(3)]  # fmt: skip
        print(
            f"{m:<{w}}{_fmt(_rms(z)):<22}{_fmt(cover, 1):<20}{_fmt(_rms(zn)):<19}{flagged:<9}"
            f"{worst:<7.1f}{beyond:<5.1f} % {rec['refused']:<7d}{_fmt(iv, 1):<23}"
            f"{rec['seconds'] / max(n, 1):.2f}"
        )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sessions", type=int, default=200, help="sessions of each setup")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--setup", action="append", choices=tuple(SETUPS),
                    help=f"default: {', '.join(DEFAULT_SETUPS)}")  # fmt: skip
    ap.add_argument("--methods", nargs="+", default=["ml", "two-step", "ref8", "pivot"],
                    choices=sorted(METHODS))  # fmt: skip
    ap.add_argument("--mc-draws", type=int, nargs="+", metavar="B",
                    help="run two-step and ref8 once per B, with TwoStepOptions(mc_draws=B) "
                    "(0: the linear law; default: as calibrate runs them)")  # fmt: skip
    ap.add_argument("--every", type=int, default=0,
                    help="also print the tables every N sessions (0: at the end only)")  # fmt: skip
    a = ap.parse_args(argv)
    methods = ["ml"] + [m for m in a.methods if m != "ml"] if "ml" in a.methods else a.methods
    t0 = time.perf_counter()
    print(f"{a.sessions} sessions per setup (numpy SeedSequence([{a.seed}, setup]) spawned), "
          f"methods {', '.join(methods)}")  # fmt: skip
    for name in a.setup or DEFAULT_SETUPS:
        title, make = SETUPS[name]
        seed = [a.seed, list(SETUPS).index(name)]

        def show(res, k, name=name, title=title):
            report(name, f"{title} (the first {k}: partial)", res, k)
            print(f"({time.perf_counter() - t0:.0f} s)", flush=True)

        res = run_setup(make, methods, a.sessions, seed, a.every, show, name in BY_SEED,
                        a.mc_draws)  # fmt: skip
        report(name, title, res, a.sessions)
    print(f"\n({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
