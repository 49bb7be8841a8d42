"""Measure-run: frames from any source to measured points, as ``lightpen measure`` does.

The command line records the run to its files as it comes (:func:`lightpen.measuring.record_run`);
the Python API collects it (:func:`measure_run`). Both take their frames' measurements from
:func:`measure_frames`, so a source is read and detected the same way by both.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator

from ..camera import Camera
from ..measuring import (
    FrameMeasurement,
    GenICamCamera,
    ImageFiles,
    LiveCamera,
    MeasureResult,
    StillConfig,
    VideoFile,
    measure_images,
    measure_observations,
    measure_points,
)
from ..observations import Frame, load_observations
from ..target import Target

__all__ = ["measure_frames", "measure_run"]

_SOURCES = (ImageFiles, VideoFile, LiveCamera, GenICamCamera)


def _paths(source) -> list[str] | None:
    """The image paths ``source`` names, or None if it is not paths."""
    if isinstance(source, (str, os.PathLike)):
        return [os.fspath(source)]
    if isinstance(source, (list, tuple)) and source:
        if all(isinstance(p, (str, os.PathLike)) for p in source):
            return [os.fspath(p) for p in source]
    return None


def measure_frames(
    source,
    camera: Camera,
    target: Target,
    options=None,
    sigma_px: float | None = None,
    overlay: str | None = None,
) -> Iterator[FrameMeasurement]:
    """Each frame of a source measured: its tip in the camera frame with its covariance.

    Parameters
    ----------
    source : path, list of paths, a frame source, or iterable of Frame
        An observations JSON file, image files / folders / globs, an opened source
        (:class:`~lightpen.measuring.ImageFiles`, :class:`~lightpen.measuring.VideoFile`,
        :class:`~lightpen.measuring.LiveCamera`, :class:`~lightpen.measuring.GenICamCamera`),
        or frames of detected points.
    camera : Camera
    target : Target
        ``target.tip`` is the calibrated tip.
    options : DetectOptions, optional
        Detection of images (default: the command line's, the perspective correction from the
        target's ``led_diameter``).
    sigma_px : float, optional
        Known image noise (default: fitted per frame).
    overlay : str, optional
        Images: a folder for one detection overlay per frame.

    Returns
    -------
    iterator of FrameMeasurement
    """
    paths = _paths(source)
    if paths is not None and len(paths) == 1 and paths[0].lower().endswith(".json"):
        frames: Iterable[Frame] = load_observations(paths[0], target.n_leds)
        return measure_observations(frames, camera, target, sigma_px)
    if paths is not None or isinstance(source, _SOURCES):
        from ..detect import DetectOptions

        if options is None:
            options = DetectOptions(led_diameter_mm=target.led_diameter_mm)
        images = ImageFiles(paths, options) if paths is not None else source
        return measure_images(images, camera, target, options, sigma_px, overlay=overlay)
    return measure_observations(source, camera, target, sigma_px)


def measure_run(
    camera: Camera,
    target: Target,
    source,
    config: StillConfig | None = None,
    tip_cov=None,
    sigma_px: float | None = None,
) -> MeasureResult:
    """Measure points with a calibrated pen, as ``lightpen measure`` does (no files written).

    Parameters
    ----------
    camera : Camera
    target : Target
        ``target.tip`` is the calibrated tip.
    source : path, list of paths, a frame source, or iterable of Frame
        As :func:`measure_frames`.
    config : StillConfig, optional
        How frames close into points (default: the command line's).
    tip_cov : ndarray of shape (3, 3), optional
        The tip calibration's covariance, added once per point.
    sigma_px : float, optional
        Known image noise (default: fitted per frame).

    Returns
    -------
    MeasureResult

    Examples
    --------
    In a folder where ``lightpen simulate --measure square --out run`` wrote a simulated
    measuring run (the examples run as doctests: tests/test_docs_examples.py):

    >>> import numpy as np
    >>> import lightpen
    >>> camera = lightpen.load_camera("run/camera.yaml")
    >>> target = lightpen.load_target("run/target.yaml")  # its tip is the calibrated one
    >>> run = lightpen.measure_run(camera, target, "run/observations.json")
    >>> [p.name for p in run.points]
    ['p1', 'p2', 'p3', 'p4']
    >>> got = np.array([p.point for p in run.points])  # camera frame, mm
    >>> std = np.array([np.sqrt(np.diag(p.cov)) for p in run.points])
    >>> want = lightpen.read_points_csv("run/truth-points.csv").points
    >>> bool(np.all(np.abs(got - want) < 4 * std))
    True
    """
    outcomes = measure_frames(source, camera, target, None, sigma_px)
    return measure_points(outcomes, config or StillConfig(), tip_cov)
