"""Options of the joint maximum-likelihood calibration."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...errors import InputError
from ..adequacy import FALSE_ALARM, MAX_NOISE_PX, check_max_noise

_LOSSES = ("huber", "cauchy", "linear")
_DEFAULT_SCALE = {"huber": 1.345, "cauchy": 2.385, "linear": np.inf}


@dataclass(frozen=True)
class MLOptions:
    """Options of the joint maximum-likelihood calibration.

    Parameters
    ----------
    loss : str
        Robust loss of the first fit: ``huber``, ``cauchy`` or ``linear`` (no robust phase).
    loss_scale : float or None
        Loss threshold in units of the fitted noise sigma (default 1.345 for Huber, 2.385 for
        Cauchy: 95 % efficiency under Gaussian noise).
    max_iterations : int
        Levenberg-Marquardt iterations per fit.
    tolerance : float
        Stop when the relative decrease of the cost falls below this.
    reject : bool
        Reject outlier frames and points. Without rejection and with a robust loss the robust
        fit is the estimate (covariance from its IRLS-weighted information, approximate);
        ``loss="linear", reject=False`` is plain least squares.
    point_threshold : float or None
        Reject a point whose residual length exceeds this many sigma; None: automatic (the
        chi^2(2) quantile at 1 - false_rejection_rate / M, e.g. 4.4 sigma for 176 points).
    frame_threshold : float or None
        Reject a frame whose residual RMS per coordinate exceeds this many sigma; None:
        automatic (chi^2(dof_k) / dof_k quantile at 1 - false_rejection_rate / K).
    false_rejection_rate : float
        Probability that a clean session loses any point (and, separately, any frame).
    max_rounds : int
        Rejection-refit rounds per phase.
    min_rotation_spread_deg : float
        A tip direction turned by less than this RMS angle (deg) is declared not observable.
    min_frames : int
        Fewer usable frames than this raise :class:`DegenerateError`. The default, 5, is an
        honest minimum: over 150 seeded paper-experiment sessions of 3 frames the error was
        1.8 times the reported std on x (up to 9 std), of 4 frames 1.4 times, of 5 frames 0.9-1.1
        (the linearised covariance fails when so few poses turn the target so little).
    max_noise_px : float
        The largest image noise LED centring can give, px: a session whose frames fit their own
        poses, or the pivot model, worse than this is refused (``--max-noise``).
    false_alarm : float
        The chance that the adequacy test refuses a clean session, per part (a frame flagged, a
        file suspected); a fixture's calibration shares it among its sessions.
    joint_camera : bool
        Leave the camera file's suspects against the pivot model (its focal lengths and
        distortion, :data:`lightpen.calibrate.adequacy.CAMERA_CAUSES`) to one joint test of
        the sessions that share the camera (a fixture's,
        :func:`lightpen.calibrate.adequacy.joint_camera_suspects`), not to this session's.
    pivot_play_mm : float
        Declared play of the tip in the cone, mm (std per axis, frame to frame), for the
        uncertainty budget (:mod:`lightpen.model.budget`).
    sigma_floor_px : float
        Rejection tests use max(sigma, this): far below any real centring precision (0.005 px
        at best) yet far above floating-point round-off (about 1e-12 px), so that noise-free
        data, whose residuals are round-off, loses nothing.
    """

    loss: str = "huber"
    loss_scale: float | None = None
    max_iterations: int = 100
    tolerance: float = 1e-12
    reject: bool = True
    point_threshold: float | None = None
    frame_threshold: float | None = None
    false_rejection_rate: float = 0.01
    max_rounds: int = 5
    min_rotation_spread_deg: float = 5.0
    min_frames: int = 5
    sigma_floor_px: float = 1e-6
    pivot_play_mm: float = 0.0
    max_noise_px: float = MAX_NOISE_PX
    false_alarm: float = FALSE_ALARM
    joint_camera: bool = False

    def __post_init__(self):
        if self.loss not in _LOSSES:
            raise InputError(f"loss must be one of {', '.join(_LOSSES)}, got {self.loss!r}")
        for name in ("loss_scale", "point_threshold", "frame_threshold"):
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and v > 0):
                raise InputError(f"{name} must be a positive number, got {v!r}")
        if not 0 < self.false_rejection_rate < 1:
            raise InputError(
                f"false_rejection_rate must be in (0, 1), got {self.false_rejection_rate!r}"
            )
        if int(self.max_iterations) < 1 or int(self.max_rounds) < 1:
            raise InputError("max_iterations and max_rounds must be at least 1")
        if not self.min_rotation_spread_deg >= 0:
            raise InputError("min_rotation_spread_deg must be >= 0")
        if not (np.isfinite(self.sigma_floor_px) and self.sigma_floor_px >= 0):
            raise InputError("sigma_floor_px must be a finite number >= 0")
        if not (np.isfinite(self.pivot_play_mm) and self.pivot_play_mm >= 0):
            raise InputError(
                f"pivot play must be a number of mm >= 0, got {self.pivot_play_mm!r}",
                "--pivot-play",
            )
        check_max_noise(self.max_noise_px)
        if not (np.isfinite(self.false_alarm) and 0 < self.false_alarm < 1):
            raise InputError(f"false_alarm must be in (0, 1), got {self.false_alarm!r}")
        if int(self.min_frames) < 2:
            raise InputError(f"min_frames must be at least 2, got {self.min_frames!r}")

    @property
    def scale(self) -> float:
        return _DEFAULT_SCALE[self.loss] if self.loss_scale is None else float(self.loss_scale)
