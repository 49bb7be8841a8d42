"""Fixture files: points whose positions (or distances) are known, to calibrate a tip against.

A fixture is a phantom's landmarks, a plate of cones, or the cones of a scale bar. Each point is
touched by one pivot session; the mean contact position of each session is where the fixture
says (:mod:`lightpen.tracked.fixture`). File format (YAML, mm)::

    name: fCal 2.0 phantom landmarks
    points:                      # in the fixture's own frame; at least three, not on one line
      "#1": [104.3, 5.0, 20.0]
      "#2": [104.3, 45.0, 20.0]
      ...
    point_std: 0.05              # optional: std per coordinate, one number or {NAME: std}

or, where only lengths are calibrated (a scale bar in several positions)::

    name: scale bar
    distances:                   # [A, B, length] or [A, B, length, std]; at least three
      - [A1, B1, 250.012, 0.002]
      - [A2, B2, 250.012, 0.002]
      - [A3, B3, 250.012, 0.002]
    distance_std: 0.002          # optional: the std of the distances that give none

or, where the length is not known but the same in every position (``invariant``)::

    name: scale bar of unknown length
    invariant: true
    distances: [[A1, B1], [A2, B2], [A3, B3], [A4, B4]]   # at least four pairs

A std that is not declared is estimated from the fixture's residuals
(:mod:`lightpen.tracked.fixture`).
"""

from __future__ import annotations

import math
import numbers
import os
from dataclasses import dataclass

import numpy as np

from .errors import InputError, _short
from .fileio import parse_yaml, read_json, read_text

__all__ = ["Fixture", "load_fixture", "parse_fixture", "fixture_truth_tip", "COLLINEAR_RATIO"]

TRUTH_FORMAT = "lightpen-fixture-truth"  # the truth.json ``simulate --fixture`` writes

COLLINEAR_RATIO = 1e-3  # second singular value of the centred points / first: below, a line
_KEYS = {"name", "points", "point_std", "distances", "distance_std", "invariant"}


@dataclass(frozen=True)
class Fixture:
    """A fixture's points, or the distances between them.

    Parameters
    ----------
    name : str
    names : tuple of str
        The points, in the file's order (the order ``pivot --segment`` assigns segments in).
    points : ndarray of shape (N, 3) or None
        Positions in the fixture frame, mm; None for a distances-only fixture.
    point_std : ndarray of shape (N,) or None
        Std per coordinate of each point, mm; None: not declared.
    pairs : ndarray of shape (M, 2) of int
        Distances-only fixtures: the two points of each distance (indices into ``names``).
    lengths : ndarray of shape (M,)
        Their lengths, mm (NaN for an ``invariant`` fixture: unknown, all the same).
    length_std : ndarray of shape (M,) or None
        Their std, mm; None: not declared.
    invariant : bool
        The distances are unknown but equal.
    source : str or None
    """

    name: str
    names: tuple
    points: np.ndarray | None = None
    point_std: np.ndarray | None = None
    pairs: np.ndarray | None = None
    lengths: np.ndarray | None = None
    length_std: np.ndarray | None = None
    invariant: bool = False
    source: str | None = None

    @property
    def kind(self) -> str:
        """``points``, ``distances`` or ``invariant``."""
        if self.points is not None:
            return "points"
        return "invariant" if self.invariant else "distances"

    def index(self, name: str) -> int:
        """Position of a point by name; InputError naming the known points if absent."""
        if name not in self.names:
            raise InputError(
                f"no point {name!r} in fixture {self.name!r} (its points: {', '.join(self.names)})",
                self.source,
            )
        return self.names.index(name)


def load_fixture(path: str | os.PathLike) -> Fixture:
    """Read a fixture YAML file (module docstring); every problem is one InputError line."""
    path = os.fspath(path)
    return parse_fixture(read_text(path), path)


def fixture_truth_tip(path: str | os.PathLike) -> tuple[str, np.ndarray] | None:
    """The true tip of simulated fixture sessions, from the ``truth.json`` beside the fixture file.

    Returns
    -------
    (str, ndarray of shape (3,)) or None
        The truth file and its tip (marker or target frame, mm); None where the fixture's folder
        has no ``truth.json`` of simulated fixture sessions.

    Raises
    ------
    InputError
        The folder's fixture truth has no tip of three finite numbers.
    """
    file = os.path.join(os.path.dirname(os.path.abspath(os.fspath(path))), "truth.json")
    if not os.path.isfile(file):
        return None
    try:
        doc = read_json(file)
    except InputError:
        return None  # not the simulator's: another tool's truth.json
    if not isinstance(doc, dict) or doc.get("format") != TRUTH_FORMAT:
        return None
    tip = doc.get("tip")
    if not isinstance(tip, list) or len(tip) != 3:
        raise InputError(f"tip must be [x, y, z], got {_short(tip)}", file)
    return file, np.array([_number(v, "tip", file) for v in tip])


