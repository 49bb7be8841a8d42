"""Monte-Carlo propagation (GUM Supplement 1) of two-step's and ref8's tip uncertainty.

Both methods read the tip through each frame's homography, whose roll and depth the image
noise and the layout's error move together: on the paper's bar and on a 6-LED cross the tip's
y is then in part of second order in them, and the linear propagation of
:mod:`.declared_inputs` (and the methods' Gauss-Newton sandwich) falls short of its spread on
some setups. Here the spread is taken from the method itself instead: at its own estimate (the
tip, the pivot and each frame's rotation) the session's image points are made again as the
model says they are (:func:`model_points`), each budget item is drawn ``draws`` times on them
(the image noise at its fitted std, the layout's shape part from the target file's ``led_std``,
the intrinsics from the camera file's ``intrinsics_std``), the method's least squares is run
to its minimum on every draw and the covariance of the tips it gives is the item's.

The draws' randomness comes from an ``rng`` argument, fixed by default: a calibration is a
function of its files. A spread from B draws has a relative sampling error of about
1 / sqrt(2 B) (:data:`MC_DRAWS`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from ..camera import Camera
from ..model.budget import Budget
from ..target import Target
from .declared_inputs import _shape_directions
from .ml.intrinsics_prior import camera_at

__all__ = ["MC_DRAWS", "ModelFrames", "MonteCarlo", "model_points", "monte_carlo_budget"]

MC_DRAWS = 100
"""Draws per budget item: a std's sampling error of about 7 % (1 / sqrt(2 B))."""


@dataclasses.dataclass(frozen=True)
class ModelFrames:
    """The session as the method's estimate describes it, for re-simulation.

    Parameters
    ----------
    frames : list of PreparedFrame
        The frames the method used, their ``xn`` the model's exact points.
    plane_points : list of ndarray of shape (M_k, 3)
        Each frame's seen LEDs in its plane frame (origin at the tip's foot), mm.
    rotations : ndarray of shape (K, 3, 3)
        Each frame's rotation, plane to camera (its homography's at the estimate).
    translations : ndarray of shape (K, 3)
        Each frame's plane origin in the camera frame, mm: the pivot less the tip's height
        along the frame's normal.
    """

    frames: list
    plane_points: list
    rotations: np.ndarray
    translations: np.ndarray


def model_points(frames: list, leds_xy: np.ndarray, shift_xy, height: float, pivot,
                 rotations: np.ndarray) -> ModelFrames:  # fmt: skip
    """The frames' image points as the estimate says they are.

    Parameters
    ----------
    frames : list of PreparedFrame
    leds_xy : ndarray of shape (N, 2)
        The file's LEDs in the plane, relative to the nominal tip, mm.
    shift_xy : array_like of shape (2,)
        The estimate's (dx, dy): LED i is at ``leds_xy[i] + shift_xy`` from the tip's foot.
    height : float
        The tip's height above the LED plane along its normal, mm.
    pivot : array_like of shape (3,)
        The tip in the camera frame, mm.
    rotations : ndarray of shape (K, 3, 3)
        Each frame's rotation at the estimate.

    Returns
    -------
    ModelFrames
    """
    shift = np.asarray(shift_xy, dtype=np.float64)
    t = np.asarray(pivot, dtype=np.float64) - height * rotations[:, :, 2]
    plane, out = [], []
    for f, R, tk in zip(frames, rotations, t):
        P = np.column_stack([leds_xy[f.index] + shift, np.zeros(f.index.size)])
        X = P @ R.T + tk
        plane.append(P)
        out.append(dataclasses.replace(f, xn=X[:, :2] / X[:, 2:3]))
    return ModelFrames(out, plane, np.asarray(rotations, dtype=np.float64), t)


def _images(model: ModelFrames, delta=None) -> list:
    """Each frame's camera-frame LEDs (M_k, 3), mm, the layout displaced by ``delta`` (N, 3)."""
    out = []
    for f, P, R, t in zip(model.frames, model.plane_points, model.rotations, model.translations):
        Q = P if delta is None else P + delta[f.index]
        out.append(Q @ R.T + t)
    return out


def _noise_sets(model: ModelFrames, sigma2: float, draws: int, rng) -> list:
    sd = float(np.sqrt(sigma2))
    return [
        [dataclasses.replace(f, xn=f.xn + sd * rng.standard_normal(f.xn.shape))
         for f in model.frames]
        for _ in range(draws)
    ]  # fmt: skip


def _layout_sets(model: ModelFrames, target: Target, draws: int, rng) -> list | None:
    """Data sets with the layout's shape part drawn from ``led_std`` (None: a coordinate
    declared unknown, left to the linear law)."""
    U, sv, unknown = _shape_directions(target, model.frames)
    if unknown.any() or sv.size == 0:
        return None
    sets = []
    for _ in range(draws):
        delta = (U @ (sv * rng.standard_normal(sv.size))).reshape(-1, 3)
        X = _images(model, delta)
        sets.append([dataclasses.replace(f, xn=x[:, :2] / x[:, 2:3])
                     for f, x in zip(model.frames, X)])  # fmt: skip
    return sets


