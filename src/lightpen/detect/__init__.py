"""From pixels to observations: LED spots, sub-pixel centres and LED identities.

Stages (one module each): :mod:`~lightpen.detect.spots` (threshold from background statistics,
connected components, quality record per spot), :mod:`~lightpen.detect.centroid` (sub-pixel
centre), :mod:`~lightpen.detect.identify` with :mod:`~lightpen.detect.hypotheses` (which spot is
which LED), :mod:`~lightpen.detect.one_off` (a bar seen with one LED off it) and
:mod:`~lightpen.detect.diagnose` (the reasons of rejected frames),
:mod:`~lightpen.detect.images` (reading frames), :mod:`~lightpen.detect.pipeline` (all of it per
frame, per sequence, per set of image files) and :mod:`~lightpen.detect.overlay` (pictures of
what detection found).
"""

from ..errors import FrameRejected
from ..renamed import renamed_attributes
from .identify import Identification, identify
from .images import IMAGE_EXTENSIONS, expand_paths, read_frame_image
from .options import CENTRING_METHODS, DetectOptions
from .pipeline import FrameDetection, FrameDetector, detect_frame, detect_images
from .spots import BackgroundStats, Spots, background_stats, find_spots

__all__ = [
    "BackgroundStats",
    "CENTRING_METHODS",
    "DetectOptions",
    "FrameDetector",
    "FrameRejected",
    "FrameDetection",
    "IMAGE_EXTENSIONS",
    "Identification",
    "Spots",
    "background_stats",
    "detect_frame",
    "detect_images",
    "expand_paths",
    "find_spots",
    "identify",
    "read_frame_image",
]


# deprecated names, kept as aliases (the frame types' glossary: README, "Layout")
__getattr__ = renamed_attributes(__name__, globals(), {"FrameResult": "FrameDetection"})
