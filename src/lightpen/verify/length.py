"""The length measurement error test of VDI/VDE 2634 Part 1: a calibrated length measured by
consecutive pairs of points (1-2, 3-4, ...), each pair one measurement.

For pair i, ``E_i = |p_b - p_a| - L`` with ``u_i^2 = d^T (C_a + C_b) d + u_L^2`` (d the unit
vector from a to b, C the points' covariances taken as independent, u_L the artefact's standard
uncertainty); ``MPE_i = A + L / K``; the decision is ISO 14253-1's with ``U_i = 2 u_i``.
The ball compensation does not enter: a bar's cones seat the ball, and the calibrated length is
between the seated balls' centres, which the points are.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..points_io import PointSet
from .artefact import Artefact
from .decision import COVERAGE, UNDECIDED, decide, length_mpe, overall

__all__ = ["LengthTest", "verify_length"]


@dataclass(frozen=True)
class LengthTest:
    """The length test's result.

    Parameters
    ----------
    artefact : Artefact
    pairs : tuple of (str, str)
        The two points of each measurement.
    measured : ndarray of shape (M,)
        The measured lengths, mm.
    errors : ndarray of shape (M,)
        ``E = measured - calibrated``, mm.
    u : ndarray of shape (M,)
        Standard uncertainty of each E, mm (NaN when a point has no covariance).
    u_points : ndarray of shape (M,)
        The points' part of ``u``, mm.
    mpe : ndarray of shape (M,) or None
        The MPE of each measurement, mm (None without ``--mpe``).
    decisions : tuple of str or None
    decision : str or None
        The overall decision.
    mpe_a, mpe_k : float or None
        ``MPE = A + L / K``.
    warnings : tuple of str
    directions : ndarray of shape (M, 3)
        Each measurement's direction, unit vector from its first point to its second (the
        points' frame).
    labels : tuple of str or None
        Each measurement's position and repeat ("x-2") where the artefact names its positions.
    """

    artefact: Artefact
    pairs: tuple
    measured: np.ndarray
    errors: np.ndarray
    u: np.ndarray
    u_points: np.ndarray
    mpe: np.ndarray | None
    decisions: tuple | None
    decision: str | None
    mpe_a: float | None
    mpe_k: float | None
    warnings: tuple = ()
    directions: np.ndarray | None = None
    labels: tuple | None = None

    @property
    def expanded(self) -> np.ndarray:
        """``U = 2 u``, mm."""
        return COVERAGE * self.u

    @property
    def max_error(self) -> float:
        """The largest ``|E|``, mm."""
        return float(np.max(np.abs(self.errors)))

    def to_json(self) -> dict:
        """The ``lightpen-verify`` document's body (NumPy values left as arrays)."""
        return {
            "test": "length",
            "artefact": {
                "name": self.artefact.name,
                "length": self.artefact.value,
                "u": self.artefact.u,
            },  # fmt: skip
            "pairs": [list(p) for p in self.pairs],
            "positions": None if self.labels is None else list(self.labels),
            "directions": self.directions,
            "measured": self.measured,
            "errors": self.errors,
            "u": self.u,
            "u_points": self.u_points,
            "U": self.expanded,
            "mpe": self.mpe,
            "mpe_formula": None if self.mpe_a is None else {"A": self.mpe_a, "K": self.mpe_k},
            "decisions": None if self.decisions is None else list(self.decisions),
            "decision": self.decision,
            "max_error": self.max_error,
            "warnings": list(self.warnings),
        }


def verify_length(points: PointSet, artefact: Artefact, mpe: tuple | None = None) -> LengthTest:
    """The length test of ``points`` (pairs 1-2, 3-4, ...) against ``artefact``.

    Parameters
    ----------
    points : PointSet
        An even number of points, at least 2.
    artefact : Artefact
        ``kind == "length"``.
    mpe : (float, float), optional
        ``(A, K)``: ``MPE = A + L / K`` mm (K may be inf).

    Raises
    ------
    InputError
        An odd number of points, or an artefact that is not a length.
    """
    if artefact.kind != "length":
        raise InputError(f"a {artefact.kind} artefact, not a length", "--artefact")
    n = len(points)
    if n < 2 or n % 2:
        raise InputError(
            f"{n} points: the length test takes pairs (1-2, 3-4, ...), an even number",
            points.source,
        )
    P, C = points.points, points.covariances
    a, b = np.arange(0, n, 2), np.arange(1, n, 2)
    vec = P[b] - P[a]
    measured = np.linalg.norm(vec, axis=1)
    d = vec / measured[:, None]
    var = np.einsum("mi,mij,mj->m", d, C[a] + C[b], d)
    u_points = np.sqrt(np.clip(var, 0.0, None))
    u = np.sqrt(u_points**2 + artefact.u**2)
    errors = measured - artefact.value
    warnings = []
    if not np.all(np.isfinite(u)):
        warnings.append("some points have no covariance: their pairs' u is unknown (undecided)")
    far = np.abs(errors) > 0.05 * artefact.value
    if np.any(far):
        k = int(np.flatnonzero(far)[0])
        warnings.append(
            f"pair {points.names[2 * k]}-{points.names[2 * k + 1]} measures {measured[k]:.4g} mm "
            f"for {artefact.value:.4g} mm: are the points paired as 1-2, 3-4, ...?"
        )
    pairs = tuple((points.names[i], points.names[j]) for i, j in zip(a, b))
    labels = artefact.labels(len(pairs))
    if artefact.positions and labels is None:
        warnings.append(
            f"the artefact names {len(artefact.positions)} positions x {artefact.repeats} "
            f"repeats, the points make {len(pairs)} measurements: they are numbered only"
        )
    where = {"directions": d, "labels": labels}
    if mpe is None:
        return LengthTest(artefact, pairs, measured, errors, u, u_points, None, None, None,
                          None, None, tuple(warnings), **where)  # fmt: skip
    A, K = float(mpe[0]), float(mpe[1])
    if not (np.isfinite(A) and A >= 0 and K > 0):
        raise InputError(f"needs A >= 0 mm and K > 0, got {A:g} {K:g}", "--mpe")
    m = np.full(len(pairs), length_mpe(artefact.value, A, K))
    dec = tuple(decide(e, s, lim) if np.isfinite(s) else UNDECIDED
                for e, s, lim in zip(errors, u, m))  # fmt: skip
    return LengthTest(artefact, pairs, measured, errors, u, u_points, m, dec, overall(dec), A, K,
                      tuple(warnings), **where)  # fmt: skip
