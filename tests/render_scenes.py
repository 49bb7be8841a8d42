"""Small rendered scenes for the renderer and detection tests (kept small so tests stay fast).

The paper's Table 1 target seen by a 512 x 720 px camera with f = 1800 px at 1200 mm: LEDs of
5 mm are spots of about 7.5 px, the bar is about 375 px long.
"""

from __future__ import annotations

import numpy as np

from lightpen.camera import Camera
from lightpen.simulate import PoseSpec, SceneSpec, simulate_session
from lightpen.simulate.render import RenderOptions, led_ellipses, render_camera
from lightpen.target import builtin_target

WIDTH, HEIGHT, FOCAL = 512, 720, 1800.0


def small_camera(dist=None) -> Camera:
    K = np.array([[FOCAL, 0.0, (WIDTH - 1) / 2], [0.0, FOCAL, (HEIGHT - 1) / 2], [0.0, 0.0, 1.0]])
    return Camera(K, np.zeros(5) if dist is None else np.asarray(dist, float), WIDTH, HEIGHT)


def small_spec(n1: int = 4, n2: int = 4, dist=None, angle_noise: float = 1.0) -> SceneSpec:
    g1 = [PoseSpec(1, float(g), 0.0) for g in np.linspace(-20.0, 20.0, n1)]
    g2 = [PoseSpec(2, 0.0, float(b)) for b in np.linspace(0.0, 30.0, n2)]
    return SceneSpec(
        camera=small_camera(dist),
        target=builtin_target("paper-table1"),
        true_tip=np.array([-19.271, -0.234, -0.967]),
        pivot=np.array([0.0, 210.0, 1200.0]),
        poses=tuple(g1 + g2),
        angle_noise_deg=angle_noise,
    )


def small_session(seed: int = 0, **kw):
    return simulate_session(small_spec(**kw), seed)


def clear_of_border(session, k: int, options: RenderOptions, margin: float = 3.0) -> np.ndarray:
    """LEDs of frame k whose whole spot (ellipse + 4 PSF stds + margin) lies inside the frame."""
    cam = render_camera(session.spec.camera, options.size)
    _, centres, maps, _ = led_ellipses(
        cam,
        session.truth.rotations[k],
        session.truth.translations[k],
        session.spec.target.leds,
        0.5 * options.led_diameter_mm,
    )
    half = np.sqrt((maps * maps).sum(axis=2)) + 4 * options.psf_sigma_px + margin
    lo, hi = centres - half, centres + half
    return (
        (lo[:, 0] >= 0)
        & (lo[:, 1] >= 0)
        & (hi[:, 0] <= cam.width - 1)
        & (hi[:, 1] <= cam.height - 1)
    )
