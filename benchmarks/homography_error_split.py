"""Which part of a method's budget is short? Each session's error split into the image noise's
and the declared inputs' part, against the simulator's truth.

``method_honesty.py`` gives, per setup and method, the RMS of error / total std. This runs the
same sessions (the same seeds: ``SeedSequence([0, setup index])`` spawned) and calibrates each
twice: on its frames as simulated, and on the same frames with their image points exact (the
centring noise left out, the real layout and camera kept). The second's error is the inputs'
part of the first's (to first order), the difference the image noise's. Each is compared with
its own item of the method's budget:

- **total**: error / total std (what ``method_honesty.py`` prints);
- **image noise**: (error - error at the exact points) / the budget's image-noise std;
- **inputs**: the error at the exact points / the budget's LED layout and intrinsics std summed
  in quadrature.

Per axis: the RMS of each ratio (1.0 if honest), its coverage at -/+ 1.96 (95 %), its mean (0
if unbiased; its sampling std is about 1 / sqrt(N)), and the RMS error in mm of the estimate
and of each part. The sessions whose y is worst are listed with their two parts. The split is
exact only where the method is linear in the noise and the inputs together; a cross term goes to
the image noise's part.

Usage::

    .venv/bin/python benchmarks/homography_error_split.py [--setup far] [--sessions 100]
        [--methods ref8 two-step] [--worst 8]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from lightpen.calibrate import METHODS  # noqa: E402
from lightpen.errors import LightpenError  # noqa: E402
from lightpen.observations import Frame  # noqa: E402
from lightpen.simulate import simulate_session  # noqa: E402
from method_honesty import SETUPS, Z95  # noqa: E402


def split_session(spec, session, method: str) -> dict | None:
    """One session's error (3,), its inputs' part (the error at the exact image points), and the
    budget's image-noise and inputs std (3,) each, mm; None where the method refuses it."""
    exact = [
        Frame(f.name, np.where(np.isfinite(f.points), session.truth.points[k], np.nan), f.group)
        for k, f in enumerate(session.frames)
    ]
    try:
        r = METHODS[method](spec.camera, spec.target, session.frames)
    except LightpenError:
        return None
    try:
        inputs = METHODS[method](spec.camera, spec.target, exact).tip - session.truth.tip
    except LightpenError:
        inputs = np.full(3, np.nan)
    std = {b["source"]: np.asarray(b["tip_std"], dtype=float) for b in r.details.budget}
    zero = np.zeros(3)
    declared = np.hypot(std.get("LED layout", zero), std.get("camera intrinsics", zero))
    return {
        "error": r.tip - session.truth.tip,
        "inputs": inputs,
        "total_std": np.asarray(r.details.tip_std_total, dtype=float),
        "noise_std": std["image noise"],
        "inputs_std": declared,
    }


def _row(name: str, z: np.ndarray) -> str:
    ok = np.isfinite(z)
    rms = [np.sqrt(np.mean(z[ok[:, k], k] ** 2)) if ok[:, k].any() else np.nan for k in range(3)]
    cover = [100 * np.mean(np.abs(z[ok[:, k], k]) <= Z95) if ok[:, k].any() else np.nan
             for k in range(3)]  # fmt: skip
    mean = [np.mean(z[ok[:, k], k]) if ok[:, k].any() else np.nan for k in range(3)]

    def fmt(v, d):
        return ", ".join("-" if not np.isfinite(x) else f"{x:.{d}f}" for x in v)

    return f"{name:<14}{fmt(rms, 2):<20}{fmt(cover, 1):<20}{fmt(mean, 2)}"


def report(method: str, rows: list, worst: int) -> None:
    """Print one method's table over its sessions (``rows``: (session, split) pairs)."""
    k = np.array([i for i, _ in rows])
    get = {key: np.array([d[key] for _, d in rows]).reshape(-1, 3) for key in rows[0][1]}
    e, e_in = get["error"], get["inputs"]
    e_noise = e - e_in
    with np.errstate(invalid="ignore", divide="ignore"):
        z = {
            "total": e / get["total_std"],
            "image noise": e_noise / get["noise_std"],
            "inputs": e_in / get["inputs_std"],
        }
    print(f"\n{method}, {len(rows)} sessions")
    print(f"{'part':<14}{'RMS error/std':<20}{'covered 95 %':<20}mean error/std")
    for name, v in z.items():
        print(_row(name, np.where(np.isfinite(v), v, np.nan)))

    def mm(a):
        a = np.where(np.isfinite(z["total"]), a, np.nan)
        return ", ".join(
            f"{np.sqrt(np.mean(c[np.isfinite(c)] ** 2)):.4f}" if np.isfinite(c).any() else "-"
            for c in a.T
        )

    print(f"RMS error, mm: total {mm(e)}; image noise {mm(e_noise)}; inputs {mm(e_in)}")
    print(f"RMS std, mm: image noise {mm(get['noise_std'])}; inputs {mm(get['inputs_std'])}")
    order = np.argsort(-np.abs(np.nan_to_num(z["total"][:, 1])))[:worst]
    print("worst y: session, error/total std, image noise part/its std, inputs part/its std")
    for i in order:
        print(f"  {k[i]:4d} {z['total'][i, 1]:7.2f} {z['image noise'][i, 1]:7.2f} "
              f"{z['inputs'][i, 1]:7.2f}")  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--setup", default="far", choices=tuple(SETUPS))
    ap.add_argument("--sessions", type=int, default=100)
    ap.add_argument("--methods", nargs="+", default=["ref8", "two-step"],
                    choices=("ref8", "two-step", "pivot"))  # fmt: skip
    ap.add_argument("--worst", type=int, default=8, help="sessions listed by their y")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    title, make = SETUPS[a.setup]
    children = np.random.SeedSequence([0, list(SETUPS).index(a.setup)]).spawn(a.sessions)
    rows: dict = {m: [] for m in a.methods}
    refused = dict.fromkeys(a.methods, 0)
    for k, child in enumerate(children):
        rng = np.random.default_rng(child)
        spec = make(rng)
        session = simulate_session(spec, rng)
        for m in a.methods:
            d = split_session(spec, session, m)
            if d is None:
                refused[m] += 1
            else:
                rows[m].append((k, d))
    print(f"## {a.setup}: {title}, {a.sessions} sessions (as method_honesty.py's)")
    for m in a.methods:
        if rows[m]:
            report(m, rows[m], a.worst)
        print(f"refused: {refused[m]}")
    print(f"\n({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
