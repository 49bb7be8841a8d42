"""Frames to observations: spots, centres and identities per frame, for one image or many.

* :func:`detect_frame`: one image in memory -> :class:`FrameDetection`.
* :class:`FrameDetector`: the same for a sequence, seeding each frame's identification with the
  LEDs predicted from the last identified frames (and the last pose) and, in tracking mode
  (``DetectOptions(track=True)``), searching only windows around them (falling back to the
  whole frame when that fails).
* :func:`detect_images`: image files, folders or globs -> observation frames and the rejected
  frames with their reasons.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..camera import Camera
from ..errors import FrameRejected, InputError
from ..model.led_image import perspective_offsets
from ..observations import Frame
from ..target import Target
from . import _jit
from .identify import Identification, Pose, identify
from .images import expand_paths, frame_name, read_frame_image
from .options import DetectOptions
from .overlay import OverlayWriter
from .spots import BackgroundStats, Spots, find_spots

__all__ = ["FrameDetection", "FrameDetector", "detect_frame", "detect_images"]


@dataclass(frozen=True)
class FrameDetection:
    """What detection made of one frame.

    Parameters
    ----------
    identification : Identification
        LED points (raw px, NaN where not found) and, if rejected, the reason.
    spots : Spots or None
        Every LED-like spot with its quality record (None if the frame was rejected before).
    tracked : bool
        Found by the tracking-mode window search.
    """

    identification: Identification
    spots: Spots | None = None
    tracked: bool = False

    @property
    def ok(self) -> bool:
        return self.identification.ok

    @property
    def reason(self) -> str | None:
        return self.identification.reason

    @property
    def points(self) -> np.ndarray:
        return self.identification.points


def _rejected(n: int, reason: str) -> FrameDetection:
    return FrameDetection(Identification(np.full(n, -1), np.full((n, 2), np.nan), reason=reason))


def _check_image(image: np.ndarray, camera: Camera | None) -> str | None:
    if not isinstance(image, np.ndarray) or image.ndim != 2:
        return "not a 2D grey image"
    if image.dtype not in (np.uint8, np.uint16):
        return f"unsupported pixel type {image.dtype} (expected 8- or 16-bit grey)"
    if camera is not None and (image.shape[1], image.shape[0]) != (camera.width, camera.height):
        return (
            f"image is {image.shape[1]} x {image.shape[0]} px but the camera file is for "
            f"{camera.width} x {camera.height}"
        )
    return None


def detect_frame(
    image: np.ndarray,
    target: Target,
    camera: Camera | None = None,
    options: DetectOptions | None = None,
    seed: np.ndarray | None = None,
    seed_pose=None,
) -> FrameDetection:
    """Find, centre and identify the target's LEDs in one grey image.

    Parameters
    ----------
    image : ndarray of shape (H, W), uint8 or uint16
    target : Target
    camera : Camera, optional
    options : DetectOptions, optional
    seed : ndarray of shape (N, 2), optional
        A previous frame's LED points (or their prediction for this frame), px.
    seed_pose : lightpen.pose.Pose, optional
        That frame's pose (see :func:`lightpen.detect.identify`).
    """
    options = options or DetectOptions()
    _jit.refresh()  # the compiled kernels once a background compile is done
    bad = _check_image(image, camera)
    if bad:
        return _rejected(target.n_leds, bad)
    try:
        spots = find_spots(image, options)
    except FrameRejected as exc:
        return _rejected(target.n_leds, exc.reason)
    size = (image.shape[1], image.shape[0])
    ident = identify(spots.xy, target, camera, options, seed, seed_pose, frame_size=size)
    if not ident.ok:
        border = sum(spots.dropped.get(k, 0) for k in _BORDER)
        if border:
            ident = dataclasses.replace(
                ident,
                reason=f"{ident.reason} ({border} spot{'s' if border > 1 else ''} cut by or "
                "too close to the image border dropped)",
            )
    return FrameDetection(_corrected(ident, target, camera, options), spots)


_BORDER = ("cut by the image border", "too close to the image border")


def _corrected(ident: Identification, target, camera, options: DetectOptions) -> Identification:
    """Subtract each LED image's offset from its centre's projection: the disc's perspective
    offset (needs the LED size) and the apparent emitting depth (``target.led_depth_mm``),
    at the identification's pose."""
    diameter, depth = options.led_diameter_mm, target.led_depth_mm
    if diameter is None and depth == 0:
        return ident
    if not ident.ok or ident.pose is None or camera is None:
        return ident
    pose = ident.pose
    off = perspective_offsets(camera, pose.R, pose.t, target.leds, diameter, depth)
    return dataclasses.replace(ident, points=ident.points - off)


