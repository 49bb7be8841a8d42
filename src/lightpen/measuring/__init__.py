"""Measuring with a calibrated pen: frames in, measured points with their uncertainty out.

One module per stage: :mod:`~lightpen.measuring.sources` (image files, videos, live and GenICam
cameras), :mod:`~lightpen.measuring.frames` (detection and the tip per frame),
:mod:`~lightpen.measuring.still` (still windows averaged into points),
:mod:`~lightpen.measuring.run` (the run, step by step) and
:mod:`~lightpen.measuring.simulated` (runs of the pen touching known points, for tests).
"""

from .frames import FrameOutcome, measure_frame, measure_images, measure_observations
from .run import MeasureResult, Step, measure_points, run_steps
from .sources import GenICamCamera, ImageFiles, LiveCamera, SourceFrame, VideoFile, to_grey
from .still import AveragedPoint, StillAverager, StillConfig, WindowState, average_measurements

__all__ = [
    "AveragedPoint",
    "FrameOutcome",
    "GenICamCamera",
    "ImageFiles",
    "LiveCamera",
    "MeasureResult",
    "SourceFrame",
    "StillAverager",
    "StillConfig",
    "Step",
    "VideoFile",
    "WindowState",
    "average_measurements",
    "measure_frame",
    "measure_images",
    "measure_observations",
    "measure_points",
    "run_steps",
    "to_grey",
]
