"""Cramer-Rao bound of the tip calibration, and pose planning.

With Gaussian pixel noise of std sigma on each image coordinate, the Fisher information of
(tip p, pivot q), with every frame's rotation unknown too, is the Schur complement
S / sigma^2 of the pivot bundle model (:mod:`lightpen.calibrate.bundle`); its inverse bounds the
covariance of any unbiased estimator. Each frame adds its own 6 x 6 term, so the bound of a
planned set of poses, and the gain of one more pose, cost almost nothing: that is what
:func:`plan_poses` uses, before any image is taken.

Poses follow the simulator's convention (:mod:`lightpen.simulate.scene`):
R_k = R_base Rz(gamma_k) Ry(beta_k), t_k = pivot - R_k tip.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import Camera
from ..errors import InputError, check_array
from ..geometry import rot_y, rot_z
from ..simulate.scene import PoseSpec, paper_base_rotation
from ..target import Target
from .bundle import (
    axis_spread_deg,
    frame_information,
    linearize,
    normal_blocks,
    pose_candidates,
    refine_frames,
    rotation_spread,
    unobservable_message,
)
from .frames import prepare_frames

__all__ = [
    "fisher_information",
    "frame_fisher_information",
    "crlb",
    "crlb_for_frames",
    "covariance_from_information",
    "pose_rotations",
    "pivot_for_distance",
    "visible_leds",
    "candidate_grid",
    "paper_protocol",
    "PosePlan",
    "Suggestion",
    "plan_poses",
]

SINGULAR_REL = 1e-12  # relative eigenvalue of the Jacobi-scaled information below which: singular


def _check_common(target, tip, pivot, rotations, sigma_px):
    if not isinstance(target, Target):
        raise InputError(f"target must be a Target, got {type(target).__name__}")
    tip = check_array(tip, "tip", (3,))
    pivot = check_array(pivot, "pivot", (3,))
    R = check_array(rotations, "rotations", (None, 3, 3))
    if not (np.isfinite(sigma_px) and sigma_px > 0):
        raise InputError(f"sigma_px must be a positive number, got {sigma_px!r}")
    return tip, pivot, R


def frame_fisher_information(
    camera: Camera,
    target: Target,
    tip: np.ndarray,
    pivot: np.ndarray,
    rotations: np.ndarray,
    sigma_px: float,
    seen: np.ndarray | None = None,
) -> np.ndarray:
    """Each frame's Fisher information on (tip, pivot), its own rotation eliminated.

    Parameters
    ----------
    camera : Camera
    target : Target
    tip : ndarray of shape (3,)
        Tip, target frame, mm.
    pivot : ndarray of shape (3,)
        Pivot point, camera frame, mm.
    rotations : ndarray of shape (K, 3, 3)
        target2camera rotations.
    sigma_px : float
        Std of the image noise per coordinate, px.
    seen : ndarray of shape (K, N), optional
        LEDs seen per frame (default: every LED in front of the camera).

    Returns
    -------
    ndarray of shape (K, 6, 6)
        In 1/mm^2, ordered (p_x, p_y, p_z, q_x, q_y, q_z).
    """
    tip, pivot, R = _check_common(target, tip, pivot, rotations, sigma_px)
    lin = linearize(camera, target.leds, tip, pivot, R)
    w = lin.in_front.astype(float)
    if seen is not None:
        w = w * np.asarray(seen, dtype=bool)
    return frame_information(normal_blocks(lin, w / sigma_px**2))


def fisher_information(
    camera: Camera,
    target: Target,
    tip: np.ndarray,
    pivot: np.ndarray,
    rotations: np.ndarray,
    sigma_px: float,
    seen: np.ndarray | None = None,
) -> np.ndarray:
    """Fisher information of (tip, pivot) for a set of poses, with every rotation unknown.

    Parameters as :func:`frame_fisher_information`.

    Returns
    -------
    ndarray of shape (6, 6)
    """
    return frame_fisher_information(camera, target, tip, pivot, rotations, sigma_px, seen).sum(
        axis=0
    )


def covariance_from_information(info: np.ndarray) -> np.ndarray:
    """Invert an information matrix; inf on every axis touched by a (near-)singular direction.

    The matrix is Jacobi-scaled first; eigenvalues below ``SINGULAR_REL`` times the largest are
    singular. An axis whose component in a singular eigenvector exceeds 0.1 gets inf variance
    (row and column), the others the pseudo-inverse on the determined subspace.

    Parameters
    ----------
    info : ndarray of shape (n, n)

    Returns
    -------
    ndarray of shape (n, n)
    """
    info = np.asarray(info, dtype=np.float64)
    d = np.sqrt(np.maximum(np.diag(info), 1e-300))
    ev, W = np.linalg.eigh(info / np.outer(d, d))
    good = ev > SINGULAR_REL * max(ev.max(), 1e-300)
    Wg = W[:, good] / d[:, None]
    cov = (Wg / ev[good]) @ Wg.T
    bad = W[:, ~good] / d[:, None]
    if bad.size:
        bad = bad / np.linalg.norm(bad, axis=0)
        axes = np.linalg.norm(bad, axis=1) > 0.1
        cov[axes, :] = np.inf
        cov[:, axes] = np.inf
    return cov


def crlb(
    camera: Camera,
    target: Target,
    tip: np.ndarray,
    pivot: np.ndarray,
    rotations: np.ndarray,
    sigma_px: float,
    seen: np.ndarray | None = None,
    include_pivot: bool = False,
) -> np.ndarray:
    """Cramer-Rao lower bound on the covariance of the tip (and pivot) for a set of poses.

    Parameters as :func:`frame_fisher_information`, plus

    include_pivot : bool
        Return the 6 x 6 bound of (tip, pivot) instead of the tip's 3 x 3.

    Returns
    -------
    ndarray of shape (3, 3) or (6, 6)
        mm^2; inf on axes the poses cannot observe (singular information).
    """
    info = fisher_information(camera, target, tip, pivot, rotations, sigma_px, seen)
    cov = covariance_from_information(info)
    return cov if include_pivot else cov[:3, :3]


def crlb_for_frames(
    camera: Camera,
    target: Target,
    frames,
    tip: np.ndarray,
    pivot: np.ndarray,
    sigma_px: float | None = None,
) -> tuple[np.ndarray, float]:
    """Cramer-Rao bound of the tip for the frames of a recorded session, at a given estimate.

    For any calibration method's (tip, pivot): each usable frame's rotation is fitted with
    (tip, pivot) held (every PnP candidate refined, the best kept), then :func:`crlb` at those
    rotations with the LEDs each frame saw. Lets ``calibrate`` report the bound beside any
    method's result.

    Parameters
    ----------
    camera : Camera
    target : Target
    frames : list of Frame
    tip : ndarray of shape (3,)
    pivot : ndarray of shape (3,)
    sigma_px : float, optional
        Image noise; default fitted as sqrt(SSR / (2M - 3K - 6)) from the residuals of that fit
        (which overstates it if the estimate is off).

    Returns
    -------
    cov : ndarray of shape (3, 3)
        mm^2.
    sigma_px : float
        The noise used.
    """
    tip = check_array(tip, "tip", (3,))
    pivot = check_array(pivot, "pivot", (3,))
    prepared, _ = prepare_frames(camera, frames)
    leds = target.leds
    starts, owner, uvs = [], [], []
    for k, pf in enumerate(prepared):
        uv = np.full((target.n_leds, 2), np.nan)
        uv[pf.index] = pf.uv
        for R, _ in pose_candidates(leds[pf.index], pf.xn):
            starts.append(R)
            owner.append(k)
            uvs.append(uv)
    if not starts:
        raise InputError("no frame has a pose: the bound needs frames with 4 or more LEDs")
    uv = np.array(uvs)
    seen = np.all(np.isfinite(uv), axis=-1)
    R, _, cost, _ = refine_frames(
        camera, leds, tip, np.broadcast_to(pivot, (len(starts), 3)), np.array(starts), uv,
        seen.astype(float), free_pivot=False,
    )  # fmt: skip
    owner = np.array(owner)
    best = [int(np.flatnonzero(owner == k)[np.argmin(cost[owner == k])]) for k in np.unique(owner)]
    R, seen, cost = R[best], seen[best], cost[best]
    if sigma_px is None:
        dof = 2 * int(seen.sum()) - 3 * len(best) - 6
        if dof <= 0:
            raise InputError("too few frames to fit the image noise; give sigma_px")
        sigma_px = float(np.sqrt(cost.sum() / dof))
    cov = crlb(camera, target, tip, pivot, R, 1.0, seen=seen) * sigma_px**2
    return cov, float(sigma_px)


# --- planning ---------------------------------------------------------------------------------


def pose_rotations(poses, base_rotation: np.ndarray | None = None) -> np.ndarray:
    """Rotations R_base Rz(gamma) Ry(beta) of nominal poses (the simulator's convention).

    Parameters
    ----------
    poses : sequence of PoseSpec
        Angles in degrees.
    base_rotation : ndarray of shape (3, 3), optional
        Default :func:`lightpen.simulate.paper_base_rotation`.

    Returns
    -------
    ndarray of shape (K, 3, 3)
    """
    Rb = paper_base_rotation() if base_rotation is None else np.asarray(base_rotation, float)
    out = [Rb @ rot_z(np.deg2rad(ps.gamma_deg)) @ rot_y(np.deg2rad(ps.beta_deg)) for ps in poses]
    return np.array(out).reshape(-1, 3, 3)


def pivot_for_distance(
    target: Target, distance: float, base_rotation: np.ndarray | None = None
) -> np.ndarray:
    """A pivot point at depth ``distance`` that puts the LEDs' centroid on the optical axis at
    gamma = beta = 0.

    Returns
    -------
    ndarray of shape (3,)
        mm, camera frame.
    """
    if not (np.isfinite(distance) and distance > 0):
        raise InputError(f"distance must be a positive number of mm, got {distance!r}")
    Rb = paper_base_rotation() if base_rotation is None else np.asarray(base_rotation, float)
    c = Rb @ (target.leds.mean(axis=0) - target.tip)
    return np.array([-c[0], -c[1], float(distance)]) + 0.0  # (+ 0.0 turns -0.0 into 0.0)


def visible_leds(
    camera: Camera, target: Target, tip: np.ndarray, pivot: np.ndarray, rotations: np.ndarray
) -> np.ndarray:
    """LEDs in front of the camera and inside the image, per pose.

    Returns
    -------
    ndarray of shape (K, N), bool
    """
    Y = np.einsum("kij,nj->kni", rotations, target.leds - tip) + pivot
    ok = Y[..., 2] > 0
    uv = camera.project(np.where(ok[..., None], Y, np.array([0.0, 0.0, 1.0])))
    ok &= (uv[..., 0] >= -0.5) & (uv[..., 0] <= camera.width - 0.5)
    ok &= (uv[..., 1] >= -0.5) & (uv[..., 1] <= camera.height - 0.5)
    return ok


def candidate_grid(
    gammas_deg=tuple(range(-40, 41, 10)), betas_deg=tuple(range(-30, 31, 10))
) -> tuple:
    """The default candidate poses for suggestions: every (gamma, beta) pair of the grids."""
    return tuple(
        PoseSpec(1 if b == 0 else (2 if g == 0 else None), float(g), float(b))
        for g in gammas_deg
        for b in betas_deg
    )


def paper_protocol() -> tuple:
    """The paper's experiment (Section 4): 11 in-plane rotations gamma = -30..30 deg, then
    11 tilts beta = 0..30 deg."""
    g1 = [PoseSpec(1, float(g), 0.0) for g in np.linspace(-30.0, 30.0, 11)]
    g2 = [PoseSpec(2, 0.0, float(b)) for b in np.linspace(0.0, 30.0, 11)]
    return tuple(g1 + g2)


@dataclass(frozen=True)
class Suggestion:
    """One suggested extra pose and the tip's bound once it (and those before it) is added.

    Parameters
    ----------
    pose : PoseSpec
    tip_std : ndarray of shape (3,)
        mm; inf on axes still not observable.
    """

    pose: PoseSpec
    tip_std: np.ndarray


@dataclass(frozen=True)
class PosePlan:
    """The predicted precision of a planned pivot session.

    Parameters
    ----------
    tip_std : ndarray of shape (3,)
        Cramer-Rao bound of the tip per axis (target frame), mm; inf on an axis the maximum-
        likelihood calibration would declare not observable (see ``warnings``).
    tip_cov : ndarray of shape (3, 3)
        The bound's covariance, mm^2 (inf rows/columns where not observable).
    crlb_tip_std : ndarray of shape (3,)
        The plain bound, without the rotation-spread rule (finite if merely weak).
    pivot : ndarray of shape (3,)
    sigma_px : float
    n_poses : int
        Poses that see at least 4 LEDs (the others are left out, with a warning).
    rotation_spread_deg : ndarray of shape (3,)
        RMS rotation seen by the target's x, y and z axes, deg.
    warnings : tuple of str
    suggestions : tuple of Suggestion
        Greedy extra poses, best first.
    """

    tip_std: np.ndarray
    tip_cov: np.ndarray
    crlb_tip_std: np.ndarray
    pivot: np.ndarray
    sigma_px: float
    n_poses: int
    rotation_spread_deg: np.ndarray
    warnings: tuple
    suggestions: tuple

    def to_json(self) -> dict:
        from ..fileio import to_jsonable

        return to_jsonable(
            {
                "format": "lightpen-plan",
                "version": 1,
                "tip_std": self.tip_std,
                "tip_cov": np.where(np.isfinite(self.tip_cov), self.tip_cov, np.nan),
                "crlb_tip_std": self.crlb_tip_std,
                "pivot": self.pivot,
                "sigma_px": self.sigma_px,
                "n_poses": self.n_poses,
                "rotation_spread_deg": self.rotation_spread_deg,
                "warnings": list(self.warnings),
                "suggestions": [
                    {
                        "gamma_deg": s.pose.gamma_deg,
                        "beta_deg": s.pose.beta_deg,
                        "tip_std_after": s.tip_std,
                    }
                    for s in self.suggestions
                ],
            }
        )


def _spread_rule(R: np.ndarray, min_spread_deg: float):
    """Unobservable tip directions by the rotation-spread rule of the ML calibration."""
    if len(R) == 0:
        return np.eye(3), np.zeros(3), np.eye(3)
    spread, V = rotation_spread(R)
    bad = spread < np.deg2rad(min_spread_deg)
    return V[:, bad], spread, V


def _tip_cov(info: np.ndarray, R: np.ndarray, min_spread_deg: float):
    cov = covariance_from_information(info)[:3, :3]
    raw = np.sqrt(np.diag(cov))
    U, _, _ = _spread_rule(R, min_spread_deg)
    axes = np.linalg.norm(U, axis=1) > 0.1 if U.size else np.zeros(3, bool)
    cov = cov.copy()
    cov[axes, :] = np.inf
    cov[:, axes] = np.inf
    return cov, raw


def plan_poses(
    camera: Camera,
    target: Target,
    poses,
    pivot: np.ndarray | None = None,
    distance: float | None = None,
    sigma_px: float = 0.05,
    tip: np.ndarray | None = None,
    suggest: int = 0,
    candidates=None,
    base_rotation: np.ndarray | None = None,
    min_rotation_spread_deg: float = 5.0,
) -> PosePlan:
    """Cramer-Rao bound of the tip for planned poses, and greedy suggestions of extra poses.

    Parameters
    ----------
    camera : Camera
    target : Target
    poses : sequence of PoseSpec
        Planned (gamma, beta) in degrees.
    pivot : ndarray of shape (3,), optional
        Pivot point, camera frame, mm.
    distance : float, optional
        If no pivot: its depth, mm, with the LEDs centred in the image
        (:func:`pivot_for_distance`); default 1500 mm.
    sigma_px : float
        Image noise per coordinate, px.
    tip : ndarray of shape (3,), optional
        Tip, target frame (default ``target.tip``).
    suggest : int
        Number of extra poses to suggest.
    candidates : sequence of PoseSpec, optional
        Where suggestions are drawn from (default :func:`candidate_grid`); a candidate may be
        suggested more than once.
    base_rotation : ndarray of shape (3, 3), optional
    min_rotation_spread_deg : float
        The observability rule of :class:`lightpen.calibrate.ml.MLOptions`.

    Returns
    -------
    PosePlan
    """
    if pivot is not None and distance is not None:
        raise InputError("give either a pivot point or a distance, not both")
    tip = target.tip if tip is None else check_array(tip, "tip", (3,))
    if pivot is None:
        pivot = pivot_for_distance(target, 1500.0 if distance is None else distance, base_rotation)
    pivot = check_array(pivot, "pivot", (3,))
    if not (np.isfinite(sigma_px) and sigma_px > 0):
        raise InputError(f"sigma_px must be a positive number, got {sigma_px!r}")
    if int(suggest) < 0:
        raise InputError(f"suggest must be >= 0, got {suggest!r}")
    poses = tuple(poses)
    warnings = []
    R = pose_rotations(poses, base_rotation)
    seen = visible_leds(camera, target, tip, pivot, R)
    usable = seen.sum(axis=1) >= 4
    if np.any(~usable):
        bad = [
            f"(gamma {p.gamma_deg:g}, beta {p.beta_deg:g})" for p, u in zip(poses, usable) if not u
        ]
        warnings.append(
            f"{len(bad)} planned pose(s) see fewer than 4 LEDs in the image and are left out: "
            + ", ".join(bad[:5])
            + (" ..." if len(bad) > 5 else "")
        )
    R, seen = R[usable], seen[usable]
    if len(R):
        info = fisher_information(camera, target, tip, pivot, R, sigma_px, seen)
    else:
        info = np.zeros((6, 6))
    cov, raw = _tip_cov(info, R, min_rotation_spread_deg)
    U, spread, V = _spread_rule(R, min_rotation_spread_deg)
    if len(R):
        for j in np.flatnonzero(spread < np.deg2rad(min_rotation_spread_deg)):
            warnings.append(
                unobservable_message(V[:, j], np.rad2deg(spread[j]), min_rotation_spread_deg)
            )
    suggestions = ()
    if suggest:
        suggestions = _greedy(
            camera, target, tip, pivot, sigma_px, R, info, int(suggest),
            candidate_grid() if candidates is None else tuple(candidates),
            base_rotation, min_rotation_spread_deg,
        )  # fmt: skip
    return PosePlan(
        tip_std=np.sqrt(np.diag(cov)),
        tip_cov=cov,
        crlb_tip_std=raw,
        pivot=pivot,
        sigma_px=float(sigma_px),
        n_poses=int(len(R)),
        rotation_spread_deg=axis_spread_deg(R),
        warnings=tuple(warnings),
        suggestions=suggestions,
    )


def _greedy(camera, target, tip, pivot, sigma_px, R, info, n, cands, base_rotation, min_spread):
    """Add, one at a time, the candidate that most lowers the tip's total variance.

    The criterion is trace of the tip block of (S + S_c + delta I)^-1, with delta a tiny
    ridge (1e-9 of the largest diagonal) so that an unobservable axis counts as a huge variance
    and the first picks are the poses that make it observable.
    """
    Rc = pose_rotations(cands, base_rotation)
    seen_c = visible_leds(camera, target, tip, pivot, Rc)
    ok = seen_c.sum(axis=1) >= 4
    if not np.any(ok):
        raise InputError("no candidate pose sees 4 LEDs in the image")
    cands = [c for c, o in zip(cands, ok) if o]
    Rc, seen_c = Rc[ok], seen_c[ok]
    Sc = frame_fisher_information(camera, target, tip, pivot, Rc, sigma_px, seen_c)
    out = []
    S = info.copy()
    Rs = list(R)
    for _ in range(n):
        trial = S[None] + Sc
        delta = 1e-9 * np.max(np.diagonal(trial, axis1=1, axis2=2), axis=1)
        trial = trial + delta[:, None, None] * np.eye(6)
        score = np.trace(np.linalg.inv(trial)[:, :3, :3], axis1=1, axis2=2)
        j = int(np.argmin(score))
        S = S + Sc[j]
        Rs.append(Rc[j])
        cov, _ = _tip_cov(S, np.array(Rs), min_spread)
        out.append(Suggestion(cands[j], np.sqrt(np.diag(cov))))
    return tuple(out)
