"""Pictures of what detection made of a frame: spots, identities, rejections, the fitted pose.

:func:`draw_overlay` draws, with OpenCV, on the frame (grey, stretched to 8 bits):

* every spot kept by spot finding: a circle about its centre, green with the LED's number if
  identified, yellow (``?``) if not taken as an LED;
* every component spot finding dropped: a red cross with the reason (``too small``,
  ``cut by the image border``, ...);
* with a fitted pose (a camera): a magenta cross where the pose puts each LED (missing LEDs
  too, numbered), and each identified LED's residual as a magenta line from its centre,
  magnified :data:`RESIDUAL_SCALE` times;
* every label (numbers, reasons) placed where no circle and no other label covers it, drawn
  after all the marks;
* a banner below the frame: its name and its outcome (LEDs found, RMS and largest residual, or the
  reason it was rejected, and any note, e.g. the pose flip left open).

:class:`OverlayWriter` writes one PNG per frame into a folder (``--overlay DIR`` of
``detect``, ``calibrate`` and ``measure``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import textwrap
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait

import cv2
import numpy as np

from ..camera import Camera
from ..errors import InputError
from ..target import Target

__all__ = [
    "COLOURS",
    "PNG_PARAMS",
    "RESIDUAL_SCALE",
    "Label",
    "OverlayWriter",
    "draw_overlay",
    "place_labels",
    "spot_radius",
]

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
FONT = cv2.FONT_HERSHEY_SIMPLEX
# zlib level 1, rows unfiltered: on an overlay (a dark frame, few marks) the fastest of
# OpenCV's PNG settings and the smallest file (benchmarks/report_speed.py).
PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 1] + (
    [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE]
    if hasattr(cv2, "IMWRITE_PNG_FILTER")
    else []
)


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


@dataclasses.dataclass(frozen=True)
class Label:
    """A text to draw beside a mark, and where it ended up.

    Attributes
    ----------
    text : str
    anchor : tuple of (float, float)
        The mark's centre, px.
    clearance : float
        The mark's radius, px: the label is placed outside it.
    colour : tuple of int
        BGR.
    font_scale : float
    thickness : int
    box : tuple of (int, int, int, int)
        Where it is drawn: left, top, right, bottom (px, right and bottom exclusive).
    """

    text: str
    anchor: tuple[float, float]
    clearance: float
    colour: tuple[int, int, int]
    font_scale: float
    thickness: int
    box: tuple[int, int, int, int] = (0, 0, 0, 0)


def _text_size(label: Label) -> tuple[int, int, int]:
    """Width, height above the baseline and depth below it, px, of the label's text."""
    (w, h), base = cv2.getTextSize(label.text, FONT, label.font_scale, label.thickness)
    return w, h, base + label.thickness


def _candidates(label: Label, w: int, h: int) -> list[tuple[int, int]]:
    """Top-left corners to try for a box of w x h px about the label's mark: right of it and
    above (the first choice), then the other sides and corners, then the same farther out."""
    cx, cy = label.anchor
    out = []
    for ring in range(3):
        r = label.clearance + 2 + ring * h
        for dx, dy in ((1, -1), (1, 1), (-1, -1), (-1, 1), (0, -1), (0, 1), (1, 0), (-1, 0)):
            left = cx + r if dx > 0 else cx - r - w if dx < 0 else cx - w / 2
            top = cy - r - h if dy < 0 else cy + r if dy > 0 else cy - h / 2
            out.append((int(round(left)), int(round(top))))
    return out


def _gaps(box, points: np.ndarray) -> np.ndarray:
    """Distance, px, from each point (rows x, y) to the box (left, top, right, bottom)."""
    left, top, right, bottom = box
    nx = np.clip(points[:, 0], left, right - 1) - points[:, 0]
    ny = np.clip(points[:, 1], top, bottom - 1) - points[:, 1]
    return np.hypot(nx, ny)


