"""How pivot's tip answers the LED layout's error at one session's poses and noise (issue 23).

pivot propagates the declared layout (``led_std``) by the linear law: the tip's response to
each direction of the layout's shape, taken at the session's own data (the real layout, off
the file). This takes one session of a setup of ``method_honesty.py`` (as
``conditional_coverage.py`` draws it), keeps its poses and centring noise and redraws the real
layout N times (off the file as the setup's pen is; on the setups whose pen has the camera off
too, the real camera is redrawn with it, and its share is not in the layout part), and prints
per axis of the target frame:

- the spread of pivot's tip over the redraws (the truth the layout part must hold);
- the linear layout part: its RMS over the redraws, the RMS of error / it and the coverage of
  -/+ 1.96 of it (the image noise left out: the session's noise is kept, so its error is one
  shift shared by all redraws), and its value with the layout exact (the file's: e = 0);
- ``MC``: a Monte-Carlo of the layout about the estimate (``--draws`` layouts drawn from the
  declared std, the frames' poses refitted to convergence): its RMS, RMS error / it, coverage;
- ``second order`` (over the first ``--second-order`` redraws only, with the linear part on
  the same ones): the layout part of a tip taken as quadratic in the layout's error, its
  variance a a^T + tr(B_i B_j) / 2 estimated from the gradient at the session's data and the
  Hessian B by central differences of it (:func:`second_order_cov`; tried, not kept);
- the correlation over the redraws of |error| and the linear part (the part tracks the error
  where the response is of second order: at e = 0 its gradient vanishes, at the session's e
  it is B e while the error is e^T B e / 2);
- the tip's y along the ``--directions`` shape directions whose y bends most (its second
  difference at -/+ 1 declared std), refitted to convergence at -1, -0.5, -0.1, 0.1, 0.5, 1
  std, against the linear response at the session's data: how far from linear the response
  is at a declared std.

Usage::

    .venv/bin/python benchmarks/pivot_layout_response.py [--setup experiment-layout]
        [--seed 1] [--redraws 100] [--draws 10] [--second-order 0] [--directions 4]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import lightpen.calibrate.declared_inputs as di  # noqa: E402
import lightpen.calibrate.pnp_pivot as pp  # noqa: E402
from conditional_coverage import IMPERFECTIONS, redraw, session_of  # noqa: E402
from lightpen.model.prepare import prepare_frames  # noqa: E402
from lightpen.observations import Frame  # noqa: E402
from lightpen.tracked.pivot import solve_pivot  # noqa: E402

Z95 = 1.959963984540054
STEPS = (-1.0, -0.5, -0.1, 0.1, 0.5, 1.0)

SECOND_ORDER_STEP = 0.5
"""Central-difference step of the layout's second-order term, in units of the declared std."""


def second_order_layout(rebuild, camera, target, prepared, poses, U, sv) -> np.ndarray:
    """The tip's second-order response to the layout's shape, B (3, r, r) per unit of std^2.

    B's column d is the central difference of the gradient (:func:`_layout_gradient`) along
    direction d, the method's response rebuilt (``rebuild(frames) -> (response, base)``, its
    linearisation at frames whose LEDs are moved) at -/+ :data:`SECOND_ORDER_STEP` std.
    """
    N = target.n_leds
    B = np.zeros((3, sv.size, sv.size))
    for d, (u, w) in enumerate(zip(U.T, sv)):
        G = []
        for sign in (-1.0, 1.0):
            delta = sign * SECOND_ORDER_STEP * w * u.reshape(N, 3)
            moved = di._displaced_frames(camera, target.leds, prepared, poses, delta)
            resp, base = rebuild(moved)
            G.append(di._layout_gradient(resp, camera, target, moved, poses, base, U, sv)[0])
        B[:, :, d] = (G[1] - G[0]) / (2 * SECOND_ORDER_STEP)
    return 0.5 * (B + np.swapaxes(B, 1, 2))


def second_order_cov(G: np.ndarray, B: np.ndarray) -> np.ndarray:
    """The covariance (3, 3) of a tip f(e) = a^T e + e^T B e / 2 in the layout's error e
    (whitened, unit variance), from its gradient ``G`` (3, r) at the session's own e.

    The variance of f is a a^T + T / 2, T_ij = tr(B_i B_j); the gradient at e is a + B e, whose
    outer product has expectation a a^T + T: the linear law at the session's own (already
    displaced) layout counts the second-order term twice. Returned: T / 2 plus the positive
    part of G G^T - T (the estimate of a a^T, which can be no less than 0).
    """
    T = np.einsum("icd,jcd->ij", B, B)
    lam, V = np.linalg.eigh(G @ G.T - T)
    return 0.5 * T + (V * np.clip(lam, 0.0, None)) @ V.T


def _as_frames(frames, moved, n_leds):
    out = []
    for f, m in zip(frames, moved):
        pts = np.full((n_leds, 2), np.nan)
        pts[m.index] = m.uv
        out.append(Frame(f.name, pts, f.group))
    return out


