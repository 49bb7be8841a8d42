"""Model adequacy of the joint fit: the evidence for :mod:`lightpen.calibrate.adequacy` (each
frame's free pose from its own starts, the pivot fit's excess over it, the candidate file parts),
the F test that widens the std of a mild misfit, and the same test for every other method
(:func:`check_session`)."""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ...camera import Camera
from ...errors import ModelError
from ...model.bundle import linearize, refine_frames, refine_pose_candidates
from ...model.prepare import prepare_frames
from ...stats import chi2_isf, chi2_ppf, f_sf
from ...target import Target
from ...tracked.pivot import solve_pivot
from ..adequacy import (
    CAMERA_CAUSES,
    FALSE_ALARM,
    MAX_NOISE_PX,
    CameraScores,
    Evidence,
    check_rejections,
    diagnose,
    group_boundary,
    pivot_message,
    suspect_scores,
)
from .initial_poses import choose_flips
from .options import MLOptions
from .solver import _lm, _set_gauge, _State

if TYPE_CHECKING:
    from .estimator import MLFit

__all__ = [
    "ADEQUACY_P",
    "ADEQUACY_REFUSE",
    "PLAUSIBLE_SIGMA_PX",
    "Adequacy",
    "check_adequacy",
    "check_session",
    "session_evidence",
]

ADEQUACY_REFUSE = 3.0  # residuals this many times those of free poses: the model is wrong
ADEQUACY_P = 1e-3  # significance of a misfit that widens the reported std
PLAUSIBLE_SIGMA_PX = MAX_NOISE_PX  # a fitted LED centring noise above this is implausible
# The smallest file errors a refusal blames (a real pen's tolerances are below them; what is
# declared, led_std or intrinsics_std, is tested against its std too): LED coordinates, mm; the
# focal length, relative; the distortion, px at the image corner. Layouts 0.02 mm off their file
# (undeclared) gave corrections up to 0.24 mm on 50 sessions of the paper's two setups (the
# one-LED and height candidates take up the other LEDs' errors too); wrong files of 0.5 mm and
# more give 1 mm and more.
FLOOR_LAYOUT_MM = 0.3
# Every real layout is off its file by hundredths of a millimetre (DESIGN, "The real pen"): the
# suspects are tested against the residuals such errors leave, declared or not.
LAYOUT_TOLERANCE_MM = 0.02
FLOOR_FOCAL = 0.005
# fx and fy off in opposite ways (the pixels' aspect), relative, each: the images see it where
# they cannot see a common focal length (a pose's distance mimics that); a real calibration's
# error is 0.03 % each. A realistic pen's camera 0.1 % off in fx, 0.035 % the other way in fy,
# undeclared, gave a tip 17 std off, exit 0 (tests/test_adequacy.py).
FLOOR_ASPECT = 2e-4
FLOOR_DISTORTION_PX = 1.0
_HUBER = 1.345  # a part's fit is robust whatever the loss asked for
_SPLIT_ITERATIONS = 30  # a part's pivot fit, from the whole session's: near enough to judge it


@dataclass(frozen=True)
class Adequacy:
    """How well the pivot model explains the frames it uses, against each one's own free pose.

    Every frame fitted alone (6 pose unknowns each) is the larger model; the pivot model (3 per
    frame and 6 shared) is nested in it. Under the pivot model both give the same noise, and
    F = [(SSR - SSR_free) / (3K - 6)] / [SSR_free / (2M - 6K)] follows F(3K - 6, 2M - 6K).

    Parameters
    ----------
    ratio : float
        sigma of the pivot fit / sigma of the free poses.
    p_value : float
        Chance of an F this large under the pivot model.
    sigma_free_px : float
    """

    ratio: float
    p_value: float
    sigma_free_px: float


# --- the free poses ------------------------------------------------------------------------------