def _disc_cost(box, discs: np.ndarray, label: Label) -> int:
    """Discs (rows x, y, r) reaching into the box, plus those of other marks nearer to it than
    its own mark (the label would read as theirs)."""
    if len(discs) == 0:
        return 0
    gaps = _gaps(box, discs[:, :2]) - discs[:, 2]
    own = float(_gaps(box, np.array([label.anchor], float))[0]) - label.clearance
    others = np.hypot(discs[:, 0] - label.anchor[0], discs[:, 1] - label.anchor[1]) > 0.5
    return int(np.sum(gaps <= 0) + np.sum(others & (gaps < own)))


def _box_hit(box, boxes: list) -> int:
    """How many of ``boxes`` overlap ``box`` (all as left, top, right, bottom)."""
    return sum(box[0] < b[2] and b[0] < box[2] and box[1] < b[3] and b[1] < box[3] for b in boxes)


def place_labels(labels: list[Label], discs: np.ndarray, width: int, height: int) -> list[Label]:
    """Each label placed where no disc and no label placed before it covers it.

    Parameters
    ----------
    labels : list of Label
        In the order they are placed (the earlier ones get the first choice).
    discs : ndarray of shape (N, 3)
        Circles drawn, as rows x, y, radius (px, the line's width included): a label covers
        neither their line nor what they enclose.
    width, height : int
        The picture, px: labels stay inside it where they can.

    Returns
    -------
    list of Label
        The labels with their ``box`` set: the first candidate position (see
        :func:`_candidates`) that is clear (no disc or label over it, no other disc nearer
        than its own mark), else the one with the fewest such conflicts.
    """
    placed: list[Label] = []
    boxes: list[tuple[int, int, int, int]] = []
    for label in labels:
        w, h, depth = _text_size(label)
        tried: list[tuple[int, int, tuple[int, int, int, int]]] = []
        for left, top in _candidates(label, w, h + depth):
            box = (left, top, left + w, top + h + depth)
            outside = left < 0 or top < 0 or box[2] > width or box[3] > height
            cost = _disc_cost(box, discs, label) + _box_hit(box, boxes) + 100 * outside
            tried.append((cost, len(tried), box))
            if cost == 0:
                break
        best = min(tried)[2]
        boxes.append(best)
        placed.append(dataclasses.replace(label, box=best))
    return placed


def _draw_label(out: np.ndarray, label: Label) -> None:
    """Draw the label in its box (its text's baseline above the box's bottom by its depth)."""
    _, h, depth = _text_size(label)
    origin = (label.box[0], label.box[3] - depth)
    cv2.putText(out, label.text, origin, FONT, label.font_scale, label.colour,
                label.thickness, cv2.LINE_8)  # fmt: skip


def _spot_marks(out, result, scale, fs, th) -> tuple[list[tuple[float, float, float]], list[Label]]:
    """Circles about the spots and crosses at the dropped components: drawn on ``out``;
    returns the circles (x, y, r) and the labels still to place."""
    discs: list[tuple[float, float, float]] = []
    labels: list[Label] = []
    spots, ident = result.spots, result.identification
    if spots is None:
        return discs, labels
    led_of = {int(s): i for i, s in enumerate(ident.index) if s >= 0}
    for x, y, why in spots.dropped_at:
        c = (int(round(x)), int(round(y)))
        cv2.drawMarker(out, c, COLOURS["dropped"], cv2.MARKER_TILTED_CROSS, int(12 * scale), th)
        labels.append(Label(why, (x, y), 6 * scale, COLOURS["dropped"], 0.8 * fs, th))
    for k, ((x, y), area) in enumerate(zip(spots.xy.tolist(), spots.area.tolist())):
        r = spot_radius(area, scale)
        led = led_of.get(k)
        colour = COLOURS["led"] if led is not None else COLOURS["extra"]
        cv2.circle(out, (int(round(x)), int(round(y))), r, colour, th, cv2.LINE_8)
        discs.append((x, y, r + th + 1))
        text = str(led + 1) if led is not None else "?"
        labels.append(Label(text, (x, y), r + th, colour, 1.4 * fs, th + 1))
    return discs, labels[len(spots.dropped_at) :] + labels[: len(spots.dropped_at)]


