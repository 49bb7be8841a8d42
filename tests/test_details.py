"""Each method's details are a typed dataclass (:mod:`lightpen.calibrate.details`); every key a
method writes and every key the library reads is one of its fields, and :data:`DETAILS` (the
report's labels) is derived from those fields."""

from __future__ import annotations

import dataclasses
import pathlib
import re

import numpy as np
import pytest

from lightpen.calibrate import METHODS, MLOptions, calibrate, calibrate_target
from lightpen.calibrate.details import (
    DETAILS,
    LayoutDetails,
    MLDetails,
    PivotDetails,
    Ref8Details,
    TwoStepDetails,
)
from lightpen.errors import InputError
from lightpen.simulate import preset, simulate_session

SRC = pathlib.Path(__file__).resolve().parents[1] / "src" / "lightpen"


@pytest.fixture(scope="module")
def session():
    spec = preset("paper-experiment", 3)
    return spec, simulate_session(spec, 3)


@pytest.mark.parametrize("method", METHODS)
def test_every_key_a_method_writes_is_registered(session, method):
    spec, s = session
    frames = list(s.frames)
    frames[4] = dataclasses.replace(frames[4], points=frames[4].points + 40.0)
    r = calibrate(method, spec.camera, spec.target, frames)
    missing = sorted(set(r.details) - set(DETAILS))
    assert not missing, f"{method} writes unregistered details keys {missing}"
    assert type(r.details) is TYPES[method]
    # the JSON's keys are the fields, in field order (the bound last), every one present here
    names = [f.name for f in dataclasses.fields(r.details)]
    assert list(r.details) == names and list(r.to_json())[-len(names) :] == names
    assert r.details.crlb_rule is not None  # calibrate() filled the session's bound


TYPES = {"ml": MLDetails, "two-step": TwoStepDetails, "ref8": Ref8Details, "pivot": PivotDetails}


def test_every_field_is_described_once():
    """Every field of every method's details has its label, unit and place, and a name that
    several methods share means one thing (the registry is built from the fields)."""
    for cls in (*TYPES.values(), LayoutDetails):
        for f in dataclasses.fields(cls):
            assert DETAILS[f.name] == f.metadata["detail"], f.name
            assert f.metadata["kind"] in ("array", "float", "int", "bool", "str", "json")
            assert f.name in (cls.__doc__ or ""), f"{cls.__name__}.{f.name} is not documented"
    assert set(DETAILS) == {f.name for c in (*TYPES.values(), LayoutDetails)
                            for f in dataclasses.fields(c)}  # fmt: skip


@pytest.mark.parametrize("method", METHODS)
def test_every_methods_details_read_back_typed(session, method, tmp_path):
    import json

    from lightpen.calibrate import CalibrationResult

    spec, s = session
    r = calibrate(method, spec.camera, spec.target, s.frames)
    path = tmp_path / "r.json"
    path.write_text(json.dumps(r.to_json()))
    back = CalibrationResult.load(path)
    assert type(back.details) is type(r.details) and back.to_json() == r.to_json()
    for f in dataclasses.fields(r.details):  # arrays come back as float64 arrays
        if f.metadata["kind"] == "array":
            np.testing.assert_array_equal(getattr(back.details, f.name), getattr(r.details, f.name))
    doc = r.to_json()
    name = next(f.name for f in dataclasses.fields(r.details) if f.metadata["kind"] == "float")
    doc[name] = "big"
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=rf"r\.json: {name} must be a number"):
        CalibrationResult.load(path)


def test_ml_variants_and_layout_keys_are_registered(session):
    spec, s = session
    declared = dataclasses.replace(spec.target, led_std=0.02)
    results = [
        calibrate("ml", spec.camera, declared, s.frames),
        calibrate("ml", spec.camera, spec.target, s.frames, options=MLOptions(reject=False)),
        calibrate_target(spec.camera, spec.target, [s.frames]).results[0],
    ]
    for r in results:
        assert not sorted(set(r.details) - set(DETAILS))
    assert [type(r.details) for r in results] == [MLDetails, MLDetails, LayoutDetails]
    layout = results[2]
    from lightpen.calibrate import CalibrationResult

    back = CalibrationResult.from_json(layout.to_json())
    assert isinstance(back.details, LayoutDetails) and back.details.refine_target
    assert back.to_json() == layout.to_json()
    np.testing.assert_array_equal(back.details.leds, layout.details.leds)


