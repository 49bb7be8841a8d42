"""The tip's 95 % interval from the profile likelihood of the joint fit.

The joint fit is nonlinear least squares (with the layout's prior when the target file declares
``led_std``); its linearised covariance gives a symmetric interval, tip -/+ t * std, that is
right only as far as the model is linear over the interval. The profile likelihood does not
linearise: for each tip coordinate the fit is redone with that coordinate held at trial values,
every other unknown (the pivot, each frame's rotation, the layout's shape, the camera's
intrinsics where the camera file declares their std) refitted, and the interval's ends are where
the objective (SSR / sigma^2 plus the priors' chi^2) has risen by
t^2, Student's t of the fit's degrees of freedom at 97.5 %. Each end is found by secant steps on
the signed root of the rise (linear in the coordinate for a linear model) from the linearised
end: 1-3 warm-started refits per end.

Written by hand: the refits are the joint fit's own Schur-reduced Levenberg-Marquardt steps
(:func:`~lightpen.calibrate.ml.solver._solve_damped`) over the free directions less the held
coordinate; no library profiles this arrow-shaped problem at this cost.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy import special

from ...model.bundle import linearize, normal_blocks
from .intrinsics_marginal import marginal_ends
from .layout_prior import _shape_basis, shape_information
from .profile import _frame_covariances, _Intrinsics, _Problem, _refit, profile_interval

__all__ = ["NONLINEARITY", "tip_interval", "with_tip_interval"]


def _problem_of(camera, fit_st, prior, sigma: float, opt, led_std, weights, intrinsics=None):
    """The objective of a finished fit, its state (p, q, R, z, k) and free directions.

    ``intrinsics`` (the camera file's camera, its :class:`IntrinsicsFit`): the intrinsics
    among the unknowns, from their fitted offsets, under the file's std.
    """
    idx = np.flatnonzero(fit_st.active)
    N = fit_st.leds.shape[0]
    if prior is None:
        st = fit_st
        lin = linearize(camera, st.leds, st.p, st.q, st.R[idx], st.uv[idx])
        w = (st.mask[idx] & lin.in_front).astype(float)
        if weights is not None:
            w = w * weights
        basis, Lz, z, T = np.zeros((3 * N, 0)), np.zeros((0, 0)), np.zeros(0), st.T
    else:
        st = prior.st
        basis = _shape_basis(fit_st.leds, np.ravel(led_std) == 0)
        Lz = basis.T @ shape_information(fit_st.leds, led_std) @ basis
        z = basis.T @ np.ravel(st.leds - fit_st.leds)
        w, T = prior.weights, prior.T
    ki, k = None, np.zeros(0)
    if intrinsics is not None:
        file_camera, ifit = intrinsics
        std = np.asarray(ifit.prior_std, dtype=np.float64)
        lam = np.where(np.isfinite(std), 1.0 / np.maximum(std, 1e-300) ** 2, 0.0)
        ki, k = _Intrinsics(file_camera, np.asarray(ifit.index), np.diag(lam)), ifit.offset.copy()
        nk = k.size
        T = np.block([[T, np.zeros((T.shape[0], nk))], [np.zeros((nk, T.shape[1])), np.eye(nk)]])
    pb = _Problem(camera, fit_st.leds, basis, Lz, st.uv[idx], w, sigma, opt, ki)
    return pb, (st.p.copy(), st.q.copy(), st.R[idx].copy(), z, k), T


def _shared_covariance(pb: _Problem, state, T) -> np.ndarray:
    """The covariance of the shared unknowns (tip, pivot, layout shape, intrinsics) of the
    linearised objective (image noise and the priors), in their units squared."""
    blk = normal_blocks(pb.linearize(*state), pb.weights)
    _, P, _ = _frame_covariances(blk, T, pb.prior())
    return pb.sigma**2 * P


def tip_interval(
    camera, fit_st, prior, sigma: float, dof: int, opt, led_std=None, weights=None,
    intrinsics=None,
) -> tuple[np.ndarray, np.ndarray, tuple | None, tuple]:  # fmt: skip
    """The profile likelihood's 95 % interval of each tip coordinate, against the linearised one.

    Parameters
    ----------
    camera : Camera
        The camera the fit is at.
    fit_st : _State
        The finished joint fit (the file's layout).
    prior : LayoutPriorFit or None
        Its refit with the layout's shape under the file's ``led_std``, if declared.
    sigma : float
        The fit's image noise, px.
    dof : int
        Its degrees of freedom (the level is Student's t of them, squared).
    opt : MLOptions
    led_std : ndarray of shape (N, 3), optional
    weights : ndarray of shape (K, N), optional
    intrinsics : tuple (Camera, IntrinsicsFit), optional
        The camera file's camera and the intrinsics fitted under its ``intrinsics_std``
        (:mod:`.intrinsics_prior`): they are profiled too, under that std. The tip's response
        to them is not linear at a distance: on the paper's bar at 1900 mm (0.15 px, 8 % of
        the LEDs missing) the tip's x moves further between the fitted and the real pixel
        aspect than the linear response says, and tip -/+ 1.96 total std missed x in 10 % of
        200 sessions (``benchmarks/method_honesty.py``).

    Returns
    -------
    factor : ndarray of shape (3, 2)
        Each end's distance from the estimate over the linearised half-width (1 for a linear
        model; inf where the coordinate is not free).
    ends : ndarray of shape (3, 2)
        The profile interval, mm.
    better : tuple or None
        A state (p, q, R, z, k) of lower objective than the fit's, found on a profile: the fit
        is not at its optimum, and ``factor`` and ``ends`` are not to be used.
    optimum : tuple
        (tip, pivot) at the objective's optimum, the interval's centre, mm: the fit's, or with
        the intrinsics among the unknowns the joint optimum of every unknown under both priors
        (the fit reaches the intrinsics and the layout's shape one after the other).
    """
    level = float(special.stdtrit(max(dof, 1), 0.975)) ** 2
    pb, state, T = _problem_of(camera, fit_st, prior, sigma, opt, led_std, weights, intrinsics)
    # at the optimum of this objective, by the profile's own refits: the intrinsics' fit
    # weighed their prior by the images' own noise, and a lower objective found on a profile
    # must be another optimum, not the same one polished
    state, _ = _refit(pb, state, T)
    cov = _shared_covariance(pb, state, T)
    std = np.sqrt(np.clip(np.diag(cov)[:3], 0.0, None))
    free = np.linalg.norm(T[:3], axis=1) > 1e-9
    std = np.where(free, std, np.inf)
    ends, better = profile_interval(pb, state, T, std, level)
    if better is None:
        ends, better = marginal_ends(pb, state, T, cov, ends, level)
    half = np.sqrt(level) * std
    with np.errstate(invalid="ignore", divide="ignore"):
        factor = np.stack([(state[0] - ends[:, 0]) / half, (ends[:, 1] - state[0]) / half], axis=1)
    factor[~free] = np.inf
    return factor, ends, better, (state[0].copy(), state[1].copy())


NONLINEARITY = "nonlinearity of the fit"
# a stretch below this (mean of the two ends) is the linearisation's: the ends are found to 1 %
# of the half-width, and 2 % moves no figure of the total std beyond its sampling error
_STRETCH_MIN = 1.02


NOT_OPTIMAL = (
    "the profile likelihood still found a lower objective than the fit's after restarting the "
    "fit from it: the likelihood has several optima; the tip's interval is the linearised one"
)


def with_tip_interval(
    result, camera, fit_st, prior, sigma: float, dof: int, opt, led_std=None, weights=None,
    intrinsics=None, last: bool = True,
):  # fmt: skip
    """The result with its 95 % interval and its total std widened where the fit is not linear.

    The profile likelihood (:func:`tip_interval`) gives, per end, the factor by which the
    linearised half-width must be stretched. Every source of the budget is stretched alike: the
    interval is tip -/+ factor * t * ``tip_std_total``. Where the interval is wider than the
    linearised one on average (by more than 2 %), the budget gets one more source,
    ``nonlinearity of the fit``,
    whose variance brings the total std to the interval's mean half-width over t (the total std
    is never narrowed). The result's tip and pivot are the interval's centre, the optimum of the
    objective it profiles (:func:`tip_interval`); with the intrinsics among the unknowns that is
    where the fit's one-after-the-other steps stopped short of, by up to one std.

    Parameters
    ----------
    result : CalibrationResult
        ``ml``'s, with :class:`~lightpen.calibrate.details.MLDetails`.
    camera, fit_st, prior, sigma, dof, opt, led_std, weights, intrinsics
        As :func:`tip_interval`.
    last : bool
        Where a profile finds a lower objective than the fit's: False, return the result
        unchanged with that state (the caller restarts the fit from it); True, give the
        linearised interval, with a warning.

    Returns
    -------
    result : CalibrationResult
    better : tuple or None
        The state (p, q, R, z, k) of lower objective, where one was found and not ``last``.
    """
    d = result.details
    factor, _, better, (tip, pivot) = tip_interval(
        camera, fit_st, prior, sigma, dof, opt, led_std, weights, intrinsics
    )
    warnings = tuple(result.warnings)
    if better is not None:
        if not last:
            return result, better
        factor = np.where(np.isinf(factor), factor, 1.0)  # (inf: not free; NaN: not profiled)
        warnings += (NOT_OPTIMAL,)
        tip, pivot = np.asarray(result.tip), np.asarray(result.pivot)
    t = float(special.stdtrit(max(dof, 1), 0.975))
    total = np.asarray(d.tip_std_total, dtype=np.float64)
    ok = np.isfinite(total) & np.all(np.isfinite(factor), axis=1)
    f = np.where(ok[:, None], factor, 1.0)
    s = np.where(ok, total, 0.0)
    half = np.where(ok[:, None], f * (t * s)[:, None], np.inf)
    ends = np.stack([tip - half[:, 0], tip + half[:, 1]], axis=1)
    mean = f.mean(axis=1)
    extra = np.where(ok & (mean > _STRETCH_MIN), (mean**2 - 1.0) * s**2, 0.0)
    cov, budget = np.asarray(d.tip_cov_total, dtype=np.float64), list(d.budget)
    if np.any(extra > 0):
        cov = cov + np.diag(extra)
        budget.append({
            "source": NONLINEARITY,
            "input_std": "the profile likelihood's 95 % interval beyond the linearised one",
            "tip_std": np.sqrt(extra),
        })  # fmt: skip
    details = dataclasses.replace(
        d, tip_interval95=ends, tip_interval_factor=np.where(ok[:, None], factor, np.inf),
        tip_cov_total=cov, tip_std_total=np.sqrt(np.diag(cov)), budget=budget,
    )  # fmt: skip
    return dataclasses.replace(
        result, tip=tip, pivot=pivot, details=details, warnings=warnings
    ), None
