"""Tip calibration on a fixture: the tip that puts each point's mean contact where the fixture says.

One pivot session per fixture point i, poses ``(R_ik, t_ik)`` (marker2tracker, or a light pen's
target2camera). Two estimates of the tip p from the same sessions:

- **fixture**: the mean contact position of session i, ``m_i(p) = Rbar_i p + tbar_i`` (the means
  of its used poses' rotation matrices and translations), against the fixture: for a points
  fixture ``m_i = R_f x_i + t_f`` with the fixture's pose ``(R_f, t_f)`` unknown; for a distances
  fixture ``|m_i - m_j| = L_ij`` (``L`` one unknown for an invariant one). A contact that slides
  about its mean while the stylus turns leaves ``m_i`` where it was; a pivot fit cannot tell it
  from a tip off along the stylus. Gauss-Newton on the residuals weighted by their covariance:
  each mean's from its session's pivot residuals (their covariance over the poses, times the
  AR(1) inflation ``(1 + rho) / (1 - rho)`` of serially correlated poses,
  :func:`~lightpen.tracked.robust.serial_correlation`), plus the fixture's own std
  (``point_std`` or the distances'), or, where the file declares none, a std per coordinate
  estimated so that the weighted residuals' chi-square equals its degrees of freedom.
- **pivot-only**: one tip with one pivot point per session: the sessions' own pivot tips (a
  tracker's robust fit with its serial inflation, the light pen's joint maximum likelihood)
  combined by their information.

The two are independent to first order (the means against the poses' deviations from them). Their
difference ``d`` with covariance ``C_fixture + C_pivot`` gives ``chi2 = d^T C^-1 d`` on 3
degrees of freedom; above its 99 % quantile (11.34) the verdict is ``inconsistent`` and the
result is the fixture's tip alone, with the size of ``d`` along and across the stylus and the
likely cause; otherwise ``consistent`` and the information-weighted combination of both.
Where inconsistent and sessions left poses out, the fixture's covariance gains the part a
sliding contact's mean over the poses used can be off by (the slide is the pivot's offset
along the stylus; :data:`UNBALANCED` in the budget).

The stylus's axis is taken from ``axis_origin`` (the marker's origin for a tracker, the LED
centroid for a light pen) to the tip.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import brentq
from scipy.spatial.transform import Rotation

from ..errors import DegenerateError, InputError
from ..fileio import to_jsonable
from ..fixtures import Fixture
from ..geometry import skew
from ..stats import chi2_ppf, chi2_sf
from .robust import RobustPivotResult, robust_pivot, serial_correlation

__all__ = [
    "CONSISTENCY_LEVEL",
    "SLIDE_STEP_MM",
    "SLIDE_WARN_MM",
    "PointSession",
    "FixtureFit",
    "FixtureResult",
    "session_from_pivot",
    "session_from_poses",
    "fit_fixture",
    "calibrate_on_fixture",
    "check_sessions",
    "slide_sensitivity",
    "slide_sensitivity_along",
    "CONSISTENCY_CHI2",
    "mean_inflation",
    "pooled_noise",
    "ar1_pivot",
    "contact_note",
]

CONSISTENCY_LEVEL = 0.99
_THRESHOLD = float(chi2_ppf(CONSISTENCY_LEVEL, 3))  # 11.34
CONSISTENCY_CHI2 = _THRESHOLD  # the verdict's threshold on the chi-square of 3 dof
# the offset, in std of the difference along it, that the test finds 95 % of the time: the
# noncentrality of chi2(3) with P(> 11.34) = 0.95 is 22.67 (scipy.stats.ncx2), sqrt 4.76
DETECTABLE_STD = 4.762
DETECTABLE_WARN_MM = 0.5
SLIDE_STEP_MM = 0.1  # the contact slide the sensitivity is quoted for
SLIDE_WARN_MM = 0.5  # warn when that slide moves the tip more than this along the stylus
MAX_RHO = 0.99
UNBALANCED = "slide over the poses left out"  # the budget's part (:func:`_unbalanced`)
_MAX_ITER = 50
_COND_LIMIT = 1e10


def mean_inflation(rho: float, n: int) -> float:
    """Variance of the mean of ``n`` AR(1) residuals over their sample variance / n.

    ``rho`` is the lag-1 autocorrelation of residuals about their fitted mean, biased low by
    about ``(1 + 4 rho) / n`` (Kendall 1954): corrected to ``(n rho + 1) / (n - 4)``. The
    asymptotic factor ``f = (1 + rho) / (1 - rho)``; the residuals' sample variance lacks the
    variance of the mean, ``f / n`` of the process's, which the factor puts back
    (``f / (1 - f / n)``, capped at ``n``: the mean then known no better than one pose).

    Parameters
    ----------
    rho : float
    n : int

    Returns
    -------
    float
        Between 1 and ``n``.
    """
    if n <= 5:
        return float(max(n, 1))
    r = min(max((n * rho + 1.0) / (n - 4.0), 0.0), MAX_RHO)
    f = (1.0 + r) / (1.0 - r)
    return float(n) if f >= 0.5 * n else float(min(max(f / (1.0 - f / n), 1.0), n))


def slide_sensitivity(rotations: np.ndarray, tip: np.ndarray, axis_origin=None) -> float:
    """How far a pivot's tip moves along the stylus per :data:`SLIDE_STEP_MM` of contact slide.

    A contact that slides by ``s`` mm over the session's RMS tilt ``theta`` (rad, the turn that
    moves the stylus's axis) is a tip ``s / theta`` mm off along the axis to a pivot fit, whose
    residuals do not change.

    Parameters
    ----------
    rotations : ndarray of shape (N, 3, 3)
        The session's used rotations.
    tip : ndarray of shape (3,)
        marker frame, mm.
    axis_origin : ndarray of shape (3,), optional
        Where the stylus's axis starts in the marker frame (default the origin).

    Returns
    -------
    float
        mm of tip per 0.1 mm of slide (inf when the axis did not tilt).
    """
    return slide_sensitivity_along(rotations, _axis(tip, axis_origin))


def slide_sensitivity_along(rotations: np.ndarray, axis: np.ndarray) -> float:
    """:func:`slide_sensitivity` about a given stylus axis (unit, marker frame)."""
    R = np.asarray(rotations, dtype=np.float64)
    moved = np.einsum("kij,j->ki", R - R.mean(axis=0), np.asarray(axis, dtype=np.float64))
    tilt = float(np.sqrt(np.mean(np.sum(moved * moved, axis=1))))
    return SLIDE_STEP_MM / tilt if tilt > 0 else np.inf


def contact_note(sensitivity: float, fixture_hint: str) -> tuple[dict, str | None]:
    """The JSON note on what a pivot's std includes, and a warning when the spread is small."""
    note = {
        "assumes": "a contact that holds still while the stylus turns: a slide is not in tip_std",
        "tip_per_0.1mm_slide_mm": sensitivity,
    }
    warning = None
    if sensitivity > SLIDE_WARN_MM:
        warning = (
            f"small tilt: a contact that slides {SLIDE_STEP_MM:g} mm moves the tip "
            f"{sensitivity:.2f} mm along the stylus, unseen in the residuals and the std; "
            f"check it on a fixture ({fixture_hint})"
        )
    return note, warning


