"""Each method's details of :attr:`CalibrationResult.details`, typed: one frozen dataclass per
method, its fields documented with their units, and on each field (``field(metadata=...)``) what
the calibration report calls it, its unit and where it shows it.

- :class:`TwoStepDetails` (``two-step``), :class:`Ref8Details` (``ref8``), :class:`PivotDetails`
  (``pivot``, the PnP baseline), :class:`MLDetails` (``ml``) and :class:`LayoutDetails` (``ml
  --refine-target``, :func:`~lightpen.calibrate.calibrate_target`).
- Every method's details end with the Cramer-Rao bound of the session (the ``crlb_*`` fields,
  filled by :func:`~lightpen.calibrate.calibrate`; absent, not ``null``, when not evaluated).
- :data:`DETAILS`, the registry the report labels its table from, is derived from the fields.

The field names are the result JSON's keys and the field order is their order in the file. A
details object is also a read-only mapping of those keys (``details["dz"]``, ``"dz" in
details``), for code that handles every method alike; within the library, code reads
attributes.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError

__all__ = [
    "Detail",
    "DETAILS",
    "Details",
    "TwoStepDetails",
    "Ref8Details",
    "PivotDetails",
    "MLDetails",
    "LayoutDetails",
    "details_type",
]


@dataclass(frozen=True)
class Detail:
    """What the report shows for one details field.

    Parameters
    ----------
    label : str
        What it is, as the report's details table says it.
    unit : str
        Its unit ("" for none).
    shown : str
        Where the report shows it: ``"table"`` (the details table), ``"figure"`` (a figure) or
        ``"own table"`` (a table of its own: the budget, the refined layout).
    """

    label: str
    unit: str
    shown: str = "table"


# How a field's JSON value is read back (``from_json``): "array" float64 (null: inf, a std or
# covariance not determined), "float" (null: NaN), "int", "bool", "str", "json" (as it is: names,
# nested records).
_WANT = {"array": "numbers", "float": "a number", "int": "an integer", "bool": "true or false",
         "str": "a string", "json": "JSON"}  # fmt: skip
_KINDS = tuple(_WANT)


def _detail(label: str, unit: str = "", shown: str = "table", kind: str = "json",
            optional: bool = False):  # fmt: skip
    """A details field: its report metadata, how JSON reads back into it, and (``optional``)
    whether it may be absent (``None``: left out of the JSON, not written as null)."""
    assert kind in _KINDS
    meta = {"detail": Detail(label, unit, shown), "kind": kind, "optional": optional}
    return field(default=None if optional else dataclasses.MISSING, metadata=meta)


@dataclass(frozen=True)
class Details(Mapping):
    """Base of every method's details: a read-only mapping of the fields present, in the
    result file's order."""

    def _present(self) -> Iterator[tuple[str, object]]:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value is None and f.metadata.get("optional"):
                continue
            yield f.name, value

    def __getitem__(self, key: str):
        for name, value in self._present():
            if name == key:
                return value
        raise KeyError(key)

    def __iter__(self) -> Iterator[str]:
        return (name for name, _ in self._present())

    def __len__(self) -> int:
        return sum(1 for _ in self._present())

    def to_json(self) -> dict:
        """The entries of the result JSON, in order (before the JSON conversion)."""
        return dict(self._present())

    def with_bound(self, **bound):
        """A copy with the session's bound (``crlb_*`` fields; those not given are absent)."""
        keys = [f.name for f in dataclasses.fields(_Bound)]
        return dataclasses.replace(self, **{k: bound.get(k) for k in keys})

    @classmethod
    def from_json(cls, doc: Mapping, source: str | None = None):
        """The details a result JSON document holds (its other keys ignored).

        Raises
        ------
        InputError
            For a field that is missing (and not optional) or of the wrong type.
        """
        values = {}
        for f in dataclasses.fields(cls):
            if f.name not in doc:
                if f.metadata.get("optional"):
                    continue
                raise InputError(f"missing field {f.name!r}", source)
            kind = f.metadata["kind"]
            try:
                values[f.name] = _read(doc[f.name], kind)
            except (TypeError, ValueError):
                raise InputError(f"{f.name} must be {_WANT[kind]}", source) from None
        return cls(**values)


def _read(value, kind: str):
    if value is None:
        return np.nan if kind == "float" else None
    if kind == "array":

        def fill(v):
            return [fill(x) for x in v] if isinstance(v, list) else (np.inf if v is None else v)

        return np.asarray(fill(value), dtype=np.float64)
    if kind == "float":
        return float(value)
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise TypeError(value)
        return value
    if kind == "bool":
        if not isinstance(value, bool):
            raise TypeError(value)
        return value
    if kind == "str":
        if not isinstance(value, str):
            raise TypeError(value)
        return value
    return value


