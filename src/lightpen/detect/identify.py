"""Which spot is which LED: identification from the target's geometry alone.

Works in any orientation of the target, with LEDs missing and extra spots (reflections, other
lights) present; on undistorted normalized points when a camera is given, on raw pixels
otherwise (lens distortion must then be small and the target planar).

Hypotheses (:mod:`lightpen.detect.hypotheses`): the previous frame's identities if given; for a
bar target (a line of at least 4 LEDs, like the paper's Table 1) cross-ratio matches along image
lines completed by two off-line LEDs; for other planar targets homographies from spot 4-tuples.

**Verification**, the same for every hypothesis: fit the pose (IPPE, or the previous frame's
pose for a seeded assignment, refined by :func:`lightpen.detect.posefit.refine_pose`, on
normalized points with a camera; a homography without one), keeping only views of the side the
LEDs face; re-assign every LED to the nearest spot within ``match_tol_px`` of its prediction;
refit; drop the largest residual while it exceeds ``max_residual_px``; repeat until stable.
Where the target file declares its layout's error (``led_std``), each tolerance also holds
what that error does to an LED's image at the fitted pose's depth (added in quadrature: 5
std for a residual, 5 sqrt(2) for a prediction, and so for the hypotheses' scores and the
line search's ``line_tol_px`` and ``match_tol_px``, there at the depth the spots' scale gives):
a real target is off its file by that much, and its images with it.

**Acceptance**: the best verified assignment (most LEDs, then smallest RMS) is reported only if

* every identity in it is over-determined: the assignment minus any one LED still determines
  the pose (homography without a camera), so each LED's position was predicted by the others
  and checked. A bar seen with a single LED off it fails this (a spot anywhere on the right
  perpendicular would fit that LED); so does the paper's bar without a camera (a homography has
  two more degrees of freedom than a pose);
* no other verified assignment with as many LEDs disagrees with it (else "ambiguous"); a
  free spot within an LED's re-assignment tolerance of its prediction whose fit in that LED's
  place passes the residual cap counts as one (a reflection beside an LED, within what the
  layout's error lets a prediction be off: the nearer of the two spots is chance there).

Otherwise the frame is rejected with the reason. A seeded assignment that passes both the
verification and the over-determination test is accepted without the search for rivals.

Two kinds of frame are accepted short of that test: a bar seen with one LED off it
(:mod:`lightpen.detect.one_off`: at least 5 bar LEDs, the off-line LED placed by its foot on
the bar, every pose flip that fits kept in ``Identification.poses``) and a 4-LED target with a
camera (all 4 seen, no rival). A rejected frame's reason names its cause where it can
(:mod:`lightpen.detect.diagnose`): a symmetry of the layout, the target seen from the side its
LEDs do not face, LEDs beyond the image border, a reflection beside an LED.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, replace
from functools import lru_cache

import cv2
import numpy as np

from ..camera import Camera
from ..pose import Pose, in_general_position, pnp_candidates
from ..target import Target
from ._jit import jit
from .diagnose import outside_image, symmetry_reason
from .hypotheses import (
    _FACING,
    MAX_BASIS_SPOTS,
    bar_hypotheses,
    bar_line_assignments,
    basis_hypotheses,
    facing_sign,
    greedy_assign,
    line_search_tolerances,
    target_layout,
)
from .one_off import MIN_BAR_LEDS, bar_lines_3d, rotation_angle_deg, start_poses
from .options import DetectOptions
from .posefit import ippe_poses, refine_pose

__all__ = ["Identification", "identify"]


@dataclass(frozen=True)
class Identification:
    """The LED identities of one frame.

    Parameters
    ----------
    index : ndarray of shape (N,)
        Spot index of each LED, -1 where the LED was not found (all -1 if rejected).
    points : ndarray of shape (N, 2)
        Raw pixel position of each LED, NaN where not found.
    rms_px, max_px : float
        RMS and largest reprojection residual of the fitted pose (or homography), px.
    pose : Pose or None
        target2camera pose (with a camera).
    reason : str or None
        Why the frame was rejected; None if it was identified.
    seeded : bool
        Accepted from the previous frame's identities.
    poses : tuple of Pose
        Every pose that fits the identities, ``pose`` first: two for a bar seen with one LED off
        it when both flips fit (:mod:`lightpen.detect.one_off`; the calibration's pivot
        constraint or the next frames decide), else ``pose`` alone (empty without a pose).
    note : str or None
        What an accepted frame's user should know (e.g. the pose flip left open).
    """

    index: np.ndarray
    points: np.ndarray
    rms_px: float = float("nan")
    max_px: float = float("nan")
    pose: Pose | None = None
    reason: str | None = None
    seeded: bool = False
    poses: tuple = ()
    note: str | None = None

    @property
    def flip(self) -> bool:
        """The pose has two solutions that fit (see ``poses``)."""
        return len(self.poses) > 1

    @property
    def ok(self) -> bool:
        return self.reason is None

    @property
    def n_found(self) -> int:
        return int(np.count_nonzero(self.index >= 0))


class _Geometry:
    """The model fitted during verification, in identification coordinates."""

    def __init__(self, target: Target, camera: Camera | None, options: DetectOptions):
        self.leds = target.leds
        self.n = target.n_leds
        self.planar = target.is_planar
        self.camera = camera
        self.scale = camera.pixel_scale() if camera is not None else 1.0
        self.match_tol = options.match_tol_px / self.scale
        self.max_res = options.max_residual_px / self.scale
        self.line_tol = options.line_tol_px / self.scale
        self.facing = options.facing
        self._key = (self.leds.tobytes(), camera is None)
        self._obj = np.ascontiguousarray(self.leds, dtype=np.float64).reshape(-1, 1, 3)
        self._bits = np.left_shift(1, np.arange(self.n, dtype=np.int64))
        self.layout = target_layout(target)
        self._distorted = camera is not None and camera.has_distortion
        self._leds = np.ascontiguousarray(self.leds, dtype=np.float64)
        self._facing = _FACING[options.facing]
        self.layout_std = layout_std_mm(target)
        self.hyp_sig = _PREDICTION_K * self.layout_std
        self.line_sig = (_RESIDUAL_K * self.layout_std, _PREDICTION_K * self.layout_std)

    def layout_part(self, idx, pts, pose: Pose | None) -> float:
        """The image displacement std, in identification units, that the target file's
        declared layout error (:func:`layout_std_mm`) gives an LED of the model fitted to LEDs
        ``idx`` seen at ``pts`` (K, 2); 0 if the file declares none.

        With a pose: the layout std over the nearest LED's depth, but at most twice the
        spots' scale (their spread over the LEDs', per mm: an LED's image moves by at most
        that per mm of its displacement, less the view's foreshortening, a factor of 2 at 60
        deg), so that a wrong pose with an LED next to the camera cannot widen the tolerances
        beyond what the spots show. Without one: the layout std times the spots' scale."""
        if self.layout_std == 0.0:
            return 0.0
        scale = _spread_ratio(pts, self.leds[idx, :2])
        if pose is None:
            return self.layout_std * scale
        depth = float(np.min(self._leds @ pose.R[2] + pose.t[2]))
        near = 1.0 / depth if depth > 0 else math.inf
        return self.layout_std * min(near, 2.0 * scale)

    def normalize(self, P: np.ndarray) -> np.ndarray:
        """Spots ``P`` (M, 2), raw pixels (M >= 1), in identification coordinates: the
        camera's normalized image coordinates (:meth:`lightpen.camera.Camera.normalize`, its
        formula without distortion written out here: a frame's identification is a few hundred
        microseconds, of which the general method's checks took about 10), or ``P`` itself."""
        if self.camera is None:
            return P
        if self._distorted:
            return self.camera.normalize(P)
        K = self.camera.camera_matrix
        out = np.empty((len(P), 2))
        out[:, 1] = (P[:, 1] - K[1, 2]) / K[1, 1]
        out[:, 0] = (P[:, 0] - K[0, 2] - K[0, 1] * out[:, 1]) / K[0, 0]
        return out

    def determined(self, idx) -> bool:
        """The LEDs ``idx`` determine the model (pose with a camera, homography without)."""
        return self._determined(int(self._bits[idx].sum()))

    def _determined(self, mask: int) -> bool:
        key = self._key + (mask,)
        if key not in _DETERMINED:
            idx = [k for k in range(self.n) if mask >> k & 1]
            if len(idx) < 4:
                _DETERMINED[key] = False
            elif self.camera is None:
                _DETERMINED[key] = in_general_position(self.leds[idx, :2])
            else:
                X = self.leds[idx]
                sv = np.linalg.svd(X - X.mean(axis=0), compute_uv=False)
                _DETERMINED[key] = bool(sv[1] > 1e-6 * max(sv[0], 1e-12))
        return _DETERMINED[key]

    @property
    def min_leds(self) -> int:
        """Fewest LEDs whose fit checks ``_MIN_CHECKS`` image coordinates beyond the model's
        own degrees of freedom (a pose: 6; a homography: 8)."""
        dof = 8 if self.camera is None else 6
        return -(-(dof + _MIN_CHECKS) // 2)

    def redundant(self, idx) -> bool:
        """Every LED of ``idx`` is over-determined: ``idx`` minus any one still determines, and
        there are at least :attr:`min_leds` of them."""
        mask = int(self._bits[idx].sum())
        key = self._key + (mask, "redundant")
        if key not in _DETERMINED:
            bits = [1 << k for k in range(self.n) if mask >> k & 1]
            _DETERMINED[key] = len(bits) >= self.min_leds and all(
                self._determined(mask ^ b) for b in bits
            )
        return _DETERMINED[key]

    def predict(self, idx, pts, refine: bool = False, start: Pose | None = None):
        """Fit to LEDs ``idx`` seen at ``pts`` (K, 2): (predicted points of all LEDs (N, 2),
        pose or None), or (None, None) if no valid model fits.

        With a camera and a planar target, ``start`` (a nearby pose, e.g. the last frame's)
        is refined by Levenberg-Marquardt instead of solving afresh by IPPE.
        """
        idx = np.asarray(idx, dtype=int)
        if self.camera is None:
            H, _ = cv2.findHomography(self.leds[idx, :2], pts, 0)
            if H is None or not np.all(np.isfinite(H)):
                return None, None
            p = np.column_stack([self.leds[:, :2], np.ones(self.n)]) @ H.T
            sign = np.sign(p[0, 2])
            if not np.all(p[:, 2] * sign > 0):
                return None, None
            if not facing_sign(sign * np.linalg.det(H), self.facing):
                return None, None
            return p[:, :2] / p[:, 2:3], None
        poses: Iterable[Pose]
        if not self.planar:
            poses = pnp_candidates(self.leds[idx], pts)
        elif start is not None:
            poses = _refined(self._obj[idx], pts, start)
        else:
            poses = _ippe(self._obj[idx], pts, refine)
        for pose in poses:
            pred, ok = _projected(
                self._leds, np.ascontiguousarray(pose.R, dtype=np.float64),
                np.ascontiguousarray(pose.t, dtype=np.float64).reshape(3), self._facing,
            )  # fmt: skip
            if ok:
                return pred, pose
        return None, None


@jit
def _projected(leds, R, t, facing):
    """The LEDs (N, 3) seen in the pose R (3, 3), t (3,): their normalized image points
    (N, 2), and whether the pose is valid: every LED in front of the camera and the target
    seen from the side its LEDs face (``facing``: 0 any, 1 +z, -1 -z; the sign of
    :func:`~lightpen.detect.hypotheses.facing_sign`'s Jacobian at the LEDs' centroid, r3 . P).
    Compiled: as NumPy steps on 8 points, half a dozen calls cost more to set up than to
    run, once per hypothesis verified."""
    n = leds.shape[0]
    out = np.empty((n, 2))
    front = True
    sx = sy = sz = 0.0
    for i in range(n):
        a, b, c = leds[i, 0], leds[i, 1], leds[i, 2]
        X = R[0, 0] * a + R[0, 1] * b + R[0, 2] * c + t[0]
        Y = R[1, 0] * a + R[1, 1] * b + R[1, 2] * c + t[1]
        Z = R[2, 0] * a + R[2, 1] * b + R[2, 2] * c + t[2]
        front = front and Z > 0
        sx, sy, sz = sx + X, sy + Y, sz + Z
        out[i, 0], out[i, 1] = X / Z, Y / Z
    jac = R[0, 2] * sx + R[1, 2] * sy + R[2, 2] * sz
    faces = facing == 0 or (jac < 0 if facing > 0 else jac > 0)
    return out, front and faces


@jit
def _residuals(pred, Q, assign):
    """Squared residuals of the LEDs assigned (``assign`` (N,) >= 0) between their predictions
    pred (N, 2) and their spots Q (M, 2): (the LED of the largest, the first one on a tie
    (NaN counts as largest), that residual, their sum, how many)."""
    worst, big, total, k = -1, -1.0, 0.0, 0
    for i in range(len(assign)):
        j = assign[i]
        if j < 0:
            continue
        dx, dy = pred[i, 0] - Q[j, 0], pred[i, 1] - Q[j, 1]
        r2 = dx * dx + dy * dy
        total += r2
        k += 1
        if worst < 0 or (big == big and (r2 > big or r2 != r2)):
            worst, big = i, r2
    return worst, big, total, k


_GEOMETRIES: list = []  # the last few (target, camera, options, key, geometry), newest last


def _geometry(target: Target, camera: Camera | None, options: DetectOptions) -> _Geometry:
    """The verification model of ``target`` seen by ``camera``, reused for the same objects
    (held here, so their identities stay theirs) while their arrays are unchanged."""
    key = target.leds.tobytes()
    if camera is not None:
        key += camera.camera_matrix.tobytes() + camera.dist_coeffs.tobytes()
    for t, c, o, k, geo in reversed(_GEOMETRIES):
        if t is target and c is camera and o is options and k == key:
            return geo
    geo = _Geometry(target, camera, options)
    _GEOMETRIES.append((target, camera, options, key, geo))
    del _GEOMETRIES[:-4]
    return geo


def _ippe(obj, xn, refine: bool = False) -> Iterator[Pose]:
    """IPPE's two solutions for LEDs ``obj`` (K, 1, 3) seen at ``xn`` (K, 2), best first
    (:func:`lightpen.detect.posefit.ippe_poses`); with ``refine`` the best one refined
    (:func:`lightpen.detect.posefit.refine_pose`). Each pose's ``rms`` is left NaN: the
    caller measures the residuals it needs. Made one by one (the second only if the caller
    asks for it: the first is the one kept but for an invalid first pose)."""
    R, t, ok = ippe_poses(obj, xn, refine)
    if ok:
        yield Pose(R[0], t[0])
        yield Pose(R[1], t[1])


def _refined(obj, xn, start: Pose) -> list[Pose]:
    """``start`` refined on LEDs ``obj`` (K, 1, 3) seen at ``xn`` (K, 2), as :func:`_ippe`."""
    fit = refine_pose(obj.reshape(-1, 3), xn, start.R, start.t)
    return [] if fit is None else [Pose(fit[0], fit[1])]


# A fit of K LEDs checks 2 K image coordinates less the model's degrees of freedom. With 2 (a
# homography through 5 LEDs), a spot among the many assignments the search tries can land
# within the residual cap by chance: benchmarks/identify_stress.py gave wrong identities that
# way without a camera; with 4 or more (a pose through 5, a homography through 6) none.
_MIN_CHECKS = 4
_DETERMINED: dict = {}

# The tolerances' part from the target file's declared layout error (led_std, mm), in units of
# the image displacement std it gives an LED (led_std over its depth, per image coordinate),
# added in quadrature to the options' match_tol_px and max_residual_px (centring and the
# hypotheses' own error). An LED predicted from a fit of the others is off its spot by at most
# sqrt(1 + h) <= sqrt(2) of that std (h <= 1 its leverage in the fit); a fitted LED's residual
# by sqrt(1 - h) <= 1 of it, and the largest of 8 LEDs' 2D residuals exceeds 5 std with a
# chance of 8 exp(-25 / 2) = 3e-5 a frame. The line search, before any pose
# (:func:`lightpen.detect.hypotheses.line_search_tolerances`), takes a bar LED's distance
# across the line fitted to the bar's spots as a residual (5 std) and its place along the line
# from the 1D map through three others as a prediction (5 sqrt(2) std).
_PREDICTION_K = 5.0 * math.sqrt(2.0)
_RESIDUAL_K = 5.0


def _spread_ratio(pts: np.ndarray, xy: np.ndarray) -> float:
    """RMS distance of the points ``pts`` (K, 2) from their centroid over that of the LEDs
    ``xy`` (K, 2), mm: the image's scale per mm of the target, foreshortened (inf if the LEDs
    coincide)."""
    image = np.sqrt(np.mean(np.sum((pts - pts.mean(axis=0)) ** 2, axis=1)))
    target = np.sqrt(np.mean(np.sum((xy - xy.mean(axis=0)) ** 2, axis=1)))
    return float(image / target) if target > 0 else math.inf


def layout_std_mm(target: Target) -> float:
    """The largest finite standard uncertainty of the target file's LED coordinates
    (``led_std``), mm; 0 if the file declares none (coordinates not determined, ``inf``, are
    left out: identification then rests on the others' tolerance)."""
    if target.led_std is None:
        return 0.0
    finite = target.led_std[np.isfinite(target.led_std)]
    return float(finite.max()) if finite.size else 0.0


@dataclass(frozen=True)
class _Verified:
    assign: np.ndarray
    rms: float
    max: float
    pose: Pose | None

    @property
    def count(self) -> int:
        return int(np.count_nonzero(self.assign >= 0))


def _verify(
    geo: _Geometry, assign: np.ndarray, Q: np.ndarray, start: Pose | None = None
) -> _Verified | None:
    """Fit, re-assign to the predictions, refit, drop large residuals (see the module notes).

    ``start``: a pose near the answer (the last frame's), refined instead of solved afresh.
    """
    assign = assign.copy()
    fit = None  # (assignment, predictions, pose) of the last fit
    for _ in range(4):
        idx = (assign >= 0).nonzero()[0]
        if not geo.determined(idx):
            return None
        pred, pose = geo.predict(idx, Q[assign[idx]], refine=True, start=start)
        if pred is None:
            return None
        fit = (assign, pred, pose)
        sig = geo.layout_part(idx, Q[assign[idx]], pose)
        new = greedy_assign(pred, Q, math.hypot(geo.match_tol, _PREDICTION_K * sig))
        if (new == assign).all():
            break
        assign = new
    for _ in range(geo.n):
        idx = (assign >= 0).nonzero()[0]
        if fit is None or fit[0] is not assign:
            if not geo.determined(idx):
                return None
            pred, pose = geo.predict(idx, Q[assign[idx]], refine=True, start=start)
            if pred is None:
                return None
        else:
            _, pred, pose = fit
        fit = None
        passed, worst = _capped(geo, assign, Q, idx, pred, pose)
        if passed is not None:
            return passed
        assign = assign.copy()
        assign[worst] = -1
    return None


def _capped(geo: _Geometry, assign, Q, idx, pred, pose) -> tuple[_Verified | None, int]:
    """The fit of the LEDs ``idx`` assigned (``assign``) whose predictions are ``pred``
    (N, 2): (verified if every residual is within the cap, else None; the LED of the
    largest)."""
    worst, r2, total, k = _residuals(pred, Q, assign)
    cap = geo.max_res**2 + (_RESIDUAL_K * geo.layout_part(idx, Q[assign[idx]], pose)) ** 2
    if not r2 <= cap:
        return None, worst
    r = math.sqrt(r2)
    rms = math.sqrt(total / k)
    if pose is not None:
        pose = Pose(pose.R, pose.t, rms)
    return _Verified(assign, rms * geo.scale, r * geo.scale, pose), worst


def _conflict(a: np.ndarray, b: np.ndarray) -> bool:
    """Two assignments disagree: an LED on different spots, or a spot on different LEDs."""
    both = (a >= 0) & (b >= 0)
    if np.any(a[both] != b[both]):
        return True
    owner = {int(s): i for i, s in enumerate(a) if s >= 0}
    return any(owner.get(int(s), i) != i for i, s in enumerate(b) if s >= 0)


def _not_redundant(geo: _Geometry, v: _Verified) -> str:
    if geo.n == 4:
        if geo.camera is None:
            return (
                "a 4-LED target cannot be identified without a camera file: a homography maps "
                "any 4 spots onto any 4 LEDs, so nothing checks the identities (give the camera)"
            )
        return f"{v.count} LEDs fit: a 4-LED target is identified only with all 4 seen"
    if v.count < geo.min_leds:
        return (
            f"{v.count} LEDs fit, too few to check each identity against the others "
            f"({geo.min_leds} needed"
            + (" without a camera file: give the camera)" if geo.camera is None else ")")
        )
    if geo.camera is None:
        return (
            f"{v.count} LEDs fit, but without a camera file a homography cannot check every "
            "identity of this target (give the camera)"
        )
    return (
        f"{v.count} LEDs fit, but not every identity is over-determined by the others "
        "(e.g. only one LED off the bar is seen)"
    )


def _search(geo: _Geometry, hyps, Q: np.ndarray) -> dict[bytes, _Verified]:
    """Verify the hypotheses (count, assignment), most LEDs first; those that agree with an
    assignment already verified are skipped (they would verify to the same), and the search
    stops once a hypothesis' count is below what re-assignment can lift to the best verified
    count."""
    verified: dict[bytes, _Verified] = {}
    tried = set()
    best_count = 0
    for count, start in hyps:
        if count + 1 < best_count:
            break
        key = start.tobytes()
        if key in tried or any(not _conflict(start, w.assign) for w in verified.values()):
            continue
        tried.add(key)
        v = _verify(geo, start, Q)
        if v is not None:
            verified.setdefault(v.assign.tobytes(), v)
            best_count = max(best_count, v.count)
    return verified


def identify(
    spots_xy: np.ndarray,
    target: Target,
    camera: Camera | None = None,
    options: DetectOptions | None = None,
    seed: np.ndarray | None = None,
    seed_pose: Pose | None = None,
    search: bool = True,
    frame_size: tuple[int, int] | None = None,
    diagnose: bool = True,
) -> Identification:
    """Assign spots to the target's LEDs.

    Parameters
    ----------
    spots_xy : ndarray of shape (M, 2)
        Spot centres, raw pixels.
    target : Target
        Its LEDs face the target's +z side unless ``options.facing`` says otherwise.
    camera : Camera, optional
        Identification then works on undistorted normalized points and fits a full pose.
    options : DetectOptions, optional
    seed : ndarray of shape (N, 2), optional
        The previous frame's LED points (or their prediction for this frame), px (NaN where
        unseen).
    seed_pose : Pose, optional
        The previous frame's target2camera pose: with a camera and a planar target, the seeded
        assignment's pose is refined from it instead of solved afresh (verified as strictly).
    search : bool
        Without a seed, or if it does not verify, search the spots afresh (default); False:
        reject the frame at once (tracking, which then searches the whole frame afresh).
    frame_size : (width, height), optional
        The image's size (default: the camera's): a rejected frame's reason names the LEDs
        that a fitting model puts outside it or on its border.
    diagnose : bool
        A rejected frame is also tried as seen from the side its LEDs do not face, to say so
        (default); False: not (the cost of a second search on rejected frames).

    Returns
    -------
    Identification
        ``reason`` is None if the frame was identified.
    """
    options = options or DetectOptions()
    P = np.asarray(spots_xy, dtype=np.float64).reshape(-1, 2)
    n = target.n_leds

    def rejected(reason: str) -> Identification:
        return Identification(np.full(n, -1), np.full((n, 2), np.nan), reason=reason)

    if len(P) == 0:
        return rejected("no LED-like spots found")
    if len(P) < 4:
        return rejected(f"only {len(P)} LED-like spots found, at least 4 needed")
    geo = _geometry(target, camera, options)
    if camera is None and not geo.planar:
        return rejected("a non-planar target needs a camera file to be identified")
    if camera is None and geo.n == 4:
        return rejected(_not_redundant(geo, _Verified(np.full(4, -1), math.nan, math.nan, None)))
    Q = geo.normalize(P)

    def accepted(v: _Verified, seeded: bool, poses=None, note=None) -> Identification:
        pts = np.full((n, 2), np.nan)
        found = v.assign >= 0
        pts[found] = P[v.assign[found]]
        poses = tuple(poses) if poses else ((v.pose,) if v.pose is not None else ())
        return Identification(v.assign.copy(), pts, v.rms, v.max, v.pose, None, seeded, poses, note)

    if seed is not None and options.seed:
        s = np.asarray(seed, dtype=np.float64).reshape(n, 2)
        start = greedy_assign(s, P, options.track_radius_px)  # NaN seeds: -1
        if (start >= 0).sum() >= 4:
            v = _verify(geo, start, Q, seed_pose if camera is not None else None)
            if v is not None and geo.redundant((v.assign >= 0).nonzero()[0]):
                return accepted(v, True)
    if not search:
        return rejected("the last frame's identities do not fit")

    layout = geo.layout
    searched = _searched(geo, target, Q, camera)
    if isinstance(searched, str):
        return rejected(searched)
    bar_target, hyps, verified, none = searched
    reason, model = _decide(geo, hyps, verified, none, Q)
    # An accepted fit that leaves bar LEDs out while spots are left over is checked against
    # the fits with one LED off the bar: a wrong spot taken for an LED off the bar (a merged
    # blob) can pull the others' predictions off, where dropping it fits more LEDs.
    gap = (
        reason is None and bar_target and camera is not None
        and bool(np.any(model.assign[layout.line] < 0)) and model.count < len(Q)
    )  # fmt: skip
    if reason is None and not gap:
        return accepted(model, False)
    if bar_target and camera is not None and (gap or not reason.startswith("ambiguous")):
        # (An ambiguity among fits with both LEDs off the bar stays one.)
        found, near = _one_off(geo, Q, seed_pose)
        if gap and not (isinstance(found, tuple) and found[0].count > model.count):
            if isinstance(found, str):
                return rejected(found)  # a rival with as many LEDs or more
            return accepted(model, False)
        if isinstance(found, tuple) and np.count_nonzero(found[0].assign[layout.off] >= 0) > 1:
            return accepted(found[0], False)  # every identity over-determined (see _one_off)
        if isinstance(found, tuple):
            v, poses = found
            note = (
                f"one LED off the bar (LED {int(layout.off[v.assign[layout.off] >= 0][0]) + 1}):"
                + (
                    f" {len(poses)} pose flips fit (rms "
                    + ", ".join(f"{p.rms * geo.scale:.2f}" for p in poses)
                    + " px), left to the pivot constraint or the next frames"
                    if len(poses) > 1
                    else " one pose flip fits"
                )
            )
            return accepted(v, False, poses, note)
        if found is not None:
            reason = found
        elif model is None and near is not None:
            # Fewer bar LEDs than an identification needs: the fit that comes nearest still
            # tells what is missing (e.g. LEDs beyond the image border).
            model = near
            k = int(layout.off[model.assign[layout.off] >= 0][0]) + 1
            on_bar = int(np.count_nonzero(model.assign[layout.line] >= 0))
            reason = (
                f"{on_bar} of the bar's LEDs and LED {k} off it fit: with one LED off the "
                f"bar, {MIN_BAR_LEDS} bar LEDs are needed to check every identity"
            )
    reason = _explained(reason, model, P, Q, geo, target, camera, options, frame_size, diagnose)
    return rejected(reason)


def _searched(geo: _Geometry, target: Target, Q: np.ndarray, camera: Camera | None):
    """The hypotheses of the spots ``Q`` (normalized) and their verifications: (bar target,
    hypotheses, verified, the reason if none fits), or the reason the spots are not searched."""
    layout = geo.layout
    bar_target = layout.line.size >= 4 and layout.off.size >= 2 and geo.planar
    if bar_target:
        # First with the shortcut for whole lines (every LED seen: the common case); searched
        # again in full unless that verifies an assignment of every LED (any rival of one
        # assigns the whole bar too, so the shortcut proposes it as well).
        hyps, bar, shortcut = bar_hypotheses(
            target.leds,
            layout,
            Q,
            geo.line_tol,
            geo.match_tol,
            geo.facing,
            whole_lines=True,
            sig=geo.hyp_sig,
            line_sig=geo.line_sig,
        )
        verified = _search(geo, hyps, Q)
        if shortcut and not any(v.count == target.n_leds for v in verified.values()):
            hyps, bar, _ = bar_hypotheses(
                target.leds, layout, Q, geo.line_tol, geo.match_tol, geo.facing,
                sig=geo.hyp_sig, line_sig=geo.line_sig,
            )  # fmt: skip
            verified = _search(geo, hyps, Q)
        if bar:
            none = (
                f"found {bar} of the bar's {layout.line.size} LEDs on a line, but not two "
                "LEDs off it that fit"
            )
        else:
            none = "no line of at least 4 spots matches the spacing of the target's bar"
    else:
        if len(Q) > MAX_BASIS_SPOTS:
            return (
                f"{len(Q)} LED-like spots: too many to search for a target without a line of 4 "
                f"LEDs (at most {MAX_BASIS_SPOTS}; M^4 spot quadruples)"
            )
        hyps = basis_hypotheses(
            target.leds,
            layout,
            Q,
            geo.match_tol,
            geo.facing,
            calibrated=camera is not None,
            sig=geo.hyp_sig,
        )
        none = "no arrangement of the spots fits the target's geometry"
        verified = _search(geo, hyps, Q)
    return bar_target, hyps, _with_near_rivals(geo, verified, Q), none


def _with_near_rivals(geo: _Geometry, verified: dict, Q: np.ndarray) -> dict:
    """``verified`` (assignment bytes: :class:`_Verified`) and the assignments that give one
    LED of a best one (the most LEDs) a free spot within that LED's re-assignment tolerance
    of its prediction instead, where their fit (started from the best one's pose) passes the
    residual cap as it is.

    A reflection beside an LED, within what the layout's error lets a prediction be off: the
    hypotheses (a whole line's, above all) are each re-assigned to the spots nearest their
    predictions, and the nearest of two spots within the tolerance is chance there (at a
    0.5 mm layout error on the paper's bar at 1900 mm, a reflection 2.4 px beside LED 3 was
    taken for it); where both fit, the frame is ambiguous."""
    if not verified:
        return verified
    top = max(v.count for v in verified.values())
    out = dict(verified)
    for v in [v for v in verified.values() if v.count == top]:
        if v.count == len(Q):
            continue  # no free spot
        idx = (v.assign >= 0).nonzero()[0]
        if v.pose is not None:
            pred, _ = _projected(
                geo._leds, np.ascontiguousarray(v.pose.R, dtype=np.float64),
                np.ascontiguousarray(v.pose.t, dtype=np.float64).reshape(3), 0,
            )  # fmt: skip
        else:
            pred, _ = geo.predict(idx, Q[v.assign[idx]])
            if pred is None:
                continue
        tol = math.hypot(
            geo.match_tol, _PREDICTION_K * geo.layout_part(idx, Q[v.assign[idx]], v.pose)
        )
        for i, j in _near_pairs(pred, Q, v.assign, tol * tol).tolist():
            swapped = v.assign.copy()
            swapped[i] = j
            fit, pose = geo.predict(idx, Q[swapped[idx]], refine=True, start=v.pose)
            if fit is None:
                continue
            w, _ = _capped(geo, swapped, Q, idx, fit, pose)
            if w is not None:
                out.setdefault(swapped.tobytes(), w)
    return out


@jit
def _near_pairs(pred, Q, assign, tol2):
    """The pairs (K, 2) of an LED assigned (``assign`` (N,): its spot, or -1) and a free spot
    of Q (M, 2) (no LED's) within sqrt(``tol2``) of the LED's prediction pred (N, 2),
    compiled: once per frame with a spot left over (a reflection), as NumPy steps its few
    dozen distances cost more to set up than to compute."""
    n, m = assign.shape[0], Q.shape[0]
    used = np.zeros(m, np.bool_)
    for i in range(n):
        if assign[i] >= 0:
            used[assign[i]] = True
    out = np.empty((n * m, 2), np.int64)
    k = 0
    for j in range(m):
        if used[j]:
            continue
        for i in range(n):
            if assign[i] < 0:
                continue
            du, dv = pred[i, 0] - Q[j, 0], pred[i, 1] - Q[j, 1]
            if du * du + dv * dv <= tol2:
                out[k, 0], out[k, 1] = i, j
                k += 1
    return out[:k]


def _explained(
    reason: str,
    model,
    P,
    Q,
    geo: _Geometry,
    target: Target,
    camera: Camera | None,
    options: DetectOptions,
    frame_size,
    diagnose: bool,
) -> str:
    """A rejected frame's reason with what explains it: the target seen from its other side
    (with ``diagnose``), the LEDs of the nearest fit outside the image."""
    if diagnose and options.facing != "any" and model is None and "ambiguous" not in reason:
        # Nothing fitted as the LEDs face: seen from their back, does the target fit?
        other = "-z" if options.facing == "+z" else "+z"
        flipped = identify(P, target, camera, _facing(options, other), diagnose=False)
        if flipped.ok:
            return (
                f"the spots fit the target seen from its {other} side, but its LEDs face "
                f"{options.facing} (lightpen's convention: +z points from the LEDs to the "
                "camera); if the target file is right about the LEDs, flip its z axis (or "
                f"detect with facing {other})"
            )
    size = frame_size or ((camera.width, camera.height) if camera is not None else None)
    if model is not None and size is not None:
        clipped = _clipped(geo, model, Q, camera, size)
        if clipped:
            reason += (
                f"; LED{'s' if len(clipped) > 1 else ''} {', '.join(map(str, clipped))} "
                "of the fit that came nearest fall outside the image or on its border "
                "(clipped)"
            )
    return reason


@lru_cache(maxsize=8)
def _facing(options: DetectOptions, facing: str) -> DetectOptions:
    """``options`` facing the other way, the same object for equal options (so that its
    verification model is reused, see :func:`_geometry`)."""
    return replace(options, facing=facing)


def _clipped(geo: _Geometry, v: _Verified, Q, camera: Camera | None, size) -> list[int]:
    """LED numbers (1-based) missing from ``v`` that its model puts outside the image."""
    missing = (v.assign < 0).nonzero()[0]
    if len(missing) == 0:
        return []
    if v.pose is not None and camera is not None:
        X = v.pose.apply(geo.leds[missing])
        ahead = X[:, 2] > 0
        px = np.full((len(missing), 2), np.nan)
        if ahead.any():
            px[ahead] = camera.project(X[ahead])
        out = set(missing[~ahead].tolist())
    else:
        idx = (v.assign >= 0).nonzero()[0]
        pred, _ = geo.predict(idx, Q[v.assign[idx]])
        if pred is None:
            return []
        px = pred[missing]
        out = set()
    out |= set(missing[outside_image(px, size)].tolist())
    return [i + 1 for i in sorted(out)]


def _decide(geo: _Geometry, hyps, verified: dict, none: str, Q: np.ndarray):
    """(None, the accepted assignment) or (the reason the search gave none, the assignment
    that fitted best, if any: its model tells which LEDs the image may have clipped)."""
    if not hyps:
        return none, None
    if not verified:
        return none + " (no assignment passes the reprojection check)", None
    ranked = sorted(verified.values(), key=lambda v: (-v.count, v.rms))
    best = ranked[0]
    for other in ranked[1:]:
        if other.count == best.count and _conflict(best.assign, other.assign):
            why = (
                f"ambiguous: two different assignments of {best.count} LEDs fit the target "
                f"(rms {best.rms:.2f} and {other.rms:.2f} px)"
            )
            spot_led = {int(sp): j for j, sp in enumerate(other.assign) if sp >= 0}
            perm = {i: spot_led[int(sp)] for i, sp in enumerate(best.assign) if sp in spot_led}
            sym = symmetry_reason(geo.leds, perm, geo.facing != "any", geo.camera is not None)
            if sym:
                return why + ": " + sym, None
            moved = np.flatnonzero((best.assign != other.assign) & (best.assign >= 0))
            if len(moved) == 1 and other.assign[moved[0]] >= 0:
                i = int(moved[0])
                gap = float(np.hypot(*(Q[best.assign[i]] - Q[other.assign[i]]))) * geo.scale
                why += (
                    f": LED {i + 1} could be either of two spots {gap:.1f} px apart (a "
                    "reflection beside it?), and the other LEDs cannot tell which"
                )
            return why, None
    idx = (best.assign >= 0).nonzero()[0]
    if geo.redundant(idx):
        return None, best
    if geo.camera is not None and geo.n == 4 and len(idx) == 4:
        # A 4-LED target: a pose through 4 LEDs checks 2 image coordinates, which single out
        # one assignment where the layout has no symmetry and perspective is strong enough
        # (no rival above fitted as well).
        return None, best
    return _not_redundant(geo, best), best


def _one_off(geo: _Geometry, Q: np.ndarray, seed_pose: Pose | None):
    """A bar seen with one LED off it (:mod:`lightpen.detect.one_off`).

    Returns (found, near): ``found`` is (the verified assignment, its poses best first), a
    reason if spots fit but not unambiguously, or None if no fit has :data:`MIN_BAR_LEDS` bar
    LEDs; ``near``, when ``found`` is None, the best fit with 4 bar LEDs (not an
    identification: what it predicts tells a rejected frame's reason), else None. The fits
    ranked include those that take in more than one LED off the bar (every identity
    over-determined) that the usual search did not propose: the best of all is ``found``."""
    min_bar = 4
    layout = geo.layout
    across, along = line_search_tolerances(
        Q, geo.leds[:, :2], geo.line_tol, geo.match_tol, geo.line_sig
    )
    counts, on_line = bar_line_assignments(layout, Q, across, along)
    fits: dict[bytes, tuple[_Verified, list]] = {}
    if len(counts) == 0:
        return None, None
    # The lines that hold (nearly) the most bar LEDs: a shorter match is part of one of them
    # or a shifted match that cannot win.
    for a in on_line[counts >= max(min_bar, int(counts[0]) - 1)][:8]:
        found = a >= 0
        free = np.setdiff1d(np.arange(len(Q)), a[found])
        if len(free) == 0:
            continue
        for A, d in bar_lines_3d(layout.s[found], Q[a[found]]):
            for o in layout.off.tolist():
                R, t, spot, miss = start_poses(geo.leds, layout.line, A, d, o, Q[free])
                for k in np.flatnonzero(miss <= 10.0 * geo.match_tol).tolist():
                    p = int(free[spot[k]])
                    assign = np.full(geo.n, -1)
                    assign[layout.line] = a
                    assign[o] = p
                    v = _verify(geo, assign, Q, Pose(R[k], t[k]))
                    if v is None or v.pose is None:
                        continue
                    on_bar = int(np.count_nonzero(v.assign[layout.line] >= 0))
                    off = int(np.count_nonzero(v.assign[layout.off] >= 0))
                    if on_bar < min_bar or v.assign[o] < 0:
                        continue
                    if off > 1 and not geo.redundant((v.assign >= 0).nonzero()[0]):
                        continue
                    # (A fit with more LEDs off the bar, which the usual search did not
                    # propose, stays a rival: a bar shifted by one LED with a reflection
                    # taken for an LED off it must not win over it.)
                    entry = fits.setdefault(v.assign.tobytes(), (v, []))
                    if all(rotation_angle_deg(v.pose, q) > 0.5 for q in entry[1]):
                        entry[1].append(v.pose)
    enough = {
        k: e for k, e in fits.items()
        if np.count_nonzero(e[0].assign[layout.line] >= 0) >= MIN_BAR_LEDS
    }  # fmt: skip
    if not enough:
        ranked = sorted(fits.values(), key=lambda e: (-e[0].count, e[0].rms))
        return None, (ranked[0][0] if ranked else None)
    return _one_off_best(geo, Q, list(enough.values()), seed_pose), None


def _one_off_ambiguous(geo: _Geometry, Q: np.ndarray, best: _Verified, other: _Verified) -> str:
    """Why two fits of a bar seen with one LED off it, ``best`` and ``other``, leave the
    frame ambiguous: the LED of two spots where that is all they differ in, else the LEDs off
    the bar that either takes."""
    head = "ambiguous: with one LED off the bar seen, "
    rms = f"rms {best.rms:.2f} and {other.rms:.2f} px"
    moved = np.flatnonzero(best.assign != other.assign)
    if len(moved) == 1 and best.assign[moved[0]] >= 0 and other.assign[moved[0]] >= 0:
        i = int(moved[0])
        gap = float(np.hypot(*(Q[best.assign[i]] - Q[other.assign[i]]))) * geo.scale
        return (
            head + f"LED {i + 1} could be either of two spots {gap:.1f} px apart (a reflection "
            f"beside it?; {rms})"
        )
    off = geo.layout.off
    names = sorted({int(i) + 1 for i in off if best.assign[i] >= 0}
                   | {int(i) + 1 for i in off if other.assign[i] >= 0})  # fmt: skip
    return head + "two assignments fit (LED " + " or ".join(str(k) for k in names) + f"; {rms})"


def _one_off_best(geo: _Geometry, Q: np.ndarray, fits: list, seed_pose: Pose | None):
    """The best of the one-off search's ``fits`` ((verified, poses) each, as
    :func:`_one_off`'s ``found``), or the reason it is ambiguous: a rival of as many LEDs
    among them, or a free spot that fits in place of one of its LEDs
    (:func:`_with_near_rivals`)."""
    ranked = sorted(fits, key=lambda e: (-e[0].count, e[0].rms))
    best, poses = ranked[0]
    rivals = [other for other, _ in ranked[1:] if other.count == best.count]
    rivals += list(_with_near_rivals(geo, {best.assign.tobytes(): best}, Q).values())
    for other in rivals:
        if _conflict(best.assign, other.assign):
            return _one_off_ambiguous(geo, Q, best, other)
    if seed_pose is not None:
        poses.sort(key=lambda q: rotation_angle_deg(q, seed_pose))
    else:
        poses.sort(key=lambda q: q.rms)
    best = _Verified(best.assign, best.rms, best.max, poses[0])
    return best, poses