def free_poses(camera: Camera, st: _State, index: np.ndarray):
    """Each frame's own pose, fitted alone to convergence from its own starts (IPPE's
    solutions) and from its pose in the pivot fit; the best.

    Returns
    -------
    R : ndarray of shape (K, 3, 3)
    t : ndarray of shape (K, 3)
    """
    jobs = []
    for k in index:
        own = [(R, t, st.uv[k]) for R, t in zip(st.cands[k], st.cand_t[k])]
        jobs.append(own + [(st.R[k], st.q - st.R[k] @ st.p, st.uv[k])])
    best = refine_pose_candidates(camera, st.leds, jobs, max_iterations=50, tolerance=1e-10)
    R = np.array([b[0][0] if b else st.R[k] for b, k in zip(best, index)])
    t = np.array([b[0][1] if b else st.q - st.R[k] @ st.p for b, k in zip(best, index)])
    return R.reshape(-1, 3, 3), t.reshape(-1, 3)


def _ssr(camera, leds, p, q, R, uv, use) -> np.ndarray:
    lin = linearize(camera, leds, p, q, R, uv)
    return np.sum(np.where(use & lin.in_front, np.sum(lin.residuals**2, axis=-1), 0.0), axis=1)


def _robust_sigma2(s2: np.ndarray, mask: np.ndarray, K: int) -> float:
    """A first, robust noise variance per coordinate of free poses from their squared residual
    lengths: a pose's 6 unknowns take 6 / (2 M / K) of each point's 2 degrees of freedom, and
    the median of a point's squared length is taken as that of chi^2(2 - that)."""
    M = int(mask.sum())
    if M == 0:
        return 0.0
    lev = min(6.0 * K / M, 1.9)
    return float(np.median(s2[mask]) / chi2_ppf(0.5, 2.0 - lev))


def _free_sigma2(s2: np.ndarray, use: np.ndarray) -> float:
    """The noise variance per coordinate of free poses on their points kept (outliers left
    out): their residuals' sum of squares over its degrees of freedom, 2 per point less 6 per
    frame. Unbiased, where a median of the squared lengths is not (it read 0.84 of the noise
    on the paper's 8-LED target and 0.81 on a 6-LED cross, so that every excess read 1.4
    times too large)."""
    n = use.sum(axis=1)
    dof = int(np.sum(np.maximum(2 * n - 6, 0)))
    if dof <= 0:
        return 0.0
    return float(np.sum(np.where(use, s2, 0.0)) / dof)


# --- the candidate file parts ------------------------------------------------------------------


def _camera_with(camera: Camera, K=None, dist=None) -> Camera:
    return Camera(
        camera.camera_matrix if K is None else K,
        camera.dist_coeffs if dist is None else dist,
        camera.width,
        camera.height,
    )


