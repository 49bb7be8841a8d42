"""Observations: the image points of every LED in every frame of a session.

JSON format::

    {"format": "lightpen-observations", "version": 1,
     "frames": [{"name": "g1-00", "group": 1, "points": [[1289.31, 812.07], null, ...]}]}

``points[i]`` is the raw (distorted) pixel position of LED i+1, ``null`` where it was not seen.
In memory a missing point is NaN. An optional ``pose_candidates`` (an integer >= 1, written by
``lightpen detect`` only where it is more than 1) says how many target poses fit the frame's
identities: 2 for a bar seen with one LED off it whose pose keeps its two-fold flip
(:mod:`lightpen.detect.one_off`), which the calibration's pivot constraint settles. Files without
it are read as before (None: not recorded).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .fileio import read_json, write_json

__all__ = [
    "Frame",
    "load_observations",
    "save_observations",
    "frames_to_json",
    "frame_problem",
    "flip_note",
]

FORMAT = "lightpen-observations"


@dataclass(frozen=True)
class Frame:
    """One image of the target.

    Parameters
    ----------
    name : str
    points : ndarray of shape (N, 2)
        Raw pixel coordinates of LED 1..N; NaN where the LED was not seen.
    group : int or None
        1 (in-plane rotations), 2 (tilts) or None.
    pose_candidates : int or None
        How many target poses fit the identities, if recorded: more than 1 where detection left
        a pose flip open (a bar seen with one LED off it).
    """

    name: str
    points: np.ndarray
    group: int | None = None
    pose_candidates: int | None = None

    @property
    def pose_ambiguous(self) -> bool:
        """Detection recorded more than one pose that fits (a flip left open)."""
        return self.pose_candidates is not None and self.pose_candidates > 1

    @property
    def seen(self) -> np.ndarray:
        """Boolean mask of shape (N,): LEDs seen in this frame."""
        return np.all(np.isfinite(self.points), axis=1)

    @property
    def n_seen(self) -> int:
        return int(self.seen.sum())


def load_observations(
    path: str | os.PathLike, n_leds: int | None = None, group: int | None = None
) -> list[Frame]:
    """Read an observations JSON file.

    Parameters
    ----------
    path : path-like
    n_leds : int, optional
        Number of LEDs of the target; every frame must list exactly that many points.
    group : int, optional
        Override every frame's group (used by ``--group1`` / ``--group2``).

    Examples
    --------
    In a folder where ``lightpen simulate --preset paper-experiment --images --out session``
    wrote a simulated session (the examples run as doctests: tests/test_docs_examples.py):

    >>> import lightpen
    >>> frames = lightpen.load_observations("session/observations.json", n_leds=8)
    >>> len(frames), frames[0].name, frames[0].group, frames[0].points.shape
    (22, 'g1-00', 1, (8, 2))
    >>> sum(f.group == 2 for f in frames)  # the tilted frames (the paper's group 2)
    11
    """
    path = os.fspath(path)
    doc = read_json(path)
    if not isinstance(doc, dict) or "frames" not in doc:
        raise InputError("expected a JSON object with a 'frames' list", path)
    fmt = doc.get("format", FORMAT)
    if fmt != FORMAT:
        raise InputError(f"format is {fmt!r}, expected {FORMAT!r}", path)
    if doc.get("version", 1) != 1:
        version = doc.get("version")
        raise InputError(f"unsupported version {version!r} (this lightpen reads 1)", path)
    raw = doc["frames"]
    if not isinstance(raw, list):
        raise InputError("'frames' must be a list", path)
    frames, names = [], set()
    for k, fr in enumerate(raw):
        where = f"frame {k}"
        if not isinstance(fr, dict) or "points" not in fr:
            raise InputError(f"{where}: expected an object with 'points'", path)
        name = fr.get("name", f"frame-{k:03d}")
        if not isinstance(name, str) or not name:
            raise InputError(f"{where}: 'name' must be a non-empty string", path)
        where = f"frame {name!r}"
        if name in names:
            raise InputError(f"{where}: name used twice", path)
        names.add(name)
        g = fr.get("group") if group is None else group
        if g is not None and (isinstance(g, bool) or g not in (1, 2)):
            raise InputError(f"{where}: group must be 1, 2 or absent, got {g!r}", path)
        pts = fr["points"]
        if not isinstance(pts, list):
            raise InputError(f"{where}: 'points' must be a list", path)
        if n_leds is not None and len(pts) != n_leds:
            raise InputError(
                f"{where}: has {len(pts)} points but the target has {n_leds} LEDs", path
            )
        arr = np.full((len(pts), 2), np.nan)
        for i, p in enumerate(pts):
            if p is None:
                continue
            ok = (
                isinstance(p, list)
                and len(p) == 2
                and all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in p)
            )
            if not ok:
                raise InputError(
                    f"{where}: point of LED {i + 1} must be [u, v] or null, got {p!r}", path
                )
            if not all(np.isfinite(p)):
                raise InputError(f"{where}: point of LED {i + 1} is not finite", path)
            arr[i] = p
        nc = fr.get("pose_candidates")
        if nc is not None and (isinstance(nc, bool) or not isinstance(nc, int) or nc < 1):
            raise InputError(
                f"{where}: pose_candidates must be an integer >= 1 or absent, got {nc!r}", path
            )
        frames.append(Frame(name, arr, g, nc))
    if not frames:
        raise InputError("has no frames", path)
    return frames


def frames_to_json(frames: list[Frame]) -> dict:
    """The JSON document for a list of frames."""
    out = []
    for f in frames:
        pts = [None if not np.all(np.isfinite(p)) else [float(p[0]), float(p[1])] for p in f.points]
        d: dict[str, object] = {"name": f.name}
        if f.group is not None:
            d["group"] = int(f.group)
        d["points"] = pts
        if f.pose_candidates is not None:
            d["pose_candidates"] = int(f.pose_candidates)
        out.append(d)
    return {"format": FORMAT, "version": 1, "frames": out}


def flip_note(names: list[str]) -> str:
    """One line on the frames ``names`` whose pose kept its flip open (for summaries)."""
    shown = ", ".join(names) if len(names) <= 3 else f"{names[0]} ... {names[-1]}"
    return (
        f"{len(names)} frame{'s' if len(names) > 1 else ''} ({shown}) with one LED off the bar "
        "fit two poses (the flip of the LED before or behind the bar)"
    )


def save_observations(frames: list[Frame], path: str | os.PathLike) -> None:
    """Write an observations JSON file (atomically).

    Examples
    --------
    In a folder where ``lightpen simulate --preset paper-experiment --images --out session``
    wrote a simulated session (the examples run as doctests: tests/test_docs_examples.py):

    >>> import lightpen
    >>> frames = lightpen.load_observations("session/observations.json", n_leds=8)
    >>> lightpen.save_observations([f for f in frames if f.group == 1], "group1.json")
    >>> len(lightpen.load_observations("group1.json"))
    11
    """
    write_json(path, frames_to_json(frames))


OUTSIDE_MARGIN = 0.25  # of the larger image side: no LED image lies that far outside the image
ROUND_TRIP_PX = 0.05  # undistorting then distorting again must give the point back


def frame_problem(camera, frame) -> str | None:
    """Why the camera cannot have imaged ``frame``'s points as given (None: it can).

    A point far outside the image (by more than a quarter of its larger side) cannot have been
    detected in it: the observations belong to another camera, or use other units. A point
    where the camera's distortion cannot be inverted (undistorting and distorting again does
    not give it back to 0.05 px) has no ray to fit.
    """
    seen = frame.seen
    uv = frame.points[seen]
    if uv.size == 0:
        return None
    margin = OUTSIDE_MARGIN * max(camera.width, camera.height)
    lo = np.array([-0.5, -0.5]) - margin
    hi = np.array([camera.width - 0.5, camera.height - 0.5]) + margin
    out = np.any((uv < lo) | (uv > hi), axis=1)
    if np.any(out):
        i = int(np.flatnonzero(seen)[np.argmax(out)])
        u, v = frame.points[i]
        return (
            f"LED {i + 1} at ({u:.6g}, {v:.6g}) px lies far outside the "
            f"{camera.width} x {camera.height} image"
        )
    if camera.has_distortion:
        xn = camera.normalize(uv)
        back = camera.project(np.column_stack([xn, np.ones(len(xn))]))
        good = np.linalg.norm(back - uv, axis=1) <= ROUND_TRIP_PX
        if not np.all(good):
            i = int(np.flatnonzero(seen)[np.argmax(~good)])
            return (
                f"the camera's distortion cannot be inverted at LED {i + 1} (undistorted and "
                f"distorted again it moves by more than {ROUND_TRIP_PX} px): check the camera file"
            )
    return None
