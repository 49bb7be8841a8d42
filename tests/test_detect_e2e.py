"""From rendered pixels to a calibrated tip: the whole chain on the paper's experiment."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lightpen.calibrate.ml import calibrate_ml
from lightpen.detect import DetectOptions, detect_frame, detect_images
from lightpen.model.led_image import emitting_centres, perspective_offsets
from lightpen.simulate import Session, preset, simulate_session
from lightpen.simulate.imperfect import REALISTIC
from lightpen.simulate.render import (
    RenderOptions,
    led_ellipses,
    render_session,
    write_session_images,
)
from lightpen.workflows.simulation import (
    build_session,
    demo_render_options,
    detect_rendered,
    rendered_target,
)

from .render_scenes import small_session


@pytest.fixture(scope="module")
def paper_images(tmp_path_factory):
    folder = tmp_path_factory.mktemp("paper")
    session = simulate_session(preset("paper-experiment", 31), 32)
    opt = RenderOptions(reflections=2, second_lights=1, hot_pixels=30, occlude_prob=0.05)
    write_session_images(session, folder, opt, rng=33)
    return folder, session


def test_paper_experiment_from_pixels_to_tip(paper_images):
    folder, session = paper_images
    cam, tgt = session.spec.camera, session.spec.target
    opt = DetectOptions(led_diameter_mm=5.0)
    g1, rej1 = detect_images([str(folder / "group1")], tgt, cam, opt, group=1)
    g2, rej2 = detect_images([str(folder / "group2")], tgt, cam, opt, group=2)
    assert len(g1) >= 8 and len(g2) >= 8
    for reason in {**rej1, **rej2}.values():  # occluded or border-cut LEDs, said so
        assert "off it" in reason or "over-determined" in reason or "line" in reason
    truth = dict(zip(session.truth.names, session.truth.points))
    for f in g1 + g2:
        found = np.isfinite(f.points[:, 0])
        # Bright 27 px spots: centring error ~0.005 px; 0.03 px is 6 sigma.
        assert np.all(np.hypot(*(f.points[found] - truth[f.name][found]).T) < 0.03)
    result = calibrate_ml(cam, tgt, g1 + g2)
    err = result.tip - session.truth.tip
    # The reported uncertainty is honest: the true tip within 4 reported stds on every axis
    # (a 6e-5 chance per axis of failing for a correct estimator). Stds are ~0.001 mm here.
    assert np.all(np.abs(err) < 4 * result.tip_std), (err, result.tip_std)
    assert np.all(result.tip_std < 0.01)


def test_perspective_correction_is_applied_at_the_identified_pose():
    session = small_session(seed=4)
    k = len(session.frames) - 1  # tilted by about 30 deg
    _, image, _ = render_session(session, RenderOptions(), rng=5)[k]
    cam, tgt = session.spec.camera, session.spec.target
    plain = detect_frame(image, tgt, cam)
    fixed = detect_frame(image, tgt, cam, DetectOptions(led_diameter_mm=5.0))
    assert plain.ok and fixed.ok
    pose = plain.identification.pose
    off = perspective_offsets(cam, pose.R, pose.t, tgt.leds, 5.0)
    assert np.allclose(plain.points - fixed.points, off, equal_nan=True)
    # The offsets are those of the renderer's true ellipses (the pose differs from the truth by
    # the centring noise only; offsets vary by far less than 1e-4 px over that).
    R, t = session.truth.rotations[k], session.truth.translations[k]
    pts, centres, _, _ = led_ellipses(cam, R, t, tgt.leds, 2.5)
    seen = np.isfinite(plain.points[:, 0])
    assert np.allclose(off[seen], (centres - pts)[seen], atol=1e-4)
    assert np.all(np.hypot(*off.T) > 1e-3)


def test_apparent_led_depth_is_corrected_at_the_identified_pose():
    # LEDs whose emitting centre lies 0.5 mm deep (a die under its window): seen 30 deg off
    # their axis, their spots move 0.25 mm towards the camera, 0.37 px here (1.5 px/mm), far
    # beyond the 0.01 px these spots centre to. Declared in the target, detection subtracts it.
    session = small_session(seed=4)
    options = RenderOptions(led_depth_mm=0.5)
    images = render_session(session, options, rng=5)
    tgt = dataclasses.replace(session.spec.target, led_diameter_mm=5.0)
    seen = {}
    for depth in (0.0, 0.5):
        target = dataclasses.replace(tgt, led_depth_mm=depth)
        seen[depth] = detect_rendered(session, target, options, rendered=images)
        assert len(seen[depth].frames) == len(session.frames)
    left, std = seen[0.5].residual_depth()
    # what is left of the 0.5 mm, within 3 std of 0 and below 0.01 mm (a tip 0.01 mm off in
    # z at the most, a tenth of this scene's z std); undeclared, all of it is left
    assert abs(left) < min(3 * std, 0.01), (left, std)
    undeclared, std0 = seen[0.0].residual_depth()
    assert abs(undeclared - 0.5) < 0.01, (undeclared, std0)
    e = seen[0.5].errors[np.isfinite(seen[0.5].errors[..., 0])]
    assert np.max(np.hypot(*e.T)) < 0.05  # every centre as good as a face-on LED's


def test_the_demos_rendered_centres_carry_no_view_dependent_bias():
    # `lightpen demo`'s session (seed 0, a real pen): its LEDs' centres move 0.02 mm x
    # sin(view angle) towards the camera (up to 0.05 px in its tilted frames). The demo's
    # target declares that depth; what the detected centres still carry of it (their
    # least-squares factor of its image motion, against the renderer's truth) moves the tip's
    # z by as much, and must stay below 0.01 mm: 2/3 of the 0.015 mm z std ml reports there and
    # 3 std of this estimate (0.0035 mm from the 11 tilted frames at 0.04 px centring jitter).
    # Undeclared (the demo before its target had led_depth) 0.016 mm is left: z 1.1 std off.
    session = build_session("paper-experiment", 0, imperfections=REALISTIC)
    tilted = [k for k, f in enumerate(session.frames) if f.group == 2]
    t = session.truth
    truth = dataclasses.replace(
        t, rotations=t.rotations[tilted], translations=t.translations[tilted],
        gamma_deg=t.gamma_deg[tilted], beta_deg=t.beta_deg[tilted], points=t.points[tilted],
        names=tuple(t.names[k] for k in tilted),
    )  # fmt: skip
    session = Session(session.spec, [session.frames[k] for k in tilted], truth)
    options = demo_render_options()
    target = rendered_target(session.spec.target, options)
    assert target.led_depth_mm == 0.02 and target.led_diameter_mm == 5.0
    rendered = detect_rendered(session, target, options, rng=[0, 1])
    assert len(rendered.frames) == 11
    left, std = rendered.residual_depth()
    assert abs(left) < 0.01 and std < 0.005, (left, std)


def test_detect_rendered_records_the_pose_its_offsets_were_subtracted_at():
    # LEDs 0.5 mm deep (0.37 px of motion at 30 deg here), declared: detection subtracts the
    # LEDs' image offsets at each frame's identified pose. Added back at that recorded pose, the
    # centres are the spots' own: the renderer's ellipse about each emitting centre, to the
    # 0.01 px these 7.5 px spots centre to (0.03 px: 3 sigma); at the true pose instead, the
    # offsets give the true LED centres as well.
    session = small_session(seed=4)
    options = RenderOptions(led_depth_mm=0.5)
    target = dataclasses.replace(session.spec.target, led_diameter_mm=5.0, led_depth_mm=0.5)
    rendered = detect_rendered(session, target, options, rng=5)
    assert len(rendered.poses) == len(rendered.frames) == len(session.frames)
    cam, truth = session.spec.camera, session.truth
    for k, (f, pose) in enumerate(zip(rendered.frames, rendered.poses, strict=True)):
        spot = f.points + perspective_offsets(cam, pose.R, pose.t, target.leds, 5.0, 0.5)
        R, t = truth.rotations[k], truth.translations[k]
        drawn = led_ellipses(cam, R, t, emitting_centres(R, t, target.leds, 0.5), 2.5)[1]
        seen = np.isfinite(f.points[:, 0])
        assert np.all(np.hypot(*(spot - drawn)[seen].T) < 0.03), f.name
        at_true = spot - perspective_offsets(cam, R, t, target.leds, 5.0, 0.5)
        assert np.all(np.hypot(*(at_true - truth.points[k])[seen].T) < 0.03), f.name
