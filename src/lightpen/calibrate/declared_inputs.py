"""What the declared inputs add to the tip of a method without a joint fit: two-step, ref8, pivot.

A target file that declares ``led_std`` and a camera file that declares ``intrinsics_std`` say
how far the real pen may be from them. ml fits the layout with the images and propagates the
rest through its joint fit (:mod:`lightpen.model.budget`); the per-frame-pose methods have no
such fit, so their tip's share of each input is propagated here by GUM's law of propagation,
``J S J^T``, with J the method's own sensitivity, by finite differences of its own estimate:

- **LED layout**: a real LED off its file moves its image in every frame that sees it, by what
  the frame's pose (:func:`~lightpen.calibrate.pnp_pivot.frame_poses`) projects; each LED
  coordinate is moved so in the data, the method (which reads the file) responds. The heights
  count too (two-step and ref8 read only the file's plane, the images see the real one). A
  shift, turn or scale of the whole layout is the choice of the target frame, not an error of
  the file (as in :mod:`lightpen.model.budget`): projected out.
- **camera intrinsics**: fx, fy, cx, cy and the distortion coefficients of the camera file,
  moved one by one; the method rereads the frames with the moved camera.

The method's response (:data:`Response`) is its estimate redone on the moved inputs by one
Newton step of its own least squares from its estimate (:func:`least_squares_response`; for
pivot, of each frame's pose, then its linear pivot system solved again): exact to first
order, the order the law of propagation keeps, at the cost of a few evaluations of its
residuals per input.

The method's image-noise part is fitted from its per-frame pose fits' residuals, which hold
what the declared inputs cause too: counted again beside the inputs' own part, the total
would be too large (1.5-2 times on y over the paper's experiment). The response gives those
residuals too, so the image noise is refitted from the residuals outside the subspace the
inputs can cause (:func:`noise_share`), and the method's image-noise part is scaled by that.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from ..camera import Camera
from ..geometry import similarity_directions
from ..model.budget import (
    INTRINSIC_NAMES,
    Budget,
    BudgetItem,
    budget_details,
    std_words,
)
from ..model.prepare import PreparedFrame
from ..target import Target

__all__ = [
    "Response",
    "declared_budget",
    "declares_inputs",
    "least_squares_response",
    "noise_share",
    "with_declared_inputs",
]

Response = Callable[[Camera, list], tuple[np.ndarray, np.ndarray]]
"""``response(camera, prepared) -> (tip, residuals)``: the method's tip, ndarray of shape (3,),
from these frames (a list of :class:`~lightpen.model.prepare.PreparedFrame`) read with this
camera, and its per-frame pose fits' residuals, ndarray of shape (m,), stacked (in the units
of the image noise the method fits from them)."""

LED_STEP_MM = 1e-3
"""Forward-difference step of the layout, mm (a 0.005 px image move at 1900 mm: the response is
linear there to far better than the 1 % a std needs)."""

INTRINSIC_STEP = 0.1
"""Forward-difference step of an intrinsic parameter, in units of its declared std."""


def declares_inputs(camera: Camera, target: Target) -> bool:
    """Whether the files declare an input's std (``led_std`` or ``intrinsics_std``, > 0)."""
    led = target.led_std is not None and bool(np.any(np.asarray(target.led_std) > 0))
    cam = camera.intrinsics_std is not None and bool(np.any(np.asarray(camera.intrinsics_std) > 0))
    return led or cam


def _displaced_frames(camera: Camera, leds: np.ndarray, prepared: list, poses: dict,
                      delta: np.ndarray) -> list:  # fmt: skip
    """The frames as they would be if the real LEDs were ``delta`` (N, 3) mm off the file."""
    out = []
    for f in prepared:
        if f.name not in poses:  # (a frame without a PnP pose: left as it is)
            out.append(f)
            continue
        R, t = poses[f.name]
        X0 = leds[f.index]
        shift = camera.project((X0 + delta[f.index]) @ R.T + t) - camera.project(X0 @ R.T + t)
        uv = f.uv + shift
        out.append(dataclasses.replace(f, uv=uv, xn=camera.normalize(uv)))
    return out


def _moved_frames(camera: Camera, leds: np.ndarray, prepared: list, poses: dict, i: int, a: int,
                  h: float) -> list:  # fmt: skip
    """The frames as they would be if LED i's coordinate a were ``h`` mm off the file."""
    delta = np.zeros(leds.shape)
    delta[i, a] = h
    return _displaced_frames(camera, leds, prepared, poses, delta)


