"""The tip calibration's covariance for a measuring run, from a calibration result file.

A measured point's position rests on the calibrated tip: :func:`load_tip_covariance` reads the
covariance that ``lightpen calibrate --out`` wrote for it, which every point then carries once
(it is systematic over a run).
"""

from __future__ import annotations

import os

import numpy as np

from ..errors import InputError
from ..fileio import read_json
from ..target import Target

__all__ = ["load_tip_covariance"]


def _finite_matrix(value) -> bool:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        return False
    return a.shape == (3, 3) and bool(np.all(np.isfinite(a)))


def _vec(v) -> str:
    parts = [f"{x:.4f}" if np.isfinite(x) else "-" for x in np.asarray(v, dtype=float)]
    return "(" + ", ".join(parts) + ")"


def load_tip_covariance(path: str | os.PathLike, target: Target) -> np.ndarray:
    """The tip covariance of a calibration result JSON, checked against ``target``.

    The total of the calibration's uncertainty budget (``tip_cov_total``: image noise and the
    declared inputs) where the file has one, else its image-noise ``tip_cov``.

    Parameters
    ----------
    path : str or PathLike
        A calibration result (``lightpen calibrate --out``).
    target : Target
        The calibrated target measured with: its ``tip`` must be the file's (to 1e-6 mm).

    Returns
    -------
    ndarray of shape (3, 3)
        Symmetric covariance of the tip in the target frame, mm^2.

    Raises
    ------
    InputError
        If the file is not a calibration result, an axis of its tip was not observable (no
        usable covariance), or its tip is not the target's.

    Examples
    --------
    In a folder where ``lightpen simulate --preset paper-experiment --images --out session``
    wrote a simulated session (the examples run as doctests: tests/test_docs_examples.py):

    >>> import numpy as np
    >>> import lightpen
    >>> camera = lightpen.load_camera("session/camera.yaml")
    >>> target = lightpen.load_target("session/target.yaml")
    >>> session = "session/observations.json"
    >>> result = lightpen.calibrate_session(camera, target, session, out="tip.json")
    >>> calibrated = target.with_tip(result.tip)
    >>> cov = lightpen.load_tip_covariance("tip.json", calibrated)  # mm^2
    >>> cov.shape, bool(np.allclose(cov, cov.T))
    ((3, 3), True)
    """
    path = os.fspath(path)
    doc = read_json(path)
    if not isinstance(doc, dict) or "tip_cov" not in doc or "tip" not in doc:
        raise InputError("expected a calibration result JSON with tip and tip_cov", path)
    total = doc.get("tip_cov_total")
    key = "tip_cov_total" if total is not None and _finite_matrix(total) else "tip_cov"
    try:
        tip = np.asarray(doc["tip"], dtype=np.float64)
        cov = np.asarray(doc[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(
            "tip_cov has unknown entries (an axis was not observable): no usable covariance", path
        ) from None
    if tip.shape != (3,) or cov.shape != (3, 3) or not np.all(np.isfinite(cov)):
        raise InputError("tip must be 3 numbers and tip_cov a finite 3 x 3 matrix", path)
    if np.max(np.abs(tip - target.tip)) > 1e-6:
        raise InputError(
            f"its tip {_vec(tip)} is not the target's {_vec(target.tip)}: not the "
            "calibration of this target file",
            path,
        )
    return _checked_covariance(cov, key, path)


#: Relative asymmetry of a covariance accepted as round-off.
SYMMETRY_TOL = 1e-9
#: Largest tip std per axis a calibration used for measuring may have, mm.
MAX_TIP_STD_MM = 100.0


def _checked_covariance(cov: np.ndarray, key: str, path: str) -> np.ndarray:
    """``cov`` symmetrised, after refusing one that is not symmetric (beyond round-off), not
    positive semi-definite, or with a std beyond :data:`MAX_TIP_STD_MM` on an axis."""
    scale = float(np.max(np.abs(cov)))
    asym = float(np.max(np.abs(cov - cov.T)))
    if asym > SYMMETRY_TOL * scale:
        i, j = np.unravel_index(int(np.argmax(np.abs(cov - cov.T))), cov.shape)
        raise InputError(
            f"{key} is not symmetric: entries ({i}, {j}) and ({j}, {i}) differ by {asym:.3g} "
            "mm^2 (not a covariance lightpen wrote)",
            path,
        )
    sym = 0.5 * (cov + cov.T)
    if np.linalg.eigvalsh(sym)[0] < -SYMMETRY_TOL * scale:
        raise InputError(f"{key} is not positive semi-definite (not a covariance)", path)
    std = np.sqrt(np.maximum(np.diag(sym), 0.0))
    if std.max() > MAX_TIP_STD_MM:
        raise InputError(
            f"{key} gives the tip a std of {std.max():.3g} mm on an axis: at most "
            f"{MAX_TIP_STD_MM:g} mm is a calibration to measure with",
            path,
        )
    return sym
