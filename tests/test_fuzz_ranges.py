"""Fuzz: physical numbers out of their plausible range are refused in one line, up front.

Numbers that parse but make no physical sense (an LED 1e300 mm wide, a target 1e300 mm long, a
tip covariance of 1e300 mm^2, a focal length 200 % off) used to reach the models and end in a
traceback, a failure blamed on another file, or a number nobody could trust.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from lightpen.camera import load_camera
from lightpen.errors import InputError
from lightpen.model.led_image import disc_images
from lightpen.target import load_target

from .fuzz_cases import OUT_OF_RANGE, calibration_docs, hostile_targets
from .test_fuzz_inputs import _refused

SEED = 5


@pytest.fixture(scope="module")
def session(tmp_path_factory, rendered_session):
    """The rendered paper-experiment session (tests/conftest.py, rendered once a run), its
    files linked into a folder of its own, with its true poses as a pose file."""
    d = tmp_path_factory.mktemp("fuzz-ranges") / "s"
    d.mkdir()
    for name in ("camera.yaml", "target.yaml", "observations.json", "truth.json", "group1"):
        (d / name).symlink_to(rendered_session / name)
    truth = json.loads((d / "truth.json").read_text())
    rows = []
    for f in truth["frames"]:
        R, t = np.array(f["target2camera_R"]), np.array(f["target2camera_t"])
        rows.append(" ".join(f"{v:.9f}" for v in np.concatenate([R, t[:, None]], 1).ravel()))
    (d / "poses.txt").write_text("\n".join(rows) + "\n")
    return d


def _argv(session, command, out):
    cam, tgt, obs = session / "camera.yaml", session / "target.yaml", session / "observations.json"
    return {
        "detect": ["detect", session / "group1", "--target", tgt, "--camera", cam, "--out", out],
        "measure": ["measure", "--camera", cam, "--target", tgt, "--observations", obs, "--json",
                    out],
        "calibrate": ["calibrate", "--camera", cam, "--target", tgt, "--observations",
                      session / "group1", "--out", out],
        "plan": ["plan", "--camera", cam, "--target", tgt, "--preset", "paper-protocol", "--out",
                 out],
        "pivot": ["pivot", session / "poses.txt", "--out", out],
        "simulate": ["simulate", "--preset", "paper-experiment", "--realistic", "--out",
                     out.with_suffix("")],
    }[command]  # fmt: skip


@pytest.mark.parametrize("command, option, value", OUT_OF_RANGE)
def test_numbers_out_of_range_name_their_option(session, tmp_path, capfd, command, option, value):
    out = tmp_path / "out.json"
    argv = [*_argv(session, command, out), option, value]
    line = _refused(capfd, argv, [option], seconds=20.0)
    assert "Traceback" not in line
    assert not out.exists() and not out.with_suffix("").exists()


_NEW_TARGETS = ("led-1e300", "tip-1e300", "diameter-1e300", "diameter-1000", "diameter-overlap",
                "led-std-1e300")  # fmt: skip


@pytest.mark.parametrize("label", _NEW_TARGETS)
def test_target_numbers_out_of_range_name_the_target_file(session, tmp_path, capfd, label):
    text = dict(hostile_targets(np.random.default_rng(SEED)))[label]
    target = tmp_path / f"target-{label}.yaml"
    target.write_text(text)
    for argv in (
        ["detect", session / "group1", "--target", target, "--camera", session / "camera.yaml",
         "--out", tmp_path / "o.json"],
        ["calibrate", "--camera", session / "camera.yaml", "--target", target, "--observations",
         session / "observations.json", "--out", tmp_path / "r.json"],
    ):  # fmt: skip
        line = _refused(capfd, argv, [target], seconds=20.0)
        assert str(session / "observations.json") not in line  # not blamed on the observations
    assert not (tmp_path / "o.json").exists() and not (tmp_path / "r.json").exists()


def test_the_disc_image_refuses_an_impossible_radius(session):
    camera = load_camera(session / "camera.yaml")
    leds = load_target(session / "target.yaml").leds
    R, t = np.eye(3), np.array([0.0, 0.0, 1500.0])
    for radius in (0.5e300, 500.0, float("nan"), -1.0):
        with pytest.raises(InputError, match="radius_mm must be between"):
            disc_images(camera, R, t, leds, radius)
    points, centres, _, _ = disc_images(camera, R, t, leds, 2.5)
    assert np.abs(centres - points).max() < 0.01  # px: facing the camera, almost no offset


@pytest.mark.parametrize("k", range(3))
def test_a_calibration_that_is_no_covariance_is_refused(session, tmp_path, capfd, k):
    label, doc = calibration_docs([0.0, 0.0, 0.0])[k]  # the session's target has its tip at 0
    cal = tmp_path / f"{label}.json"
    cal.write_text(json.dumps(doc))
    argv = [*_argv(session, "measure", tmp_path / "m.json"), "--calibration", cal]
    line = _refused(capfd, argv, [cal])
    assert "tip_cov" in line
    assert not (tmp_path / "m.json").exists()


def test_a_symmetric_calibration_is_used_as_written(session, tmp_path):
    from lightpen.measuring.tip_covariance import load_tip_covariance

    cov = np.array([[4e-6, 1e-6, 0.0], [1e-6, 9e-6, 0.0], [0.0, 0.0, 16e-6]])
    noisy = cov.copy()
    noisy[1, 0] *= 1 + 1e-13  # round-off of a computed covariance: accepted
    cal = tmp_path / "cal.json"
    cal.write_text(json.dumps({"tip": [0.0, 0.0, 0.0], "tip_cov": noisy.tolist()}))
    got = load_tip_covariance(cal, load_target(session / "target.yaml"))
    np.testing.assert_allclose(got, cov, rtol=1e-12)
    assert np.array_equal(got, got.T)
