"""Geometric features from measured points: distance, line, plane, circle (3D) and sphere.

Every fit minimises the geometric (orthogonal) distances of the points to the feature:

- line: the distance of each point to the line (two components across the line);
- plane: the signed distance along the normal;
- circle: the two components of the vector from each point to the nearest point of the circle,
  one along the circle's normal (out of its plane) and one radial (in its plane);
- sphere: the signed radial distance, positive outside.

Start values come from NumPy's SVD (line, plane, the circle's plane) and the algebraic
least-squares circle/sphere (a linear problem); SciPy's ``least_squares`` (Levenberg-Marquardt)
then refines the geometric fit. Lines, planes and the circle's normal are parameterised minimally
(a unit vector tilted in its tangent plane), so the information matrix has no gauge freedom.

Uncertainty of the parameters, from the Jacobian J of the residuals at the solution:

- Without point covariances (or when any selected point lacks one): the points are taken as
  independent with the same isotropic noise, so the fit is the maximum-likelihood one and
  ``cov = s^2 (J^T J)^-1`` with the residual variance ``s^2 = sum(r^2) / dof``,
  ``dof = (residuals per point) * N - (parameters)``. With ``dof = 0`` (as many unknowns as data:
  two points on a line, three on a plane or circle, four on a sphere) nothing measures the noise:
  every std is ``inf`` and a warning says so. ``uncertainty == "residuals"``.
- With a covariance C_i for every point: each point's residual r_i (1 or 2 components) has the
  covariance S_i = G_i C_i G_i^T, G_i = dr_i/dp_i; the fit minimises sum r_i^T S_i^-1 r_i (the
  "effective variance" form of maximum likelihood, exact to first order in the noise) and
  ``cov = k (J_w^T J_w)^-1`` with the whitened Jacobian J_w and ``k = max(1, chi2 / dof)``: the
  stated covariances are trusted unless the residuals are larger than they allow (form error of
  the part, a slip of the probe), in which case the uncertainty is inflated by the reduced
  chi-square (the Birge ratio). ``uncertainty`` is ``"covariances"`` or ``"covariances x chi2"``.

Adequacy: with covariances, a fit whose chi-square exceeds what the points' uncertainty allows at
the :data:`ADEQUACY_LEVEL` (chi-square with ``dof`` degrees of freedom) warns that the points do
not lie on the feature to within their std (form error, a wrong point, an understated std): its
std are inflated, but the feature may be the wrong model. Without covariances the noise is not
known; a fit whose RMS residual exceeds :data:`FORM_RATIO` of the points' RMS extent warns that
the points do not look like the feature.

Angles are reported in degrees: ``direction_std_deg`` / ``normal_std_deg`` is the RMS angle between
the estimated and the true unit vector, ``sqrt(trace(direction_cov))`` in degrees. Directions and
normals are unit vectors; a line points from the first point towards the last, a plane's and a
circle's normal points towards the origin of the frame (the camera, for measured points).

Degenerate input raises :class:`~lightpen.errors.DegenerateError` (too few points, all points
coincident, collinear points for a plane or circle, coplanar points for a sphere); malformed
arrays raise :class:`~lightpen.errors.InputError`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from .errors import DegenerateError, InputError, check_array
from .fileio import array_from_json, json_document, read_json, to_jsonable
from .stats import chi2_sf

__all__ = [
    "Distance",
    "Fit",
    "LineFit",
    "PlaneFit",
    "CircleFit",
    "SphereFit",
    "feature_from_json",
    "load_feature",
    "distance",
    "fit_line",
    "fit_plane",
    "fit_circle",
    "fit_sphere",
    "MIN_POINTS",
    "ADEQUACY_LEVEL",
    "FORM_RATIO",
    "FITS",
    "to_json",
]

MIN_POINTS = {"line": 2, "plane": 3, "circle": 3, "sphere": 4}
# Exact degeneracy: an extent below 1e-9 of the coordinates' magnitude is rounding, not geometry.
_REL_TOL = 1e-9
_RANK_TOL = 1e-10  # smallest / largest singular value of the whitened Jacobian
# Below 5 degrees of freedom a std from the residuals is off by over 30 % in more than a third
# of cases (chi-square with dof degrees of freedom): warn.
_FEW_DOF = 5
# One honest fit in a thousand is flagged: the level of the measuring report's scatter test.
ADEQUACY_LEVEL = 1e-3
# Without covariances: residuals over 5 % of the points' RMS extent are not a measured feature
# (a 100 mm plate flat to 0.5 mm gives 0.4 %; six points of a circle fitted by a line give 70 %).
FORM_RATIO = 0.05


@dataclass(frozen=True)
class Distance:
    """Distance between two measured points.

    Parameters
    ----------
    names : tuple of str
        The two points.
    distance : float
        mm.
    std : float
        mm, by first-order propagation of the two (independent) covariances; NaN if either point
        has no covariance.
    vector : ndarray of shape (3,)
        Second point minus first point, mm.
    warnings : tuple of str
    """

    names: tuple
    distance: float
    std: float
    vector: np.ndarray
    warnings: tuple = ()

    @classmethod
    def from_json(cls, doc: dict, source: str | None = None) -> Distance:
        """The distance a ``lightpen features ... distance --out`` document holds."""
        return _feature_of(cls, doc, source, "distance")

    @classmethod
    def load(cls, path) -> Distance:
        """Read the JSON of ``lightpen features ... distance --out``."""
        path = os.fspath(path)
        return cls.from_json(read_json(path), path)


@dataclass(frozen=True)
class Fit:
    """What every fitted feature reports.

    Parameters
    ----------
    names : tuple of str
        The points used, in order.
    residuals : ndarray of shape (N,)
        Per point, mm: the signed distance for a plane (along the normal) and a sphere (outside
        positive), the unsigned distance to a line or a circle.
    rms : float
        ``sqrt(mean(residuals^2))``, mm.
    dof : int
        Degrees of freedom of the fit (scalar residuals minus parameters).
    chi2_reduced : float
        ``sum r^T S^-1 r / dof`` with the points' covariances; NaN without them or with dof 0.
    uncertainty : str
        ``"residuals"``, ``"covariances"`` or ``"covariances x chi2"`` (see the module docstring).
    warnings : tuple of str
    """

    names: tuple
    residuals: np.ndarray
    rms: float
    dof: int
    chi2_reduced: float
    uncertainty: str
    warnings: tuple

    @classmethod
    def from_json(cls, doc: dict, source: str | None = None) -> Fit:
        """The fit a ``lightpen features --out`` document holds: ``Fit.from_json`` gives any
        fitted feature, ``CircleFit.from_json`` (and so on) only that one."""
        return _feature_of(cls, doc, source, "fitted feature" if cls is Fit else _KINDS[cls])

    @classmethod
    def load(cls, path) -> Fit:
        """Read the JSON of ``lightpen features --out``."""
        path = os.fspath(path)
        return cls.from_json(read_json(path), path)


@dataclass(frozen=True)
class LineFit(Fit):
    """Best-fit line ``point + s * direction``.

    Parameters
    ----------
    point : ndarray of shape (3,)
        The point of the line nearest the points' centroid, mm.
    direction : ndarray of shape (3,)
        Unit vector, from the first point towards the last.
    point_cov : ndarray of shape (3, 3)
        Covariance of ``point`` across the line, mm^2 (rank 2).
    direction_cov : ndarray of shape (3, 3)
        Covariance of ``direction``, rad^2 (rank 2).
    direction_std_deg : float
        RMS angular error of ``direction``, degrees.
    """

    point: np.ndarray
    direction: np.ndarray
    point_cov: np.ndarray
    direction_cov: np.ndarray
    direction_std_deg: float

    @property
    def point_std(self) -> np.ndarray:
        """Standard deviation of ``point`` per axis, mm."""
        return np.sqrt(np.diag(self.point_cov))


@dataclass(frozen=True)
class PlaneFit(Fit):
    """Best-fit plane ``normal . (x - point) = 0``.

    Parameters
    ----------
    point : ndarray of shape (3,)
        The points' centroid projected onto the plane (weighted by the residual variances when
        point covariances are used), mm. There the offset is uncorrelated with the tilt.
    normal : ndarray of shape (3,)
        Unit normal, pointing towards the frame's origin.
    offset_std : float
        Standard deviation of the plane's position along the normal at ``point``, mm.
    normal_cov : ndarray of shape (3, 3)
        Covariance of ``normal``, rad^2 (rank 2).
    normal_std_deg : float
        RMS angular error of ``normal``, degrees.
    """

    point: np.ndarray
    normal: np.ndarray
    offset_std: float
    normal_cov: np.ndarray
    normal_std_deg: float

    def offset_std_at(self, x) -> float:
        """Standard deviation of the plane's position along its normal above the point ``x``, mm."""
        d = np.asarray(x, dtype=np.float64) - self.point
        return float(np.sqrt(self.offset_std**2 + d @ self.normal_cov @ d))


