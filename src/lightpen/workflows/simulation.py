"""The simulated session's writer: a preset simulated and written as ``lightpen simulate`` does.

``lightpen simulate``, ``lightpen demo --out`` and the tests write a session folder with the same
functions: ``camera.yaml``, ``target.yaml``, ``observations.json`` and ``truth.json``
(:class:`lightpen.truth.Truth`). The only workflow that imports the simulator.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any

import numpy as np

from ..camera import save_camera
from ..observations import save_observations
from ..simulate import preset, simulate_session
from ..target import save_target
from ..truth import TRUTH_FILE

__all__ = [
    "SESSION_FILES",
    "RenderedSession",
    "build_session",
    "demo_render_options",
    "detect_rendered",
    "render_options",
    "rendered_target",
    "write_session",
]

SESSION_FILES = ("camera.yaml", "target.yaml", "observations.json", TRUTH_FILE)


def render_options(realistic: bool = False, pixel_noise: float | None = None):
    """Rendering of ``simulate --images`` and ``demo``: ``pixel_noise`` becomes the spots'
    centring jitter (the images then centre to about that noise), ``realistic`` adds a moving
    LED centre (an apparent depth, :func:`rendered_target` declares it), pixel response
    non-uniformity and 0.04 px jitter."""
    from ..simulate.imperfect import REALISTIC_RENDERING
    from ..simulate.render import RenderOptions

    extra: dict[str, Any] = {}  # RenderOptions' float fields
    if realistic:
        extra = dict(REALISTIC_RENDERING)
    if pixel_noise is not None:
        extra["centre_jitter_px"] = pixel_noise
    return RenderOptions(**extra)


def demo_render_options(ideal: bool = False):
    """``lightpen demo``'s rendering: :func:`render_options` of a real pen (unless ``ideal``)
    with a reflection and 20 hot pixels per frame."""
    return dataclasses.replace(render_options(not ideal), reflections=1, hot_pixels=20)


def build_session(
    name, seed, pixel_noise=None, angle_noise=None, drop_prob=None, imperfections=None
):
    """Simulate a preset with optional overrides; one seed drives scene and noise.

    Parameters
    ----------
    name : str
        A preset of :data:`lightpen.simulate.PRESETS`.
    seed : int
        Passed to ``np.random.default_rng``.
    pixel_noise, angle_noise, drop_prob : float, optional
        Override the preset's image noise (px), pose-angle noise (deg) and the probability
        that an LED is not seen.
    imperfections : lightpen.simulate.imperfect.Imperfections, optional
        A real pen's errors (None: a perfect pen).

    Returns
    -------
    lightpen.simulate.Session
    """
    rng = np.random.default_rng(seed)
    spec = preset(name, rng)
    if imperfections is not None:
        from ..simulate.imperfect import imperfect_spec

        spec = imperfect_spec(spec, imperfections, rng)
    changes: dict[str, float] = {}
    if pixel_noise is not None:
        changes["pixel_noise"] = pixel_noise
    if angle_noise is not None:
        changes["angle_noise_deg"] = angle_noise
    if drop_prob is not None:
        changes["drop_prob"] = drop_prob
    spec = dataclasses.replace(spec, **changes)
    return simulate_session(spec, rng)


def rendered_target(target, options):
    """The target file of rendered frames: ``target`` with the LEDs' size and apparent depth as
    ``options`` (a :class:`lightpen.simulate.render.RenderOptions`) draws them, as
    ``simulate --images`` writes it; detection corrects both offsets from it.

    Returns
    -------
    Target
    """
    return dataclasses.replace(
        target, led_diameter_mm=options.led_diameter_mm, led_depth_mm=options.led_depth_mm
    )


@dataclasses.dataclass(frozen=True)
class RenderedSession:
    """A session's rendered frames detected, beside the renderer's truth.

    Parameters
    ----------
    frames : list of Frame
        The identified frames, as ``calibrate`` would take them from the image files.
    rejected : dict of str to str
        Frame name -> why detection gave no frame.
    names : list of str
        Every rendered frame's name.
    shape : tuple of int
        The frames' (height, width), px.
    errors : ndarray of shape (K, N, 2)
        Detected minus true image point of every LED of every rendered frame, px (the truth:
        the projection of the LED centre); NaN where either is missing.
    true_points : ndarray of shape (K, N, 2)
        The renderer's truth, px (NaN where an LED was not drawn).
    cos_view : ndarray of shape (K, N)
        Cosine of each LED's view angle in the true pose.
    depth_offsets : ndarray of shape (K, N, 2)
        Image offset of each LED's apparent emitting centre per mm of apparent depth, in the
        true pose, px/mm (:func:`lightpen.model.led_image.emitting_centres`).
    poses : tuple of Pose
        The identification's pose of each of ``frames`` (the one detection subtracted the
        LEDs' image offsets at); empty if not recorded.
    """

    frames: list
    rejected: dict
    names: list
    shape: tuple
    errors: np.ndarray
    true_points: np.ndarray
    cos_view: np.ndarray
    depth_offsets: np.ndarray
    poses: tuple = ()

    @property
    def rms_px(self) -> float:
        """RMS distance of the detected LED centres from the truth, px (NaN if none)."""
        e = self.errors[np.all(np.isfinite(self.errors), axis=-1)]
        return float(np.sqrt(np.mean(np.sum(e**2, axis=1)))) if len(e) else float("nan")

    def residual_depth(self) -> tuple[float, float]:
        """The apparent LED depth the detected centres still carry, mm, and its std.

        The least-squares factor of :attr:`depth_offsets` in :attr:`errors` over every LED
        found: 0 if detection removed the emitting centres' motion with the view, the
        renderer's ``led_depth_mm`` if it left it in; its std from the residual scatter.
        """
        ok = np.all(np.isfinite(self.errors), axis=-1)
        g, r = self.depth_offsets[ok].ravel(), self.errors[ok].ravel()
        gg = float(g @ g)
        if gg == 0 or len(r) < 2:
            return float("nan"), float("nan")
        depth = float(g @ r) / gg
        noise = float(np.sum((r - depth * g) ** 2)) / (len(r) - 1)
        return depth, float(np.sqrt(noise / gg))


def detect_rendered(
    session, target, options, rng=None, progress=None, rendered=None
) -> RenderedSession:
    """Render every frame of a session, then detect and identify its LEDs as ``calibrate`` does.

    Parameters
    ----------
    session : lightpen.simulate.Session
    target : Target
        The target file detection is given (:func:`rendered_target`: the rendered LEDs' size
        and apparent depth, which detection corrects).
    options : lightpen.simulate.render.RenderOptions
    rng : int, Generator or None
        The rendering's randomness.
    progress : callable, optional
        ``progress(stage, done, total)``, stage ``render`` or ``detect``.
    rendered : list, optional
        The frames :func:`lightpen.simulate.render.render_session` already rendered with
        ``options`` (then not rendered again).

    Returns
    -------
    RenderedSession
    """
    from ..detect import DetectOptions, FrameDetector
    from ..model.led_image import disc_images, perspective_offsets
    from ..observations import Frame
    from ..simulate.render import render_camera, render_session

    spec, truth = session.spec, session.truth
    if rendered is None:
        bar = (lambda k, n: progress("render", k, n)) if progress else None
        rendered = render_session(session, options, np.random.default_rng(rng), bar)
    detect = DetectOptions(centring="disc", led_diameter_mm=target.led_diameter_mm)
    detector = FrameDetector(target, spec.camera, detect)
    camera = render_camera(spec.real_camera, options.size)
    groups = {f.name: f.group for f in session.frames}
    frames, rejected, errors, cos_view, unit, poses = [], {}, [], [], [], []
    for k, (name, image, true_points) in enumerate(rendered):
        if progress is not None:
            progress("detect", k, len(rendered))
        result = detector(image)
        R, t = truth.rotations[k], truth.translations[k]
        cos_view.append(disc_images(camera, R, t, spec.real_leds, 1.0)[3])
        unit.append(perspective_offsets(camera, R, t, spec.real_leds, None, 1.0))
        if not result.ok:
            rejected[name] = result.reason
            errors.append(np.full(true_points.shape, np.nan))
            continue
        frames.append(Frame(name, result.points.copy(), groups[name]))
        poses.append(result.identification.pose)
        errors.append(result.points - true_points)
    return RenderedSession(
        frames, rejected, [r[0] for r in rendered], rendered[0][1].shape if rendered else (0, 0),
        np.array(errors), np.array([r[2] for r in rendered]), np.array(cos_view), np.array(unit),
        tuple(poses),
    )  # fmt: skip


def write_session(
    session, folder: str, led_diameter_mm: float | None = None, led_depth_mm: float = 0.0
) -> None:
    """Write camera.yaml, target.yaml, observations.json and truth.json into ``folder``.

    Parameters
    ----------
    session : lightpen.simulate.Session
    folder : str
        Created if missing.
    led_diameter_mm : float, optional
        The LED size of rendered frames, written into target.yaml (None: the scene target's
        own, unknown for the built-in target).
    led_depth_mm : float
        The LEDs' apparent depth in rendered frames, written into target.yaml when not 0.
    """
    os.makedirs(folder, exist_ok=True)
    spec = session.spec
    save_camera(spec.camera, os.path.join(folder, "camera.yaml"))
    target, comment = spec.target, "nominal target"
    if led_diameter_mm is not None:
        target = target.with_led_diameter(led_diameter_mm)
        comment += f"; LEDs of {led_diameter_mm:g} mm as rendered"
    if led_depth_mm != 0:
        target = dataclasses.replace(target, led_depth_mm=led_depth_mm)
        comment += f"; LEDs {led_depth_mm:g} mm deep as rendered"
    save_target(target, os.path.join(folder, "target.yaml"), comment=comment)
    save_observations(session.frames, os.path.join(folder, "observations.json"))
    session.truth.save(os.path.join(folder, TRUTH_FILE))
