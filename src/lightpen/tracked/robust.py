"""Robust pivot calibration over recorded poses: outlier rejection and an orientation-spread report.

A thin wrapper over :func:`lightpen.tracked.pivot.solve_pivot` (the algebraic least squares
``R_k p + t_k = q``). The residual of pose k is the 3-vector ``r_k = R_k p + t_k - q`` (mm): where
the model puts the tip, minus the pivot point.

Outlier rejection (``robust=True``):

1. RANSAC over minimal pose sets. Three poses are the minimal set (two poses leave the tip
   component along their relative rotation axis free). Each sample is solved with ``solve_pivot``
   (rank-deficient samples are skipped) and scored over all poses by the median of ``|r_k|^2``
   (least median of squares, LMedS: no threshold needed, correct while fewer than half of the
   poses are outliers) or, when the caller fixes ``threshold``, by the truncated sum
   ``sum_k min(|r_k|^2, threshold^2)`` (MSAC).
2. Initial noise scale. For inliers with isotropic Gaussian noise of ``sigma`` per axis,
   ``|r|^2 / sigma^2`` is chi-square with 3 degrees of freedom, whose median is 2.366; so
   ``sigma = c_n sqrt(median_k |r_k|^2 / 2.366)`` over *all* poses (unaffected by up to 50 %
   outliers), with Rousseeuw's small-sample factor ``c_n = 1 + 5 / (n - 6)``; ``S = sigma^2 I``.
3. Threshold. A pose is an outlier when its Mahalanobis distance ``sqrt(r_k^T S^-1 r_k)``
   exceeds ``sqrt(chi2_3(0.999)) = 4.03``: a Gaussian inlier is wrongly rejected with
   probability 0.1 %.
4. Refinement. Least squares on the inliers; ``S`` = covariance of the inliers' residuals
   (divided by ``n_in - 2``: 6 unknowns over ``3 n_in`` equations, and by the consistency factor
   ``chi2_5.cdf(c) / chi2_3.cdf(c)`` of a chi-square truncated at c); new inlier set; repeat until
   it no longer changes (at most 20 rounds). The covariance matters: real tracker residuals are
   strongly anisotropic (principal std 0.13, 0.24, 0.43 mm on the LSQRRecipes recording), and an
   isotropic threshold there rejects 3 % of good poses instead of 0.1 %.

A caller-given ``threshold`` (mm) replaces steps 2-4's statistics by the fixed rule
``|r_k| > threshold`` (iterated with least squares the same way).

Uncertainty. ``solve_pivot``'s covariance (inverse normal matrix times the residual variance)
assumes independent poses. Consecutive tracker samples are not: their residuals are strongly
correlated (lag-1 autocorrelation above 0.9 in the real recordings), which makes it optimistic
several-fold. With rho the pooled lag-1 autocorrelation of the used residuals in the given order
(clipped to [0, 0.99]), the covariance is multiplied by ``(1 + rho) / (1 - rho)``, the variance
inflation of an AR(1) error for slowly varying regressors (exact when the rotations change slowly
between samples, conservative otherwise). Poses in random order give rho ~ 0 and a factor ~ 1.

Orientation spread: eliminating the pivot from the normal equations leaves, for the tip,
``M = mean_k (R_k - Rbar)^T (R_k - Rbar)`` with ``Rbar`` the mean of the matrices. The tip's
precision along a unit direction d of the marker frame scales as ``1 / sqrt(N d^T M d)``.
``sqrt(lambda_min(M))`` in degrees is reported as the minimum spread: for small rotations it is
the RMS rotation angle about the *two* less-excited principal axes combined
(``sqrt(c_2^2 + c_3^2)`` with ``c_i`` the RMS angle about principal axis i), so it is zero when
the pointer turned about a single axis only. Below ``min_spread_deg`` the calibration is refused
(:class:`~lightpen.errors.DegenerateError`); below :data:`WARN_SPREAD_DEG` it warns.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from itertools import combinations
from math import comb

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import DegenerateError, InputError, check_array
from ..fileio import array_from_json, json_document, read_json, to_jsonable
from ..stats import Z95, chi2_cdf, chi2_ppf
from .pivot import PivotSolution, solve_pivot

__all__ = [
    "rejected_blocks",
    "MIN_SPREAD_DEG",
    "WARN_SPREAD_DEG",
    "MIN_POSES_ROBUST",
    "INLIER_QUANTILE",
    "MAHALANOBIS_THRESHOLD",
    "OrientationSpread",
    "RobustPivotResult",
    "PivotPosesResult",
    "orientation_spread",
    "count_distinct_poses",
    "serial_correlation",
    "robust_pivot",
]

MIN_SPREAD_DEG = 2.0  # refuse below: noise-level jitter about a second axis is ~0.1-1 deg
WARN_SPREAD_DEG = 10.0  # warn below: the usual protocol pivots +/-20-30 deg about two axes
MIN_POSES_ROBUST = 6  # fewer poses than this: no outlier rejection (too little redundancy)
INLIER_QUANTILE = 0.999  # chi-square(3) quantile of the inlier threshold
MAX_ROUNDS = 20
MAX_RHO = 0.99  # cap of the serial correlation used for the variance inflation (factor <= 199)
_C = float(chi2_ppf(INLIER_QUANTILE, 3))
MAHALANOBIS_THRESHOLD = float(np.sqrt(_C))  # 4.03
_CHI2_3_MEDIAN = float(chi2_ppf(0.5, 3))
_TRUNCATION = float(chi2_cdf(_C, 5) / INLIER_QUANTILE)  # E[d^2 | d^2 < c] / 3 for Gaussian
_NOISE_FLOOR_MM = 1e-6  # added to the noise std for noise-free data (1 nm, below any tracker)


@dataclass(frozen=True)
class OrientationSpread:
    """How much the rotations vary: what the pivot calibration can observe.

    Parameters
    ----------
    min_deg : float
        ``sqrt(lambda_min(M))`` in degrees (module docstring); 0 for rotation about one axis.
    weakest_direction : ndarray of shape (3,)
        Unit direction in the marker frame along which the tip is least determined.
    principal_deg : ndarray of shape (3,)
        RMS rotation angle about each principal rotation axis, largest first, degrees.
    principal_axes : ndarray of shape (3, 3)
        Those axes (rows, marker frame).
    """

    min_deg: float
    weakest_direction: np.ndarray
    principal_deg: np.ndarray
    principal_axes: np.ndarray

    def to_json(self) -> dict:
        return to_jsonable(
            {
                "min_deg": self.min_deg,
                "weakest_tip_direction": self.weakest_direction,
                "principal_deg": self.principal_deg,
                "principal_axes": self.principal_axes,
            }
        )


@dataclass(frozen=True)
class RobustPivotResult:
    """Robust pivot calibration.

    Parameters
    ----------
    tip : ndarray of shape (3,)
        Tip in the marker frame, mm.
    pivot : ndarray of shape (3,)
        Pivot point in the tracker frame, mm.
    cov : ndarray of shape (6, 6)
        Covariance of (tip, pivot), mm^2, including the serial-correlation inflation; inf where
        unobservable.
    residuals : ndarray of shape (N, 3)
        ``R_k tip + t_k - pivot`` for every pose (used or not), tracker frame, mm.
    inliers : ndarray of shape (N,)
        True for the poses used in the final fit.
    rms_mm : float
        RMS residual length over the used poses, mm.
    method : str
        ``ransac-lmeds`` (automatic threshold), ``ransac-msac`` (given threshold) or
        ``least-squares`` (no rejection).
    trials : int
        RANSAC samples evaluated.
    noise_cov : ndarray of shape (3, 3) or None
        Robust covariance of the inliers' residuals, mm^2 (automatic threshold only).
    threshold_mm : float or None
        The caller's fixed threshold on the residual length.
    serial_rho : float
        Pooled lag-1 autocorrelation of the used residuals, in the given pose order.
    std_inflation : float
        ``sqrt((1 + rho) / (1 - rho))``, applied to the standard deviations.
    spread : OrientationSpread
        Of the used poses.
    least_squares : PivotSolution
        Plain least squares over all poses, for comparison (its covariance is not inflated).
    warnings : tuple of str
    """

    tip: np.ndarray
    pivot: np.ndarray
    cov: np.ndarray
    residuals: np.ndarray
    inliers: np.ndarray
    rms_mm: float
    method: str
    trials: int
    noise_cov: np.ndarray | None
    threshold_mm: float | None
    serial_rho: float
    std_inflation: float
    spread: OrientationSpread
    least_squares: PivotSolution
    warnings: tuple = field(default=())

    @property
    def tip_cov(self) -> np.ndarray:
        """Covariance of the tip, shape (3, 3), mm^2."""
        return self.cov[:3, :3]

    @property
    def tip_std(self) -> np.ndarray:
        """Standard deviation of the tip per axis, shape (3,), mm (inf if unobservable)."""
        return np.sqrt(np.diag(self.cov)[:3])

    @property
    def pivot_std(self) -> np.ndarray:
        """Standard deviation of the pivot per axis, shape (3,), mm."""
        return np.sqrt(np.diag(self.cov)[3:])

    @property
    def residual_norms(self) -> np.ndarray:
        """Residual length per pose, shape (N,), mm."""
        return np.linalg.norm(self.residuals, axis=1)

    @property
    def mahalanobis(self) -> np.ndarray | None:
        """Residual Mahalanobis distance per pose under ``noise_cov``, shape (N,), or None."""
        if self.noise_cov is None:
            return None
        return _mahalanobis(self.residuals, self.noise_cov)

    def to_json(self, labels=None, extra: dict | None = None) -> dict:
        """The calibration result JSON (README, "Files"), as far as it applies to tracker poses.

        Parameters
        ----------
        labels : sequence of int, optional
            Label of each pose (the line numbers of the file); default 1..N.
        extra : dict, optional
            Further keys (e.g. the source file), appended.
        """
        n = self.inliers.size
        labels = list(range(1, n + 1)) if labels is None else [int(x) for x in labels]
        if len(labels) != n:
            raise ValueError(f"labels has {len(labels)} entries for {n} poses")
        norms = self.residual_norms
        dist = self.mahalanobis
        dist = np.full(n, np.nan) if dist is None else dist
        std = self.tip_std
        doc = {
            "format": "lightpen-calibration",
            "version": 1,
            "method": "pivot-poses",
            "tip": self.tip,
            "tip_std": std,
            "tip_cov": np.where(np.isfinite(self.tip_cov), self.tip_cov, np.nan),
            "tip_ci95": np.stack([self.tip - Z95 * std, self.tip + Z95 * std], axis=1),
            "pivot": self.pivot,
            "pivot_std": self.pivot_std,
            "rms_mm": self.rms_mm,
            "poses_used": [lab for lab, ok in zip(labels, self.inliers) if ok],
            "poses_rejected": [lab for lab, ok in zip(labels, self.inliers) if not ok],
            "warnings": list(self.warnings),
            "robust": {
                "method": self.method,
                "trials": self.trials,
                "noise_cov_mm2": self.noise_cov,
                "mahalanobis_threshold": (
                    MAHALANOBIS_THRESHOLD if self.noise_cov is not None else None
                ),
                "inlier_quantile": INLIER_QUANTILE if self.noise_cov is not None else None,
                "threshold_mm": self.threshold_mm,
            },
            "serial_correlation": self.serial_rho,
            "std_inflation": self.std_inflation,
            "orientation_spread": self.spread.to_json(),
            "least_squares_all_poses": {
                "tip": self.least_squares.tip,
                "pivot": self.least_squares.pivot,
                "rms_mm": self.least_squares.rms,
            },
            "residuals": [
                {"line": lab, "residual": r, "norm_mm": d, "mahalanobis": m, "used": bool(ok)}
                for lab, r, d, m, ok in zip(labels, self.residuals, norms, dist, self.inliers)
            ],
        }
        if extra:
            doc.update(extra)
        return to_jsonable(doc)


@dataclass(frozen=True)
class PivotPosesResult:
    """A pivot calibration from tracker poses as its result file holds it (``lightpen pivot
    --out``, method ``pivot-poses``): what :meth:`RobustPivotResult.to_json` writes, read back.

    The file keeps the tip's and the pivot's own uncertainties, not their cross-covariance, so
    this is not a :class:`RobustPivotResult`.

    Parameters
    ----------
    tip, tip_std : ndarray of shape (3,)
        Tip in the marker frame and its std per axis, mm (std ``inf`` if unobservable).
    tip_cov : ndarray of shape (3, 3)
        mm^2 (``inf`` where unobservable).
    pivot, pivot_std : ndarray of shape (3,)
        Pivot point in the tracker frame and its std, mm.
    rms_mm : float
        RMS residual length over the used poses, mm.
    lines : tuple of int
        The label of each pose (its line in the pose file, or its index).
    residuals : ndarray of shape (N, 3)
        ``R_k tip + t_k - pivot`` per pose, tracker frame, mm.
    inliers : ndarray of shape (N,) of bool
        The poses used in the final fit.
    mahalanobis : ndarray of shape (N,)
        Residual Mahalanobis distance per pose, NaN with a caller-given threshold.
    method : str
        ``ransac-lmeds``, ``ransac-msac`` or ``least-squares``.
    trials : int
    noise_cov : ndarray of shape (3, 3) or None
        Robust covariance of the inliers' residuals, mm^2.
    threshold_mm : float or None
    serial_rho, std_inflation : float
    spread : OrientationSpread
    least_squares_tip, least_squares_pivot : ndarray of shape (3,)
        Plain least squares over all poses, mm.
    least_squares_rms_mm : float
    warnings : tuple of str
    source : str or None
        The pose file the command read.
    """

    tip: np.ndarray
    tip_std: np.ndarray
    tip_cov: np.ndarray
    pivot: np.ndarray
    pivot_std: np.ndarray
    rms_mm: float
    lines: tuple
    residuals: np.ndarray
    inliers: np.ndarray
    mahalanobis: np.ndarray
    method: str
    trials: int
    noise_cov: np.ndarray | None
    threshold_mm: float | None
    serial_rho: float
    std_inflation: float
    spread: OrientationSpread
    least_squares_tip: np.ndarray
    least_squares_pivot: np.ndarray
    least_squares_rms_mm: float
    warnings: tuple = ()
    source: str | None = None

    @classmethod
    def from_json(cls, doc: dict, source: str | None = None) -> PivotPosesResult:
        """The result a ``pivot-poses`` calibration document holds.

        Raises
        ------
        InputError
            If ``doc`` is not one.
        """
        what = "lightpen calibration result"
        with json_document(doc, "lightpen-calibration", what, source):
            if doc["method"] != "pivot-poses":
                raise InputError(
                    f"a {doc['method']!r} calibration, not a pivot-poses one (lightpen pivot "
                    "--out); read it with CalibrationResult.load",
                    source,
                )
            rows = doc["residuals"]
            if not isinstance(rows, list):
                raise TypeError
            n = len(rows)
            robust, spread, lsq = (
                doc["robust"],
                doc["orientation_spread"],
                doc["least_squares_all_poses"],
            )
            noise = robust["noise_cov_mm2"]
            threshold = robust["threshold_mm"]
            return cls(
                tip=array_from_json(doc["tip"], "tip", (3,), source, null=np.nan),
                tip_std=array_from_json(doc["tip_std"], "tip_std", (3,), source),
                tip_cov=array_from_json(doc["tip_cov"], "tip_cov", (3, 3), source),
                pivot=check_array(doc["pivot"], "pivot", (3,), source),
                pivot_std=array_from_json(doc["pivot_std"], "pivot_std", (3,), source),
                rms_mm=float(doc["rms_mm"]),
                lines=tuple(int(r["line"]) for r in rows),
                residuals=check_array([r["residual"] for r in rows], "residual", (n, 3), source)
                if n
                else np.zeros((0, 3)),
                inliers=np.array([bool(r["used"]) for r in rows], dtype=bool),
                mahalanobis=array_from_json(
                    [r["mahalanobis"] for r in rows], "mahalanobis", (n,), source, null=np.nan
                ),
                method=str(robust["method"]),
                trials=int(robust["trials"]),
                noise_cov=None
                if noise is None
                else check_array(noise, "noise_cov_mm2", (3, 3), source),
                threshold_mm=None if threshold is None else float(threshold),
                serial_rho=float(doc["serial_correlation"]),
                std_inflation=float(doc["std_inflation"]),
                spread=OrientationSpread(
                    min_deg=float(spread["min_deg"]),
                    weakest_direction=check_array(
                        spread["weakest_tip_direction"], "weakest_tip_direction", (3,), source
                    ),
                    principal_deg=check_array(
                        spread["principal_deg"], "principal_deg", (3,), source
                    ),
                    principal_axes=check_array(
                        spread["principal_axes"], "principal_axes", (3, 3), source
                    ),
                ),
                least_squares_tip=array_from_json(lsq["tip"], "tip", (3,), source, null=np.nan),
                least_squares_pivot=array_from_json(
                    lsq["pivot"], "pivot", (3,), source, null=np.nan
                ),
                least_squares_rms_mm=float(lsq["rms_mm"]),
                warnings=tuple(str(w) for w in doc["warnings"]),
                source=None if doc.get("source") is None else str(doc["source"]),
            )

    @classmethod
    def load(cls, path) -> PivotPosesResult:
        """Read the result JSON of ``lightpen pivot --out``."""
        path = os.fspath(path)
        return cls.from_json(read_json(path), path)


def orientation_spread(rotations: np.ndarray) -> OrientationSpread:
    """Spread of a set of rotations as seen by pivot calibration (module docstring).

    Parameters
    ----------
    rotations : ndarray of shape (N, 3, 3)
        marker2tracker rotations.

    Returns
    -------
    OrientationSpread
    """
    R = check_array(rotations, "rotations", (None, 3, 3))
    D = R - R.mean(axis=0)
    M = np.einsum("kji,kjl->il", D, D) / R.shape[0]
    lam, vec = np.linalg.eigh(M)
    min_deg = float(np.degrees(np.sqrt(max(lam[0], 0.0))))
    rot = Rotation.from_matrix(R)
    w = (rot.mean().inv() * rot).as_rotvec()  # marker-frame deviations from the mean rotation
    w = w - w.mean(axis=0)
    _, s, Vt = np.linalg.svd(w, full_matrices=False)
    principal = np.degrees(s / np.sqrt(R.shape[0]))
    return OrientationSpread(min_deg, vec[:, 0], principal, Vt)


def count_distinct_poses(rotations: np.ndarray, translations: np.ndarray) -> int:
    """Number of distinct poses (rotation entries equal to 1e-6, translations to 1e-3 mm)."""
    key = np.hstack(
        [np.round(rotations.reshape(-1, 9) * 1e6), np.round(translations.reshape(-1, 3) * 1e3)]
    )
    return int(np.unique(key, axis=0).shape[0])


def serial_correlation(residuals: np.ndarray, used: np.ndarray | None = None) -> float:
    """Pooled lag-1 autocorrelation of residual vectors over consecutive used pairs.

    Parameters
    ----------
    residuals : ndarray of shape (N, 3)
    used : ndarray of shape (N,) of bool, optional

    Returns
    -------
    float
        ``sum r_k . r_{k+1} / sqrt(sum |r_k|^2 sum |r_{k+1}|^2)`` over pairs k, k+1 both used;
        0 when there is no such pair.
    """
    r = np.asarray(residuals, dtype=np.float64)
    used = np.ones(r.shape[0], dtype=bool) if used is None else np.asarray(used, dtype=bool)
    pair = used[:-1] & used[1:]
    a, b = r[:-1][pair], r[1:][pair]
    den = np.sqrt(np.sum(a * a) * np.sum(b * b))
    return float(np.sum(a * b) / den) if pair.any() and den > 0 else 0.0


def _residuals(R, t, tip, pivot):
    return np.einsum("kij,j->ki", R, tip) + t - pivot


def _mahalanobis(residuals, cov):
    return np.sqrt(np.einsum("ki,ij,kj->k", residuals, np.linalg.inv(cov), residuals))


def _samples(n: int, trials: int, rng: np.random.Generator):
    """Minimal 3-pose samples: all of them when few, else ``trials`` random ones."""
    if comb(n, 3) <= trials:
        return [np.array(c) for c in combinations(range(n), 3)]
    return [rng.choice(n, size=3, replace=False) for _ in range(trials)]


def _ransac(R, t, threshold, trials, rng):
    """Best minimal-set model by LMedS (threshold None) or MSAC score; returns (tip, pivot), n."""
    best, best_score = None, np.inf
    samples = _samples(R.shape[0], trials, rng)
    for idx in samples:
        sol = solve_pivot(R[idx], t[idx])
        if sol.rank < 6:
            continue
        r2 = np.sum(_residuals(R, t, sol.tip, sol.pivot) ** 2, axis=1)
        score = np.median(r2) if threshold is None else np.sum(np.minimum(r2, threshold**2))
        if score < best_score:
            best, best_score = (sol.tip, sol.pivot), score
    return best, len(samples)


def _initial_noise_cov(r2: np.ndarray) -> np.ndarray:
    """Isotropic S = sigma^2 I from the median squared residual length (module docstring)."""
    n = r2.size
    small_sample = 1.0 + 5.0 / (n - 6) if n > 6 else 1.0
    sigma = small_sample * np.sqrt(np.median(r2) / _CHI2_3_MEDIAN) + _NOISE_FLOOR_MM
    return sigma**2 * np.eye(3)


def _inlier_noise_cov(res: np.ndarray) -> np.ndarray:
    """Covariance of inlier residuals, corrected for the fit's dof and the truncation."""
    S = res.T @ res / max(res.shape[0] - 2, 1) / _TRUNCATION
    return S + _NOISE_FLOOR_MM**2 * np.eye(3)