def _moved_camera(camera: Camera, j: int, h: float) -> Camera:
    """The camera with intrinsic j (:data:`INTRINSIC_NAMES` order) moved by ``h``."""
    K = camera.camera_matrix.copy()
    d = camera.dist_coeffs.copy() if camera.dist_coeffs.size else np.zeros(5)
    if j < 4:
        r, c = [(0, 0), (1, 1), (0, 2), (1, 2)][j]
        K[r, c] += h
    else:
        d[j - 4] += h
    return Camera(K, d, camera.width, camera.height)


def _reread(camera: Camera, prepared: list) -> list:
    return [dataclasses.replace(f, xn=camera.normalize(f.uv)) for f in prepared]


def _shape_only(leds: np.ndarray) -> np.ndarray:
    """Projector (3N, 3N) that removes a layout change's shift, turn and scale (linearised)."""
    G = similarity_directions(leds)
    return np.eye(G.shape[0]) - G @ np.linalg.pinv(G.T @ G) @ G.T


def _shape_directions(target: Target, prepared: list) -> tuple:
    """The declared layout errors' shape part W = P D (P the shape projector, D the declared
    std, 0 for an LED no frame sees and for an unknown coordinate): its left singular vectors
    (3N, r) and singular values (r,), mm, those above round-off; and the seen coordinates
    declared unknown (inf), bool (3N,)."""
    N = target.n_leds
    s = np.broadcast_to(np.asarray(target.led_std, dtype=np.float64), target.leds.shape).ravel()
    seen = np.zeros(N, bool)
    for f in prepared:
        seen[f.index] = True
    s = np.where(np.repeat(seen, 3), s, 0.0)  # (an LED no frame sees moves no image)
    fin = np.isfinite(s)
    U, sv, _ = np.linalg.svd(_shape_only(target.leds) * np.where(fin, s, 0.0))
    keep = sv > 1e-9 * max(sv.max(initial=0.0), 1e-300)
    return U[:, keep], sv[keep], ~fin


def _layout_gradient(response, camera, target, prepared, poses, base, U, sv):
    """The tip's and the residuals' responses (3, r), (m, r) along the directions ``U`` (3N, r),
    per unit of their std ``sv`` (r,), by forward differences from ``base`` (tip, residuals)."""
    N = target.n_leds
    G = np.zeros((3, sv.size))
    Q = np.zeros((base[1].size, sv.size))
    for c, (u, w) in enumerate(zip(U.T, sv)):
        delta = LED_STEP_MM * u.reshape(N, 3)
        tip, res = response(camera, _displaced_frames(camera, target.leds, prepared, poses, delta))
        G[:, c] = (tip - base[0]) / LED_STEP_MM * w
        Q[:, c] = (res - base[1]) / LED_STEP_MM * w
    return G, Q


def _layout_part(response, camera, target, prepared, poses, base) -> tuple:
    """The tip's and the residuals' responses to the layout's shape, per unit of declared std:
    (G (3, r), Q (m, r), infinite: bool (3,), an axis an unknown coordinate moves).

    The declared errors' shape part has covariance W W^T, W = P D (P the shape projector, D the
    declared std): the responses are taken along W's left singular vectors (3N - 7 of them at
    most, each a move of every LED at once) and scaled by its singular values.
    """
    U, sv, unknown = _shape_directions(target, prepared)
    G, Q = _layout_gradient(response, camera, target, prepared, poses, base, U, sv)
    infinite = np.zeros(3, bool)
    for c in np.flatnonzero(unknown):  # a coordinate declared unknown: does the tip move with it?
        i, a = divmod(int(c), 3)
        moved = _moved_frames(camera, target.leds, prepared, poses, i, a, LED_STEP_MM)
        infinite |= np.abs(response(camera, moved)[0] - base[0]) > 1e-9
    return G, Q, infinite


def _intrinsics_part(response, camera, prepared, base):
    """The tip's and the residuals' responses to each declared intrinsic, per unit of its std:
    (G (3, n), Q (m, n), the words naming the std)."""
    std = np.asarray(camera.intrinsics_std, dtype=np.float64)
    n = min(std.size, 4 + max(camera.dist_coeffs.size, 0), len(INTRINSIC_NAMES))
    G = np.zeros((3, n))
    Q = np.zeros((base[1].size, n))
    for j in np.flatnonzero((std[:n] > 0) & np.isfinite(std[:n])):
        moved = _moved_camera(camera, int(j), INTRINSIC_STEP * std[j])
        tip, res = response(moved, _reread(moved, prepared))
        G[:, j] = (tip - base[0]) / INTRINSIC_STEP
        Q[:, j] = (res - base[1]) / INTRINSIC_STEP
    named = ", ".join(
        f"{INTRINSIC_NAMES[j]} {std[j]:.3g}" + (" px" if j < 4 else "") for j in range(n) if std[j]
    )
    return G, Q, f"std {named}"


