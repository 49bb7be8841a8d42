"""Rotations and small frame helpers (radians inside the code).

Rotation vectors and matrices go through SciPy's ``Rotation``; only the axis rotations used by
the paper's angle conventions are written here.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "similarity_directions",
    "rot_x",
    "rot_y",
    "rot_z",
    "rotvec_to_matrix",
    "matrix_to_rotvec",
    "skew",
    "similarity_fit",
]


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=np.float64)


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=np.float64)


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=np.float64)


def rotvec_to_matrix(w: np.ndarray) -> np.ndarray:
    """Rotation vectors of shape (..., 3) to matrices of shape (..., 3, 3)."""
    w = np.asarray(w, dtype=np.float64)
    return Rotation.from_rotvec(w.reshape(-1, 3)).as_matrix().reshape(w.shape[:-1] + (3, 3))


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation matrices of shape (..., 3, 3) to rotation vectors of shape (..., 3)."""
    R = np.asarray(R, dtype=np.float64)
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape(R.shape[:-2] + (3,))


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices of shape (..., 3, 3) for vectors of shape (..., 3)."""
    v = np.asarray(v, dtype=np.float64)
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


def similarity_fit(source: np.ndarray, destination: np.ndarray, scale: bool = True):
    """Least-squares similarity (s, R, t) with destination ~ s R source + t (Umeyama, 1991).

    Written here rather than taken from OpenCV because ``cv2.estimateAffine3D`` fits a general
    affine map and ``cv2.estimateTranslation3D`` no rotation; the closed form is a few lines.

    Parameters
    ----------
    source, destination : ndarray of shape (N, 3)
    scale : bool
        Fit the scale too (else s = 1).

    Returns
    -------
    s : float
    R : ndarray of shape (3, 3)
        A proper rotation.
    t : ndarray of shape (3,)
    """
    X = np.asarray(source, dtype=np.float64)
    Y = np.asarray(destination, dtype=np.float64)
    cx, cy = X.mean(axis=0), Y.mean(axis=0)
    Xc, Yc = X - cx, Y - cy
    U, d, Vt = np.linalg.svd(Yc.T @ Xc / len(X))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    R = U @ D @ Vt
    var = float(np.mean(np.sum(Xc**2, axis=1)))
    s = float(np.trace(np.diag(d) @ D) / var) if scale and var > 0 else 1.0
    return s, R, cy - s * R @ cx


def similarity_directions(points: np.ndarray) -> np.ndarray:
    """The layout changes that are a shift, turn or scale of the whole, linearised at ``points``.

    Parameters
    ----------
    points : ndarray of shape (N, 3)

    Returns
    -------
    ndarray of shape (3N, 7)
        Columns: shift along x, y, z; turn about x, y, z (about the centroid); scale (from it).
    """
    X = np.asarray(points, dtype=np.float64)
    c = X - X.mean(axis=0)
    cols = [np.tile(np.eye(3)[a], len(X)) for a in range(3)]
    cols += [np.cross(np.eye(3)[a], c).ravel() for a in range(3)]
    cols.append(c.ravel())
    return np.array(cols).T
