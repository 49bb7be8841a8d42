"""Baseline: algebraic pivot calibration over per-frame PnP poses, as tracker software does."""

from __future__ import annotations

import numpy as np

from ..camera import Camera
from ..errors import DegenerateError
from ..observations import Frame
from ..pose import pnp_pose
from ..target import Target
from .frames import prepare_frames
from .pivot import solve_pivot
from .result import CalibrationResult

__all__ = ["calibrate_pivot", "frame_poses"]

MIN_FRAMES = 3


def frame_poses(camera: Camera, target: Target, frames: list[Frame]):
    """Per-frame IPPE + LM poses.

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
    names, Rs, ts, rms = [], [], [], []
    for f in prepared:
        pose = pnp_pose(target.leds[f.index], f.xn, camera.pixel_scale())
        if pose is None:
            rejected[f.name] = "PnP found no pose"
            continue
        names.append(f.name)
        Rs.append(pose.R)
        ts.append(pose.t)
        rms.append(pose.rms * camera.pixel_scale())
    return (
        names,
        np.array(Rs).reshape(-1, 3, 3),
        np.array(ts).reshape(-1, 3),
        np.array(rms),
        rejected,
    )


def calibrate_pivot(camera: Camera, target: Target, frames: list[Frame]) -> CalibrationResult:
    """Algebraic pivot calibration: solve [R_k, -I][p; q] = -t_k over all frames' PnP poses.

    Parameters
    ----------
    camera : Camera
    target : Target
    frames : list of Frame
        Any pivot frames (groups are ignored).
    """
    names, Rs, ts, rms, rejected = frame_poses(camera, target, frames)
    if len(names) < MIN_FRAMES:
        raise DegenerateError(
            f"{len(names)} usable frames; pivot calibration needs at least {MIN_FRAMES}",
            "observations",
        )
    sol = solve_pivot(Rs, ts)
    cov = sol.cov[:3, :3]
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
        details={"pivot_rms_mm": sol.rms, "pivot_residuals_mm": sol.residuals},
    )
