"""The compiler for the few loops of detection that no library has (numba), without a compiler
wait in a user's path.

A frame's spots and identities come from some hundred small steps each over a few thousand
pixels or a few dozen points: as NumPy calls each costs more to set up than to run, so a frame
would take several times one plain pass over it. The loops that replace them are compiled by
numba and cached on disk. Compiling them all takes tens of seconds, once per machine, numba
version and source: that compile runs in a background process (:mod:`lightpen.detect._warm`),
and until it is done detection runs each loop's plain version (the same Python function, or a
NumPy equivalent given as ``fallback``), so the first run is about as fast as later ones.

``LIGHTPEN_JIT`` chooses:

* ``auto`` (default): the compiled loops where a finished background compile for this numba
  version, CPU and source is recorded in the cache folder (:func:`ready_key`), else the plain
  ones while the background compile runs; a running process switches to the compiled loops
  when that compile is done (:func:`refresh`, called per frame);
* ``compile``: the compiled loops, compiled in the foreground at their first call where the
  cache has none (the tests use it);
* ``off``: the plain loops only, nothing compiled.

The record of a finished compile (:func:`ready_key`) holds numba's version, the CPU's name and
features as numba's cache keys them, Python's version and each kernel module's modification
time and size (what numba's own cache checks): a change of any starts a new compile, and numba's
cache itself stays keyed by numba and by the CPU.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

__all__ = [
    "compile_soon",
    "jit",
    "mode",
    "ready_key",
    "refresh",
    "start_background_compile",
    "use",
]

# The modules whose kernels are compiled (their files key the record of a finished compile).
KERNEL_MODULES = ("centroid", "hypotheses", "identify", "posefit", "spots")
_MODES = ("auto", "compile", "off")
_REFRESH_S = 1.0  # how often a running process looks for a finished background compile
_STALE_LOCK_S = 900.0  # a compile's lock older than this is taken as abandoned


@dataclass
class _Kernel:
    name: str
    dispatcher: Any  # numba's dispatcher
    plain: Callable


_KERNELS: list[_Kernel] = []
_state: dict[str, Any] = {"using": None, "checked": 0.0, "started": False, "wait_s": 300.0}


def compile_soon(wait_s: float = 20.0) -> None:
    """Let the background compile start ``wait_s`` seconds after the first frame even while
    this process runs (a long-running one, as the console; by default it waits for the process
    to exit, up to 300 s, so that a command does not share its cores with the compile)."""
    _state["wait_s"] = float(wait_s)


def mode() -> str:
    """``LIGHTPEN_JIT`` (``auto``, ``compile`` or ``off``; unset: ``auto``)."""
    value = os.environ.get("LIGHTPEN_JIT", "auto").strip().lower() or "auto"
    return value if value in _MODES else "auto"


def _quiet(function: Callable) -> Callable:
    """``function`` run with NumPy's floating-point warnings off: the plain version of a loop
    compiled with NumPy's division semantics (x / 0 is inf or NaN, silently)."""

    def plain(*args):
        with np.errstate(all="ignore"):
            return function(*args)

    plain.__name__ = function.__name__
    plain.__qualname__ = function.__qualname__
    plain.__doc__ = function.__doc__
    plain.__wrapped__ = function  # type: ignore[attr-defined]
    return plain


def _njit(function: Callable):
    try:
        return numba.njit(cache=True, error_model="numpy")(function)
    except RuntimeError:  # no folder to cache in: compiled afresh in each process
        return numba.njit(error_model="numpy")(function)


def jit(function: Callable | None = None, *, fallback: Callable | None = None):
    """``function`` compiled in nopython mode with NumPy's division semantics (x / 0 is inf or
    NaN, not an exception), or its plain version (``fallback`` if given: a NumPy equivalent
    returning the same values; else ``function`` itself) until the compiled one is ready
    (see the module's docstring). Usable as ``@jit`` and ``@jit(fallback=f)``."""
    if function is None:
        return lambda f: jit(f, fallback=fallback)
    kernel = _Kernel(
        f"{function.__module__}.{function.__name__}",
        _njit(function),
        _quiet(fallback if fallback is not None else function),
    )
    _KERNELS.append(kernel)
    if _state["using"] is None:
        _state["using"] = _initial_use()
    if _state["using"] == "compiled" or (
        isinstance(_state["using"], set) and kernel.name in _state["using"]
    ):
        return kernel.dispatcher
    return kernel.plain


