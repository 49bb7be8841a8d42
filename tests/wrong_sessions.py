"""Simulated sessions whose camera or target file does not describe them (issue 23).

Each builder returns a :class:`Wrong`: the files a user would give (``camera``, ``target``),
the frames, the true tip expressed in the frame the target file defines, and the cause the
refusal must name (``cause``, one of :data:`CAUSES`). Shared by the tests and
``benchmarks/wrong_files.py``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from lightpen.camera import Camera
from lightpen.geometry import similarity_fit
from lightpen.observations import Frame
from lightpen.simulate import PoseSpec, SceneSpec, paper_camera, preset, simulate_session
from lightpen.simulate.imperfect import REALISTIC, imperfect_spec
from lightpen.target import Target

__all__ = ["Wrong", "CAUSES", "BUILDERS", "CLEAN", "cross_spec"]

CAUSES = ("layout", "led", "distortion", "camera", "moved", "pivot")


@dataclass(frozen=True)
class Wrong:
    """A session and the files given with it.

    Parameters
    ----------
    camera : Camera
        The camera file.
    target : Target
        The target file.
    frames : list of Frame
    tip : ndarray of shape (3,)
        The true tip in the target file's frame, mm (NaN: there is none, e.g. a measuring run).
    cause : str
        What a refusal must blame (:data:`CAUSES`).
    label : str
    other_tip : ndarray of shape (3,) or None
        A second true tip, as true as ``tip`` (a knocked probe's after the knock).
    """

    camera: Camera
    target: Target
    frames: list
    tip: np.ndarray
    cause: str
    label: str
    other_tip: np.ndarray | None = None


CROSS = Target(
    "cross",
    np.array(
        [[60, 0, 0], [100, 0, 0], [140, 0, 0], [180, 0, 0], [120, -40, 0], [120, 40, 0]],
        dtype=float,
    ),
)


def cross_spec(rng=None) -> SceneSpec:
    """benchmarks/tip_calibration.py's third setup: a cross target on a wide-angle lens."""
    K = np.array([[2400.0, 0, 639.5], [0, 2400.0, 511.5], [0, 0, 1]])
    cam = Camera(K, np.array([-0.25, 0.12, 0.0008, -0.0005, 0.0]), 1280, 1024)
    g1 = [PoseSpec(1, float(g), 0.0) for g in np.linspace(-35, 35, 15)]
    g2 = [PoseSpec(2, 0.0, float(b)) for b in np.linspace(0, 30, 15)]
    return SceneSpec(
        camera=cam, target=CROSS, true_tip=np.array([1.2, -0.6, -2.0]),
        pivot=np.array([5.0, 60.0, 800.0]), poses=tuple(g1 + g2), angle_noise_deg=1.0,
        pixel_noise=0.1, clip_to_image=True,
    )  # fmt: skip


def _base(setup: str, rng) -> SceneSpec:
    if setup == "cross":
        return cross_spec(rng)
    return preset(setup, rng)


def _in_file_frame(real: np.ndarray, file_leds: np.ndarray, tip: np.ndarray) -> np.ndarray:
    """The true tip in the frame of a target file whose layout differs from the real one."""
    s, R, t = similarity_fit(real, file_leds)
    return s * R @ tip + t


def wrong_heights(rng, setup="paper-experiment", height_mm=1.0) -> Wrong:
    """A planar real target; the file has its LEDs at +-height_mm, alternating."""
    spec = _base(setup, rng)
    real = spec.target.leds
    sign = np.where(np.arange(len(real)) % 2 == 0, 1.0, -1.0)
    file_leds = real.copy()
    file_leds[:, 2] += sign * height_mm
    target = dataclasses.replace(spec.target, leds=file_leds)
    spec = dataclasses.replace(spec, target=target, true_leds=real)
    s = simulate_session(spec, rng)
    tip = _in_file_frame(real, file_leds, s.truth.tip)
    return Wrong(spec.camera, target, s.frames, tip, "layout", f"heights +-{height_mm:g} mm")


def wrong_led(rng, setup="paper-experiment", shift_mm=1.0, led=None) -> Wrong:
    """One LED of the file off its real place by ``shift_mm`` (in the plane)."""
    spec = _base(setup, rng)
    real = spec.target.leds
    i = int(rng.integers(len(real))) if led is None else led
    a = rng.uniform(0, 2 * np.pi)
    file_leds = real.copy()
    file_leds[i, :2] += shift_mm * np.array([np.cos(a), np.sin(a)])
    target = dataclasses.replace(spec.target, leds=file_leds)
    spec = dataclasses.replace(spec, target=target, true_leds=real)
    s = simulate_session(spec, rng)
    tip = _in_file_frame(real, file_leds, s.truth.tip)
    return Wrong(spec.camera, target, s.frames, tip, "led", f"LED {i + 1} {shift_mm:g} mm off")


def wrong_distortion_sign(rng, setup="cross") -> Wrong:
    """The camera file's distortion with the wrong sign (a wide-angle lens)."""
    spec = _base(setup, rng)
    if setup != "cross":
        spec = dataclasses.replace(spec, camera=paper_camera(dist=[-0.8, 3.0, 0.0, 0.0, -5.0]))
    real = spec.camera
    file_cam = Camera(real.camera_matrix, -real.dist_coeffs, real.width, real.height)
    spec = dataclasses.replace(spec, camera=file_cam, true_camera=real)
    s = simulate_session(spec, rng)
    return Wrong(file_cam, spec.target, s.frames, s.truth.tip, "distortion", "distortion sign")


def wrong_focal(rng, setup="cross", rel=0.05, declared=None) -> Wrong:
    """The camera file's focal length off by ``rel``; ``declared``: the relative std of fx and
    fy the file declares (its ``intrinsics_std``), None for none."""
    spec = _base(setup, rng)
    real = spec.camera
    K = real.camera_matrix.copy()
    K[0, 0] *= 1 + rel
    K[1, 1] *= 1 + rel
    std = None if declared is None else np.array([K[0, 0], K[1, 1], 0.0, 0.0]) * declared
    file_cam = Camera(K, real.dist_coeffs, real.width, real.height, intrinsics_std=std)
    spec = dataclasses.replace(spec, camera=file_cam, true_camera=real)
    s = simulate_session(spec, rng)
    return Wrong(file_cam, spec.target, s.frames, s.truth.tip, "camera", f"focal {rel:+.0%}")


def wrong_aspect(rng, setup="paper-experiment", rel=0.001, declared=None) -> Wrong:
    """The camera file's fx and fy off by ``rel`` in opposite ways (fx the file's times
    1 + rel, fy times 1 - rel: the pixels' aspect); ``declared``: the relative std of fx and fy
    the file declares, None for none."""
    spec = _base(setup, rng)
    real = spec.camera
    K = real.camera_matrix.copy()
    K[0, 0] *= 1 + rel
    K[1, 1] *= 1 - rel
    std = None if declared is None else np.array([K[0, 0], K[1, 1], 0.0, 0.0]) * declared
    file_cam = Camera(K, real.dist_coeffs, real.width, real.height, intrinsics_std=std)
    spec = dataclasses.replace(spec, camera=file_cam, true_camera=real)
    s = simulate_session(spec, rng)
    return Wrong(file_cam, spec.target, s.frames, s.truth.tip, "camera", f"aspect {rel:+.2%}")


def knocked(rng, setup="paper-experiment", shift_mm=1.0, direction=None) -> Wrong:
    """The probe knocked by ``shift_mm`` between group 1 and group 2 (the tip moved on the
    target, along ``direction`` or a random one; the cone stays where it was). The truth is
    group 1's tip, or group 2's (``other_tip``): a move along an axis that only one group sees
    leaves that axis to it."""
    spec = _base(setup, rng)
    d = rng.normal(size=3)
    if direction is not None:
        d = np.asarray(direction, dtype=np.float64)
    d *= shift_mm / np.linalg.norm(d)
    seed = int(rng.integers(2**31))
    a = simulate_session(spec, seed)
    b = simulate_session(dataclasses.replace(spec, true_tip=spec.true_tip + d), seed)
    frames = [f for f in a.frames if f.group == 1] + [f for f in b.frames if f.group == 2]
    label = f"knocked {shift_mm:g} mm"
    return Wrong(spec.camera, spec.target, frames, a.truth.tip, "moved", label, b.truth.tip)


def measuring_run(rng, distance=1900.0, side=100.0) -> Wrong:
    """A measuring run (the pen resting on the corners of a square) given to calibrate."""
    from lightpen.simulate.touches import TouchSpec, camera_around, simulate_touches
    from lightpen.target import builtin_target

    target = builtin_target("paper-table1").with_tip(np.array([-19.271, -0.234, -0.967]))
    from lightpen.simulate.touches import square_corners

    pts = square_corners([0.0, 100.0, distance], side, 30.0)
    spec = TouchSpec(paper_camera(), target, pts, still_frames=5, pixel_noise=0.05)
    spec = dataclasses.replace(spec, camera=camera_around(spec, 10500.0, rng=rng))
    run = simulate_touches(spec, rng)
    frames = [Frame(f.name, f.points) for f in run.frames]
    return Wrong(spec.camera, target, frames, np.full(3, np.nan), "pivot", "measuring run")


BUILDERS = {
    "layout heights": wrong_heights,
    "one LED": wrong_led,
    "distortion sign": wrong_distortion_sign,
    "focal length": wrong_focal,
    "pixel aspect": wrong_aspect,
    "knocked probe": knocked,
    "measuring run": measuring_run,
}


def clean(rng, setup: str) -> tuple:
    """A clean session: (camera, target, frames, true tip). ``setup``: a preset, ``cross`` or
    ``realistic`` (the experiment with a real pen's errors, declared in the files)."""
    if setup == "realistic":
        spec = imperfect_spec(preset("paper-experiment", rng), REALISTIC, rng)
    else:
        spec = _base(setup, rng)
    s = simulate_session(spec, rng)
    return spec.camera, spec.target, s.frames, s.truth.tip


CLEAN = ("paper-simulation", "paper-experiment", "cross", "realistic")