def _pose_marks(out, ident, target, camera, scale, fs, th) -> list[Label]:
    """The pose's reprojection (crosses) and residuals (lines): drawn on ``out``; returns the
    labels of the LEDs not found, still to place."""
    labels = []
    pred = camera.project(ident.pose.apply(target.leds))
    for i, (u, v) in enumerate(pred.tolist()):
        if not (np.isfinite(u) and np.isfinite(v)):
            continue
        c = (int(round(u)), int(round(v)))
        cv2.drawMarker(out, c, COLOURS["model"], cv2.MARKER_CROSS, int(8 * scale), th)
        if ident.index[i] < 0:
            labels.append(Label(f"{i + 1}?", (u, v), 6 * scale, COLOURS["model"], 1.2 * fs, th))
        else:
            x, y = ident.points[i]
            tip = (x + RESIDUAL_SCALE * (u - x), y + RESIDUAL_SCALE * (v - y))
            cv2.line(out, (int(round(x)), int(round(y))),
                     (int(round(tip[0])), int(round(tip[1]))), COLOURS["model"], th,
                     cv2.LINE_8)  # fmt: skip
    return labels


def draw_overlay(
    image: np.ndarray,
    result,
    target: Target,
    camera: Camera | None = None,
    name: str = "",
) -> np.ndarray:
    """The frame with what detection found drawn on it (see the module notes).

    Every circle and mark is drawn first, then every label, each placed by
    :func:`place_labels` where no circle and no other label covers it.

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
    fs, th = 0.5 * scale, max(1, int(round(scale)))
    discs, labels = _spot_marks(out, result, scale, fs, th)
    pose = result.identification.pose
    if pose is not None and camera is not None:
        labels += _pose_marks(out, result.identification, target, camera, scale, fs, th)
    for label in place_labels(labels, np.array(discs, float).reshape(-1, 3), W, H):
        _draw_label(out, label)
    return _with_banner(out, name, result, target, FONT, fs, th, posed=pose is not None)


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

    With ``workers``, the pictures are drawn in the caller's thread and encoded and written by
    that many threads (OpenCV's PNG encoder releases the GIL): the caller goes on to its next
    frame meanwhile. :meth:`close` (or leaving a ``with`` block) waits for every picture and
    raises the first write's error.

    Parameters
    ----------
    folder : str
        Created if missing.
    target : Target
    camera : Camera, optional
    workers : int
        Threads writing the pictures; 0 (the default): each written before the call returns.
    """

    def __init__(self, folder: str, target: Target, camera: Camera | None = None, workers: int = 0):
        try:
            os.makedirs(folder, exist_ok=True)
        except OSError as exc:
            raise InputError(f"cannot create the overlay folder ({exc.strerror})", folder) from None
        self.folder, self.target, self.camera = folder, target, camera
        self.written: list[str] = []
        self._pool = ThreadPoolExecutor(workers, "lightpen-overlay") if workers > 0 else None
        self._pending: list[tuple[str, Future]] = []
        self._workers = workers

    def __call__(self, name: str, image: np.ndarray, result) -> str:
        """Draw and write (or queue) one frame's overlay; returns its path."""
        path = os.path.join(self.folder, f"{name}.png")
        picture = draw_overlay(image, result, self.target, self.camera, name)
        if self._pool is None:
            _write_png(path, picture)
            self.written.append(path)
        else:
            busy = [f for _, f in self._pending if not f.done()]
            if len(busy) >= 2 * self._workers:  # at most that many pictures held in memory
                wait(busy, return_when=FIRST_COMPLETED)
            self._pending.append((path, self._pool.submit(_write_png, path, picture)))
        return path

    def close(self) -> None:
        """Wait for the queued pictures (those written are added to :attr:`written`, in the
        order they were given); raise the first one's error that failed."""
        error = None
        for path, future in self._pending:
            try:
                future.result()
            except InputError as exc:
                error = error or exc
            else:
                self.written.append(path)
        self._pending = []
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None
        if error is not None:
            raise error

    def __enter__(self) -> OverlayWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _write_png(path: str, picture: np.ndarray) -> None:
    """Write ``picture`` as the PNG ``path``, whole or not at all."""
    try:
        written = cv2.imwrite(path, picture, PNG_PARAMS)
    except cv2.error:
        written = False
    if not written:
        with contextlib.suppress(OSError):  # never a half picture left behind
            os.remove(path)
        raise InputError("cannot write the overlay image", path)
