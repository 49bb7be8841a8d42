"""Self-contained HTML reports with embedded figures (no network, no scripts).

``calibration_report(result, camera, target, frames, truth=None) -> str`` builds the page of a
calibration; ``write_calibration_report(path, ...)`` writes it atomically.
"""

from .calibration import calibration_report, write_calibration_report
from .residuals import FrameFit, FrameResiduals, frame_angles_deg, frame_residuals

__all__ = [
    "calibration_report",
    "write_calibration_report",
    "frame_residuals",
    "frame_angles_deg",
    "FrameFit",
    "FrameResiduals",
]