def _number(value, what: str, source, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise InputError(f"{what} must be a finite number, got {_short(value)}", source)
    if positive and value < 0:
        raise InputError(f"{what} must be >= 0, got {value:g}", source)
    return float(value)


def parse_fixture(text: str, source: str | None = None) -> Fixture:
    """Parse the text of a fixture file; ``source`` names it in errors.

    Raises
    ------
    InputError
        Not a mapping, unknown keys, points and distances both or neither, fewer than three
        points or distances, collinear points, a distance naming the same point twice, a
        ``point_std`` naming an unknown point, non-numbers.
    """
    doc = parse_yaml(text, source or "fixture")
    if not isinstance(doc, dict):
        raise InputError("expected a YAML mapping with keys name and points (or distances)", source)
    unknown = sorted(str(k) for k in doc if k not in _KEYS)
    if unknown:
        raise InputError(
            f"unknown key {unknown[0]!r} (a fixture has {', '.join(sorted(_KEYS))})", source
        )
    name = doc.get("name", os.path.splitext(os.path.basename(source or "fixture"))[0])
    if not isinstance(name, (str, int, float)) or isinstance(name, bool):
        raise InputError(f"name must be text, got {_short(name)}", source)
    invariant = doc.get("invariant", False)
    if not isinstance(invariant, bool):
        raise InputError(f"invariant must be true or false, got {_short(invariant)}", source)
    has_points, has_distances = "points" in doc, "distances" in doc
    if has_points == has_distances:
        raise InputError("give either points or distances (not both, not neither)", source)
    if has_points:
        if invariant:
            raise InputError("invariant applies to distances, not to points", source)
        for key in ("distance_std",):
            if key in doc:
                raise InputError(f"{key} applies to distances, not to points", source)
        return _points_fixture(str(name), doc, source)
    if "point_std" in doc:
        raise InputError("point_std applies to points; distances take distance_std", source)
    return _distances_fixture(str(name), doc, invariant, source)


def _points_fixture(name: str, doc: dict, source) -> Fixture:
    pts = doc["points"]
    if not isinstance(pts, dict):
        raise InputError("points must be a mapping NAME: [x, y, z]", source)
    names = tuple(str(k) for k in pts)
    if len(set(names)) < len(names):
        raise InputError("two points have the same name", source)
    if len(names) < 3:
        raise InputError(
            f"{len(names)} point(s); a fixture needs at least three (its pose has six unknowns)",
            source,
        )
    rows = []
    for key, value in pts.items():
        if not isinstance(value, (list, tuple)) or len(value) != 3:
            raise InputError(f"point {key}: expected [x, y, z], got {_short(value)}", source)
        rows.append([_number(v, f"point {key}", source) for v in value])
    points = np.array(rows, dtype=np.float64)
    s = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
    if s[0] == 0 or s[1] < COLLINEAR_RATIO * s[0]:
        raise InputError(
            f"the points {', '.join(names)} lie on one line: the fixture's rotation about it is "
            "undetermined (use distances instead)",
            source,
        )
    std = doc.get("point_std")
    point_std = None
    if isinstance(std, dict):
        missing = [n for n in names if n not in {str(k) for k in std}]
        for key in std:
            if str(key) not in names:
                raise InputError(
                    f"point_std names {key!r}, which is not a point ({', '.join(names)})", source
                )
        if missing:
            raise InputError(f"point_std gives no std for {', '.join(missing)}", source)
        point_std = np.array(
            [_number(std[k], f"point_std of {k}", source, True) for k in pts], dtype=np.float64
        )
    elif std is not None:
        point_std = np.full(len(names), _number(std, "point_std", source, True))
    return Fixture(name, names, points, point_std, source=source)


def _distances_fixture(name: str, doc: dict, invariant: bool, source) -> Fixture:
    rows = doc["distances"]
    if not isinstance(rows, list):
        raise InputError(
            "distances must be a list of [A, B, length] (or [A, B, length, std])", source
        )
    need = 4 if invariant else 3
    if len(rows) < need:
        what = (
            "the tip's three coordinates and the common length"
            if invariant
            else "the tip's three coordinates"
        )
        raise InputError(f"{len(rows)} distance(s); at least {need} are needed ({what})", source)
    default = doc.get("distance_std")
    default = None if default is None else _number(default, "distance_std", source, True)
    names: list[str] = []
    pairs, lengths = [], []
    stds: list[float | None] = []
    for k, row in enumerate(rows, start=1):
        size = (2,) if invariant else (3, 4)
        if not isinstance(row, (list, tuple)) or len(row) not in size:
            form = "[A, B]" if invariant else "[A, B, length] or [A, B, length, std]"
            raise InputError(f"distance {k}: expected {form}, got {_short(row)}", source)
        a, b = str(row[0]), str(row[1])
        if a == b:
            raise InputError(f"distance {k}: from {a} to itself", source)
        for n in (a, b):
            if n not in names:
                names.append(n)
        pairs.append((names.index(a), names.index(b)))
        if invariant:
            lengths.append(np.nan)
            stds.append(np.nan)
            continue
        lengths.append(_number(row[2], f"distance {k} length", source, True))
        stds.append(
            _number(row[3], f"distance {k} std", source, True) if len(row) == 4 else default
        )
    given = [s is not None for s in stds]
    if not invariant and any(given) and not all(given):
        k = given.index(False) + 1
        raise InputError(f"distance {k} gives no std while others do; add distance_std", source)
    declared = not invariant and all(given)
    return Fixture(
        name,
        tuple(names),
        pairs=np.array(pairs, dtype=np.int64),
        lengths=np.array(lengths, dtype=np.float64),
        length_std=np.array([np.nan if v is None else v for v in stds]) if declared else None,
        invariant=invariant,
        source=source,
    )
