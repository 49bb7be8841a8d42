"""``lightpen calibrate --fixture``: the light pen on a fixture, simulated with a known tip."""

from __future__ import annotations

import json

import numpy as np
import pytest

import lightpen.cli as cli
from lightpen.camera import save_camera
from lightpen.observations import save_observations
from lightpen.simulate.fixture import (
    FIXTURE_PRESETS,
    fixture_preset,
    simulate_light_pen_fixture,
)
from lightpen.target import save_target


def _write(tmp_path, slide, seed=5):
    fixture = fixture_preset("plate")
    camera, target, sessions, truth = simulate_light_pen_fixture(
        fixture, seed, slide_mm_per_rad=slide, n_frames=16
    )
    save_camera(camera, tmp_path / "camera.yaml")
    save_target(target, tmp_path / "target.yaml")
    (tmp_path / "plate.yaml").write_text(FIXTURE_PRESETS["plate"], encoding="utf-8")
    args = ["calibrate", "--camera", str(tmp_path / "camera.yaml")]
    args += ["--target", str(tmp_path / "target.yaml"), "--fixture", str(tmp_path / "plate.yaml")]
    for name, frames in sessions.items():
        save_observations(frames, tmp_path / f"{name}.json")
        args += ["--observations", f"{name}={tmp_path / f'{name}.json'}"]
    return args, truth


@pytest.mark.parametrize("slide, verdict", [(0.0, "consistent"), (1.0, "inconsistent")])
def test_light_pen_on_a_plate(tmp_path, capsys, slide, verdict):
    args, truth = _write(tmp_path, slide)
    out = tmp_path / "r.json"
    assert cli.main([*args, "--out", str(out), "--write-target", str(tmp_path / "t.yaml")]) == 0
    doc = json.loads(out.read_text())
    assert doc["consistency"]["verdict"] == verdict
    # within 4 std of the truth on every axis (seeded), sliding contact or not
    err = np.abs(np.array(doc["tip"]) - truth.tip) / np.array(doc["tip_std_total"])
    assert np.all(err < 4.0)
    # the slide of 1 mm/rad is the pivot-only tip 1 mm off along the stylus (ml's own std is
    # 0.005 mm: it cannot see it)
    assert abs(doc["consistency"]["along_stylus_mm"] + slide) < 0.3
    assert "fixture calibration on 'plate of four cones'" in capsys.readouterr().out


def test_light_pen_refusals(tmp_path, capsys):
    args, _ = _write(tmp_path, 0.0)
    out = ["--out", str(tmp_path / "r.json")]
    assert cli.main([*args[:-2], *out]) == 2  # C4 has no session
    assert "no session for point C4" in capsys.readouterr().err
    assert cli.main([*args, "--method", "two-step", *out]) == 2
    assert "--method: is not available with --fixture" in capsys.readouterr().err


def test_single_session_result_says_what_its_std_assumes(tmp_path, capsys):
    from lightpen.simulate import paper_simulation_spec, simulate_session

    session = simulate_session(paper_simulation_spec(2), rng=2)
    save_camera(session.spec.camera, tmp_path / "camera.yaml")
    save_observations(session.frames, tmp_path / "obs.json")
    out = tmp_path / "r.json"
    args = ["calibrate", "--camera", str(tmp_path / "camera.yaml"), "--target", "paper-table1"]
    assert cli.main([*args, "--observations", str(tmp_path / "obs.json"), "--out", str(out)]) == 0
    contact = json.loads(out.read_text())["contact"]
    assert "holds still" in contact["assumes"]
    # the probe lies on the bar's line (target x): its tilt is the spread the bar's x axis
    # sees, about 13 deg RMS here (gamma 0-40 deg and beta 0-30 deg), so 0.1 mm of slide is
    # about 0.45 mm of tip
    assert 0.3 < contact["tip_per_0.1mm_slide_mm"] < 0.6
    assert "0.1 mm of slide moves the tip" in capsys.readouterr().out


def test_a_refused_session_names_its_point_and_its_file(tmp_path, capsys):
    """One point's session that its own fit refuses (here: too few frames) is named by its
    point and its observations file, not by the fixture file."""
    args, _ = _write(tmp_path, 0.0)
    from lightpen.observations import load_observations

    c2 = tmp_path / "C2.json"
    save_observations(load_observations(c2)[:3], c2)
    assert cli.main([*args, "--out", str(tmp_path / "r.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"lightpen calibrate: error: {c2}: point C2: ") and "\n" not in err
