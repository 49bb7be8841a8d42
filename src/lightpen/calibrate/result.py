"""The calibration result shared by every method, and its JSON form."""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError, check_array
from ..fileio import array_from_json, json_document, read_json, to_jsonable
from ..stats import Z95
from .details import details_type

__all__ = ["CalibrationResult", "Z95"]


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
    details : Details
        The method's own results (:mod:`lightpen.calibrate.details`: ``TwoStepDetails``,
        ``Ref8Details``, ``PivotDetails``, ``MLDetails`` or ``LayoutDetails``), each a typed
        frozen dataclass that is also a read-only mapping of its JSON keys; any mapping for a
        result made by hand.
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
    details: Mapping = field(default_factory=dict)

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
        """The calibration result JSON (README, "Files"; non-finite numbers become null).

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

    @classmethod
    def from_json(cls, doc: dict, source: str | None = None) -> CalibrationResult:
        """The result a :meth:`to_json` document holds (``null`` numbers become ``inf`` in the
        std and covariance, the fitted value of an unobserved axis comes back as the tip).

        Parameters
        ----------
        doc : dict
            A ``lightpen-calibration`` document.
        source : str, optional
            The file it came from, for error messages.

        Raises
        ------
        InputError
            If ``doc`` is not a calibration result.
        """
        with json_document(doc, "lightpen-calibration", "lightpen calibration result", source,
                           bad="rms_px must be a number"):  # fmt: skip
            if doc["method"] == "pivot-poses":
                raise InputError(
                    "a pivot calibration from tracker poses (lightpen pivot --out); read it with "
                    "PivotPosesResult.load",
                    source,
                )
            std = array_from_json(doc["tip_std"], "tip_std", (3,), source)
            cov = array_from_json(doc["tip_cov"], "tip_cov", (3, 3), source)
            fit = doc.get("tip_unobserved_fit", doc["tip"])
            tip = array_from_json(fit, "tip", (3,), source, null=np.nan)
            pivot = check_array(doc["pivot"], "pivot", (3,), source)
            method, rms = doc["method"], float(doc["rms_px"])
        reasons = doc.get("rejection_reasons") or {}
        if not isinstance(reasons, dict):
            raise InputError("rejection_reasons must be a mapping", source)
        kind = details_type(str(method), doc)
        details: Mapping = (
            {k: v for k, v in doc.items() if k not in _FIELDS}
            if kind is None
            else kind.from_json(doc, source)
        )
        return cls(
            method=str(method), tip=tip, tip_std=std, tip_cov=cov, pivot=pivot, rms_px=rms,
            frames_used=tuple(doc.get("frames_used") or ()), frames_rejected=dict(reasons),
            warnings=tuple(doc.get("warnings") or ()), details=details,
        )  # fmt: skip

    @classmethod
    def load(cls, path) -> CalibrationResult:
        """Read a calibration result JSON (``lightpen calibrate --out``)."""
        path = os.fspath(path)
        return cls.from_json(read_json(path), path)


_FIELDS = {
    "format", "version", "method", "tip", "tip_std", "tip_cov", "tip_ci95", "pivot", "rms_px",
    "frames_used", "frames_rejected", "rejection_reasons", "warnings", "tip_unobserved_fit",
}  # fmt: skip
