"""Self-contained HTML reports with embedded figures (no network, no scripts).

``calibration_report(result, camera, target, frames, truth=None) -> str`` builds the page of a
calibration; ``write_calibration_report(path, ...)`` writes it atomically.
``measurement_report(result, camera, target, config, info, tip_cov) -> str`` builds the page of a
measuring run (``write_measurement_report(path, ...)`` writes it).
"""

from ..renamed import renamed_attributes
from .calibration_page import calibration_report, write_calibration_report
from .measurement import RunInfo, measurement_report, write_measurement_report
from .residuals import FrameFit, SessionResiduals, frame_angles_deg, frame_residuals

__all__ = [
    "calibration_report",
    "write_calibration_report",
    "measurement_report",
    "write_measurement_report",
    "RunInfo",
    "frame_residuals",
    "frame_angles_deg",
    "FrameFit",
    "SessionResiduals",
]


# deprecated names, kept as aliases (the frame types' glossary: README, "Layout")
__getattr__ = renamed_attributes(__name__, globals(), {"FrameResiduals": "SessionResiduals"})
