"""Probe-tip calibration methods; every one maps (camera, target, frames) to a result."""

from .pivot_frames import calibrate_pivot
from .ref8 import calibrate_ref8
from .result import CalibrationResult
from .two_step import TwoStepOptions, calibrate_two_step

METHODS = {
    "two-step": calibrate_two_step,
    "ref8": calibrate_ref8,
    "pivot": calibrate_pivot,
}
DEFAULT_METHOD = "two-step"

__all__ = [
    "CalibrationResult",
    "TwoStepOptions",
    "calibrate_two_step",
    "calibrate_ref8",
    "calibrate_pivot",
    "METHODS",
    "DEFAULT_METHOD",
]
