from __future__ import annotations

import numba
import numpy as np

from lightpen.detect import _jit


def test_jit_compiles_without_a_cache_folder(monkeypatch):
    # Where no folder can hold numba's cache (a read-only install, no writable home), the
    # loops must still compile, afresh in each process, instead of failing at import.
    calls = []
    real = numba.njit

    def njit(*args, **kwargs):
        if args:  # numba's own use of njit while compiling
            return real(*args, **kwargs)
        calls.append(kwargs.get("cache", False))
        if kwargs.get("cache"):
            raise RuntimeError("cannot cache function 'f': no locator available")
        return real(**kwargs)

    monkeypatch.setattr(_jit.numba, "njit", njit)

    def f(x):
        return x.sum() / 0.0  # NumPy's division semantics: inf, not an exception

    g = _jit.jit(f)
    assert calls == [True, False]
    assert g(np.ones(3)) == np.inf