def _axis(tip, axis_origin) -> np.ndarray:
    origin = np.zeros(3) if axis_origin is None else np.asarray(axis_origin, dtype=np.float64)
    d = np.asarray(tip, dtype=np.float64) - origin
    n = float(np.linalg.norm(d))
    return d / n if n > 0 else np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class PointSession:
    """What one session on one fixture point contributes.

    Parameters
    ----------
    name : str
        The fixture point.
    mean_rotation : ndarray of shape (3, 3)
        Mean of the used poses' rotation matrices (not a rotation).
    mean_translation : ndarray of shape (3,)
        Mean of their translations, mm.
    mean_cov : ndarray of shape (3, 3)
        Covariance of the mean contact position from the pose noise, mm^2 (serially inflated).
    tip, tip_cov : ndarray of shape (3,), (3, 3)
        The session's own pivot tip and its covariance, mm, mm^2.
    rotations, translations : ndarray of shape (K, 3, 3), (K, 3)
        The used poses.
    residuals : ndarray of shape (N, 3)
        The session's pivot residuals, every pose, mm (for the pooled noise).
    used : ndarray of shape (N,) of bool
        The poses used.
    poses_used : int
    rms_mm : float
        RMS pivot residual, mm.
    source : str or None
    tip_inflation : float or None
        The serial-correlation factor in ``tip_cov``'s variance (``std_inflation`` squared of a
        tracker's pivot), replaced by the pooled one (:func:`pooled_noise`); None: the tip's
        covariance is left as it is (a light pen's ml fit).
    cross : ndarray of shape (3, 3) or None
        ``E[dm dp^T]``: the covariance of the mean contact's error with the session tip's, mm^2
        (:func:`pooled_noise` computes it; None: zero).
    poses_given : int or None
        The session's poses (or frames) before any was left out; None: as many as used.
    """

    name: str
    mean_rotation: np.ndarray
    mean_translation: np.ndarray
    mean_cov: np.ndarray
    tip: np.ndarray
    tip_cov: np.ndarray
    rotations: np.ndarray
    translations: np.ndarray
    residuals: np.ndarray
    used: np.ndarray
    poses_used: int
    rms_mm: float
    source: str | None = None
    tip_inflation: float | None = None
    cross: np.ndarray | None = None
    poses_given: int | None = None

    def contact(self, tip: np.ndarray) -> np.ndarray:
        """Mean contact position with the tip ``tip``, shape (3,), mm."""
        return self.mean_rotation @ tip + self.mean_translation


def session_from_pivot(
    name: str, rotations: np.ndarray, translations: np.ndarray, pivot: RobustPivotResult,
    source: str | None = None,
) -> PointSession:  # fmt: skip
    """A :class:`PointSession` from a session's poses and its robust pivot fit."""
    used = pivot.inliers
    R, t = rotations[used], translations[used]
    res = pivot.residuals[used]
    n = int(used.sum())
    S = res.T @ res / max(n - 2, 1)
    return PointSession(
        name=name,
        mean_rotation=R.mean(axis=0),
        mean_translation=t.mean(axis=0),
        mean_cov=S / n * mean_inflation(serial_correlation(pivot.residuals, used), n),
        tip=pivot.tip,
        tip_cov=pivot.tip_cov,
        rotations=R,
        translations=t,
        residuals=pivot.residuals,
        used=used,
        poses_used=n,
        rms_mm=pivot.rms_mm,
        source=source,
        tip_inflation=pivot.std_inflation**2,
        poses_given=len(rotations),
    )


