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


JOINT = Path(__file__).parent / "data" / "fixture-joint-camera"


def test_a_clean_fixture_that_its_sessions_judged_alone_refused_is_accepted_by_one_joint_test():
    from lightpen.fixtures import load_fixture

    camera, target = load_camera(JOINT / "camera.yaml"), load_target(JOINT / "target.yaml")
    fixture = load_fixture(JOINT / "fixture.yaml")
    sessions = {n: load_observations(JOINT / f"{n}.json") for n in fixture.names}
    result, _ = fixture_module.calibrate_light_pen_on_fixture(camera, target, fixture, sessions)
    assert result.consistent, result.verdict
    z = (result.tip - TRUE_TIP) / result.tip_std_total
    assert np.all(np.abs(z) < 3), z  # the exact camera: honest once accepted


def _plate_with_focal_off(relative: float):
    from lightpen.camera import Camera
    from lightpen.simulate.fixture import fixture_preset, simulate_light_pen_fixture

    fixture = fixture_preset("plate")
    camera, target, frames, truth = simulate_light_pen_fixture(fixture, 0, lean_deg=15.0)
    K = camera.camera_matrix.copy()
    K[0, 0] *= 1.0 + relative
    K[1, 1] *= 1.0 + relative
    wrong = Camera(K, camera.dist_coeffs, camera.width, camera.height)
    return wrong, target, fixture, frames


def test_a_camera_file_03_percent_off_in_focal_length_is_refused_by_the_sessions_together():
    # each session alone estimates 0.4 % at most, below the 0.5 % a session's test blames: the
    # fixture's tip was 6.7 std off along the stylus (z), verdict consistent, exit 0
    camera, target, fixture, frames = _plate_with_focal_off(0.003)
    with pytest.raises(
        LightpenError, match=r"4 sessions together .* focal length about 0\.[23]"
    ) as e:
        fixture_module.calibrate_light_pen_on_fixture(
            camera, target, fixture, frames, camera_source="cam.yaml"
        )
    assert e.value.source == "cam.yaml"


def test_one_sessions_joint_test_is_its_own_score_test():
    from lightpen.calibrate.adequacy import CAMERA_CAUSES, joint_camera_suspects
    from lightpen.calibrate.ml.estimator import fit_ml

    camera, target, fixture, frames = _plate_with_focal_off(0.003)
    fit = fit_ml(camera, target, frames["C1"], MLOptions(joint_camera=True))
    ev = fit.evidence
    keep = np.flatnonzero(~ev.flagged)
    alone = {s.cause: s for s in ev.pivot_suspects(keep) if s.cause in CAMERA_CAUSES}
    joint = {s.cause: s for s in joint_camera_suspects([ev.camera_scores(keep)])}
    assert set(joint) == set(alone)
    for cause, s in joint.items():
        assert s.log_p == pytest.approx(alone[cause].log_p, rel=1e-6, abs=1e-9), cause
        assert s.size == pytest.approx(alone[cause].size, rel=1e-6, abs=1e-12), cause
