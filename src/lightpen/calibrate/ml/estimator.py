"""The joint fit's steps (:class:`_JointFit`) and the calibration result they give."""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass

import numpy as np

from ...camera import Camera
from ...errors import InputError
from ...model.bounds import crlb
from ...model.budget import budget_details, net_of_inputs, tip_budget, with_fitted_layout
from ...model.bundle import (
    axis_spread_deg,
    linearize,
)
from ...model.prepare import prepare_frames
from ...observations import Frame
from ...stats import chi2_isf
from ...target import Target
from ..adequacy import Evidence, diagnose
from ..details import MLDetails
from ..result import CalibrationResult
from .adequacy import Adequacy, _adequacy, check_adequacy, session_evidence
from .initial_poses import (
    ambiguous_frames,
    choose_flips,
    collective_flip,
    initialize,
    refuse_too_few,
)
from .intervals import with_tip_interval
from .intrinsics_prior import camera_at, declared_intrinsics, fit_intrinsics
from .layout_prior import LayoutPriorFit, declares_layout, fit_layout_prior
from .options import MLOptions
from .reject import _readmit, _reject
from .solver import (
    _covariance,
    _fit_stats,
    _irls_weight,
    _lm,
    _n_params,
    _residual_lengths,
    _robust_sigma,
    _set_gauge,
    _sigma_hat,
    _State,
)

__all__ = ["MLFit", "calibrate_ml", "fit_ml", "result_of_fit"]


# --- the estimator ----------------------------------------------------------------------------


def calibrate_ml(
    camera: Camera, target: Target, frames: list[Frame], options: MLOptions | None = None
) -> CalibrationResult:
    """Joint maximum-likelihood calibration of the probe tip from any set of pivot frames.

    Parameters
    ----------
    camera : Camera
    target : Target
        LED layout; ``target.tip`` is the nominal tip, kept along any unobservable direction.
        With ``target.led_std`` declared, the layout's shape is fitted with the images, held to
        the file by that std (:mod:`lightpen.calibrate.ml.layout_prior`).
    frames : list of Frame
        Every frame of the pivot session (group 1, group 2 or none: all are used).
    options : MLOptions, optional

    Returns
    -------
    CalibrationResult
        ``method="ml"``; ``details`` holds ``pivot_std``, ``sigma_px`` (fitted), ``dof``,
        ``iterations``, ``converged``, ``crlb_tip_std`` (the bound at the estimate with the fitted
        image noise, net of the declared inputs), ``frame_rms_px``, ``rejected_points``,
        ``rotation_spread_deg`` (RMS rotation seen by the target's x, y, z) and the rejection
        thresholds.

    Raises
    ------
    DegenerateError
        Fewer than ``options.min_frames`` usable frames, or no degrees of freedom left.
    """
    opt = options or MLOptions()
    fit = fit_ml(camera, target, frames, opt)
    return result_of_fit(camera, target, fit, opt, intrinsics=True)


@dataclass
class MLFit:
    """The state of a finished joint fit (internal to the calibration methods).

    ``st`` holds the active frames, their rotations and inlier masks, (p, q) and the free
    directions; the rest is what :func:`result_of_fit` turns into a :class:`CalibrationResult`.
    """

    st: _State
    sigma: float
    dof: int
    warnings: list
    rejected: dict
    points: dict
    frame_rms: dict
    weights: np.ndarray | None = None
    adequacy: Adequacy | None = None
    evidence: Evidence | None = None
    free: tuple | None = None  # every frame's free pose (R, t), for the F test


def fit_ml(
    camera: Camera, target: Target, frames: list[Frame], opt: MLOptions, judge: bool = True
) -> MLFit:
    """The joint fit of :func:`calibrate_ml` without its result: robust start, the evidence of
    every frame (diagnosed, unless ``judge`` is False), rejection and the final least squares,
    returned as an :class:`MLFit` (used by target self-calibration)."""
    if not isinstance(target, Target) or not isinstance(camera, Camera):
        raise InputError("calibrate_ml needs a Camera and a Target")
    for f in frames:
        if f.points.shape != (target.n_leds, 2):
            raise InputError(
                f"frame {f.name!r} has {f.points.shape[0]} points, the target has "
                f"{target.n_leds} LEDs"
            )
    prepared, rejected = prepare_frames(camera, frames)
    rejected = dict(rejected)
    if len(prepared) < opt.min_frames:
        refuse_too_few(len(prepared), len(frames), rejected, opt)
    st = initialize(camera, target, prepared, rejected, opt, len(frames))
    if declares_layout(target.led_std):
        std = np.asarray(target.led_std, dtype=np.float64)
        st.led_tol = np.max(np.where(np.isfinite(std), std, 0.0), axis=1)
    run = _JointFit(camera, st, opt, target.tip, len(frames), rejected)
    run.target, run.groups = target, {f.name: f.group for f in frames}
    run.judge = judge
    if opt.loss != "linear":
        run.robust_phase()
        if not opt.reject:
            return run.robust_result()
    return run.final_phase()


