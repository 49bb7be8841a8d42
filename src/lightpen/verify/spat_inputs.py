"""A pivot session's estimate of its declared inputs' error, where the articulation test
linearises the tips.

The articulation test (:mod:`.spat`) models each frame's tip as linear in the declared LED
layout and camera intrinsics (the files' ``led_std``, ``intrinsics_std``) about the files'
values. A real pen's inputs are off by about their std, and on the paper's nearly collinear bar
the tips respond to that by up to millimetres, not linearly: about the files' values the test
rejects a true tip too often. The session's image residuals hold most of that error, so the
test is linearised about their estimate instead: with ``z`` the inputs' error in units of their
std (the columns of the frames'
``input_sensitivity``), ``D`` the raw inputs' change per unit of ``z`` (the layout's projected
onto its shape, as the budget does), ``(G, u)`` the frames' pooled Gram matrix of the residuals
the inputs can cause (:func:`lightpen.model.budget._input_gram`) and ``s^2`` the pooled pixel
noise, a Gauss-Newton step of the residuals under the std as prior is

    z_1 = (I + D^T G D / s^2)^-1 (D^T G D z_0 - D^T u) / s^2,

and the frames are measured again with the inputs moved by ``D z_1``, twice. The images decide
the linearisation point only: with the model linear, the test's statistic is the same at any.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..camera import Camera
from ..measuring import measure_observations
from ..model.budget import _shape_projector
from ..target import Target

__all__ = ["input_scales", "inputs_at", "estimate_inputs", "relinearised"]

#: Gauss-Newton steps (two bring the pooled noise to the simulated one on a pen 2x REALISTIC).
STEPS = 2


def _declared(target: Target, camera: Camera) -> tuple[bool, bool]:
    led = target.led_std is not None and bool(np.any(target.led_std > 0))
    cam = camera.intrinsics_std is not None and bool(np.any(camera.intrinsics_std > 0))
    return led, cam


def input_scales(camera: Camera, target: Target, m: int) -> np.ndarray:
    """D: the change of the inputs that the residuals' Gram matrix keeps, per unit of z.

    Parameters
    ----------
    camera, target : Camera, Target
        The files (their declared std).
    m : int
        Columns of the frames' ``input_sensitivity``: 3 N for the layout (when declared), then
        the intrinsics' (when declared).

    Returns
    -------
    ndarray of shape (k, m)
        Rows in the order of the Gram matrix's columns (the finite, positive std).
    """
    led, cam = _declared(target, camera)
    blocks, k = [], 0
    if led and target.led_std is not None:
        s = np.ravel(target.led_std)
        keep = np.isfinite(s) & (s > 0)
        D = _shape_projector(target.leds) * np.where(keep, s, 0.0)[None, :]
        k = s.size
        blocks.append(np.pad(D[keep], ((0, 0), (0, m - k))))
    if cam:
        std = np.asarray(camera.intrinsics_std, dtype=np.float64)[: m - k]
        keep = np.flatnonzero(np.isfinite(std) & (std > 0))
        Dc = np.zeros((keep.size, m))
        Dc[np.arange(keep.size), k + keep] = std[keep]
        blocks.append(Dc)
    return np.concatenate(blocks) if blocks else np.zeros((0, m))


def inputs_at(camera: Camera, target: Target, z: np.ndarray) -> tuple[Camera, Target]:
    """The camera and target with their inputs moved by ``z`` std (the layout in its shape)."""
    z = np.asarray(z, dtype=np.float64)
    led, cam = _declared(target, camera)
    k = 0
    if led and target.led_std is not None:
        s = np.ravel(target.led_std)
        n = s.size
        dX = _shape_projector(target.leds) @ (np.where(np.isfinite(s), s, 0.0) * z[:n])
        target = dataclasses.replace(target, leds=target.leds + dX.reshape(-1, 3))
        k = n
    if cam and z.size > k:
        std = np.asarray(camera.intrinsics_std, dtype=np.float64)[: z.size - k]
        d = np.where(np.isfinite(std), std, 0.0) * z[k:]
        K = camera.camera_matrix.copy()
        for j, (r, c) in enumerate(((0, 0), (1, 1), (0, 2), (1, 2))):
            K[r, c] += d[j]
        dist = np.zeros(max(camera.dist_coeffs.size, d.size - 4))
        dist[: camera.dist_coeffs.size] = camera.dist_coeffs
        dist[: d.size - 4] += d[4:]
        camera = dataclasses.replace(camera, camera_matrix=K, dist_coeffs=dist)
    return camera, target


def estimate_inputs(ok, camera: Camera, target: Target, z0: np.ndarray, s2: float):
    """One Gauss-Newton step of z from the frames measured at ``z0`` (module docstring).

    Parameters
    ----------
    ok : list of FrameMeasurement
        Measured frames (each with its ``input_gram`` and ``input_sensitivity``).
    camera, target : Camera, Target
        The files.
    z0 : ndarray of shape (m,)
    s2 : float
        Pooled pixel noise variance, px^2.

    Returns
    -------
    ndarray of shape (m,) or None
        None where the frames carry no declared inputs or differ in them.
    """
    grams = [f.tip.input_gram for f in ok]
    if not grams or not all(grams) or len({g[1].shape for g in grams}) != 1 or not s2 > 0:
        return None
    G = np.sum([g[0] for g in grams], axis=0)
    u = np.sum([g[1] for g in grams], axis=0)
    D = input_scales(camera, target, z0.size)
    if D.shape[0] != u.size:
        return None
    Gz, uz = D.T @ G @ D, D.T @ u
    return np.linalg.solve(np.eye(z0.size) + Gz / s2, (Gz @ z0 - uz) / s2)


def relinearised(frames, camera: Camera, target: Target, measured, pooled_noise):
    """The frames measured again about the session's estimate of its inputs' error.

    Parameters
    ----------
    frames : list of Frame
    camera, target : Camera, Target
        The files, with their declared std.
    measured : list of FrameMeasurement
        ``frames`` measured with the files.
    pooled_noise : callable
        ok frames -> pooled pixel noise variance (:func:`lightpen.verify.spat._joint_covariance`).

    Returns
    -------
    measurements : list of FrameMeasurement or None
        At the estimate; None where no input is declared.
    z : ndarray of shape (m,) or None
        The estimate, in units of the declared std.
    """
    ok = [f for f in measured if f.ok]
    if not ok or not ok[0].tip.input_sensitivity.size:
        return None, None
    z = np.zeros(ok[0].tip.input_sensitivity.shape[1])
    for _ in range(STEPS):
        step = estimate_inputs(ok, camera, target, z, pooled_noise(ok))
        if step is None or not np.all(np.isfinite(step)):
            return None, None
        z = step
        cam_z, target_z = inputs_at(camera, target, z)
        measured = list(measure_observations(frames, cam_z, target_z))
        ok = [f for f in measured if f.ok]
        if len(ok) < 3:
            return None, None
    return measured, z
