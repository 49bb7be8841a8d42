"""Nominal poses of a pivot session, and the angle convention every part of lightpen shares.

Angle conventions (the paper's Fig. 2, fixed once here): a frame's pose is

    R_k = R_base @ Rz(gamma_k) @ Ry(beta_k),    t_k = pivot - R_k @ tip,

so the tip always sits on the pivot point. ``R_base`` is the pose at gamma = beta = 0: the
target's x axis (the bar, from the tip towards the LEDs) points up the image (camera -y), its y axis
to camera -x and its z axis (the LEDs' facing direction) towards the camera (camera -z). gamma is
the in-plane rotation about the target's z axis, beta the tilt about its y axis. With these signs
the paper's eq (7) holds as written: the in-plane foot of the tip moves along camera y by
tip_z * sin(beta), so the slope of T''_y on sin(beta) is the tip's z coordinate.

This module sits below both the simulator (:mod:`lightpen.simulate`), which renders such poses,
and the planner and the bound (:mod:`lightpen.planning`, :mod:`lightpen.model.bounds`), which
evaluate them before any image is taken.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .fileio import read_text
from .geometry import rot_y, rot_z

__all__ = [
    "PoseSpec",
    "paper_base_rotation",
    "pose_rotations",
    "pose_angles_deg",
    "paper_protocol",
    "load_poses",
]


def paper_base_rotation() -> np.ndarray:
    """R_base: target x -> camera -y, target y -> camera -x, target z -> camera -z."""
    return np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


@dataclass(frozen=True)
class PoseSpec:
    """A nominal pose of a pivot session: group and angles in degrees."""

    group: int | None
    gamma_deg: float
    beta_deg: float


def pose_rotations(poses, base_rotation: np.ndarray | None = None) -> np.ndarray:
    """Rotations R_base Rz(gamma) Ry(beta) of nominal poses.

    Parameters
    ----------
    poses : sequence of PoseSpec
        Angles in degrees.
    base_rotation : ndarray of shape (3, 3), optional
        Default :func:`paper_base_rotation`.

    Returns
    -------
    ndarray of shape (K, 3, 3)
    """
    Rb = paper_base_rotation() if base_rotation is None else np.asarray(base_rotation, float)
    out = [Rb @ rot_z(np.deg2rad(ps.gamma_deg)) @ rot_y(np.deg2rad(ps.beta_deg)) for ps in poses]
    return np.array(out).reshape(-1, 3, 3)


def pose_angles_deg(R: np.ndarray, base_rotation: np.ndarray | None = None) -> tuple[float, float]:
    """(gamma, beta) in degrees of a rotation R = R_base Rz(gamma) Ry(beta); a rotation with a
    part about the target's x axis gets the nearest angles.

    Parameters
    ----------
    R : ndarray of shape (3, 3)
    base_rotation : ndarray of shape (3, 3), optional
        Default :func:`paper_base_rotation`.
    """
    Rb = paper_base_rotation() if base_rotation is None else np.asarray(base_rotation, float)
    M = Rb.T @ np.asarray(R, float)
    beta = np.arctan2(-M[2, 0], M[2, 2])
    gamma = np.arctan2(-M[0, 1], M[1, 1])
    return float(np.rad2deg(gamma)), float(np.rad2deg(beta))


def paper_protocol() -> tuple:
    """The paper's experiment (Section 4): 11 in-plane rotations gamma = -30..30 deg, then
    11 tilts beta = 0..30 deg."""
    g1 = [PoseSpec(1, float(g), 0.0) for g in np.linspace(-30.0, 30.0, 11)]
    g2 = [PoseSpec(2, 0.0, float(b)) for b in np.linspace(0.0, 30.0, 11)]
    return tuple(g1 + g2)


def load_poses(path: str) -> tuple:
    """Read a poses CSV (``lightpen plan --poses``): one planned pose a line.

    One pose a line, ``group,gamma_deg,beta_deg``; ``#`` starts a comment; an optional header
    line; the group (1, 2) may be left empty::

        # group, gamma_deg, beta_deg
        group,gamma_deg,beta_deg
        1, -30, 0
        1, 0, 0
        2, 0, 15
        , 20, 10        # group may be left empty

    gamma is the in-plane rotation about the target's z axis, beta the tilt about its y axis,
    in degrees, with this module's convention R = R_base Rz(gamma) Ry(beta).

    Parameters
    ----------
    path : str

    Returns
    -------
    tuple of PoseSpec

    Raises
    ------
    InputError
        A line that is not such a pose, naming the file and the line.

    Examples
    --------
    >>> import lightpen
    >>> with open("poses.csv", "w") as f:
    ...     _ = f.write("group,gamma_deg,beta_deg\\n1,-30,0\\n1,0,0\\n2,0,15\\n")
    >>> [(p.group, p.gamma_deg, p.beta_deg) for p in lightpen.load_poses("poses.csv")]
    [(1, -30.0, 0.0), (1, 0.0, 0.0), (2, 0.0, 15.0)]
    """
    poses = []
    for n, raw in enumerate(read_text(path).splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        cells = [c.strip() for c in line.split(",")]
        if [c.lower() for c in cells] == ["group", "gamma_deg", "beta_deg"]:
            continue
        if len(cells) != 3:
            raise InputError(
                f"line {n}: expected 3 values group,gamma_deg,beta_deg, got {len(cells)}", path
            )
        g = cells[0]
        if g not in ("", "1", "2"):
            raise InputError(f"line {n}: group must be 1, 2 or empty, got {g!r}", path)
        try:
            gamma, beta = float(cells[1]), float(cells[2])
        except ValueError:
            raise InputError(f"line {n}: gamma_deg and beta_deg must be numbers", path) from None
        if not (math.isfinite(gamma) and math.isfinite(beta)):
            raise InputError(f"line {n}: gamma_deg and beta_deg must be finite", path)
        if abs(beta) >= 90:
            raise InputError(f"line {n}: |beta_deg| must be below 90, got {beta:g}", path)
        poses.append(PoseSpec(int(g) if g else None, gamma, beta))
    if not poses:
        raise InputError("has no poses", path)
    return tuple(poses)