MIN_RESPONSE_SHARE = 0.01
"""A direction of the inputs whose residuals' response (its variance, summed over the
residuals) is under this share of one residual's noise variance is not fitted out of them."""


def noise_share(residuals: np.ndarray, Q: np.ndarray, dof: int) -> float:
    """The image noise's variance net of the declared inputs, over the pose fits' own.

    The per-frame pose fits' residuals hold what the declared inputs cause too (a real LED off
    its file moves its image, the pose absorbs part of it, the rest is residual). That part
    lies in the column space of ``Q`` whatever this session's input errors are, so the image
    noise is fitted from the residuals orthogonal to it, with the degrees of freedom that
    leaves (as ml does, :func:`lightpen.model.budget.net_of_inputs`).

    Only the directions of ``Q`` that move the residuals by more than
    :data:`MIN_RESPONSE_SHARE` of the noise are: the others carry no input's part worth
    removing, and a fit absorbs some exactly (a homography, a planar layout's in-plane affine
    change), leaving a response of second order, the change times the residuals themselves:
    fitted out, it took 45 % of pure noise's SSR in one of 120 degrees of freedom on the cross
    (its image-noise std x0.78 on average, the truth 1.3 of it off).

    Parameters
    ----------
    residuals : ndarray of shape (m,)
        The pose fits' residuals, stacked.
    Q : ndarray of shape (m, nb)
        Their response to each declared input (per unit of its std).
    dof : int
        The pose fits' degrees of freedom.

    Returns
    -------
    float
        The factor (floored at 0.05) on the image-noise variance; 1 without residuals to spare.
    """
    ssr = float(residuals @ residuals)
    if ssr <= 0 or dof <= 0 or Q.size == 0:
        return 1.0
    lam, V = np.linalg.eigh(Q.T @ Q)
    good = lam > MIN_RESPONSE_SHARE * ssr / dof
    rank = int(good.sum())
    if dof - rank <= 0:
        return 1.0
    c = V[:, good].T @ (Q.T @ residuals)
    part = float(np.sum(c**2 / lam[good]))
    return max((1.0 - part / ssr) * dof / (dof - rank), 0.05)


def declared_budget(
    response: Response | None, camera: Camera, target: Target, prepared: list[PreparedFrame],
    poses: dict, noise_cov: np.ndarray, noise_label: str, method: str, dof: int = 0,
) -> tuple[Budget, float]:  # fmt: skip
    """The tip's budget of a per-frame-pose method: its image-noise part and the declared inputs.

    Parameters
    ----------
    response : Response or None
        The method's tip and pose fits' residuals from moved inputs (one Gauss-Newton step
        from its estimate); None where the files declare nothing (the budget is then the
        image noise alone).
    camera : Camera
        The camera file's (with ``intrinsics_std`` where declared).
    target : Target
        The target file's (with ``led_std`` where declared).
    prepared : list of PreparedFrame
        The frames the method used.
    poses : dict of str to (ndarray of shape (3, 3), ndarray of shape (3,))
        Each frame's pose, target to camera (rotation, translation, mm), by name.
    noise_cov : ndarray of shape (3, 3)
        The method's own covariance of the tip (the image noise), mm^2; non-finite entries
        (an axis not observed) are taken as 0 here.
    noise_label : str
        What the image-noise part is, in words.
    method : str
        The method's name, for the budget's words.
    dof : int
        The degrees of freedom of the pose fits whose residuals ``response`` gives.

    Returns
    -------
    budget : Budget
        The image-noise item first (net of the declared inputs), then ``LED layout`` and
        ``camera intrinsics`` where declared.
    f : float
        The factor applied to the image-noise variance (:func:`noise_share`; 1: none).
    """
    cov = np.where(np.isfinite(noise_cov), noise_cov, 0.0)
    if response is None or not declares_inputs(camera, target):
        return Budget((BudgetItem("image noise", noise_label, cov),)), 1.0
    base = response(camera, prepared)
    how = f"{method}'s tip's response to each, propagated"
    items, Qs, infinite = [], [], np.zeros(3, bool)
    if target.led_std is not None and np.any(np.asarray(target.led_std) > 0):
        G, Q, infinite = _layout_part(response, camera, target, prepared, poses, base)
        words = std_words(target.led_std, "mm per LED coordinate") + (
            f"; {method}'s tip's response to each LED's image displacement, propagated"
        )
        items.append(BudgetItem("LED layout", words, G @ G.T, 0.0, True, G))
        Qs.append(Q)
    std_i = camera.intrinsics_std
    if std_i is not None and np.any(np.asarray(std_i) > 0):
        G, Q, words = _intrinsics_part(response, camera, prepared, base)
        items.append(BudgetItem("camera intrinsics", f"{words}; {how}", G @ G.T, 0.0, True, G))
        Qs.append(Q)
    f = noise_share(base[1], np.concatenate(Qs, axis=1), dof)
    noise = BudgetItem(
        "image noise", noise_label + f"; net of the declared inputs: x{np.sqrt(f):.2f}", cov * f
    )
    for it in items:
        it.cov[infinite, :] = np.inf
        it.cov[:, infinite] = np.inf
    return Budget((noise, *items)), f