def _reject(R, t, model, threshold, source):
    """Iterate inlier set and least squares from a RANSAC model; returns (inliers, noise_cov)."""
    n = R.shape[0]
    tip, pivot = model
    res = _residuals(R, t, tip, pivot)
    S = None if threshold is not None else _initial_noise_cov(np.sum(res * res, axis=1))
    previous = None
    for _ in range(MAX_ROUNDS):
        if threshold is None:
            inliers = _mahalanobis(res, S) <= MAHALANOBIS_THRESHOLD
            rule = f"Mahalanobis distance {MAHALANOBIS_THRESHOLD:.2f}"
        else:
            inliers = np.linalg.norm(res, axis=1) <= threshold
            rule = f"{threshold:.3g} mm"
        if count_distinct_poses(R[inliers], t[inliers]) < 3:
            raise DegenerateError(
                f"only {int(inliers.sum())} of {n} poses agree within {rule}; "
                "too few for a pivot calibration",
                source,
            )
        if previous is not None and np.array_equal(inliers, previous):
            break
        previous = inliers
        sol = solve_pivot(R, t, weights=inliers.astype(np.float64))
        res = sol.residuals
        if threshold is None:
            S = _inlier_noise_cov(res[inliers])
    return inliers, S


def robust_pivot(
    rotations: np.ndarray,
    translations: np.ndarray,
    *,
    robust: bool = True,
    threshold: float | None = None,
    min_spread_deg: float = MIN_SPREAD_DEG,
    trials: int = 500,
    serial: bool = True,
    rng=None,
    source: str | None = None,
) -> RobustPivotResult:
    """Pivot calibration with outlier rejection and an orientation-spread check.

    Parameters
    ----------
    rotations : ndarray of shape (N, 3, 3)
        marker2tracker rotations, in recording order.
    translations : ndarray of shape (N, 3)
        marker2tracker translations, mm.
    robust : bool
        Reject outliers (RANSAC + chi-square threshold); False gives plain least squares.
    threshold : float, optional
        Fixed rejection threshold on the residual length, mm (default: automatic, Mahalanobis
        distance 4.03 under the robust residual covariance).
    min_spread_deg : float
        Refuse when the orientation spread of the used poses is below this, degrees.
    trials : int
        RANSAC samples (all 3-pose sets when there are fewer).
    serial : bool
        Inflate the covariance for serially correlated residuals (module docstring).
    rng : None, int or numpy.random.Generator
        Passed to ``np.random.default_rng``.
    source : str, optional
        File the poses came from, named in error messages.

    Returns
    -------
    RobustPivotResult

    Raises
    ------
    DegenerateError
        Fewer than 3 distinct poses, or an orientation spread below ``min_spread_deg``.
    InputError
        Arrays of the wrong shape or non-finite; a non-positive threshold.

    Examples
    --------
    In a folder where ``lightpen simulate --preset paper-experiment --images --out session``
    wrote a simulated session (the examples run as doctests: tests/test_docs_examples.py):

    >>> import numpy as np
    >>> import lightpen
    >>> truth = lightpen.Truth.load("session/truth.json")  # the session's true poses
    >>> pivot = lightpen.robust_pivot(truth.rotations, truth.translations)
    >>> bool(np.allclose(pivot.tip, truth.tip)), bool(np.allclose(pivot.pivot, truth.pivot))
    (True, True)
    """
    R = check_array(rotations, "rotations", (None, 3, 3), source)
    t = check_array(translations, "translations", (R.shape[0], 3), source)
    if threshold is not None and not (np.isfinite(threshold) and threshold > 0):
        raise InputError(f"threshold must be a positive number of mm, got {threshold}")
    if trials < 1:
        raise InputError(f"trials must be at least 1, got {trials}")
    n = R.shape[0]
    distinct = count_distinct_poses(R, t)
    if distinct < 3:
        raise DegenerateError(
            f"only {distinct} distinct pose(s) in {n}; pivot calibration needs at least 3 "
            "at different orientations",
            source,
        )
    _check_spread(orientation_spread(R), min_spread_deg, "", source)
    least_squares = solve_pivot(R, t)
    warnings = []
    inliers = np.ones(n, dtype=bool)
    noise_cov = None
    method, n_trials = "least-squares", 0
    if robust and n < MIN_POSES_ROBUST:
        warnings.append(
            f"only {n} poses: no outlier rejection (it needs at least {MIN_POSES_ROBUST})"
        )
    elif robust:
        model, n_trials = _ransac(R, t, threshold, trials, np.random.default_rng(rng))
        method = "ransac-lmeds" if threshold is None else "ransac-msac"
        if model is None:
            raise DegenerateError(
                f"no 3-pose sample of {n} determines the tip: the poses barely rotate", source
            )
        inliers, noise_cov = _reject(R, t, model, threshold, source)
    final = solve_pivot(R[inliers], t[inliers])
    spread = orientation_spread(R[inliers])
    n_rej = int(n - inliers.sum())
    when = f" after rejecting {n_rej} pose(s)" if n_rej else ""
    _check_spread(spread, min_spread_deg, when, source)
    residuals = _residuals(R, t, final.tip, final.pivot)
    rho = min(max(serial_correlation(residuals, inliers), 0.0), MAX_RHO) if serial else 0.0
    inflation = float(np.sqrt((1.0 + rho) / (1.0 - rho)))
    cov = final.cov * inflation**2
    warnings += _warnings(final, cov, spread, least_squares, inliers, rho, inflation)
    return RobustPivotResult(
        tip=final.tip,
        pivot=final.pivot,
        cov=cov,
        residuals=residuals,
        inliers=inliers,
        rms_mm=final.rms,
        method=method,
        trials=n_trials,
        noise_cov=noise_cov,
        threshold_mm=None if threshold is None else float(threshold),
        serial_rho=rho,
        std_inflation=inflation,
        spread=spread,
        least_squares=least_squares,
        warnings=tuple(warnings),
    )