def _intrinsics_sets(model: ModelFrames, camera: Camera, draws: int, rng) -> list | None:
    """Data sets whose images a camera drawn from ``intrinsics_std`` made and the file's read
    (None: nothing declared, or an intrinsic declared unknown)."""
    std = np.asarray(camera.intrinsics_std, dtype=np.float64)
    n = min(std.size, 4 + max(camera.dist_coeffs.size, 5))
    std = std[:n]
    if not np.all(np.isfinite(std)):
        return None
    X = _images(model)
    index = np.arange(min(n, 4 + camera.dist_coeffs.size))  # (one the file lacks is not drawn)
    sets = []
    for _ in range(draws):
        e = std * rng.standard_normal(n)
        real = camera_at(camera, index, e[index])
        sets.append([dataclasses.replace(f, xn=camera.normalize(real.project(x)))
                     for f, x in zip(model.frames, X)])  # fmt: skip
    return sets


def _spread(solve_many: Callable, sets: list) -> tuple[np.ndarray, np.ndarray]:
    tips = np.asarray(solve_many(sets), dtype=np.float64)
    return np.cov(tips.T), tips.mean(axis=0)


def _rescaled(sensitivity, cov_old: np.ndarray, cov_new: np.ndarray):
    """The sensitivity S (3, m) turned by A so that (A S)(A S)^T = ``cov_new`` (A = C_new^1/2
    C_old^-1/2 on the axes both cover), for measurements that share the input's draw."""
    if sensitivity is None:
        return None

    def root(C, power):
        w, V = np.linalg.eigh(0.5 * (C + C.T))
        keep = w > 1e-12 * max(w.max(initial=0.0), 1e-300)
        return (V[:, keep] * w[keep] ** power) @ V[:, keep].T

    return root(cov_new, 0.5) @ root(cov_old, -0.5) @ sensitivity


@dataclasses.dataclass(frozen=True)
class MonteCarlo:
    """What the draws say at the method's estimate.

    Parameters
    ----------
    budget : Budget
        The items' covariances (and sensitivities) from the draws.
    model_bias : ndarray of shape (3,)
        The method on the model's exact points less the model's tip, mm: what its own model
        error (two-step's step 1 reading tilted frames as untilted) gives at the estimate.
    draw_bias : ndarray of shape (3,)
        The draws' mean tip less the method on the exact points, summed over the items, mm.
    """

    budget: Budget
    model_bias: np.ndarray
    draw_bias: np.ndarray


def monte_carlo_budget(
    budget: Budget, solve_many: Callable, model: ModelFrames, camera: Camera, target: Target,
    sigma2: float, observed: np.ndarray, truth: np.ndarray, draws: int = MC_DRAWS, rng=0,
) -> MonteCarlo:  # fmt: skip
    """The budget with each item's covariance replaced by the method's Monte-Carlo spread.

    Parameters
    ----------
    budget : Budget
        The linear budget (:func:`~lightpen.calibrate.declared_inputs.declared_budget`): the
        image noise first, then ``LED layout`` and ``camera intrinsics`` where declared.
    solve_many : callable
        ``solve_many(datasets) -> ndarray of shape (P, 3)``: the method's tip (less its
        nominal, mm) from each data set (a list of the frames, their ``xn`` moved), each solved
        to its minimum from the estimate.
    model : ModelFrames
        The session at the estimate (:func:`model_points`).
    camera, target : Camera, Target
        The files (their ``intrinsics_std``, ``led_std``).
    sigma2 : float
        The image noise's variance per normalized image coordinate (net of the inputs).
    observed : ndarray of shape (3,) of bool
        The axes the method reports; the others keep the linear budget's (infinite) entries.
    truth : ndarray of shape (3,)
        The model's tip less the nominal, mm (the estimate's, in ``solve_many``'s terms).
    draws : int
        Draws per item (:data:`MC_DRAWS`).
    rng : int, Generator or None
        Of the draws (fixed by default).

    Returns
    -------
    MonteCarlo
    """
    rng = np.random.default_rng(rng)
    base = np.asarray(solve_many([model.frames])[0], dtype=np.float64)
    obs = np.asarray(observed, dtype=bool)
    items, bias = [], np.zeros(3)
    for it in budget.items:
        sets = None
        if it.source == "image noise" and sigma2 > 0:
            sets = _noise_sets(model, sigma2, draws, rng)
        elif it.source == "LED layout":
            sets = _layout_sets(model, target, draws, rng)
        elif it.source == "camera intrinsics" and camera.intrinsics_std is not None:
            sets = _intrinsics_sets(model, camera, draws, rng)
        if sets is None:
            items.append(it)
            continue
        cov, mean = _spread(solve_many, sets)
        bias += mean - base
        new = it.cov.copy()
        block = np.ix_(obs, obs)
        new[block] = cov[block]
        sens = it.sensitivity
        if sens is not None:
            sens = sens.copy()
            sens[obs] = _rescaled(sens[obs], it.cov[block], cov[block])
        words = it.input_std + f"; Monte-Carlo: the method rerun on {draws} draws at its estimate"
        items.append(dataclasses.replace(it, cov=new, input_std=words, sensitivity=sens))
    budget = dataclasses.replace(budget, items=tuple(items))
    return MonteCarlo(budget, base - np.asarray(truth, dtype=np.float64), bias)
