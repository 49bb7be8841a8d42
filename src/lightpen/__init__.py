"""lightpen: monocular light-pen coordinate measurement and on-site probe-tip calibration."""

__version__ = "0.1.0"