def _check_spread(spread: OrientationSpread, min_deg: float, when: str, source) -> None:
    if spread.min_deg < min_deg:
        d = spread.weakest_direction
        raise DegenerateError(
            f"orientation spread {spread.min_deg:.2f} deg{when} is below the {min_deg:g} deg "
            f"minimum: the tip along ({d[0]:.2f}, {d[1]:.2f}, {d[2]:.2f}) (marker frame) is "
            "undetermined; pivot the pointer about two different axes",
            source,
        )


def _warnings(final, cov, spread, least_squares, inliers, rho, inflation) -> list[str]:
    out = []
    n, n_in = inliers.size, int(inliers.sum())
    if not final.ok:
        out.append("the used poses do not determine every axis of the tip (rank deficient)")
    if spread.min_deg < WARN_SPREAD_DEG:
        out.append(
            f"small orientation spread ({spread.min_deg:.1f} deg < {WARN_SPREAD_DEG:g} deg): "
            "the tip is poorly determined along "
            + "({:.2f}, {:.2f}, {:.2f})".format(*spread.weakest_direction)
        )
    if n_in < 0.5 * n:
        out.append(
            f"{n - n_in} of {n} poses rejected (more than half): the robust fit may have "
            "locked onto a wrong consensus"
        )
    if inflation > 1.5:
        out.append(
            f"consecutive poses are correlated (lag-1 autocorrelation {rho:.2f}): tip_std is "
            f"inflated {inflation:.1f}x over the independent-pose value"
        )
    if n_in < n:
        shift = float(np.linalg.norm(least_squares.tip - final.tip))
        std = float(np.sqrt(np.trace(cov[:3, :3]))) if final.ok else np.inf
        if shift > 3.0 * std:
            out.append(
                f"plain least squares over all poses puts the tip {shift:.2f} mm away "
                f"(rms {least_squares.rms:.2f} mm): the rejected poses would pull it"
            )
    return out


def rejected_blocks(inliers) -> list[tuple[int, int]]:
    """Contiguous runs of rejected poses.

    Parameters
    ----------
    inliers : array_like of bool, shape (N,)

    Returns
    -------
    list of (int, int)
        ``(first, last)`` 0-based indices of each run, inclusive, in order.
    """
    bad = ~np.asarray(inliers, dtype=bool)
    blocks = []
    k, n = 0, bad.size
    while k < n:
        if bad[k]:
            j = k
            while j + 1 < n and bad[j + 1]:
                j += 1
            blocks.append((k, j))
            k = j + 1
        else:
            k += 1
    return blocks