# -- fields shared by several methods (one definition each) --------------------------------------

_POSE_METHOD = ("per-frame pose", "")
_REPEATABILITY = ("repeatability: std of corrected T' (group 1)", "mm")


@dataclass(frozen=True, kw_only=True)
class _Bound(Details):
    """The session's Cramer-Rao bound, the same for every method (set by ``calibrate``).

    Parameters
    ----------
    crlb_tip_std : ndarray of shape (3,) or None
        The bound of the tip's std, at the ml estimate with ml's fitted noise, mm.
    crlb_sigma_px : float or None
        The image noise of the bound, px.
    crlb_frames : int or None
        The frames ml used for it.
    crlb_rule : str or None
        How the bound is evaluated, or why it is not.
    """

    crlb_tip_std: np.ndarray | None = _detail(
        "Cramer-Rao bound of the tip std", "mm", kind="array", optional=True
    )
    crlb_sigma_px: float | None = _detail(
        "image noise of the bound", "px", kind="float", optional=True
    )
    crlb_frames: int | None = _detail("frames of the bound", kind="int", optional=True)
    crlb_rule: str | None = _detail("how the bound is evaluated", kind="str", optional=True)


@dataclass(frozen=True, kw_only=True)
class _Total(Details):
    """The declared inputs' budget of a per-frame-pose method (:mod:`.declared_inputs`): absent
    where the files declare none, or in a result written before it."""

    tip_cov_total: np.ndarray | None = _detail(
        "tip covariance, image noise and declared inputs", "mm^2", "own table", "array",
        optional=True,
    )  # fmt: skip
    tip_std_total: np.ndarray | None = _detail(
        "tip std, image noise and declared inputs", "mm", "own table", "array", optional=True
    )
    budget: list | None = _detail(
        "uncertainty budget: per source, its input std and its tip contribution", "mm",
        "own table", optional=True,
    )  # fmt: skip


@dataclass(frozen=True, kw_only=True)
class _TwoStep(Details):
    pose_method: str = _detail(*_POSE_METHOD, kind="str")
    dx: float = _detail("dx (paper's correction; tip x = nominal - dx)", "mm", kind="float")
    dy: float = _detail("dy (paper's correction; tip y = nominal - dy)", "mm", kind="float")
    dz: float = _detail("dz: slope of T''_y on sin(beta) (tip height)", "mm", kind="float")
    dz_eq8: float = _detail("dz by eq (8), two frames", "mm", kind="float")
    dz_eq8_frames: list = _detail("eq (8) frames")
    step1_position: np.ndarray = _detail(
        "step-1 position (x0, y0, z0), camera frame", "mm", kind="array"
    )
    repeatability_mm: np.ndarray = _detail(*_REPEATABILITY, kind="array")
    resolution_z_mm: float = _detail(
        "z resolution 2 sigma_y / sin(max delta beta)", "mm", kind="float"
    )
    sigma_z_eq9_mm: float = _detail("sigma_z by eq (9)", "mm", kind="float")
    sigma_beta_deg: float = _detail("sigma_beta assumed in eq (9)", "deg", kind="float")
    image_noise_px: float = _detail(
        "image noise pooled over the frames' pose fits", "px", kind="float"
    )
    image_noise_dof: int = _detail("its degrees of freedom", kind="int")
    std_z_widening: float = _detail(
        "z std widened by (scatter beyond the image noise)", kind="float"
    )
    std_z_image_noise_mm: float = _detail(
        "z std from the image noise (before any widening)", "mm", kind="float"
    )
    std_z_residual_based_mm: float = _detail(
        "z std from the slope's residuals (equal noise)", "mm", kind="float"
    )
    std_xy_residual_based_mm: np.ndarray = _detail(
        "x, y std from step 1's residuals", "mm", kind="array"
    )
    group1: dict = _detail("group 1 per-frame positions and tips (Fig. 3)", "mm", "figure")
    group2: dict = _detail("group 2 per-frame positions and tilts (Figs. 6/7)", "mm", "figure")


