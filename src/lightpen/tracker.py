"""Pose files recorded by optical trackers: parse them into rotations and translations.

A pose maps marker (pointer) coordinates to tracker coordinates, ``X_tracker = R X_marker + t``,
with ``t`` in mm. One pose a line, numbers separated by whitespace and/or commas; ``#`` starts a
comment, blank lines are ignored. Formats:

- ``quat``: ``x y z qx qy qz qw`` (7 numbers, unit quaternion with the scalar last, the order of
  SciPy's ``Rotation.from_quat`` and of NDI/LSQRRecipes exports);
- ``quat-wxyz``: ``x y z qw qx qy qz`` (7 numbers, scalar first). A file cannot tell which of the
  two quaternion orders it uses, so ``auto`` reads 7 numbers as ``quat``; choose ``quat-wxyz``
  explicitly (the pivot fit tells: the wrong order leaves residuals of tens of mm);
- ``matrix34``: the top three rows of the 4 x 4 transform, row-major (``R11 R12 R13 tx R21 ...``);
- ``matrix44``: all 16 numbers row-major; the last row must be ``0 0 0 1``.

``auto`` picks the format from the number of values (7, 12 or 16); every line must have the same.

Validation (each failure is an :class:`~lightpen.errors.InputError` naming the file and line):
quaternion norms must be 1 within :data:`QUAT_TOL`, rotation blocks orthonormal within
:data:`ROTATION_TOL` (largest entry of ``|R^T R - I|``) with determinant +1, no NaN or infinity.
Accepted values are then projected exactly onto unit quaternions / SO(3) (SciPy ``Rotation``),
which removes the rounding of the printed digits.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .errors import InputError
from .fileio import read_text

__all__ = [
    "FORMATS",
    "QUAT_TOL",
    "ROTATION_TOL",
    "PoseSet",
    "read_poses",
    "parse_poses",
    "reinterpret_quaternions",
]

FORMATS = ("auto", "quat", "quat-wxyz", "matrix34", "matrix44")
_COUNTS = {"quat": 7, "quat-wxyz": 7, "matrix34": 12, "matrix44": 16}
_AUTO = {7: "quat", 12: "matrix34", 16: "matrix44"}

# |‖q‖ - 1| allowed before a quaternion is called non-unit. Trackers print 6+ significant digits
# (norm errors ~1e-6 in the real recordings); 1e-3 still refuses columns that are not a quaternion.
QUAT_TOL = 1e-3
# Largest |R^T R - I| entry allowed in a matrix file. Six printed digits leave up to ~5e-4 in real
# recordings (cas-assignment); 1e-2 (a 0.5 % scale or 0.6 deg shear) refuses anything that is not
# a rotation, e.g. a transposed or scaled block, while the projection onto SO(3) absorbs rounding.
ROTATION_TOL = 1e-2
# The last row of a 4 x 4 matrix must be (0, 0, 0, 1) within this (it is printed exactly).
_HOMOGENEOUS_TOL = 1e-6

_SPLIT = re.compile(r"\s*,\s*|\s+")


@dataclass(frozen=True)
class PoseSet:
    """Poses read from a tracker file.

    Parameters
    ----------
    rotations : ndarray of shape (N, 3, 3)
        marker2tracker rotations (exact rotations after projection).
    translations : ndarray of shape (N, 3)
        marker2tracker translations, mm.
    lines : ndarray of shape (N,)
        1-based line number of each pose in the file.
    format : str
        The format used (never ``auto``).
    source : str or None
        The file the poses came from.
    """

    rotations: np.ndarray
    translations: np.ndarray
    lines: np.ndarray
    format: str
    source: str | None = None

    def __len__(self) -> int:
        return int(self.lines.size)


def read_poses(path: str | os.PathLike, fmt: str = "auto") -> PoseSet:
    """Read a tracker pose file (see the module docstring for the formats).

    Parameters
    ----------
    path : str or path-like
    fmt : {"auto", "quat", "quat-wxyz", "matrix34", "matrix44"}

    Returns
    -------
    PoseSet

    Raises
    ------
    InputError
        Unreadable file, malformed line, non-unit quaternion, non-rotation, NaN or infinity,
        or no pose at all; the message names the line.
    """
    path = os.fspath(path)
    return parse_poses(read_text(path), fmt, source=path)


def parse_poses(text: str, fmt: str = "auto", source: str | None = None) -> PoseSet:
    """Parse the text of a pose file; ``source`` names it in error messages.

    Parameters
    ----------
    text : str
    fmt : {"auto", "quat", "quat-wxyz", "matrix34", "matrix44"}
    source : str, optional

    Returns
    -------
    PoseSet
    """
    if fmt not in FORMATS:
        raise InputError(f"unknown pose format {fmt!r}, expected one of {', '.join(FORMATS)}")
    rows, lines = [], []
    count = _COUNTS.get(fmt)
    first_line = None
    for number, raw in enumerate(text.splitlines(), start=1):
        body = raw.split("#", 1)[0].strip().rstrip(",").strip()
        if not body:
            continue
        values = _parse_numbers(body, number, source)
        if count is None:  # auto: the first data line decides
            if len(values) not in _AUTO:
                raise InputError(
                    f"line {number}: {len(values)} numbers; expected 7 (x y z qx qy qz qw), "
                    "12 (3 x 4 matrix) or 16 (4 x 4 matrix)",
                    source,
                )
            count, fmt, first_line = len(values), _AUTO[len(values)], number
        elif len(values) != count:
            where = f"line {first_line} has {count}" if first_line else f"format {fmt} has {count}"
            raise InputError(f"line {number}: {len(values)} numbers, but {where}", source)
        rows.append(values)
        lines.append(number)
    if not rows:
        raise InputError("no poses found (only blank or comment lines)", source)
    data = np.array(rows, dtype=np.float64)
    line_numbers = np.array(lines, dtype=np.int64)
    if fmt in ("quat", "quat-wxyz"):
        rotations, translations = _from_quaternions(data, fmt, line_numbers, source)
    else:
        rotations, translations = _from_matrices(data, fmt, line_numbers, source)
    return PoseSet(rotations, translations, line_numbers, fmt, source)


def reinterpret_quaternions(poses: PoseSet) -> PoseSet:
    """The same quaternion file read with the other component order (``quat`` <-> ``quat-wxyz``).

    A file cannot say which order it uses; fitting both and comparing residuals can (the wrong
    order leaves tens of mm). Recovering the quaternions from the rotations is exact up to sign,
    which a quaternion's rotation does not depend on.

    Parameters
    ----------
    poses : PoseSet
        Read with format ``quat`` or ``quat-wxyz``.

    Returns
    -------
    PoseSet
    """
    if poses.format not in ("quat", "quat-wxyz"):
        raise ValueError(f"poses were read as {poses.format}, not as quaternions")
    q = Rotation.from_matrix(poses.rotations).as_quat()  # scalar last, as SciPy orders it
    if poses.format == "quat":  # the file's (a, b, c, d) were (x, y, z, w); now (w, x, y, z)
        other, fmt = np.roll(q, -1, axis=1), "quat-wxyz"
    else:  # the file's (a, b, c, d) = (w, x, y, z) are stored as (b, c, d, a); now (a, b, c, d)
        other, fmt = np.roll(q, 1, axis=1), "quat"
    rotations = Rotation.from_quat(other).as_matrix()
    return PoseSet(rotations, poses.translations, poses.lines, fmt, poses.source)


def _parse_numbers(body: str, number: int, source: str | None) -> list[float]:
    values = []
    for token in _SPLIT.split(body):
        if token == "":
            raise InputError(f"line {number}: empty field", source)
        try:
            value = float(token)
        except ValueError:
            raise InputError(f"line {number}: not a number: {token[:30]!r}", source) from None
        if not np.isfinite(value):
            raise InputError(f"line {number}: NaN or infinite value {token!r}", source)
        values.append(value)
    return values


def _from_quaternions(data, fmt, lines, source):
    q = data[:, 3:7] if fmt == "quat" else data[:, [4, 5, 6, 3]]  # to scalar-last
    norm = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(np.abs(norm - 1.0) > QUAT_TOL)
    if bad.size:
        k = bad[0]
        raise InputError(
            f"line {lines[k]}: quaternion norm {norm[k]:.6g} is not 1 (tolerance {QUAT_TOL:g}); "
            f"{bad.size} such line(s)",
            source,
        )
    rotations = Rotation.from_quat(q).as_matrix()  # normalizes
    return rotations, data[:, :3].copy()


def _from_matrices(data, fmt, lines, source):
    if fmt == "matrix44":
        M = data.reshape(-1, 4, 4)
        last = M[:, 3, :]
        bad = np.flatnonzero(np.abs(last - [0.0, 0.0, 0.0, 1.0]).max(axis=1) > _HOMOGENEOUS_TOL)
        if bad.size:
            k = bad[0]
            hint = ""
            if np.allclose(M[k, :3, 3], 0.0) and abs(M[k, 3, 3] - 1.0) <= _HOMOGENEOUS_TOL:
                hint = " (the translation is in the last row: the matrix looks column-major)"
            raise InputError(
                f"line {lines[k]}: last row of the 4 x 4 matrix is "
                f"{np.array2string(last[k], precision=4)}, expected [0 0 0 1]{hint}",
                source,
            )
        M = M[:, :3, :]
    else:
        M = data.reshape(-1, 3, 4)
    R = M[:, :, :3]
    err = np.abs(np.einsum("kji,kjl->kil", R, R) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R)
    bad = np.flatnonzero((err > ROTATION_TOL) | (det <= 0.0))
    if bad.size:
        k = bad[0]
        raise InputError(
            f"line {lines[k]}: rotation part is not a rotation (max |R^T R - I| = {err[k]:.3g}, "
            f"tolerance {ROTATION_TOL:g}; det = {det[k]:.4g}); {bad.size} such line(s)",
            source,
        )
    rotations = Rotation.from_matrix(R).as_matrix()  # nearest rotation
    return rotations, M[:, :, 3].copy()
