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
Gauss-Newton step of its own least squares from its estimate, with its Jacobian there: exact
to first order, the order the law of propagation keeps, at the cost of one evaluation of its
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
    _systematic_part,
    budget_details,
    std_words,
)
from ..model.prepare import PreparedFrame
from ..target import Target

__all__ = [
    "Response",
    "declared_budget",
    "declares_inputs",
    "homography_residuals",
    "noise_share",
    "with_declared_inputs",
]

Response = Callable[[Camera, list], tuple[np.ndarray, np.ndarray]]
"""``response(camera, prepared) -> (tip, residuals)``: the method's tip, ndarray of shape (3,),
from these frames (a list of :class:`~lightpen.model.prepare.PreparedFrame`) read with this
camera, and its per-frame pose fits' residuals, ndarray of shape (m,), stacked (in the units
of the image noise the method fits from them)."""

LED_STEP_MM = 1e-3
"""Forward-difference step of an LED coordinate, mm (a 0.005 px image move at 1900 mm: the
response is linear there to far better than the 1 % a std needs)."""

INTRINSIC_STEP = 0.1
"""Forward-difference step of an intrinsic parameter, in units of its declared std."""


def declares_inputs(camera: Camera, target: Target) -> bool:
    """Whether the files declare an input's std (``led_std`` or ``intrinsics_std``, > 0)."""
    led = target.led_std is not None and bool(np.any(np.asarray(target.led_std) > 0))
    cam = camera.intrinsics_std is not None and bool(np.any(np.asarray(camera.intrinsics_std) > 0))
    return led or cam


def _moved_frames(camera: Camera, leds: np.ndarray, prepared: list, poses: dict, i: int, a: int,
                  h: float) -> list:  # fmt: skip
    """The frames as they would be if LED i's coordinate a were ``h`` mm off the file."""
    X0 = leds[i]
    X1 = X0 + h * np.eye(3)[a]
    out = []
    for f in prepared:
        j = np.flatnonzero(f.index == i)
        if not j.size or f.name not in poses:  # (a frame without a PnP pose: left as it is)
            out.append(f)
            continue
        R, t = poses[f.name]
        shift = camera.project(R @ X1 + t) - camera.project(R @ X0 + t)
        uv = f.uv.copy()
        uv[j[0]] += shift
        out.append(dataclasses.replace(f, uv=uv, xn=camera.normalize(uv)))
    return out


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


def _layout_part(response, camera, target, prepared, poses, base):
    """The tip's and the residuals' responses to the layout's shape, per unit of declared std:
    (G (3, 3N), Q (m, 3N), infinite: bool (3,), an axis an unknown coordinate moves)."""
    s = np.broadcast_to(np.asarray(target.led_std, dtype=np.float64), target.leds.shape).ravel()
    seen = np.zeros(target.n_leds, bool)
    for f in prepared:
        seen[f.index] = True
    S = np.zeros((3, s.size))
    Q = np.zeros((base[1].size, s.size))
    for c in np.flatnonzero((s > 0) & np.repeat(seen, 3)):
        i, a = divmod(int(c), 3)
        tip, res = response(camera, _moved_frames(camera, target.leds, prepared, poses, i, a,
                                                  LED_STEP_MM))  # fmt: skip
        S[:, c] = (tip - base[0]) / LED_STEP_MM
        Q[:, c] = (res - base[1]) / LED_STEP_MM
    P = _shape_only(target.leds)
    S, Q = S @ P, Q @ P
    fin = np.isfinite(s)
    w = np.where(fin, s, 0.0)
    infinite = np.any(np.abs(S[:, ~fin]) > 1e-9, axis=1) if np.any(~fin) else np.zeros(3, bool)
    return S * w, Q * w, infinite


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


def noise_share(residuals: np.ndarray, Q: np.ndarray, dof: int) -> float:
    """The image noise's variance net of the declared inputs, over the pose fits' own.

    The per-frame pose fits' residuals hold what the declared inputs cause too (a real LED off
    its file moves its image, the pose absorbs part of it, the rest is residual). That part
    lies in the column space of ``Q`` whatever this session's input errors are, so the image
    noise is fitted from the residuals orthogonal to it, with the degrees of freedom that
    leaves (as ml does, :func:`lightpen.model.budget.net_of_inputs`).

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
    part, rank = _systematic_part(Q.T @ Q, Q.T @ residuals)
    if ssr <= 0 or dof - rank <= 0:
        return 1.0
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
        "image noise", noise_label + f" (net of the declared inputs: x{np.sqrt(f):.2f})", cov * f
    )
    for it in items:
        it.cov[infinite, :] = np.inf
        it.cov[:, infinite] = np.inf
    return Budget((noise, *items)), f


def homography_residuals(camera: Camera, leds_xy: np.ndarray, prepared: list) -> np.ndarray:
    """Each frame's residuals to its planar homography (the paper's eqs 2-4, the least squares
    of :func:`lightpen.pose.homography_pose`), px, stacked.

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
    out = []
    focal = np.diag(camera.camera_matrix)[:2]
    for f in prepared:
        X, Y = leds_xy[f.index, 0], leds_xy[f.index, 1]
        U, V = f.xn[:, 0], f.xn[:, 1]
        one, zero = np.ones_like(X), np.zeros_like(X)
        A = np.empty((2 * X.size, 8))
        A[0::2] = np.column_stack([X, Y, one, zero, zero, zero, -X * U, -Y * U])
        A[1::2] = np.column_stack([zero, zero, zero, X, Y, one, -X * V, -Y * V])
        b = np.column_stack([U, V]).ravel()
        scale = np.linalg.norm(A, axis=0)
        scale[scale == 0] = 1.0
        a = np.linalg.lstsq(A / scale, b, rcond=None)[0] / scale
        H = np.append(a, 1.0).reshape(3, 3)
        proj = np.column_stack([X, Y, one]) @ H.T
        out.append(((proj[:, :2] / proj[:, 2:3] - f.xn) * focal).ravel())
    return np.concatenate(out) if out else np.zeros(0)


def with_declared_inputs(details, budget: Budget, observable: np.ndarray):
    """``details`` (a method's typed details) with the budget's ``tip_cov_total``,
    ``tip_std_total`` and ``budget`` (:func:`lightpen.model.budget.budget_details`)."""
    return dataclasses.replace(details, **budget_details(budget, observable))
