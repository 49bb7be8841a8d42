"""Small file helpers shared by the readers and writers: readable errors, atomic writes."""

from __future__ import annotations

import json
import os
import tempfile

import numpy as np

from .errors import InputError

__all__ = ["read_text", "read_json", "atomic_write_text", "write_json"]


def read_text(path: str | os.PathLike) -> str:
    """Read a UTF-8 text file, raising :class:`InputError` that names the file on failure."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise InputError("no such file", path)
    if os.path.isdir(path):
        raise InputError("is a folder, expected a file", path)
    try:
        with open(path, encoding="utf-8") as fh:
            return fh.read()
    except UnicodeDecodeError:
        raise InputError("not a text file (cannot decode as UTF-8)", path) from None
    except OSError as exc:
        raise InputError(f"cannot read ({exc.strerror})", path) from None


def read_json(path: str | os.PathLike):
    """Parse a JSON file; NaN and Infinity literals are refused."""
    text = read_text(path)

    def _bad_constant(name):
        raise ValueError(f"{name} is not allowed")

    try:
        return json.loads(text, parse_constant=_bad_constant)
    except json.JSONDecodeError as exc:
        raise InputError(f"not valid JSON ({exc.msg} at line {exc.lineno})", path) from None
    except ValueError as exc:
        raise InputError(f"not valid JSON ({exc}: NaN or infinite number)", path) from None


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename (never half-written)."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".lightpen-", suffix=".tmp")
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file the usual permissions
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if np.isfinite(f) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def write_json(path: str | os.PathLike, doc) -> None:
    """Write a JSON document atomically; NumPy values become plain numbers, NaN/inf become null."""
    atomic_write_text(path, json.dumps(_jsonable(doc), indent=2) + "\n")


def to_jsonable(doc):
    """Public form of the JSON conversion used by :func:`write_json`."""
    return _jsonable(doc)
