"""Per-frame poses and reprojection residuals of a calibration result, for the report.

Two poses per frame, both compared with the raw detected LED centres in pixels (through the
camera's distortion):

* ``free``: the frame's own pose of the LEDs (6 parameters): IPPE's candidates
  (:func:`lightpen.pose.pnp_candidates` on ``camera.normalize(points)``), each refined on the
  raw-pixel residuals by the pivot bundle's per-frame solver
  (:func:`lightpen.model.bundle.refine_frames`, tip at the origin, free pivot), the best
  kept. It does not depend on the calibrated tip at all, so its residuals measure only the
  detection noise and the camera/target models.
* ``pivot``: the pose implied by the result: the rotation R_k is fitted per frame with the
  translation held to t_k = pivot - R_k tip (the tip sits on the calibrated pivot point), so the
  3 rotation parameters are all that is free. Its residuals grow when the calibrated tip and
  pivot do not fit the images; for the joint maximum-likelihood result they are that fit's own
  residuals. Computed only when the result gives every coordinate of tip and pivot.

The constrained rotation is fitted the same way from each IPPE candidate (the planar target's two
mirror solutions); the one that reprojects best is kept.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..calibrate.result import CalibrationResult
from ..camera import Camera
from ..model.bundle import refine_frames
from ..observations import Frame
from ..pose import MIN_LEDS, pnp_candidates
from ..renamed import renamed_attributes
from ..target import Target

__all__ = ["FrameFit", "SessionResiduals", "frame_residuals", "frame_angles_deg"]


@dataclass(frozen=True)
class FrameFit:
    """Poses and residuals of one frame.

    Parameters
    ----------
    name : str
    group : int or None
    index : ndarray of shape (M,)
        0-based indices of the LEDs seen.
    uv : ndarray of shape (M, 2)
        Detected LED centres, raw px.
    free_R : ndarray of shape (3, 3)
    free_t : ndarray of shape (3,)
        The frame's own PnP pose (target2camera).
    free_residuals : ndarray of shape (M, 2)
        Projected minus detected, px, for the PnP pose.
    pivot_R : ndarray of shape (3, 3) or None
        Rotation fitted with t = pivot - R tip (None when not computed).
    pivot_residuals : ndarray of shape (M, 2) or None
    """

    name: str
    group: int | None
    index: np.ndarray
    uv: np.ndarray
    free_R: np.ndarray
    free_t: np.ndarray
    free_residuals: np.ndarray
    pivot_R: np.ndarray | None = None
    pivot_residuals: np.ndarray | None = None

    @property
    def free_rms_px(self) -> float:
        """RMS residual vector length of the PnP pose, px."""
        return _rms(self.free_residuals)

    @property
    def pivot_rms_px(self) -> float:
        """RMS residual vector length of the pivot-constrained pose, px (NaN if not computed)."""
        return float("nan") if self.pivot_residuals is None else _rms(self.pivot_residuals)


@dataclass(frozen=True)
class SessionResiduals:
    """Residuals of every frame the result used.

    Parameters
    ----------
    fits : tuple of FrameFit
        In the order of ``result.frames_used``.
    constrained : bool
        True if the pivot-constrained poses were computed.
    notes : tuple of str
        Why something was not computed (a frame without a pose, a tip axis without a number).
    """

    fits: tuple
    constrained: bool
    notes: tuple = ()

    @property
    def names(self) -> list[str]:
        return [f.name for f in self.fits]

    @property
    def implied_fits(self) -> bool:
        """True if the implied poses fit the images: median RMS at most twice the free one's.

        A result whose tip is far off forces the implied rotations into compromises (rolls
        about the bar of tens of degrees for the algebraic pivot on the paper target), which
        would misreport the orientations; the free poses are then the better picture.
        """
        if not self.constrained or not self.fits:
            return False
        piv = np.median([f.pivot_rms_px for f in self.fits])
        free = np.median([f.free_rms_px for f in self.fits])
        return bool(piv <= 2.0 * free)

    @property
    def rotations(self) -> np.ndarray:
        """Rotations of shape (K, 3, 3) for the orientation plots: the implied poses when they
        fit the images (:attr:`implied_fits`), else the frames' own PnP poses."""
        use = self.implied_fits
        return np.array([f.pivot_R if use else f.free_R for f in self.fits]).reshape(-1, 3, 3)


def _rms(r: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(r * r, axis=1)))) if r.size else float("nan")