class _JointFit:
    """The steps of one joint fit over a shared state: refits, rejection rounds, the gauge.

    Parameters
    ----------
    camera : Camera
    st : _State
        Initialised; updated in place by every step.
    opt : MLOptions
    nominal_tip : ndarray of shape (3,)
        Kept along any direction the poses do not observe.
    n_frames : int
        Frames given (for the "too few" message).
    rejected : dict
        Frame name -> reason, filled as frames are rejected.
    """

    def __init__(self, camera, st: _State, opt: MLOptions, nominal_tip, n_frames: int, rejected):
        self.camera, self.st, self.opt = camera, st, opt
        self.nominal, self.n_frames, self.rejected = nominal_tip, n_frames, rejected
        self.points: dict = {}  # rejected points
        self.frame_rms: dict = {}
        self.target: Target | None = None  # with groups: gather the evidence before rejecting
        self.groups: dict = {}
        self.evidence: Evidence | None = None
        self.judge = True
        self.free: tuple | None = None  # every frame's free pose (R, t)
        self.warnings = _set_gauge(st, nominal_tip, opt)

    def record_rms(self) -> None:
        st = self.st
        idx = np.flatnonzero(st.active)
        _, s, ok = _residual_lengths(
            self.camera, st.leds, st.p, st.q, st.R[idx], st.uv[idx], st.mask[idx]
        )
        for r, k in enumerate(idx):
            self.frame_rms[st.names[k]] = float(np.sqrt(np.mean(s[r, ok[r]] ** 2)))

    def robust_sigma(self) -> float:
        _, _, ok, _, e = _fit_stats(self.camera, self.st)
        return _robust_sigma(e, ok)

    def refit(self, loss: str) -> None:
        if loss == "linear":
            _lm(self.camera, self.st, "linear", np.inf, self.opt)
            return
        # The robust phase only has to find the outliers: a loose tolerance, since the final
        # least-squares fit polishes the estimate.
        sigma = self.robust_sigma()
        for _ in range(5):
            _lm(self.camera, self.st, loss, self.opt.scale * max(sigma, 1e-12), self.opt, tol=1e-8)
            new = self.robust_sigma()
            if abs(new - sigma) <= 0.05 * max(sigma, 1e-300):
                break
            sigma = new

    def flip_together(self, loss: str) -> None:
        """The ambiguous frames' other solutions, all at once (:func:`collective_flip`)."""
        if not ambiguous_frames(self.st):
            return
        c = np.inf if loss == "linear" else self.opt.scale * max(self.robust_sigma(), 1e-12)
        if collective_flip(self.camera, self.st, loss, c, self.opt):
            self.refit(loss)

    def after_rejection(self) -> None:
        """Frames or points were removed: enough frames left? the gauge again."""
        n = int(self.st.active.sum())
        if n < self.opt.min_frames:
            refuse_too_few(n, self.n_frames, self.rejected, self.opt)
        self.warnings = _set_gauge(self.st, self.nominal, self.opt)

    def reject_round(self, sigma: float) -> bool:
        """One rejection round at noise ``sigma``; True if anything was rejected."""
        self.record_rms()
        return bool(_reject(self.camera, self.st, sigma, self.opt, self.rejected, self.points))

    def gather_evidence(self) -> None:
        """Every frame against its free pose, before any is rejected (:mod:`.adequacy`)."""
        if self.target is None or self.evidence is not None:
            return
        st = self.st
        if self.opt.loss == "linear":  # judged on a robust fit: slips must not pull the pivot
            huber = dataclasses.replace(self.opt, loss="huber", loss_scale=None)
            robust = _JointFit(self.camera, copy.deepcopy(st), huber, self.nominal, 0, {})
            robust.refit("huber")
            st = robust.st
        ev, R, t = session_evidence(self.camera, self.target, st, self.groups, self.opt)
        self.evidence, self.free = ev, (R, t)
        if self.judge:  # refused before the rejection rounds, which would only hide it
            diagnose(ev, self.opt.max_noise_px)

    def robust_phase(self) -> None:
        """Fit with the robust loss, settle the IPPE flips, gather the evidence, reject
        provisionally, refit."""
        loss = self.opt.loss
        self.refit(loss)
        if choose_flips(self.camera, self.st, initial=False):
            self.refit(loss)
        self.flip_together(loss)
        self.gather_evidence()
        for _ in range(int(self.opt.max_rounds)):
            if not self.reject_round(self.robust_sigma()):
                break
            self.after_rejection()
            self.refit(loss)

    def robust_result(self) -> MLFit:
        """No rejection asked for: the robust fit is the estimate, with the covariance of its
        IRLS-weighted information at the robust noise scale (an approximation)."""
        st = self.st
        sigma = self.robust_sigma()
        idx = np.flatnonzero(st.active)
        _, s, ok = _residual_lengths(
            self.camera, st.leds, st.p, st.q, st.R[idx], st.uv[idx], st.mask[idx]
        )
        w = ok * _irls_weight(s, self.opt.loss, self.opt.scale * max(sigma, 1e-12))
        self.record_rms()
        dof = 2 * int(ok.sum()) - _n_params(st)
        return self._fit(sigma, dof, w)

    def final_phase(self) -> MLFit:
        """Plain least squares on the inliers (the ML estimate), the robust phase's rejections
        retested with its noise estimate, a last rejection check."""
        st, camera = self.st, self.camera
        robust_frames = [int(k) for k in np.flatnonzero(~st.active)]
        robust_points = list(self.points)
        self.refit("linear")
        if self.opt.loss == "linear":
            if choose_flips(camera, st, initial=False):
                self.refit("linear")
            self.flip_together("linear")
        self.gather_evidence()
        sigma_hat, dof = _sigma_hat(camera, st)
        if (robust_frames or robust_points) and _readmit(
            camera, st, sigma_hat, self.opt, self.rejected, self.points,
            robust_frames, robust_points,
        ):  # fmt: skip
            self.after_rejection()
            self.refit("linear")
            sigma_hat, dof = _sigma_hat(camera, st)
        for _ in range(int(self.opt.max_rounds)):
            if not self.reject_round(sigma_hat):
                break
            self.after_rejection()
            self.refit("linear")
            sigma_hat, dof = _sigma_hat(camera, st)
        self.record_rms()
        fit = self._fit(sigma_hat, dof)
        fit.adequacy = _adequacy(camera, st, sigma_hat, dof, self.free)
        return fit

    def _fit(self, sigma: float, dof: int, weights=None) -> MLFit:
        return MLFit(
            self.st, sigma, dof, self.warnings, self.rejected, self.points, self.frame_rms,
            weights, evidence=self.evidence, free=self.free,
        )  # fmt: skip


