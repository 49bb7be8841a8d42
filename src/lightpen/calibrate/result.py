"""The calibration result shared by every method, and its JSON form."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..fileio import to_jsonable

__all__ = ["CalibrationResult", "Z95"]

Z95 = 1.959963984540054  # two-sided 95 % quantile of the standard normal


@dataclass(frozen=True)
class CalibrationResult:
    """A calibrated probe tip.

    Parameters
    ----------
    method : str
        ``two-step``, ``ref8``, ``pivot`` or ``ml``.
    tip : ndarray of shape (3,)
        Tip centre in the target file's frame, mm.
    tip_std : ndarray of shape (3,)
        Standard deviation per axis, mm; ``inf`` for an axis the poses cannot observe.
    tip_cov : ndarray of shape (3, 3)
        Covariance of ``tip``, mm^2.
    pivot : ndarray of shape (3,)
        The pivot point (tip in the camera frame), mm.
    rms_px : float
        RMS reprojection error of the fitted model, px.
    frames_used : tuple of str
    frames_rejected : dict of str to str
        Name of each rejected frame and why.
    warnings : tuple of str
    details : dict
        Method-specific extras (JSON-serializable).
    """

    method: str
    tip: np.ndarray
    tip_std: np.ndarray
    tip_cov: np.ndarray
    pivot: np.ndarray
    rms_px: float
    frames_used: tuple = ()
    frames_rejected: dict = field(default_factory=dict)
    warnings: tuple = ()
    details: dict = field(default_factory=dict)

    @property
    def observable(self) -> np.ndarray:
        """Boolean mask of shape (3,): axes with a finite standard deviation."""
        return np.isfinite(self.tip_std)

    @property
    def tip_ci95(self) -> np.ndarray:
        """95 % interval per axis, shape (3, 2): tip -/+ 1.96 std (normal approximation)."""
        half = Z95 * self.tip_std
        return np.stack([self.tip - half, self.tip + half], axis=1)

    def to_json(self) -> dict:
        """The result JSON of DESIGN.md (non-finite numbers become null).

        An axis the poses cannot observe (infinite std) has ``null`` as its tip value, never a
        number; the fitted value, if any, stays in ``tip_unobserved_fit`` for diagnosis.
        """
        ok = self.observable
        doc = {
            "format": "lightpen-calibration",
            "version": 1,
            "method": self.method,
            "tip": np.where(ok, self.tip, np.nan),
            "tip_std": self.tip_std,
            "tip_cov": np.where(np.isfinite(self.tip_cov), self.tip_cov, np.nan),
            "tip_ci95": self.tip_ci95,
            "pivot": self.pivot,
            "rms_px": self.rms_px,
            "frames_used": list(self.frames_used),
            "frames_rejected": list(self.frames_rejected),
            "rejection_reasons": dict(self.frames_rejected),
            "warnings": list(self.warnings),
        }
        if not np.all(ok):
            doc["tip_unobserved_fit"] = self.tip
        doc.update(self.details)
        return to_jsonable(doc)
