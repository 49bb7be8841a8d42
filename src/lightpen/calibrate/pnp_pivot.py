"""Baseline: algebraic pivot calibration over per-frame PnP poses, as tracker software does."""

from __future__ import annotations

import numpy as np

from ..camera import Camera
from ..errors import DegenerateError
from ..geometry import rotvec_to_matrix
from ..model.bundle import linearize, pose_candidates, refine_pose_candidates
from ..model.prepare import prepare_frames
from ..observations import Frame
from ..target import Target
from ..tracked.pivot import solve_pivot
from .declared_inputs import declared_budget, declares_inputs, with_declared_inputs
from .details import PivotDetails
from .ml.adequacy import check_session
from .result import CalibrationResult

__all__ = ["calibrate_pivot", "frame_poses", "pose_response"]

MIN_FRAMES = 3


def frame_poses(camera: Camera, target: Target, frames: list[Frame], info: list | None = None):
    """Per-frame poses: IPPE's candidates refined in raw pixels, the best kept
    (:func:`lightpen.model.bundle.refine_pose_candidates`, the refinement the joint fit starts
    from).

    Parameters
    ----------
    camera, target, frames
    info : list, optional
        If given, receives per pose its pixel Jacobian (2M, 6) with respect to (rotation vector
        applied on the left, translation) and its number of points, for the pose covariances.

    Returns
    -------
    names : list of str
    rotations : ndarray of shape (K, 3, 3)
    translations : ndarray of shape (K, 3)
    rms : ndarray of shape (K,)
        Reprojection RMS per frame, px.
    rejected : dict of str to str
    """
    prepared, rejected = prepare_frames(camera, frames)
    jobs = []
    for f in prepared:
        uv = np.full((target.n_leds, 2), np.nan)
        uv[f.index] = f.uv
        jobs.append([(R, t, uv) for R, t in pose_candidates(target.leds[f.index], f.xn)])
    refined = refine_pose_candidates(camera, target.leds, jobs, max_iterations=50, tolerance=1e-12)
    names, Rs, ts, rms = [], [], [], []
    for f, job, best in zip(prepared, jobs, refined):
        if not best:
            rejected[f.name] = "PnP found no pose"
            continue
        R, t, r = best[0]
        names.append(f.name)
        Rs.append(R)
        ts.append(t)
        rms.append(r)
        if info is not None:
            lin = linearize(camera, target.leds, np.zeros(3), t, R[None], job[0][2][None])
            seen = f.index
            J = np.concatenate([lin.J_rot[0, seen], lin.J_pq[0, seen, :, 3:]], axis=-1)
            info.append((J.reshape(-1, 6), len(seen)))
    return (
        names,
        np.array(Rs).reshape(-1, 3, 3),
        np.array(ts).reshape(-1, 3),
        np.array(rms),
        rejected,
    )


def _skew(v: np.ndarray) -> np.ndarray:
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _propagated_cov(Rs, ts, tip, info, rms_px) -> np.ndarray | None:
    """Covariance of the algebraic (p, q) propagated from every frame's PnP pose covariance.

    The image noise is pooled over all frames' reprojection residuals (2M - 6K degrees of
    freedom); each pose's covariance sigma^2 (J^T J)^-1 maps to the covariance of its residual
    R_k p + t_k - q through [-[R_k p]x, I]; the least-squares solution's covariance is then
    A^+ Sigma A^+^T. The usual sigma^2 (A^T A)^-1 assumes residuals that are independent and
    equal on every axis, which PnP poses (depth and the tilt about the bar far worse than the
    rest, and correlated) are not.
    """
    K = len(Rs)
    n_pts = np.array([m for _, m in info])
    dof = 2 * n_pts.sum() - 6 * K
    if dof <= 0:
        return None
    ssr = np.sum(np.asarray(rms_px) ** 2 * n_pts)  # px^2, as the Jacobians
    sigma2 = ssr / dof
    A = np.zeros((3 * K, 6))
    A[:, :3] = Rs.reshape(3 * K, 3)
    A[:, 3:] = -np.tile(np.eye(3), (K, 1))
    Sigma = np.zeros((3 * K, 3 * K))
    for k, (J, _) in enumerate(info):
        JtJ = J.T @ J
        try:
            C = sigma2 * np.linalg.inv(JtJ)
        except np.linalg.LinAlgError:
            return None
        G = np.hstack([-_skew(Rs[k] @ tip), np.eye(3)])
        Sigma[3 * k : 3 * k + 3, 3 * k : 3 * k + 3] = G @ C @ G.T
    Ap = np.linalg.pinv(A)
    cov = Ap @ Sigma @ Ap.T
    return 0.5 * (cov + cov.T)


def _stacked(target: Target, prepared: list) -> np.ndarray:
    """The frames' raw pixels as (K, N, 2), NaN where an LED is not seen."""
    uv = np.full((len(prepared), target.n_leds, 2), np.nan)
    for k, f in enumerate(prepared):
        uv[k, f.index] = f.uv
    return uv