def session_from_poses(
    name: str, rotations: np.ndarray, translations: np.ndarray, *, rng=0,
    source: str | None = None, **pivot_options,
) -> PointSession:  # fmt: skip
    """A :class:`PointSession` from a session's poses (:func:`robust_pivot` with ``rng``)."""
    pivot = robust_pivot(rotations, translations, rng=rng, source=source, **pivot_options)
    return session_from_pivot(name, rotations, translations, pivot, source)


@dataclass(frozen=True)
class FixtureFit:
    """The fixture's estimate of the tip.

    Parameters
    ----------
    tip : ndarray of shape (3,)
    tip_cov : ndarray of shape (3, 3)
        Everything in the budget (pose noise and the fixture's std), mm^2.
    budget : dict of str to ndarray of shape (3, 3)
        ``pose noise`` and ``fixture`` parts of ``tip_cov`` (and, in a result whose verdict is
        ``inconsistent``, :data:`UNBALANCED`: the contact's slide over the poses sessions left
        out, :func:`calibrate_on_fixture`).
    residuals : dict of str to float
        Per point (``NAME``) or per distance (``A-B``), mm: the length of a point's residual
        vector, or a distance's signed residual.
    residual_vectors : dict of str to ndarray of shape (3,) or None
        Points fixtures: contact minus fixture point, tracker frame, mm.
    rms_mm : float
    chi2 : float
        Weighted residual sum of squares.
    dof : int
    fixture_std : float
        The fixture's std used (declared, or estimated), mm.
    fixture_std_estimated : bool
    pose : dict or None
        Points fixtures: ``fixture2tracker`` rotation and translation.
    length : float or None
        Invariant fixtures: the fitted common length, mm.
    mean_gain : ndarray of shape (3, 3 S)
        How the tip moves with each session's mean contact (d tip / d m, sessions in order).
    birge : float
        ``chi2 / dof`` where the residuals scatter more than their declared covariance says
        (``tip_cov`` and the budget are scaled by it: the pose noise is estimated from few
        independent poses, and the scatter of the points is a second estimate of it), else 1.
    """

    tip: np.ndarray
    tip_cov: np.ndarray
    budget: dict
    residuals: dict
    residual_vectors: dict | None
    rms_mm: float
    chi2: float
    dof: int
    fixture_std: float
    fixture_std_estimated: bool
    pose: dict | None = None
    length: float | None = None
    mean_gain: np.ndarray | None = None
    birge: float = 1.0


