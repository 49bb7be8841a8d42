"""lightpen: monocular light-pen coordinate measurement and on-site probe-tip calibration.

The public API, with the command line's defaults::

    import lightpen
    camera = lightpen.load_camera("camera.yaml")
    target = lightpen.load_target("probe.yaml")
    result = lightpen.calibrate_session(camera, target, "session/")

Names are imported on first use (``import lightpen`` stays light for the command line). The
calibration methods by name are ``lightpen.calibrate.calibrate`` (``lightpen.calibrate`` is the
subpackage).
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_EXPORTS = {
    "Camera": "camera",
    "load_camera": "camera",
    "save_camera": "camera",
    "Target": "target",
    "load_target": "target",
    "save_target": "target",
    "Frame": "observations",
    "load_observations": "observations",
    "save_observations": "observations",
    "calibrate_target": "calibrate",
    "CalibrationResult": "calibrate",
    "MLOptions": "calibrate",
    "TwoStepOptions": "calibrate",
    "LayoutOptions": "calibrate",
    "LayoutCalibration": "calibrate",
    "calibrate_session": "api",
    "calibrate_layout": "api",
    "measure_run": "api",
    "StillConfig": "measuring",
    "MeasureResult": "measuring",
    "RunSummary": "measuring",
    "load_tip_covariance": "measuring",
    "tip_in_camera": "measuring.tip",
    "PivotPosesResult": "tracked.robust",
    "load_feature": "features",
    "DetectOptions": "detect",
    "detect_images": "detect",
    "InputError": "errors",
    "DegenerateError": "errors",
    "ModelError": "errors",
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'lightpen' has no attribute {name!r}")


def __dir__():
    return sorted(__all__)