def pose_response(camera: Camera, target: Target, prepared: list, Rs: np.ndarray, ts: np.ndarray):
    """Every frame's pose redone on moved inputs: one Newton step from (Rs, ts).

    Parameters
    ----------
    camera : Camera
        The camera the poses were refined with.
    target : Target
    prepared : list of PreparedFrame
        The frames of the poses, in their order.
    Rs : ndarray of shape (K, 3, 3)
    ts : ndarray of shape (K, 3)
        Their converged poses, target to camera, mm.

    Returns
    -------
    callable
        ``poses(camera, prepared) -> (Rs, ts, residuals)``: the poses of the frames read with
        that camera and those (moved) pixels, to first order, and their reprojection residuals
        (px, the seen points' stacked).
    """
    zero = np.zeros(3)
    uv0 = _stacked(target, prepared)
    lin0 = linearize(camera, target.leds, zero, ts, Rs, uv0)
    seen = np.all(np.isfinite(uv0), axis=-1) & lin0.in_front
    J = np.concatenate([lin0.J_rot, lin0.J_pq[..., 3:]], axis=-1) * seen[..., None, None]

    def gradient(cam, R, t, uv):
        lin = linearize(cam, target.leds, zero, t, R, uv)
        Jx = np.concatenate([lin.J_rot, lin.J_pq[..., 3:]], axis=-1) * seen[..., None, None]
        return np.einsum("knai,kna->ki", Jx, lin.residuals * seen[..., None]), lin

    # The Hessian of each frame's sum of squares by central differences of its gradient: not
    # J^T J alone, whose turn about a nearly collinear target's line is too weak for the
    # residuals' curvature term to be left out.
    H = np.zeros((len(Rs), 6, 6))
    for j in range(6):
        e = np.eye(6)[j] * (1e-6 if j < 3 else 1e-4)  # rad, mm
        up = gradient(camera, rotvec_to_matrix(np.tile(e[:3], (len(Rs), 1))) @ Rs, ts + e[3:], uv0)
        down = gradient(
            camera, rotvec_to_matrix(np.tile(-e[:3], (len(Rs), 1))) @ Rs, ts - e[3:], uv0
        )
        H[:, :, j] = (up[0] - down[0]) / (2 * e[j])
    H = 0.5 * (H + np.swapaxes(H, 1, 2))
    g0 = gradient(camera, Rs, ts, uv0)[0]

    def poses(cam: Camera, moved: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        g, lin = gradient(cam, Rs, ts, _stacked(target, moved))
        d = -np.linalg.solve(H, (g - g0)[..., None])[..., 0]
        res = lin.residuals + np.einsum("knai,ki->kna", J, d)
        R = np.einsum("kij,kjl->kil", rotvec_to_matrix(d[:, :3]), Rs)
        return R, ts + d[:, 3:], res[seen].ravel()

    return poses


PIVOT_NOISE = (
    "each frame's PnP pose covariance from the image noise pooled over the frames' "
    "reprojection residuals"
)


def calibrate_pivot(
    camera: Camera, target: Target, frames: list[Frame], options: None = None
) -> CalibrationResult:
    """Algebraic pivot calibration: solve [R_k, -I][p; q] = -t_k over all frames' PnP poses.

    Parameters
    ----------
    camera : Camera
    target : Target
    frames : list of Frame
        Any pivot frames (groups are ignored).
    options : None
        The method has none (the parameter is there for
        :class:`lightpen.calibrate.CalibrationMethod`).
    """
    if options is not None:
        raise TypeError(f"calibrate_pivot takes no options, got {type(options).__name__}")
    check_session(camera, target, frames)
    info: list = []
    names, Rs, ts, rms, rejected = frame_poses(camera, target, frames, info)
    if len(names) < MIN_FRAMES:
        raise DegenerateError(
            f"{len(names)} usable frames; pivot calibration needs at least {MIN_FRAMES}",
            "observations",
        )
    sol = solve_pivot(Rs, ts)
    full = _propagated_cov(Rs, ts, sol.tip, info, rms) if sol.ok else None
    cov = (sol.cov if full is None else full)[:3, :3]
    std = np.sqrt(np.abs(np.diag(cov)))
    warnings = []
    if not sol.ok:
        warnings.append(
            "the poses do not determine the tip (rank-deficient pivot system): they need "
            "rotations about two different axes"
        )
        std = np.full(3, np.inf)
        tip = np.full(3, np.nan)
    else:
        tip = sol.tip
    details = PivotDetails(pivot_rms_mm=sol.rms, pivot_residuals_mm=sol.residuals)
    details, f = _with_budget(details, camera, target, frames, names, Rs, ts, cov, std)
    cov, std = cov * f, std * np.sqrt(f)  # the image noise's part, net of the declared inputs
    return CalibrationResult(
        method="pivot",
        tip=tip,
        tip_std=std,
        tip_cov=cov,
        pivot=sol.pivot,
        rms_px=float(np.sqrt(np.mean(rms**2))),
        frames_used=tuple(names),
        frames_rejected=rejected,
        warnings=tuple(warnings),
        details=details,
    )


def _response(camera, target, prepared, Rs, ts):
    """Pivot's tip and pose residuals on moved inputs (:data:`.declared_inputs.Response`): each
    frame's pose by one Newton step from (Rs, ts) (:func:`pose_response`), solved again."""
    poses = pose_response(camera, target, prepared, Rs, ts)

    def response(cam, moved):
        R, t, res = poses(cam, moved)
        return solve_pivot(R, t).tip, res

    return response


def _with_budget(details, camera, target, frames, names, Rs, ts, cov, std):
    """The details with the declared inputs' budget (:mod:`.declared_inputs`), and the factor
    on the image noise's variance that leaves out their residuals."""
    prepared: list = []
    response = None
    if declares_inputs(camera, target):  # (else the budget is the image noise alone)
        by_name = {f.name: f for f in prepare_frames(camera, frames)[0]}
        prepared = [by_name[n] for n in names]
        response = _response(camera, target, prepared, Rs, ts)

    budget, f = declared_budget(
        response, camera, target, prepared, {n: (R, t) for n, R, t in zip(names, Rs, ts)}, cov,
        PIVOT_NOISE, "pivot", sum(2 * p.index.size - 6 for p in prepared),
    )  # fmt: skip
    return with_declared_inputs(details, budget, np.isfinite(std)), f