def test_every_key_the_library_reads_is_registered():
    """Reads by name (``getattr(details, "x", None)``, the code that takes any method's result)
    name fields (typed attribute reads are checked by mypy), and no code reads by key."""
    read, by_key = set(), []
    for path in SRC.rglob("*.py"):
        text = path.read_text()
        read |= set(re.findall(r'getattr\((?:[a-z_.]*details|d), "([a-z0-9_]+)"', text))
        if path.name != "details.py":  # whose docstring shows the mapping
            by_key += re.findall(r'details(?:\.get\(|\[)"([a-z0-9_]+)"', text)
    assert read, "the scan found no reads: the pattern is wrong"
    assert not sorted(read - set(DETAILS)), "a details key is read that no method registers"
    assert not by_key, f"details read by key: {by_key}"


def test_shown_is_one_of_three_places():
    assert {d.shown for d in DETAILS.values()} <= {"table", "figure", "own table"}
    assert all(d.label for d in DETAILS.values())
    assert np.all([isinstance(d.unit, str) for d in DETAILS.values()])


@pytest.mark.parametrize("method", METHODS)
def test_every_method_takes_options_the_same_way(session, method):
    """The method protocol: (camera, target, frames, options) positionally, None for defaults,
    and options of another method's type refused with TypeError naming both."""
    from lightpen.calibrate import METHOD_OPTIONS, TwoStepOptions

    spec, s = session
    r = METHODS[method](spec.camera, spec.target, s.frames, None)
    assert np.all(np.isfinite(r.tip[:2]))
    wrong = MLOptions() if METHOD_OPTIONS[method] is not MLOptions else TwoStepOptions()
    with pytest.raises(TypeError, match=type(wrong).__name__):
        calibrate(method, spec.camera, spec.target, s.frames, options=wrong)
    if METHOD_OPTIONS[method] is None:
        with pytest.raises(TypeError, match="takes no options"):
            METHODS[method](spec.camera, spec.target, s.frames, wrong)


def test_calibration_result_round_trips_through_its_json(session, tmp_path):
    import json

    from lightpen.calibrate import CalibrationResult

    spec, s = session
    frames = [f for f in s.frames if f.group == 1]  # in-plane turns only: z is not observable
    r = calibrate("ml", spec.camera, spec.target, frames)
    assert not np.isfinite(r.tip_std[2])
    path = tmp_path / "r.json"
    path.write_text(json.dumps(r.to_json()))
    back = CalibrationResult.load(path)
    assert back.method == r.method and back.frames_used == r.frames_used
    np.testing.assert_array_equal(back.tip, r.tip)
    np.testing.assert_array_equal(back.tip_std, r.tip_std)  # inf stays inf through null
    np.testing.assert_array_equal(back.pivot, r.pivot)
    assert back.to_json() == r.to_json()
    path.write_text(json.dumps({"format": "lightpen-measurement"}))
    with pytest.raises(InputError, match="r.json: not a lightpen calibration result"):
        CalibrationResult.load(path)
    doc = r.to_json()
    del doc["pivot"]
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError, match="missing field 'pivot'"):
        CalibrationResult.load(path)


def test_a_bad_array_in_a_result_file_is_named(session, tmp_path):
    import json

    from lightpen.calibrate import CalibrationResult

    spec, s = session
    doc = calibrate("ml", spec.camera, spec.target, s.frames).to_json()
    doc["tip_std"] = [1, 2]
    path = tmp_path / "r.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"r.json: tip_std must have shape \(3,\)"):
        CalibrationResult.load(path)