class _Model:
    """Residuals of one fixture kind as functions of the unknowns; a packing written once."""

    def __init__(self, fixture: Fixture, sessions: list[PointSession]):
        self.fx = fixture
        self.s = sessions
        self.n_extra = {"points": 6, "distances": 0, "invariant": 1}[fixture.kind]

    @property
    def points(self) -> np.ndarray:
        return np.asarray(self.fx.points, dtype=np.float64)

    @property
    def pairs(self) -> np.ndarray:
        return np.asarray(self.fx.pairs, dtype=np.int64)

    def start(self, tip: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        m = np.array([s.contact(tip) for s in self.s])
        if self.fx.kind == "points":
            x = self.points
            rot, _ = Rotation.align_vectors(m - m.mean(axis=0), x - x.mean(axis=0))
            t = m.mean(axis=0) - rot.apply(x.mean(axis=0))
            return np.concatenate([tip, np.zeros(3), t]), rot.as_matrix()
        if self.fx.kind == "invariant":
            a, b = self.pairs.T
            return np.concatenate([tip, [np.mean(np.linalg.norm(m[a] - m[b], axis=1))]]), None
        return tip.copy(), None

    def residuals(self, x: np.ndarray, Rf):
        """``(r, G, D)``: residuals, their Jacobian in x, and their Jacobian in the means."""
        tip = x[:3]
        m = np.array([s.contact(tip) for s in self.s])
        Rbar = np.array([s.mean_rotation for s in self.s])
        n = len(self.s)
        if self.fx.kind == "points":
            fx = self.points @ np.asarray(Rf).T + x[6:9]
            r = (m - fx).reshape(-1)
            G = np.zeros((3 * n, 9))
            G[:, :3] = Rbar.reshape(3 * n, 3)
            G[:, 3:6] = np.concatenate([skew(v) for v in fx - x[6:9]])
            G[:, 6:9] = -np.tile(np.eye(3), (n, 1))
            return r, G, np.eye(3 * n)
        a, b = self.pairs.T
        diff = m[a] - m[b]
        dist = np.linalg.norm(diff, axis=1)
        u = diff / dist[:, None]
        lengths = self.fx.lengths if self.fx.kind == "distances" else np.full(a.size, x[3])
        r = dist - lengths
        G = np.einsum("ki,kij->kj", u, Rbar[a] - Rbar[b])
        if self.fx.kind == "invariant":
            G = np.hstack([G, -np.ones((a.size, 1))])
        D = np.zeros((a.size, 3 * n))
        for k, (i, j) in enumerate(zip(a, b)):
            D[k, 3 * i : 3 * i + 3] = u[k]
            D[k, 3 * j : 3 * j + 3] = -u[k]
        return r, G, D

    def fixture_cov_shape(self, size: int) -> np.ndarray:
        """Covariance of the fixture's own error per unit std (declared std when it has one)."""
        fx = self.fx
        if fx.kind == "points":
            std = fx.point_std if fx.point_std is not None else np.ones(len(fx.names))
            return np.diag(np.repeat(std**2, 3))
        std = fx.length_std if fx.length_std is not None else np.ones(size)
        return np.diag(std**2)

    @property
    def declared(self) -> bool:
        fx = self.fx
        return (fx.point_std if fx.kind == "points" else fx.length_std) is not None


def _gauss_newton(model: _Model, x, Rf, C_fix):
    C_m = _block_diag([s.mean_cov for s in model.s])
    for _ in range(_MAX_ITER):
        r, G, D = model.residuals(x, Rf)
        C = D @ C_m @ D.T + C_fix
        W = np.linalg.inv(C)
        N = G.T @ W @ G
        step = -np.linalg.lstsq(N, G.T @ W @ r, rcond=None)[0]
        x = x + step
        if Rf is not None:
            Rf = Rotation.from_rotvec(x[3:6]).as_matrix() @ Rf
            x[3:6] = 0.0
        if np.max(np.abs(step)) < 1e-10:
            break
    r, G, D = model.residuals(x, Rf)
    C_pose = D @ C_m @ D.T
    return x, Rf, r, G, C_pose


def _block_diag(blocks) -> np.ndarray:
    n = len(blocks)
    out = np.zeros((3 * n, 3 * n))
    for i, b in enumerate(blocks):
        out[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] = b
    return out


def fit_fixture(
    fixture: Fixture, sessions: list[PointSession], start_tip: np.ndarray
) -> FixtureFit:
    """The tip (and the fixture's pose or length) from the sessions' mean contact positions.

    Parameters
    ----------
    fixture : Fixture
    sessions : list of PointSession
        One per fixture point, in ``fixture.names`` order.
    start_tip : ndarray of shape (3,)
        Where Gauss-Newton starts (the pivot-only tip).

    Returns
    -------
    FixtureFit

    Raises
    ------
    DegenerateError
        The fixture cannot determine the tip (the stylus leaned the same way at every point),
        or no degrees of freedom are left to estimate an undeclared std.
    """
    model = _Model(fixture, sessions)
    x, Rf = model.start(np.asarray(start_tip, dtype=np.float64))
    size = model.residuals(x, Rf)[0].size
    dof = size - 3 - model.n_extra
    shape = model.fixture_cov_shape(size)
    s2 = 1.0 if model.declared else 0.0
    x, Rf, r, G, C_pose = _gauss_newton(model, x, Rf, s2 * shape)
    if not model.declared:
        if dof < 1:
            raise DegenerateError(
                f"{size} residuals for {3 + model.n_extra} unknowns: declare the fixture's std "
                "(point_std or distance_std) to calibrate on it",
                fixture.source,
            )
        for _ in range(5):  # the std that makes chi2 = dof, and the fit under it
            s2 = _std_for_dof(r, C_pose, shape, dof)
            x, Rf, r, G, C_pose = _gauss_newton(model, x, Rf, s2 * shape)
    C = C_pose + s2 * shape
    W = np.linalg.inv(C)
    N = G.T @ W @ G
    if np.linalg.cond(N) > _COND_LIMIT:
        raise DegenerateError(
            "the fixture does not determine the tip: the stylus leaned the same way at every "
            "point (lean it a different way at each, or use a pivot)",
            fixture.source,
        )
    cov = np.linalg.inv(N)
    A = cov @ G.T @ W
    budget = {
        "pose noise": (A @ C_pose @ A.T)[:3, :3],
        "fixture": (A @ (s2 * shape) @ A.T)[:3, :3],
    }
    chi2 = float(r @ W @ r)
    birge = chi2 / dof if model.declared and dof > 0 and chi2 > dof else 1.0
    if birge > 1.0:  # the residuals scatter more than the covariances say: widen by the ratio
        cov = cov * birge
        budget = {k: v * birge for k, v in budget.items()}
    fit = _fixture_fit(fixture, model, x, Rf, r, cov, budget, chi2, dof, s2)
    return replace(fit, mean_gain=-(A @ model.residuals(x, Rf)[2])[:3], birge=birge)


def _std_for_dof(r, C_pose, shape, dof) -> float:
    def excess(s2):
        return float(r @ np.linalg.solve(C_pose + s2 * shape, r)) - dof

    if excess(0.0) <= 0:
        return 0.0
    hi = 1.0
    while excess(hi) > 0:
        hi *= 10.0
    return float(brentq(excess, 0.0, hi, xtol=1e-12 * hi))


def _fixture_fit(fixture, model, x, Rf, r, cov, budget, chi2, dof, s2) -> FixtureFit:
    names = fixture.names
    std = (
        float(np.sqrt(s2))
        if not model.declared
        else float(np.max(fixture.point_std if fixture.kind == "points" else fixture.length_std))
    )
    if fixture.kind == "points":
        vec = r.reshape(-1, 3)
        residuals = {n: float(np.linalg.norm(v)) for n, v in zip(names, vec)}
        vectors = dict(zip(names, vec))
        pose = {"fixture2tracker_R": Rf, "fixture2tracker_t": x[6:9]}
        rms = float(np.sqrt(np.mean(np.sum(vec * vec, axis=1))))
    else:
        residuals = {f"{names[i]}-{names[j]}": float(e) for (i, j), e in zip(fixture.pairs, r)}
        vectors, pose = None, None
        rms = float(np.sqrt(np.mean(r * r)))
    return FixtureFit(
        tip=x[:3].copy(),
        tip_cov=cov[:3, :3],
        budget=budget,
        residuals=residuals,
        residual_vectors=vectors,
        rms_mm=rms,
        chi2=chi2,
        dof=dof,
        fixture_std=std,
        fixture_std_estimated=not model.declared,
        pose=pose,
        length=float(x[3]) if fixture.kind == "invariant" else None,
    )


@dataclass(frozen=True)
class FixtureResult:
    """A tip calibrated on a fixture, checked against the pivot-only tip of the same sessions.

    Parameters
    ----------
    tip, tip_cov : ndarray of shape (3,), (3, 3)
        The result: the combination where consistent, else the fixture's tip.
    fixture : FixtureFit
    pivot_tip, pivot_cov : ndarray of shape (3,), (3, 3)
        The pivot-only tip.
    pivot_chi2 : float
        The sessions' own pivot tips about ``pivot_tip`` (3 (S - 1) degrees of freedom).
    chi2 : float
        ``d^T (C_fixture + C_pivot)^-1 d``, ``d = pivot_tip - fixture.tip``.
    consistent : bool
    along_mm, across_mm : float
        ``d`` along the stylus's axis (positive: the pivot's tip farther out) and across it.
    detectable_along_mm : float
        The smallest ``d`` along the axis the test finds 95 % of the time: a slide smaller than
        this may pass as consistent and enter the combined tip.
    verdict : str
        One line: by how much, which way and the likely cause.
    sessions : tuple of PointSession
    axis : ndarray of shape (3,)
        The stylus's axis used, unit, marker frame.
    warnings : tuple of str
    cross_cov : ndarray of shape (3, 3)
        ``E[d fixture.tip d pivot_tip^T]``, mm^2 (both from the same poses).
    """

    tip: np.ndarray
    tip_cov: np.ndarray
    fixture: FixtureFit
    pivot_tip: np.ndarray
    pivot_cov: np.ndarray
    pivot_chi2: float
    chi2: float
    consistent: bool
    along_mm: float
    across_mm: float
    detectable_along_mm: float
    verdict: str
    sessions: tuple
    axis: np.ndarray
    warnings: tuple = field(default=())
    cross_cov: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))

    @property
    def tip_std_total(self) -> np.ndarray:
        """Std per axis of ``tip`` with everything in the budget, mm."""
        return np.sqrt(np.diag(self.tip_cov))

    def to_json(self, extra: dict | None = None) -> dict:
        """The result's JSON (keys ``tip``, ``tip_cov``, ``tip_std_total``, ``pivot_only``,
        ``fixture``, ``consistency``, ``sessions``, ``warnings``)."""
        f = self.fixture
        sens = {s.name: slide_sensitivity_along(s.rotations, self.axis) for s in self.sessions}
        doc = {
            "format": "lightpen-calibration",
            "version": 1,
            "method": "fixture",
            "tip": self.tip,
            "tip_cov": self.tip_cov,
            "tip_std_total": self.tip_std_total,
            "tip_std_budget": {k: np.sqrt(np.diag(v)) for k, v in f.budget.items()},
            "combined": self.consistent,
            "pivot_only": {
                "tip": self.pivot_tip,
                "tip_cov": self.pivot_cov,
                "tip_std": np.sqrt(np.diag(self.pivot_cov)),
                "sessions_chi2": self.pivot_chi2,
                "sessions_dof": 3 * (len(self.sessions) - 1),
                "assumes": "a contact that holds still while the stylus turns",
                "tip_per_0.1mm_slide_mm": sens,
            },
            "fixture": {
                "tip": f.tip,
                "tip_cov": f.tip_cov,
                "rms_mm": f.rms_mm,
                "residuals": f.residuals,
                "pose": f.pose,
                "length_mm": f.length,
                "chi2": f.chi2,
                "dof": f.dof,
                "std_mm": f.fixture_std,
                "std_estimated": f.fixture_std_estimated,
                "std_scaled_by": float(np.sqrt(f.birge)),
            },
            "consistency": {
                "mahalanobis": float(np.sqrt(self.chi2)),
                "chi2": self.chi2,
                "dof": 3,
                "threshold_chi2": _THRESHOLD,
                "level": CONSISTENCY_LEVEL,
                "p_value": float(chi2_sf(self.chi2, 3)),
                "verdict": "consistent" if self.consistent else "inconsistent",
                "along_stylus_mm": self.along_mm,
                "across_stylus_mm": self.across_mm,
                "detectable_along_stylus_mm": self.detectable_along_mm,
                "cross_cov": self.cross_cov,
                "explanation": self.verdict,
            },
            "stylus_axis": self.axis,
            "sessions": [
                {
                    "point": s.name,
                    "source": s.source,
                    "poses_used": s.poses_used,
                    "rms_mm": s.rms_mm,
                    "tip": s.tip,
                    "tip_std": np.sqrt(np.diag(s.tip_cov)),
                    "mean_contact": s.contact(self.tip),
                }
                for s in self.sessions
            ],
            "warnings": list(self.warnings),
        }
        if extra:
            doc.update(extra)
        return to_jsonable(doc)


