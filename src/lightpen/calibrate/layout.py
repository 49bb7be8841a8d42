"""Target self-calibration: the LED layout as unknowns of the joint fit (``--refine-target``).

The model is the pivot bundle's (:mod:`lightpen.model.bundle`) with the LEDs free: frame k
of session s sees LED i at

    u_ki = proj(R_k (X_i - p_s) + q_s) + noise.

Unknowns: the layout X (3N), per session its pivot q_s and its tip p_s (one tip for every
session when the probe stayed on), and one rotation R_k per frame. Each session is first
calibrated alone with the nominal layout (:func:`lightpen.calibrate.ml.fit_ml`: robust start,
rejection of slipped frames and reflections); the joint fit then runs on those inliers.

**Gauge.** Moving, turning or scaling the whole layout together with the tips (and scaling the
pivots) leaves every image unchanged: 7 directions the images cannot determine. They are fixed
so that the least-squares similarity fit of the refined layout onto the nominal one is the
identity (same centroid, orientation and scale), which keeps the tip in the frame the user's
target file defines. With a scale bar (LEDs I and J measured ``d`` mm apart) the scale is taken
from that distance instead. Levenberg-Marquardt steps are taken in the null space of the
linearised gauge conditions, and after each step the exact gauge is restored by a similarity
transform, which changes no residual. The covariance is sigma^2 T (T^T S T)^-1 T^T with S the
Schur complement onto the shared unknowns and T a basis of that null space; at the truth with
the known noise it is the Cramer-Rao bound of the self-calibrating problem.

**The file's std.** A target file that declares ``led_std`` is one more measurement of the
layout: its shape is then held to the file by that std (a prior,
:func:`lightpen.calibrate.ml.layout_prior.shape_information`), added to the cost and to the
information, and the refined layout's std is the posterior's. Without it the layout is free.

The Levenberg-Marquardt loop is written here (as in :mod:`lightpen.calibrate.ml`, whose damped
Schur step it shares) because the rotations live on a manifold and the gauge is restored
between steps; SciPy's solvers do neither.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..camera import Camera
from ..errors import DegenerateError, InputError
from ..geometry import rotvec_to_matrix, similarity_fit
from ..model import lm
from ..model.bounds import SINGULAR_REL
from ..model.budget import budget_details, net_of_inputs, tip_budget, with_fitted_layout
from ..model.bundle import (
    Linearization,
    axis_spread_deg,
    frame_information,
    linearize,
    normal_blocks,
    unobservable_directions,
)
from ..observations import Frame
from ..stats import chi2_isf
from ..target import Target
from .adequacy import CAMERA_CAUSES, check_rejections, diagnose
from .details import LayoutDetails
from .ml import MLFit, MLOptions, fit_ml
from .ml.adequacy import session_evidence
from .ml.estimator import result_of_fit
from .ml.initial_poses import refuse_too_few
from .ml.intrinsics_prior import declared_intrinsics, fit_intrinsics
from .ml.layout_prior import declares_layout, shape_information, sigma_with_prior, with_prior
from .ml.solver import GAUGE_DEG, solve_damped
from .result import CalibrationResult

__all__ = [
    "LayoutOptions",
    "LayoutCalibration",
    "calibrate_target",
    "TargetFit",
    "layout_covariance",
    "layout_crlb",
]

_LAYOUT_FIELDS = {f.name for f in dataclasses.fields(LayoutDetails)}


@dataclass(frozen=True)
class LayoutOptions:
    """Options of target self-calibration.

    Parameters
    ----------
    scale_bar : tuple (int, int, float) or None
        ``(i, j, mm)``: LEDs i and j (1-based) are ``mm`` apart; the layout's scale comes from
        that distance instead of the nominal layout's.
    same_tip : bool
        Every session has the same tip (the probe stayed on); otherwise each has its own.
    ml : MLOptions
        Options of each session's first, nominal-layout fit.
    max_iterations : int
    tolerance : float
        Stop when the relative decrease of the cost falls below this.
    """

    scale_bar: tuple | None = None
    same_tip: bool = False
    ml: MLOptions = field(default_factory=MLOptions)
    max_iterations: int = 100
    tolerance: float = 1e-12

    def __post_init__(self):
        if self.scale_bar is not None:
            try:
                i, j, d = self.scale_bar
                i, j, d = int(i), int(j), float(d)
            except (TypeError, ValueError):
                raise InputError(
                    f"scale_bar must be (i, j, mm), got {self.scale_bar!r}", "--scale-bar"
                ) from None
            if i == j or min(i, j) < 1 or not (np.isfinite(d) and d > 0):
                raise InputError(
                    f"scale_bar needs two different LED numbers and a positive distance, got "
                    f"{i} {j} {d:g}",
                    "--scale-bar",
                )
            object.__setattr__(self, "scale_bar", (i, j, d))


@dataclass(frozen=True)
class LayoutCalibration:
    """A target calibrated from pivot sessions: its LED layout and each session's tip.

    Parameters
    ----------
    target : Target
        The refined layout with ``led_std``, carrying the tip of the last session.
    led_cov : ndarray of shape (3N, 3N)
        Covariance of the LED coordinates (LED 1's x, y, z first), mm^2, in the gauge.
    results : tuple of CalibrationResult
        One per session, in the order given; ``details`` carries the layout too.
    crlb_tip_std_known_layout : ndarray of shape (S, 3)
        The tips' bound (at the estimate, fitted noise) if the layout were exactly known.
    """

    target: Target
    led_cov: np.ndarray
    results: tuple
    crlb_tip_std_known_layout: np.ndarray

    @property
    def led_std(self) -> np.ndarray:
        """ndarray of shape (N, 3): standard deviation of each LED coordinate, mm."""
        std = self.target.led_std
        assert std is not None  # the refined target carries its std
        return std


# --- parameter vector: (tips, pivots, LEDs), packed and unpacked here only ---------------------


@dataclass(frozen=True)
class _Layout:
    n_tips: int
    n_sessions: int
    n_leds: int

    @property
    def size(self) -> int:
        return 3 * (self.n_tips + self.n_sessions + self.n_leds)

    def tip(self, s: int) -> slice:
        j = 0 if self.n_tips == 1 else s
        return slice(3 * j, 3 * j + 3)

    def tip_row(self, s: int) -> int:
        """Row of session s's tip in the unpacked tips (N_tips, 3)."""
        return 0 if self.n_tips == 1 else s

    def pivot(self, s: int) -> slice:
        j = self.n_tips + s
        return slice(3 * j, 3 * j + 3)

    @property
    def leds(self) -> slice:
        return slice(3 * (self.n_tips + self.n_sessions), self.size)

    def unpack(self, x: np.ndarray):
        n = 3 * self.n_tips
        m = n + 3 * self.n_sessions
        return x[:n].reshape(-1, 3), x[n:m].reshape(-1, 3), x[m:].reshape(-1, 3)

    def pack(self, tips, pivots, leds) -> np.ndarray:
        return np.concatenate([np.ravel(tips), np.ravel(pivots), np.ravel(leds)])


def _linearize(camera, lay: _Layout, x, R, uv, session) -> Linearization:
    """Residuals and Jacobian over every frame of every session, J_pq widened to all of x."""
    tips, pivots, leds = lay.unpack(x)
    K, N = R.shape[0], leds.shape[0]
    res = np.zeros((K, N, 2))
    J_rot = np.zeros((K, N, 2, 3))
    J_x = np.zeros((K, N, 2, lay.size))
    front = np.zeros((K, N), dtype=bool)
    cols = np.arange(lay.size)[lay.leds].reshape(N, 3)
    for s in range(lay.n_sessions):
        sel = session == s
        uv_s = None if uv is None else uv[sel]
        lin = linearize(camera, leds, tips[lay.tip_row(s)], pivots[s], R[sel], uv_s)
        res[sel], J_rot[sel], front[sel] = lin.residuals, lin.J_rot, lin.in_front
        J = np.zeros((int(sel.sum()), N, 2, lay.size))
        J[..., lay.tip(s)] = lin.J_pq[..., :3]
        J[..., lay.pivot(s)] = lin.J_pq[..., 3:]
        for i in range(N):  # d/dX_i = R_k = -d/dp, for LED i's own points only
            J[:, i, :, cols[i]] = -np.moveaxis(lin.J_pq[:, i, :, :3], -1, 0)
        J_x[sel] = J
    return Linearization(res, J_rot, J_x, front)


def _gauge_rows(lay: _Layout, leds, nominal, scale_bar, held) -> np.ndarray:
    """Linearised gauge conditions C (rows) with C dx = 0; ``held``: (tip slice, directions)."""
    N = lay.n_leds
    c0 = nominal.mean(axis=0)
    rows = []
    for a in range(3):  # centroid
        r = np.zeros((N, 3))
        r[:, a] = 1.0
        rows.append(r)
    for a in range(3):  # orientation: antisymmetric part of sum (X0_i - c0)(X_i - c)^T
        rows.append(np.cross(np.eye(3)[a], nominal - c0))
    if scale_bar is None:
        rows.append(leds - leds.mean(axis=0))
    else:
        i, j = scale_bar[0] - 1, scale_bar[1] - 1
        r = np.zeros((N, 3))
        r[i] = leds[i] - leds[j]
        r[j] = -(leds[i] - leds[j])
        rows.append(r)
    C = np.zeros((len(rows), lay.size))
    for k, r in enumerate(rows):
        C[k, lay.leds] = r.ravel()
    extra: list[np.ndarray] = []
    for sl, G in held:  # tip directions without any information: held at the nominal tip
        for g in G.T:
            row = np.zeros(lay.size)
            row[sl] = g
            extra.append(row)
    return np.vstack([C] + extra) if extra else C


def _null_space(C: np.ndarray) -> np.ndarray:
    _, sv, Vt = np.linalg.svd(C)
    rank = int(np.sum(sv > 1e-10 * sv.max()))
    return Vt[rank:].T


def _regauge(lay: _Layout, x, R, nominal, scale_bar):
    """Restore the exact gauge by a similarity transform (no residual changes)."""
    tips, pivots, leds = lay.unpack(x)
    s, G, t = similarity_fit(leds, nominal)
    leds = s * leds @ G.T + t
    tips = s * tips @ G.T + t
    pivots = s * pivots
    R = R @ G.T
    if scale_bar is not None:
        i, j, d = scale_bar
        f = d / np.linalg.norm(leds[i - 1] - leds[j - 1])
        c0 = nominal.mean(axis=0)
        leds, tips, pivots = c0 + f * (leds - c0), c0 + f * (tips - c0), f * pivots
    return lay.pack(tips, pivots, leds), R


def _cost(lin: Linearization, w: np.ndarray) -> float:
    return float(np.sum(w * np.sum(lin.residuals**2, axis=-1)))


def layout_covariance(
    lin: Linearization, weights: np.ndarray, T: np.ndarray, sigma: float, prior=None
):
    """Covariance of the shared unknowns in the gauge, and their singular directions.

    Parameters
    ----------
    lin : Linearization
        With ``J_pq`` over every shared unknown (shape (K, N, 2, n)).
    weights : ndarray of shape (K, N)
    T : ndarray of shape (n, m)
        Basis of the free directions.
    sigma : float
        Pixel noise.
    prior : ndarray of shape (n, n), optional
        Information besides the images', in the units of ``J^T J`` (sigma^2 times the prior's).

    Returns
    -------
    cov : ndarray of shape (n, n)
    singular : ndarray of shape (n, r)
        Free directions without information (relative eigenvalue below ``SINGULAR_REL``).
    """
    cov, _, singular = _posterior(lin, weights, T, sigma, prior)
    return cov, singular


def _posterior(lin: Linearization, weights: np.ndarray, T: np.ndarray, sigma: float, prior=None):
    """(cov, cov of the image noise's part, singular directions); the prior's part is the
    difference."""
    S = frame_information(normal_blocks(lin, weights)).sum(axis=0)
    H = S if prior is None else S + prior
    Sr = T.T @ H @ T
    d = np.sqrt(np.maximum(np.diag(Sr), 1e-300))
    ev, W = np.linalg.eigh(Sr / np.outer(d, d))
    good = ev > SINGULAR_REL * max(ev.max(), 1e-300)
    Wg = W[:, good] / d[:, None]
    M = T @ (Wg / ev[good]) @ Wg.T @ T.T
    cov_image = sigma**2 * (M @ S @ M) if prior is not None else sigma**2 * M
    return sigma**2 * M, cov_image, T @ (W[:, ~good] / d[:, None])


def _loaded(directions: np.ndarray, sl) -> np.ndarray:
    """Coordinates of slice ``sl`` that the (normalised) directions load on by more than 0.1."""
    part = directions[sl]
    if not part.size:
        return np.zeros(part.shape[0], dtype=bool)
    norm = np.linalg.norm(part, axis=0)
    part = part[:, norm > 1e-9] / norm[norm > 1e-9]
    return np.linalg.norm(part, axis=1) > 0.1 if part.size else np.zeros(part.shape[0], bool)


def calibrate_target(
    camera: Camera,
    target: Target,
    sessions: list[list[Frame]],
    options: LayoutOptions | None = None,
) -> LayoutCalibration:
    """Calibrate the target's LED layout and each session's tip from pivot sessions.

    Every frame of every session enters the joint fit: each session's nominal-layout fit is
    only its start (robust, nothing rejected, not judged: the layout is off by assumption).
    Once the layout is fitted, each session is judged against its frames' free poses at the
    refined layout (:mod:`lightpen.calibrate.adequacy`): a misfit refuses, slipped frames are
    rejected and the layout fitted again without them.

    Parameters
    ----------
    camera : Camera
    target : Target
        The nominal layout (the gauge) and the nominal tip.
    sessions : list of list of Frame
        One or more pivot sessions; each has its own pivot point.
    options : LayoutOptions, optional

    Returns
    -------
    LayoutCalibration

    Raises
    ------
    DegenerateError
        A session with too few usable frames, or no degrees of freedom left.
    ModelError
        A session the refined layout and the pivot model cannot explain.

    Examples
    --------
    >>> from lightpen.simulate.scene import preset, simulate_session
    >>> spec = preset("paper-experiment", rng=0)
    >>> cal = calibrate_target(spec.camera, spec.target, [simulate_session(spec, 0).frames])
    >>> cal.target.leds.shape, cal.led_std.shape
    ((8, 3), (8, 3))
    """
    opt = options or LayoutOptions()
    if not sessions:
        raise InputError("target self-calibration needs at least one session")
    if opt.scale_bar and max(opt.scale_bar[:2]) > target.n_leds:
        raise InputError(
            f"scale bar LED {max(opt.scale_bar[:2])} does not exist: the target has "
            f"{target.n_leds} LEDs",
            "--scale-bar",
        )
    run = TargetFit(camera, target, sessions, opt)
    run.fit_layout()
    run.fit_intrinsics()
    while run.judge():  # slipped frames rejected: the layout again without them, judged again
        run.fit_layout()
    return run.calibration()


class TargetFit:
    """The joint fit of the layout, the tips, the pivots and the rotations of every session.

    Parameters
    ----------
    camera, target, sessions, opt
        As :func:`calibrate_target` takes them.
    """

    def __init__(self, camera: Camera, target: Target, sessions: list, opt: LayoutOptions):
        self.camera, self.target, self.opt = camera, target, opt
        start = dataclasses.replace(opt.ml, reject=False)
        self.fits: list[MLFit] = [
            fit_ml(camera, target, frames, start, judge=False) for frames in sessions
        ]
        self.groups = {f.name: f.group for frames in sessions for f in frames}
        for f in self.fits:
            # A refined layout would absorb a wrong camera file, or frames without a common
            # pivot: where the nominal layout is not the first suspect, judged before refining.
            ev = f.evidence
            if ev is not None and (not ev.suspects or ev.suspects[0].cause in CAMERA_CAUSES):
                diagnose(ev, opt.ml.max_noise_px)
        S = len(self.fits)
        self.lay = lay = _Layout(1 if opt.same_tip else S, S, target.n_leds)
        self.nominal = target.leds
        self.R = {
            (s, int(k)): f.st.R[k] for s, f in enumerate(self.fits) for k in range(len(f.st.R))
        }
        tips = np.array([f.st.p for f in self.fits])
        if opt.same_tip:
            tips = tips.mean(axis=0, keepdims=True)
        self.x = lay.pack(tips, [f.st.q for f in self.fits], self.nominal)
        self.evidence: list = [None] * S
        # each session's evidence on every frame (the first judgement) and the frames judged
        # slipped since: rejections over several rounds are judged together
        self.first_evidence: list = [None] * S
        self.slipped: list[list[str]] = [[] for _ in range(S)]
        self.iterations, self.converged = 0, True
        self.intrinsics: tuple | None = None  # (index, cov, words) once fitted
        file_std = target.led_std
        self.L_file = (
            shape_information(self.nominal, file_std)
            if file_std is not None and declares_layout(file_std)
            else None
        )
        self.n_prior = (
            0 if self.L_file is None else int(np.linalg.matrix_rank(self.L_file, hermitian=True))
        )
        self._gather()

    # -- the frames in the fit ---------------------------------------------------------------

    def _gather(self) -> None:
        """The active frames of every session, stacked (their rotations from the last fit)."""
        lay, opt = self.lay, self.opt
        rows = [(s, int(k)) for s, f in enumerate(self.fits) for k in np.flatnonzero(f.st.active)]
        self.rows = rows
        R = np.array([self.R[r] for r in rows])
        self.names = [self.fits[s].st.names[k] for s, k in rows]
        self.uv = np.array([self.fits[s].st.uv[k] for s, k in rows])
        self.session = np.array([s for s, _ in rows])
        self.seen = np.all(np.isfinite(self.uv), axis=-1)
        self.x, self.Rs = _regauge(lay, self.x, R, self.nominal, opt.scale_bar)
        groups = [np.arange(lay.n_sessions)] if opt.same_tip else [
            np.array([s]) for s in range(lay.n_sessions)
        ]  # fmt: skip
        self.held, self.declared = [], []
        for members in groups:
            Rg = self.Rs[np.isin(self.session, members)]
            G, _, _, _ = unobservable_directions(Rg, GAUGE_DEG)
            U, _, _, _ = unobservable_directions(Rg, opt.ml.min_rotation_spread_deg)
            self.held.append((lay.tip(int(members[0])), G))
            self.declared.append(U)

    def basis(self, x) -> np.ndarray:
        leds = self.lay.unpack(x)[2]
        return _null_space(_gauge_rows(self.lay, leds, self.nominal, self.opt.scale_bar, self.held))

    def deviation(self, x) -> np.ndarray:
        dev = np.zeros(self.lay.size)
        dev[self.lay.leds] = x[self.lay.leds] - self.nominal.ravel()
        return dev

    def prior_of(self, sig: float):
        """The file's declared std, a prior on the layout's shape (weighed by the image noise)."""
        if self.L_file is None:
            return None
        H = np.zeros((self.lay.size, self.lay.size))
        H[self.lay.leds, self.lay.leds] = sig**2 * self.L_file
        return H

    def chi2_of(self, x) -> float:
        if self.L_file is None:
            return 0.0
        d = self.deviation(x)[self.lay.leds]
        return float(d @ self.L_file @ d)

    def dof_of(self, x, w):
        T = self.basis(x)
        K, M = len(self.Rs), int(w.sum())
        dof = 2 * M - 3 * K - T.shape[1]
        if dof <= 0:
            raise DegenerateError(
                f"no degrees of freedom left: {M} points for {3 * K + T.shape[1]} unknowns "
                "(the layout needs more frames)"
            )
        return T, dof

    def sigma_of(self, x, w, cost) -> float:
        _, dof = self.dof_of(x, w)
        floor = self.opt.ml.sigma_floor_px
        if self.L_file is None:
            return max(float(np.sqrt(cost / dof)), floor)
        return max(sigma_with_prior(cost, dof, self.n_prior, self.chi2_of(x)), floor)

    # -- the fit -------------------------------------------------------------------------------

    def lm(self, x, R, mask, H=None):
        """Levenberg-Marquardt over the layout, tips, pivots and rotations, in the gauge, by the
        policy of :mod:`lightpen.model.lm`; ``H`` the prior's information (J^T J's units).
        Returns the images' SSR as the cost."""
        camera, lay, uv, session = self.camera, self.lay, self.uv, self.session
        nominal, bar = self.nominal, self.opt.scale_bar
        lin = _linearize(camera, lay, x, R, uv, session)
        w = (mask & lin.in_front).astype(float)

        def total(lin, x):
            dev = self.deviation(x)
            return _cost(lin, w) + (0.0 if H is None else float(dev @ H @ dev))

        def normal(state):
            x, _, lin = state
            blk = normal_blocks(lin, w)
            return self.basis(x), (blk if H is None else with_prior(blk, H, self.deviation(x)))

        def propose(state, lam, prepared):
            x, R, lin = state
            T, blk = prepared
            dx, drot = solve_damped(blk, lam, T)
            x1, R1 = _regauge(lay, x + dx, rotvec_to_matrix(drot) @ R, nominal, bar)
            lin1 = _linearize(camera, lay, x1, R1, uv, session)
            same = np.array_equal(lin1.in_front & mask, lin.in_front & mask)
            return (x1, R1, lin1), (total(lin1, x1) if same else np.inf)

        (x, R, lin), _, _, iterations, converged = lm.minimize(
            (x, R, lin), total(lin, x), normal, propose, self.opt.max_iterations,
            self.opt.tolerance,
        )  # fmt: skip
        self.iterations += iterations
        self.converged = converged
        return x, R, lin, w, _cost(lin, w)

    def fit_layout(self) -> None:
        """The joint fit on every seen point of the active frames, the prior's weight settled,
        then points rejected against the refined fit.

        The nominal fits' points were not rejected: they were judged against a layout that is
        off by assumption (a real LED off its file looks like a reflection in every frame).
        """
        mask = self.seen.copy()
        x, R = self.x, self.Rs
        sigma = float(np.median([f.sigma for f in self.fits]))
        x, R, lin, w, cost = self.lm(x, R, mask, self.prior_of(sigma))
        for _ in range(2 if self.L_file is not None else 0):  # the prior's weight: the noise
            sigma = self.sigma_of(x, w, cost)
            x, R, lin, w, cost = self.lm(x, R, mask, self.prior_of(sigma))
        alpha = self.opt.ml.false_rejection_rate
        for _ in range(int(self.opt.ml.max_rounds)):
            sigma = self.sigma_of(x, w, cost)
            s2 = np.sum(lin.residuals**2, axis=-1)
            # residuals of a fit are smaller than the noise (leverage): this test is conservative
            bad = (w > 0) & (s2 > chi2_isf(alpha / max(int(w.sum()), 1), 2) * sigma**2)
            if not bad.any():
                break
            mask &= ~bad
            x, R, lin, w, cost = self.lm(x, R, mask, self.prior_of(sigma))
        self.x, self.Rs, self.lin, self.w, self.cost, self.mask = x, R, lin, w, cost, mask
        for r, Rk in zip(self.rows, R):
            self.R[r] = Rk

    def fit_intrinsics(self) -> None:
        """A single session's camera intrinsics, where the camera file declares their std,
        fitted with the images at the refined layout (its shape a nuisance:
        :mod:`lightpen.calibrate.ml.intrinsics_prior`), and the layout fitted again with them."""
        if self.lay.n_sessions != 1 or declared_intrinsics(self.camera).size == 0:
            return
        st = self.session_state(0)
        for j, (_, k) in enumerate(self.rows):
            st.mask[k] = self.mask[j]
        N = self.target.n_leds
        std = self.target.led_std
        led_std = std if declares_layout(std) else np.full((N, 3), np.inf)
        sigma = self.sigma_of(self.x, self.w, self.cost)
        ifit, _ = fit_intrinsics(self.camera, st, sigma, self.opt.ml, led_std)
        if ifit is None:
            return
        self.camera = ifit.camera
        self.intrinsics = (ifit.index, ifit.cov, ifit.words())
        self.fit_layout()

    def session_state(self, s: int):
        """Session s's fit state at the refined layout (its active frames' rotations)."""
        tips, pivots, leds = self.lay.unpack(self.x)
        st = copy.deepcopy(self.fits[s].st)
        st.leds = leds
        st.p, st.q = tips[self.lay.tip_row(s)].copy(), pivots[s].copy()
        for k in np.flatnonzero(st.active):
            st.R[k] = self.R[(s, int(k))]
        return st

    def judge(self) -> bool:
        """Each session against its free poses at the refined layout; True if frames that
        slipped were rejected (:func:`lightpen.calibrate.adequacy.diagnose`).

        Raises
        ------
        ModelError
            A session the refined layout cannot explain.
        """
        refined = dataclasses.replace(self.target, leds=self.lay.unpack(self.x)[2])
        changed = False
        for s, f in enumerate(self.fits):
            st = self.session_state(s)
            active = np.flatnonzero(st.active)
            sub = copy.deepcopy(st)
            for name in ("uv", "R", "mask", "choice"):
                setattr(sub, name, getattr(st, name)[active])
            sub.names = [st.names[k] for k in active]
            sub.cands = [st.cands[k] for k in active]
            sub.cand_t = [st.cand_t[k] for k in active]
            sub.cand_rms = [st.cand_rms[k] for k in active]
            sub.active = np.ones(active.size, dtype=bool)
            ev, _, _ = session_evidence(self.camera, refined, sub, self.groups, self.opt.ml)
            # (the layout is fitted to these frames: only the camera file can be suspected)
            camera = [x for x in ev.suspects if x.cause in CAMERA_CAUSES]
            ev = dataclasses.replace(ev, suspects=camera)
            slips = diagnose(ev, self.opt.ml.max_noise_px)
            self.evidence[s] = ev
            if self.first_evidence[s] is None:
                self.first_evidence[s] = ev
            for j in slips:
                k = active[j]
                self.slipped[s].append(st.names[k])
                f.st.active[k] = False
                f.rejected[st.names[k]] = (
                    "does not fit the pivot of the others at the refined layout "
                    f"({ev.excess[j]:.0f} sigma^2 beyond its free pose): the tip slipped in the "
                    "cone or the frame is corrupt"
                )
                changed = True
            if len(slips):  # a quarter of the session, or clustered, over every round
                check_rejections(self.first_evidence[s], self.slipped[s])
            n = int(f.st.active.sum())
            if n < self.opt.ml.min_frames:
                refuse_too_few(n, len(f.st.names), f.rejected, self.opt.ml)
        if changed:
            self._gather()
        return changed

    # -- the result ----------------------------------------------------------------------------

    def calibration(self) -> LayoutCalibration:
        """The refined layout with its covariance and each session's result."""
        lay, opt, x, lin, w = self.lay, self.opt, self.x, self.lin, self.w
        T, dof = self.dof_of(x, w)
        s2 = np.sum(lin.residuals**2, axis=-1)
        self.rejected_points = [
            (
                int(self.session[k]),
                {
                    "frame": self.names[k],
                    "led": int(i) + 1,
                    "residual_px": float(np.sqrt(s2[k, i])),
                },
            )
            for k, i in zip(*np.nonzero(self.seen & ~self.mask))
        ]
        sigma = (
            self.sigma_of(x, w, self.cost) if self.L_file is not None
            else float(np.sqrt(self.cost / dof))
        )  # fmt: skip
        H = self.prior_of(sigma)
        cov, cov_image, singular = _posterior(lin, w, T, sigma, H)
        # The same, with the layout held: what the tip's bound would be if the file were exact.
        C_known = _gauge_rows(lay, lay.unpack(x)[2], self.nominal, opt.scale_bar, self.held)
        fix = np.zeros((3 * lay.n_leds, lay.size))
        fix[:, lay.leds] = np.eye(3 * lay.n_leds)
        cov_known, _ = layout_covariance(lin, w, _null_space(np.vstack([C_known, fix])), sigma)
        tips, pivots, leds = lay.unpack(x)
        led_cov = cov[lay.leds, lay.leds]
        led_var = np.diag(led_cov).reshape(-1, 3).copy()
        led_bad = _loaded(singular, lay.leds).reshape(-1, 3)
        led_var[led_bad] = np.inf
        led_std = np.sqrt(led_var)
        warnings = []
        if led_bad.any():
            coords = [f"{i + 1}{'xyz'[a]}" for i, a in zip(*np.nonzero(led_bad))]
            warnings.append(
                "LED coordinate(s) " + ", ".join(coords) + " are not determined by these frames "
                "(reported with infinite std): add poses that turn the target about more axes"
            )
        if not self.converged:
            warnings.append("target self-calibration stopped at max_iterations before converging")
        refined = dataclasses.replace(
            self.target, leds=leds.copy(), tip=tips[lay.tip_row(lay.n_sessions - 1)].copy(),
            led_std=led_std,
        )  # fmt: skip
        shared = (T, dof, sigma, H, cov, cov_image, singular, cov_known, leds, led_std, warnings)
        results = tuple(self.session_result(s, refined, shared) for s in range(lay.n_sessions))
        known = np.array(
            [np.sqrt(np.diag(cov_known[lay.tip(s), lay.tip(s)])) for s in range(lay.n_sessions)]
        )
        return LayoutCalibration(refined, led_cov, results, known)

    def session_result(self, s: int, refined: Target, shared: tuple) -> CalibrationResult:
        """Session s's calibration result at the refined layout."""
        T, dof, sigma, H, cov, cov_image, singular, cov_known, leds, led_std, warnings = shared
        lay, opt, lin, w, camera = self.lay, self.opt, self.lin, self.w, self.camera
        tips, pivots, _ = lay.unpack(self.x)
        P = np.empty(self.uv.shape[:2] + (3,))
        J_play = np.zeros(self.uv.shape[:2] + (2, 3))
        for j in range(lay.n_sessions):
            sel = self.session == j
            P[sel] = (leds - tips[lay.tip_row(j)]) @ np.swapaxes(self.Rs[sel], 1, 2) + pivots[j]
            J_play[sel] = lin.J_pq[sel][..., lay.pivot(j)]
        f = self.fits[s]
        sel = self.session == s
        sl = lay.tip(s)
        tip_cov = cov_image[sl, sl].copy()
        bad = _loaded(singular, sl) | (
            np.linalg.norm(self.declared[0 if opt.same_tip else s], axis=1) > 0.1
        )
        tip_cov[bad, :] = np.inf
        tip_cov[:, bad] = np.inf
        budget = tip_budget(
            camera, lin, w, T, sl, np.where(np.isfinite(tip_cov), tip_cov, 0.0), P,
            layout_is_input=False, pivot_jacobian=J_play, pivot_play_mm=opt.ml.pivot_play_mm,
            prior_information=H, intrinsics=self.intrinsics,
        )  # fmt: skip
        file_std = self.target.led_std
        if H is not None and file_std is not None:  # the file's share: the prior's part
            budget = with_fitted_layout(budget, file_std, (cov - cov_image)[sl, sl])
        budget, f_noise, budget_warning = net_of_inputs(budget, self.cost, dof)
        if f_noise != 1.0:
            tip_cov = tip_cov * f_noise
        fit_s = dataclasses.replace(
            f, st=self.session_state(s), sigma=sigma, weights=None, adequacy=None,
            evidence=self.evidence[s],
        )  # fmt: skip
        base = result_of_fit(camera, refined, fit_s, opt.ml, layout_prior=False)
        res_s = lin.residuals[sel]
        ok = w[sel] > 0
        rms = float(np.sqrt(np.mean(np.sum(res_s**2, axis=-1)[ok])))
        kept: dict[str, Any] = {  # ml's, in place
            k: v for k, v in base.details.items() if k in _LAYOUT_FIELDS
        }
        values: dict[str, Any] = dict(kept)
        values.update(
            {
                "sigma_px": sigma,
                "rejected_points": [p for j, p in self.rejected_points if j == s],
                "dof": dof,
                "iterations": self.iterations,
                "converged": self.converged,
                "pivot_std": np.sqrt(np.diag(cov[lay.pivot(s), lay.pivot(s)])),
                "pivot_cov": cov[lay.pivot(s), lay.pivot(s)],
                "crlb_tip_std": np.sqrt(np.diag(tip_cov)),
                "crlb_tip_std_known_layout": np.sqrt(np.diag(cov_known[sl, sl])),
                "rotation_spread_deg": axis_spread_deg(self.Rs[sel]),
                "refine_target": True,
                "sessions": lay.n_sessions,
                "same_tip": bool(opt.same_tip),
                "scale_bar": list(opt.scale_bar) if opt.scale_bar else None,
                "leds": leds,
                "led_std": led_std,
                "led_change_mm": leds - self.nominal,
                "sigma_image_px": sigma * np.sqrt(f_noise),
                **budget_details(budget, np.all(np.isfinite(tip_cov), axis=1)),
            }
        )
        details = LayoutDetails(**values)
        return CalibrationResult(
            method="ml",
            tip=tips[lay.tip_row(s)].copy(),
            tip_std=np.sqrt(np.diag(tip_cov)),
            tip_cov=tip_cov,
            pivot=pivots[s].copy(),
            rms_px=rms,
            frames_used=base.frames_used,
            frames_rejected=base.frames_rejected,
            warnings=tuple(
                [w_ for w_ in base.warnings if "declared input" not in w_]
                + warnings
                + ([budget_warning] if budget_warning else [])
            ),
            details=details,
        )


def layout_crlb(
    camera: Camera,
    leds: np.ndarray,
    nominal: np.ndarray,
    tip: np.ndarray,
    pivot: np.ndarray,
    rotations: np.ndarray,
    sigma_px: float,
    seen: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Cramer-Rao bound of the self-calibrating problem (one session, layout unknown).

    Parameters
    ----------
    camera : Camera
    leds : ndarray of shape (N, 3)
        The layout at which to evaluate (the real one, in the nominal layout's gauge).
    nominal : ndarray of shape (N, 3)
        The target file's layout (the gauge).
    tip : ndarray of shape (3,)
    pivot : ndarray of shape (3,)
    rotations : ndarray of shape (K, 3, 3)
    sigma_px : float
    seen : ndarray of shape (K, N), optional

    Returns
    -------
    tip_cov : ndarray of shape (3, 3)
        mm^2.
    led_std : ndarray of shape (N, 3)
        mm; inf where not determined.
    """
    R = np.asarray(rotations, dtype=np.float64)
    N = len(leds)
    lay = _Layout(1, 1, N)
    x = lay.pack(np.asarray(tip, float)[None], np.asarray(pivot, float)[None], leds)
    session = np.zeros(len(R), dtype=int)
    lin = _linearize(camera, lay, x, R, None, session)
    w = np.ones((len(R), N)) if seen is None else np.asarray(seen, dtype=float)
    w = w * lin.in_front
    T = _null_space(_gauge_rows(lay, np.asarray(leds, float), np.asarray(nominal, float), None, []))
    cov, singular = layout_covariance(lin, w, T, sigma_px)
    led_var = np.diag(cov[lay.leds, lay.leds]).reshape(-1, 3).copy()
    led_var[_loaded(singular, lay.leds).reshape(-1, 3)] = np.inf
    return cov[lay.tip(0), lay.tip(0)], np.sqrt(led_var)
