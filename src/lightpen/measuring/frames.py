"""Per-frame measuring: detection, then the tip in the camera frame with its covariance.

:func:`measure_images` runs a :class:`~lightpen.detect.FrameDetector` (which seeds and, in
tracking mode, windows each frame with the last one) over a frame source and measures every
identified frame with :func:`lightpen.measuring.tip.tip_in_camera`; :func:`measure_observations`
does the same from already detected LED points (an observations file). Both yield one
:class:`FrameMeasurement` per frame, measured or with the reason it could not be.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass

from ..camera import Camera
from ..detect import DetectOptions, FrameDetection, FrameDetector
from ..detect.overlay import OverlayWriter
from ..errors import DegenerateError
from ..observations import Frame, frame_problem
from ..renamed import renamed_attributes
from ..target import Target
from .sources import SourceFrame
from .tip import TipMeasurement, tip_in_camera

__all__ = [
    "FrameMeasurement",
    "measure_frame",
    "measure_source_frame",
    "measure_images",
    "measure_observations",
]


@dataclass(frozen=True)
class FrameMeasurement:
    """One frame of a measuring run.

    Parameters
    ----------
    name : str
    tip : TipMeasurement or None
        The tip in the camera frame with its covariance from image noise only (the calibration's
        share is added by whoever reports it); None if the frame gave no tip.
    reason : str or None
        Why ``tip`` is None (unreadable, LEDs not found or not identified, no pose).
    """

    name: str
    tip: TipMeasurement | None
    reason: str | None = None

    @property
    def ok(self) -> bool:
        return self.tip is not None


def measure_frame(
    camera: Camera, target: Target, frame: Frame, sigma_px: float | None = None
) -> FrameMeasurement:
    """Measure the tip in one frame of identified LED points.

    Parameters
    ----------
    camera : Camera
    target : Target
        With the calibrated tip.
    frame : Frame
    sigma_px : float, optional
        Known image noise per coordinate, px; default fitted from the frame's residuals.
    """
    problem = frame_problem(camera, frame)
    if problem is not None:
        return FrameMeasurement(frame.name, None, problem)
    try:
        return FrameMeasurement(frame.name, tip_in_camera(camera, target, frame, sigma_px))
    except DegenerateError as exc:
        reason = exc.message
        prefix = f"frame {frame.name!r}: "
        return FrameMeasurement(frame.name, None, reason.removeprefix(prefix))


def measure_images(
    frames: Iterable[SourceFrame],
    camera: Camera,
    target: Target,
    options: DetectOptions | None = None,
    sigma_px: float | None = None,
    overlay: str | None = None,
) -> Iterator[FrameMeasurement]:
    """Detect and measure every frame of a source, in order.

    Parameters
    ----------
    frames : iterable of SourceFrame
    camera : Camera
    target : Target
    options : DetectOptions, optional
    sigma_px : float, optional
    overlay : str, optional
        A folder: each frame's picture of its spots, identities and fitted pose is written
        there (:class:`lightpen.detect.overlay.OverlayWriter`).

    Yields
    ------
    FrameMeasurement
    """
    detector = FrameDetector(target, camera, options)
    draw = OverlayWriter(overlay, target, camera) if overlay else None
    for item in frames:
        outcome, result = measure_source_frame(item, detector, sigma_px)
        if draw is not None and result is not None and item.image is not None:
            draw(item.name, item.image, result)  # a result comes only from an image
        yield outcome


def measure_source_frame(
    item: SourceFrame, detector: FrameDetector, sigma_px: float | None = None
) -> tuple[FrameMeasurement, FrameDetection | None]:
    """Detect and measure one frame of a sequence with ``detector`` (its camera and target).

    Returns
    -------
    outcome : FrameMeasurement
    detection : FrameDetection or None
        What detection made of the frame (spots, identities), for a live display; None for a
        frame without an image.
    """
    if item.image is None:
        detector.reset()
        return FrameMeasurement(item.name, None, item.reason or "no image"), None
    result = detector(item.image)
    if not result.ok:
        return FrameMeasurement(item.name, None, result.reason or "LEDs not identified"), result
    if detector.camera is None:
        raise ValueError("the detector has no camera: measuring needs one")
    frame = Frame(item.name, result.points.copy())
    return measure_frame(detector.camera, detector.target, frame, sigma_px), result


def measure_observations(
    frames: Iterable[Frame], camera: Camera, target: Target, sigma_px: float | None = None
) -> Iterator[FrameMeasurement]:
    """Measure every frame of detected LED points (e.g. from an observations file), in order."""
    for frame in frames:
        yield measure_frame(camera, target, frame, sigma_px)


# deprecated names, kept as aliases (the frame types' glossary: README, "Layout")
__getattr__ = renamed_attributes(__name__, globals(), {"FrameOutcome": "FrameMeasurement"})
