"""A real pen's imperfections for simulations: a layout and a camera off their files.

A real target's LEDs differ from its file by hundredths of a millimetre and sit off the nominal
plane; a real camera's intrinsics carry their calibration's error. The functions here draw such
errors; :class:`lightpen.simulate.scene.SceneSpec` takes the results as ``true_leds`` and
``true_camera`` and renders with them, while the files keep the nominal values.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..camera import Camera
from ..errors import InputError
from ..geometry import similarity_fit

__all__ = [
    "perturbed_layout",
    "perturbed_camera",
    "Imperfections",
    "REALISTIC",
    "imperfect_spec",
    "imperfect_files",
    "REALISTIC_RENDERING",
]


def perturbed_layout(
    leds: np.ndarray, std_mm: float, height_std_mm: float | None = None, rng=None
) -> np.ndarray:
    """A real layout off the nominal one by ``std_mm`` per coordinate, without shift, turn or scale.

    The error carries no similarity (the least-squares similarity fit of the real layout onto
    the nominal one is the identity): a shift, rotation or scale of the whole layout is not an
    error of the file but a choice of its frame.

    Parameters
    ----------
    leds : ndarray of shape (N, 3)
        Nominal layout, mm.
    std_mm : float
        Standard deviation of the in-plane (x, y) errors, mm.
    height_std_mm : float, optional
        Standard deviation of the z errors (LEDs off the nominal plane); default ``std_mm``.
    rng : int, Generator or None

    Returns
    -------
    ndarray of shape (N, 3)
    """
    rng = np.random.default_rng(rng)
    X0 = np.asarray(leds, dtype=np.float64)
    hz = std_mm if height_std_mm is None else height_std_mm
    if not (np.isfinite(std_mm) and std_mm >= 0 and np.isfinite(hz) and hz >= 0):
        raise InputError(f"layout errors must be >= 0 mm, got {std_mm!r}, {hz!r}", "--led-error")
    X = X0 + rng.standard_normal(X0.shape) * np.array([std_mm, std_mm, hz])
    for _ in range(3):  # the similarity fit is nonlinear in scale: converge to the identity
        s, R, t = similarity_fit(X, X0)
        X = s * X @ R.T + t
    return X


def perturbed_camera(
    camera: Camera,
    focal_rel_std: float = 0.0,
    centre_std_px: float = 0.0,
    k1_std: float = 0.0,
    rng=None,
) -> Camera:
    """The real camera behind a camera file whose calibration erred by the given std.

    Parameters
    ----------
    camera : Camera
        The camera file's.
    focal_rel_std : float
        Relative std of fx and fy (independent).
    centre_std_px : float
        Std of cx and cy, px.
    k1_std : float
        Std of k1.
    rng : int, Generator or None

    Returns
    -------
    Camera
    """
    rng = np.random.default_rng(rng)
    K = camera.camera_matrix.copy()
    K[0, 0] *= 1.0 + focal_rel_std * rng.standard_normal()
    K[1, 1] *= 1.0 + focal_rel_std * rng.standard_normal()
    K[0, 2] += centre_std_px * rng.standard_normal()
    K[1, 2] += centre_std_px * rng.standard_normal()
    d = np.zeros(5) if camera.dist_coeffs.size == 0 else camera.dist_coeffs.copy()
    d[0] += k1_std * rng.standard_normal()
    return Camera(K, d, camera.width, camera.height)


@dataclass(frozen=True)
class Imperfections:
    """How far a simulated pen is from its files (std of each error).

    Parameters
    ----------
    led_error_mm : float
        In-plane (x, y) error of each LED coordinate, mm.
    led_height_error_mm : float or None
        Height (z) error of each LED, mm; None: ``led_error_mm``.
    focal_error : float
        Relative error of fx and fy.
    centre_error_px : float
        Error of cx and cy, px.
    k1_error : float
        Error of k1.
    declare : bool
        Write these std into the files (the target's ``led_std``, the camera's
        ``intrinsics_std``), as a user who knows their files' accuracy would.
    """

    led_error_mm: float = 0.0
    led_height_error_mm: float | None = None
    focal_error: float = 0.0
    centre_error_px: float = 0.0
    k1_error: float = 0.0
    declare: bool = True

    def __post_init__(self):
        for name in ("led_error_mm", "focal_error", "centre_error_px", "k1_error"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise InputError(f"{name} must be a number >= 0, got {v!r}")

    @property
    def height_mm(self) -> float:
        return self.led_error_mm if self.led_height_error_mm is None else self.led_height_error_mm


# A real pen as the issue measured it: LEDs 0.02 mm off their file in every coordinate, a camera
# calibration good to 0.03 % in focal length and 1 px in the principal point.
REALISTIC = Imperfections(0.02, 0.02, 3e-4, 1.0, 0.0)

# A real pen's LED images (RenderOptions' fields): 1 % pixel response non-uniformity, an emitting
# centre that moves 0.02 mm with the view (led_depth_mm: the target file that goes with these
# images declares it as led_depth), 0.04 px centring jitter.
REALISTIC_RENDERING: dict[str, Any] = {
    "prnu": 0.01,
    "led_depth_mm": 0.02,
    "centre_jitter_px": 0.04,
}


def imperfect_files(target, camera, imperfections: Imperfections, rng=None):
    """A real pen behind a target file and a camera file: (target, camera, real_leds, real_camera).

    Parameters
    ----------
    target : Target
        The file's (nominal) target.
    camera : Camera
        The file's camera.
    imperfections : Imperfections
    rng : int, Generator or None

    Returns
    -------
    target, camera
        The files, carrying the declared std when ``imperfections.declare``.
    real_leds : ndarray of shape (N, 3)
        The real layout, target frame, mm.
    real_camera : Camera
    """
    rng = np.random.default_rng(rng)
    imp = imperfections
    real_leds = perturbed_layout(target.leds, imp.led_error_mm, imp.height_mm, rng)
    real_cam = perturbed_camera(camera, imp.focal_error, imp.centre_error_px, imp.k1_error, rng)
    if imp.declare:
        if imp.led_error_mm > 0 or imp.height_mm > 0:
            led_std = [imp.led_error_mm, imp.led_error_mm, imp.height_mm]
            target = dataclasses.replace(target, led_std=led_std)
        if imp.focal_error > 0 or imp.centre_error_px > 0 or imp.k1_error > 0:
            K = camera.camera_matrix
            std = np.array(
                [K[0, 0] * imp.focal_error, K[1, 1] * imp.focal_error, imp.centre_error_px,
                 imp.centre_error_px, imp.k1_error]
            )  # fmt: skip
            camera = dataclasses.replace(camera, intrinsics_std=std)
    return target, camera, real_leds, real_cam


def imperfect_spec(spec, imperfections: Imperfections, rng=None):
    """The scene of a real pen: real layout and camera drawn off the files' nominal ones.

    Parameters
    ----------
    spec : lightpen.simulate.scene.SceneSpec
        With the nominal (file) target and camera.
    imperfections : Imperfections
    rng : int, Generator or None

    Returns
    -------
    SceneSpec
        ``true_leds`` and ``true_camera`` set; the file target and camera carry the declared
        std when ``imperfections.declare``.
    """
    target, camera, real_leds, real_cam = imperfect_files(
        spec.target, spec.camera, imperfections, rng
    )
    return dataclasses.replace(
        spec, target=target, camera=camera, true_leds=real_leds, true_camera=real_cam
    )