def _candidates(camera: Camera, target: Target, leds, R, t, lin) -> tuple[dict, tuple]:
    """Jacobians of the free poses' predictions with respect to each candidate file part, and
    the files' declared uncertain inputs (see :func:`lightpen.calibrate.adequacy.suspect_scores`).
    """
    P = np.einsum("kij,nj->kni", R, leds) + t[:, None]
    Km = camera.camera_matrix
    d0 = np.zeros(5)
    n0 = min(camera.dist_coeffs.size, 5)
    d0[:n0] = camera.dist_coeffs[:n0]

    def dproj(change, h):
        return (change(h).project(P) - change(-h).project(P)) / (2.0 * h)

    def coefficient(j):
        def change(h):
            d = d0.copy()
            d[j] += h
            return _camera_with(camera, dist=d)

        return change

    def scaled(scale):  # (fx, fy, cx, cy) changed by h * scale
        def change(h):
            K2 = Km.copy()
            K2[0, 0] += h * scale[0]
            K2[1, 1] += h * scale[1]
            K2[0, 2] += h * scale[2]
            K2[1, 2] += h * scale[3]
            return _camera_with(camera, K=K2, dist=d0)

        return change

    f = 0.5 * (Km[0, 0] + Km[1, 1])
    focal = dproj(scaled([Km[0, 0], Km[1, 1], 0, 0]), 1e-6)[..., None]
    aspect = dproj(scaled([Km[0, 0], -Km[1, 1], 0, 0]), 1e-6)[..., None]
    k12 = np.stack([dproj(coefficient(0), 1e-4), dproj(coefficient(1), 1e-4)], axis=-1)
    rc2 = ((0.5 * camera.width / Km[0, 0]) ** 2) + ((0.5 * camera.height / Km[1, 1]) ** 2)
    out = {
        "distortion": (
            k12, lambda th: float(abs(f * np.sqrt(rc2) * (th[0] * rc2 + th[1] * rc2 * rc2))), 0,
            FLOOR_DISTORTION_PX,
        ),
        "focal": (focal, lambda th: float(abs(th[0])), 0, FLOOR_FOCAL),
        "aspect": (aspect, lambda th: float(abs(th[0])), 0, FLOOR_ASPECT),
    }  # fmt: skip
    N = leds.shape[0]
    dX = -lin.J_pq[..., :3]  # d(prediction)/d(X_i) for LED i's own points
    L = np.zeros(dX.shape[:3] + (N, 3))
    for i in range(N):
        L[:, i, :, i] = dX[:, i]
    out["heights"] = (L[..., 2], lambda th: float(np.max(np.abs(th))), 0, FLOOR_LAYOUT_MM)
    for i in range(N):
        out[f"led {i + 1}"] = (
            L[..., i, :],
            lambda th: float(np.linalg.norm(th)),
            i + 1,
            FLOOR_LAYOUT_MM,
        )
    # the declared inputs: the layout's led_std, the camera's intrinsics_std (fx, fy, cx, cy, k1)
    led_std = np.zeros((N, 3)) if target.led_std is None else np.asarray(target.led_std)
    led_std = np.maximum(led_std, LAYOUT_TOLERANCE_MM)  # a real pen's, declared or not
    cols, std = [L.reshape(L.shape[:3] + (3 * N,))], [led_std.ravel()]
    if camera.intrinsics_std is not None:
        s = np.asarray(camera.intrinsics_std, dtype=np.float64)
        for j in range(min(s.size, 4)):
            unit = np.zeros(4)
            unit[j] = 1.0
            cols.append(dproj(scaled(unit), 1e-3)[..., None])
            std.append(s[j : j + 1])
        if s.size > 4:
            cols.append(k12[..., :1])
            std.append(s[4:5])
    return out, (np.concatenate(cols, axis=-1), np.concatenate(std))


# --- the pivot model on parts of a session ----------------------------------------------------

_PIVOT_CAUSES = ("focal", "aspect", "distortion", "heights")  # against the pivot model's residuals
# The largest correction a linear score names (relative, px at the corner, mm, mm): beyond, the
# residuals are not those of a file part or a move but of no pivot at all (a measuring run).
_CEILING = {"focal": 0.2, "aspect": 0.2, "distortion": 100.0, "heights": 10.0, "moved": 20.0}


def pivot_projector(lin, w: np.ndarray, T: np.ndarray):
    """``project(X, Y)`` = X^T W (I - P) Y summed over frames, P the projector onto the pivot
    model's Jacobian (each frame's rotation, the shared (p, q) along the free directions T).

    Parameters
    ----------
    lin : Linearization
        The pivot model at a fit of the frames.
    w : ndarray of shape (K, N)
        1 for the points in the fit.
    T : ndarray of shape (6, m)
        The free directions of (p, q).
    """
    Jr, Jx = lin.J_rot, lin.J_pq @ T

    def blk(U, V):
        return np.einsum("knia,kn,knib->kab", U, w, V)

    Ai = np.linalg.pinv(blk(Jr, Jr), hermitian=True)

    def rotations_out(U, V):  # sum over frames of U^T (I - P_rotation) V
        return np.sum(blk(U, V) - np.swapaxes(blk(Jr, U), 1, 2) @ Ai @ blk(Jr, V), axis=0)

    Di = np.linalg.pinv(rotations_out(Jx, Jx), hermitian=True)

    def project(X, Y):
        return rotations_out(X, Y) - rotations_out(X, Jx) @ Di @ rotations_out(Jx, Y)

    return project


