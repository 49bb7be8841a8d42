"""Verification of the instrument: VDI/VDE 2634 Part 1's tests and ISO 14253-1's decisions.

:mod:`.artefact` reads the calibrated artefacts (a length, a sphere), :mod:`.decision` makes the
ISO 14253-1 decision of an error against its maximum permissible error with the expanded
uncertainty ``U = 2 u``, :mod:`.length` the length measurement error test, :mod:`.sphere` the
probing error test (form and size), :mod:`.spat` the single-point articulation test from a
pivot session, and :mod:`.report` the HTML page. The reading of the guidelines implemented is
the user guide's (``docs/guide/verification.md``).
"""

from .artefact import Artefact, load_artefact
from .decision import CONFORMS, DOES_NOT_CONFORM, UNDECIDED, decide, length_mpe, overall
from .length import LengthTest, verify_length
from .spat import SpatTest, verify_spat, verify_spat_session
from .sphere import SphereTest, verify_sphere

__all__ = [
    "Artefact",
    "load_artefact",
    "CONFORMS",
    "DOES_NOT_CONFORM",
    "UNDECIDED",
    "decide",
    "overall",
    "length_mpe",
    "LengthTest",
    "verify_length",
    "SphereTest",
    "verify_sphere",
    "SpatTest",
    "verify_spat",
    "verify_spat_session",
]
