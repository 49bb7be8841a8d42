"""Still windows: a measured point is the average of the frames taken while the tip stays put.

The pen touches a point and pivots about its tip; every frame measures the same point. Frames
join the current window while the tip stays within the noise; the window closes into a point when
it holds ``window`` frames, or once the point's largest std is below ``max_std_mm``, or when the
pen moves away. Rules (:class:`StillConfig` holds the numbers):

**Average.** Frame k gives the tip x_k with covariance C_k = s_k^2 U_k from
:func:`lightpen.measuring.tip.tip_in_camera` (s_k its pixel noise, U_k the covariance for unit pixel
noise, which carries the geometry of that pose). The noise is pooled over the window,
s^2 = sum d_k s_k^2 / sum d_k with d_k = 2 n_k - 6 the residual degrees of freedom of frame k, so
that each frame's weight does not hang on its own noisy sigma. The point is the generalized
least-squares mean x = A^-1 sum W_k x_k, W_k = U_k^-1, A = sum W_k.

**Uncertainty: the propagated one, checked against the observed.** The propagated covariance of
the mean is P = s^2 A^-1. The observed one is the sandwich (heteroscedasticity-consistent)
estimate E = n / (n - 1) A^-1 [sum W_k r_k r_k^T W_k] A^-1 with r_k = x_k - x (for equal U_k it
is the sample covariance over n). The frames' scatter is tested against P: Q = sum r_k^T W_k r_k
/ s^2 over 3 (n - 1) is F(3 (n - 1), the window's noise dof) when the frames scatter as their
noise says (``scatter_p_value``). The reported covariance is P; where the test fails at
:data:`SCATTER_LEVEL` (hand tremor, a probe error that turns with the pen, a noise model that is
too kind) it is, direction by direction, the larger of P and E: with P = L L^T and
L^-1 E L^-T = V diag(l) V^T, C = L V diag(max(l, 1)) V^T L^T. (Not always the larger: few
frames make E noisy, and keeping its larger half would widen honest points' intervals.)
``scatter_ratio`` = sqrt(max l) says by how much the scatter exceeds P in the worst direction.
A single frame's point is P alone.

**Calibration.** The tip offset's error dp is common to every frame (systematic): it moves the
mean by G dp with G = A^-1 sum W_k R_k, so a tip covariance T adds G T G^T once, not 1/n of it.

**Motion.** A frame has moved if its tip differs from the window's mean by more than the noise
allows: d^2 = r^T [s_run^2 (U + A^-1)]^-1 r above the chi-square(3) quantile of ``motion_alpha``
(s_run pooled over the whole run, a stabler estimate than one window's), and by more than
``min_motion_mm``. A single such frame is held pending: the next frame confirms the move (it is
not back at the window) or shows it was an outlier (dropped, listed). After a point is taken,
frames at the same place are listed as held (``hold``) until the pen moves; a still period
shorter than ``min_frames`` (the pen in transit) gives no point, and its frames are listed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError, check_array
from ..stats import chi2_isf, f_sf
from .tip import TipMeasurement

__all__ = [
    "StillConfig",
    "AveragedPoint",
    "StillAverager",
    "WindowState",
    "average_measurements",
    "SCATTER_LEVEL",
]

#: A point's frames that fail the scatter test at this level give it the larger of the
#: propagated and the observed covariance (one honest point in a thousand; the measurement
#: report flags them at the same level).
SCATTER_LEVEL = 0.001


@dataclass(frozen=True)
class StillConfig:
    """How frames are grouped into measured points.

    Parameters
    ----------
    window : int or None
        Frames per point: the window closes when it holds this many. None: a point spans the
        whole still period (it closes when the pen moves or the run ends).
    max_std_mm : float or None
        Also close as soon as the point's largest std (per camera axis) is at most this, mm,
        with at least ``min_frames`` frames. The std tested is the image-noise part (the
        calibration's share is the same for any number of frames, so it cannot be waited out).
    min_frames : int
        Fewest frames of a point; a shorter still period gives none.
    motion_alpha : float
        Probability that a still frame is taken for a move (the chi-square test's level).
    min_motion_mm : float
        Moves shorter than this never end a window (a tip resting on a point does not move
        less; a probe error turning with the pen shifts the tip by about this much).
    hold : bool
        After a point is taken, ignore frames at the same place until the pen moves (False: a
        long still period gives one point per ``window`` frames).
    confirm : bool
        A frame that breaks stillness ends the window only if the next frame confirms the move.
    """

    window: int | None = 30
    max_std_mm: float | None = None
    min_frames: int = 3
    motion_alpha: float = 1e-4
    min_motion_mm: float = 0.1
    hold: bool = True
    confirm: bool = True

    def __post_init__(self):
        def bad(name, why):
            raise InputError(f"{why}, got {getattr(self, name)!r}", name)

        if self.window is not None and (
            isinstance(self.window, bool) or not isinstance(self.window, (int, np.integer))
        ):
            bad("window", "window must be a whole number of frames or None")
        if self.window is not None and self.window < 1:
            bad("window", "window must be >= 1")
        if isinstance(self.min_frames, bool) or not isinstance(self.min_frames, (int, np.integer)):
            bad("min_frames", "min_frames must be a whole number")
        if self.min_frames < 1:
            bad("min_frames", "min_frames must be >= 1")
        if self.window is not None and self.min_frames > self.window:
            bad("min_frames", f"min_frames must not exceed window ({self.window})")
        if self.max_std_mm is not None and not (
            np.isfinite(self.max_std_mm) and self.max_std_mm > 0
        ):
            bad("max_std_mm", "max_std_mm must be a positive number of mm")
        if not 0 < self.motion_alpha < 1:
            bad("motion_alpha", "motion_alpha must be between 0 and 1")
        if not (np.isfinite(self.min_motion_mm) and self.min_motion_mm >= 0):
            bad("min_motion_mm", "min_motion_mm must be >= 0")

    @property
    def motion_threshold(self) -> float:
        """The chi-square(3) value of d^2 above which a frame has moved."""
        return float(chi2_isf(self.motion_alpha, 3))


@dataclass(frozen=True)
class AveragedPoint:
    """A measured point: the average over one still window.

    Parameters
    ----------
    name : str
    point : ndarray of shape (3,)
        Camera frame, mm.
    cov : ndarray of shape (3, 3)
        Reported covariance, mm^2: ``cov_propagated`` (where the frames fail the scatter test:
        the larger of it and ``cov_empirical`` direction by direction), plus the declared
        inputs' and the calibration's shares.
    cov_propagated : ndarray of shape (3, 3)
        From the frames' covariances (pooled pixel noise).
    cov_empirical : ndarray of shape (3, 3)
        From the frames' scatter; NaN for a single frame.
    scatter_ratio : float
        Observed / propagated std of the mean in the worst direction; NaN for a single frame.
    scatter_p_value : float
        The scatter test's p-value (module docstring); NaN for a single frame. Under
        :data:`SCATTER_LEVEL`, ``cov`` holds the observed scatter.
    frames : tuple of str
        Names of the frames averaged.
    sigma_px : float
        Pooled pixel noise of the window, px.
    closed_by : str
        ``window``, ``max-std``, ``motion``, ``end`` or ``manual`` (:meth:`StillAverager.take`).
    cov_inputs : ndarray of shape (3, 3)
        The share of the target file's ``led_std`` and the camera file's ``intrinsics_std`` in
        ``cov`` (systematic over the point's frames: their mean, added once).
    cov_calibration : ndarray of shape (3, 3)
        The share of the tip calibration's covariance in ``cov``.
    axis : ndarray of shape (3,)
        The stylus direction, a unit vector in the camera frame from the tip towards the target
        (the frames' rotations applied to :class:`StillAverager`'s ``stylus``, averaged); NaN
        when no stylus was given.
    """

    name: str
    point: np.ndarray
    cov: np.ndarray
    cov_propagated: np.ndarray
    cov_empirical: np.ndarray
    scatter_ratio: float
    frames: tuple
    sigma_px: float
    closed_by: str
    cov_inputs: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    cov_calibration: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    axis: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    scatter_p_value: float = float("nan")

    @property
    def budget(self) -> dict:
        """Std per camera axis (mm) of each part of ``cov``: ``images``, ``inputs``,
        ``calibration`` and ``total``."""
        parts = {"inputs": self.cov_inputs, "calibration": self.cov_calibration}
        images = self.cov - self.cov_inputs - self.cov_calibration
        out = {"images": np.sqrt(np.clip(np.diag(images), 0.0, None))}
        out.update({k: np.sqrt(np.clip(np.diag(v), 0.0, None)) for k, v in parts.items()})
        out["total"] = self.std
        return out

    @property
    def std(self) -> np.ndarray:
        """Standard deviation per camera axis, mm."""
        return np.sqrt(np.diag(self.cov))

    @property
    def n_frames(self) -> int:
        return len(self.frames)


@dataclass
class _Window:
    """The frames of a window as stacked arrays (unit covariances and their inverses)."""

    names: list = field(default_factory=list)
    x: list = field(default_factory=list)
    U: list = field(default_factory=list)
    W: list = field(default_factory=list)
    R: list = field(default_factory=list)
    C_inputs: list = field(default_factory=list)
    s2dof: float = 0.0
    dof: float = 0.0

    def __len__(self) -> int:
        return len(self.names)

    def add(self, item: _Item) -> None:
        self.names.append(item.name)
        self.x.append(item.x)
        self.U.append(item.U)
        self.W.append(item.W)
        self.R.append(item.R)
        self.C_inputs.append(item.C_inputs)
        self.s2dof += item.dof * item.sigma**2
        self.dof += item.dof

    def info(self) -> tuple[np.ndarray, np.ndarray]:
        """A = sum W_k and the GLS mean."""
        W, x = np.array(self.W), np.array(self.x)
        A = W.sum(axis=0)
        return A, np.linalg.solve(A, np.einsum("kij,kj->i", W, x))


@dataclass(frozen=True)
class _Item:
    name: str
    x: np.ndarray
    U: np.ndarray
    W: np.ndarray
    R: np.ndarray
    sigma: float
    dof: float
    C_inputs: np.ndarray


def _item(name: str, m: TipMeasurement) -> _Item:
    if not isinstance(m, TipMeasurement):
        raise InputError(f"frame {name!r}: expected a TipMeasurement, got {type(m).__name__}")
    s = float(m.sigma_px)
    if not (np.isfinite(s) and s > 0):
        raise InputError(
            f"frame {name!r}: its pixel noise is {s:g} (an exact synthetic fit?); give sigma_px"
        )
    U = np.asarray(m.cov, dtype=np.float64) / s**2
    W = np.linalg.inv(U)
    return _Item(name, m.tip_in_camera, U, W, m.pose.R, s, float(2 * m.n_leds - 6), m.cov_inputs)


def _combine(P: np.ndarray, E: np.ndarray) -> tuple[np.ndarray, float]:
    """Direction by direction the larger of two covariances (see the module docstring)."""
    L = np.linalg.cholesky(P)
    Li = np.linalg.inv(L)  # 3 x 3: a plain inverse is cheaper than any triangular solver call
    B = Li @ E @ Li.T
    lam, V = np.linalg.eigh(0.5 * (B + B.T))
    C = L @ (V * np.maximum(lam, 1.0)) @ V.T @ L.T
    return 0.5 * (C + C.T), float(np.sqrt(max(lam.max(), 0.0)))


def _average(frames: _Window, name: str, closed_by: str, tip_cov, stylus=None) -> AveragedPoint:
    A, mean = frames.info()
    Ainv = np.linalg.inv(A)
    s2 = frames.s2dof / frames.dof
    P = s2 * Ainv
    P = 0.5 * (P + P.T)
    n = len(frames)
    if n >= 2:
        W, x = np.array(frames.W), np.array(frames.x)
        Wr = np.einsum("kij,kj->ki", W, x - mean)
        E = n / (n - 1) * Ainv @ (Wr.T @ Wr) @ Ainv
        E = 0.5 * (E + E.T)
        larger, ratio = _combine(P, E)
        df = 3 * (n - 1)
        q = float(np.einsum("ki,ki->", Wr, x - mean)) / s2 if s2 > 0 else np.inf
        p_scatter = float(f_sf(q / df, df, frames.dof))
        C = larger if p_scatter < SCATTER_LEVEL else P.copy()
    else:
        E, C, ratio, p_scatter = np.full((3, 3), np.nan), P.copy(), float("nan"), float("nan")
    C_cal = np.zeros((3, 3))
    if tip_cov is not None:
        G = Ainv @ np.einsum("kij,kjl->il", np.array(frames.W), np.array(frames.R))
        C_cal = G @ tip_cov @ G.T
    # The declared layout and intrinsics uncertainty: systematic over the frames of a point
    # (about the same pose), so their mean is added once, not averaged down.
    C_in = np.mean(np.array(frames.C_inputs), axis=0)
    C = C + C_cal + C_in
    axis = np.full(3, np.nan)
    if stylus is not None:
        v = np.einsum("kij,j->i", np.array(frames.R), stylus)
        axis = v / np.linalg.norm(v)
    return AveragedPoint(
        name, mean, C, P, E, ratio, tuple(frames.names), float(np.sqrt(s2)), closed_by, C_in,
        C_cal, axis, p_scatter,
    )  # fmt: skip


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if not n > 0:
        raise InputError("the stylus vector is zero", "stylus")
    return v / n


def _check_tip_cov(tip_cov) -> np.ndarray | None:
    if tip_cov is None:
        return None
    tc = check_array(tip_cov, "tip_cov", (3, 3))
    if np.linalg.eigvalsh(0.5 * (tc + tc.T))[0] < -1e-12 * max(np.abs(tc).max(), 1e-300):
        raise InputError("tip_cov is not positive semi-definite", "tip_cov")
    return tc


def average_measurements(
    names,
    measurements,
    point_name: str = "p1",
    tip_cov=None,
    closed_by: str = "end",
) -> AveragedPoint:
    """Average frames of one still tip into a point with its uncertainty (module docstring).

    Parameters
    ----------
    names : sequence of str, length n
    measurements : sequence of TipMeasurement, length n
        Image-noise covariances only (``tip_in_camera`` without ``tip_cov``).
    point_name : str
    tip_cov : ndarray of shape (3, 3), optional
        Covariance of the calibrated tip (target frame), mm^2.
    closed_by : str

    Returns
    -------
    AveragedPoint
    """
    names, measurements = list(names), list(measurements)
    if not measurements:
        raise InputError("no frames to average")
    if len(names) != len(measurements):
        raise InputError(f"{len(names)} names for {len(measurements)} measurements")
    frames = _Window()
    for nm, m in zip(names, measurements):
        frames.add(_item(str(nm), m))
    return _average(frames, point_name, closed_by, _check_tip_cov(tip_cov))


@dataclass(frozen=True)
class WindowState:
    """The open window, for a live display: frames so far, their mean and its std (mm)."""

    n_frames: int
    point: np.ndarray
    std: np.ndarray
    held: bool


class StillAverager:
    """Group a stream of measured frames into points (rules in the module docstring).

    ``add`` one frame at a time; it returns the points that frame closed (usually none). Call
    ``finish`` at the end of the run (or after an interruption) for the open window.
    ``skipped`` maps each measured frame that went into no point to the reason.

    Parameters
    ----------
    config : StillConfig, optional
    tip_cov : ndarray of shape (3, 3), optional
        Covariance of the calibrated tip, added once to each point.
    prefix : str
        Points are named ``<prefix><k>``.
    first_index : int
        k of the first point.
    stylus : ndarray of shape (3,), optional
        The stylus in the target frame, from the tip towards the target (e.g. the LEDs'
        centroid minus the tip): each point's ``axis`` is it turned into the camera frame.
    """

    def __init__(
        self,
        config: StillConfig | None = None,
        tip_cov=None,
        prefix: str = "p",
        first_index: int = 1,
        stylus=None,
    ):
        self.config = config or StillConfig()
        self.stylus = None if stylus is None else _unit(check_array(stylus, "stylus", (3,)))
        self.tip_cov = _check_tip_cov(tip_cov)
        self.prefix = str(prefix)
        self.next_index = int(first_index)
        self.skipped: dict[str, str] = {}
        self.points: list[AveragedPoint] = []
        self._window = _Window()
        self._held: tuple[np.ndarray, np.ndarray] | None = None  # (mean, A) of the last point
        self._pending: _Item | None = None
        self._last_A: np.ndarray | None = None  # A of the window that closed last
        self._run_s2dof = 0.0
        self._run_dof = 0.0
        self._threshold = self.config.motion_threshold

    # -- the stream ---------------------------------------------------------------------------

    def add(self, name: str, measurement: TipMeasurement) -> tuple[AveragedPoint, ...]:
        """Take one measured frame; returns the points it closed."""
        item = _item(str(name), measurement)
        self._run_s2dof += item.dof * item.sigma**2
        self._run_dof += item.dof
        return tuple(self._take(item))

    def finish(self) -> tuple[AveragedPoint, ...]:
        """End of the run: close the open window (a point if long enough)."""
        out = []
        if self._pending is not None:
            self.skipped[self._pending.name] = "moved at the end of the run (move not confirmed)"
            self._pending = None
        out += self._end("end")
        return tuple(out)

    def take(self) -> tuple[AveragedPoint, ...]:
        """Close the open window now, whatever its length (an operator's "take point").

        The point is ``closed_by="manual"``; with ``config.hold`` the frames that follow at the
        same place are held, as after any other point. A frame pending as a possible move stays
        pending. Returns no point if no window is open (before the first frame, or while a
        point is held).
        """
        if not len(self._window):
            return ()
        w, self._window = self._window, _Window()
        A, _ = w.info()
        self._last_A = A
        point = _average(w, f"{self.prefix}{self.next_index}", "manual", self.tip_cov, self.stylus)
        self.next_index += 1
        self.points.append(point)
        self._held = (point.point, A) if self.config.hold else None
        return (point,)

    def state(self) -> WindowState | None:
        """The open window (or the held point), for display; None before the first frame."""
        if len(self._window):
            p = _average(self._window, "", "", None)
            return WindowState(len(self._window), p.point, p.std, False)
        if self._held is not None and self.points:
            last = self.points[-1]
            return WindowState(last.n_frames, last.point, last.std, True)
        return None

    # -- rules ----------------------------------------------------------------------------------

    def _reference(self) -> tuple[np.ndarray, np.ndarray] | None:
        if len(self._window):
            A, mean = self._window.info()
            return mean, A
        return self._held

    def _moved(self, ref: tuple[np.ndarray, np.ndarray], item: _Item) -> bool:
        mean, A = ref
        r = item.x - mean
        if np.linalg.norm(r) <= self.config.min_motion_mm:
            return False
        s2 = self._run_s2dof / self._run_dof
        S = s2 * (item.U + np.linalg.inv(A))
        return float(r @ np.linalg.solve(S, r)) > self._threshold

    def _take(self, item: _Item) -> list:
        ref = self._reference()
        if self._pending is not None:
            if ref is not None and not self._moved(ref, item):
                self.skipped[self._pending.name] = (
                    "outlier: off the still tip for one frame, the next frame was back"
                )
                self._pending = None
                return self._still(item)
            pending, self._pending = self._pending, None
            out = self._end("motion")
            self._window.add(pending)
            return out + self._maybe_close() + self._take(item)
        if ref is None:
            self._window.add(item)
            return self._maybe_close()
        if not self._moved(ref, item):
            return self._still(item)
        if self.config.confirm:
            self._pending = item
            return []
        out = self._end("motion")
        self._window.add(item)
        return out + self._maybe_close()

    def _still(self, item: _Item) -> list:
        if len(self._window) or self._held is None:
            self._window.add(item)
            return self._maybe_close()
        self.skipped[item.name] = "held: the point was taken, waiting for the pen to move"
        return []

    def _maybe_close(self) -> list:
        cfg, n = self.config, len(self._window)
        reason = None
        if cfg.window is not None and n >= cfg.window:
            reason = "window"
        elif cfg.max_std_mm is not None and n >= max(cfg.min_frames, 2):
            p = _average(self._window, "", "", None)
            if float(p.std.max()) <= cfg.max_std_mm:
                reason = "max-std"
        if reason is None:
            return []
        out = self._end(reason)
        if cfg.hold and out and self._last_A is not None:  # a point: _end set its A
            self._held = (out[-1].point, self._last_A)
        return out

    def _end(self, closed_by: str) -> list:
        """Close the window: a point if it is long enough, else list its frames as skipped."""
        w, self._window = self._window, _Window()
        self._held = None
        self._last_A = None
        if not len(w):
            return []
        if len(w) < self.config.min_frames:
            why = (
                f"moving: still for {len(w)} frame{'s' if len(w) > 1 else ''} only "
                f"(a point needs {self.config.min_frames})"
            )
            for name in w.names:
                self.skipped[name] = why
            return []
        A, _ = w.info()
        self._last_A = A
        point = _average(w, f"{self.prefix}{self.next_index}", closed_by, self.tip_cov, self.stylus)
        self.next_index += 1
        self.points.append(point)
        return [point]
