"""Deprecated alias of :mod:`lightpen.report.calibration_page` (the calibration's HTML page;
the old name sat beside ``lightpen.calibrate``): importing it gives the same names, with a
DeprecationWarning."""

from __future__ import annotations

import warnings

from .calibration_page import *  # noqa: F403
from .calibration_page import __all__  # noqa: F401

warnings.warn(
    "lightpen.report.calibration is now lightpen.report.calibration_page",
    DeprecationWarning,
    stacklevel=2,
)
