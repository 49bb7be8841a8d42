"""Baseline: Ref. [8]'s position-invariance method extended to a planar target.

The same Levenberg-Marquardt as the paper's step 1, but over all three offsets at once:
X = (dx, dy, dz, x0, y0, z0), with the LEDs at (x_i + dx, y_i + dy, dz) in the tip frame, so that
the tip seen in frame k is T_k(dx, dy) - dz * n_k (n_k the target normal in the camera frame).
Run on group 1 as in the paper, it cannot tell dz from the distance z0 (Fig. 4): the normal barely
changes under in-plane rotations. The result then flags z as unobservable or poorly observed.

z counts as observed only if the frames' normals spread over at least ``min_tilt_span_deg``
(sqrt(12) times their RMS angle about the mean normal: the span, for evenly spread tilts). The
normals come from the same noisy poses as T_k, so with little tilt the fit is an
errors-in-variables regression, biased towards dz = 0, whose residual-based covariance is far
too optimistic. The result then has no number for z, in the tip or in ``details.corrections``;
:func:`calibrate_ref8_with_raw` also gives the raw LM values, for studies of the method itself
(the paper's Fig. 4).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.optimize import least_squares

from ..camera import Camera
from ..errors import DegenerateError
from ..model.prepare import prepare_frames
from ..observations import Frame
from ..target import Target
from .declared_inputs import (
    declared_budget,
    declares_inputs,
    least_squares_response,
    with_declared_inputs,
)
from .details import Ref8Details
from .ml.adequacy import check_session
from .monte_carlo import model_points, monte_carlo_budget
from .result import CalibrationResult
from .two_step import (
    TwoStepOptions,
    _frame_gradient,
    check_planar,
    frame_pose_map,
    homography_residuals,
    image_noise_var,
    invariance_solve,
    lm_cov_xyz,
    noise_bias,
    planar_poses,
    poor_fit_note,
    propagated_cov_xyz,
)

__all__ = [
    "calibrate_ref8",
    "calibrate_ref8_with_raw",
    "homography_normal_share",
    "POORLY_OBSERVED_MM",
]

POORLY_OBSERVED_MM = 0.5
"""An axis whose standard deviation exceeds this is reported as poorly observed."""


MAX_TILT_NOISE_SHARE = 0.05
"""z counts as observed only if pose noise is at most this share of the normals' spread.

