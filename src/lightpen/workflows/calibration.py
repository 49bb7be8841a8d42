"""Calibrate and write: one pivot session (or several, with the layout) to its files.

What ``lightpen calibrate``, :func:`lightpen.calibrate_session` and the console's **Calibrate
now** do, written once: calibrate the frames (a method, or the LED layout too), merge the images
in which detection found no target into ``frames_rejected``, and write the result JSON, the
target carrying the calibrated tip (or layout), the HTML report and, for the console, the
session's observations.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ..calibrate import DEFAULT_METHOD, calibrate
from ..calibrate.fixture import contact_for
from ..calibrate.layout import LayoutCalibration, LayoutOptions, calibrate_target
from ..calibrate.result import CalibrationResult
from ..camera import Camera
from ..errors import InputError
from ..fileio import write_json
from ..observations import Frame, save_observations
from ..target import Target, save_target
from ..truth import Truth

__all__ = [
    "CalibrationFiles",
    "SessionCalibration",
    "calibrate_frames",
    "write_calibration",
    "write_report",
    "target_note",
]


@dataclass(frozen=True)
class CalibrationFiles:
    """Where a calibration's files go (None: not written).

    Parameters
    ----------
    result : path, optional
        The result JSON (``calibrate --out``).
    target : path, optional
        The target file carrying the calibrated tip, or the refined layout
        (``--write-target``); written only when every axis of the tip is observable.
    report : path, optional
        The self-contained HTML report (``--report``).
    observations : path, optional
        The frames calibrated, as an observations file (the console's
        ``pivot-observations.json``).
    overlays : path, optional
        A folder of detection overlays the report shows thumbnails of.
    """

    result: str | os.PathLike | None = None
    target: str | os.PathLike | None = None
    report: str | os.PathLike | None = None
    observations: str | os.PathLike | None = None
    overlays: str | os.PathLike | None = None


@dataclass(frozen=True)
class SessionCalibration:
    """A calibration ready to be written.

    Parameters
    ----------
    result : CalibrationResult
        The (last) session's result, the images detection could not use merged into its
        ``frames_rejected``.
    results : tuple of CalibrationResult
        One per session (several only with the layout calibrated), merged likewise.
    target : Target
        The target the calibration started from (the target file).
    calibrated : Target
        ``target`` with the calibrated tip, or the refined layout (with ``led_std``); ``target``
        itself where the tip is not observable on every axis.
    sessions : tuple of list of Frame
        The frames of each session.
    layout : LayoutCalibration or None
        The layout's calibration (``--refine-target``), else None.
    truth : Truth or None
        The simulated truth of the (last) session, where its folder has one: the report shows
        the error against it.
    contact : dict or None
        What a single session's tip std assumes of the tip's contact in the cone
        (:func:`lightpen.calibrate.fixture.contact_for`), written into the result JSON as
        ``contact``, for every method and for the layout's calibration (its sessions
        together); None where the tip is not determined.
    contact_warning : str or None
        Its warning for a session tilted too little, if any.
    """

    result: CalibrationResult
    results: tuple
    target: Target
    calibrated: Target
    sessions: tuple
    layout: LayoutCalibration | None = None
    truth: Truth | None = None
    contact: dict | None = None
    contact_warning: str | None = None

    @property
    def method(self) -> str:
        """The method as the files name it: ``ml --refine-target`` for the layout."""
        return "ml --refine-target" if self.layout is not None else self.result.method

    @property
    def frames(self) -> list[Frame]:
        """The frames of the (last) session: those the report shows."""
        return list(self.sessions[-1])

    @property
    def report_target(self) -> Target:
        """The target the report draws: the refined layout, or the target file's."""
        return self.calibrated if self.layout is not None else self.target

    @property
    def observable(self) -> bool:
        """Every axis of the tip is observable (a target file may be written)."""
        return bool(all(self.result.observable))

    def result_json(self, paths: Sequence[str] | None = None) -> dict:
        """The result JSON; several sessions add ``sessions``, each one's result (with its
        ``observations``, where ``paths`` names them)."""
        doc = self.result.to_json()
        if self.contact is not None:
            doc["contact"] = self.contact
        if len(self.results) > 1:
            names = list(paths) if paths is not None else [None] * len(self.results)
            doc["sessions"] = [
                dict(r.to_json(), **({"observations": p} if p is not None else {}))
                for r, p in zip(self.results, names)
            ]
        return doc


def _merge_rejected(result: CalibrationResult, not_detected: Mapping[str, str] | None):
    if not not_detected:
        return result
    rejected = {**not_detected, **result.frames_rejected}
    return dataclasses.replace(result, frames_rejected=rejected)