@dataclass(frozen=True, kw_only=True)
class TwoStepDetails(_Bound, _Total, _TwoStep):
    """The paper's two-step method (``two-step``).

    Parameters
    ----------
    pose_method : str
        How each frame's pose was found (``homography`` or ``ippe``).
    dx, dy : float
        The paper's corrections from step 1 (tip x = nominal - dx), mm.
    dz : float
        Step 2's least-squares slope of T''_y on sin(beta): the tip's height, mm.
    dz_eq8 : float
        The same from eq (8) on two frames, mm; ``dz_eq8_frames`` names them.
    dz_eq8_frames : list of str
    step1_position : ndarray of shape (3,)
        Step 1's fitted position (x0, y0, z0), camera frame, mm.
    repeatability_mm : ndarray of shape (3,)
        Std of the corrected T' over group 1, mm.
    resolution_z_mm : float
        The paper's z resolution 2 sigma_y / sin(max delta beta), mm.
    sigma_z_eq9_mm : float
        sigma_z by eq (9), mm, with ``sigma_beta_deg`` (deg) assumed.
    sigma_beta_deg : float
    image_noise_px : float
        Image noise pooled over every frame's homography, px, with ``image_noise_dof``.
    image_noise_dof : int
    std_z_widening : float
        Factor (>= 1) by which z's std was widened for scatter beyond the image noise.
    std_z_image_noise_mm : float
        z's std from the image noise, before any widening, mm.
    std_z_residual_based_mm : float
        z's std from the slope's residuals (equal noise per frame), mm.
    std_xy_residual_based_mm : ndarray of shape (2,)
        x, y std from step 1's residuals, mm.
    group1 : dict
        Group 1 per frame (Fig. 3): ``names``, ``T_before`` and ``T_corrected`` (K, 3) mm,
        ``gamma_deg`` (K,).
    group2 : dict
        Group 2 per frame (Figs. 6/7): ``names``, ``T_corrected`` (K, 3) mm, ``T_y`` (K,) mm,
        ``beta_deg``, ``sin_beta``, ``slope_intercept`` [dz, c0] mm, ``direction_y`` (3,).
    tip_cov_total : ndarray of shape (3, 3) or None
        The tip's covariance with the declared inputs (``led_std``, ``intrinsics_std``)
        propagated through the method (:mod:`~lightpen.calibrate.declared_inputs`), mm^2;
        None where the files declare none.
    tip_std_total : ndarray of shape (3,) or None
        Its std, mm (``inf`` on an axis not observable).
    budget : list of dict or None
        Per source: ``source``, ``input_std`` (the std, and how it is propagated),
        ``tip_std`` (3,) mm.
    crlb_tip_std, crlb_sigma_px, crlb_frames, crlb_rule
        The session's bound (every method's, see :func:`~lightpen.calibrate.calibrate`).
    """


@dataclass(frozen=True, kw_only=True)
class _Ref8(Details):
    pose_method: str = _detail(*_POSE_METHOD, kind="str")
    corrections: list = _detail("corrections (dx, dy, dz)", "mm")
    positions: np.ndarray = _detail(
        "per-frame tip positions, camera frame", "mm", "figure", kind="array"
    )
    repeatability_mm: np.ndarray = _detail(*_REPEATABILITY, kind="array")
    tilt_span_deg: float = _detail("tilt span of the frames' normals", "deg", kind="float")
    tilt_noise_share: float = _detail(
        "share of the tilt spread that pose noise explains", kind="float"
    )


@dataclass(frozen=True, kw_only=True)
class Ref8Details(_Bound, _Total, _Ref8):
    """Ref. [8]'s Levenberg-Marquardt method (``ref8``).

    Parameters
    ----------
    pose_method : str
    corrections : list of float
        The LM corrections (dx, dy, dz), mm; NaN (``null`` in the file) for an axis the
        frames cannot observe, as in the tip (the raw values:
        :func:`~lightpen.calibrate.ref8.calibrate_ref8_with_raw`).
    positions : ndarray of shape (K, 3)
        Each frame's tip position, camera frame, mm.
    repeatability_mm : ndarray of shape (3,)
        Their std, mm.
    tilt_span_deg : float
        Span of the frames' normals, deg.
    tilt_noise_share : float
        Share of that spread the pose noise explains (near 1: no real tilt).
    tip_cov_total : ndarray of shape (3, 3) or None
        The tip's covariance with the declared inputs (``led_std``, ``intrinsics_std``)
        propagated through the method (:mod:`~lightpen.calibrate.declared_inputs`), mm^2;
        None where the files declare none.
    tip_std_total : ndarray of shape (3,) or None
        Its std, mm (``inf`` on an axis not observable).
    budget : list of dict or None
        Per source: ``source``, ``input_std`` (the std, and how it is propagated),
        ``tip_std`` (3,) mm.
    crlb_tip_std, crlb_sigma_px, crlb_frames, crlb_rule
        The session's bound.
    """


