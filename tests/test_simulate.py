import numpy as np
import pytest

from lightpen.errors import InputError
from lightpen.simulate import PRESETS, preset, simulate_session
from lightpen.simulate.detections import detected_spots


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_truth_is_consistent(name):
    s = simulate_session(preset(name, 3), 4)
    tr = s.truth
    # the true tip sits on the pivot point in every frame (to round-off)
    tips = np.einsum("kij,j->ki", tr.rotations, tr.tip) + tr.translations
    assert np.abs(tips - tr.pivot).max() < 1e-9
    # noisy points scatter around the true projections by the preset's pixel noise
    d = np.array([f.points for f in s.frames]) - tr.points
    d = d[np.isfinite(d)]
    assert abs(d.std() / s.spec.pixel_noise - 1) < 0.15  # ~350 samples: 4 % std of the std
    assert {f.group for f in s.frames} == {1, 2}


def test_same_seed_same_session_other_seed_other():
    a = simulate_session(preset("paper-simulation", 1), 2)
    b = simulate_session(preset("paper-simulation", 1), 2)
    c = simulate_session(preset("paper-simulation", 1), 3)
    pa, pb, pc = (np.array([f.points for f in s.frames]) for s in (a, b, c))
    assert np.array_equal(pa, pb) and not np.array_equal(pa, pc)


def test_paper_geometry_and_eq7_sign():
    # gamma = beta = 0: the bar points up the image, the LEDs face the camera
    s = simulate_session(preset("paper-experiment", 0), 0)
    spec = s.spec
    R0 = spec.base_rotation
    assert np.allclose(R0 @ [1, 0, 0], [0, -1, 0]) and np.allclose(R0 @ [0, 0, 1], [0, 0, -1])
    # eq (7): the LED-plane foot of the tip, q - tip_z * n, moves along camera y by
    # +tip_z * sin(beta) in group 2
    tr = s.truth
    g2 = [k for k, f in enumerate(s.frames) if f.group == 2]
    foot = tr.pivot - tr.tip[2] * tr.rotations[g2][:, :, 2]
    sinb = np.sin(np.deg2rad(tr.beta_deg[g2]))
    slope = np.polyfit(sinb, foot[:, 1], 1)[0]
    assert abs(slope - tr.tip[2]) < 0.02 * abs(tr.tip[2])  # gamma noise (1 deg) bends it < 1 %


def test_drop_and_clip():
    import dataclasses

    spec = dataclasses.replace(preset("paper-experiment", 0), drop_prob=0.3)
    s = simulate_session(spec, 1)
    seen = np.array([f.seen for f in s.frames])
    assert 0.6 < seen.mean() < 0.8
    for f in s.frames:
        p = f.points[f.seen]
        assert np.all((p >= -0.5) & (p <= [spec.camera.width - 0.5, spec.camera.height - 0.5]))


def test_unknown_preset():
    with pytest.raises(InputError, match="unknown preset"):
        preset("nope")


def test_detected_spots_have_the_truth_they_claim():
    rng = np.random.default_rng(5)
    pts = np.column_stack([np.linspace(100, 800, 8), np.linspace(900, 200, 8)])
    pts[3] = np.nan  # out of view
    P, seen = detected_spots(pts, rng, noise_px=0.02, occlude=0.25, n_distractors=10,
                             frame_size=(1000, 1000))  # fmt: skip
    assert not seen[3] and 0 < seen.sum() < 7
    # Each seen LED is one spot within 5 std (0.1 px) of its truth; every other spot is a
    # distractor at least 30 px from every LED, inside the frame or near the LEDs' lines.
    d = np.hypot(*(P[:, None] - pts[None]).transpose(2, 0, 1))
    near = np.nanmin(d, axis=1)
    assert np.sum(near < 0.1) == seen.sum()
    assert np.all((near < 0.1) | (near > 30))
    assert len(P) > seen.sum()  # some of the 10 distractors were kept
    with pytest.raises(InputError, match="frame_size"):
        detected_spots(pts, rng, n_distractors=2)


def test_leds_outside_the_image_are_said_at_simulate_time_and_as_rejection_reason(
    tmp_path, monkeypatch, capsys
):
    """paper-simulation ignores the field of view (as the paper did): at gamma near 0 the far
    LEDs leave the 2560 px image. simulate says how many; a frame that detection then rejects
    gets that as its reason (rendering is stubbed: the count is the scene's, not the pixels')."""
    import json

    import lightpen.simulate.render as render
    from lightpen.cli import main
    from lightpen.cli.simulate_command import build_session
    from lightpen.sessions import _explain_outside
    from lightpen.simulate.render import leds_outside_image

    session = build_session("paper-simulation", 0)  # what simulate --seed 0 writes
    outside = leds_outside_image(session)
    cam = session.spec.camera
    k = session.truth.names.index(next(iter(outside)))
    uv = session.truth.points[k][np.array(outside[session.truth.names[k]]) - 1]
    assert np.all((uv[:, 0] < -0.5) | (uv[:, 0] > cam.width - 0.5) | (uv[:, 1] < -0.5)
                  | (uv[:, 1] > cam.height - 0.5))  # fmt: skip
    n = sum(len(v) for v in outside.values())

    monkeypatch.setattr(render, "write_session_images", lambda *a, **kw: [])
    assert (
        main(["simulate", "--preset", "paper-simulation", "--images", "--out", str(tmp_path)]) == 0
    )
    err = capsys.readouterr().err
    assert f"warning: {n} LEDs fall outside the 2048 x 2560 image" in err

    name = next(iter(outside))
    (tmp_path / "images-truth.json").write_text(
        json.dumps({"frames": [{"name": name, "outside_image": outside[name]}]})
    )
    reasons = _explain_outside(str(tmp_path), {name: "no line of LEDs", "other": "dark"})
    m = len(outside[name])
    assert (
        reasons[name].startswith(f"{m} LED{'s' if m > 1 else ''} (")
        and "outside the image" in reasons[name]
    )
    assert reasons[name].endswith("detection: no line of LEDs") and reasons["other"] == "dark"


def test_simulate_measure_writes_a_run_that_measure_reads(tmp_path, capsys):
    """simulate --measure square: the pen touching a square's corners, with the truth; the
    measured points come back within their reported std (0.05 px noise, 5 frames a corner)."""
    import csv
    import json

    from lightpen.cli import main

    assert main(["simulate", "--measure", "square", "--out", str(tmp_path)]) == 0
    assert "a measuring run touching 4 points (26 frames, 5 still" in capsys.readouterr().out
    truth = json.loads((tmp_path / "truth.json").read_text())
    assert truth["format"] == "lightpen-measure-truth" and len(truth["points"]) == 4
    pts = tmp_path / "points.csv"
    assert main(["measure", "--camera", str(tmp_path / "camera.yaml"), "--target",
                 str(tmp_path / "target.yaml"), "--observations",
                 str(tmp_path / "observations.json"), "--points", str(pts)]) == 0  # fmt: skip
    with pts.open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["name"] for r in rows] == ["p1", "p2", "p3", "p4"]
    for r, t in zip(rows, truth["points"]):
        err = np.array([float(r[a]) for a in "xyz"]) - t["xyz"]
        std = np.array([float(r[f"std_{a}"]) for a in "xyz"])
        assert np.all(np.abs(err) < 4 * std)  # 4 sigma: fails 1 in 5000 honest axes
    assert main(["simulate", "--measure", "square", "--out", str(tmp_path)]) == 2  # no overwrite
    assert "use --force" in capsys.readouterr().err