class FrameDetector:
    """Detection for a sequence of frames; remembers the last identified frames.

    Each frame's identification is seeded with the LEDs predicted from the last two frames if
    both were identified (constant velocity), else the last identified frame's, and its pose. In
    tracking mode (``DetectOptions(track=True)``) only windows of ``track_radius_px`` (plus the
    spot size) around the predicted LEDs are searched, with the last full frame's background
    statistics; if that fails, the whole frame is searched and identified afresh.

    Parameters
    ----------
    target : Target
    camera : Camera, optional
    options : DetectOptions, optional
    """

    def __init__(
        self, target: Target, camera: Camera | None = None, options: DetectOptions | None = None
    ):
        self.target = target
        self.camera = camera
        self.options = options or DetectOptions()
        self.reset()

    def reset(self) -> None:
        """Forget the last frames (the next frame is searched whole and identified afresh)."""
        self._last: np.ndarray | None = None
        self._prev: np.ndarray | None = None
        self._streak = False
        self._pose: Pose | None = None
        self._stats: BackgroundStats | None = None
        self._radius = 0.0

    def _predicted(self) -> np.ndarray | None:
        """This frame's LEDs from the last two identified frames (NaN where unknown)."""
        if self._last is None or self._prev is None:
            return self._last
        pred = 2.0 * self._last - self._prev
        return np.where(np.isfinite(pred), pred, self._last)

    def __call__(self, image: np.ndarray) -> FrameDetection:
        """Detect one frame of the sequence."""
        opt = self.options
        _jit.refresh()
        result = None
        seed = self._predicted() if opt.seed else None
        if opt.track and self._last is not None and self._stats is not None:
            bad = _check_image(image, self.camera)
            if bad:
                self._streak = False
                return _rejected(self.target.n_leds, bad)
            # (tracking needs a last frame: _predicted is then that frame at least)
            predicted = seed if seed is not None else self._predicted()
            result = None if predicted is None else self._tracked(image, predicted)
            if result is None:
                seed = None  # the tracked seed failed: search the frame afresh
        if result is None or not result.ok:
            result = detect_frame(image, self.target, self.camera, opt, seed, self._pose)
        if result.ok:
            # A velocity needs two consecutive identified frames (_streak: the last one was).
            self._prev = self._last if self._streak else None
            self._last = result.points
            self._streak = True
            self._pose = result.identification.pose
            spots = result.spots
            if spots is not None:  # (an identified frame has its spots)
                if not result.tracked:
                    self._stats = spots.stats
                idx = result.identification.index
                areas = spots.area[idx[idx >= 0]]
                self._radius = float(np.sqrt(areas.max() / np.pi)) if len(areas) else 0.0
        else:
            self._streak = False
        return result

    def _tracked(self, image: np.ndarray, predicted: np.ndarray) -> FrameDetection | None:
        opt = self.options
        half = opt.track_radius_px + 2.0 * self._radius + opt.margin_px + 2.0
        centres = predicted[np.all(np.isfinite(predicted), axis=1)]
        windows = [(x - half, y - half, x + half + 1, y + half + 1) for x, y in centres.tolist()]
        try:
            spots = find_spots(image, opt, search=windows, stats=self._stats)
        except FrameRejected:
            return None
        ident = identify(spots.xy, self.target, self.camera, opt, predicted, self._pose, False)
        if not ident.ok:
            return None
        return FrameDetection(_corrected(ident, self.target, self.camera, opt), spots, tracked=True)