class _PivotParts:
    """The pivot model refitted on parts of a session (cached by part): each part's excess over
    its frames' free poses, and the file parts scored against its residuals.

    Parameters
    ----------
    camera, target
    st : _State
        The joint fit the evidence is of (copied: the caller's fit goes on).
    use : ndarray of shape (K, N)
        The points in the free poses' fit.
    ssr_free : ndarray of shape (K,)
        Each frame's free-pose sum of squares, px^2.
    floor : float
        The noise variance, px^2.
    opt : MLOptions
    """

    def __init__(self, camera, target, st: _State, use, ssr_free, floor: float, opt: MLOptions):
        self.camera, self.target, self.st = camera, target, copy.deepcopy(st)
        self.use, self.ssr_free, self.floor = use, ssr_free, floor
        self.opt = dataclasses.replace(opt, max_iterations=_SPLIT_ITERATIONS)
        self.cache: dict = {}
        self.groups: list = []

    def fit(self, sub: np.ndarray) -> _State:
        key = tuple(int(k) for k in sub)
        if key not in self.cache:
            st, camera = self.st, self.camera
            part = copy.deepcopy(st)
            part.active = np.zeros(len(st.names), dtype=bool)
            part.active[np.asarray(sub, dtype=int)] = True
            _set_gauge(part, self.target.tip, self.opt)
            c = _HUBER * np.sqrt(self.floor)
            _lm(camera, part, "huber", c, self.opt, tol=1e-6)
            if choose_flips(camera, part, initial=False):
                _lm(camera, part, "huber", c, self.opt, tol=1e-6)
            self.cache[key] = part
        return self.cache[key]

    def excess(self, sub: np.ndarray) -> np.ndarray:
        """ndarray of shape (len(sub),): each frame's excess at the part's own pivot fit."""
        st, part = self.st, self.fit(sub)
        piv = _ssr(self.camera, st.leds, part.p, part.q, part.R[sub], st.uv[sub], self.use[sub])
        return (piv - self.ssr_free[sub]) / self.floor

    def suspects(self, sub: np.ndarray) -> list:
        """The camera file's parts and the LEDs' heights, scored against the part's pivot-model
        residuals beyond what the noise and the declared std give (no least share: a pivot
        fit's residuals are mostly noise)."""
        key = ("suspects",) + tuple(int(k) for k in sub)
        if key not in self.cache:
            self.cache[key] = self._suspects(sub)
        return self.cache[key]

    def _linear(self, sub: np.ndarray):
        """The part's pivot model at its fit: (lin, w, candidates, sources, projector)."""
        part, camera = self.fit(sub), self.camera
        R = part.R[sub]
        lin = linearize(camera, part.leds, part.p, part.q, R, part.uv[sub])
        w = (self.use[sub] & lin.in_front).astype(float)
        cands, sources = _candidates(camera, self.target, part.leds, R, part.q - R @ part.p, lin)
        return lin, w, cands, sources, pivot_projector(lin, w, part.T)

    def camera_scores(self, sub: np.ndarray) -> CameraScores:
        """The camera file's score test pieces against the part's pivot-model residuals, in
        units of the noise variance, for a joint test of sessions sharing the camera."""
        lin, _, cands, (Z, std), project = self._linear(sub)
        var = np.minimum(np.asarray(std, dtype=np.float64), 1e3) ** 2
        Z = Z[..., var > 0]
        C = np.concatenate([cands[name][0] for name in CAMERA_CAUSES], axis=-1)
        ends = np.cumsum([cands[name][0].shape[-1] for name in CAMERA_CAUSES])
        columns = {n: slice(int(e - cands[n][0].shape[-1]), int(e)) for n, e in
                   zip(CAMERA_CAUSES, ends)}  # fmt: skip
        r = lin.residuals[..., None]
        s2 = self.floor
        return CameraScores(
            columns=columns,
            info=project(C, C) / s2,
            score=project(C, r)[:, 0] / s2,
            cross=project(C, Z) / s2,
            nuisance_info=project(Z, Z) / s2,
            nuisance_score=project(Z, r)[:, 0] / s2,
            nuisance_var=var[var > 0],
            sizes={n: (cands[n][1], cands[n][3], _CEILING[n]) for n in CAMERA_CAUSES},
        )

    def _suspects(self, sub: np.ndarray) -> list:
        lin, w, cands, sources, project = self._linear(sub)
        chosen = {name: cands[name] + (_CEILING[name],) for name in _PIVOT_CAUSES}
        after = self.after_move(sub)
        if after is not None:  # a tip of their own for the frames after the groups' boundary
            C = np.where(after[:, None, None, None], lin.J_pq[..., :3], 0.0)
            size = lambda th: float(np.linalg.norm(th[:3]))  # noqa: E731
            chosen["moved"] = (C, size, 0, 0.0, _CEILING["moved"])
        return suspect_scores(
            None,
            lin.residuals,
            w,
            chosen,
            np.sqrt(self.floor),
            sources,
            project,
            0.0,
            True,
            self.opt.false_alarm,
        )

    def after_move(self, sub: np.ndarray) -> np.ndarray | None:
        """ndarray of shape (len(sub),), bool: the frames of ``sub`` after its first boundary
        between groups (:func:`lightpen.calibrate.adequacy.group_boundary`), or None."""
        c = group_boundary(self.groups, sub)
        return None if c is None else np.arange(len(sub)) >= c