def pooled_noise(sessions: list[PointSession]) -> tuple[list[PointSession], np.ndarray, float]:
    """The sessions with their means' covariance from the noise of all of them together.

    One stylus on one tracker (or one pen before one camera) in one sitting: the same noise at
    every point. A session's own covariance and serial correlation come from few independent
    samples (90 poses at a correlation of 0.9 are worth about 5), which makes the weights, and
    the std, noisy; pooled over the sessions they are not (each session keeps its own scale).
    The noise is modelled as AR(1) with
    the pooled lag-1 correlation, bias-corrected (:func:`mean_inflation`); each session's mean
    has the pooled covariance times ``sum_kl rho^|k - l| / n^2`` over its used poses.

    Returns
    -------
    sessions : list of PointSession
    noise_cov : ndarray of shape (S, 3, 3)
        Per session, the per-pose covariance of the contact's noise, mm^2: the pooled
        covariance's shape scaled to the session's own residuals (a session may be noisier
        than another: a different lean, a farther marker; its scale alone comes from its few
        independent samples).
    rho : float
        Bias-corrected lag-1 correlation.
    """
    num = den_a = den_b = 0.0
    scatter = np.zeros((3, 3))
    count = 0
    for s in sessions:
        r, u = s.residuals, s.used
        pair = u[:-1] & u[1:]
        a, b = r[:-1][pair], r[1:][pair]
        num += float(np.sum(a * b))
        den_a += float(np.sum(a * a))
        den_b += float(np.sum(b * b))
        scatter += r[u].T @ r[u]
        count += int(u.sum()) - 2
    raw = float(num / np.sqrt(den_a * den_b)) if den_a > 0 and den_b > 0 else 0.0
    n_mean = float(np.mean([s.poses_used for s in sessions]))
    rho = min(max((n_mean * raw + 1.0) / (n_mean - 4.0), 0.0), MAX_RHO) if n_mean > 5 else 0.0
    g = _lag_sum(rho, np.arange(int(round(n_mean)))) / max(n_mean, 1.0)
    S = scatter / max(count, 1) / max(1.0 - g / n_mean, 0.5)
    out, scales = [], []
    for s in sessions:
        idx = np.flatnonzero(s.used)
        r = s.residuals[idx]
        k = float(np.sum(r * r) / max(idx.size - 2, 1) / max(1.0 - g / n_mean, 0.5) / np.trace(S))
        scales.append(k)
        tip_cov, cross = s.tip_cov, None
        if s.tip_inflation is not None:  # the pooled serial correlation, not the session's own
            c = min(max(raw, 0.0), MAX_RHO)
            tip_cov = tip_cov * ((1.0 + c) / (1.0 - c) / s.tip_inflation)
            # the mean's and the tip's errors covary as AR(1) says, at the tip's own scale
            model_cov, cross = ar1_pivot(s.rotations, idx, k * S, rho)
            cross = cross * np.sqrt(np.trace(tip_cov) / np.trace(model_cov))
        mean_cov = k * S * _lag_sum(rho, idx) / idx.size**2
        out.append(replace(s, mean_cov=mean_cov, tip_cov=tip_cov, cross=cross))
    return out, np.array([k * S for k in scales]), rho


