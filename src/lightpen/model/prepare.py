"""Frame preparation shared by the calibration methods: undistort, drop unusable frames."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import Camera
from ..observations import Frame
from ..pose import MIN_LEDS, in_general_position
from ..target import Target

__all__ = ["COLLINEAR_REL", "PreparedFrame", "prepare_frames"]

COLLINEAR_REL = 1e-2
"""Distance of an LED from a line, relative to the seen LEDs' extent in the target file,
within which :func:`prepare_frames` counts it as on that line (1.25 mm on the paper's bar,
whose off-line LEDs are 5 mm off it). A file's LEDs nominally on one line lie micrometres off
it when the layout was measured or refined; a frame that sees them and one LED off their line
would otherwise pass as determined, with its planar pose's roll about the line fixed by those
micrometres, not by the image."""


@dataclass(frozen=True)
class PreparedFrame:
    """A usable frame: its seen LEDs and their undistorted normalized image points.

    Parameters
    ----------
    name : str
    group : int or None
    index : ndarray of shape (M,)
        Indices (0-based) of the LEDs seen, M >= 4.
    xn : ndarray of shape (M, 2)
        Undistorted normalized image points of those LEDs.
    uv : ndarray of shape (M, 2)
        Their raw pixel coordinates.
    """

    name: str
    group: int | None
    index: np.ndarray
    xn: np.ndarray
    uv: np.ndarray


def prepare_frames(
    camera: Camera, frames: list[Frame], target: Target | None = None
) -> tuple[list[PreparedFrame], dict]:
    """Undistort every frame; frames with fewer than 4 seen LEDs are rejected with a reason.

    With a planar ``target`` given, frames whose seen LEDs are all on one line but one (no
    homography, hence no planar pose) are rejected too.

    Returns
    -------
    prepared : list of PreparedFrame
    rejected : dict of str to str
    """
    prepared, rejected = [], {}
    for f in frames:
        idx = np.flatnonzero(f.seen)
        if idx.size < MIN_LEDS:
            rejected[f.name] = f"only {idx.size} LEDs seen, at least {MIN_LEDS} needed"
            continue
        if (
            target is not None
            and target.is_planar
            and not in_general_position(target.leds[idx, :2], COLLINEAR_REL)
        ):
            rejected[f.name] = (
                "the LEDs seen are collinear but for at most one: the pose is not determined"
            )
            continue
        uv = f.points[idx]
        prepared.append(PreparedFrame(f.name, f.group, idx, camera.normalize(uv), uv))
    return prepared, rejected
