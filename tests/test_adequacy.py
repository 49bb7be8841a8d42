"""Issue 23: every method refuses a session its files do not describe, naming the likely cause.

Sessions from tests/wrong_sessions.py (paper-experiment at 1900 mm, the cross on a wide-angle
lens at 800 mm), one fixed seed each; the wrong files are far beyond a real pen's tolerances
(LED heights 1 mm off, one LED 1 mm off, the distortion's sign, the probe knocked by 1 mm), so a
refusal is expected every time, and each names the file part the issue asks for.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lightpen.calibrate import calibrate
from lightpen.calibrate.layout import calibrate_target
from lightpen.calibrate.ml import MLOptions, calibrate_ml
from lightpen.calibrate.ml.adequacy import check_session
from lightpen.errors import DegenerateError, InputError, ModelError
from lightpen.geometry import similarity_fit
from lightpen.observations import Frame
from lightpen.simulate import preset, simulate_session

from . import wrong_sessions as ws

ALL = ("ml", "pivot", "two-step", "ref8")


def _refusals(w, methods=ALL):
    out = {}
    for m in methods:
        try:
            calibrate(m, w.camera, w.target, w.frames)
            out[m] = None
        except (ModelError, InputError, DegenerateError) as exc:
            out[m] = exc
    return out


def test_wrong_led_heights_are_blamed_on_the_layout():
    # before: pivot exited 0 with the tip 36 mm off; ml rejected the tilted frames as slipped
    # and said z was not observable
    w = ws.wrong_heights(np.random.default_rng(1), height_mm=1.0)
    for m in ("ml", "pivot"):
        with pytest.raises(ModelError, match=r"LED layout.*--refine-target"):
            calibrate(m, w.camera, w.target, w.frames)
    for m in ("two-step", "ref8"):  # their model needs a planar file: refused as such
        with pytest.raises(InputError, match="planar"):
            calibrate(m, w.camera, w.target, w.frames)


def test_one_led_off_its_file_is_named():
    w = ws.wrong_led(np.random.default_rng(2), shift_mm=1.0, led=4)
    for m, exc in _refusals(w).items():
        assert isinstance(exc, ModelError), m
        assert "LED 5" in str(exc) and "target file" in str(exc), (m, exc)


def test_a_distortion_of_the_wrong_sign_is_blamed_on_the_camera_file():
    # before: ml 3.9 std off, pivot 7 std off, exit 0
    w = ws.wrong_distortion_sign(np.random.default_rng(3))
    for m, exc in _refusals(w).items():
        assert isinstance(exc, ModelError), m
        assert "distortion" in str(exc) and "camera file" in str(exc), (m, exc)


@pytest.mark.parametrize("setup, seed", [("paper-experiment", 4), ("cross", 0)])
def test_a_knocked_probe_is_found_between_the_groups(setup, seed):
    # before: pivot 9.8 std off, two-step 6.3 std off, exit 0 (the experiment); the cross was
    # refused as "the frames do not share one pivot point": its parts' excess read 1.2 times
    # too large (a noise estimate 0.93 of the truth) and did not each fit a pivot
    w = ws.knocked(np.random.default_rng(seed), setup, shift_mm=1.0)
    for m, exc in _refusals(w).items():
        assert isinstance(exc, ModelError), m
        assert "tip moved between group 1 and group 2" in str(exc), (m, exc)


def test_a_knock_along_the_target_normal_is_found_between_the_groups():
    # 0.6 mm along z, which group 1 (in-plane rotations) barely sees: no frame is flagged, and
    # before, ml exited 0 with the tip's z 29 std off group 1's. The frames after the boundary
    # fit a tip of their own far better than one with those before: a score test of that.
    w = ws.knocked(np.random.default_rng(1), shift_mm=0.6, direction=(0.0, 0.0, 1.0))
    for m in ("ml", "two-step"):
        with pytest.raises(ModelError, match="tip moved between group 1 and group 2"):
            calibrate(m, w.camera, w.target, w.frames)


@pytest.mark.parametrize("setup, seed, rel", [("cross", 0, 0.04), ("paper-experiment", 0, 0.02)])
def test_a_focal_length_off_is_blamed_on_the_camera_file(setup, seed, rel):
    # before: every method exited 0, z 6-16 std off (ml): each frame and the pivot fitted the
    # noise, and the focal candidate's score, its variance widened by what a 0.02 mm layout
    # tolerance could give, was not significant. Held as nuisance parameters of the residuals'
    # generalised least squares, the layout explains only its own share of the score.
    w = ws.wrong_focal(np.random.default_rng(seed), setup, rel)
    methods = ("ml", "pivot") if setup == "cross" else ALL
    for m, exc in _refusals(w, methods).items():
        assert isinstance(exc, ModelError), m
        assert "focal length" in str(exc) and "camera file" in str(exc), (m, exc)


@pytest.mark.parametrize("setup, noise_px", [("paper-experiment", 0.05), ("cross", 0.1)])
def test_the_free_poses_noise_is_the_image_noise(setup, noise_px):
    # Every excess is in units of this noise. Before, the median of the points' squared
    # residuals read 0.96 (8 LEDs) and 0.93 (6 LEDs) of the noise on these sessions; the sum
    # of squares over its degrees of freedom reads 1.00-1.01. Per session it scatters by about
    # 2 %, by 1 % over five: 3 % is 3 of that.
    ratios = []
    for seed in range(100, 105):
        camera, target, frames, _ = ws.clean(np.random.default_rng(seed), setup)
        ratios.append(check_session(camera, target, frames).sigma_free / noise_px)
    assert abs(np.mean(ratios) - 1.0) < 0.03, ratios


def test_a_measuring_run_is_not_a_pivot_session():
    # before: ml exited 0 (RMS 7 px, a warning), pivot and ref8 exited 0
    w = ws.measuring_run(np.random.default_rng(5))
    for m in ("ml", "pivot", "ref8"):
        with pytest.raises(ModelError, match="do not share one pivot point.*measuring run"):
            calibrate(m, w.camera, w.target, w.frames)


def _slipped(n_slip: int, seed: int = 6, consecutive: bool = False):
    """paper-experiment with ``n_slip`` frames whose pivot moved by 1-2 mm."""
    rng = np.random.default_rng(seed)
    spec = preset("paper-experiment", rng)
    s = simulate_session(spec, seed)
    K = len(s.frames)
    which = np.arange(3, 3 + n_slip) if consecutive else rng.choice(K, n_slip, replace=False)
    frames = list(s.frames)
    for k in which:
        d = rng.normal(size=3)
        d *= rng.uniform(1.0, 2.0) / np.linalg.norm(d)
        moved = simulate_session(dataclasses.replace(spec, pivot=spec.pivot + d), seed)
        frames[k] = moved.frames[k]
    return spec, s, frames, {s.frames[k].name for k in which}


def test_half_the_frames_slipped_is_refused():
    # before: 11 of 22 rejected as slipped was accepted (12 of 22 refused)
    spec, _, frames, _ = _slipped(11)
    with pytest.raises(ModelError, match="do not fit the pivot of the others"):
        calibrate_ml(spec.camera, spec.target, frames)


def test_a_run_of_slipped_frames_is_a_misfit_not_slips():
    spec, _, frames, _ = _slipped(3, consecutive=True)
    with pytest.raises(ModelError, match="consecutive frames"):
        calibrate_ml(spec.camera, spec.target, frames)


def test_two_scattered_slips_are_rejected_and_the_tip_stays_honest():
    spec, s, frames, slipped = _slipped(2, seed=8)
    r = calibrate_ml(spec.camera, spec.target, frames)
    assert slipped <= set(r.frames_rejected)
    assert np.all(np.abs(r.tip - s.truth.tip) < 4 * r.tip_std)


def test_noise_beyond_led_centring_is_refused_unless_allowed():
    # 0.7 px on every coordinate: no LED centring is that poor; --max-noise raises the bound
    spec = dataclasses.replace(preset("paper-experiment", 0), pixel_noise=0.7)
    s = simulate_session(spec, 9)
    with pytest.raises(ModelError, match=r"0.5 px; --max-noise"):
        calibrate("ml", spec.camera, spec.target, s.frames)
    with pytest.raises(ModelError, match=r"0.5 px; --max-noise"):
        calibrate("pivot", spec.camera, spec.target, s.frames)
    r = calibrate_ml(spec.camera, spec.target, s.frames, MLOptions(max_noise_px=1.0))
    assert 0.6 < r.details["sigma_px"] < 0.8
    with pytest.raises(InputError, match="--max-noise"):
        MLOptions(max_noise_px=0.0)


def test_three_frames_are_refused_by_every_method():
    # before: --method pivot gave a tip 3.3 std off from the 3 frames ml refuses
    s = simulate_session(preset("paper-experiment", 10), 10)
    frames = [s.frames[0], s.frames[8], s.frames[20]]
    for m in ("ml", "pivot", "ref8"):
        with pytest.raises(DegenerateError, match="at least 5 needed"):
            calibrate(m, s.spec.camera, s.spec.target, [Frame(f.name, f.points) for f in frames])


@pytest.mark.parametrize("height_mm", [1.0, 2.0])
def test_refine_target_recovers_heights_off_by_millimetres(height_mm):
    # before: the nominal fits rejected the tilted frames before the layout was fitted, and it
    # refused "z is not observable". Now every frame enters, the layout comes back to its real
    # (planar) heights, and the tip is within 3 of its std of the truth.
    w = ws.wrong_heights(np.random.default_rng(11), height_mm=height_mm)
    cal = calibrate_target(w.camera, w.target, [w.frames])
    r = cal.results[0]
    assert not r.frames_rejected
    real = w.target.leds.copy()
    real[:, 2] = 0.0
    # the refined layout is the real one in the file's gauge (the similarity that best maps
    # the real layout onto the file's), to 0.05 mm: 20 times closer than the file
    s, R, t = similarity_fit(real, w.target.leds)
    err = cal.target.leds - (s * real @ R.T + t)
    assert np.max(np.abs(err)) < 0.05
    assert np.all(np.abs(r.tip - w.tip) < 3 * r.details["tip_std_total"])


def _realistic(i: int):
    # benchmarks/wrong_files.py's clean table: the realistic pen's session i (0-based)
    child = np.random.SeedSequence([0, 7, len("realistic")]).spawn(i + 1)[i]
    return ws.clean(np.random.default_rng(child), "realistic")


def _session_41():
    # the camera's fx is 3.4 of its declared std (0.03 %) off the file, fy 1.2 std the other way
    return _realistic(41)


@pytest.mark.parametrize("i, led", [(10, 1), (48, 5)])
def test_an_led_within_its_declared_std_is_not_an_outlier(i, led):
    # LED 1 (LED 5) of these realistic pens is 0.04 (0.056) mm off its file, 2.1 (2.8) of the
    # declared 0.02 mm: its image moves 0.2-0.3 px at 1900 mm, 4-6 times the 0.05 px noise.
    # Judged against the noise alone its points were rejected in every frame and the session
    # refused as "LED 1 does not fit the target file's layout in 22 of 22 frames"; the layout
    # prior then never saw them. Tested against the noise and the declared std, they stay in.
    camera, target, frames, tip = _realistic(i)
    r = calibrate_ml(camera, target, frames)
    assert not [p for p in r.details["rejected_points"] if p["led"] == led]
    assert np.all(np.abs(r.tip - tip) <= 3.0 * r.details["tip_std_total"])


def test_refine_target_fits_the_declared_intrinsics_and_is_honest():
    # --refine-target on that session rejected frames of group 1 a few at a time (a traceback
    # once, then refused as "g1-00, g1-01, g1-02 ... do not fit the pivot of the others"): the
    # layout cannot absorb an aspect the camera file gets wrong. With the intrinsics fitted
    # under their declared std at the refined layout, every frame fits and the tip is honest.
    camera, target, frames, tip = _session_41()
    r = calibrate_target(camera, target, [frames]).results[0]
    assert len(r.frames_used) == len(frames)
    assert np.all(np.abs(r.tip - tip) <= 3.0 * r.details["tip_std_total"])
    (item,) = [b for b in r.details["budget"] if b["source"] == "camera intrinsics"]
    assert "fitted with the images" in item["input_std"]


def test_an_aspect_the_camera_file_does_not_declare_is_blamed_on_it():
    # The same session with the camera file declaring nothing: ml was 17 std off on x, exit 0
    # (and the refined layout refused the frames, not the camera). fx against fy is a misfit no
    # pose mimics: refused, naming the camera file's aspect.
    camera, target, frames, _ = _session_41()
    bare = dataclasses.replace(camera, intrinsics_std=None)
    for run in (lambda: calibrate_ml(bare, target, frames),
                lambda: calibrate_target(bare, target, [frames])):  # fmt: skip
        with pytest.raises(ModelError, match=r"fx and fy .* off in opposite ways.*camera"):
            run()


@pytest.mark.parametrize("setup", ["cross", "paper-experiment"])
def test_a_wrong_pixel_aspect_is_blamed_on_the_camera_file_by_every_method(setup):
    # fx 0.1 % over the camera's, fy 0.1 % under: ml was confidently wrong on the cross (and
    # every method blamed the pivot or the tilt on the experiment)
    w = ws.wrong_aspect(np.random.default_rng(3), setup, 0.001)
    for m, exc in _refusals(w).items():
        assert exc is not None, m
        assert "fx and fy" in exc.message and "camera" in exc.message, (m, exc.message)


def test_a_realistic_pen_whose_intrinsics_are_drawn_far_is_not_confidently_wrong():
    # The same clean session through plain ml: fx 3.4 std off and fy 1.2 std the other way,
    # an aspect the images see. Propagated
    # linearly with the file's intrinsics held, the tip was 4.5, 3.9 and 2.4 total std off (x
    # 0.38 mm off at a std of 0.085 mm), exit 0. The intrinsics are fitted with the images
    # under their declared std: the truth is within 3 total std, and the budget says so.
    camera, target, frames, tip = _session_41()
    r = calibrate_ml(camera, target, frames)
    std = r.details["tip_std_total"]
    assert np.all(np.abs(r.tip - tip) <= 3.0 * std), (r.tip - tip) / std
    assert abs(r.tip[0] - tip[0]) < 0.1  # mm: the bias is gone, not only the std widened
    (item,) = [b for b in r.details["budget"] if b["source"] == "camera intrinsics"]
    assert "fitted with the images" in item["input_std"]
    # the fitted noise is the images' 0.05 px (sampling error 0.002 px), not 0.069 px
    assert abs(r.details["sigma_px"] - 0.05) < 0.005