def _with_intrinsics(camera, target, fit: MLFit, opt: MLOptions, start=None):
    """The fit at the camera's intrinsics fitted under their declared std
    (:mod:`.intrinsics_prior`): the camera there, the refitted fit, and the
    :class:`~.intrinsics_prior.IntrinsicsFit` (None where the camera file declares no
    ``intrinsics_std``: then the camera and fit are unchanged)."""
    ifit, st = fit_intrinsics(camera, fit.st, fit.sigma, opt, target.led_std, start)
    if ifit is None:
        return camera, fit, None
    rejected, points = dict(fit.rejected), dict(fit.points)
    if _retest_at(ifit.camera, target, st, opt, rejected, points):
        ifit, st = fit_intrinsics(camera, st, fit.sigma, opt, target.led_std, ifit.offset)
    cam = ifit.camera
    sigma, dof = _sigma_hat(cam, st)
    new = dataclasses.replace(fit, st=st, sigma=sigma, dof=dof, rejected=rejected, points=points)
    new.adequacy = _adequacy(cam, st, sigma, dof, fit.free)
    return cam, new, ifit


def _retest_at(camera, target, st: _State, opt: MLOptions, rejected: dict, points: dict) -> int:
    """Retest at the fitted intrinsics what was rejected at the file's, and refit.

    A camera file's focal length off within its declared std leaves residuals that grow with
    the view; the rejection rounds, run at the file's values, took the LEDs and frames that
    show it most for outliers, and an intrinsics fit without them stays short of the truth (a
    paper-experiment session with fx and fy 2 % off, declared as their std: the fitted focal
    length 3.6 of its std short, the tip's z 3.6 total std off). ``st``, ``rejected`` and
    ``points`` are updated in place; returns the number of frames and points put back.
    """
    frames = [k for k, name in enumerate(st.names) if name in rejected and not st.active[k]]
    if not frames and not points:
        return 0
    sigma, _ = _sigma_hat(camera, st)
    back = _readmit(camera, st, sigma, opt, rejected, points, frames, list(points))
    if back:
        _set_gauge(st, target.tip, opt)
        _lm(camera, st, "linear", np.inf, opt)
    return back