def ar1_pivot(
    rotations: np.ndarray, idx: np.ndarray, noise_cov: np.ndarray, rho: float
) -> tuple[np.ndarray, np.ndarray]:
    """A least-squares pivot's tip covariance under AR(1) pose noise, and its cross-covariance
    with the session's mean contact.

    The pivot's tip error is ``dp = -M^-1 sum_k (R_k - Rbar)^T e_k`` with
    ``M = sum_k (R_k - Rbar)^T (R_k - Rbar)``; the mean contact's ``dm = mean_k e_k``. With
    ``E[e_k e_l^T] = rho^|i_k - i_l| S``: ``Cov(dp) = M^-1 (sum_kl rho^|..| (R_k - Rbar)^T S
    (R_l - Rbar)) M^-1`` and ``E[dm dp^T] = -(1/n) S (sum_k g_k (R_k - Rbar)) M^-1``,
    ``g_k = sum_l rho^|i_k - i_l|``: zero for white noise, not for serially correlated poses
    (the first and last poses weigh less in the sums of their neighbours).

    Parameters
    ----------
    rotations : ndarray of shape (n, 3, 3)
        The used rotations, in recording order.
    idx : ndarray of shape (n,)
        Their positions in the recording.
    noise_cov : ndarray of shape (3, 3)
        ``S``, the per-pose covariance of the contact's noise, mm^2.
    rho : float
        Lag-1 correlation.

    Returns
    -------
    tip_cov : ndarray of shape (3, 3)
    cross : ndarray of shape (3, 3)
        ``E[dm dp^T]``, mm^2.
    """
    dR = rotations - rotations.mean(axis=0)
    L = _lags(rho, np.asarray(idx))
    M_inv = np.linalg.inv(np.einsum("kji,kjl->il", dR, dR))
    middle = np.einsum("kji,jm,kl,lmn->in", dR, noise_cov, L, dR, optimize=True)
    tip_cov = M_inv @ middle @ M_inv
    cross = -noise_cov @ np.einsum("k,kij->ij", L.sum(axis=1), dR) @ M_inv / dR.shape[0]
    return 0.5 * (tip_cov + tip_cov.T), cross


