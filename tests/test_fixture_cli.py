"""The fixture's command lines beyond the plate: an invariant bar, image folders, and the contact
note in every method's result, in ``--refine-target``'s and in the HTML reports."""

from __future__ import annotations

import json

import numpy as np
import pytest

import lightpen.cli as cli
from lightpen.camera import save_camera
from lightpen.fileio import write_image
from lightpen.simulate.fixture import fixture_preset, simulate_light_pen_fixture
from lightpen.simulate.render import RenderOptions, render_camera, render_frame
from lightpen.target import save_target

from .pivot_sim import write_pose_file

BAR = "invariant: true\ndistances: [[A1, B1], [A2, B2], [A3, B3], [A4, B4], [A5, B5], [A6, B6]]\n"


def _pose_files(tmp_path, sessions) -> list[str]:
    args = []
    for name, (R, t) in sessions.items():
        args.append(f"{name}={write_pose_file(tmp_path / f'{name}.txt', R, t)}")
    return args


@pytest.mark.parametrize("slide, verdict", [(0.0, "consistent"), (1.0, "inconsistent")])
def test_invariant_bar_through_the_command_line(tmp_path, capsys, slide, verdict):
    """A bar of unknown length in six positions, from its YAML file: the common length fitted,
    the file's undeclared std estimated (and said), a 1 mm/rad slide found."""
    from lightpen.fixtures import parse_fixture
    from lightpen.simulate.fixture import simulate_tracker_fixture

    (tmp_path / "bar.yaml").write_text(BAR, encoding="utf-8")
    sessions, truth = simulate_tracker_fixture(
        parse_fixture(BAR, "bar.yaml"), 21, slide_mm_per_rad=slide
    )
    out = tmp_path / "r.json"
    args = ["pivot", "--fixture", str(tmp_path / "bar.yaml"), "--trials", "100"]
    args += _pose_files(tmp_path, sessions)
    assert cli.main([*args, "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["consistency"]["verdict"] == verdict
    assert doc["fixture"]["std_estimated"] and doc["fixture"]["length_mm"] is not None
    # the length to 0.5 mm (its std is about 0.15 mm: the tip's length and the bar's trade
    # off), the tip within 4 of its std of the truth on every axis
    assert abs(doc["fixture"]["length_mm"] - 120.0) < 0.5
    err = np.abs(np.array(doc["tip"]) - truth.tip) / np.array(doc["tip_std_total"])
    assert np.all(err < 4.0)
    assert len(doc["fixture"]["residuals"]) == 6
    assert "per coordinate estimated from its residuals" in capsys.readouterr().err


def test_light_pen_fixture_from_image_folders(tmp_path, capsys):
    """Each point's session as a folder of rendered images (detected, then calibrated): the
    fixture's verdict and a tip within 4 of its std of the truth."""
    fixture = fixture_preset("plate")
    camera, target, _, truth = simulate_light_pen_fixture(fixture, 12, n_frames=8)
    options = RenderOptions(size=(960, 768))
    small = render_camera(camera, options.size)
    save_camera(small, tmp_path / "camera.yaml")
    save_target(target, tmp_path / "target.yaml")
    (tmp_path / "plate.yaml").write_text(
        "name: plate\npoints: {C1: [0, 0, 0], C2: [80, 0, 0], C3: [0, 60, 0], C4: [80, 60, 6]}\n"
        "point_std: 0.01\n",
        encoding="utf-8",
    )
    rng = np.random.default_rng(13)
    args = ["calibrate", "--camera", str(tmp_path / "camera.yaml"), "--target"]
    args += [str(tmp_path / "target.yaml"), "--fixture", str(tmp_path / "plate.yaml")]
    for name, (R, t) in truth.poses.items():
        folder = tmp_path / name
        folder.mkdir()
        visible = np.ones(target.n_leds, dtype=bool)
        for k in range(R.shape[0]):
            image, _ = render_frame(small, R[k], t[k], target.leds, visible, options, rng)
            write_image(str(folder / f"{name}-{k:02d}.png"), image)
        args += ["--observations", f"{name}={folder}"]
    out = tmp_path / "r.json"
    assert cli.main([*args, "--led-diameter", "5", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["consistency"]["verdict"] == "consistent"
    assert all(s["frames_used"] >= 6 for s in doc["sessions_from"].values())
    err = np.abs(np.array(doc["tip"]) - truth.tip) / np.array(doc["tip_std_total"])
    assert np.all(err < 4.0)
    assert "fixture calibration on 'plate'" in capsys.readouterr().out


@pytest.fixture(scope="module")
def paper(tmp_path_factory):
    d = tmp_path_factory.mktemp("paper")
    assert (
        cli.main(["simulate", "--preset", "paper-simulation", "--seed", "2", "--out", str(d)]) == 0
    )
    return d


def _calibrate(d, tmp_path, *extra):
    out = tmp_path / "r.json"
    args = ["calibrate", "--camera", str(d / "camera.yaml"), "--target", str(d / "target.yaml")]
    args += ["--observations", str(d / "observations.json"), "--out", str(out), *extra]
    assert cli.main(args) == 0
    return json.loads(out.read_text())


@pytest.mark.parametrize("method", ["two-step", "pivot"])
def test_every_method_says_what_its_std_assumes(paper, tmp_path, capsys, method):
    """Not only ml: the sensitivity from the used frames' own poses (the probe on the bar's
    line, tilted about 13 deg RMS: 0.1 mm of slide is 0.3-0.6 mm of tip)."""
    contact = _calibrate(paper, tmp_path, "--method", method)["contact"]
    assert "holds still" in contact["assumes"]
    assert 0.3 < contact["tip_per_0.1mm_slide_mm"] < 0.6
    assert "0.1 mm of slide moves the tip" in capsys.readouterr().out


def test_refine_target_says_what_its_std_assumes(paper, tmp_path):
    doc = _calibrate(paper, tmp_path, "--refine-target")
    assert doc["method"].startswith("ml") and 0.3 < doc["contact"]["tip_per_0.1mm_slide_mm"] < 0.6


def test_reports_show_the_contact_note(paper, tmp_path):
    pytest.importorskip("matplotlib")
    report = tmp_path / "r.html"
    doc = _calibrate(paper, tmp_path, "--method", "two-step", "--report", str(report))
    page = report.read_text(encoding="utf-8")
    figure = f"{doc['contact']['tip_per_0.1mm_slide_mm']:.2f} mm along the stylus"
    assert "contact in the cone" in page and figure in page


def test_pivot_report_shows_the_contact_note(tmp_path):
    pytest.importorskip("matplotlib")
    from .pivot_sim import pivot_poses

    R, t, _ = pivot_poses(np.random.default_rng(4), 120, amplitude_deg=20.0)
    write_pose_file(tmp_path / "p.txt", R, t)
    out, report = tmp_path / "p.json", tmp_path / "p.html"
    args = ["pivot", str(tmp_path / "p.txt"), "--out", str(out), "--report", str(report)]
    assert cli.main(args) == 0
    sens = json.loads(out.read_text())["contact"]["tip_per_0.1mm_slide_mm"]
    page = report.read_text(encoding="utf-8")
    assert "contact in the cone" in page and f"{sens:.2f} mm along the stylus" in page