def calibrate_frames(
    camera: Camera,
    target: Target,
    sessions: Sequence[Sequence[Frame]],
    method: str = DEFAULT_METHOD,
    options=None,
    layout: LayoutOptions | None = None,
    not_detected: Sequence[Mapping[str, str]] | None = None,
    truth: Truth | None = None,
) -> SessionCalibration:
    """Calibrate the tip (or the layout too) from the frames of one or more sessions.

    Parameters
    ----------
    camera : Camera
    target : Target
    sessions : list of list of Frame
        The frames of each session; several only with ``layout``.
    method : str
        ``ml`` (default), ``two-step``, ``ref8`` or ``pivot``; ``ml`` with ``layout``.
    options : MLOptions or TwoStepOptions, optional
        The method's options.
    layout : LayoutOptions, optional
        Calibrate the LED layout too (``calibrate --refine-target``).
    not_detected : list of dict of str to str, optional
        Per session, the images detection could not use, with the reason: merged into each
        result's ``frames_rejected``.
    truth : Truth, optional
        The simulated truth of the (last) session, for the report.

    Returns
    -------
    SessionCalibration

    Raises
    ------
    InputError, DegenerateError, ModelError
        As :func:`lightpen.calibrate.calibrate` and
        :func:`lightpen.calibrate.layout.calibrate_target`.
    """
    frames: tuple[list[Frame], ...] = tuple(list(s) for s in sessions)
    missed = list(not_detected) if not_detected is not None else [{}] * len(frames)
    if len(missed) != len(frames):
        raise ValueError(
            f"not_detected: one mapping per session expected, got {len(missed)} for "
            f"{len(frames)} sessions"
        )
    if layout is None:
        if len(frames) != 1:
            raise InputError(
                "several sessions are calibrated together only with the layout (each has its "
                "own pivot point); calibrate them one by one otherwise",
                "sessions",
            )
        result = calibrate(method, camera, target, frames[0], options)
        result = _merge_rejected(result, missed[0])
        # an axis not observable has no value: no target carries it (none is written)
        calibrated = target.with_tip(result.tip) if all(result.observable) else target
        contact, warning = contact_for([result], camera, target, list(frames))
        return SessionCalibration(
            result, (result,), target, calibrated, frames, None, truth, contact, warning
        )
    if method != "ml":
        raise InputError(f"the layout is calibrated by ml, not {method}", "method")
    cal = calibrate_target(camera, target, list(frames), layout)
    results = tuple(_merge_rejected(r, m) for r, m in zip(cal.results, missed))
    contact, warning = contact_for(list(results), camera, cal.target, list(frames))
    return SessionCalibration(
        results[-1], results, target, cal.target, frames, cal, truth, contact, warning
    )


def _fmt(v, digits: int = 4) -> str:
    return "(" + ", ".join(f"{x:.{digits}f}" if np.isfinite(x) else "-" for x in v) + ")"


def target_note(cal: SessionCalibration) -> str:
    """The comment heading the written target file: how it was calibrated."""
    r = cal.result
    if cal.layout is None:
        return (
            f"calibrated by lightpen ({r.method}); tip std {_fmt(r.tip_std)} mm; from "
            f"{len(r.frames_used)} frames"
        )
    std = cal.layout.led_std
    finite = std[np.isfinite(std)]
    return (
        f"LED layout and tip calibrated by lightpen (ml --refine-target) from "
        f"{sum(len(x.frames_used) for x in cal.results)} frames in {len(cal.results)} "
        f"session(s); tip std {_fmt(r.tip_std)} mm; LED std up to "
        f"{1000 * (finite.max() if finite.size else np.inf):.1f} um"
    )


def write_report(cal: SessionCalibration, camera: Camera, path, overlays=None) -> None:
    """Write the calibration's HTML report (its figures take seconds: matplotlib)."""
    from ..report import write_calibration_report  # matplotlib only when asked

    write_calibration_report(
        os.fspath(path),
        cal.result,
        camera,
        cal.report_target,
        cal.frames,
        cal.truth,
        overlays=None if overlays is None else os.fspath(overlays),
        contact=cal.contact,
    )


def write_calibration(
    cal: SessionCalibration,
    camera: Camera,
    files: CalibrationFiles,
    paths: Sequence[str] | None = None,
) -> list[str]:
    """Write the files of a calibration; returns the paths written, in order.

    Parameters
    ----------
    cal : SessionCalibration
    camera : Camera
    files : CalibrationFiles
        Where each file goes. The target file is written only when the tip is observable on
        every axis (never a target with an unknown tip).
    paths : list of str, optional
        The sessions' observations, named in the result JSON of several sessions.

    Returns
    -------
    list of str
    """
    written = []
    if files.result is not None:
        write_json(os.fspath(files.result), cal.result_json(paths))
        written.append(os.fspath(files.result))
    if files.report is not None:
        write_report(cal, camera, files.report, files.overlays)
        written.append(os.fspath(files.report))
    if files.target is not None and cal.observable:
        save_target(cal.calibrated, os.fspath(files.target), comment=target_note(cal))
        written.append(os.fspath(files.target))
    if files.observations is not None:
        save_observations(cal.frames, os.fspath(files.observations))
        written.append(os.fspath(files.observations))
    return written
