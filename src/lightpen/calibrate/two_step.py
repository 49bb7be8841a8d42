"""The paper's two-step tip calibration (Zheng, Zhao, Feng 2018, Section 2.3), faithfully.

Step 1 (group 1, in-plane rotations, beta ~ 0): Levenberg-Marquardt over X = (dx, dy, x0, y0, z0)
minimising sum_k |T_k(dx, dy) - (x0, y0, z0)|^2 (eqs 5-6), where T_k(dx, dy) is the paper's
homography position (eqs 2-4) of the target origin computed with the LED coordinates corrected to
(x_i + dx, y_i + dy, 0). Repeatability is the standard deviation of the corrected T'_k.

Step 2 (group 2, tilts about the target's y axis, gamma ~ 0): with the corrected LEDs, the tip's
position T''_k moves along the image's bar direction by dz * sin(beta_k) (eq 7), so dz follows from
two frames (eq 8) or, with less noise, as the least-squares slope of T''_y on sin(beta) over all
frames; the resolution is 2 sigma_y / sin(max delta beta) and sigma_z follows eq (9).

Signs (fixed once, proved by tests against a simulated known tip): the corrections (dx, dy) shift
the LEDs, so the tip is at (-dx, -dy) relative to the nominal tip in the LED plane; dz is the tip's
height above the LED plane along the target's z axis. The paper's final tip (-dx, -dy, dz) is
exactly this. "T''_y" is taken along the image direction u opposite to the bar (camera +y in the
paper's geometry, where the bar points up the image), and sin(beta_k) is the optical-axis
component of the target's x axis as measured by the frame's pose; both reduce to the paper's
quantities in its geometry and keep eq (7) true when the bar is not vertical in the image.
"""

from __future__ import annotations

import dataclasses
from collections import OrderedDict
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
from scipy.linalg import block_diag
from scipy.optimize import least_squares

from ..camera import Camera
from ..errors import DegenerateError, InputError
from ..model.prepare import PreparedFrame, prepare_frames
from ..observations import Frame
from ..pose import Pose, homography_pose, pnp_pose
from ..stats import chi2_ppf
from ..target import Target
from .adequacy import MAX_NOISE_PX, check_max_noise
from .declared_inputs import (
    declared_budget,
    declares_inputs,
    least_squares_response,
    with_declared_inputs,
)
from .details import TwoStepDetails
from .ml.adequacy import check_session
from .monte_carlo import model_points, monte_carlo_budget
from .result import CalibrationResult

__all__ = [
    "TwoStepOptions",
    "calibrate_two_step",
    "planar_poses",
    "homography_poses",
    "homography_residuals",
    "in_plane_angles_deg",
    "noise_bias",
    "invariance_solve",
]


@dataclass(frozen=True)
class TwoStepOptions:
    """Options of the two-step method.

    Parameters
    ----------
    pose_method : {"homography", "pnp"}
        Per-frame pose: the paper's homography (eqs 2-4) or OpenCV IPPE + LM.
    sigma_beta_deg : float
        Standard deviation of a tilt angle in eq (9); the paper assumes 2 deg.
    min_frames : int
        Fewest usable frames accepted in each group.
    min_rotation_span_deg : float
        Fewest degrees of in-plane rotation group 1 must span to determine (dx, dy).
    min_tilt_span_deg : float
        Fewest degrees of tilt group 2 must span to determine dz (the paper uses 30; with
        the paper's 0.035 mm repeatability 10 deg resolves 0.4 mm).
    max_noise_px : float
        The largest image noise LED centring can give, px: a session the frames' own poses fit
        worse is refused (:mod:`lightpen.calibrate.adequacy`).
    mc_draws : int
        Draws per budget item of a Monte-Carlo propagation of the std instead of the linear
        law (:mod:`.monte_carlo`; the homography's poses only), for studies: 0 (the default)
        keeps the linear law, which is the more honest of the two on the benchmarks' setups
        (``docs/benchmarks/method-honesty.md``).
    mc_rng : int or None
        Seed of those draws (fixed by default: the std is a function of the files).
    """

    pose_method: str = "homography"
    sigma_beta_deg: float = 2.0
    min_frames: int = 3
    min_rotation_span_deg: float = 5.0
    min_tilt_span_deg: float = 10.0
    max_noise_px: float = MAX_NOISE_PX
    mc_draws: int = 0
    mc_rng: int | None = 0

    def __post_init__(self):
        check_max_noise(self.max_noise_px)
        b = self.mc_draws
        if not isinstance(b, int) or isinstance(b, bool) or b < 0 or b == 1:
            raise InputError(f"mc_draws must be 0 or an integer >= 2, got {b!r}")
        if self.pose_method not in ("homography", "pnp"):
            raise InputError(f"pose_method must be 'homography' or 'pnp', got {self.pose_method!r}")


def check_planar(target: Target, method: str) -> float:
    """Return the LED plane's z; raise if the LEDs are not in one plane z = const."""
    z = target.leds[:, 2]
    if np.ptp(z) > 1e-9:
        raise InputError(
            f"the {method} method needs a planar target (all LED z equal); "
            "this target is not planar: use --method ml or pivot",
            "target",
        )
    return float(z[0])


def planar_poses(
    frames: list[PreparedFrame], leds_xy: np.ndarray, shift_xy, method: str
) -> list[Pose]:
    """Pose of the plane frame whose origin is the LED-plane point at ``-shift_xy``.

    Parameters
    ----------
    frames : list of PreparedFrame
    leds_xy : ndarray of shape (N, 2)
        LED coordinates in the plane, relative to the nominal tip's foot, mm.
    shift_xy : array_like of shape (2,)
        The paper's correction (dx, dy), added to every LED coordinate.
    method : {"homography", "pnp"}
    """
    shift = np.asarray(shift_xy, dtype=np.float64)
    if method == "homography":
        xy = leds_xy + shift
        return homography_poses([xy[f.index] for f in frames], [f.xn for f in frames])
    # PnP's pose of the shifted LEDs is its pose of the file's, moved: t - R (dx, dy, 0) exactly.
    # Refitting PnP on the shifted points instead answers a small shift with its own stopping
    # tolerance, and step 1's least squares, which differentiates it, stopped at (0, 0).
    s3 = np.array([shift[0], shift[1], 0.0])
    out = []
    for f in frames:
        pose = _pnp_of_file(leds_xy[f.index], f.xn, f.name)
        out.append(Pose(pose.R, pose.t - pose.R @ s3, pose.rms))
    return out