# --- the evidence ------------------------------------------------------------------------------


def _led_misfits(camera, target, leds, R, t, s2, mask, sig2: float) -> np.ndarray:
    """Per LED, the frames whose free pose does not fit it within the noise and the layout's
    tolerance (its declared ``led_std``, at least :data:`LAYOUT_TOLERANCE_MM`), (N,).

    An LED off its file by twice a declared 0.02 mm moves its image by 0.2 px at 1900 mm, four
    times a 0.05 px centring noise: judged against the noise alone, a realistic pen's LED was
    "off its file in 22 of 22 frames" and the session refused (2 of 150 realistic clean
    sessions of benchmarks/wrong_files.py)."""
    N = leds.shape[0]
    std = np.zeros((N, 3)) if target.led_std is None else np.asarray(target.led_std, float)
    tol = np.max(np.maximum(np.where(np.isfinite(std), std, 0.0), LAYOUT_TOLERANCE_MM), axis=1)
    depth = (np.einsum("kij,nj->kni", R, leds) + t[:, None])[..., 2]
    f = 0.5 * (camera.camera_matrix[0, 0] + camera.camera_matrix[1, 1])
    var = sig2 + (f * tol[None, :] / np.maximum(depth, 1e-9)) ** 2  # per image coordinate
    M = int(mask.sum())
    return np.sum(mask & (s2 > chi2_isf(FALSE_ALARM / max(M, 1), 2) * var), axis=0)