def _refine(
    camera, leds, uv, R0, tip, pivot, free: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One frame's pose by :func:`lightpen.model.bundle.refine_frames` (the shared solver).

    free: the 6-parameter pose (R, t) with t = q, tip at the origin; else the rotation alone with
    t = pivot - R tip. Returns the rotation, the translation and the residuals (M, 2), px.
    """
    m = len(leds)
    R, q, _, lin = refine_frames(
        camera, leds, tip, pivot[None], R0[None], uv[None], np.ones((1, m)), free_pivot=free,
        max_iterations=100, tolerance=1e-14,
    )  # fmt: skip
    return R[0], q[0] - R[0] @ tip, lin.residuals[0]


def _free_pose(camera, leds, uv, R0, t0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(R, t) minimising |project(R X + t) - uv|^2, from the start (R0, t0)."""
    return _refine(camera, leds, uv, R0, np.zeros(3), np.asarray(t0, dtype=np.float64), True)


def _pivot_rotation(camera, leds, uv, tip, pivot, R0):
    """Rotation R minimising |project(R (X - tip) + pivot) - uv|^2, from the start R0."""
    R, _, res = _refine(camera, leds, uv, R0, tip, pivot, False)
    return R, res


def frame_residuals(
    result: CalibrationResult, camera: Camera, target: Target, frames: list[Frame]
) -> SessionResiduals:
    """Free and pivot-constrained reprojection residuals of the frames the result used.

    Parameters
    ----------
    result : CalibrationResult
    camera : Camera
    target : Target
        The target file's LEDs (the frame of ``result.tip``).
    frames : list of Frame
        The session's frames; those not in ``result.frames_used`` are ignored.

    Returns
    -------
    SessionResiduals
    """
    by_name = {f.name: f for f in frames}
    notes = []
    tip = np.asarray(result.tip, dtype=np.float64)
    pivot = np.asarray(result.pivot, dtype=np.float64)
    constrained = bool(np.all(np.isfinite(tip)) and np.all(np.isfinite(pivot)))
    if not constrained:
        notes.append(
            "the result has no number for every tip coordinate, so the pose it implies "
            "(t = pivot - R tip) is not defined: only the frames' own PnP residuals are shown"
        )
    fits = []
    for name in result.frames_used:
        f = by_name.get(name)
        if f is None:
            notes.append(f"frame {name!r} is in the result but not among the frames given")
            continue
        idx = np.flatnonzero(f.seen)
        if idx.size < MIN_LEDS:
            notes.append(f"frame {name!r}: only {idx.size} LEDs seen, no pose")
            continue
        uv = f.points[idx]
        leds = target.leds[idx]
        cands = pnp_candidates(leds, camera.normalize(uv))
        if not cands:
            notes.append(f"frame {name!r}: PnP found no pose")
            continue
        free = min(
            (_free_pose(camera, leds, uv, c.R, c.t) for c in cands), key=lambda x: _rms(x[2])
        )
        pR = p_res = None
        if constrained:
            pR, p_res = min(
                (_pivot_rotation(camera, leds, uv, tip, pivot, c.R) for c in cands),
                key=lambda x: _rms(x[1]),
            )
        fits.append(FrameFit(name, f.group, idx, uv, *free, pR, p_res))
    return SessionResiduals(tuple(fits), constrained, tuple(notes))


def frame_angles_deg(rotations: np.ndarray) -> dict:
    """Orientation of each frame relative to the camera, degrees.

    Parameters
    ----------
    rotations : ndarray of shape (K, 3, 3)
        target2camera rotations.

    Returns
    -------
    dict with ndarrays of shape (K,)
        ``in_plane``: rotation about the target's z axis (the paper's gamma), read from the
        in-image direction of the target's x axis (the bar), relative to its circular mean over
        the frames, with the sign made right-handed about the target's z axis whichever way the
        target faces; ``tilt_y``: arcsin of the x axis's optical-axis component (the paper's
        beta, tilt about the target's y axis, 0 when the bar is parallel to the image plane);
        ``tilt_x``: the same for the target's y axis (tilt about the bar).
    """
    R = np.asarray(rotations, dtype=np.float64).reshape(-1, 3, 3)
    a = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    mean = np.arctan2(np.mean(np.sin(a)), np.mean(np.cos(a)))
    # A rotation about the target's z axis turns the bar in the image the same way when z points
    # away from the camera and the opposite way when it faces the camera.
    facing = -1.0 if np.mean(R[:, 2, 2]) < 0 else 1.0
    rel = np.angle(np.exp(1j * (a - mean))) * facing
    return {
        "in_plane": np.rad2deg(rel),
        "tilt_y": np.rad2deg(np.arcsin(np.clip(R[:, 2, 0], -1.0, 1.0))),
        "tilt_x": np.rad2deg(np.arcsin(np.clip(R[:, 2, 1], -1.0, 1.0))),
    }


# deprecated names, kept as aliases (the frame types' glossary: README, "Layout")
__getattr__ = renamed_attributes(__name__, globals(), {"FrameResiduals": "SessionResiduals"})
