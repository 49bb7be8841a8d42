"""A fixture's sessions share one calibration's false-alarm rate."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lightpen.calibrate import fixture as fixture_module
from lightpen.calibrate.adequacy import FALSE_ALARM
from lightpen.calibrate.ml import MLOptions, calibrate_ml
from lightpen.camera import load_camera
from lightpen.errors import LightpenError
from lightpen.observations import load_observations
from lightpen.target import load_target

DATA = Path(__file__).parent / "data" / "fixture-false-alarm"
TRUE_TIP = np.array([-1.0, -1.0, -1.0])


def _session():
    return (
        load_camera(DATA / "camera.yaml"),
        load_target(DATA / "target.yaml"),
        load_observations(DATA / "B2.json"),
    )


def test_a_clean_session_refused_by_chance_is_accepted_at_a_lower_false_alarm_rate():
    camera, target, frames = _session()
    with pytest.raises(LightpenError, match="focal length"):
        calibrate_ml(camera, target, frames, MLOptions())
    result = calibrate_ml(camera, target, frames, MLOptions(false_alarm=1e-4))  # its p: 2.2e-4
    z = (result.tip - TRUE_TIP) / np.sqrt(np.diag(result.tip_cov))
    assert np.all(np.abs(z) < 3), z  # the exact camera: honest once accepted


def test_the_fixtures_sessions_are_each_judged_at_their_share(monkeypatch):
    seen = []

    def spy(name, camera, target, frames, options, source):
        seen.append(options.false_alarm)
        raise LightpenError("stop here", source)

    monkeypatch.setattr(fixture_module, "light_pen_session", spy)
    camera, target, frames = _session()
    fixture = type("F", (), {"index": staticmethod(lambda name: 0)})()
    sessions = {f"P{k}": frames for k in range(4)}
    with pytest.raises(LightpenError):
        fixture_module.calibrate_light_pen_on_fixture(
            camera, target, fixture, sessions, None, {k: k for k in sessions}
        )
    assert seen == [pytest.approx(FALSE_ALARM / 4)]


def test_false_alarm_outside_0_1_is_refused():
    with pytest.raises(LightpenError, match="false_alarm"):
        MLOptions(false_alarm=0.0)