_PNP_CACHE: OrderedDict = OrderedDict()


def _pnp_of_file(xy: np.ndarray, xn: np.ndarray, name: str) -> Pose:
    """PnP's pose of LEDs ``xy`` (M, 2) seen at ``xn`` (M, 2), kept for the solver's next calls
    (step 1's least squares asks for the same frames at every shift)."""
    key = (np.ascontiguousarray(xy).tobytes(), np.ascontiguousarray(xn).tobytes())
    pose = _PNP_CACHE.get(key)
    if pose is None:
        pose = pnp_pose(np.column_stack([xy, np.zeros(len(xy))]), xn)
        if pose is None:
            raise DegenerateError(f"frame {name!r}: PnP failed", "observations")
        _PNP_CACHE[key] = pose
        if len(_PNP_CACHE) > 4096:
            _PNP_CACHE.popitem(last=False)
    return pose


def _homography_batch(xy: np.ndarray, xn: np.ndarray) -> tuple:
    """The paper's homography (eqs 2-4) of frames with the same number of points, at once.

    Parameters
    ----------
    xy : ndarray of shape (K, M, 2)
    xn : ndarray of shape (K, M, 2)

    Returns
    -------
    H : ndarray of shape (K, 3, 3)
        a33 = 1.
    d : ndarray of shape (K, M, 2)
        The homography's residuals, normalized image units.
    """
    X, Y = xy[..., 0], xy[..., 1]
    U, V = xn[..., 0], xn[..., 1]
    K, M = X.shape
    one, zero = np.ones_like(X), np.zeros_like(X)
    rows = np.empty((K, M, 2, 8))
    rows[:, :, 0] = np.stack([X, Y, one, zero, zero, zero, -X * U, -Y * U], axis=-1)
    rows[:, :, 1] = np.stack([zero, zero, zero, X, Y, one, -X * V, -Y * V], axis=-1)
    A = rows.reshape(K, 2 * M, 8)
    b = xn.reshape(K, 2 * M)
    # column equilibration only conditions the solve (as homography_pose); QR least squares
    scale = np.linalg.norm(A, axis=1)
    scale[scale == 0] = 1.0
    Q, R = np.linalg.qr(A / scale[:, None, :])
    a = np.linalg.solve(R, np.einsum("kmi,km->ki", Q, b)[..., None])[..., 0] / scale
    H = np.concatenate([a, np.ones((K, 1))], axis=1).reshape(K, 3, 3)
    proj = np.concatenate([xy, one[..., None]], axis=-1) @ np.swapaxes(H, 1, 2)
    return H, proj[..., :2] / proj[..., 2:3] - xn


def homography_poses(xy: list, xn: list) -> list[Pose]:
    """:func:`lightpen.pose.homography_pose` of many frames, batched by their number of points
    (the same least squares, eq (4), and SVD orthonormalization; equal to rounding).

    Parameters
    ----------
    xy : list of ndarray of shape (M_k, 2)
        Each frame's LEDs in the target plane, mm.
    xn : list of ndarray of shape (M_k, 2)
        Their undistorted normalized image points.

    Returns
    -------
    list of Pose
    """
    out: list = [None] * len(xy)
    sizes = np.array([len(p) for p in xy])
    for m in np.unique(sizes):
        idx = np.flatnonzero(sizes == m)
        H, d = _homography_batch(np.array([xy[k] for k in idx]), np.array([xn[k] for k in idx]))
        h1, h2 = H[:, :, 0], H[:, :, 1]
        Tz = 1.0 / np.linalg.norm(h1, axis=1)
        t = H[:, :, 2] * Tz[:, None]
        t[:, 2] = Tz
        r1, r2 = h1 * Tz[:, None], h2 * Tz[:, None]
        r3 = np.stack([r1[:, 1] * r2[:, 2] - r1[:, 2] * r2[:, 1],
                       r1[:, 2] * r2[:, 0] - r1[:, 0] * r2[:, 2],
                       r1[:, 0] * r2[:, 1] - r1[:, 1] * r2[:, 0]], axis=1)  # fmt: skip
        Uo, _, Vt = np.linalg.svd(np.stack([r1, r2, r3], axis=2))
        D = np.ones((len(idx), 3))
        D[:, 2] = np.linalg.det(Uo @ Vt)
        R = (Uo * D[:, None, :]) @ Vt
        rms = np.sqrt(np.mean(np.sum(d * d, axis=2), axis=1))
        for j, k in enumerate(idx):
            out[k] = Pose(R[j], t[j], float(rms[j]))
    return out


def homography_residuals(camera: Camera, leds_xy: np.ndarray, prepared: list) -> np.ndarray:
    """Each frame's residuals to its planar homography (:func:`homography_poses`), px, stacked.

    The homography is fitted in normalized image units; its residuals are scaled by the
    camera's fx, fy to pixels, so that a moved focal length (which rescales the normalized
    points, and with them the residuals) does not read as a residual it causes.

    Parameters
    ----------
    camera : Camera
        The camera the frames' normalized points were read with.
    leds_xy : ndarray of shape (N, 2)
        The LEDs in the target plane, mm.
    prepared : list of PreparedFrame

    Returns
    -------
    ndarray of shape (sum 2 M_k,)
    """
    focal = np.diag(camera.camera_matrix)[:2]
    out = [(d * focal).ravel() for d in _homography_deviations(leds_xy, prepared)]
    return np.concatenate(out) if out else np.zeros(0)


def _homography_deviations(leds_xy: np.ndarray, prepared: list) -> list:
    """Per frame, its homography's images of the LEDs less the normalized image points,
    (M_k, 2) each; the frames batched by their number of points."""
    out: list = [None] * len(prepared)
    sizes = np.array([f.index.size for f in prepared])
    for m in np.unique(sizes):
        idx = np.flatnonzero(sizes == m)
        _, d = _homography_batch(
            np.array([leds_xy[prepared[k].index] for k in idx]),
            np.array([prepared[k].xn for k in idx]),
        )
        for j, k in enumerate(idx):
            out[k] = d[j]
    return out