Over 100 paper-experiment sessions (group 1: in-plane rotations, 1 deg pose noise) the share
was 0.18-0.7 where the tilts still spanned 10 deg, and the fitted z was then pulled to about a
tenth of the true one, 7-11 of its std off: far more than the share alone predicts (the
homography's normals are noisier than the PnP poses that estimate it). Frames tilted on purpose
(10-30 deg) give shares below 0.01."""


def normal_noise_ratio(camera: Camera, target: Target, frames: list[Frame], use) -> float:
    """Share of the spread of the frames' target normals that is pose noise (0..1, or more).

    The normals' noise comes from each frame's PnP pose covariance (image noise pooled over
    the frames' reprojection residuals); the spread is their mean squared distance from their
    mean. An errors-in-variables regression on these normals shrinks dz by about this share.
    """
    from .pnp_pivot import _skew, frame_poses  # noqa: PLC0415 - a sibling baseline

    names = {f.name for f in use}
    info: list = []
    _, Rs, _, rms, _ = frame_poses(camera, target, [f for f in frames if f.name in names], info)
    if len(Rs) < 2:
        return float("inf")
    n_pts = np.array([m for _, m in info])
    dof = 2 * n_pts.sum() - 6 * len(Rs)
    if dof <= 0:
        return float("inf")
    sigma2 = float(np.sum(rms**2 * n_pts) / dof)  # px^2, as frame_poses' Jacobians
    N = Rs[:, :, 2]
    total = float(np.mean(np.sum((N - N.mean(axis=0)) ** 2, axis=1)))
    noise = 0.0
    for R, (J, _) in zip(Rs, info):
        try:
            C = sigma2 * np.linalg.inv(J.T @ J)[:3, :3]
        except np.linalg.LinAlgError:
            return float("inf")
        S = _skew(R[:, 2])
        noise += float(np.trace(S @ C @ S.T))
    noise /= len(Rs)
    return noise / total if total > 0 else float("inf")


def homography_normal_share(use: list, leds_xy: np.ndarray, shift_xy) -> float:
    """:func:`normal_noise_ratio` of the normals ref8 fits with: the paper's homographies'.

    The homography has two degrees of freedom more than a pose and reads a frame's tilt from
    the perspective of its LEDs alone: on the paper's bar at 1900 mm its normals' noise is
    about 30 times the PnP poses' (in variance), so the PnP poses' share of 0.047 was a
    homography's share of 1.7 in the two of 200 experiment sessions where z passed the PnP
    test, and their z was 7 std off (pulled from -0.97 to -0.15 mm).

    Parameters
    ----------
    use : list of PreparedFrame
    leds_xy : ndarray of shape (N, 2)
        The LEDs in the plane, relative to the nominal tip, mm.
    shift_xy : array_like of shape (2,)
        The fit's (dx, dy).

    Returns
    -------
    float
        The normals' noise (each frame's, from the image noise pooled over the homographies'
        residuals through its homography) over their mean squared spread; inf without one.
    """
    sigma2, dof = image_noise_var(use, leds_xy, shift_xy, "homography")
    if dof <= 0 or len(use) < 2:
        return float("inf")
    xy = leds_xy + np.asarray(shift_xy, dtype=np.float64)
    N = np.array([p.R[:, 2] for p in planar_poses(use, leds_xy, shift_xy, "homography")])
    total = float(np.mean(np.sum((N - N.mean(axis=0)) ** 2, axis=1)))
    noise = sigma2 * np.mean(
        [np.sum(_frame_gradient(f, xy, "homography", lambda p: p.R[:, 2]) ** 2) for f in use]
    )
    return float(noise / total) if total > 0 else float("inf")


def calibrate_ref8(
    camera: Camera,
    target: Target,
    frames: list[Frame],
    options: TwoStepOptions | None = None,
) -> CalibrationResult:
    """Ref. [8] extended to a planar target: position-invariance LM over (dx, dy, dz).

    Uses the group-1 frames when the frames carry groups (as the paper does), else all frames.
    An axis the frames cannot observe has no number: NaN in ``tip`` and in
    ``details.corrections``, infinite std.

    Parameters
    ----------
    camera : Camera
    target : Target
        Planar target; its ``tip`` is the nominal tip.
    frames : list of Frame
    options : TwoStepOptions, optional
        ``pose_method`` and ``min_frames`` apply.
    """
    return calibrate_ref8_with_raw(camera, target, frames, options)[0]


def calibrate_ref8_with_raw(
    camera: Camera,
    target: Target,
    frames: list[Frame],
    options: TwoStepOptions | None = None,
) -> tuple[CalibrationResult, np.ndarray]:
    """:func:`calibrate_ref8`'s result and the raw LM corrections, for studies of the method.

    Parameters
    ----------
    camera, target, frames, options
        As :func:`calibrate_ref8`.

    Returns
    -------
    result : CalibrationResult
        As :func:`calibrate_ref8` returns it.
    raw : ndarray of shape (3,)
        The LM's corrections (dx, dy, dz), mm, as ``details.corrections`` (but for their
        correction of the image noise's bias, two-step's ``noise_bias``) but also for an
        axis the result leaves out (the paper's Fig. 4: dz cannot be told from the distance on
        in-plane rotations); never a measurement.
    """
    opt = options or TwoStepOptions()
    plane_z = check_planar(target, "ref8")
    check_session(camera, target, frames, opt.max_noise_px)
    prepared, rejected = prepare_frames(camera, frames, target)
    if any(f.group == 1 for f in prepared):
        for f in prepared:
            if f.group != 1:
                rejected[f.name] = "ref8 uses group 1 frames only (as in the paper)"
        use = [f for f in prepared if f.group == 1]
    else:
        use = prepared
    if len(use) < opt.min_frames:
        raise DegenerateError(
            f"{len(use)} usable frames; ref8 needs at least {opt.min_frames}", "observations"
        )
    leds_xy = target.leds[:, :2] - target.tip[:2]

    def positions(X, frames):
        return _positions(frames, leds_xy, X, opt.pose_method)

    def residuals(X, frames):
        return (positions(X, frames)[0] - X[3:]).ravel()

    def solve(frames):
        T_first = positions(np.zeros(3), frames[:1])[0][0]
        return least_squares(
            residuals, np.concatenate([np.zeros(3), T_first]), args=(frames,), method="lm",
            x_scale="jac",
            xtol=1e-15, ftol=1e-15, gtol=1e-15,
        )  # fmt: skip

    sol = solve(use)
    cov = _noise_cov(use, leds_xy, sol, opt.pose_method)
    dx, dy, dz = sol.x[:3]
    tip = np.array([target.tip[0] - dx, target.tip[1] - dy, plane_z - dz])
    normals = np.array([p.R[:, 2] for p in positions(sol.x, use)[1]])
    mean = normals.mean(axis=0) / np.linalg.norm(normals.mean(axis=0))
    angles = np.arccos(np.clip(normals @ mean, -1.0, 1.0))
    span = float(np.sqrt(12.0) * np.rad2deg(np.sqrt(np.mean(angles**2))))
    ratio = normal_noise_ratio(camera, target, frames, use)
    if opt.pose_method == "homography":  # (the normals the fit uses: far noisier than PnP's)
        ratio = max(ratio, homography_normal_share(use, leds_xy, (dx, dy)))
    eiv = bool(ratio > MAX_TILT_NOISE_SHARE)
    if span < opt.min_tilt_span_deg or eiv:
        cov[2, :] = cov[:, 2] = np.inf
    std = np.sqrt(np.abs(np.diag(cov)))
    tip[~np.isfinite(std)] = np.nan  # no number for an axis the poses cannot observe
    warnings = _axis_warnings(camera, target, use, std, span, ratio, opt)
    T, poses = positions(sol.x, use)
    rms_px = float(np.sqrt(np.mean([p.rms**2 for p in poses])) * camera.pixel_scale())
    raw = np.array([dx, dy, -dz])
    details = Ref8Details(
        pose_method=opt.pose_method,
        corrections=[float(v) if np.isfinite(e) else np.nan for v, e in zip(raw, std)],
        positions=T,
        repeatability_mm=T.std(axis=0, ddof=1),
        tilt_span_deg=span,
        tilt_noise_share=ratio,
    )
    details, f, mc = _with_budget(
        details, camera, target, frames, use, sol, residuals, cov, leds_xy, opt
    )
    cov = mc if mc is not None else cov * f  # the image noise's part
    std = np.sqrt(np.abs(np.diag(cov))) if mc is not None else std * np.sqrt(f)  # net of inputs
    if opt.pose_method == "homography":  # the image noise's own bias (two-step's, the same LM)
        dx, dy, dz = _debiased(use, leds_xy, sol.x, np.isfinite(cov[2, 2]), f)
        tip = np.array([target.tip[0] - dx, target.tip[1] - dy, plane_z - dz])
        tip[~np.isfinite(std)] = np.nan
        fixed = np.array([dx, dy, -dz])
        details = dataclasses.replace(
            details,
            corrections=[float(v) if np.isfinite(e) else np.nan for v, e in zip(fixed, std)],
        )
    result = CalibrationResult(
        method="ref8",
        tip=tip,
        tip_std=std,
        tip_cov=cov,
        pivot=sol.x[3:],
        rms_px=rms_px,
        frames_used=tuple(f.name for f in use),
        frames_rejected=rejected,
        warnings=tuple(warnings),
        details=details,
    )
    return result, raw


def _noise_cov(use, leds_xy, sol, pose_method: str) -> np.ndarray:
    """The image noise's covariance of (dx, dy, dz), mm^2: each frame's position through its
    pose from the image noise pooled over the pose fits (frames differ: one that misses an LED
    off the bar's line turns about the bar far more freely), by the LM's sandwich; the
    positions' own scatter where no pose fit has a residual to spare."""
    sigma2, dof = image_noise_var(use, leds_xy, sol.x[:2], pose_method)
    if dof <= 0:
        return lm_cov_xyz(sol)[:3, :3].copy()
    xy, dz = leds_xy + sol.x[:2], sol.x[2]

    def position(p):
        return p.t - dz * p.R[:, 2]

    C = [sigma2 * G @ G.T for G in (_frame_gradient(f, xy, pose_method, position) for f in use)]
    return propagated_cov_xyz(sol.jac, np.array(C))[:3, :3].copy()


def _debiased(use, leds_xy, x, z_observed: bool, f: float) -> np.ndarray:
    """(dx, dy, dz) of the LM's estimate ``x`` less the image noise's bias of them
    (:func:`~lightpen.calibrate.two_step.noise_bias`, the pooled noise scaled by ``f``, net of
    the declared inputs); dz held where it is not observed."""
    observed = np.ones(x.size, bool)
    observed[2] = z_observed
    sigma2 = image_noise_var(use, leds_xy, x[:2], "homography")[0] * f
    raw, bias = noise_bias(
        lambda sets: invariance_solve(sets, leds_xy, x, True, observed), use, sigma2
    )
    return raw[:3] - bias[:3]


def _positions(frames, leds_xy, X, pose_method: str) -> tuple:
    """Each frame's tip position T_k(dx, dy) - dz n_k (K, 3), camera frame, mm, and its pose."""
    poses = planar_poses(frames, leds_xy, X[:2], pose_method)
    return np.array([p.t - X[2] * p.R[:, 2] for p in poses]), poses


REF8_NOISE = (
    "each frame's position through its pose from the image noise pooled over the frames' pose "
    "fits; the estimate corrected for the image noise's own bias (second order)"
)


def _with_budget(details, camera, target, frames, use, sol, residuals, cov, leds_xy, opt):
    """The details with the declared inputs' budget (:mod:`.declared_inputs`): the tip's
    response is one Newton step of the LM from its estimate; the factor on the image noise's
    variance (pooled over the pose fits: ``cov``'s and the bias correction's) that leaves out
    their residuals; and the image noise's covariance (``cov`` times it, or the Monte-Carlo
    spread of :mod:`.monte_carlo` where ``opt.mc_draws`` asks for it)."""
    names = [f.name for f in use]
    poses = {}
    if declares_inputs(camera, target):  # (else the budget is the image noise alone)
        poses = frame_pose_map(camera, target, frames, names)

    observed = np.ones(sol.x.size, bool)
    observed[2] = np.isfinite(cov[2, 2])  # (an unobserved dz is held: z is reported as such)
    constant = np.array([False, False, False, True, True, True])  # (the pivot's columns: -I)
    fit = least_squares_response(residuals, sol.x, use, observed, constant)

    def response(cam, moved):
        by = {f.name: f for f in moved}
        X = fit([by[n] for n in names])
        res = homography_residuals(cam, leds_xy, [by[n] for n in names])
        return np.array([-X[0], -X[1], -X[2]]), res  # the tip less its nominal

    dof = sum(2 * f.index.size - 8 for f in use)
    budget, f = declared_budget(response, camera, target, use, poses, cov, REF8_NOISE, "ref8", dof)
    shown, noise = np.isfinite(np.diag(cov)), None
    if opt.mc_draws > 0 and opt.pose_method == "homography":
        budget = _monte_carlo(budget, camera, target, use, sol, leds_xy, shown, f, opt)
        noise = np.where(shown[:, None] & shown[None, :], budget.items[0].cov, cov)
    return with_declared_inputs(details, budget, shown), f, noise


def _monte_carlo(budget, camera, target, use, sol, leds_xy, shown, f, opt):
    """The budget's items from :func:`~.monte_carlo.monte_carlo_budget`: the LM rerun to its
    minimum on draws at its estimate."""

    def model_at(frames, X):
        poses = planar_poses(frames, leds_xy, X[:2], "homography")
        return model_points(frames, leds_xy, X[:2], -X[2], X[3:], np.array([p.R for p in poses]))

    def solve_many(sets):  # dz free, as the LM's (x and y follow its flat direction)
        X = invariance_solve(sets, leds_xy, sol.x, True)
        return -X[:, :3]  # the tip less its nominal: (-dx, -dy, -dz)

    sigma2 = image_noise_var(use, leds_xy, sol.x[:2], "homography")[0] * f
    return monte_carlo_budget(
        budget, solve_many, model_at(use, sol.x), camera, target, sigma2, shown, -sol.x[:3],
        opt.mc_draws, opt.mc_rng,
    ).budget  # fmt: skip


def _axis_warnings(camera, target, use, std, span, ratio, opt) -> list[str]:
    """Why each axis of the tip is not, or poorly, observed from the frames ref8 used."""
    warnings = []
    axes = "xyz"
    for i in range(3):
        if not np.isfinite(std[i]):
            if i == 2 and span >= opt.min_tilt_span_deg:
                why = (
                    f": {100 * min(ratio, 1):.0f} % of the frames' tilt spread ({span:.1f} deg) "
                    "is pose noise, which pulls the fitted z towards 0 (errors in variables); "
                    "add frames tilted about the target's y axis"
                )
            elif i == 2:
                why = (
                    f": the frames' tilts spread over only {span:.1f} deg (< "
                    f"{opt.min_tilt_span_deg:g}); in-plane rotations alone cannot separate the "
                    "tip's z from the distance, add frames tilted about the target's y axis"
                )
            else:
                why = ": the frames need in-plane rotations about the target's z axis"
            note = poor_fit_note(camera, target, use)
            note = f"; but {note}" if note else ""
            warnings.append(f"{axes[i]} of the tip is not observable from these poses{why}{note}")
        elif std[i] > POORLY_OBSERVED_MM:
            warnings.append(
                f"{axes[i]} of the tip is poorly observed: std {std[i]:.2f} mm "
                f"(> {POORLY_OBSERVED_MM} mm); in-plane rotations cannot separate the tip's z "
                "from the distance, add frames tilted about the target's y axis"
                + (f"; but {note}" if (note := poor_fit_note(camera, target, use)) else "")
            )
    return warnings