NEWTON_STEP = 1e-4
"""Forward-difference step of a least squares' unknowns for its Jacobian (relative, at least
1e-4 in the unknowns' units: mm)."""


def least_squares_response(
    residuals: Callable, x: np.ndarray, frames: list, free: np.ndarray | None = None,
    constant: np.ndarray | None = None,
) -> Callable:  # fmt: skip
    """How a least-squares estimate moves when its data move, to first order.

    The estimate ``x`` zeroes the gradient J^T r of its sum of squares. On moved data the
    gradient at ``x`` is J'^T r' (both moved: where the residuals are not small, as the
    scatter of the frames' positions about the pivot is not, the Jacobian's own move counts as
    much as the residuals'), and one Newton step removes it, with the Hessian (by central
    differences of the gradient) rather than J^T J.

    Parameters
    ----------
    residuals : callable
        ``residuals(x, frames) -> ndarray of shape (m,)``.
    x : ndarray of shape (n,)
        The estimate on ``frames``.
    frames : list
        The data of the estimate.
    free : ndarray of shape (n,) of bool, optional
        The unknowns the step may move (default all): one the data do not determine (ref8's
        tip height from untilted frames) is held, or its flat direction would swamp the rest.
    constant : ndarray of shape (n,) of bool, optional
        The unknowns whose column of the Jacobian depends neither on the data nor on ``x``
        (the pivot point, whose residuals are minus it): differenced once, not per call.

    Returns
    -------
    callable
        ``moved(frames) -> ndarray of shape (n,)``: the estimate on moved frames.
    """
    free = np.ones(x.size, bool) if free is None else np.asarray(free, dtype=bool)
    fixed = np.zeros(x.size, bool) if constant is None else np.asarray(constant, dtype=bool)
    h = NEWTON_STEP * np.maximum(1.0, np.abs(x))
    steps = h[:, None] * np.eye(x.size)
    r0 = residuals(x, frames)
    J_fixed = {j: (residuals(x + steps[j], frames) - r0) / h[j] for j in np.flatnonzero(fixed)}

    def gradient(data, at=x):
        r = residuals(at, data)
        J = np.column_stack([
            J_fixed[j] if j in J_fixed else (residuals(at + steps[j], data) - r) / h[j]
            for j in np.flatnonzero(free)
        ])  # fmt: skip
        return J.T @ r

    g0 = gradient(frames)
    # the Hessian by central differences of the gradient: not J^T J alone, whose weak
    # directions (the tip's height from nearly untilted frames) the residuals' curvature moves
    H = np.column_stack(
        [(gradient(frames, x + 10 * steps[j]) - gradient(frames, x - 10 * steps[j])) / (20 * h[j])
         for j in np.flatnonzero(free)]
    )  # fmt: skip
    d = np.sqrt(np.abs(np.diag(H)))
    d[d == 0] = 1.0
    Hs = 0.5 * (H + H.T) / np.outer(d, d)
    H_inv = np.linalg.pinv(Hs, rcond=1e-12, hermitian=True)

    def moved(data) -> np.ndarray:
        out = x.copy()
        out[free] -= (H_inv @ ((gradient(data) - g0) / d)) / d
        return out

    return moved


def with_declared_inputs(details, budget: Budget, observable: np.ndarray):
    """``details`` (a method's typed details) with the budget's ``tip_cov_total``,
    ``tip_std_total`` and ``budget`` (:func:`lightpen.model.budget.budget_details`)."""
    return dataclasses.replace(details, **budget_details(budget, observable))