def session_evidence(
    camera: Camera, target: Target, st: _State, groups: dict, opt: MLOptions
) -> tuple[Evidence, np.ndarray, np.ndarray]:
    """The evidence of a joint fit over every frame (before any is rejected).

    Parameters
    ----------
    camera, target
    st : _State
        A robust joint fit of every frame.
    groups : dict of str to int or None
        Each frame's group.
    opt : MLOptions

    Returns
    -------
    evidence : Evidence
    R_free, t_free : ndarray of shape (K, 3, 3) and (K, 3)
        The frames' free poses (every frame of ``st``).
    """
    K = len(st.names)
    index = np.arange(K)
    Rf, tf = free_poses(camera, st, index)
    lin = linearize(camera, st.leds, np.zeros(3), tf, Rf, st.uv)
    mask = st.mask & lin.in_front
    s2 = np.sum(lin.residuals**2, axis=-1)
    sig2 = _robust_sigma2(s2, mask, K)
    M = int(mask.sum())
    outlier = mask & (s2 > chi2_isf(FALSE_ALARM / max(M, 1), 2) * max(sig2, 1e-24))
    use = mask & ~outlier
    ssr_free = np.sum(np.where(use, s2, 0.0), axis=1)
    sig2 = _free_sigma2(s2, use)
    ssr_piv = _ssr(camera, st.leds, st.p, st.q, st.R, st.uv, use)
    floor = max(sig2, opt.sigma_floor_px**2)
    excess = (ssr_piv - ssr_free) / floor
    normal = Rf[:, :, 2]
    sight = np.einsum("kij,j->ki", Rf, st.leds.mean(axis=0)) + tf
    sight /= np.linalg.norm(sight, axis=1, keepdims=True)
    view = np.rad2deg(np.arccos(np.clip(np.abs(np.sum(normal * sight, axis=1)), 0.0, 1.0)))
    led_outliers = np.stack([_led_misfits(camera, target, st.leds, Rf, tf, s2, mask, sig2),
                             mask.sum(axis=0)], axis=1)  # fmt: skip
    A = np.concatenate([lin.J_rot, lin.J_pq[..., 3:]], axis=-1)
    suspects = []
    if sig2 > opt.sigma_floor_px**2:
        candidates, sources = _candidates(camera, target, st.leds, Rf, tf, lin)
        suspects = suspect_scores(
            A,
            lin.residuals,
            use.astype(float),
            candidates,
            np.sqrt(sig2),
            sources,
            false_alarm=opt.false_alarm,
        )

    parts = _PivotParts(camera, target, st, use, ssr_free, floor, opt)
    parts.groups = [groups.get(n) for n in st.names]

    def split_score(sub: np.ndarray) -> float:
        sol = solve_pivot(Rf[sub], tf[sub])
        return float(np.sum(sol.residuals[:, :2] ** 2))  # (across the line of sight)

    ev = Evidence(
        names=list(st.names),
        groups=[groups.get(n) for n in st.names],
        view_deg=view,
        sigma_free=float(np.sqrt(sig2)),
        n_points=int(use.sum()),
        excess=excess,
        led_outliers=led_outliers,
        suspects=suspects,
        split_fit=parts.excess,
        split_score=split_score,
        pivot_suspects=parts.suspects,
        false_alarm=opt.false_alarm,
        camera_scores=parts.camera_scores,
        deferred=CAMERA_CAUSES if opt.joint_camera else (),
    )
    return ev, Rf, tf


def check_session(
    camera: Camera, target: Target, frames: list, max_noise_px: float = MAX_NOISE_PX
) -> Evidence:
    """The adequacy test for a method other than ml: the joint fit (robust, nothing rejected)
    of every frame against the frames' free poses (:func:`lightpen.calibrate.adequacy.diagnose`).

    Raises
    ------
    ModelError
        The files or the pivot model do not explain the session.
    DegenerateError
        Fewer frames than ml needs for an honest std (5).
    """
    from .estimator import _JointFit  # noqa: PLC0415
    from .initial_poses import choose_flips, initialize, refuse_too_few  # noqa: PLC0415

    opt = MLOptions()
    prepared, rejected = prepare_frames(camera, frames)
    rejected = dict(rejected)
    if len(prepared) < opt.min_frames:
        refuse_too_few(len(prepared), len(frames), rejected, opt)
    st = initialize(camera, target, prepared, rejected, opt, len(frames))
    run = _JointFit(camera, st, opt, target.tip, len(frames), rejected)
    run.refit(opt.loss)
    if choose_flips(camera, st, initial=False):
        run.refit(opt.loss)
    run.flip_together(opt.loss)
    ev, _, _ = session_evidence(camera, target, st, {f.name: f.group for f in frames}, opt)
    diagnose(ev, max_noise_px)
    return ev


