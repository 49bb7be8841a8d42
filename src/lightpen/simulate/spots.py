"""Deprecated alias of :mod:`lightpen.simulate.detections` (detected spots with ground truth,
without images; the old name was also that of :mod:`lightpen.detect.spots`): importing it gives
the same names, with a DeprecationWarning."""

from __future__ import annotations

import warnings

from .detections import *  # noqa: F403
from .detections import __all__  # noqa: F401

warnings.warn(
    "lightpen.simulate.spots is now lightpen.simulate.detections", DeprecationWarning, stacklevel=2
)
