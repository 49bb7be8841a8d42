"""Pictures of what detection made of a frame: spots, identities, rejections, the fitted pose.

:func:`draw_overlay` draws, with OpenCV, on the frame (grey, stretched to 8 bits):

* every spot kept by spot finding: a circle about its centre, green with the LED's number if
  identified, yellow (``?``) if not taken as an LED;
* every component spot finding dropped: a red cross with the reason (``too small``,
  ``cut by the image border``, ...);
* with a fitted pose (a camera): a magenta cross where the pose puts each LED (missing LEDs
  too, numbered), and each identified LED's residual as a magenta line from its centre,
  magnified :data:`RESIDUAL_SCALE` times;
* a banner below the frame: its name and its outcome (LEDs found, RMS and largest residual, or the
  reason it was rejected, and any note, e.g. the pose flip left open).

:class:`OverlayWriter` writes one PNG per frame into a folder (``--overlay DIR`` of
``detect``, ``calibrate`` and ``measure``).
"""

from __future__ import annotations

import contextlib
import os
import textwrap

import cv2
import numpy as np

from ..camera import Camera
from ..errors import InputError
from ..target import Target

__all__ = ["COLOURS", "RESIDUAL_SCALE", "OverlayWriter", "draw_overlay", "spot_radius"]

# BGR colours of the overlay's marks.
COLOURS = {
    "led": (0, 255, 0),
    "extra": (0, 255, 255),
    "dropped": (0, 0, 255),
    "model": (255, 0, 255),
    "text": (255, 255, 255),
    "banner": (48, 48, 48),
}
RESIDUAL_SCALE = 100.0


def spot_radius(area: float, scale: float) -> int:
    """Radius, px, of the circle drawn about a spot of ``area`` px (its disc's radius plus a
    gap, so that the circle does not hide the spot)."""
    return int(round(np.sqrt(max(area, 1.0) / np.pi) + 4.0 * scale))


def _grey8(image: np.ndarray) -> np.ndarray:
    """The frame as 8-bit BGR, a 16-bit one stretched so that its brightest pixel is 255."""
    if image.dtype != np.uint8:
        peak = float(image.max()) or 1.0
        image = cv2.convertScaleAbs(image, alpha=255.0 / peak)
    return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)


def draw_overlay(
    image: np.ndarray,
    result,
    target: Target,
    camera: Camera | None = None,
    name: str = "",
) -> np.ndarray:
    """The frame with what detection found drawn on it (see the module notes).

    Parameters
    ----------
    image : ndarray of shape (H, W), uint8 or uint16
        The frame detection read.
    result : lightpen.detect.FrameDetection
    target : Target
    camera : Camera, optional
        Needed to draw the fitted pose's reprojection.
    name : str
        Shown in the banner.

    Returns
    -------
    ndarray of shape (H + B, W, 3), uint8
        BGR: the frame's pixels at their own coordinates, the banner's B rows below.
    """
    out = _grey8(image)
    H, W = image.shape[:2]
    scale = max(0.5, min(W, H) / 800.0)
    font, fs, th = cv2.FONT_HERSHEY_SIMPLEX, 0.5 * scale, max(1, int(round(scale)))
    spots = result.spots
    ident = result.identification
    led_of = {int(s): i for i, s in enumerate(ident.index) if s >= 0}
    if spots is not None:
        for x, y, why in spots.dropped_at:
            c = (int(round(x)), int(round(y)))
            cv2.drawMarker(out, c, COLOURS["dropped"], cv2.MARKER_TILTED_CROSS,
                           int(12 * scale), th)  # fmt: skip
            cv2.putText(out, why, (c[0] + int(8 * scale), c[1] + int(16 * scale)), font,
                        0.8 * fs, COLOURS["dropped"], th, cv2.LINE_8)  # fmt: skip
        for k, ((x, y), area) in enumerate(zip(spots.xy.tolist(), spots.area.tolist())):
            c = (int(round(x)), int(round(y)))
            r = spot_radius(area, scale)
            led = led_of.get(k)
            colour = COLOURS["led"] if led is not None else COLOURS["extra"]
            cv2.circle(out, c, r, colour, th, cv2.LINE_8)
            label = str(led + 1) if led is not None else "?"
            cv2.putText(out, label, (c[0] + r + 2, c[1] - r), font, 1.4 * fs, colour,
                        th + 1, cv2.LINE_8)  # fmt: skip
    pose = ident.pose
    if pose is not None and camera is not None:
        pred = camera.project(pose.apply(target.leds))
        for i, (u, v) in enumerate(pred.tolist()):
            if not (np.isfinite(u) and np.isfinite(v)):
                continue
            c = (int(round(u)), int(round(v)))
            cv2.drawMarker(out, c, COLOURS["model"], cv2.MARKER_CROSS, int(8 * scale), th)
            if ident.index[i] < 0:
                cv2.putText(out, f"{i + 1}?", (c[0] + int(6 * scale), c[1] + int(18 * scale)),
                            font, 1.2 * fs, COLOURS["model"], th, cv2.LINE_8)  # fmt: skip
            else:
                x, y = ident.points[i]
                tip = (x + RESIDUAL_SCALE * (u - x), y + RESIDUAL_SCALE * (v - y))
                cv2.line(out, (int(round(x)), int(round(y))),
                         (int(round(tip[0])), int(round(tip[1]))), COLOURS["model"], th,
                         cv2.LINE_8)  # fmt: skip
    return _with_banner(out, name, result, target, font, fs, th, posed=pose is not None)