def detect_images(
    paths: list[str],
    target: Target,
    camera: Camera | None = None,
    options: DetectOptions | None = None,
    group: int | None = None,
    progress=None,
    overlay: str | None = None,
) -> tuple[list[Frame], dict[str, str]]:
    """Detect the target's LEDs in image files.

    Parameters
    ----------
    paths : list of str
        Image files, folders (all their image files) and glob patterns.
    target : Target
    camera : Camera, optional
        Strongly advised: identification then checks a full pose on undistorted points (the
        paper's bar cannot be verified by a homography alone).
    options : DetectOptions, optional
    group : int, optional
        1 or 2, set on every frame.
    progress : callable, optional
        Called as ``progress(done, total)`` after each file.
    overlay : str, optional
        A folder: each readable frame's picture of its spots (kept or dropped, with the
        reason), identities and fitted pose is written there as ``<name>.png``
        (:mod:`lightpen.detect.overlay`).

    Returns
    -------
    frames : list of Frame
        One per identified image, named after its file without the extension, in file order;
        points are raw pixels, NaN for LEDs not found; ``pose_candidates`` is set where more
        than one pose fits (a bar seen with one LED off it, its flip left open).
    rejected : dict of str to str
        Frame name (or path given) -> the reason it gave no frame.

    Raises
    ------
    InputError
        If the paths name no image file at all.

    Examples
    --------
    In a folder where ``lightpen simulate --preset paper-experiment --images --out session``
    wrote a simulated session (the examples run as doctests: tests/test_docs_examples.py):

    >>> import lightpen
    >>> camera = lightpen.load_camera("session/camera.yaml")
    >>> target = lightpen.load_target("session/target.yaml")
    >>> frames, rejected = lightpen.detect_images(["session/group1"], target, camera, group=1)
    >>> len(frames), rejected, frames[0].name
    (11, {}, 'g1-00')
    >>> bool(frames[0].points[:, 0].min() > 0)  # raw pixels, every LED found
    True
    """
    if group is not None and (isinstance(group, bool) or group not in (1, 2)):
        raise InputError(f"group must be 1, 2 or None, got {group!r}", "group")
    options = options or DetectOptions()
    files, rejected = expand_paths(list(paths))
    if not files:
        where = ", ".join(str(p) for p in paths) if paths else "(no paths given)"
        detail = "; ".join(f"{k}: {v}" for k, v in rejected.items())
        raise InputError("no image files found" + (f" ({detail})" if detail else ""), where)
    detector = FrameDetector(target, camera, options)
    draw = OverlayWriter(overlay, target, camera, workers=2) if overlay else None
    frames: list[Frame] = []
    names: dict[str, str] = {}
    try:
        for k, path in enumerate(files):
            name = frame_name(path)
            if name in names:
                rejected[path] = f"frame name {name!r} already used by {names[name]}"
            else:
                names[name] = path
                try:
                    image = read_frame_image(path, options)
                except FrameRejected as exc:
                    rejected[name] = exc.reason
                    detector.reset()
                else:
                    result = detector(image)
                    if draw is not None:
                        draw(name, image, result)
                    if result.ok:
                        n_poses = len(result.identification.poses)
                        frames.append(
                            Frame(
                                name, result.points.copy(), group, n_poses if n_poses > 1 else None
                            )
                        )
                    else:
                        rejected[name] = result.reason or "not identified"
            if progress is not None:
                progress(k + 1, len(files))
    finally:
        if draw is not None:
            draw.close()  # every picture written before the frames are returned
    return frames, rejected