def _pool(sessions: list[PointSession]):
    """The sessions' own tips combined by their information: (tip, cov, chi2 about it).

    Where the tips scatter more than their covariances say (chi2 above its 3 (S - 1) degrees
    of freedom), the covariance is scaled by chi2 / dof (the Birge ratio): weights from few
    independent samples each make the combination's own std optimistic, more so the more
    sessions it pools.
    """
    infos = [np.linalg.inv(s.tip_cov) for s in sessions]
    cov = np.linalg.inv(sum(infos))
    tip = cov @ sum(i @ s.tip for i, s in zip(infos, sessions))
    chi2 = float(sum((s.tip - tip) @ i @ (s.tip - tip) for i, s in zip(infos, sessions)))
    dof = 3 * (len(sessions) - 1)
    scale = chi2 / dof if dof > 0 and chi2 > dof else 1.0
    return tip, cov * scale, chi2, [np.sqrt(scale) * cov @ i for i in infos]


def _cross(fit: FixtureFit, sessions: list[PointSession], weights) -> np.ndarray:
    """``E[d tip_fixture d tip_pivot^T]``, shape (3, 3), mm^2: both from the same poses.

    The fixture's tip moves with each mean contact (``fit.mean_gain``), the pivot-only tip is
    ``sum_i B_i p_i`` (``weights``); sessions are independent of each other, and a session's
    mean and tip covary by ``cross`` (:func:`ar1_pivot`).
    """
    out = np.zeros((3, 3))
    if fit.mean_gain is None:
        return out
    for i, (s, B) in enumerate(zip(sessions, weights)):
        if s.cross is not None:
            out += fit.mean_gain[:, 3 * i : 3 * i + 3] @ s.cross @ B.T
    return out


def _combine(fit: FixtureFit, pivot_tip, pivot_cov, cross):
    """The best linear combination of two correlated estimates of one tip: (tip, cov).

    ``a`` the fixture's (``Ca``), ``b`` the pivot's (``Cb``), ``Cab = E[da db^T]``:
    ``x = a + K (b - a)``, ``K = (Ca - Cab) Cd^-1``, ``Cd = Ca + Cb - Cab - Cab^T``.
    """
    Ca, a = fit.tip_cov, fit.tip
    Cd = Ca + pivot_cov - cross - cross.T
    K = (Ca - cross) @ np.linalg.inv(Cd)
    cov = Ca - K @ (Ca - cross).T
    return a + K @ (pivot_tip - a), 0.5 * (cov + cov.T)


def _lags(rho: float, idx: np.ndarray) -> np.ndarray:
    """``rho^|i_k - i_l|`` for the used poses' positions ``idx``, shape (n, n)."""
    return rho ** np.abs(idx[:, None] - idx[None, :]).astype(np.float64)


def _lag_sum(rho: float, idx: np.ndarray) -> float:
    return float(np.sum(_lags(rho, idx)))


def check_sessions(fixture: Fixture, names) -> None:
    """Refuse a session for a point the fixture does not have, or a point with no session."""
    for name in names:
        fixture.index(name)
    missing = [n for n in fixture.names if n not in names]
    if missing:
        raise InputError(
            f"no session for point{'s' if len(missing) > 1 else ''} {', '.join(missing)} of "
            f"fixture {fixture.name!r} (give NAME=POSES for each)",
            fixture.source,
        )


def calibrate_on_fixture(fixture: Fixture, sessions: dict, *, axis_origin=None) -> FixtureResult:
    """Fixture tip, pivot-only tip, their consistency and the result (module docstring).

    Parameters
    ----------
    fixture : Fixture
    sessions : dict of str to PointSession
        One session per fixture point, by name.
    axis_origin : ndarray of shape (3,), optional
        Where the stylus's axis starts (marker frame), for the along/across split.

    Returns
    -------
    FixtureResult

    Raises
    ------
    InputError
        A session for a point the fixture does not have, or a point with no session.
    DegenerateError
        See :func:`fit_fixture`; a session whose tip is not determined on every axis.
    """
    check_sessions(fixture, sessions)
    ordered, _, _ = pooled_noise([sessions[n] for n in fixture.names])
    for s in ordered:
        if not np.all(np.isfinite(s.tip_cov)):
            raise DegenerateError(f"point {s.name}: its pivot does not determine the tip", s.source)
    pivot_tip, pivot_cov, pivot_chi2, weights = _pool(ordered)
    fit = fit_fixture(fixture, ordered, pivot_tip)
    d = pivot_tip - fit.tip
    cross = _cross(fit, ordered, weights)
    C = fit.tip_cov + pivot_cov - cross - cross.T
    chi2 = float(d @ np.linalg.solve(C, d))
    consistent = chi2 <= _THRESHOLD
    axis = _axis(fit.tip, axis_origin)
    along = float(d @ axis)
    across = float(np.linalg.norm(d - along * axis))
    warnings = []
    if consistent:
        tip, cov = _combine(fit, pivot_tip, pivot_cov, cross)
    else:
        extra, warning = _unbalanced(ordered, fit, along, axis)
        if extra is not None:
            budget = {**fit.budget, UNBALANCED: extra}
            fit = replace(fit, tip_cov=fit.tip_cov + extra, budget=budget)
        warnings += [warning] if warning else []
        tip, cov = fit.tip, fit.tip_cov
    verdict = _verdict(consistent, chi2, along, across, d, C, axis)
    detectable = DETECTABLE_STD / float(np.sqrt(axis @ np.linalg.solve(C, axis)))
    if detectable > DETECTABLE_WARN_MM:
        warnings.append(
            f"these sessions find a pivot tip off along the stylus only above {detectable:.2f} mm "
            "(95 % of the time): lean the stylus more differently from point to point, or add "
            "points"
        )
    if fit.fixture_std_estimated:
        warnings.append(
            f"the fixture file declares no std: {1000 * fit.fixture_std:.0f} um per coordinate "
            "estimated from its residuals"
        )
    elif chi2_sf(fit.chi2, fit.dof) < 1e-3 if fit.dof > 0 else False:
        worst = max(fit.residuals, key=lambda k: abs(fit.residuals[k]))
        warnings.append(
            f"the fixture's residuals (rms {fit.rms_mm:.3f} mm, chi2 {fit.chi2:.1f} on {fit.dof}) "
            f"exceed its declared std; worst {worst} ({fit.residuals[worst]:.3f} mm): a wrong "
            "point, a point touched in the wrong place, or a std too small"
        )
    return FixtureResult(
        tip=tip, tip_cov=cov, fixture=fit, pivot_tip=pivot_tip, pivot_cov=pivot_cov,
        pivot_chi2=pivot_chi2, chi2=chi2, consistent=consistent, along_mm=along,
        across_mm=across, detectable_along_mm=detectable, verdict=verdict,
        sessions=tuple(ordered), axis=axis,
        warnings=tuple(warnings), cross_cov=cross,
    )  # fmt: skip