@dataclass(frozen=True, kw_only=True)
class _Pivot(Details):
    pivot_rms_mm: float = _detail("RMS pivot residual", "mm", kind="float")
    pivot_residuals_mm: np.ndarray = _detail(
        "per-frame pivot residuals", "mm", "figure", kind="array"
    )


@dataclass(frozen=True, kw_only=True)
class PivotDetails(_Bound, _Total, _Pivot):
    """Pivot calibration on each frame's PnP pose (``pivot``).

    Parameters
    ----------
    pivot_rms_mm : float
        RMS pivot residual, mm.
    pivot_residuals_mm : ndarray of shape (K, 3)
        Each frame's pivot residual, camera frame, mm.
    tip_cov_total : ndarray of shape (3, 3) or None
        The tip's covariance with the declared inputs (``led_std``, ``intrinsics_std``)
        propagated through the method (:mod:`~lightpen.calibrate.declared_inputs`), mm^2;
        None where the files declare none.
    tip_std_total : ndarray of shape (3,) or None
        Its std, mm (``inf`` on an axis not observable).
    budget : list of dict or None
        Per source: ``source``, ``input_std`` (the std, and how it is propagated),
        ``tip_std`` (3,) mm.
    crlb_tip_std, crlb_sigma_px, crlb_frames, crlb_rule
        The session's bound.
    """


@dataclass(frozen=True, kw_only=True)
class _MLFit(Details):
    pivot_std: np.ndarray = _detail("pivot std, camera frame", "mm", kind="array")
    pivot_cov: np.ndarray = _detail("pivot covariance, camera frame", "mm^2", "figure", "array")
    sigma_px: float = _detail("fitted image noise sigma", "px", kind="float")
    sigma_image_px: float = _detail(
        "image noise sigma, net of the declared inputs", "px", kind="float"
    )
    model_misfit: dict | None = _detail(
        "pivot model against free per-frame poses (ratio, p value, std factor)"
    )
    dof: int = _detail("degrees of freedom", kind="int")
    iterations: int = _detail("iterations", kind="int")
    converged: bool = _detail("converged", kind="bool")


@dataclass(frozen=True, kw_only=True)
class _MLRest(Details):
    frame_rms_px: dict = _detail("per-frame RMS reprojection error", "px", "figure")
    rejected_points: list = _detail("points rejected")
    rotation_spread_deg: np.ndarray = _detail(
        "RMS rotation seen by target x, y, z", "deg", kind="array"
    )
    loss: str = _detail("robust loss", kind="str")
    point_threshold_sigma: float = _detail("point rejection threshold", "sigma", kind="float")
    n_points: int = _detail("LED points used", kind="int")
    n_frames: int = _detail("frames used", kind="int")
    tip_cov_total: np.ndarray = _detail(
        "tip covariance, image noise and declared inputs", "mm^2", "own table", "array"
    )
    tip_std_total: np.ndarray = _detail(
        "tip std, image noise and declared inputs", "mm", "own table", "array"
    )
    budget: list = _detail(
        "uncertainty budget: per source, its input std and its tip contribution", "mm",
        "own table",
    )  # fmt: skip


@dataclass(frozen=True, kw_only=True)
class _Interval(Details):
    tip_interval95: np.ndarray | None = _detail(
        "95 % interval of the tip: profile likelihood, every declared source", "mm",
        kind="array", optional=True,
    )  # fmt: skip
    tip_interval_factor: np.ndarray | None = _detail(
        "its ends' distances over the linearised half-width (lower, upper)", kind="array",
        optional=True,
    )  # fmt: skip


_ML_DOC = """
    pivot_std : ndarray of shape (3,)
        The pivot's std, camera frame, mm.
    pivot_cov : ndarray of shape (3, 3)
        Its covariance, mm^2.
    sigma_px : float
        The fitted image noise, px.
    sigma_image_px : float
        The image noise net of the declared inputs (the budget's first item), px.
    model_misfit : dict or None
        The adequacy test: ``ratio`` (the pivot model's residuals against free per-frame
        poses), ``p_value``, ``std_factor`` (the widening applied); None when not run.
    dof : int
        Degrees of freedom of the fit.
    iterations : int
    converged : bool
    frame_rms_px : dict of str to float
        Each used frame's RMS reprojection error, px.
    rejected_points : list of dict
        Each rejected LED point: ``frame``, ``led`` and why.
    rotation_spread_deg : ndarray of shape (3,)
        RMS rotation seen about target x, y, z, deg.
    loss : str
        The robust loss.
    point_threshold_sigma : float
        The point rejection threshold, in sigma.
    n_points, n_frames : int
        LED points and frames used.
    tip_cov_total : ndarray of shape (3, 3)
        The tip's covariance with the declared inputs (the budget summed), mm^2.
    tip_std_total : ndarray of shape (3,)
        Its std, mm (``inf`` on an axis not observable).
    budget : list of dict
        Per source: ``source``, ``input_std`` (text), ``tip_std`` (3,) mm, ``tip_cov``.
"""


