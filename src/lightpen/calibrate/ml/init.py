"""Deprecated alias of :mod:`lightpen.calibrate.ml.initial_poses` (the joint fit's initial
poses; the old name read as the package's ``__init__``): importing it gives its names, under
their new and their old private names, with a DeprecationWarning."""

from __future__ import annotations

import warnings

from .initial_poses import *  # noqa: F403
from .initial_poses import __all__  # noqa: F401
from .initial_poses import ambiguous_frames as _ambiguous_frames  # noqa: F401
from .initial_poses import choose_flips as _choose_flips  # noqa: F401
from .initial_poses import collective_flip as _collective_flip  # noqa: F401
from .initial_poses import initialize as _initialize  # noqa: F401
from .initial_poses import refuse_too_few as _too_few  # noqa: F401

warnings.warn(
    "lightpen.calibrate.ml.init is now lightpen.calibrate.ml.initial_poses",
    DeprecationWarning,
    stacklevel=2,
)
