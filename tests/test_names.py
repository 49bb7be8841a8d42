"""Renamed frame types (docs/architecture.md: the glossary) keep their public old names as
deprecated aliases."""

from __future__ import annotations

import importlib

import pytest

RENAMED = [
    ("lightpen.measuring", "FrameOutcome", "FrameMeasurement"),
    ("lightpen.measuring.frames", "FrameOutcome", "FrameMeasurement"),
    ("lightpen.report", "FrameResiduals", "SessionResiduals"),
    ("lightpen.report.residuals", "FrameResiduals", "SessionResiduals"),
    ("lightpen.detect", "FrameResult", "FrameDetection"),
]


@pytest.mark.parametrize(("module", "old", "new"), RENAMED)
def test_an_old_name_warns_and_gives_the_new_type(module, old, new):
    mod = importlib.import_module(module)
    assert new in getattr(mod, "__all__", [new]) and old not in getattr(mod, "__all__", [])
    with pytest.warns(DeprecationWarning, match=rf"{module}\.{old} is now {new}"):
        assert getattr(mod, old) is getattr(mod, new)
    with pytest.raises(AttributeError, match="no attribute 'NoSuchName'"):
        mod.NoSuchName  # noqa: B018


def test_every_frame_type_is_in_the_glossary():
    """The architecture page's glossary names every frame-related type of the library."""
    import pathlib
    import re

    root = pathlib.Path(__file__).resolve().parents[1]
    text = (root / "docs" / "architecture.md").read_text(encoding="utf-8")
    text = text.split("## The frame types", 1)[1]
    found = set()
    for path in (root / "src" / "lightpen").rglob("*.py"):
        found |= set(re.findall(r"^class (_?\w*Frame\w*|_Window)\b", path.read_text(), re.M))
    assert len(found) >= 10
    missing = sorted(n for n in found if f"`{n}`" not in text)
    assert not missing, f"frame types missing from docs/architecture.md's glossary: {missing}"


MOVED_MODULES = [  # issue 26: names that said too little, or the wrong thing
    ("lightpen.report.calibration", "lightpen.report.calibration_page", "calibration_report"),
    ("lightpen.simulate.spots", "lightpen.simulate.detections", "detected_spots"),
    ("lightpen.calibrate.ml.init", "lightpen.calibrate.ml.initial_poses", "initialize"),
    ("lightpen.protocol", "lightpen.session_poses", "load_poses"),
    ("lightpen.measuring.calibration", "lightpen.measuring.tip_covariance", "load_tip_covariance"),
]


@pytest.mark.parametrize(("old", "new", "name"), MOVED_MODULES)
def test_a_renamed_module_still_imports_with_a_warning(old, new, name):
    import sys

    sys.modules.pop(old, None)  # a first import warns
    with pytest.warns(DeprecationWarning, match=rf"{old} is now {new}"):
        mod = importlib.import_module(old)
    new_mod = importlib.import_module(new)
    assert getattr(mod, name) is getattr(new_mod, name)
    assert mod.__all__ == new_mod.__all__


def test_the_library_imports_no_renamed_module():
    """The old paths are for users' code: the library, its tests and benchmarks use the new."""
    import pathlib

    root = pathlib.Path(__file__).resolve().parents[1]
    olds = [old for old, _, _ in MOVED_MODULES]
    for folder in ("src", "tests", "benchmarks"):
        for path in (root / folder).rglob("*.py"):
            text = path.read_text(encoding="utf-8")
            for old in olds:
                rel = old.rsplit(".", 1)
                assert f"import {old}" not in text and f"from {old} import" not in text, path
                if path.parent.name == rel[0].rsplit(".", 1)[-1]:  # a sibling's relative import
                    assert f"from .{rel[1]} import" not in text, (path, old)