@dataclass(frozen=True, kw_only=True)
class MLDetails(_Bound, _Interval, _MLRest, _MLFit):
    __doc__ = (
        """The joint maximum-likelihood estimator (``ml``).

    Parameters
    ----------"""
        + _ML_DOC
        + """    tip_interval95 : ndarray of shape (3, 2) or None
        Each tip coordinate's 95 % interval (lower, upper), mm: the profile likelihood's ends
        (image noise and the layout's prior), stretched to the total std's other sources
        (:mod:`lightpen.calibrate.ml.intervals`); inf on an axis not observable.
    tip_interval_factor : ndarray of shape (3, 2) or None
        Each end's distance from the tip over the linearised half-width (1: linear).
    crlb_tip_std, crlb_sigma_px, crlb_frames, crlb_rule
        The session's bound (ml's own, at its estimate: ``crlb_tip_std`` alone when ml runs by
        itself).
    """
    )


@dataclass(frozen=True, kw_only=True)
class _LayoutBound(Details):
    crlb_tip_std: np.ndarray = _detail(
        "Cramer-Rao bound of the tip std", "mm", kind="array"
    )  # the same key as _Bound's, here with the layout unknown


@dataclass(frozen=True, kw_only=True)
class _Layout(Details):
    crlb_tip_std_known_layout: np.ndarray = _detail(
        "the bound if the layout were exact", "mm", kind="array"
    )
    refine_target: bool = _detail("LED layout refined", kind="bool")
    sessions: int | list = _detail("sessions")
    same_tip: bool = _detail("one tip for every session", kind="bool")
    scale_bar: list | None = _detail("scale bar (LED, LED, mm)")
    leds: np.ndarray = _detail("refined LED layout, target frame", "mm", "own table", "array")
    led_std: np.ndarray = _detail("std of each refined LED coordinate", "mm", "own table", "array")
    led_change_mm: np.ndarray = _detail(
        "refined minus nominal LED coordinates", "mm", "own table", "array"
    )


@dataclass(frozen=True, kw_only=True)
class LayoutDetails(_Layout, _MLRest, _LayoutBound, _MLFit):
    __doc__ = (
        """ml with the LED layout refined (``calibrate --refine-target``): one session's.

    Parameters
    ----------"""
        + _ML_DOC
        + """    crlb_tip_std : ndarray of shape (3,)
        The bound of the tip's std with the layout unknown, at this estimate, mm.
    crlb_tip_std_known_layout : ndarray of shape (3,)
        The same if the layout were exact, mm.
    refine_target : bool
        True.
    sessions : int or list
        The number of sessions fitted together (``calibrate --refine-target`` on several
        sessions writes each session's result there instead).
    same_tip : bool
        One tip for every session.
    scale_bar : list or None
        (LED, LED, mm) when a scale bar fixes the layout's scale.
    leds : ndarray of shape (N, 3)
        The refined layout, target frame, mm.
    led_std : ndarray of shape (N, 3)
        Each coordinate's std, mm (``inf``: not determined).
    led_change_mm : ndarray of shape (N, 3)
        Refined minus nominal, mm.
    """
    )


_BY_METHOD: dict[str, type[Details]] = {
    "two-step": TwoStepDetails,
    "ref8": Ref8Details,
    "pivot": PivotDetails,
    "ml": MLDetails,
}


def details_type(method: str, doc: Mapping) -> type[Details] | None:
    """The details class of a result of ``method`` (``doc``: its JSON, which tells ml from ml
    with the layout refined); None for a method without one."""
    if method == "ml" and doc.get("refine_target"):
        return LayoutDetails
    return _BY_METHOD.get(method)


def _registry() -> dict[str, Detail]:
    out: dict[str, Detail] = {}
    classes: tuple[type[Details], ...] = (*_BY_METHOD.values(), LayoutDetails)
    for cls in classes:
        for f in dataclasses.fields(cls):
            d = f.metadata["detail"]
            if out.setdefault(f.name, d) != d:
                raise AssertionError(f"details field {f.name} is described two ways")
    return out


DETAILS: dict[str, Detail] = _registry()
"""Every details field of every method: its label, unit and where the report shows it (derived
from the dataclasses' fields)."""
