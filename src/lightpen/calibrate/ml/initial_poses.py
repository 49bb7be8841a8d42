"""The joint fit's initial poses: per-frame PnP poses refined in raw pixels, a reflection taken
for an LED found by leaving each LED out, the algebraic pivot start, and the choice of IPPE's two
solutions under the pivot constraint (at the start and again after a fit).

Used by the estimator, the session adequacy test and the layout's self-calibration. Its old
name, ``lightpen.calibrate.ml.init``, read as the package's ``__init__``; it still imports,
with a DeprecationWarning.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np

from ...camera import Camera
from ...errors import DegenerateError
from ...model.bundle import pose_candidates, refine_pose_candidates
from ...model.prepare import PreparedFrame
from ...target import Target
from ...tracked.pivot import solve_pivot
from .options import MLOptions
from .solver import (
    _fit_stats,
    _lm,
    _refine_rotations,
    _residual_lengths,
    _rho,
    _robust_sigma,
    _State,
)

__all__ = ["initialize", "choose_flips", "ambiguous_frames", "collective_flip", "refuse_too_few"]

# --- initialisation ---------------------------------------------------------------------------


def _collinear(obj: np.ndarray) -> bool:
    c = obj - obj.mean(axis=0)
    sv = np.linalg.svd(c, compute_uv=False)
    return bool(sv[1] <= 1e-6 * sv[0])


def _pnp(leds, pf: PreparedFrame, drop: int | None = None):
    """PnP candidates (R, t) of one frame, optionally leaving one seen LED out."""
    keep = np.ones(pf.index.size, dtype=bool)
    if drop is not None:
        keep[drop] = False
    obj, xn = leds[pf.index[keep]], pf.xn[keep]
    c = pose_candidates(obj, xn)
    uv = np.full((leds.shape[0], 2), np.nan)
    uv[pf.index[keep]] = pf.uv[keep]
    return [(R, t, uv) for R, t in c]


def initialize(
    camera: Camera, target: Target, prepared, rejected: dict, opt: MLOptions, n_total: int
):
    """The fit's starting state: each usable frame's PnP candidates refined in raw pixels, the
    algebraic pivot start (p, q) and each frame's IPPE solution chosen under it.

    Frames that cannot start (collinear LEDs, no pose) go into ``rejected`` with the reason;
    :func:`refuse_too_few` if fewer than ``opt.min_frames`` remain of ``n_total``.
    """
    leds = target.leds
    jobs, pfs = [], []
    for pf in prepared:
        if _collinear(leds[pf.index]):
            rejected[pf.name] = (
                "the seen LEDs are collinear: the rotation about their line is undetermined"
            )
            continue
        jobs.append(_pnp(leds, pf))
        pfs.append(pf)
    refined = refine_pose_candidates(camera, leds, jobs)
    names, uvs, cands, rms, kept = [], [], [], [], []
    for pf, c in zip(pfs, refined):
        if not c:
            rejected[pf.name] = "PnP found no pose with the target in front of the camera"
            continue
        uv = np.full((target.n_leds, 2), np.nan)
        uv[pf.index] = pf.uv
        names.append(pf.name)
        uvs.append(uv)
        cands.append(c)
        rms.append(c[0][2])
        kept.append(pf)
    if len(names) < opt.min_frames:
        refuse_too_few(len(names), n_total, rejected, opt)  # (rejected holds prepared frames too)
    # A frame that fits far worse than the others may hold one point that is not its LED (a
    # reflection): retry leaving each LED out and keep that pose if it fits 3 times better.
    rms_arr = np.array(rms)
    med = float(np.median(rms_arr))
    suspects = []
    for k in np.flatnonzero(rms_arr > 5.0 * med):
        pf = kept[k]
        if pf.index.size <= 4:
            continue
        drops = [j for j in range(pf.index.size) if not _collinear(np.delete(leds[pf.index], j, 0))]
        # Start from the full set's poses and from PnP on the subset (IPPE needs a homography,
        # which the paper's bar loses when one of its two off-line LEDs is left out).
        jobs = []
        for j in drops:
            uv_j = np.full((leds.shape[0], 2), np.nan)
            uv_j[pf.index] = pf.uv
            uv_j[pf.index[j]] = np.nan
            jobs.append([(R, t, uv_j) for R, t, _ in cands[k]] + _pnp(leds, pf, j))
        trials = refine_pose_candidates(camera, leds, jobs)
        scored = [(c[0][2], j) for c, j in zip(trials, drops) if c]
        if scored and min(scored)[0] < rms_arr[k] / 3.0:
            j = min(scored)[1]
            cands[k] = trials[drops.index(j)]
            suspects.append((k, int(pf.index[j])))
    uv = np.array(uvs)
    Rs = np.array([c[0][0] for c in cands])
    ts = np.array([c[0][1] for c in cands])
    p0, q0 = _robust_pivot(Rs, ts)
    st = _State(
        leds=leds,
        uv=uv,
        names=names,
        cands=[[cc[0] for cc in c] for c in cands],
        cand_t=[[cc[1] for cc in c] for c in cands],
        cand_rms=[[cc[2] for cc in c] for c in cands],
        choice=np.zeros(len(names), dtype=int),
        R=Rs.copy(),
        p=p0,
        q=q0,
        mask=np.all(np.isfinite(uv), axis=-1),
        active=np.ones(len(names), dtype=bool),
    )
    # The suspect points sit out the flip choice (their pull would bias it); the robust fit
    # and the rejection tests decide about them.
    init_mask = st.mask.copy()
    for k, i in suspects:
        init_mask[k, i] = False
    choose_flips(camera, st, initial=True, mask=init_mask)
    return st


def _robust_pivot(Rs: np.ndarray, ts: np.ndarray):
    """Algebraic pivot solution, Huber-reweighted on the pose residual lengths."""
    w = np.ones(len(Rs))
    sol = solve_pivot(Rs, ts, w)
    for _ in range(10):
        e = np.linalg.norm(sol.residuals, axis=1)
        c = 2.0 * 1.4826 * np.median(e) + 1e-12
        w_new = np.minimum(1.0, c / np.maximum(e, 1e-300))
        if np.allclose(w_new, w, rtol=1e-3, atol=1e-6):
            break
        w = w_new
        sol = solve_pivot(Rs, ts, w)
    return sol.tip.copy(), sol.pivot.copy()


def choose_flips(camera: Camera, st: _State, initial: bool, mask=None) -> int:
    """Per frame, keep the PnP candidate whose rotation, refined with (p, q) held, fits best.

    Initially every frame with two IPPE solutions is decided. After a joint fit only frames
    that fit worse than most (RMS > 1.5 x the median) are retried with the other solution, on
    their points within 5 robust sigma (an outlier point must not decide), and a frame keeps
    its fitted rotation unless the other solution fits better. Returns the number of swaps.
    """
    two = st.active & np.array([len(c) > 1 for c in st.cands])
    use = st.mask if mask is None else mask
    if not initial:
        act, s, ok, _, e = _fit_stats(camera, st)
        rms = np.sqrt(np.sum(np.where(ok, s * s, 0.0), axis=1) / np.maximum(ok.sum(axis=1), 1))
        worse = np.zeros_like(two)
        worse[act] = rms > 1.5 * np.median(rms)
        two &= worse
        use = st.mask.copy()
        use[act] &= e < 25.0 * _robust_sigma(e, ok) ** 2
    idx = np.flatnonzero(two)
    if idx.size == 0:
        return 0
    uv, mask = st.uv[idx], use[idx]
    Ra = np.array([st.cands[k][0] for k in idx]) if initial else st.R[idx]
    other = np.ones(idx.size, dtype=int) if initial else 1 - st.choice[idx]
    Rb = np.array([st.cands[k][o] for k, o in zip(idx, other)])
    Ra, ca = _refine_rotations(camera, st.leds, st.p, st.q, Ra, uv, mask)
    Rb, cb = _refine_rotations(camera, st.leds, st.p, st.q, Rb, uv, mask)
    swap = cb < ca * (1.0 - 1e-9)
    if initial:
        st.R[idx] = np.where(swap[:, None, None], Rb, Ra)
        st.choice[idx] = swap.astype(int)
    else:
        st.R[idx[swap]] = Rb[swap]
        st.choice[idx] = np.where(swap, other, st.choice[idx])
    return int(swap.sum())


# A frame's free pose is ambiguous when its other IPPE solution fits nearly as well: within
# this factor of the best one's RMS (a near-frontal frame far away, whose two solutions differ
# by a few degrees of tilt that the perspective barely tells apart).
_AMBIGUOUS_RMS_RATIO = 1.5
# The alternative is followed this far before it is compared (it is polished only if it wins):
# on the seeded far session of tests/test_ml.py it is below the fit after 8 iterations.
_FLIP_TRIAL_ITERATIONS = 10
# Tried only when the ambiguous frames are at least this share of the frames: fewer cannot move
# the pivot the others hold (6 of 1000 random poses at 1500 mm).
_COLLECTIVE_SHARE = 0.25


def ambiguous_frames(st: _State) -> list[int]:
    """The active frames whose other IPPE solution fits nearly as well as the best, when they
    are enough to move the pivot (else the other frames pin it, and the frame-by-frame retry of
    :func:`choose_flips` is the test)."""
    act = np.flatnonzero(st.active)
    amb = [
        int(k)
        for k in act
        if len(st.cands[k]) > 1
        and k < len(st.cand_rms)
        and st.cand_rms[k][1] < _AMBIGUOUS_RMS_RATIO * max(st.cand_rms[k][0], 1e-12)
    ]
    return amb if len(amb) >= max(2, _COLLECTIVE_SHARE * act.size) else []


def collective_flip(camera: Camera, st: _State, loss: str, c: float, opt: MLOptions) -> bool:
    """Try every ambiguous frame on its other IPPE solution at once; keep it if it fits better.

    Far from the camera, a set of near-frontal frames can flip together: each one's other
    solution, the pivot moved to suit them, is a second minimum of the joint cost, which a
    frame-by-frame retry (:func:`choose_flips`) cannot leave since one frame flipped alone
    fits worse (tests/test_ml.py holds a seeded session of the paper's experiment at 1900 mm,
    its layout 0.02 mm off, that stopped there: 9 sigma^2 above the other minimum, its x far
    outside its 95 % interval). The alternative starts from the ambiguous frames' other
    solutions, the others' fitted rotations and their pivot, is followed for a few iterations,
    and replaces the fit if its cost (the same loss) is then lower; the caller refits. Returns
    True if it did.
    """
    act = np.flatnonzero(st.active)
    amb = ambiguous_frames(st)
    if len(amb) < 2:
        return False

    def cost(state):
        idx = np.flatnonzero(state.active)
        _, s, ok = _residual_lengths(
            camera, state.leds, state.p, state.q, state.R[idx], state.uv[idx], state.mask[idx]
        )
        return float(_rho(s, loss, c)[ok].sum())

    alt = copy.deepcopy(st)
    ts = alt.q - alt.R[act] @ alt.p  # the fitted frames' translations (pivot-consistent)
    for k in amb:
        near = int(np.argmax([np.trace(R.T @ st.R[k]) for R in st.cands[k][:2]]))
        alt.R[k] = st.cands[k][1 - near]
        alt.choice[k] = 1 - near
        ts[int(np.flatnonzero(act == k)[0])] = st.cand_t[k][1 - near]
    alt.p, alt.q = _robust_pivot(alt.R[act], ts)
    alt.R[act], _ = _refine_rotations(
        camera, alt.leds, alt.p, alt.q, alt.R[act], alt.uv[act], alt.mask[act]
    )
    _lm(camera, alt, loss, c, dataclasses.replace(opt, max_iterations=_FLIP_TRIAL_ITERATIONS))
    if not cost(alt) < cost(st):
        return False
    for f in dataclasses.fields(st):
        setattr(st, f.name, getattr(alt, f.name))
    return True


def refuse_too_few(n_usable: int, n_total: int, rejected: dict, opt: MLOptions):
    """Raise the DegenerateError for a session with too few usable frames, naming the first
    rejected frames and why."""
    why = "; ".join(f"{k}: {v}" for k, v in list(rejected.items())[:3])
    more = f" (and {len(rejected) - 3} more)" if len(rejected) > 3 else ""
    raise DegenerateError(
        f"only {n_usable} of {n_total} frames are usable, at least {opt.min_frames} needed"
        + (f"; rejected {why}{more}" if why else "")
    )
