"""Probe-tip calibration methods; every one maps (camera, target, frames) to a result.

:func:`calibrate` runs a method by name and adds the Cramer-Rao bound of the tip for the frames,
evaluated once and the same way for every method (:data:`BOUND_RULE`): at the joint
maximum-likelihood estimate, with the image noise that estimate fits, over the frames it uses.
Evaluated at each method's own estimate with its own fitted noise, the bound would move with the
method (a worse estimate fits a larger noise and reports a larger bound), which is not what a
bound is for.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol

import numpy as np

from ..camera import Camera
from ..errors import InputError, LightpenError
from ..observations import Frame, frame_problem
from ..target import Target
from .details import (
    Details,
    LayoutDetails,
    MLDetails,
    PivotDetails,
    Ref8Details,
    TwoStepDetails,
)
from .layout import LayoutCalibration, LayoutOptions, calibrate_target
from .ml import MLOptions, calibrate_ml, fit_ml
from .ml.estimator import result_of_fit
from .pnp_pivot import calibrate_pivot
from .ref8 import calibrate_ref8
from .result import CalibrationResult
from .two_step import TwoStepOptions, calibrate_two_step


class CalibrationMethod(Protocol):
    """What every calibration method is: ``(camera, target, frames, options=None) -> result``.

    ``options`` is the method's frozen options dataclass (:data:`METHOD_OPTIONS`), or None for its
    defaults; a method without options refuses any.
    """

    def __call__(
        self, camera: Camera, target: Target, frames: list[Frame], options=None
    ) -> CalibrationResult: ...


METHODS: dict[str, CalibrationMethod] = {
    "ml": calibrate_ml,
    "two-step": calibrate_two_step,
    "ref8": calibrate_ref8,
    "pivot": calibrate_pivot,
}
# The options type each method takes (None: it has none).
METHOD_OPTIONS: dict[str, type | None] = {
    "ml": MLOptions,
    "two-step": TwoStepOptions,
    "ref8": TwoStepOptions,
    "pivot": None,
}
DEFAULT_METHOD = "ml"  # the best on every setup of benchmarks/tip_calibration.py

__all__ = [
    "CalibrationResult",
    "MLOptions",
    "TwoStepOptions",
    "calibrate",
    "calibrate_ml",
    "calibrate_two_step",
    "calibrate_ref8",
    "calibrate_pivot",
    "calibrate_target",
    "LayoutOptions",
    "LayoutCalibration",
    "METHODS",
    "METHOD_OPTIONS",
    "Details",
    "TwoStepDetails",
    "Ref8Details",
    "PivotDetails",
    "MLDetails",
    "LayoutDetails",
    "CalibrationMethod",
    "DEFAULT_METHOD",
    "BOUND_RULE",
    "common_bound",
    "screen_frames",
]

BOUND_RULE = (
    "at the ml estimate, with the image noise ml fits there, over the frames the method used "
    "(those ml keeps of them): the same for every method"
)


def screen_frames(camera, frames) -> tuple[list, dict]:
    """Frames whose points the camera can have imaged, and the others with the reason.

    Frames with a point far outside the image or where the distortion cannot be inverted
    (:func:`lightpen.observations.frame_problem`) are set aside, named with the reason; when
    they are most of the session, the whole session is refused.

    Raises
    ------
    InputError
        If more than half of the frames are set aside.
    """
    kept, rejected = [], {}
    for f in frames:
        why = frame_problem(camera, f)
        if why is None:
            kept.append(f)
        else:
            rejected[f.name] = why
    if len(rejected) * 2 > len(frames):
        name, why = next(iter(rejected.items()))
        raise InputError(
            f"{len(rejected)} of {len(frames)} frames cannot come from this camera (e.g. frame "
            f"{name!r}: {why}): wrong camera file, or points in other units?"
        )
    return kept, rejected


def calibrate(
    method: str, camera, target, frames, options=None, reference: CalibrationResult | None = None
) -> CalibrationResult:
    """Run a calibration method by name and report the Cramer-Rao bound of the tip.

    Parameters
    ----------
    method : str
        A key of :data:`METHODS`.
    camera, target, frames
        As the methods take them.
    options : MLOptions or TwoStepOptions, optional
    reference : CalibrationResult, optional
        An ml result on the same frames (saves fitting it again when several methods run).

    Returns
    -------
    CalibrationResult
        With ``details.crlb_tip_std`` (mm), ``details.crlb_sigma_px`` and
        ``details.crlb_rule`` (:data:`BOUND_RULE`) from :func:`common_bound`; when ml cannot
        fit the frames, ``crlb_rule`` says why and there is no bound.

    Examples
    --------
    In a folder where ``lightpen simulate --preset paper-experiment --images --out session``
    wrote a simulated session (the examples run as doctests: tests/test_docs_examples.py):

    >>> import lightpen
    >>> camera = lightpen.load_camera("session/camera.yaml")
    >>> target = lightpen.load_target("session/target.yaml")
    >>> frames = lightpen.load_observations("session/observations.json", target.n_leds)
    >>> result = lightpen.calibrate_tip("two-step", camera, target, frames)
    >>> result.method, result.tip.shape, len(result.frames_used)
    ('two-step', (3,), 22)
    >>> result.details.crlb_tip_std.shape  # the bound, the same for every method
    (3,)
    """
    if method not in METHODS:
        raise InputError(f"unknown method {method!r}; known: {', '.join(METHODS)}", "--method")
    fn = METHODS[method]
    check_options(method, options)
    frames, screened = screen_frames(camera, frames)
    result = fn(camera, target, frames, options)
    if screened:
        result = dataclasses.replace(
            result, frames_rejected={**screened, **dict(result.frames_rejected)}
        )
    if method == "ml":  # its own bound is at its estimate with its fitted noise: the rule
        reference = result
    if not isinstance(result.details, Details):
        raise TypeError(f"method {method!r} returned untyped details: {type(result.details)}")
    # the bound of the frames the method used (ref8 uses group 1 alone)
    used = set(result.frames_used)
    if method != "ml" and not all(f.name in used for f in frames):
        frames = [f for f in frames if f.name in used]
        reference = None
    details = result.details.with_bound(**common_bound(camera, target, frames, reference))
    return dataclasses.replace(result, details=details)


def check_options(method: str, options) -> None:
    """Refuse options of the wrong type for ``method`` (``TypeError`` naming both).

    Raises
    ------
    TypeError
        If ``options`` is neither None nor an instance of ``METHOD_OPTIONS[method]``.
    """
    want = METHOD_OPTIONS[method]
    if options is None:
        return
    if want is None:
        raise TypeError(f"method {method!r} takes no options, got {type(options).__name__}")
    if not isinstance(options, want):
        raise TypeError(f"method {method!r} takes {want.__name__}, got {type(options).__name__}")


def common_bound(camera, target, frames, reference: CalibrationResult | None = None) -> dict:
    """The Cramer-Rao bound of the tip for a session, the same for every method.

    Parameters
    ----------
    camera, target, frames
        The session.
    reference : CalibrationResult, optional
        The default ml result on these frames; fitted here when not given.

    Returns
    -------
    dict
        ``crlb_tip_std`` (ndarray of shape (3,), mm), ``crlb_sigma_px`` (px), ``crlb_frames``
        (frames ml used) and ``crlb_rule`` (:data:`BOUND_RULE`); only ``crlb_rule`` (why not)
        when ml cannot fit the frames.
    """
    if reference is None or reference.method != "ml":
        try:  # (the session passed the method's adequacy test: the bound's fit is not judged)
            opt = MLOptions()
            fit = fit_ml(camera, target, frames, opt, judge=False)
            fit = dataclasses.replace(fit, evidence=None)
            reference = result_of_fit(camera, target, fit, opt)
        except LightpenError as exc:
            return {"crlb_rule": f"not evaluated: ml cannot fit these frames ({exc.message})"}
    d = reference.details
    if not isinstance(d, MLDetails) or d.crlb_tip_std is None:
        return {"crlb_rule": "not evaluated: ml gave no bound"}
    return {
        "crlb_tip_std": np.asarray(d.crlb_tip_std, dtype=np.float64),
        "crlb_sigma_px": float(d.sigma_image_px),
        "crlb_frames": len(reference.frames_used),
        "crlb_rule": BOUND_RULE,
    }
