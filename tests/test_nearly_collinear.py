"""A frame that sees the bar's five collinear LEDs and one off their line gives no planar pose,
whether the target file has the five exactly on one line or micrometres off it (a measured
file, or a layout refined by ``--refine-target``): two-step and ref8 must set it aside."""

import dataclasses

import numpy as np
import pytest

from lightpen.calibrate import calibrate_ref8, calibrate_two_step
from lightpen.simulate import preset, simulate_session

OFF_LINE_MM = 0.005  # LED 2 of the bar, 5 um off the line of LEDs 1, 4, 5, 6


@pytest.fixture(scope="module")
def measured_file_session():
    """The paper's experiment with a target file whose LED 2 is 5 um off the bar's line (the
    images made of that layout, so the file is exact), and frame g1-03 seeing LEDs 1-6 only."""
    spec = preset("paper-experiment", np.random.default_rng(3))
    leds = spec.target.leds.copy()
    leds[1, 1] += OFF_LINE_MM
    spec = dataclasses.replace(spec, target=dataclasses.replace(spec.target, leds=leds))
    s = simulate_session(spec, np.random.default_rng(4))
    frames = list(s.frames)
    k = next(i for i, f in enumerate(frames) if f.name == "g1-03")
    points = frames[k].points.copy()
    points[6:] = np.nan  # LEDs 7 and 8 not seen: LED 3 the only one off the line
    frames[k] = dataclasses.replace(frames[k], points=points)
    return s, frames


@pytest.mark.parametrize("method", [calibrate_two_step, calibrate_ref8])
def test_a_frame_collinear_but_for_one_led_is_set_aside(measured_file_session, method):
    s, frames = measured_file_session
    r = method(s.spec.camera, s.spec.target, frames)
    err = (r.tip - s.truth.tip)[:2]
    # with the frame in, its pose is fixed only by the micrometres the file's LED 2 is off the
    # line, and y lands 0.24 mm off at a std of 0.01-0.02 mm
    assert np.all(np.abs(err) <= 3 * r.tip_std[:2]), f"error / std {err / r.tip_std[:2]}"
    assert "g1-03" in r.frames_rejected