def _budget(
    camera, target, st: _State, tip_cov: np.ndarray, opt: MLOptions, prior=None, intrinsics=None
):
    """The tip's uncertainty budget at the fit (:mod:`lightpen.model.budget`).

    With the layout fitted under its prior (``prior``, a :class:`LayoutPriorFit`), the layout's
    share is the prior's part of the posterior covariance, and the other inputs are propagated
    through the widened fit.
    """
    idx = np.flatnonzero(st.active)
    P = (st.leds - st.p) @ np.swapaxes(st.R[idx], 1, 2) + st.q
    if prior is None:
        lin = linearize(camera, st.leds, st.p, st.q, st.R[idx], st.uv[idx])
        w = (st.mask[idx] & lin.in_front).astype(float)
        return tip_budget(
            camera, lin, w, st.T, slice(0, 3), tip_cov, P,
            led_std=target.led_std, pivot_jacobian=lin.J_pq[..., 3:],
            pivot_play_mm=opt.pivot_play_mm, leds=st.leds, intrinsics=intrinsics,
        )  # fmt: skip
    lin = prior.lin
    b = tip_budget(
        camera, lin, prior.weights, prior.T, slice(0, 3), tip_cov, P, layout_is_input=False,
        pivot_jacobian=lin.J_pq[..., 3:6], pivot_play_mm=opt.pivot_play_mm,
        prior_information=prior.prior_information, intrinsics=intrinsics,
    )  # fmt: skip
    return with_fitted_layout(b, target.led_std, prior.cov_layout[:3, :3])


_RESTARTS = 2  # the fit restarted from a lower objective its profile likelihood found


def result_of_fit(
    camera, target, fit: MLFit, opt: MLOptions, layout_prior: bool = True,
    intrinsics: bool = False,
) -> CalibrationResult:  # fmt: skip
    """The calibration result of a finished fit.

    With ``intrinsics`` and a camera file that declares ``intrinsics_std``, the intrinsics are
    fitted with the images under that std first (:mod:`.intrinsics_prior`), and their share of
    the tip's uncertainty is their posterior's. With ``layout_prior`` and a target file that
    declares ``led_std``, the layout's shape is fitted with the images under that std
    (:mod:`.layout_prior`): the tip is that fit's, and the layout's share of its uncertainty is
    that fit's too, not a linear propagation.

    The tip's interval is the profile likelihood's (:mod:`.intervals`). Where a profile finds
    a lower objective than the fit's, the fit was not at the optimum (on the paper's bar at
    1900 mm the rotations about the bar's axis and the pixels' aspect can hold it in a valley
    8 chi-square units above another): it is restarted from there, up to ``_RESTARTS`` times.
    """
    start = None
    for attempt in range(_RESTARTS + 1):
        result, better = _result_once(
            camera, target, fit, opt, layout_prior, intrinsics, start, attempt == _RESTARTS
        )
        if better is None:
            return result
        fit, start = _restarted(camera, fit, better, opt)
    return result


def _restarted(camera, fit: MLFit, better, opt: MLOptions):
    """The fit ``fit`` (at the camera file's intrinsics) moved to the profile's state ``better``
    = (p, q, R, z, k) and refitted there (at the intrinsics k, where they are fitted): the fit,
    and k to start the intrinsics' fit from (None where they are not fitted)."""
    p, q, R, _, k = better
    st = copy.deepcopy(fit.st)
    st.p, st.q = np.array(p, dtype=np.float64), np.array(q, dtype=np.float64)
    st.R[np.flatnonzero(st.active)] = R
    cam = camera_at(camera, declared_intrinsics(camera), k) if k.size else camera
    _lm(cam, st, "linear", np.inf, opt)
    sigma, dof = _sigma_hat(cam, st)
    return dataclasses.replace(fit, st=st, sigma=sigma, dof=dof), (k if k.size else None)


