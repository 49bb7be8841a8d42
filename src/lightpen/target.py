"""Target model: LED coordinates and the probe-tip centre in the target frame (mm).

File format (YAML)::

    name: paper-table1
    leds:            # LED 1 first: the LED nearest the probe
      - [85.0, 0.0, 0.0]
      ...
    tip: [0.0, 0.0, 0.0]   # optional, default the origin
    led_diameter: 5.0      # optional: diameter of the LEDs' emitting discs, mm; absent: unknown
    led_depth: 0.02        # optional: the LEDs' apparent emitting depth, mm (default 0): seen at
                           # a view angle theta, an LED's centre appears led_depth * sin(theta)
                           # towards the camera (its die under a window)
    ball_diameter: 3.0     # optional: diameter of the probe's ball, mm (the tip is its centre)
    ball_diameter_std: 0.001  # optional: its standard uncertainty, mm (default 0)
    led_std: 0.02          # optional: standard uncertainty of the LED coordinates, mm: one
                           # number, [sx, sy, sz] for every LED, or one [sx, sy, sz] per LED
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import os
from dataclasses import dataclass, field
from importlib import resources

import numpy as np
import yaml

from .errors import InputError, _short, check_array
from .fileio import atomic_write_text, parse_yaml, read_text

__all__ = [
    "Target",
    "load_target",
    "save_target",
    "builtin_target",
    "BUILTIN_TARGETS",
    "check_led_diameter_mm",
]

BUILTIN_TARGETS = ("paper-table1",)
MAX_LEDS = 100  # a hand-held target; identification searches far fewer
#: Largest |coordinate| of an LED or the tip in the target frame, mm (a hand-held target).
MAX_COORDINATE_MM = 5000.0
#: Plausible diameters of an LED's emitting disc, mm.
LED_DIAMETER_RANGE_MM = (0.05, 50.0)
#: Largest finite ``led_std``, mm (``inf`` marks a coordinate not determined).
MAX_LED_STD_MM = 100.0
#: Largest probe-ball diameter, mm.
MAX_BALL_DIAMETER_MM = 100.0
#: Largest |led_depth|, mm (an LED's die lies a fraction of a millimetre under its window).
MAX_LED_DEPTH_MM = 10.0


@dataclass(frozen=True)
class Target:
    """A rigid LED target with a probe.

    Parameters
    ----------
    name : str
    leds : ndarray of shape (N, 3)
        LED centres in the target frame, mm, LED 1 first. N >= 4.
    tip : ndarray of shape (3,)
        Probe-tip centre in the target frame, mm.
    led_diameter_mm : float or None
        Diameter of the LEDs' emitting discs, mm (the file's ``led_diameter``); detection uses
        it to correct the perspective offset of a tilted disc's image. None: unknown.
    led_std : ndarray of shape (N, 3) or None
        Standard uncertainty of each LED coordinate, mm (the file's ``led_std``: from the
        drawing, a CMM, or ``calibrate --refine-target``); propagated into the tip's uncertainty
        budget. None: not declared (treated as exact). ``inf`` marks a coordinate not determined.
    ball_diameter_mm : float or None
        Diameter of the probe's ball, mm (the file's ``ball_diameter``): the tip is its centre,
        a measured surface lies one radius further. None: unknown.
    ball_diameter_std_mm : float
        Standard uncertainty of ``ball_diameter_mm``, mm (the file's ``ball_diameter_std``).
    led_depth_mm : float
        The LEDs' apparent emitting depth, mm (the file's ``led_depth``, default 0): seen at a
        view angle theta from an LED's axis, its image centre is that of a point
        ``led_depth_mm * sin(theta)`` towards the camera in the LED plane
        (:func:`lightpen.model.led_image.emitting_centres`); detection subtracts that offset
        with the perspective one. Left at 0 when the LEDs have such a depth, the images see the
        layout about that far behind the file's, and the tip's z comes out that much larger
        (the pivot and measured points do not move).
    """

    name: str
    leds: np.ndarray
    tip: np.ndarray = field(default_factory=lambda: np.zeros(3))
    led_diameter_mm: float | None = None
    led_std: np.ndarray | None = None
    ball_diameter_mm: float | None = None
    ball_diameter_std_mm: float = 0.0
    led_depth_mm: float = 0.0

    def __post_init__(self):
        leds = check_array(self.leds, "leds", (None, 3))
        _check_coordinates(leds, "leds")
        if leds.shape[0] < 4:
            raise InputError(f"leds must list at least 4 LEDs, got {leds.shape[0]}")
        if leds.shape[0] > MAX_LEDS:
            raise InputError(f"leds must list at most {MAX_LEDS} LEDs, got {leds.shape[0]}")
        d = np.linalg.norm(leds[:, None] - leds[None], axis=-1) + np.eye(len(leds))
        if d.min() < 1e-6:
            raise InputError("leds has two LEDs at the same position")
        _check_layout(leds)
        object.__setattr__(self, "leds", leds)
        tip = check_array(self.tip, "tip", (3,))
        _check_coordinates(tip, "tip")
        object.__setattr__(self, "tip", tip)
        if not isinstance(self.name, str):
            raise InputError(f"name must be a string, got {self.name!r}")
        diameter = check_led_diameter_mm(self.led_diameter_mm)
        spacing = float(np.min(d[~np.eye(len(leds), dtype=bool)]))
        if diameter is not None and diameter >= spacing:
            raise InputError(
                f"led_diameter {diameter:g} mm is not below the closest LEDs' distance "
                f"{spacing:.4g} mm: their discs would overlap"
            )
        object.__setattr__(self, "led_diameter_mm", diameter)
        object.__setattr__(self, "led_std", _check_led_std(self.led_std, leds.shape[0]))
        ball = _check_diameter(self.ball_diameter_mm, "ball_diameter")
        object.__setattr__(self, "ball_diameter_mm", ball)
        sd = self.ball_diameter_std_mm
        if isinstance(sd, bool) or not isinstance(sd, numbers.Real) or not (0 <= sd < math.inf):
            raise InputError(f"ball_diameter_std must be a number of mm >= 0, got {sd!r}")
        object.__setattr__(self, "ball_diameter_std_mm", float(sd))
        object.__setattr__(self, "led_depth_mm", _check_led_depth(self.led_depth_mm))

    @property
    def n_leds(self) -> int:
        return self.leds.shape[0]

    @property
    def is_planar(self) -> bool:
        """True if every LED lies in the plane z = 0 of the target frame (the paper's setting)."""
        return bool(np.all(np.abs(self.leds[:, 2]) < 1e-9))

    @property
    def stylus(self) -> np.ndarray:
        """The stylus, target frame: from the tip towards the LEDs' centroid, mm, shape (3,)."""
        return self.leds.mean(axis=0) - self.tip

    def with_tip(self, tip: np.ndarray) -> Target:
        """The same target (LEDs, name, LED diameter) with another tip."""
        return dataclasses.replace(self, tip=np.asarray(tip, dtype=np.float64))

    def with_led_diameter(self, led_diameter_mm: float | None) -> Target:
        """The same target with another LED diameter (mm; None: unknown)."""
        return dataclasses.replace(self, led_diameter_mm=led_diameter_mm)


def _check_layout(leds: np.ndarray) -> None:
    """Refuse a layout from which no frame can give the target's pose (all LEDs on a line)."""
    c = leds - leds.mean(axis=0)
    sv = np.linalg.svd(c, compute_uv=False)
    if sv[1] <= 1e-9 * max(sv[0], 1e-300):
        raise InputError(
            "leds are all on one line: no image of them determines the rotation about it"
        )


def _check_coordinates(a: np.ndarray, name: str) -> None:
    worst = float(np.max(np.abs(a)))
    if worst > MAX_COORDINATE_MM:
        raise InputError(
            f"{name} has a coordinate of {worst:.4g} mm: a hand-held target's are within "
            f"+-{MAX_COORDINATE_MM:g} mm of its origin"
        )


def check_led_diameter_mm(value, name: str = "led_diameter") -> float | None:
    """An LED diameter checked: None, or a number of mm in :data:`LED_DIAMETER_RANGE_MM`.

    Raises
    ------
    InputError
        Naming ``name`` and the range.
    """
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InputError(f"{name} must be a number of mm, got {value!r}")
    value = float(value)
    lo, hi = LED_DIAMETER_RANGE_MM
    if not (math.isfinite(value) and lo <= value <= hi):
        raise InputError(f"{name} must be between {lo:g} and {hi:g} mm, got {value:g}")
    return value


def _check_led_depth(value) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InputError(f"led_depth must be a number of mm, got {value!r}")
    value = float(value)
    if not (math.isfinite(value) and abs(value) <= MAX_LED_DEPTH_MM):
        raise InputError(
            f"led_depth must be a number of mm within +-{MAX_LED_DEPTH_MM:g}, got {value:g}"
        )
    return value


def _check_diameter(value, key: str = "ball_diameter") -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InputError(f"{key} must be a number of mm, got {value!r}")
    value = float(value)
    if not (math.isfinite(value) and 0 < value <= MAX_BALL_DIAMETER_MM):
        raise InputError(
            f"{key} must be a positive number of mm up to {MAX_BALL_DIAMETER_MM:g}, got {value:g}"
        )
    return value


def _check_led_std(value, n: int) -> np.ndarray | None:
    if value is None:
        return None
    a = np.asarray(value, dtype=object)
    flat = a.ravel()
    if a.size == 0 or any(isinstance(v, bool) or not isinstance(v, numbers.Real) for v in flat):
        raise InputError(f"led_std must be a number of mm or a list of numbers, got {value!r}")
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 0 or a.shape == (1,):
        a = np.full((n, 3), float(a.ravel()[0]))
    elif a.shape == (3,):
        a = np.broadcast_to(a, (n, 3)).copy()
    elif a.shape != (n, 3):
        raise InputError(
            f"led_std must be one number, [sx, sy, sz] or one [sx, sy, sz] per LED ({n} x 3), "
            f"got shape {a.shape}"
        )
    if np.any(np.isnan(a)) or np.any(a < 0):
        raise InputError("led_std must hold numbers >= 0 (mm)")
    finite = a[np.isfinite(a)]
    if finite.size and finite.max() > MAX_LED_STD_MM:
        raise InputError(
            f"led_std must be at most {MAX_LED_STD_MM:g} mm (or .inf: not determined), "
            f"got {finite.max():.4g}"
        )
    return a


def load_target(path: str | os.PathLike) -> Target:
    """Read a target YAML file, or a built-in target by name (``paper-table1``).

    Examples
    --------
    In a folder where ``lightpen simulate --preset paper-experiment --images --out session``
    wrote a simulated session (the examples run as doctests: tests/test_docs_examples.py):

    >>> import lightpen
    >>> target = lightpen.load_target("session/target.yaml")
    >>> target.n_leds, target.leds.shape, target.led_diameter_mm
    (8, (8, 3), 5.0)
    >>> print(target.tip)  # the nominal tip, target frame, mm
    [0. 0. 0.]
    """
    path = os.fspath(path)
    if path in BUILTIN_TARGETS and not os.path.exists(path):
        return builtin_target(path)
    return _parse(read_text(path), path)


def builtin_target(name: str = "paper-table1") -> Target:
    """A target shipped inside the package; ``paper-table1`` is the paper's Table 1."""
    if name not in BUILTIN_TARGETS:
        raise InputError(f"unknown built-in target {name!r}; known: {', '.join(BUILTIN_TARGETS)}")
    text = (resources.files("lightpen") / "data" / f"{name}.yaml").read_text("utf-8")
    return _parse(text, f"<built-in {name}>")


def _parse(text: str, source: str) -> Target:
    doc = parse_yaml(text, source)
    if not isinstance(doc, dict):
        raise InputError("expected a YAML mapping with keys name, leds, tip", source)
    if "leds" not in doc:
        raise InputError("missing key leds", source)
    name = doc.get("name", os.path.splitext(os.path.basename(source))[0])
    if not isinstance(name, (str, int, float)) or isinstance(name, bool):
        raise InputError(f"name must be text, got {_short(name)}", source)
    try:
        return Target(
            name=str(name),
            leds=doc["leds"],
            tip=doc.get("tip", [0.0, 0.0, 0.0]),
            led_diameter_mm=doc.get("led_diameter"),
            led_std=_inf_from_file(doc.get("led_std")),
            ball_diameter_mm=doc.get("ball_diameter"),
            ball_diameter_std_mm=doc.get("ball_diameter_std", 0.0),
            led_depth_mm=doc.get("led_depth", 0.0),
        )
    except InputError as exc:
        raise InputError(exc.message, source) from None


def _inf_from_file(value):
    """``.inf`` is YAML's infinity; a string "inf" (as JSON-minded writers put it) is too."""
    if isinstance(value, list):
        return [_inf_from_file(v) for v in value]
    if isinstance(value, str) and value.strip().lower() in ("inf", ".inf", "infinity"):
        return float("inf")
    return value


def save_target(target: Target, path: str | os.PathLike, comment: str | None = None) -> None:
    """Write a target YAML file (atomically).

    Examples
    --------
    In a folder where ``lightpen simulate --preset paper-experiment --images --out session``
    wrote a simulated session (the examples run as doctests: tests/test_docs_examples.py):

    >>> import lightpen
    >>> target = lightpen.load_target("session/target.yaml")
    >>> lightpen.save_target(target.with_tip([-19.27, -0.23, -0.97]), "calibrated.yaml")
    >>> print(lightpen.load_target("calibrated.yaml").tip)
    [-19.27  -0.23  -0.97]
    """
    lines = []
    if comment:
        lines += [f"# {c}" for c in comment.splitlines()]
    lines.append(f"name: {yaml.safe_dump(target.name).strip().removesuffix('...').strip()}")
    lines.append("leds:")
    lines += [f"  - [{x!r}, {y!r}, {z!r}]" for x, y, z in target.leds.tolist()]
    x, y, z = target.tip.tolist()
    lines.append(f"tip: [{x!r}, {y!r}, {z!r}]")
    if target.led_diameter_mm is not None:
        lines.append(f"led_diameter: {target.led_diameter_mm!r}  # mm")
    if target.led_depth_mm != 0:
        lines.append(f"led_depth: {target.led_depth_mm!r}  # mm, the LEDs' apparent depth")
    if target.ball_diameter_mm is not None:
        lines.append(f"ball_diameter: {target.ball_diameter_mm!r}  # mm, the probe's ball")
        if target.ball_diameter_std_mm > 0:
            lines.append(f"ball_diameter_std: {target.ball_diameter_std_mm!r}  # mm")
    if target.led_std is not None:
        lines.append("led_std:  # mm, standard uncertainty of each LED coordinate")
        lines += [
            "  - [" + ", ".join(".inf" if not np.isfinite(v) else repr(v) for v in row) + "]"
            for row in target.led_std.tolist()
        ]
    atomic_write_text(path, "\n".join(lines) + "\n")
