"""Calibrated artefacts: small YAML files with the calibrated value and its standard uncertainty.

::

    kind: length        # a scale bar: the calibrated distance between its two cone seats
    name: bar-200
    length: 200.0012    # mm
    u: 0.0005           # mm, standard uncertainty of the calibrated value

    kind: sphere
    name: ball-25
    diameter: 25.4003   # mm
    u: 0.0003           # mm

A length artefact may say where it was measured, to label each measurement (optional; the
pairs are taken in this order, each position ``repeats`` times)::

    positions:          # name, and the bar's direction where known (any frame, unit vector)
      - {name: x, direction: [1, 0, 0]}
      - {name: d1, direction: [0.577, 0.577, 0.577]}
      - z               # a name alone
    repeats: 3
"""

from __future__ import annotations

import json
import math
import numbers
import os
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..fileio import atomic_write_text, parse_yaml, read_text

__all__ = ["Artefact", "load_artefact", "save_artefact", "KINDS"]

KINDS = {"length": "length", "sphere": "diameter"}


@dataclass(frozen=True)
class Artefact:
    """A calibrated artefact.

    Parameters
    ----------
    kind : {"length", "sphere"}
    name : str
    value : float
        The calibrated length or diameter, mm.
    u : float
        Its standard uncertainty, mm.
    """

    kind: str
    name: str
    value: float
    u: float
    positions: tuple = ()
    repeats: int = 1

    def labels(self, n: int) -> tuple | None:
        """The label of each of ``n`` measurements ("x-2": position x, its second repeat), or
        None when the artefact names no positions or not ``n`` of them with their repeats."""
        if not self.positions or len(self.positions) * self.repeats != n:
            return None
        return tuple(f"{name}-{k + 1}" if self.repeats > 1 else name
                     for name, _ in self.positions for k in range(self.repeats))  # fmt: skip

    def directions(self, n: int) -> np.ndarray | None:
        """Each measurement's nominal direction (n, 3), NaN where not given; None as
        :meth:`labels`."""
        if self.labels(n) is None:
            return None
        d = [np.full(3, np.nan) if v is None else v for _, v in self.positions]
        return np.repeat(np.array(d, dtype=np.float64), self.repeats, axis=0)


def _number(doc: dict, key: str, path: str, positive: bool) -> float:
    if key not in doc:
        raise InputError(f"missing key {key}", path)
    v = doc[key]
    if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
        raise InputError(f"{key} must be a number of mm, got {v!r}", path)
    if (positive and v <= 0) or v < 0:
        raise InputError(f"{key} must be {'> 0' if positive else '>= 0'} mm, got {v!r}", path)
    return float(v)


def load_artefact(path: str | os.PathLike, kind: str | None = None) -> Artefact:
    """Read an artefact YAML file; ``kind`` (if given) must match the file's."""
    path = os.fspath(path)
    doc = parse_yaml(read_text(path), path)
    if not isinstance(doc, dict):
        raise InputError("expected a YAML mapping with keys kind, name, and the value", path)
    k = doc.get("kind")
    if k not in KINDS:
        raise InputError(f"kind must be one of {', '.join(KINDS)}, got {k!r}", path)
    if kind is not None and k != kind:
        raise InputError(f"a {k} artefact, not a {kind}", path)
    name = str(doc.get("name", os.path.splitext(os.path.basename(path))[0]))
    positions, repeats = _positions(doc, path) if k == "length" else ((), 1)
    return Artefact(k, name, _number(doc, KINDS[k], path, True), _number(doc, "u", path, False),
                    positions, repeats)  # fmt: skip


def _direction(v, where: str, path: str):
    if v is None:
        return None
    ok = isinstance(v, list) and len(v) == 3
    ok = ok and all(isinstance(c, numbers.Real) and not isinstance(c, bool) for c in v)
    d = np.asarray(v, dtype=np.float64) if ok else np.zeros(3)
    norm = float(np.linalg.norm(d)) if ok and np.all(np.isfinite(d)) else 0.0
    if not norm > 0:
        raise InputError(f"{where}: direction must be 3 numbers, not all 0, got {v!r}", path)
    return d / norm


def _positions(doc: dict, path: str) -> tuple[tuple, int]:
    """``positions`` and ``repeats`` of a length artefact (both optional)."""
    raw = doc.get("positions")
    if raw is None:
        return (), 1
    if not isinstance(raw, list) or not raw:
        raise InputError("positions must be a list of names or {name, direction}", path)
    out = []
    for k, item in enumerate(raw):
        where = f"position {k + 1}"
        if isinstance(item, (str, int)) and not isinstance(item, bool):
            out.append((str(item), None))
        elif isinstance(item, dict) and "name" in item and set(item) <= {"name", "direction"}:
            out.append((str(item["name"]), _direction(item.get("direction"), where, path)))
        else:
            raise InputError(f"{where} must be a name or {{name, direction}}, got {item!r}", path)
    rep = doc.get("repeats", 1)
    if isinstance(rep, bool) or not isinstance(rep, int) or rep < 1:
        raise InputError(f"repeats must be a whole number >= 1, got {rep!r}", path)
    return tuple(out), rep


def save_artefact(artefact: Artefact, path: str | os.PathLike) -> None:
    """Write an artefact YAML file (atomically)."""
    key = KINDS[artefact.kind]
    text = f"kind: {artefact.kind}\nname: {artefact.name}\n{key}: {artefact.value!r}  # mm\n"
    text += f"u: {artefact.u!r}  # mm, standard uncertainty\n"
    if artefact.positions:
        text += "positions:  # in the order measured, each `repeats` times\n"
        for name, d in artefact.positions:
            dirn = "" if d is None else ", direction: [" + ", ".join(f"{c:.6g}" for c in d) + "]"
            text += f"  - {{name: {json.dumps(name)}{dirn}}}\n"
        text += f"repeats: {artefact.repeats}\n"
    atomic_write_text(path, text)