# --- the joint fit's own test ------------------------------------------------------------------


def _adequacy(camera, st: _State, sigma: float, dof: int, free=None) -> Adequacy | None:
    """The F test of the final fit against the free poses of the frames it uses (``free``: the
    free poses of every frame of ``st``, refined here on the final inliers)."""
    idx = np.flatnonzero(st.active)
    mask = st.mask[idx]
    K, M = idx.size, int(mask.sum())
    dof_free = 2 * M - 6 * K
    if dof_free <= 0 or K < 3 or sigma < 1e-6:  # (noise-free data: residuals are round-off)
        return None
    if free is None:
        R0, Q0 = st.R[idx], np.broadcast_to(st.q, (K, 3))
        p0 = st.p
    else:
        R0, Q0, p0 = free[0][idx], free[1][idx], np.zeros(3)
    _, _, cost, _ = refine_frames(
        camera, st.leds, p0, Q0, R0, st.uv[idx], mask, max_iterations=50, tolerance=1e-12
    )
    ssr_free = float(cost.sum())
    ssr = sigma**2 * dof
    if ssr_free <= 1e-30:
        return Adequacy(1.0 if ssr <= 1e-24 else np.inf, 1.0 if ssr <= 1e-24 else 0.0, 0.0)
    sigma_free = np.sqrt(ssr_free / dof_free)
    d1 = dof - dof_free
    F = max(ssr - ssr_free, 0.0) / max(d1, 1) / (ssr_free / dof_free)
    return Adequacy(float(sigma / sigma_free), float(f_sf(F, max(d1, 1), dof_free)), sigma_free)


def check_adequacy(fit: MLFit, max_noise_px: float = MAX_NOISE_PX) -> tuple[float, list[str]]:
    """Refuse a session the pivot model cannot explain; widen the std of a mild misfit.

    The evidence of every frame (``fit.evidence``) is diagnosed first
    (:func:`lightpen.calibrate.adequacy.diagnose`), then the frames rejected as slipped
    (:func:`lightpen.calibrate.adequacy.check_rejections`), then the final fit's noise and its
    F test against the free poses of the frames it uses.

    Returns
    -------
    factor : float
        By which the reported std is multiplied (1 if the model fits).
    warnings : list of str

    Raises
    ------
    ModelError
        With the likely cause.
    """
    ev = fit.evidence
    slipped = [n for n, why in fit.rejected.items() if "slipped" in why]
    if ev is not None:  # (diagnosed already when fit_ml judged it)
        diagnose(ev, max_noise_px)
        st = fit.st
        N = st.mask.shape[1]
        led_points = np.zeros((N, 2))
        for k, i in fit.points:
            led_points[i, 0] += st.active[k]
        led_points[:, 1] = st.mask[st.active].sum(axis=0) + led_points[:, 0]
        check_rejections(ev, slipped, led_points)
    if fit.sigma > max_noise_px:
        raise ModelError(
            f"the fitted image noise {fit.sigma:.2g} px is more than LED centring gives (at most "
            f"{max_noise_px:g} px; --max-noise raises the bound): check the camera and target "
            "files and the detections"
        )
    a = fit.adequacy
    if a is None or a.p_value >= ADEQUACY_P:
        return 1.0, []
    if a.ratio > ADEQUACY_REFUSE:
        why = (
            f"residuals {a.ratio:.0f}x those of each frame fitted alone ({fit.sigma:.3g} px "
            f"against {a.sigma_free_px:.3g} px)"
        )
        if ev is not None:
            why = pivot_message(ev, np.flatnonzero(ev.flagged), "") + "; " + why
        raise ModelError(why)
    return a.ratio, [
        f"the pivot model fits {a.ratio:.2f}x worse than each frame alone (p = {a.p_value:.1g}): "
        "the tip may have moved slightly or a file is slightly off; the reported std is "
        f"widened by {a.ratio:.2f}"
    ]