def homography_fitted(leds_xy: np.ndarray, prepared: list) -> list:
    """The frames with their normalized image points replaced by their homographies' images
    of the LEDs (:func:`homography_poses`' fit, its residuals removed).

    Parameters
    ----------
    leds_xy : ndarray of shape (N, 2)
        The LEDs in the target plane, mm.
    prepared : list of PreparedFrame

    Returns
    -------
    list of PreparedFrame
    """
    deviations = _homography_deviations(leds_xy, prepared)
    return [dataclasses.replace(f, xn=f.xn + d) for f, d in zip(prepared, deviations)]


def in_plane_angles_deg(poses: list[Pose]) -> np.ndarray:
    """In-image angle of the target's x axis per pose, degrees, unwrapped around the first."""
    a = np.array([np.arctan2(p.R[1, 0], p.R[0, 0]) for p in poses])
    return np.rad2deg(np.unwrap(a))


def _sandwich(J: np.ndarray, meat_of) -> np.ndarray:
    """(J^T J)^+ M (J^T J)^+ with M = ``meat_of(Js)`` on the column-scaled Jacobian Js.

    Parameters the data cannot determine (in the null space of the column-scaled Jacobian) get
    infinite variance; the others keep theirs.
    """
    m, n = J.shape
    scale = np.linalg.norm(J, axis=0)
    scale[scale == 0] = 1.0
    Js = J / scale
    _, s, Vt = np.linalg.svd(Js, full_matrices=False)
    keep = s > s[0] * 1e-8
    null = Vt[~keep]
    unobservable = np.any(np.abs(null) > 1e-6, axis=0) if null.size else np.zeros(n, bool)
    inv = (Vt[keep].T / s[keep] ** 2) @ Vt[keep]
    cov = (inv @ meat_of(Js) @ inv) / np.outer(scale, scale)
    cov[unobservable, :] = np.inf
    cov[:, unobservable] = np.inf
    return cov


def lm_cov_xyz(res) -> np.ndarray:
    """Covariance of a position-invariance least-squares solution (residuals in xyz triples).

    The paper's objective weights x, y and z of T_k equally although the depth z is several times
    noisier; a single residual variance would inflate the in-plane uncertainty. The sandwich
    estimator with the residuals' own 3 x 3 covariance is honest for the unweighted fit when
    every frame's T_k is equally noisy (see :func:`propagated_cov_xyz` when they are not).
    Parameters the data cannot determine (in the null space of the column-scaled Jacobian) get
    infinite variance; the others keep theirs.
    """
    n = res.jac.shape[1]
    r = res.fun.reshape(-1, 3)
    k = r.shape[0]
    S = (r.T @ r) / max(k - n / 3.0, 1.0)
    return _sandwich(res.jac, lambda Js: Js.T @ np.kron(np.eye(k), S) @ Js)


