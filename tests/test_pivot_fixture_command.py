"""``lightpen pivot --fixture``: simulated sessions with a known tip, PlusLibData's recording, and
the one-line refusals."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

import lightpen.cli as cli
from lightpen.simulate.fixture import FIXTURE_PRESETS, fixture_preset, simulate_tracker_fixture

from .pivot_sim import write_pose_file

DATA = os.path.join(os.path.dirname(__file__), "data", "plus-phantom-landmarks")


def _write_sessions(tmp_path, slide, seed=3):
    fixture = fixture_preset("plate")
    sessions, truth = simulate_tracker_fixture(fixture, seed, slide_mm_per_rad=slide)
    (tmp_path / "plate.yaml").write_text(FIXTURE_PRESETS["plate"], encoding="utf-8")
    args = []
    for name, (R, t) in sessions.items():
        args.append(f"{name}={write_pose_file(tmp_path / f'{name}.txt', R, t)}")
    return str(tmp_path / "plate.yaml"), args, truth


@pytest.mark.parametrize("slide, verdict", [(0.0, "consistent"), (1.0, "inconsistent")])
def test_fixture_sessions_fixed_and_sliding(tmp_path, capsys, slide, verdict):
    fixture, args, truth = _write_sessions(tmp_path, slide)
    out = tmp_path / "r.json"
    assert cli.main(["pivot", "--fixture", fixture, *args, "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["consistency"]["verdict"] == verdict and doc["consistency"]["dof"] == 3
    for key in ("tip", "tip_cov", "tip_std_total", "pivot_only", "fixture"):
        assert key in doc
    assert set(doc["fixture"]["residuals"]) == {"C1", "C2", "C3", "C4"}
    assert set(doc["pivot_only"]) >= {"tip", "tip_cov"} and doc["fixture"]["pose"] is not None
    # the result within 4 of its std of the truth on every axis (seeded: 4 std is a miss of
    # 6e-5 per axis for an honest std), whatever the contact did
    err = np.abs(np.array(doc["tip"]) - truth.tip) / np.array(doc["tip_std_total"])
    assert np.all(err < 4.0)
    # with the slide the pivot-only tip is off by the slide, 1 mm along the stylus
    along = doc["consistency"]["along_stylus_mm"]
    assert abs(along - (-slide)) < 0.3
    text = capsys.readouterr()
    assert verdict in text.out
    assert ("inconsistent" in text.err) == (verdict == "inconsistent")


def test_real_recording_with_segment(tmp_path, capsys):
    out = tmp_path / "r.json"
    args = ["pivot", "--fixture", os.path.join(DATA, "fcal-2.0-landmarks.yaml")]
    args += ["--segment", os.path.join(DATA, "stylus-to-reference.txt"), "--out", str(out)]
    assert cli.main(args) == 0
    doc = json.loads(out.read_text())
    # the eight pivots agree with each other (chi-square 8.9 on 21 dof) ...
    assert doc["pivot_only"]["sessions_chi2"] < doc["pivot_only"]["sessions_dof"] == 21
    # ... but not with the phantom: the pivot-only tip 1.17 mm farther out along the stylus
    # (the 1.08 mm), far beyond the 99 % level
    assert doc["consistency"]["verdict"] == "inconsistent"
    assert 0.8 < doc["consistency"]["along_stylus_mm"] < 1.4
    assert doc["fixture"]["rms_mm"] < 0.2
    # the criterion: the result's mean contacts within 0.2 mm RMS of the phantom's 28
    # landmark distances (0.10 mm here)
    m = np.array([s["mean_contact"] for s in doc["sessions"]])
    x = fixture_preset("phantom").points
    pairs = [(i, j) for i in range(8) for j in range(i + 1, 8)]
    e = [np.linalg.norm(m[i] - m[j]) - np.linalg.norm(x[i] - x[j]) for i, j in pairs]
    assert np.sqrt(np.mean(np.square(e))) < 0.2
    assert list(doc["sessions_from"]) == [f"#{k}" for k in range(1, 9)]
    assert "farther out along the stylus" in capsys.readouterr().out


@pytest.mark.parametrize(
    "extra, expected",
    [
        (["C9=x.txt"], "no point 'C9' in fixture"),
        (["C1"], "expected NAME=FILE"),
        ([], "no session for point C4"),
    ],
)
def test_refusals_name_the_problem_in_one_line(tmp_path, capsys, extra, expected):
    fixture, args, _ = _write_sessions(tmp_path, 0.0)
    given = args[:3] + extra
    assert cli.main(["pivot", "--fixture", fixture, *given]) == 2
    err = capsys.readouterr().err.strip()
    assert expected in err and "\n" not in err and "Traceback" not in err


def test_segment_count_must_match_the_fixture(tmp_path, capsys):
    (tmp_path / "f.yaml").write_text(FIXTURE_PRESETS["plate"], encoding="utf-8")
    rec = os.path.join(DATA, "stylus-to-reference.txt")
    assert cli.main(["pivot", "--fixture", str(tmp_path / "f.yaml"), "--segment", rec]) == 2
    err = capsys.readouterr().err
    assert "8 still-tip segments (line 80-164, " in err and "for the 4 points" in err


def test_several_pose_files_without_fixture_and_segment_without_fixture(tmp_path, capsys):
    assert cli.main(["pivot", "a.txt", "b.txt"]) == 2
    assert "several sessions: --fixture" in capsys.readouterr().err
    assert cli.main(["pivot", "--segment", "a.txt"]) == 2
    assert "--segment: needs --fixture" in capsys.readouterr().err


@pytest.mark.parametrize("amplitude, warns", [(8.0, True), (30.0, False)])
def test_single_pivot_says_what_its_std_assumes(tmp_path, capsys, amplitude, warns):
    from .pivot_sim import pivot_poses

    R, t, _ = pivot_poses(np.random.default_rng(4), 200, amplitude_deg=amplitude)
    write_pose_file(tmp_path / "p.txt", R, t)
    out = tmp_path / "p.json"
    assert cli.main(["pivot", str(tmp_path / "p.txt"), "--out", str(out)]) == 0
    contact = json.loads(out.read_text())["contact"]
    assert "holds still" in contact["assumes"]
    # uniform tilts of +/- A about x and y: the axis turns by A sqrt(2/3) RMS, so 0.1 mm of
    # slide is 0.1 / (A sqrt(2/3)) mm of tip along the stylus
    expected = 0.1 / (np.radians(amplitude) * np.sqrt(2.0 / 3.0))
    assert contact["tip_per_0.1mm_slide_mm"] == pytest.approx(expected, rel=0.15)
    text = capsys.readouterr()
    assert f"moves the tip {contact['tip_per_0.1mm_slide_mm']:.2f} mm along" in text.out
    assert ("lightpen pivot --fixture" in text.err) == warns


def test_simulate_fixture_sessions_then_calibrate_them(tmp_path, capsys):
    folder = tmp_path / "sim"
    args = ["simulate", "--fixture", "plate", "--slide", "1", "--out", str(folder)]
    assert cli.main([*args, "--seed", "8"]) == 0
    command = capsys.readouterr().out.split("calibrate: ", 1)[1].splitlines()[0].split()
    assert command[:3] == ["lightpen", "pivot", "--fixture"]
    truth = json.loads((folder / "truth.json").read_text())
    assert truth["slide_mm_per_rad"] == 1.0 and set(truth["contacts"]) == {"C1", "C2", "C3", "C4"}
    out = tmp_path / "r.json"
    assert cli.main([*command[1:], "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["consistency"]["verdict"] == "inconsistent"
    assert np.all(np.abs(np.array(doc["tip"]) - truth["tip"]) < 4 * np.array(doc["tip_std_total"]))
    assert cli.main([*args]) == 2  # the folder holds them now
    assert "use --force" in capsys.readouterr().err