def _unbalanced(sessions: list[PointSession], fit: FixtureFit, along: float, axis):
    """The fixture tip's covariance from a sliding contact over sessions that left poses out,
    and a warning where it matters; ``(None, None)`` where no session left one out.

    A contact that slides by ``s`` mm per radian about its mean over a session's whole motion
    has that mean only over the whole motion: with ``k`` of its ``n`` poses left out (the pen
    out of view at one end of the tilt, rejected poses), the mean contact of the poses used is
    off by ``s (k / n) (ubar_left_out - ubar_used)`` (``u`` the stylus's axis, pose source's
    frame). The slide is the pivot-only tip's offset along the stylus; ``|ubar_left_out -
    ubar_used|`` is taken as the used poses' largest turn of the axis from their mean (poses
    left out where the pen left the view lie at least that far out), ``B`` the shift it gives.
    Its direction is unknown, across the session's mean axis: a covariance ``B^2 / 2`` per
    direction of that plane, through the fit's gain; sessions independent. Warned where the
    shifts, added in their worst direction, exceed half the fixture tip's std along the
    stylus.
    """
    if fit.mean_gain is None:
        return None, None
    cov, worst, lost = np.zeros((3, 3)), 0.0, []
    for i, s in enumerate(sessions):
        given = s.poses_given or s.poses_used
        if given <= s.poses_used:
            continue
        u = np.einsum("kij,j->ki", s.rotations, axis)
        ubar = u.mean(axis=0)
        bound = abs(along) * (given - s.poses_used) / given
        bound *= float(np.max(np.linalg.norm(u - ubar, axis=1)))
        G = fit.mean_gain[:, 3 * i : 3 * i + 3]
        across = np.eye(3) - np.outer(ubar, ubar) / float(ubar @ ubar)
        cov += G @ across @ G.T * (bound**2 / 2.0)
        worst += float(np.linalg.norm(axis @ G)) * bound
        lost.append(f"{s.name} {given - s.poses_used} of {given}")
    if not lost:
        return None, None
    std = float(np.sqrt(axis @ fit.tip_cov @ axis))
    if worst <= 0.5 * std:
        return 0.5 * (cov + cov.T), None
    return 0.5 * (cov + cov.T), (
        f"the contact slides (the pivot-only tip {abs(along):.2f} mm off along the stylus) and "
        f"sessions left poses out ({', '.join(lost)}): the mean contact of the poses used is not "
        f"the contact's mean over the whole motion, which can move the fixture's tip by up to "
        f"about {worst:.3f} mm along the stylus (its std there {std:.3f} mm before its part "
        f"'{UNBALANCED}'); keep the pen in view over the whole motion at each point"
    )


def _verdict(consistent, chi2, along, across, d, C, axis) -> str:
    m = float(np.sqrt(chi2))
    if consistent:
        return (
            f"consistent: the pivot-only tip is {np.linalg.norm(d):.3f} mm from the fixture's "
            f"({m:.1f} std, within the 99 % level); the result combines both"
        )
    std_along = float(np.sqrt(axis @ C @ axis))
    way = "farther out" if along > 0 else "shorter"
    if abs(along) >= across:
        cause = (
            "the contact slides as the stylus turns (a shallow, worn or too wide divot or "
            "cone), or the pose source's error depends on the orientation"
        )
    else:
        cause = (
            "the pose source has an orientation-dependent error, or a fixture point is wrong "
            "(see its residual)"
        )
    return (
        f"inconsistent: the pivot-only tip is {abs(along):.2f} mm {way} along the stylus "
        f"({abs(along) / std_along:.1f} std) and {across:.2f} mm across it ({m:.1f} std in all, "
        f"beyond the 99 % level); likely cause: {cause}; the result is the fixture's tip"
    )
