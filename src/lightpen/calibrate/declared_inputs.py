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
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from ..camera import Camera
from ..geometry import similarity_directions
from ..model.budget import INTRINSIC_NAMES, Budget, BudgetItem, budget_details, std_words
from ..model.prepare import PreparedFrame
from ..target import Target

__all__ = ["Response", "declared_budget", "declares_inputs", "with_declared_inputs"]

Response = Callable[[Camera, list], np.ndarray]
"""``response(camera, prepared) -> tip``: the method's tip, ndarray of shape (3,), from these
frames (a list of :class:`~lightpen.model.prepare.PreparedFrame`) read with this camera."""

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
        if not j.size:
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


def _layout_item(response, camera, target, prepared, poses, method) -> BudgetItem:
    s = np.broadcast_to(np.asarray(target.led_std, dtype=np.float64), target.leds.shape).ravel()
    seen = np.zeros(target.n_leds, bool)
    for f in prepared:
        seen[f.index] = True
    S = np.zeros((3, s.size))
    base = response(camera, prepared)
    for c in np.flatnonzero((s > 0) & np.repeat(seen, 3)):
        i, a = divmod(int(c), 3)
        moved = _moved_frames(camera, target.leds, prepared, poses, i, a, LED_STEP_MM)
        S[:, c] = (response(camera, moved) - base) / LED_STEP_MM
    S = S @ _shape_only(target.leds)
    fin = np.isfinite(s)
    G = S * np.where(fin, s, 0.0)
    cov = G @ G.T
    unknown = np.any(np.abs(S[:, ~fin]) > 1e-9, axis=1) if np.any(~fin) else np.zeros(3, bool)
    cov[unknown, :] = cov[:, unknown] = np.inf
    words = std_words(target.led_std, "mm per LED coordinate")
    return BudgetItem(
        "LED layout",
        f"{words}; {method}'s tip's response to each LED's image displacement, propagated",
        cov, systematic=True, sensitivity=G,
    )  # fmt: skip


def _intrinsics_item(response, camera, prepared, method) -> BudgetItem:
    std = np.asarray(camera.intrinsics_std, dtype=np.float64)
    n = min(std.size, 4 + max(camera.dist_coeffs.size, 0), len(INTRINSIC_NAMES))
    G = np.zeros((3, n))
    base = response(camera, prepared)
    for j in np.flatnonzero((std[:n] > 0) & np.isfinite(std[:n])):
        h = INTRINSIC_STEP * std[j]
        moved = _moved_camera(camera, int(j), h)
        G[:, j] = (response(moved, _reread(moved, prepared)) - base) / INTRINSIC_STEP
    named = ", ".join(
        f"{INTRINSIC_NAMES[j]} {std[j]:.3g}" + (" px" if j < 4 else "") for j in range(n) if std[j]
    )
    return BudgetItem(
        "camera intrinsics",
        f"std {named}; {method}'s tip's response to each, propagated",
        G @ G.T, systematic=True, sensitivity=G,
    )  # fmt: skip


def declared_budget(
    response: Response | None, camera: Camera, target: Target, prepared: list[PreparedFrame],
    poses: dict, noise_cov: np.ndarray, noise_label: str, method: str,
) -> Budget:  # fmt: skip
    """The tip's budget of a per-frame-pose method: its image-noise part and the declared inputs.

    Parameters
    ----------
    response : Response or None
        The method's tip from moved inputs (one Gauss-Newton step from its estimate); None
        where the files declare nothing (the budget is then the image noise alone).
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

    Returns
    -------
    Budget
        The image-noise item first, then ``LED layout`` and ``camera intrinsics`` where
        declared.
    """
    cov = np.where(np.isfinite(noise_cov), noise_cov, 0.0)
    items = [BudgetItem("image noise", noise_label, cov)]
    if response is None or not declares_inputs(camera, target):
        return Budget(tuple(items))
    if target.led_std is not None and np.any(np.asarray(target.led_std) > 0):
        items.append(_layout_item(response, camera, target, prepared, poses, method))
    std_i = camera.intrinsics_std
    if std_i is not None and np.any(np.asarray(std_i) > 0):
        items.append(_intrinsics_item(response, camera, prepared, method))
    return Budget(tuple(items))


def with_declared_inputs(details, budget: Budget, observable: np.ndarray):
    """``details`` (a method's typed details) with the budget's ``tip_cov_total``,
    ``tip_std_total`` and ``budget`` (:func:`lightpen.model.budget.budget_details`)."""
    return dataclasses.replace(details, **budget_details(budget, observable))
