"""Helpers shared by the sub-commands: output safety and number formatting."""

from __future__ import annotations

import os

import numpy as np

from ..errors import InputError

__all__ = ["check_outputs", "fmt_vec"]


def _same(a: str, b: str) -> bool:
    try:
        if os.path.exists(a) and os.path.exists(b):
            return os.path.samefile(a, b)
    except OSError:
        pass
    return os.path.realpath(a) == os.path.realpath(b)


def check_outputs(outputs: dict, inputs: list) -> None:
    """Refuse any output path that names an input file or a folder.

    Parameters
    ----------
    outputs : dict of str to str or None
        Option name -> path (None entries are ignored).
    inputs : list of str or None
        Paths the command reads.
    """
    ins = [os.fspath(p) for p in inputs if p]
    for option, out in outputs.items():
        if not out:
            continue
        out = os.fspath(out)
        if os.path.isdir(out):
            raise InputError(f"{option} names a folder, expected a file path", out)
        for src in ins:
            if _same(out, src):
                raise InputError(f"{option} names an input file; refusing to overwrite it", out)


def fmt_vec(v, digits: int = 4) -> str:
    """Format a vector as ``(x, y, z)``, non-finite entries as ``-``."""
    parts = [f"{x:.{digits}f}" if np.isfinite(x) else "-" for x in np.asarray(v, dtype=float)]
    return "(" + ", ".join(parts) + ")"