@dataclass(frozen=True)
class CircleFit(Fit):
    """Best-fit circle in 3D: centre, normal of its plane, radius.

    Parameters
    ----------
    centre : ndarray of shape (3,)
        mm.
    normal : ndarray of shape (3,)
        Unit normal of the circle's plane, pointing towards the frame's origin.
    radius : float
        mm.
    centre_cov : ndarray of shape (3, 3)
        mm^2.
    normal_cov : ndarray of shape (3, 3)
        rad^2 (rank 2).
    normal_std_deg : float
        RMS angular error of ``normal``, degrees.
    radius_std : float
        mm.
    in_plane_residuals : ndarray of shape (N,)
        Distance from the centre in the circle's plane minus the radius, mm.
    out_of_plane_residuals : ndarray of shape (N,)
        Signed distance from the circle's plane, mm.
    """

    centre: np.ndarray
    normal: np.ndarray
    radius: float
    centre_cov: np.ndarray
    normal_cov: np.ndarray
    normal_std_deg: float
    radius_std: float
    in_plane_residuals: np.ndarray
    out_of_plane_residuals: np.ndarray

    @property
    def centre_std(self) -> np.ndarray:
        return np.sqrt(np.diag(self.centre_cov))

    @property
    def diameter(self) -> float:
        return 2.0 * self.radius

    @property
    def diameter_std(self) -> float:
        return 2.0 * self.radius_std


@dataclass(frozen=True)
class SphereFit(Fit):
    """Best-fit sphere.

    Parameters
    ----------
    centre : ndarray of shape (3,)
        mm.
    radius : float
        mm.
    cov : ndarray of shape (4, 4)
        Covariance of ``(cx, cy, cz, radius)``, mm^2.
    """

    centre: np.ndarray
    radius: float
    cov: np.ndarray

    @property
    def centre_cov(self) -> np.ndarray:
        return self.cov[:3, :3]

    @property
    def centre_std(self) -> np.ndarray:
        return np.sqrt(np.diag(self.cov)[:3])

    @property
    def radius_std(self) -> float:
        return float(np.sqrt(self.cov[3, 3]))

    @property
    def diameter(self) -> float:
        return 2.0 * self.radius

    @property
    def diameter_std(self) -> float:
        return 2.0 * self.radius_std


