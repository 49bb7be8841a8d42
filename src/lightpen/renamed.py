"""Old public names kept as deprecated aliases of renamed ones (the README's glossary of the
frame types says which)."""

from __future__ import annotations

import warnings
from collections.abc import Callable

__all__ = ["renamed_attributes"]


def renamed_attributes(module: str, namespace: dict, renamed: dict[str, str]) -> Callable:
    """A module-level ``__getattr__`` that gives each old name its new object, with a warning.

    Parameters
    ----------
    module : str
        The module's ``__name__`` (named in the warning).
    namespace : dict
        The module's ``globals()``, where the new names live.
    renamed : dict of str to str
        Old name -> new name.

    Returns
    -------
    callable
        ``__getattr__(name)``: the new object with a ``DeprecationWarning`` for an old name;
        ``AttributeError`` for any other.
    """

    def __getattr__(name: str):
        if name in renamed:
            warnings.warn(
                f"{module}.{name} is now {renamed[name]}", DeprecationWarning, stacklevel=2
            )
            return namespace[renamed[name]]
        raise AttributeError(f"module {module!r} has no attribute {name!r}")

    return __getattr__
