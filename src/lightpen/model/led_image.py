"""The image of a circular LED: an ellipse whose centre is not the image of the LED's centre.

A disc of radius r seen at a tilt projects to an ellipse centred about
``f r^2 sin(2 tilt) / (2 Z^2)`` px from the projection of the disc's centre (0.005-0.008 px for
the paper's 5 mm LEDs at 1900 mm tilted by 20-30 deg). A spot centre measures the ellipse's
centre; the pose model needs the projection of the LED's centre. :func:`disc_images` gives both,
exactly for a pinhole (the image conic of the disc through the plane homography), and
:func:`perspective_offsets` the difference, which detection subtracts when the LED diameter is
known. The renderer draws the same ellipses.

A real LED's emitting centre is not at its nominal centre either: its die sits under a window,
and seen at a view angle theta from the LED's axis it appears ``depth * sin(theta)`` towards the
camera, in the LED plane (a die at depth h under a flat window of index n: depth = h / n).
:func:`emitting_centres` gives that apparent centre; to the images it looks as if every LED lay
about ``depth`` behind its centre, a shift of the whole layout along its normal that no image
can tell from a tip ``depth`` further out. The target file's ``led_depth`` declares it, and
detection subtracts its image offset too.
"""

from __future__ import annotations

import math

import numpy as np

from ..camera import Camera
from ..errors import InputError
from ..target import LED_DIAMETER_RANGE_MM

__all__ = ["disc_images", "emitting_centres", "perspective_offsets"]


def disc_images(
    camera: Camera, R: np.ndarray, t: np.ndarray, leds: np.ndarray, radius_mm: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Image of each LED disc (in the plane of the target's x and y axes) under a pose.

    The disc maps to the ideal normalized image by the plane homography ``H = [r1, r2, P]``
    (P its centre in the camera frame); its image conic is ``H^-T diag(1, 1, -r^2) H^-1``.
    Lens distortion and the camera matrix then move the conic's centre exactly and its shape by
    their Jacobian there (a second-order error over a spot, negligible).

    Parameters
    ----------
    camera : Camera
    R : ndarray of shape (3, 3)
    t : ndarray of shape (3,)
        target2camera pose.
    leds : ndarray of shape (N, 3)
        LED centres in the target frame, mm.
    radius_mm : float

    Returns
    -------
    points : ndarray of shape (N, 2)
        Projection of each LED centre, px.
    centres : ndarray of shape (N, 2)
        Centre of each LED's image ellipse, px.
    maps : ndarray of shape (N, 2, 2)
        ``A`` such that the image is ``{centre + A @ w : |w| <= 1}``, px.
    cos_view : ndarray of shape (N,)
        Cosine between the disc normal (target +z) and the direction to the camera.
    """
    radius_mm = float(radius_mm)
    lo, hi = LED_DIAMETER_RANGE_MM
    if not (math.isfinite(radius_mm) and 0.5 * lo <= radius_mm <= 0.5 * hi):
        raise InputError(
            f"radius_mm must be between {0.5 * lo:g} and {0.5 * hi:g} mm (an LED's disc), "
            f"got {radius_mm:g}"
        )
    P = np.asarray(leds, dtype=np.float64) @ R.T + t
    points = camera.project(P)
    n = len(P)
    H = np.empty((n, 3, 3))
    H[:, :, 0], H[:, :, 1], H[:, :, 2] = R[:, 0], R[:, 1], P
    Hinv = np.linalg.inv(H)
    C = np.einsum("nji,jk,nkl->nil", Hinv, np.diag([1.0, 1.0, -(radius_mm**2)]), Hinv)
    M, m, f = C[:, :2, :2], C[:, :2, 2], C[:, 2, 2]
    c = -np.linalg.solve(M, m[..., None])[..., 0]  # ellipse centre, normalized
    k = np.einsum("ni,ni->n", m, c) + f  # (p - c)^T M (p - c) = -k on the conic
    S = -M / k[:, None, None]  # (p - c)^T S (p - c) = 1
    An = np.linalg.cholesky(np.linalg.inv(S))  # A A^T = S^-1
    centres, J = camera.project(np.column_stack([c, np.ones(n)]), jacobian=True)
    maps = J[:, :, :2] @ An
    cos_view = -(P @ R[:, 2]) / np.linalg.norm(P, axis=1)
    return points, centres, maps, cos_view


def emitting_centres(R: np.ndarray, t: np.ndarray, leds: np.ndarray, depth_mm: float) -> np.ndarray:
    """Each LED's apparent emitting centre under a pose, target frame, mm, shape (N, 3).

    The LED centre moved in the LED plane (the target's x and y) towards the camera by
    ``depth_mm`` times the sine of the view angle: the in-plane part of the unit vector from the
    LED to the camera, times ``depth_mm`` (see the module notes).

    Parameters
    ----------
    R : ndarray of shape (3, 3)
    t : ndarray of shape (3,)
        target2camera pose.
    leds : ndarray of shape (N, 3)
        LED centres in the target frame, mm.
    depth_mm : float
        The LEDs' apparent depth (the target file's ``led_depth``), mm.
    """
    X = np.asarray(leds, dtype=np.float64)
    if depth_mm == 0:
        return X
    to_cam = -(X @ R.T + t) @ R  # camera minus LED, in the target frame
    to_cam /= np.linalg.norm(to_cam, axis=1, keepdims=True)
    to_cam[:, 2] = 0.0
    return X + float(depth_mm) * to_cam


def perspective_offsets(
    camera: Camera,
    R: np.ndarray,
    t: np.ndarray,
    leds: np.ndarray,
    diameter_mm: float | None,
    depth_mm: float = 0.0,
) -> np.ndarray:
    """Spot centre minus projected LED centre, px, shape (N, 2) (see the module notes).

    The spot centre is the centre of the image ellipse of the disc of ``diameter_mm`` about
    the LED's apparent emitting centre (:func:`emitting_centres` at ``depth_mm``), or that
    centre's projection where the diameter is None (unknown).
    """
    P = np.asarray(leds, dtype=np.float64) @ R.T + t
    moved = emitting_centres(R, t, leds, depth_mm)
    if diameter_mm is None:
        centres = camera.project(moved @ R.T + t)
    else:
        _, centres, _, _ = disc_images(camera, R, t, moved, 0.5 * diameter_mm)
    return centres - camera.project(P)