# ---------------------------------------------------------------------------------------------
# distance


def distance(
    point_a,
    point_b,
    cov_a=None,
    cov_b=None,
    names: tuple = ("1", "2"),
) -> Distance:
    """Distance between two points, with its std by first-order propagation.

    Parameters
    ----------
    point_a, point_b : ndarray of shape (3,)
        mm.
    cov_a, cov_b : ndarray of shape (3, 3), optional
        Covariances, mm^2 (the points are taken as independent). None or NaN: unknown.
    names : tuple of str

    Returns
    -------
    Distance
        ``std^2 = u^T (C_a + C_b) u`` with ``u`` the unit vector from a to b.

    Raises
    ------
    DegenerateError
        If the points coincide (the direction, hence the linearised std, is undefined).
    """
    a = check_array(point_a, "point_a", (3,))
    b = check_array(point_b, "point_b", (3,))
    vec = b - a
    d = float(np.linalg.norm(vec))
    if d <= _REL_TOL * max(1.0, float(np.max(np.abs(np.concatenate([a, b]))))):
        raise DegenerateError(f"points {names[0]} and {names[1]} coincide: no distance to measure")
    u = vec / d
    warnings = []
    covs = [_cov_or_none(c, n) for c, n in zip((cov_a, cov_b), names)]
    ca, cb = covs
    if ca is None or cb is None:
        std = float("nan")
        missing = [n for c, n in zip(covs, names) if c is None]
        warnings.append(f"no covariance for point {', '.join(missing)}: the std is unknown")
    else:
        std = float(np.sqrt(max(u @ (ca + cb) @ u, 0.0)))
        if d < 3.0 * std:
            warnings.append(
                f"the distance ({d:.4g} mm) is under 3 std ({std:.4g} mm): it is biased upwards "
                "and its linearised std is only approximate"
            )
    return Distance(tuple(names), d, std, vec, tuple(warnings))


def _cov_or_none(cov, name) -> np.ndarray | None:
    if cov is None:
        return None
    c = np.asarray(cov, dtype=np.float64)
    if c.shape != (3, 3):
        raise InputError(f"covariance of point {name} must have shape (3, 3), got {c.shape}")
    return c if np.all(np.isfinite(c)) else None


# ---------------------------------------------------------------------------------------------
# shared machinery


