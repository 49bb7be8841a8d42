"""One-call entry points with the command line's defaults.

``calibrate_session`` is what ``lightpen calibrate`` does, ``measure_run`` what ``lightpen
measure`` does: the same detection options (the disc fit, the perspective correction from the
target file's ``led_diameter``), the same methods and options, the same workflow
(:mod:`lightpen.workflows`) and so the same files.
"""

from __future__ import annotations

import os

from .calibrate import DEFAULT_METHOD, MLOptions
from .calibrate.layout import LayoutCalibration, LayoutOptions, calibrate_target
from .calibrate.result import CalibrationResult
from .camera import Camera
from .errors import InputError
from .sessions import load_frames, session_truth
from .target import Target
from .workflows import CalibrationFiles, calibrate_frames, measure_run, write_calibration

__all__ = ["calibrate_session", "calibrate_layout", "measure_run"]


def _session(session, target: Target, camera: Camera):
    """The frames of a session path, the images not detected, and the folder's truth."""
    path = os.fspath(session)
    frames, not_detected = load_frames(path, target, camera)
    found = session_truth(path)
    return frames, not_detected, None if found is None else found[1]


def calibrate_session(
    camera: Camera,
    target: Target,
    session: str | os.PathLike,
    method: str = DEFAULT_METHOD,
    pivot_play_mm: float = 0.0,
    out: str | os.PathLike | None = None,
    write_target: str | os.PathLike | None = None,
    report: str | os.PathLike | None = None,
) -> CalibrationResult:
    """Calibrate the probe tip from a pivot session, as ``lightpen calibrate`` does.

    Parameters
    ----------
    camera : Camera
    target : Target
        Its ``led_diameter`` corrects the perspective offset of tilted LEDs in image folders.
    session : path
        An observations JSON file, or an image folder (``group1/`` and ``group2/`` inside give
        the two groups).
    method : str
        ``ml`` (default), ``two-step``, ``ref8`` or ``pivot``.
    pivot_play_mm : float
        ml: the tip's play in the cone, for the uncertainty budget.
    out : path, optional
        Write the result JSON, as ``calibrate --out`` does.
    write_target : path, optional
        Write the target carrying the calibrated tip (only if every axis is observable), as
        ``calibrate --write-target`` does.
    report : path, optional
        Write the HTML report, as ``calibrate --report`` does. The three are the command
        line's files, byte for byte (:func:`lightpen.workflows.write_calibration`).

    Returns
    -------
    CalibrationResult
        Images in which no LEDs were identified are in ``frames_rejected`` with the reason.

    Examples
    --------
    In a folder where ``lightpen simulate --preset paper-experiment --images --out session``
    wrote a simulated session (the examples run as doctests: tests/test_docs_examples.py):

    >>> import numpy as np
    >>> import lightpen
    >>> camera = lightpen.load_camera("session/camera.yaml")
    >>> target = lightpen.load_target("session/target.yaml")
    >>> session = "session/observations.json"  # or the image folder, "session"
    >>> result = lightpen.calibrate_session(camera, target, session, out="result.json")
    >>> result.method, result.observable
    ('ml', array([ True,  True,  True]))
    >>> truth = lightpen.Truth.load("session/truth.json")  # what the simulator drew
    >>> bool(np.all(np.abs(result.tip - truth.tip) < 4 * result.tip_std))
    True
    """
    if pivot_play_mm and method != "ml":
        raise InputError("the uncertainty budget is computed by method ml", "pivot_play_mm")
    frames, not_detected, truth = _session(session, target, camera)
    options = MLOptions(pivot_play_mm=pivot_play_mm) if method == "ml" else None
    cal = calibrate_frames(camera, target, [frames], method, options, None, [not_detected], truth)
    write_calibration(cal, camera, CalibrationFiles(out, write_target, report))
    return cal.result


def calibrate_layout(
    camera: Camera,
    target: Target,
    sessions: list,
    options: LayoutOptions | None = None,
) -> LayoutCalibration:
    """The LED layout and each session's tip, as ``lightpen calibrate --refine-target`` does.

    Parameters
    ----------
    camera : Camera
    target : Target
    sessions : list of path
        Observations files or image folders, one per session.
    options : LayoutOptions, optional

    Returns
    -------
    LayoutCalibration
        ``.target`` is the refined target (with ``led_std``), ``.results`` one result per session.

    Examples
    --------
    In a folder where ``lightpen simulate --preset paper-experiment --images --out session``
    wrote a simulated session (the examples run as doctests: tests/test_docs_examples.py):

    >>> import lightpen
    >>> camera = lightpen.load_camera("session/camera.yaml")
    >>> target = lightpen.load_target("session/target.yaml")
    >>> cal = lightpen.calibrate_layout(camera, target, ["session/observations.json"])
    >>> cal.target.leds.shape, cal.led_std.shape, len(cal.results)
    ((8, 3), (8, 3), 1)
    >>> lightpen.save_target(cal.target, "calibrated.yaml")  # with led_std: measure reads it
    """
    frames = [_session(s, target, camera)[0] for s in sessions]
    return calibrate_target(camera, target, frames, options)