def propagated_cov_xyz(J: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Sandwich covariance of a position-invariance fit from each frame's own 3 x 3 covariance.

    Parameters
    ----------
    J : ndarray of shape (3 K, n)
        Jacobian of the residuals (xyz triples, frame by frame) with respect to the unknowns.
    C : ndarray of shape (K, 3, 3)
        Covariance of each frame's position T_k, propagated from its image points.

    Returns
    -------
    ndarray of shape (n, n)
    """
    W = block_diag(*C)
    return _sandwich(J, lambda Js: Js.T @ W @ Js)


ADEQUACY_LEVEL = 0.999
"""A step whose scatter is beyond this chi-square quantile of the image noise's widens its std."""

FD_STEP = 1e-6
"""Central-difference step in normalized image units (0.01 px at f = 10 000 px)."""


def _numeric_jacobian(fun, x0: np.ndarray, h: float = FD_STEP) -> np.ndarray:
    """Jacobian of ``fun`` (a vector or scalar of x) at ``x0`` by central differences.

    Parameters
    ----------
    fun : callable
        Maps an ndarray of shape (n,) to an ndarray of shape (m,) or a float.
    x0 : ndarray of shape (n,)

    Returns
    -------
    ndarray of shape (m, n)
    """
    cols = []
    for j in range(x0.size):
        e = np.zeros_like(x0)
        e[j] = h
        cols.append(np.atleast_1d((fun(x0 + e) - fun(x0 - e)) / (2.0 * h)))
    return np.array(cols).T


def image_noise_var(frames: list[PreparedFrame], leds_xy, shift_xy, method: str) -> tuple:
    """Pooled variance of one image coordinate from the per-frame pose fits, normalized units.

    Parameters
    ----------
    frames : list of PreparedFrame
    leds_xy : ndarray of shape (N, 2)
    shift_xy : array_like of shape (2,)
    method : {"homography", "pnp"}

    Returns
    -------
    (float, int)
        The variance (residual sum of squares over its degrees of freedom: 2 M - 8 per frame
        for the homography, 2 M - 6 for PnP) and those degrees of freedom (0: no estimate).
    """
    per_frame = 8 if method == "homography" else 6
    poses = planar_poses(frames, leds_xy, shift_xy, method)
    m = np.array([f.index.size for f in frames])
    rss = float(np.sum(m * np.array([p.rms for p in poses]) ** 2))
    dof = int(np.sum(np.maximum(2 * m - per_frame, 0)))
    return (rss / dof if dof > 0 else float("nan")), dof


def _frame_gradient(f: PreparedFrame, xy: np.ndarray, method: str, quantity) -> np.ndarray:
    """Derivative of ``quantity(pose)`` with respect to the frame's image points (flattened)."""

    if method == "homography":  # every difference's homography at once (the same numbers)
        n = f.xn.size
        steps = np.eye(n) * FD_STEP
        x = np.concatenate([f.xn.ravel() + steps, f.xn.ravel() - steps]).reshape(2 * n, -1, 2)
        poses = homography_poses([xy[f.index]] * (2 * n), list(x))
        vals = np.array([np.atleast_1d(quantity(p)) for p in poses])
        return ((vals[:n] - vals[n:]) / (2.0 * FD_STEP)).T

    def fun(x):
        moved = dataclasses.replace(f, xn=x.reshape(-1, 2))
        return quantity(planar_poses([moved], xy, (0.0, 0.0), method)[0])

    return _numeric_jacobian(fun, f.xn.ravel())


def _adequacy(chi2_value: float, dof: int) -> float:
    """Widening factor: sqrt(chi2 / dof) if the scatter is beyond the image noise, else 1."""
    if dof <= 0 or not np.isfinite(chi2_value) or chi2_value <= chi2_ppf(ADEQUACY_LEVEL, dof):
        return 1.0
    return float(np.sqrt(chi2_value / dof))


NOISE_BIAS_PAIRS = 16
"""Antithetic pairs of image-noise draws that :func:`noise_bias` averages."""


def noise_bias(solve_many, frames: list[PreparedFrame], sigma2: float, rng=0,
               pairs: int | None = None, fitted: list | None = None,
               ) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """An estimate and the image noise's bias of it, to second order, by antithetic resampling.

    A position-invariance fit reads its unknowns through each frame's pose: the image noise
    moves a frame's position and the rotation that turns the correction into it together (a
    6-LED cross's tilt and depth noise are strongly correlated), and the least squares is then
    biased by their covariance, which does not shrink with the frames' number (on a cross at
    800 mm and 0.1 px, x 1.1 std off on average). Added to the frames, a noise draw e and its
    negative -e move the estimate by the same first-order amount in opposite directions, so
    ``(x(data + e) + x(data - e)) / 2 - x(data)`` has the first order cancelled and the
    second, the bias, left: averaged over ``pairs`` draws of the pooled image noise (each
    coordinate -/+ its std: Rademacher, whose second moments are the noise's).

    Parameters
    ----------
    solve_many : callable
        ``solve_many(datasets) -> ndarray of shape (P, n)``: the estimate from each data set
        (a list of the frames, their image points moved), solved to its minimum.
    frames : list of PreparedFrame
        The data of the estimate.
    sigma2 : float
        The image noise's variance per normalized image coordinate.
    rng : int, Generator or None
        Of the draws (fixed by default: the estimate stays a function of the data).
    pairs : int, optional
        Default :data:`NOISE_BIAS_PAIRS`; 0: no correction.
    fitted : list of PreparedFrame, optional
        The frames with their image points as the fit gives them (its residuals removed): the
        draws are added to these, so that the bias is taken where the data would be without
        their noise, not at the noisy data (default: ``frames``).

    Returns
    -------
    x : ndarray of shape (n,)
        The estimate, ``solve_many([frames])[0]``.
    bias : ndarray of shape (n,)
        Its bias, to be subtracted; zeros where ``sigma2`` is not a variance.
    """
    pairs = NOISE_BIAS_PAIRS if pairs is None else pairs
    if not (np.isfinite(sigma2) and sigma2 > 0) or pairs < 1:
        x = solve_many([frames])[0]
        return x, np.zeros_like(x)
    rng = np.random.default_rng(rng)
    sd = float(np.sqrt(sigma2))
    centre = frames if fitted is None else fitted
    sets = [frames, centre]
    for _ in range(pairs):
        e = [sd * rng.choice((-1.0, 1.0), f.xn.shape) for f in centre]
        sets.append([dataclasses.replace(f, xn=f.xn + d) for f, d in zip(centre, e)])
        sets.append([dataclasses.replace(f, xn=f.xn - d) for f, d in zip(centre, e)])
    X = solve_many(sets)
    return X[0], np.mean(0.5 * (X[2::2] + X[3::2]), axis=0) - X[1]


POOR_FIT_PX = 1.0
"""Pose fits worse than this RMS (px; 20 times a detector's centring noise) mean a wrong LED."""


def poor_fit_note(camera: Camera, target: Target, frames: list[PreparedFrame]) -> str:
    """A sentence naming the worst-fitting LED when the frames' planar poses fit badly, or "".

    A wrong LED (in the target file, or misidentified) falsifies every pose, and with it the
    rotations and tilts the poses report: a message about too little rotation would then send
    the user to take more frames for nothing.

    Parameters
    ----------
    camera : Camera
    target : Target
    frames : list of PreparedFrame

    Returns
    -------
    str
        Empty when the homographies fit to :data:`POOR_FIT_PX` RMS or better; else names the
        LED whose removal improves the fit most.
    """
    xy = target.leds[:, :2]
    f_px = camera.pixel_scale()
    rss = dof = 0.0
    drop = np.zeros(target.n_leds)  # residual sum of squares with each LED left out
    drop_dof = np.zeros(target.n_leds)
    for f in frames:
        m = f.index.size
        rss += m * homography_pose(xy[f.index], f.xn).rms ** 2
        dof += 2 * m - 8
        if m < 6:  # one left out must leave a redundant fit
            continue
        for j in range(m):
            keep = np.arange(m) != j
            drop[f.index[j]] += (m - 1) * homography_pose(xy[f.index[keep]], f.xn[keep]).rms ** 2
            drop_dof[f.index[j]] += 2 * (m - 1) - 8
    if dof <= 0:
        return ""
    total = float(np.sqrt(rss / dof) * f_px)
    if total <= POOR_FIT_PX:
        return ""
    text = f"the frames' poses fit their LEDs to only {total:.2g} px RMS"
    if drop_dof.any():
        without = np.where(drop_dof > 0, np.sqrt(drop / np.maximum(drop_dof, 1)) * f_px, np.inf)
        j = int(np.argmin(without))
        text += f" ({without[j]:.2g} px without LED {j + 1})"
    return (
        text + ": a wrong LED in the target file or a misidentified LED falsifies the poses "
        "and the rotations they show; check them before taking more frames"
    )


def _but(note: str) -> str:
    return f"; but {note}" if note else ""


def _split_groups(prepared, options, method):
    g1 = [f for f in prepared if f.group == 1]
    g2 = [f for f in prepared if f.group == 2]
    if not g1 and not g2:
        raise DegenerateError(
            f"the {method} method needs frames marked group 1 (in-plane rotations) and "
            "group 2 (tilts); give --group1/--group2 or use --method ml",
            "observations",
        )
    for name, g in (("group 1 (in-plane rotations)", g1), ("group 2 (tilts)", g2)):
        if len(g) < options.min_frames:
            raise DegenerateError(
                f"{name} has {len(g)} usable frames; the two-step method needs at least "
                f"{options.min_frames}",
                "observations",
            )
    return g1, g2


def _step1(camera, target, g1, g2, leds_xy, opt) -> SimpleNamespace:
    """Step 1 (eqs 5-6): (dx, dy, x0, y0, z0) by LM from X0 = (0, 0, T_1) over group 1."""
    T_before = np.array([p.t for p in planar_poses(g1, leds_xy, (0.0, 0.0), opt.pose_method)])
    span1 = np.ptp(in_plane_angles_deg(planar_poses(g1, leds_xy, (0, 0), opt.pose_method)))
    if span1 < opt.min_rotation_span_deg:
        raise DegenerateError(
            f"group 1 in-plane rotations span only {span1:.1f} deg; x and y of the tip need at "
            f"least {opt.min_rotation_span_deg:g} deg of rotation about the target's z axis"
            + _but(poor_fit_note(camera, target, g1 + g2)),
            "observations",
        )

    def residuals(X):
        return _step1_residuals(g1, leds_xy, X, opt.pose_method)

    X0 = np.concatenate([[0.0, 0.0], T_before[0]])
    sol = least_squares(
        residuals, X0, method="lm", x_scale="jac", xtol=1e-15, ftol=1e-15, gtol=1e-15
    )
    cov1 = lm_cov_xyz(sol)
    if not np.all(np.isfinite(cov1[:2, :2])):
        raise DegenerateError(
            "group 1 does not determine x and y of the tip (singular step-1 system)",
            "observations",
        )
    dx, dy = sol.x[:2]
    poses1 = planar_poses(g1, leds_xy, (dx, dy), opt.pose_method)
    T1 = np.array([p.t for p in poses1])
    repeat = T1.std(axis=0, ddof=1)

    return SimpleNamespace(
        T_before=T_before, sol=sol, cov1=cov1, dx=dx, dy=dy, poses1=poses1, T1=T1, repeat=repeat
    )


def _slope(g2, leds_xy, shift_xy, pose_method: str) -> tuple:
    """Step 2's least squares (eq 7): T''_y on sin(beta) over group 2 with the corrected LEDs.

    Returns
    -------
    tuple
        The poses, their positions T'' (K, 3), sin(beta) (K,), the image direction u (3,),
        T''_y (K,), the design matrix (K, 2) and (dz, c0), the slope and intercept, mm.
    """
    poses2 = planar_poses(g2, leds_xy, shift_xy, pose_method)
    T2 = np.array([p.t for p in poses2])
    bar = np.array([p.R[:, 0] for p in poses2])  # target x axis in the camera frame
    sinb = bar[:, 2]
    u = -bar[:, :2].mean(axis=0)
    u = np.array([u[0], u[1], 0.0]) / np.linalg.norm(u)
    Ty2 = T2 @ u
    A = np.column_stack([sinb, np.ones_like(sinb)])
    (dz, c0), *_ = np.linalg.lstsq(A, Ty2, rcond=None)
    return poses2, T2, sinb, u, Ty2, A, (float(dz), float(c0))


def _step1_residuals(g1, leds_xy, X, pose_method: str) -> np.ndarray:
    """Step 1's residuals (eq 6): each frame's T_k(dx, dy) less (x0, y0, z0), flattened."""
    T = np.array([p.t for p in planar_poses(g1, leds_xy, X[:2], pose_method)])
    return (T - X[2:]).ravel()


def _response(g1, g2, leds_xy, opt, s1):
    """The two-step tip's correction (dx, dy, dz) on moved inputs, to first order: one Newton
    step of step 1 from its estimate, then step 2's slope (a :data:`Response` of
    :mod:`.declared_inputs` once turned into the tip), and the frames' homography residuals."""
    names1, names2 = [f.name for f in g1], [f.name for f in g2]
    step1 = least_squares_response(
        lambda X, frames: _step1_residuals(frames, leds_xy, X, opt.pose_method),
        s1.sol.x,
        g1,
        constant=np.array([False, False, True, True, True]),
    )

    def response(camera, moved) -> tuple[np.ndarray, np.ndarray]:
        by = {f.name: f for f in moved}
        m1, m2 = [by[n] for n in names1], [by[n] for n in names2]
        X = step1(m1)
        dz = _slope(m2, leds_xy, X[:2], opt.pose_method)[-1][0]
        return np.array([X[0], X[1], dz]), homography_residuals(camera, leds_xy, m1 + m2)

    return response


SHIFT_STEP_MM = 1e-3
"""Forward-difference step of the LEDs' shift (dx, dy) in :func:`invariance_solve` (the
homography's position is linear in it to 1e-5 relative)."""


def invariance_solve(datasets: list, leds_xy: np.ndarray, x0: np.ndarray, with_dz: bool,
                     free=None, tol: float = 1e-7, max_iter: int = 20,
                     weights=None) -> np.ndarray:  # fmt: skip
    """The position-invariance least squares (the paper's step 1, or ref8's) on many data sets
    at once, by Gauss-Newton to its minimum (the homography's poses batched).

    The unknowns are X = (dx, dy, [dz,] x0, y0, z0) and the residuals each frame's position
    T_k(dx, dy) [- dz n_k] less (x0, y0, z0), as :func:`_step1_residuals` (and ref8's).

    Parameters
    ----------
    datasets : list of list of PreparedFrame
        P data sets of the same frames (their image points differ).
    leds_xy : ndarray of shape (N, 2)
    x0 : ndarray of shape (5,) or (6,)
        The start (the estimate on the data the sets are drawn about).
    with_dz : bool
        Whether X holds dz (ref8).
    free : ndarray of shape (5,) or (6,) of bool, optional
        The unknowns solved for (default all); the others are held at ``x0`` (ref8's dz where
        the frames do not observe it).
    tol, max_iter
        Stop when no unknown moves by more than ``tol`` (relative, at least 1 mm: the
        homographies' rounding moves them by 1e-8 mm).
    weights : ndarray of shape (K, 3, 3), optional
        Each frame's whitening A_k: its residual enters the sum of squares as A_k r_k
        (default: the identity, the paper's unweighted least squares); the same for every set.

    Returns
    -------
    ndarray of shape (P, 5) or (P, 6)
    """
    P, K = len(datasets), len(datasets[0])
    X = np.tile(np.asarray(x0, dtype=np.float64), (P, 1))
    xn = [f.xn for d in datasets for f in d]
    base = [leds_xy[f.index] for d in datasets for f in d]

    def positions(shift):
        xy = [b + shift[i // K] for i, b in enumerate(base)]
        poses = homography_poses(xy, xn)
        T = np.array([p.t for p in poses]).reshape(P, K, 3)
        return T, np.array([p.R[:, 2] for p in poses]).reshape(P, K, 3)

    n = X.shape[1]
    free = np.ones(n, bool) if free is None else np.asarray(free, dtype=bool)
    for _ in range(max_iter):
        T, normal = positions(X[:, :2])
        cols = [(positions(X[:, :2] + SHIFT_STEP_MM * e)[0] - T) / SHIFT_STEP_MM
                for e in np.eye(2)]  # fmt: skip
        if with_dz:
            cols.append(-normal)
            T = T - X[:, None, 2:3] * normal
        J = np.zeros((P, K, 3, n))
        J[..., 0], J[..., 1] = cols[0], cols[1]
        if with_dz:
            J[..., 2] = cols[2]
        J[..., n - 3 :] = -np.eye(3)
        r = T - X[:, None, n - 3 :]
        if weights is not None:
            J = np.einsum("kij,pkjn->pkin", weights, J)
            r = np.einsum("kij,pkj->pki", weights, r)
        J = J.reshape(P, 3 * K, n)[..., free]
        r = r.reshape(P, 3 * K)
        g = np.einsum("pmi,pm->pi", J, r)[..., None]
        step = np.zeros_like(X)
        step[:, free] = -np.linalg.solve(np.swapaxes(J, 1, 2) @ J, g)[..., 0]
        X += step
        if np.all(np.abs(step) <= tol * np.maximum(1.0, np.abs(X))):
            break
    return X


def _corrections(g1, g2, leds_xy, opt, s1):
    """``solve_many(datasets) -> (P, 3)``: (dx, dy, dz) of both steps redone on each data set
    (group 1's and group 2's frames), step 1 from its estimate (for :func:`noise_bias`)."""
    names1, names2 = [f.name for f in g1], [f.name for f in g2]

    def solve_many(datasets):
        split = [({f.name: f for f in d}) for d in datasets]
        m1 = [[by[n] for n in names1] for by in split]
        if opt.pose_method == "homography":
            X = invariance_solve(m1, leds_xy, s1.sol.x, with_dz=False)
        else:
            X = np.array([least_squares(
                lambda X, m=m: _step1_residuals(m, leds_xy, X, opt.pose_method), s1.sol.x,
                method="lm", x_scale="jac", xtol=1e-15, ftol=1e-15, gtol=1e-15,
            ).x for m in m1])  # fmt: skip
        dz = [_slope([by[n] for n in names2], leds_xy, x[:2], opt.pose_method)[-1][0]
              for by, x in zip(split, X)]  # fmt: skip
        return np.column_stack([X[:, :2], dz])

    return solve_many


def _step2(camera, target, g1, g2, leds_xy, opt, s1) -> SimpleNamespace:
    """Step 2 (eqs 7-9): dz from group 2's tilts, its std from the image noise, eq (8), eq (9)."""
    dx, dy, T1 = s1.dx, s1.dy, s1.T1
    poses2, T2, sinb, u, Ty2, A, (dz, c0) = _slope(g2, leds_xy, (dx, dy), opt.pose_method)
    beta = np.rad2deg(np.arcsin(np.clip(sinb, -1, 1)))
    span2 = np.ptp(beta)
    if span2 < opt.min_tilt_span_deg:
        raise DegenerateError(
            f"group 2 tilts span only {span2:.1f} deg; z of the tip needs at least "
            f"{opt.min_tilt_span_deg:g} deg of tilt about the target's y axis (the paper uses "
            "0-30 deg)" + _but(poor_fit_note(camera, target, g1 + g2)),
            "observations",
        )
    fit_res = Ty2 - A @ np.array([dz, c0])
    n2 = len(g2)
    sxx = float(np.sum((sinb - sinb.mean()) ** 2))
    var_dz_residual = float(fit_res @ fit_res) / max(n2 - 2, 1) / sxx if n2 > 2 else np.inf
    # The slope's noise from the image noise (pooled over every frame's pose fit) propagated
    # through each frame's pose: T''_y's noise grows several-fold with the tilt, most at the
    # frames that weigh most on the slope, so the residual-based variance of the least-squares
    # slope (equal noise assumed) is too small (issue 12).
    xy_c = leds_xy + np.array([dx, dy])
    sigma2, noise_dof = image_noise_var(g1 + g2, leds_xy, (dx, dy), opt.pose_method)
    widen = 1.0
    if noise_dof > 0:
        w = (sinb - sinb.mean()) / sxx  # the least-squares slope is sum_k w_k T''_yk
        g = [
            _frame_gradient(f, xy_c, opt.pose_method, lambda p: float(p.t @ u - dz * p.R[2, 0]))
            for f in g2
        ]
        v = sigma2 * np.array([float(np.sum(gk**2)) for gk in g])  # var of T''_y - dz sin(beta)
        var_dz = float(np.sum(w**2 * v))
        if sigma2 > 0 and n2 > 2:
            # chi-square of the weighted fit: the least-squares residuals weighted by 1 / v_k
            # are not chi-square distributed when v_k differ, the weighted fit's are
            sw = 1.0 / np.sqrt(v)
            coef, *_ = np.linalg.lstsq(A * sw[:, None], Ty2 * sw, rcond=None)
            widen = _adequacy(float(np.sum(((Ty2 - A @ coef) * sw) ** 2)), n2 - 2)
        var_dz_noise = var_dz
        var_dz *= widen**2
    else:
        var_dz = var_dz_noise = var_dz_residual
    i1, i2 = int(np.argmin(sinb)), int(np.argmax(sinb))
    dz8 = (Ty2[i1] - Ty2[i2]) / (sinb[i1] - sinb[i2])  # eq (8)
    sigma_y = float(np.std(T1 @ u, ddof=1))
    resolution = 2.0 * sigma_y / np.sin(np.deg2rad(beta[i2] - beta[i1]))
    sb = np.deg2rad(opt.sigma_beta_deg)
    ds = sinb[i1] - sinb[i2]
    dT = Ty2[i1] - Ty2[i2]
    b1, b2 = np.deg2rad(beta[i1]), np.deg2rad(beta[i2])
    sigma_z9 = float(  # eq (9): propagation of sigma_beta and sigma_y through eq (8)
        np.sqrt(
            (dT * np.cos(b1) / ds**2) ** 2 * sb**2
            + (dT * np.cos(b2) / ds**2) ** 2 * sb**2
            + 2 * (sigma_y / ds) ** 2
        )
    )

    return SimpleNamespace(
        poses2=poses2, T2=T2, sinb=sinb, u=u, beta=beta, Ty2=Ty2, dz=dz, c0=c0, n2=n2,
        var_dz=var_dz, var_dz_noise=var_dz_noise, var_dz_residual=var_dz_residual, widen=widen,
        sigma2=sigma2, noise_dof=noise_dof, dz8=dz8, i1=i1, i2=i2, resolution=resolution,
        sigma_z9=sigma_z9, xy_c=xy_c,
    )  # fmt: skip


def _step1_covariance(g1, opt, s1, s2) -> np.ndarray:
    """Step 1's covariance of (dx, dy, x0, y0, z0), from each frame's image noise and tilt."""
    cov1, poses1, sol = s1.cov1, s1.poses1, s1.sol
    sigma2, noise_dof, dz, xy_c = s2.sigma2, s2.noise_dof, s2.dz, s2.xy_c
    # ---- step 1's covariance. Each T_k's noise from the image noise through its pose (it
    # differs per frame), plus what the paper's model leaves out: group 1 frames are not exactly
    # untilted, so the foot T_k of a tip at height dz moves by -dz (n_k - mean n) with the
    # target normal n_k. That scatter is the normals' spread less their own pose noise (which
    # for a nearly collinear target is most of it). Residual-based before (issue 12: RMS error /
    # std 1.18-1.29 on x over 200 sessions from 11 frames).
    if noise_dof > 0:

        def normal(p):
            return p.R[:, 2]

        G_t = [_frame_gradient(f, xy_c, opt.pose_method, lambda p: p.t) for f in g1]
        G_n = [_frame_gradient(f, xy_c, opt.pose_method, normal) for f in g1]
        normals = np.array([p.R[:, 2] for p in poses1])
        tilt = np.cov(normals.T) - sigma2 * np.mean([G @ G.T for G in G_n], axis=0)
        w_, V_ = np.linalg.eigh(tilt)
        tilt = (V_ * np.clip(w_, 0.0, None)) @ V_.T
        C1 = np.array([sigma2 * G @ G.T + dz**2 * tilt for G in G_t])
        cov1 = propagated_cov_xyz(sol.jac, C1)

    return cov1


def _warnings(camera, target, g1, g2, s1, s2) -> list[str]:
    """What the two-step result says about its own assumptions."""
    warnings = []
    poses1, n2, noise_dof, widen = s1.poses1, s2.n2, s2.noise_dof, s2.widen
    tilt1 = np.rad2deg(np.arcsin(np.clip([abs(p.R[2, 0]) for p in poses1], 0, 1))).max()
    if tilt1 > 10.0:
        warnings.append(
            f"group 1 frames are tilted up to {tilt1:.0f} deg; the two-step method assumes "
            "beta ~ 0 in group 1 (a z offset of the tip then leaks into x and y)"
        )
    poor = poor_fit_note(camera, target, g1 + g2)
    if poor:
        warnings.append(poor)
    if n2 < 3 and noise_dof == 0:
        warnings.append("group 2 has only 2 frames: no standard error for dz")
    if widen > 1.0:
        warnings.append(
            f"group 2's T''_y scatter about the slope {widen:.1f} times more than the image "
            f"noise explains (beyond its {100 * ADEQUACY_LEVEL:g} % chi-square quantile): the "
            "std of z is widened by that factor (a pivot that slipped, or a loose probe?)"
        )
    if noise_dof == 0:
        warnings.append(
            "no frame has more LEDs than its pose needs: the image noise is not measured and "
            "the std of z comes from the scatter of the group 2 frames about the slope"
        )

    return warnings


def calibrate_two_step(
    camera: Camera,
    target: Target,
    frames: list[Frame],
    options: TwoStepOptions | None = None,
) -> CalibrationResult:
    """Calibrate the probe tip by the paper's two-step method.

    Parameters
    ----------
    camera : Camera
    target : Target
        Planar target (all LED z equal); its ``tip`` is the nominal tip.
    frames : list of Frame
        Frames of group 1 (in-plane rotations) and group 2 (tilts about the target's y axis).
    options : TwoStepOptions, optional

    Returns
    -------
    CalibrationResult
        ``tip`` in the target file's frame; ``details`` holds dx, dy, both dz estimates, the
        repeatability, the z resolution, sigma_z of eq (9) and the per-frame positions.

    Raises
    ------
    DegenerateError
        Too few usable frames in a group, or rotations/tilts that span too little.
    ModelError
        The session fails the adequacy test (:mod:`lightpen.calibrate.adequacy`).
    """
    opt = options or TwoStepOptions()
    plane_z = check_planar(target, "two-step")
    check_session(camera, target, frames, opt.max_noise_px)
    prepared, rejected = prepare_frames(camera, frames, target)
    g1, g2 = _split_groups(prepared, opt, "two-step")
    leds_xy = target.leds[:, :2] - target.tip[:2]

    s1 = _step1(camera, target, g1, g2, leds_xy, opt)
    s2 = _step2(camera, target, g1, g2, leds_xy, opt, s1)
    cov1 = _step1_covariance(g1, opt, s1, s2)
    poses1, poses2 = s1.poses1, s2.poses2
    cov = np.zeros((3, 3))
    cov[:2, :2] = cov1[:2, :2]
    cov[2, 2] = s2.var_dz
    all_poses = poses1 + poses2
    f_px = camera.pixel_scale()
    rms_px = float(np.sqrt(np.mean([p.rms**2 for p in all_poses])) * f_px)

    warnings = _warnings(camera, target, g1, g2, s1, s2)

    details = TwoStepDetails(
        pose_method=opt.pose_method,
        dx=float(s1.dx),
        dy=float(s1.dy),
        dz=float(s2.dz),
        dz_eq8=float(s2.dz8),
        dz_eq8_frames=[g2[s2.i1].name, g2[s2.i2].name],
        step1_position=s1.sol.x[2:],
        repeatability_mm=s1.repeat,
        resolution_z_mm=float(s2.resolution),
        sigma_z_eq9_mm=s2.sigma_z9,
        sigma_beta_deg=opt.sigma_beta_deg,
        image_noise_px=float(np.sqrt(s2.sigma2) * camera.pixel_scale()),
        image_noise_dof=s2.noise_dof,
        std_z_widening=s2.widen,
        std_z_image_noise_mm=float(np.sqrt(s2.var_dz_noise)),
        std_z_residual_based_mm=float(np.sqrt(s2.var_dz_residual)),
        std_xy_residual_based_mm=np.sqrt(np.abs(np.diag(s1.cov1)[:2])),
        group1={
            "names": [f.name for f in g1],
            "T_before": s1.T_before,
            "T_corrected": s1.T1,
            "gamma_deg": in_plane_angles_deg(poses1),
        },
        group2={
            "names": [f.name for f in g2],
            "T_corrected": s2.T2,
            "T_y": s2.Ty2,
            "beta_deg": s2.beta,
            "sin_beta": s2.sinb,
            "slope_intercept": [float(s2.dz), float(s2.c0)],
            "direction_y": s2.u,
        },
    )
    details, f, mc = _with_budget(details, camera, target, frames, g1, g2, leds_xy, opt, s1, cov,
                                  s2)  # fmt: skip
    cov = mc if mc is not None else cov * f  # the image noise's part, net of the declared inputs
    fitted = homography_fitted(leds_xy + np.array([s1.dx, s1.dy]), g1 + g2)
    raw, bias = noise_bias(
        _corrections(g1, g2, leds_xy, opt, s1), g1 + g2, s2.sigma2 * f, fitted=fitted
    )
    dx, dy, dz = raw - bias
    details = dataclasses.replace(details, dx=float(dx), dy=float(dy), dz=float(dz))
    tip = np.array([target.tip[0] - dx, target.tip[1] - dy, plane_z + dz])
    pivot = np.array([p.t + dz * p.R[:, 2] for p in all_poses]).mean(axis=0)
    used = tuple(f.name for f in g1 + g2)
    for f in prepared:
        if f.group not in (1, 2):
            rejected[f.name] = "no group: the two-step method uses group 1 and group 2 frames"
    return CalibrationResult(
        method="two-step",
        tip=tip,
        tip_std=np.sqrt(np.diag(cov)),
        tip_cov=cov,
        pivot=pivot,
        rms_px=rms_px,
        frames_used=used,
        frames_rejected=rejected,
        warnings=tuple(warnings),
        details=details,
    )


TWO_STEP_NOISE = (
    "x, y: step 1's positions, each through its pose from the image noise pooled over the "
    "frames' pose fits, and group 1's residual tilt; z: group 2's slope through each tilted "
    "frame's pose, widened where it scatters more; the estimate corrected for the image "
    "noise's own bias (second order)"
)


def frame_pose_map(camera: Camera, target: Target, frames: list[Frame], names) -> dict:
    """Each named frame's PnP pose (target to camera, the file's layout), by name: where a real
    LED off the file moves its image (:mod:`.declared_inputs`)."""
    from .pnp_pivot import frame_poses  # noqa: PLC0415 - a sibling baseline

    wanted = set(names)
    found, Rs, ts, _, _ = frame_poses(camera, target, [f for f in frames if f.name in wanted])
    return {n: (R, t) for n, R, t in zip(found, Rs, ts)}


def _with_budget(details, camera, target, frames, g1, g2, leds_xy, opt, s1, cov, s2):
    """The details with the declared inputs' budget (:mod:`.declared_inputs`), the factor on
    the image noise's variance that leaves out their residuals, and the image noise's
    covariance from the Monte-Carlo propagation where ``opt.mc_draws`` asks for it (else
    None: ``cov`` times the factor)."""
    used = g1 + g2
    poses = {}
    if declares_inputs(camera, target):  # (else the budget is the image noise alone)
        poses = frame_pose_map(camera, target, frames, [f.name for f in used])
    correction = _response(g1, g2, leds_xy, opt, s1)

    def response(cam, moved):
        (dx, dy, dz), res = correction(cam, moved)
        return np.array([-dx, -dy, dz]), res  # the tip less its nominal (as calibrate_two_step)

    dof = sum(2 * f.index.size - 8 for f in used)
    budget, f = declared_budget(
        response, camera, target, used, poses, cov, TWO_STEP_NOISE, "two-step", dof
    )
    shown, noise = np.isfinite(np.diag(cov)), None
    if opt.mc_draws > 0 and opt.pose_method == "homography":
        budget = _monte_carlo(budget, camera, target, g1, g2, leds_xy, opt, s1, s2, shown, f)
        noise = budget.items[0].cov
    return with_declared_inputs(details, budget, shown), f, noise


def _monte_carlo(budget, camera, target, g1, g2, leds_xy, opt, s1, s2, shown, f):
    """The budget's items from :func:`~.monte_carlo.monte_carlo_budget`: both steps rerun
    (step 1 to its minimum) on draws at the estimate (the tip at dz above the foot of
    (dx, dy), the pivot, each frame's rotation)."""

    def model_at(frames, shift, dz):
        poses = planar_poses(frames, leds_xy, shift, "homography")
        pivot = np.array([p.t + dz * p.R[:, 2] for p in poses]).mean(axis=0)
        return model_points(frames, leds_xy, shift, dz, pivot, np.array([p.R for p in poses]))

    corrections = _corrections(g1, g2, leds_xy, opt, s1)

    def solve_many(sets):
        X = corrections(sets)
        return np.column_stack([-X[:, 0], -X[:, 1], X[:, 2]])  # the tip less its nominal

    out = monte_carlo_budget(
        budget, solve_many, model_at(g1 + g2, (s1.dx, s1.dy), s2.dz), camera, target,
        s2.sigma2 * f, shown, np.array([-s1.dx, -s1.dy, s2.dz]), opt.mc_draws, opt.mc_rng,
    ).budget  # fmt: skip
    if s2.widen > 1.0:  # group 2 scatters beyond the image noise: z widened, as the linear law
        items = list(out.items)
        C = items[0].cov.copy()
        C[2, :] *= s2.widen
        C[:, 2] *= s2.widen
        items[0] = dataclasses.replace(items[0], cov=C)
        out = dataclasses.replace(out, items=tuple(items))
    return out