def _basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors completing the unit vector ``n`` to a right-handed orthonormal frame."""
    a = np.eye(3)[int(np.argmin(np.abs(n)))]
    e1 = _cross(n, a)
    e1 /= np.sqrt(e1 @ e1)
    return e1, _cross(n, e1)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # np.cross is general (broadcasting, 2D vectors) and ~10x slower for one pair of 3-vectors.
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def _tilt(n: np.ndarray, a: float, b: float) -> np.ndarray:
    """The unit vector ``n`` tilted by ``a`` and ``b`` (rad, first order) towards its basis."""
    e1, e2 = _basis(n)
    m = n + a * e1 + b * e2
    return m / np.linalg.norm(m)


def _tilt_transform(n0: np.ndarray, ab: np.ndarray) -> np.ndarray:
    """d(tilts about the tilted vector's basis) / d(chart tilts about n0's basis), 2 x 2.

    With m = n0 + E0 ab and n = m / |m|: dn = (I - n n^T) E0 dab / |m| = E (E^T E0) dab / |m|.
    """
    E0 = np.stack(_basis(n0), axis=1)
    m = n0 + E0 @ ab
    n = m / np.sqrt(m @ m)
    E = np.stack(_basis(n), axis=1)
    return (E.T @ E0) / np.sqrt(m @ m)


class _Line:
    """State (c, v); chart (a, b) moves c across the line, (alpha, beta) tilts v."""

    n_params, n_res, closed_form = 4, 2, True

    @staticmethod
    def retract(state, th):
        c, v = state
        e1, e2 = _basis(v)
        return (c + th[0] * e1 + th[1] * e2, _tilt(v, th[2], th[3]))

    @staticmethod
    def chart_transform(state0, th):
        T = np.zeros((4, 4))
        T[2:, 2:] = _tilt_transform(state0[1], th[2:])
        v = _tilt(state0[1], th[2], th[3])
        T[:2, :2] = np.stack(_basis(v)) @ np.stack(_basis(state0[1]), axis=1)
        return T

    @staticmethod
    def residuals(state, P):
        c, v = state
        E = np.stack(_basis(v))  # (2, 3)
        q = P - c
        r = q @ E.T
        return r, np.broadcast_to(E, (len(P), 2, 3))

    @staticmethod
    def jacobian(state, P):
        c, v = state
        s = (P - c) @ v
        J = np.zeros((len(P), 2, 4))
        J[:, 0, 0] = J[:, 1, 1] = -1.0
        J[:, 0, 2] = J[:, 1, 3] = -s
        return J


class _Plane:
    """State (c, n); chart (alpha, beta) tilts n, delta moves c along n."""

    n_params, n_res, closed_form = 3, 1, True

    @staticmethod
    def retract(state, th):
        c, n = state
        return (c + th[2] * n, _tilt(n, th[0], th[1]))

    @staticmethod
    def chart_transform(state0, th):
        T = np.zeros((3, 3))
        T[:2, :2] = _tilt_transform(state0[1], th[:2])
        T[2, 2] = _tilt(state0[1], th[0], th[1]) @ state0[1]
        return T

    @staticmethod
    def residuals(state, P):
        c, n = state
        return ((P - c) @ n)[:, None], np.broadcast_to(n, (len(P), 1, 3))

    @staticmethod
    def jacobian(state, P):
        c, n = state
        e1, e2 = _basis(n)
        q = P - c
        J = np.empty((len(P), 1, 3))
        J[:, 0, 0], J[:, 0, 1], J[:, 0, 2] = q @ e1, q @ e2, -1.0
        return J


class _Circle:
    """State (c, n, r); chart (dc, alpha, beta, dr)."""

    n_params, n_res, closed_form = 6, 2, False

    @staticmethod
    def retract(state, th):
        c, n, r = state
        return (c + th[:3], _tilt(n, th[3], th[4]), r + th[5])

    @staticmethod
    def chart_transform(state0, th):
        T = np.eye(6)
        T[3:5, 3:5] = _tilt_transform(state0[1], th[3:5])
        return T

    @staticmethod
    def _parts(state, P):
        c, n, r = state
        q = P - c
        h = q @ n
        w = q - h[:, None] * n
        rho = np.linalg.norm(w, axis=1)
        e1, _ = _basis(n)
        safe = rho > 0
        u = np.where(safe[:, None], w / np.where(safe, rho, 1.0)[:, None], e1)
        return q, h, rho, u

    @classmethod
    def residuals(cls, state, P):
        c, n, r = state
        _, h, rho, u = cls._parts(state, P)
        G = np.empty((len(P), 2, 3))
        G[:, 0] = n
        G[:, 1] = u
        return np.column_stack([h, rho - r]), G

    @classmethod
    def jacobian(cls, state, P):
        c, n, r = state
        q, h, rho, u = cls._parts(state, P)
        e1, e2 = _basis(n)
        J = np.zeros((len(P), 2, 6))
        J[:, 0, :3] = -n
        J[:, 0, 3], J[:, 0, 4] = q @ e1, q @ e2
        J[:, 1, :3] = -u
        J[:, 1, 3], J[:, 1, 4] = -h * (u @ e1), -h * (u @ e2)
        J[:, 1, 5] = -1.0
        return J


class _Sphere:
    """State (c, r); chart (dc, dr)."""

    n_params, n_res, closed_form = 4, 1, False

    @staticmethod
    def retract(state, th):
        c, r = state
        return (c + th[:3], r + th[3])

    @staticmethod
    def chart_transform(state0, th):
        return np.eye(4)  # the chart is additive

    @staticmethod
    def _u(state, P):
        q = P - state[0]
        rho = np.linalg.norm(q, axis=1)
        safe = rho > 0
        u = np.where(safe[:, None], q / np.where(safe, rho, 1.0)[:, None], np.array([0, 0, 1.0]))
        return rho, u

    @classmethod
    def residuals(cls, state, P):
        rho, u = cls._u(state, P)
        return (rho - state[1])[:, None], u[:, None, :]

    @classmethod
    def jacobian(cls, state, P):
        _, u = cls._u(state, P)
        J = np.empty((len(P), 1, 4))
        J[:, 0, :3] = -u
        J[:, 0, 3] = -1.0
        return J


@dataclass(frozen=True)
class _Solution:
    state: tuple
    r: np.ndarray  # (N, m)
    cov: np.ndarray  # (p, p) chart covariance at state
    dof: int
    chi2_reduced: float
    uncertainty: str
    warnings: tuple
    weights: np.ndarray | None  # (N, m, m) inverse residual covariances, when used


def _prepare(points, covariances, names, kind: str):
    P = check_array(points, "points", (None, 3))
    n = len(P)
    need = MIN_POINTS[kind]
    if n < need:
        raise DegenerateError(f"a {kind} needs at least {need} points, got {n}")
    if names is None:
        names = tuple(str(k + 1) for k in range(n))
    names = tuple(str(x) for x in names)
    if len(names) != n:
        raise InputError(f"names has {len(names)} entries for {n} points")
    warnings = []
    C = None
    if covariances is not None:
        C = np.asarray(covariances, dtype=np.float64)
        if C.shape != (n, 3, 3):
            raise InputError(f"covariances must have shape ({n}, 3, 3), got {C.shape}")
        known = np.all(np.isfinite(C), axis=(1, 2))
        if not np.all(known):
            if np.any(known):
                missing = [names[k] for k in np.flatnonzero(~known)]
                warnings.append(
                    f"no covariance for point{'s' if len(missing) > 1 else ''} "
                    f"{', '.join(missing[:5])}{', ...' if len(missing) > 5 else ''}: "
                    "fitting without point covariances"
                )
            C = None
    # RMS extent of the centred points along their principal axes (descending), mm.
    centred = P - P.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    extent = np.zeros(3)
    extent[: len(sv)] = sv / np.sqrt(n)
    tol = _REL_TOL * max(1.0, float(np.max(np.abs(P))))
    if extent[0] <= tol:
        raise DegenerateError(f"all {n} points coincide: no {kind} through them")
    if kind in ("plane", "circle") and extent[1] <= tol:
        raise DegenerateError(f"the {n} points are collinear: no unique {kind} through them")
    if kind == "sphere" and extent[2] <= tol:
        raise DegenerateError(f"the {n} points are coplanar: no unique sphere through them")
    return P, C, names, warnings, extent


_WEAK = {"plane": (1, "collinear"), "circle": (1, "collinear"), "sphere": (2, "coplanar")}
_WEAK_RATIO = 3.0  # spread across the degenerate configuration, in units of the noise


def _weak_geometry(kind: str, extent: np.ndarray, fit_rms: float, n_res: int, C) -> list:
    """A warning when the points are degenerate to within their noise.

    The noise is the larger of the per-component RMS residual and the points' RMS std (when
    given); the spread is the RMS extent along the principal axis that must not vanish (the second
    one for a plane or circle, the third for a sphere).
    """
    if kind not in _WEAK:
        return []
    axis, shape = _WEAK[kind]
    noise = fit_rms / np.sqrt(n_res)
    if C is not None:
        noise = max(noise, float(np.sqrt(np.mean(np.trace(C, axis1=1, axis2=2)) / 3)))
    if extent[axis] < _WEAK_RATIO * noise:
        return [
            f"the points are nearly {shape} ({extent[axis]:.3g} mm RMS spread against "
            f"{noise:.3g} mm of noise): the {kind} is poorly determined"
        ]
    return []


def _whitening(G: np.ndarray, C: np.ndarray) -> np.ndarray | None:
    """Inverse residual covariances (N, m, m) from G (N, m, 3) and C (N, 3, 3); None if singular."""
    S = G @ C @ np.swapaxes(G, 1, 2)
    ev = np.linalg.eigvalsh(S)
    if np.any(ev[:, 0] <= 1e-12 * max(float(np.max(ev)), np.finfo(float).tiny)):
        return None
    return np.linalg.inv(S)


def _whiten(r: np.ndarray, W: np.ndarray | None) -> np.ndarray:
    """Whitened residuals (N, m): L^T r with W = L L^T (so |out|^2 = r^T W r)."""
    if W is None:
        return r
    L = np.linalg.cholesky(W)
    return np.einsum("nji,nj->ni", L, r)


def _solve(model, state0, P, C, warnings: list, refine: bool = True) -> _Solution:
    """Refine ``state0`` by least squares (unless not ``refine``); the covariance at the result."""
    use_cov = C is not None
    if use_cov and _whitening(model.residuals(state0, P)[1], C) is None:
        warnings.append("a point's covariance is zero across the feature: fitting without them")
        use_cov = False

    def fun(th):
        state = model.retract(state0, th)
        r, G = model.residuals(state, P)
        W = _whitening(G, C) if use_cov else None
        return _whiten(r, W).ravel()

    def jac(th):
        # Exact without weights; with weights, the weights' own derivative (a term of the order
        # of the residuals) is left out, as in the effective-variance method.
        state = model.retract(state0, th)
        J = model.jacobian(state, P) @ model.chart_transform(state0, th)
        if use_cov:
            W = _whitening(model.residuals(state, P)[1], C)
            if W is not None:
                J = np.einsum("nji,njk->nik", np.linalg.cholesky(W), J)
        return J.reshape(-1, p)

    p = model.n_params
    state = state0
    # Without weights the SVD start of a line or plane is already the least-squares solution.
    if refine and (use_cov or not model.closed_form):
        # Levenberg-Marquardt needs at least as many residuals as unknowns (always true here).
        sol = least_squares(
            fun,
            np.zeros(p),
            jac=jac,
            method="lm",
            x_scale="jac",
            xtol=1e-14,
            ftol=1e-14,
        )
        state = model.retract(state0, sol.x)
    r, G = model.residuals(state, P)
    J = model.jacobian(state, P)
    W = _whitening(G, C) if use_cov else None
    if use_cov and W is None:  # became singular at the solution
        use_cov = False
        warnings.append("a point's covariance is zero across the feature: fitting without them")
    n, m = r.shape
    dof = n * m - p
    if W is not None:  # use_cov
        L = np.linalg.cholesky(W)
        Jw = np.einsum("nji,njk->nik", L, J).reshape(n * m, p)
        rw = _whiten(r, W)
    else:
        Jw, rw = J.reshape(n * m, p), r
    _, s, Vt = np.linalg.svd(Jw, full_matrices=False)
    if s[-1] <= _RANK_TOL * s[0]:
        warnings.append("the points do not determine every parameter: uncertainty is infinite")
        cov = np.full((p, p), np.inf)
    else:
        cov = (Vt.T / s**2) @ Vt
    chi2 = float(np.sum(rw**2))
    if use_cov:
        chi2_red = chi2 / dof if dof > 0 else float("nan")
        k = max(1.0, chi2_red) if dof > 0 else 1.0
        cov = cov * k
        uncertainty = "covariances x chi2" if k > 1.0 else "covariances"
        if dof == 0:
            warnings.append("no redundant points: the uncertainty comes from the covariances alone")
    else:
        chi2_red = float("nan")
        uncertainty = "residuals"
        if dof > 0:
            cov = cov * (chi2 / dof)
            if dof < _FEW_DOF:
                warnings.append(
                    f"the uncertainty rests on only {dof} degree{'s' if dof > 1 else ''} of "
                    "freedom: a rough estimate"
                )
        else:
            cov = np.full((p, p), np.inf)
            warnings.append(
                "no redundant points (as many unknowns as data): the uncertainty is unknown"
            )
    return _Solution(state, r, cov, dof, chi2_red, uncertainty, tuple(warnings), W)


def _adequacy(kind: str, sol: _Solution, rms: float, extent: np.ndarray) -> list:
    """A warning when the residuals are more than the points can explain (module docstring)."""
    a = "an" if kind[0] in "aeiou" else "a"
    if sol.uncertainty != "residuals":
        if sol.dof <= 0 or not np.isfinite(sol.chi2_reduced):
            return []
        p = float(chi2_sf(sol.chi2_reduced * sol.dof, sol.dof))
        if p >= ADEQUACY_LEVEL:
            return []
        p_text = f"p = {p:.1g}" if p >= 1e-15 else "p < 1e-15"
        return [
            f"the residuals are far larger than the points' uncertainty allows (chi2/dof = "
            f"{sol.chi2_reduced:.3g} over {sol.dof} degrees of freedom, {p_text}): the points "
            f"do not lie on {a} {kind} to within their std (form error, a wrong point or an "
            f"understated std); the std are inflated by {np.sqrt(sol.chi2_reduced):.3g}"
        ]
    size = float(extent[0])
    if sol.dof > 0 and size > 0 and rms > FORM_RATIO * size:
        return [
            f"the residuals (RMS {rms:.3g} mm) are {100 * rms / size:.0f} % of the points' RMS "
            f"extent ({size:.3g} mm): they do not look like {a} {kind} (without point "
            "uncertainties they cannot be tested against the noise)"
        ]
    return []


def _common(sol: _Solution, names, residuals, kind: str, extent: np.ndarray, C) -> dict:
    rms = float(np.sqrt(np.mean(residuals**2)))
    weak = _weak_geometry(kind, extent, rms, sol.r.shape[1], C) + _adequacy(kind, sol, rms, extent)
    return dict(
        names=names,
        residuals=residuals,
        rms=rms,
        dof=sol.dof,
        chi2_reduced=sol.chi2_reduced,
        uncertainty=sol.uncertainty,
        warnings=tuple(weak) + sol.warnings,
    )


def _tangent_cov(n: np.ndarray, cov2: np.ndarray) -> np.ndarray:
    """3 x 3 covariance of a unit vector from the 2 x 2 covariance of its tilts."""
    E = np.stack(_basis(n), axis=1)  # (3, 2)
    if not np.all(np.isfinite(cov2)):
        return np.full((3, 3), np.inf)
    return E @ cov2 @ E.T


def _angle_std_deg(cov2: np.ndarray) -> float:
    return float(np.degrees(np.sqrt(np.trace(cov2))))


def _towards_origin(n: np.ndarray, c: np.ndarray) -> float:
    return -1.0 if n @ c > 0 else 1.0


def _weighted_centroid(P: np.ndarray, W: np.ndarray | None) -> np.ndarray:
    """Centroid with scalar weights trace(W) per point (plain mean without weights)."""
    if W is None:
        return P.mean(axis=0)
    w = np.trace(W, axis1=1, axis2=2)
    return (w[:, None] * P).sum(axis=0) / w.sum()


# ---------------------------------------------------------------------------------------------
# fits


def fit_line(points, covariances=None, names=None) -> LineFit:
    """Best-fit 3D line (orthogonal distances).

    Parameters
    ----------
    points : ndarray of shape (N, 3)
        mm, N >= 2.
    covariances : ndarray of shape (N, 3, 3), optional
        Point covariances, mm^2 (NaN for unknown: then none is used).
    names : sequence of str, optional
        Point names for messages (default "1".."N").

    Raises
    ------
    DegenerateError
        Fewer than 2 points, or all points coincide.
    """
    P, C, names, warnings, extent = _prepare(points, covariances, names, "line")
    c0 = P.mean(axis=0)
    v0 = np.linalg.svd(P - c0, full_matrices=False)[2][0]
    sol = _solve(_Line, (c0, v0), P, C, warnings)
    c, v = sol.state
    # Move to the point nearest the (weighted) centroid, orient, and re-take the covariance there.
    g = _weighted_centroid(P, sol.weights)
    c = c + ((g - c) @ v) * v
    if (P[-1] - P[0]) @ v < 0:
        v = -v
    sol = _with_warnings(_solve(_Line, (c, v), P, C, [], refine=False), warnings)
    c, v = sol.state
    res = np.linalg.norm(sol.r, axis=1)
    return LineFit(
        **_common(sol, names, res, "line", extent, C),
        point=c,
        direction=v,
        point_cov=_tangent_cov(v, sol.cov[:2, :2]),
        direction_cov=_tangent_cov(v, sol.cov[2:, 2:]),
        direction_std_deg=_angle_std_deg(sol.cov[2:, 2:]),
    )


def fit_plane(points, covariances=None, names=None) -> PlaneFit:
    """Best-fit plane (orthogonal distances).

    Parameters
    ----------
    points : ndarray of shape (N, 3)
        mm, N >= 3, not all on one line.
    covariances : ndarray of shape (N, 3, 3), optional
        Point covariances, mm^2 (NaN for unknown: then none is used).
    names : sequence of str, optional

    Raises
    ------
    DegenerateError
        Fewer than 3 points, coincident or collinear points.
    """
    P, C, names, warnings, extent = _prepare(points, covariances, names, "plane")
    c0 = P.mean(axis=0)
    n0 = np.linalg.svd(P - c0, full_matrices=False)[2][2]
    sol = _solve(_Plane, (c0, n0), P, C, warnings)
    c, n = sol.state
    g = _weighted_centroid(P, sol.weights)
    c = g - ((g - c) @ n) * n
    n = n * _towards_origin(n, c)
    sol2 = _solve(_Plane, (c, n), P, C, [], refine=False)
    c, n = sol2.state
    res = sol2.r[:, 0]
    sol2 = _with_warnings(sol2, warnings)
    cov2 = sol2.cov[:2, :2]
    return PlaneFit(
        **_common(sol2, names, res, "plane", extent, C),
        point=c,
        normal=n,
        offset_std=float(np.sqrt(sol2.cov[2, 2])),
        normal_cov=_tangent_cov(n, cov2),
        normal_std_deg=_angle_std_deg(cov2),
    )


def fit_circle(points, covariances=None, names=None) -> CircleFit:
    """Best-fit circle in 3D (its plane and the circle in it, by geometric distances).

    Parameters
    ----------
    points : ndarray of shape (N, 3)
        mm, N >= 3, not all on one line.
    covariances : ndarray of shape (N, 3, 3), optional
        Point covariances, mm^2 (NaN for unknown: then none is used).
    names : sequence of str, optional

    Raises
    ------
    DegenerateError
        Fewer than 3 points, coincident or collinear points.
    """
    P, C, names, warnings, extent = _prepare(points, covariances, names, "circle")
    g = P.mean(axis=0)
    _, _, Vt = np.linalg.svd(P - g, full_matrices=False)
    # Algebraic (Kasa) circle in the best-fit plane, in coordinates scaled to about 1.
    xy = (P - g) @ Vt[:2].T
    scale = float(np.sqrt(np.mean(np.sum(xy**2, axis=1))))
    xy_s = xy / scale
    A = np.column_stack([xy_s, np.ones(len(P))])
    sol_lin = np.linalg.lstsq(A, -np.sum(xy_s**2, axis=1), rcond=None)[0]
    centre2 = -0.5 * sol_lin[:2]
    r2 = centre2 @ centre2 - sol_lin[2]
    if not r2 > 0:
        raise DegenerateError(f"the {len(P)} points do not lie near a circle")
    c0 = g + scale * (centre2 @ Vt[:2])
    n0 = Vt[2] * _towards_origin(Vt[2], c0)
    sol = _solve(_Circle, (c0, n0, scale * float(np.sqrt(r2))), P, C, warnings)
    c, n, r = sol.state
    if r < 0:  # the same circle, described with a positive radius
        r = -r
    n = n * _towards_origin(n, c)
    sol = _with_warnings(_solve(_Circle, (c, n, r), P, C, [], refine=False), warnings)
    c, n, r = sol.state
    cov = sol.cov
    return CircleFit(
        **_common(sol, names, np.linalg.norm(sol.r, axis=1), "circle", extent, C),
        centre=c,
        normal=n,
        radius=float(r),
        centre_cov=cov[:3, :3],
        normal_cov=_tangent_cov(n, cov[3:5, 3:5]),
        normal_std_deg=_angle_std_deg(cov[3:5, 3:5]),
        radius_std=float(np.sqrt(cov[5, 5])),
        in_plane_residuals=sol.r[:, 1],
        out_of_plane_residuals=sol.r[:, 0],
    )


def fit_sphere(points, covariances=None, names=None) -> SphereFit:
    """Best-fit sphere (radial distances).

    Parameters
    ----------
    points : ndarray of shape (N, 3)
        mm, N >= 4, not all on one plane.
    covariances : ndarray of shape (N, 3, 3), optional
        Point covariances, mm^2 (NaN for unknown: then none is used).
    names : sequence of str, optional

    Raises
    ------
    DegenerateError
        Fewer than 4 points, coincident or coplanar points.
    """
    P, C, names, warnings, extent = _prepare(points, covariances, names, "sphere")
    g = P.mean(axis=0)
    scale = float(np.sqrt(np.mean(np.sum((P - g) ** 2, axis=1))))
    Q = (P - g) / scale
    # Algebraic sphere: |q|^2 = 2 c.q + k, linear in (c, k).
    A = np.column_stack([2.0 * Q, np.ones(len(P))])
    x = np.linalg.lstsq(A, np.sum(Q**2, axis=1), rcond=None)[0]
    r2 = x[:3] @ x[:3] + x[3]
    if not r2 > 0:
        raise DegenerateError(f"the {len(P)} points do not lie near a sphere")
    state0 = (g + scale * x[:3], scale * float(np.sqrt(r2)))
    sol = _solve(_Sphere, state0, P, C, warnings)
    c, r = sol.state
    if r < 0:
        sol = _with_warnings(_solve(_Sphere, (c, -r), P, C, [], refine=False), warnings)
        c, r = sol.state
    return SphereFit(
        **_common(sol, names, sol.r[:, 0], "sphere", extent, C),
        centre=c,
        radius=float(r),
        cov=sol.cov,
    )


def _with_warnings(sol: _Solution, earlier: list) -> _Solution:
    merged = tuple(dict.fromkeys(list(earlier) + list(sol.warnings)))
    return _Solution(sol.state, sol.r, sol.cov, sol.dof, sol.chi2_reduced, sol.uncertainty,
                     merged, sol.weights)  # fmt: skip


FITS = {"line": fit_line, "plane": fit_plane, "circle": fit_circle, "sphere": fit_sphere}


# ---------------------------------------------------------------------------------------------
# JSON form


def to_json(result) -> dict:
    """The JSON document of a feature (``format: lightpen-feature``); inf/NaN become null."""
    if isinstance(result, Distance):
        doc = {
            "feature": "distance",
            "points": list(result.names),
            "distance": result.distance,
            "std": result.std,
            "vector": result.vector,
        }
    else:
        doc = {"feature": _KINDS[type(result)], "points": list(result.names)}
        if isinstance(result, LineFit):
            doc |= {
                "point": result.point,
                "direction": result.direction,
                "point_std": result.point_std,
                "point_cov": result.point_cov,
                "direction_std_deg": result.direction_std_deg,
                "direction_cov": result.direction_cov,
            }
        elif isinstance(result, PlaneFit):
            doc |= {
                "point": result.point,
                "normal": result.normal,
                "offset_std": result.offset_std,
                "normal_std_deg": result.normal_std_deg,
                "normal_cov": result.normal_cov,
            }
        elif isinstance(result, CircleFit):
            doc |= {
                "centre": result.centre,
                "normal": result.normal,
                "radius": result.radius,
                "diameter": result.diameter,
                "centre_std": result.centre_std,
                "centre_cov": result.centre_cov,
                "normal_std_deg": result.normal_std_deg,
                "normal_cov": result.normal_cov,
                "radius_std": result.radius_std,
                "diameter_std": result.diameter_std,
            }
        else:
            doc |= {
                "centre": result.centre,
                "radius": result.radius,
                "diameter": result.diameter,
                "centre_std": result.centre_std,
                "radius_std": result.radius_std,
                "diameter_std": result.diameter_std,
                "cov": result.cov,
            }
        result_rows = [
            {"name": n, "residual": float(r)} for n, r in zip(result.names, result.residuals)
        ]
        doc |= {
            "rms": result.rms,
            "dof": result.dof,
            "chi2_reduced": result.chi2_reduced,
            "uncertainty": result.uncertainty,
            "residuals": result_rows,
        }
        if isinstance(result, CircleFit):
            rows = result_rows
            for entry, a, b in zip(rows, result.in_plane_residuals, result.out_of_plane_residuals):
                entry |= {"in_plane": float(a), "out_of_plane": float(b)}
    doc["warnings"] = list(result.warnings)
    return to_jsonable({"format": "lightpen-feature", "version": 1, **doc})


_KINDS: dict = {LineFit: "line", PlaneFit: "plane", CircleFit: "circle", SphereFit: "sphere"}


def _kind(result) -> str:
    return "distance" if isinstance(result, Distance) else _KINDS[type(result)]


def _feature_of(cls, doc, source: str | None, want: str):
    """The feature ``doc`` holds if it is a ``cls``; else InputError naming what it is."""
    result = feature_from_json(doc, source)
    if not isinstance(result, cls):
        raise InputError(f"a {_kind(result)}, not a {want}", source)
    return result


def feature_from_json(doc, source: str | None = None) -> Distance | Fit:
    """The feature a :func:`to_json` document holds (``lightpen features --out``): a
    :class:`Distance` or a :class:`LineFit`, :class:`PlaneFit`, :class:`CircleFit` or
    :class:`SphereFit`; ``null`` numbers (a std without covariances) come back as NaN.

    Parameters
    ----------
    doc : dict
        A ``lightpen-feature`` document.
    source : str, optional
        The file it came from, for error messages.

    Raises
    ------
    InputError
        If ``doc`` is not a feature document.
    """
    with json_document(doc, "lightpen-feature", "lightpen feature", source):
        kind = doc["feature"]

        def vec(key, shape=(3,)):
            return array_from_json(doc[key], key, shape, source, null=np.nan)

        def num(key) -> float:
            value = doc[key]
            return np.nan if value is None else float(value)

        names = tuple(str(n) for n in doc["points"])
        warnings = tuple(str(w) for w in doc["warnings"])
        if kind == "distance":
            return Distance(names, num("distance"), num("std"), vec("vector"), warnings)
        cls = {v: k for k, v in _KINDS.items()}.get(kind)
        if cls is None:
            raise InputError(f"unknown feature {kind!r}", source)
        rows = doc["residuals"]
        if not isinstance(rows, list):
            raise TypeError
        n = len(rows)

        def per_point(key):
            return array_from_json([r[key] for r in rows], key, (n,), source, null=np.nan)

        common = dict(
            names=names, residuals=per_point("residual"), rms=num("rms"), dof=int(doc["dof"]),
            chi2_reduced=num("chi2_reduced"), uncertainty=str(doc["uncertainty"]),
            warnings=warnings,
        )  # fmt: skip
        if cls is LineFit:
            return LineFit(**common, point=vec("point"), direction=vec("direction"),
                           point_cov=vec("point_cov", (3, 3)),
                           direction_cov=vec("direction_cov", (3, 3)),
                           direction_std_deg=num("direction_std_deg"))  # fmt: skip
        if cls is PlaneFit:
            return PlaneFit(**common, point=vec("point"), normal=vec("normal"),
                            offset_std=num("offset_std"), normal_cov=vec("normal_cov", (3, 3)),
                            normal_std_deg=num("normal_std_deg"))  # fmt: skip
        if cls is CircleFit:
            return CircleFit(**common, centre=vec("centre"), normal=vec("normal"),
                             radius=num("radius"), centre_cov=vec("centre_cov", (3, 3)),
                             normal_cov=vec("normal_cov", (3, 3)),
                             normal_std_deg=num("normal_std_deg"), radius_std=num("radius_std"),
                             in_plane_residuals=per_point("in_plane"),
                             out_of_plane_residuals=per_point("out_of_plane"))  # fmt: skip
        return SphereFit(**common, centre=vec("centre"), radius=num("radius"),
                         cov=vec("cov", (4, 4)))  # fmt: skip


def load_feature(path) -> Distance | Fit:
    """Read the JSON of ``lightpen features --out`` (:func:`feature_from_json`)."""
    path = os.fspath(path)
    return feature_from_json(read_json(path), path)