class _Fit:
    """pivot's tip on a session's frames, its linear layout response and refits of moved LEDs."""

    def __init__(self, camera, target, frames):
        self.camera, self.target, self.frames = camera, target, frames
        names, Rs, ts, _, _ = pp.frame_poses(camera, target, frames)
        self.tip = solve_pivot(Rs, ts).tip
        by = {f.name: f for f in prepare_frames(camera, frames)[0]}
        self.prep = [by[n] for n in names]
        self.poses = {n: (R, t) for n, R, t in zip(names, Rs, ts)}
        self.U, self.sv, _ = di._shape_directions(target, self.prep)
        resp = pp._response(camera, target, self.prep, Rs, ts)
        base = resp(camera, self.prep)
        self.G = di._layout_gradient(
            resp, camera, target, self.prep, self.poses, base, self.U, self.sv
        )[0]
        self.Rs, self.ts = Rs, ts

    def second_order(self) -> np.ndarray:
        """The layout part's covariance to second order (:func:`second_order_cov`)."""
        cam, tg, Rs, ts = self.camera, self.target, self.Rs, self.ts

        def rebuild(moved):  # the response linearised at the poses of moved frames
            R, t, _ = pp.pose_response(cam, tg, self.prep, Rs, ts)(cam, moved)
            resp = pp._response(cam, tg, moved, R, t)
            return resp, resp(cam, moved)

        B = second_order_layout(rebuild, cam, tg, self.prep, self.poses, self.U, self.sv)
        return second_order_cov(self.G, B)

    def refit(self, z: np.ndarray) -> np.ndarray:
        """The tip with the LEDs moved by ``z`` declared std along the shape directions."""
        delta = (self.U @ (self.sv * z)).reshape(-1, 3)
        moved = di._displaced_frames(self.camera, self.target.leds, self.prep, self.poses, delta)
        frames = _as_frames(self.frames, moved, self.target.n_leds)
        _, Rs, ts, _, _ = pp.frame_poses(self.camera, self.target, frames)
        return solve_pivot(Rs, ts).tip


def _fmt(v, d=3) -> str:
    return ", ".join(f"{x:.{d}f}" for x in v)


def _exact_layout(session):
    """The session's frames with the layout as the file says (its centring noise kept)."""
    t = session.truth
    P = np.einsum("kij,nj->kni", t.rotations, session.spec.target.leds) + t.translations[:, None]
    exact = np.where(np.isfinite(t.points), session.spec.camera.project(P), np.nan)
    own = np.array([f.points for f in session.frames]) - t.points
    return [Frame(f.name, exact[k] + own[k], f.group) for k, f in enumerate(session.frames)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--setup", default="experiment-layout", choices=sorted(IMPERFECTIONS))
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--redraws", type=int, default=100)
    ap.add_argument("--draws", type=int, default=10, help="Monte-Carlo layouts per redraw")
    ap.add_argument("--second-order", type=int, default=0, help="redraws with the second-order row")
    ap.add_argument("--directions", type=int, default=4)
    a = ap.parse_args(argv)
    if a.redraws < 2 or a.draws < 2 or a.directions < 0 or not 0 <= a.second_order <= a.redraws:
        ap.error("--redraws and --draws must be at least 2, --directions at least 0, "
                 "--second-order from 0 to --redraws")  # fmt: skip
    t0 = time.perf_counter()
    s = session_of(a.setup, a.seed)
    cam, tg = s.spec.camera, s.spec.target
    rng = np.random.default_rng([a.seed, 23])
    errs, lin, mc, so = [], [], [], []
    for k in range(a.redraws):
        fit = _Fit(cam, tg, redraw(s, rng, False, True, IMPERFECTIONS[a.setup]))
        errs.append(fit.tip - s.truth.tip)
        lin.append(np.sqrt(np.diag(fit.G @ fit.G.T)))
        tips = [fit.refit(rng.standard_normal(fit.sv.size)) for _ in range(a.draws)]
        mc.append(np.std(tips, axis=0, ddof=1))
        if k < a.second_order:
            so.append(np.sqrt(np.diag(fit.second_order())))
    e, lin, mc = np.array(errs), np.array(lin), np.array(mc)
    e = e - e.mean(axis=0)  # (the session's noise: one shift shared by every redraw)
    exact = _Fit(cam, tg, _exact_layout(s))
    print(f"## {a.setup} session, seed {a.seed}: {a.redraws} layouts redrawn, noise kept")
    print(f"spread of the tip, mm (x, y, z):          {_fmt(e.std(axis=0, ddof=1))}")
    at_file = np.sqrt(np.diag(exact.G @ exact.G.T))
    print(f"linear part at the file's layout, mm:     {_fmt(at_file)}")
    rows = [("linear at the session's data", lin, e), (f"MC about it ({a.draws})", mc, e)]
    if so:
        n = len(so)
        rows += [
            (f"linear, first {n}", lin[:n], e[:n]),
            (f"second order, first {n}", np.array(so), e[:n]),
        ]
    for name, sd, err in rows:
        z = err / sd
        print(f"{name:<30} RMS {_fmt(np.sqrt(np.mean(sd**2, 0)))}; RMS error/it "
              f"{_fmt(np.sqrt(np.mean(z**2, 0)), 2)}; covered "
              f"{_fmt(100 * np.mean(np.abs(z) <= Z95, 0), 1)} %")  # fmt: skip
    corr = [np.corrcoef(np.abs(e[:, i]), lin[:, i])[0, 1] for i in range(3)]
    print(f"correlation of |error| and the linear part: {_fmt(corr, 2)}")
    own = _Fit(cam, tg, s.frames)
    print("the session's own data: y refitted along a shape direction (declared std) vs linear")
    print("dir  " + "".join(f"{h:>8g}" for h in STEPS) + "   linear slope")
    eye = np.eye(own.sv.size)
    bend = [abs(own.refit(u)[1] + own.refit(-u)[1] - 2 * own.tip[1]) for u in eye]
    for c in np.argsort(bend)[::-1][: a.directions]:
        ys = [own.refit(h * eye[c])[1] - own.tip[1] for h in STEPS]
        print(f"{c:<5}" + "".join(f"{y:8.3f}" for y in ys) + f"   {own.G[1, c]:.3f}")
    print(f"({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