def _initial_use():
    """``compiled`` (every kernel), ``plain`` or the set of kernels a finished compile
    recorded."""
    m = mode()
    if m == "compile":
        return "compiled"
    if m == "off":
        return "plain"
    done = _finished_compile()
    return set(done) if done is not None else "plain"


def cache_folder() -> str | None:
    """The folder numba caches detection's kernels in (None where it has none)."""
    from . import spots  # noqa: F401  (its kernels registered)

    for kernel in _KERNELS:
        cache = getattr(kernel.dispatcher, "_cache", None)
        path = getattr(cache, "_cache_path", None)
        if path:
            return str(path)
    return None


def ready_key() -> str:
    """What a finished compile's record is valid for: numba's version, the CPU (name and
    features, as numba's cache keys its files), Python's version and each kernel module's
    modification time and size."""
    from numba.core.registry import cpu_target

    here = os.path.dirname(os.path.abspath(__file__))
    files = []
    for name in KERNEL_MODULES:
        st = os.stat(os.path.join(here, f"{name}.py"))
        files.append((name, st.st_mtime_ns, st.st_size))
    parts = (
        numba.__version__,
        repr(cpu_target.target_context.codegen().magic_tuple()),
        sys.version,
        repr(files),
    )
    return hashlib.sha256(repr(parts).encode()).hexdigest()[:20]


def _record_path(folder: str) -> str:
    return os.path.join(folder, f"lightpen-compiled-{ready_key()}.json")


def _finished_compile() -> list[str] | None:
    """The kernels a finished background compile for this machine and source holds, or None."""
    folder = _folder_early()
    if folder is None:
        return None
    try:
        with open(_record_path(folder), encoding="utf-8") as f:
            names = json.load(f)["kernels"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return [str(n) for n in names]


def _folder_early() -> str | None:
    """:func:`cache_folder` from the kernels registered so far (at import, before all are)."""
    for kernel in _KERNELS:
        path = getattr(getattr(kernel.dispatcher, "_cache", None), "_cache_path", None)
        if path:
            return str(path)
    return None


def use(names: Callable[[str], bool]) -> None:
    """Bind every kernel for which ``names(kernel)`` holds to its compiled version and the
    others to their plain ones, in every module of :mod:`lightpen.detect` that holds it."""
    swap = {}
    for k in _KERNELS:
        new = k.dispatcher if names(k.name) else k.plain
        for old in (k.dispatcher, k.plain):
            swap[id(old)] = new
    for module_name, module in list(sys.modules.items()):
        if module is None or not module_name.startswith("lightpen.detect"):
            continue
        space = vars(module)
        for attr, value in list(space.items()):
            new = swap.get(id(value))
            if new is not None and new is not value:
                space[attr] = new


def refresh() -> None:
    """In ``auto`` mode: switch to the compiled kernels once a background compile has
    finished (looked for at most once a second), and start that compile if none runs."""
    if _state["using"] == "compiled" or mode() != "auto":
        return
    now = time.monotonic()
    if now - _state["checked"] < _REFRESH_S:
        return
    _state["checked"] = now
    done = _finished_compile()
    if done is not None:
        wanted = set(done)
        use(lambda name: name in wanted)
        _state["using"] = "compiled" if wanted >= {k.name for k in _KERNELS} else wanted
        return
    if not _state["started"]:
        _state["started"] = True
        start_background_compile()


def start_background_compile() -> bool:
    """Start the compile of the kernels in a background process at low priority (one at a
    time per cache folder, by a lock file; the process outlives its caller and records what it
    compiled, :mod:`lightpen.detect._warm`). False where there is no cache folder or one
    runs."""
    folder = cache_folder()
    if folder is None:
        return False
    os.makedirs(folder, exist_ok=True)
    lock = os.path.join(folder, "lightpen-compiling.lock")
    try:
        if time.time() - os.stat(lock).st_mtime > _STALE_LOCK_S:
            os.unlink(lock)
    except OSError:
        pass
    try:
        fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except OSError:
        return False
    os.close(fd)
    env = dict(os.environ, LIGHTPEN_JIT="compile")
    try:
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "lightpen.detect._warm",
                lock,
                _record_path(folder),
                str(_state["wait_s"]),
                str(os.getpid()),
            ],  # fmt: skip
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
            close_fds=True,
        )
    except OSError:
        os.unlink(lock)
        return False
    return True
