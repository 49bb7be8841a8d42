"""The compiler for the few loops of detection that no library has (numba, ahead of their first
call; cached on disk where the package or the user's cache folder can be written).

A frame's spots and identities come from some hundred small steps each over a few thousand
pixels or a few dozen points: as NumPy calls each costs more to set up than to run, so a frame
would take several times one plain pass over it. The loops that replace them are compiled here;
whole-array work stays with NumPy and OpenCV.
"""

from __future__ import annotations

import numba

__all__ = ["jit"]


def jit(function):
    """``function`` compiled in nopython mode, with NumPy's division semantics (x / 0 is inf
    or NaN, not an exception)."""
    try:
        return numba.njit(cache=True, error_model="numpy")(function)
    except RuntimeError:  # no folder to cache in: compiled afresh in each process
        return numba.njit(error_model="numpy")(function)
