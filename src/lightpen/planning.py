"""Pose planning: the bound of planned poses before any image is taken, and suggestions of extra
poses, with observability that only grows as poses are added.

The bound of a planned set of poses is :func:`lightpen.model.bounds.fisher_information` at the
poses' rotations (:mod:`lightpen.session_poses`); :func:`plan_poses` marks a tip axis unobservable
by the rotation-spread rule of the ml calibration (RMS rotation about a direction under
``min_rotation_spread_deg``).
A pose added near the others' mean lowers their RMS spread and can turn the weakest direction
away from an axis, so that rule can call an axis unobservable after a pose is added that was
observable before; but information only grows with every image, and so does observability.
:func:`plan_session` keeps an axis observable once it is, with the Cramer-Rao bound of all the
poses so far (which can only be lower than before) as its std.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass

import numpy as np
from scipy import special

from .camera import Camera
from .errors import InputError, check_array
from .model.bias import second_order_bias
from .model.bounds import covariance_from_information, fisher_information, frame_fisher_information
from .model.bundle import axis_spread_deg, rotation_spread, unobservable_message
from .session_poses import PoseSpec, paper_base_rotation, paper_protocol, pose_rotations
from .target import Target

__all__ = [
    "pivot_for_distance",
    "visible_leds",
    "candidate_grid",
    "PosePlan",
    "Suggestion",
    "plan_poses",
    "plan_session",
    "BIAS_LIMIT",
    "bias_advice",
    "repeat_counts",
    "paper_protocol",
    "pose_rotations",
]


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
    tip_bias : ndarray of shape (3,)
        The fit's predicted second-order bias per axis, mm (:mod:`lightpen.model.bias`; NaN
        where it cannot be computed); above ``BIAS_LIMIT`` of ``crlb_tip_std`` on an axis, a
        warning says that the calibration's 95 % interval is not to be trusted there and what
        to change.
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
    tip_bias: np.ndarray = dataclasses.field(default_factory=lambda: np.full(3, np.nan))

    def to_json(self) -> dict:
        from .fileio import to_jsonable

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
                "tip_bias": self.tip_bias,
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

    @classmethod
    def from_json(cls, doc: dict, source: str | None = None) -> PosePlan:
        """The plan a :meth:`to_json` document holds (the file ``lightpen plan --out`` writes;
        its extra keys, the poses and each suggestion's image count, are the command's).

        Raises
        ------
        InputError
            If ``doc`` is not a plan.
        """
        from .fileio import array_from_json, json_document

        with json_document(doc, "lightpen-plan", "lightpen plan", source):
            suggestions = tuple(
                Suggestion(
                    PoseSpec(None, float(e["gamma_deg"]), float(e["beta_deg"])),
                    array_from_json(e["tip_std_after"], "tip_std_after", (3,), source),
                )
                for e in doc["suggestions"]
            )
            return cls(
                tip_std=array_from_json(doc["tip_std"], "tip_std", (3,), source),
                tip_cov=array_from_json(doc["tip_cov"], "tip_cov", (3, 3), source),
                crlb_tip_std=array_from_json(doc["crlb_tip_std"], "crlb_tip_std", (3,), source),
                pivot=array_from_json(doc["pivot"], "pivot", (3,), source, null=np.nan),
                sigma_px=float(doc["sigma_px"]),
                n_poses=int(doc["n_poses"]),
                rotation_spread_deg=array_from_json(
                    doc["rotation_spread_deg"], "rotation_spread_deg", (3,), source
                ),
                warnings=tuple(str(w) for w in doc["warnings"]),
                suggestions=suggestions,
                tip_bias=array_from_json(doc["tip_bias"], "tip_bias", (3,), source, null=np.nan)
                if "tip_bias" in doc
                else np.full(3, np.nan),
            )

    @classmethod
    def load(cls, path) -> PosePlan:
        """Read a plan JSON (``lightpen plan --out``)."""
        from .fileio import read_json

        path = os.fspath(path)
        return cls.from_json(read_json(path), path)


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
    bias = _bias(camera, target, tip, pivot, R, sigma_px, seen)
    advice = bias_advice(camera, target, tip, pivot, R, sigma_px, seen, bias, raw)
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
    if advice is not None:
        more = _suggested_fix(camera, target, tip, pivot, R, sigma_px, suggestions, base_rotation)
        warnings.append(advice if more is None else f"{advice}; {more}")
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
        tip_bias=bias,
    )


# a bias of 0.25 std leaves a Gaussian estimate's 95 % interval (tip -/+ 1.96 std) 94.3 %
BIAS_LIMIT = 0.25
_CLOSER = (0.9, 0.8, 0.7, 0.6)  # pivot distances tried by the advice, of the planned one


def _bias(camera, target, tip, pivot, R, sigma_px, seen) -> np.ndarray:
    if len(R) == 0:
        return np.full(3, np.nan)
    return second_order_bias(camera, target.leds, tip, pivot, R, sigma_px, seen)[:3]


def _bias_ratio(camera, target, tip, pivot, R, sigma_px, seen, bias=None, std=None):
    """|bias| / std per axis of the planned session (NaN where not computable)."""
    if bias is None:
        bias = _bias(camera, target, tip, pivot, R, sigma_px, seen)
    if std is None:
        info = fisher_information(camera, target, tip, pivot, R, sigma_px, seen)
        std = np.sqrt(np.diag(covariance_from_information(info))[:3])
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(np.isfinite(std) & (std > 0), np.abs(bias) / std, np.nan)


def bias_advice(camera, target, tip, pivot, R, sigma_px, seen, bias, std) -> str | None:
    """The warning for a planned session whose fit is biased beyond ``BIAS_LIMIT`` of its std
    on some axis, with what would bring it under: a closer pivot (the LEDs still in the image)
    or a lower image noise; None if it is under.

    Parameters
    ----------
    camera, target, tip, pivot, R, sigma_px, seen
        The planned session (``R`` of shape (K, 3, 3), ``seen`` (K, N)).
    bias, std : ndarray of shape (3,)
        Its predicted bias and bound, mm.

    Returns
    -------
    str or None
    """
    ratio = _bias_ratio(camera, target, tip, pivot, R, sigma_px, seen, bias, std)
    if not np.any(ratio > BIAS_LIMIT):
        return None
    j = int(np.nanargmax(ratio))
    worst = float(ratio[j])
    cover = 100 * (special.ndtr(1.96 - worst) - special.ndtr(-1.96 - worst))
    text = (
        f"the calibrated tip will be biased by {worst:.2f} of its std on {'xyz'[j]} at "
        f"{sigma_px:g} px (predicted to second order; the limit is {BIAS_LIMIT:g}): its 95 % "
        f"interval would hold about {cover:.0f} % there"
    )
    fixes = []
    for f in _CLOSER:
        q = np.asarray(pivot, dtype=np.float64) * f
        seen_f = visible_leds(camera, target, tip, q, R)
        if np.any(seen_f.sum(axis=1) < seen.sum(axis=1)):
            break  # LEDs would leave the image
        r = _bias_ratio(camera, target, tip, q, R, sigma_px, seen_f)
        if np.all(np.nan_to_num(r) <= BIAS_LIMIT):
            fixes.append(f"bring the pivot to {np.linalg.norm(q):.0f} mm from the camera")
            break
    fixes.append(f"centre the LEDs to {sigma_px * BIAS_LIMIT / worst:.2g} px or better")
    return (
        text + "; " + ", or ".join(fixes) + " (more images of these poses make it worse: the bias "
        "falls more slowly than the std)"
    )


def _suggested_fix(camera, target, tip, pivot, R, sigma_px, suggestions, base_rotation):
    """The fewest suggested poses (the first n) that bring the bias under the limit, as text."""
    if not suggestions:
        return None
    Rs = pose_rotations(tuple(s.pose for s in suggestions), base_rotation)
    for n in range(1, len(suggestions) + 1):
        Rn = np.concatenate([R, Rs[:n]])
        seen = visible_leds(camera, target, tip, pivot, Rn)
        ratio = _bias_ratio(camera, target, tip, pivot, Rn, sigma_px, seen)
        if np.all(np.nan_to_num(ratio) <= BIAS_LIMIT):
            what = "the first suggested pose" if n == 1 else f"the first {n} suggested poses"
            return f"adding {what} brings it to {np.nanmax(ratio):.2f}"
    return None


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


def plan_session(camera, target, poses, suggest: int = 0, **kwargs) -> PosePlan:
    """:func:`plan_poses` with monotone observability.

    Parameters
    ----------
    camera, target, poses, suggest
        As :func:`plan_poses` takes them; ``kwargs`` too.

    Returns
    -------
    PosePlan
        Its suggestions' ``tip_std`` (shape (3,), mm) finite on every axis that was finite
        before the suggestion was added.

    Examples
    --------
    In a folder where ``lightpen simulate --preset paper-experiment --images --out session``
    wrote a simulated session (the examples run as doctests: tests/test_docs_examples.py):

    >>> import numpy as np
    >>> import lightpen
    >>> from lightpen.session_poses import paper_protocol  # the paper's 11 + 11 poses
    >>> camera = lightpen.load_camera("session/camera.yaml")
    >>> target = lightpen.load_target("session/target.yaml")
    >>> plan = lightpen.plan_session(camera, target, paper_protocol(), suggest=3, distance=1900)
    >>> plan.n_poses, plan.tip_std.shape, len(plan.suggestions)
    (22, (3,), 3)
    >>> bool(np.all(plan.suggestions[0].tip_std <= plan.tip_std))  # the best extra pose helps
    True
    """
    poses = tuple(poses)
    plan = plan_poses(camera, target, poses, suggest=suggest, **kwargs)
    if not plan.suggestions:
        return plan
    rest = {k: v for k, v in kwargs.items() if k != "candidates"}
    observable = np.isfinite(plan.tip_std)
    added, fixed = [], []
    for s in plan.suggestions:
        added.append(s.pose)
        std = np.array(s.tip_std, dtype=np.float64)
        lost = observable & ~np.isfinite(std)
        if np.any(lost):
            again = plan_poses(camera, target, poses + tuple(added), suggest=0, **rest)
            std[lost] = np.asarray(again.crlb_tip_std, dtype=np.float64)[lost]
        observable = observable | np.isfinite(std)
        fixed.append(Suggestion(s.pose, std))
    return dataclasses.replace(plan, suggestions=tuple(fixed))


def repeat_counts(poses, suggestions, tol_deg: float = 1e-6) -> list[int]:
    """How many images each suggestion's (gamma, beta) would then have, itself included.

    Parameters
    ----------
    poses : sequence of PoseSpec
        The planned poses.
    suggestions : sequence of Suggestion
        In order; earlier suggestions count for later ones.
    tol_deg : float
        Angles this close are the same pose.

    Returns
    -------
    list of int
        1 for a new pose, 2 for "a second image at ...", and so on.
    """
    taken = [(p.gamma_deg, p.beta_deg) for p in poses]
    out = []
    for s in suggestions:
        g, b = s.pose.gamma_deg, s.pose.beta_deg
        same = sum(1 for tg, tb in taken if abs(tg - g) <= tol_deg and abs(tb - b) <= tol_deg)
        out.append(same + 1)
        taken.append((g, b))
    return out