def _with_banner(out, name, result, target, font, fs, th, posed: bool) -> np.ndarray:
    """``out`` with the banner added below it (the frame's pixels keep their coordinates)."""
    ident = result.identification
    if result.ok:
        lines = [
            f"{name}: {ident.n_found} of {target.n_leds} LEDs identified, rms "
            f"{ident.rms_px:.3f} px, max {ident.max_px:.3f} px"
            + (f" (residuals x{RESIDUAL_SCALE:g}, magenta)" if posed else "")
        ]
        if ident.note:
            lines.append(ident.note)
    else:
        lines = [f"{name}: rejected: {ident.reason}"]
    W = out.shape[1]
    width = max(20, int(W / (11.0 * fs)))
    text = [t for line in lines for t in textwrap.wrap(line, width)]
    step = int(22 * fs / 0.5)
    banner = np.empty((step * len(text) + step // 2, W, 3), np.uint8)
    banner[:] = COLOURS["banner"]
    for j, t in enumerate(text):
        cv2.putText(banner, t, (int(6 * fs / 0.5), step * (j + 1)), font, fs, COLOURS["text"],
                    th, cv2.LINE_8)  # fmt: skip
    return np.vstack([out, banner])


class OverlayWriter:
    """Writes each frame's overlay as ``<folder>/<name>.png``.

    Parameters
    ----------
    folder : str
        Created if missing.
    target : Target
    camera : Camera, optional
    """

    def __init__(self, folder: str, target: Target, camera: Camera | None = None):
        try:
            os.makedirs(folder, exist_ok=True)
        except OSError as exc:
            raise InputError(f"cannot create the overlay folder ({exc.strerror})", folder) from None
        self.folder, self.target, self.camera = folder, target, camera
        self.written: list[str] = []

    def __call__(self, name: str, image: np.ndarray, result) -> str:
        """Draw and write one frame's overlay; returns its path."""
        path = os.path.join(self.folder, f"{name}.png")
        picture = draw_overlay(image, result, self.target, self.camera, name)
        try:
            written = cv2.imwrite(path, picture)
        except cv2.error:
            written = False
        if not written:
            with contextlib.suppress(OSError):  # never a half picture left behind
                os.remove(path)
            raise InputError("cannot write the overlay image", path)
        self.written.append(path)
        return path