def _result_once(camera, target, fit: MLFit, opt, layout_prior, intrinsics, start, last):
    """:func:`result_of_fit` from one start: (result, None), or (result, the better state a
    profile found) where the fit was not at its optimum (the result then without an interval,
    unless ``last``: the linearised interval, with a warning)."""
    misfit, adequacy_warnings = check_adequacy(fit, opt.max_noise_px)  # at the files' values
    fitted_intrinsics, profiled = None, None
    if intrinsics:
        file_camera = camera
        camera, fit, ifit = _with_intrinsics(camera, target, fit, opt, start)
        if ifit is not None:
            fitted_intrinsics = (ifit.index, ifit.cov, ifit.words())
            profiled = (file_camera, ifit)
            misfit, more = check_adequacy(dataclasses.replace(fit, evidence=None), opt.max_noise_px)
            adequacy_warnings = more
    st, sigma, dof, rejected, points = fit.st, fit.sigma, fit.dof, fit.rejected, fit.points
    prior: LayoutPriorFit | None = None
    if layout_prior and declares_layout(target.led_std):
        prior = fit_layout_prior(camera, st, target.led_std, sigma, dof, opt, fit.weights)
        st, sigma = prior.st, prior.sigma
    cov6, bad_axes, n_sing = _covariance(camera, st, sigma * misfit, fit.weights)
    if prior is not None:  # the joint fit's: the layout's uncertainty is not in the image part
        cov6 = prior.cov_image * misfit**2
    warnings = list(fit.warnings) + adequacy_warnings
    if n_sing:
        warnings.append(
            "the information matrix is numerically singular along "
            f"{n_sing} tip direction(s): those axes are not determined by these frames"
        )
    tip_cov = cov6[:3, :3].copy()
    tip_cov[bad_axes, :] = np.inf
    tip_cov[:, bad_axes] = np.inf
    tip_std = np.sqrt(np.diag(tip_cov))
    pivot_std = np.sqrt(np.diag(cov6[3:, 3:]))
    idx = np.flatnonzero(st.active)
    _, s, ok = _residual_lengths(camera, st.leds, st.p, st.q, st.R[idx], st.uv[idx], st.mask[idx])
    rms_px = float(np.sqrt(np.mean(s[ok] ** 2)))
    # (computed at unit noise and scaled: the fitted sigma of noise-free data may be 0)
    bound = crlb(camera, target, st.p, st.q, st.R[idx], 1.0, seen=st.mask[idx] & ok) * sigma**2
    spread_axes = axis_spread_deg(st.R[idx])
    if not st.converged:
        warnings.append("Levenberg-Marquardt stopped at max_iterations before converging")
    n_rej = len(rejected)
    if n_rej > 0.3 * (n_rej + idx.size):
        warnings.append(f"{n_rej} of {n_rej + idx.size} frames were rejected")
    M = int(ok.sum())
    K = idx.size
    budget = _budget(
        camera, target, st, np.where(np.isfinite(tip_cov), tip_cov, 0.0), opt, prior,
        fitted_intrinsics,
    )  # fmt: skip
    budget, f_noise, budget_warning = net_of_inputs(budget, sigma**2 * max(dof, 1), dof)
    if budget_warning:
        warnings.append(budget_warning)
    if f_noise != 1.0:  # tip_std is the image-noise part: net of the declared inputs
        tip_cov = tip_cov * f_noise
        bound = bound * f_noise  # the bound too: the images' own noise, not the inputs' share
        tip_std = np.sqrt(np.diag(tip_cov))
    details = MLDetails(
        pivot_std=pivot_std,
        pivot_cov=cov6[3:, 3:],
        sigma_px=sigma,
        sigma_image_px=sigma * np.sqrt(f_noise),
        model_misfit=None
        if fit.adequacy is None
        else {"ratio": fit.adequacy.ratio, "p_value": fit.adequacy.p_value, "std_factor": misfit},
        dof=dof,
        iterations=st.iterations,
        converged=st.converged,
        crlb_tip_std=np.sqrt(np.diag(bound)),
        frame_rms_px=dict(fit.frame_rms),
        rejected_points=[points[key] for key in sorted(points)],
        rotation_spread_deg=spread_axes,
        loss=opt.loss,
        point_threshold_sigma=float(
            opt.point_threshold or np.sqrt(chi2_isf(opt.false_rejection_rate / max(M, 1), 2))
        ),
        n_points=M,
        n_frames=K,
        **budget_details(budget, np.isfinite(tip_std)),
    )
    result = CalibrationResult(
        method="ml",
        tip=st.p.copy(),
        tip_std=tip_std,
        tip_cov=tip_cov,
        pivot=st.q.copy(),
        rms_px=rms_px,
        frames_used=tuple(st.names[k] for k in idx),
        frames_rejected=dict(rejected),
        warnings=tuple(warnings),
        details=details,
    )
    if not layout_prior:  # (a step of --refine-target, whose layout is not the file's)
        return result, None
    return with_tip_interval(
        result, camera, fit.st, prior, sigma, dof, opt, target.led_std, fit.weights, profiled,
        last,
    )  # fmt: skip
