"""What a new user met on a first day (issue 26, item 7): each message says what it means."""

from __future__ import annotations

import argparse
import dataclasses
import os
import subprocess
import sys

import numpy as np
import pytest

from lightpen.cli import build_parser, main
from lightpen.simulate import preset, simulate_session
from lightpen.simulate.render import leds_outside_image


def test_dropped_leds_are_not_said_to_be_outside_the_image():
    from lightpen.simulate.render import leds_dropped

    spec = dataclasses.replace(preset("paper-experiment", 0), drop_prob=0.3)
    s = simulate_session(spec, 0)
    unseen = int(np.sum(~np.all(np.isfinite(s.truth.points), axis=2)))
    assert unseen > 20  # 30 % of 176 LEDs
    assert leds_outside_image(s) == {}  # the paper's experiment keeps every LED in the image
    assert sum(len(v) for v in leds_dropped(s).values()) == unseen


def test_simulate_says_how_many_leds_it_dropped(tmp_path, capfd):
    assert main(["simulate", "--preset", "paper-experiment", "--drop-prob", "0.2", "--out",
                 str(tmp_path / "s")]) == 0  # fmt: skip
    out, err = capfd.readouterr()
    assert "outside" not in err
    assert "dropped at random" in out and "--drop-prob 0.2" in out


def test_outside_leds_are_still_reported(tmp_path):
    from lightpen.simulate.render import leds_dropped

    s = simulate_session(preset("paper-simulation", 0), 0)  # ignores the field of view
    outside = leds_outside_image(s)
    assert outside and leds_dropped(s) == {}


@pytest.fixture
def points_csv(tmp_path):
    p = tmp_path / "points.csv"
    rows = [f"p{k},{k},{2 * k},0,0.01,0.01,0.01" for k in range(1, 9)]
    p.write_text("name,x,y,z,std_x,std_y,std_z\n" + "\n".join(rows) + "\n")
    return p


@pytest.mark.parametrize("second, says", [("p9", "no point named 'p9'"), ("9", "outside")])
def test_an_unknown_point_names_the_file_and_its_points(points_csv, capfd, second, says):
    assert main(["features", str(points_csv), "distance", "p1", second]) == 2
    line = capfd.readouterr().err.strip()
    assert line.startswith(f"lightpen features: error: {points_csv}: "), line
    assert says in line and "point J of 'features distance'" in line
    assert "p1, p2, p3, p4, p5, p6, ... p8" in line


def test_an_input_given_as_an_output_is_not_told_to_use_force(tmp_path, capfd):
    s = tmp_path / "m"
    assert main(["simulate", "--measure", "square", "--out", str(s)]) == 0
    capfd.readouterr()
    base = ["measure", "--camera", str(s / "camera.yaml"), "--target", str(s / "target.yaml"),
            "--observations", str(s / "observations.json")]  # fmt: skip
    for extra in ([], ["--force"]):
        assert main([*base, "--points", str(s / "target.yaml"), *extra]) == 2
        line = capfd.readouterr().err.strip()
        assert "names an input file" in line and "--force" not in line.split(":", 2)[2], line


def test_pivot_says_what_its_spread_numbers_are(tmp_path, capfd):
    from .pivot_sim import pivot_poses

    R, t, _ = pivot_poses(np.random.default_rng(3), 30)
    poses = tmp_path / "poses.txt"
    poses.write_text("\n".join(" ".join(f"{v:.9f}" for v in np.concatenate(
        [r, tt[:, None]], 1).ravel()) for r, tt in zip(R, t, strict=True)) + "\n")  # fmt: skip
    assert main(["pivot", str(poses)]) == 0
    line = next(ln for ln in capfd.readouterr().out.splitlines() if "spread" in ln)
    assert "in the tip's least determined direction" in line
    assert "--min-spread" in line and "RMS rotation about the principal axes" in line
    assert "min " not in line  # the old "min 4.8 deg (RMS ...)"


def test_the_intrinsics_budget_row_gives_each_number_its_unit():
    from lightpen.calibrate import MLOptions, calibrate_ml

    spec = preset("paper-experiment", rng=2)
    s = simulate_session(spec, 2)
    std = np.zeros(9)
    std[0], std[4] = 3.0, 0.01  # fx 3 px, k1 0.01
    camera = dataclasses.replace(spec.camera, intrinsics_std=std)
    r = calibrate_ml(camera, spec.target, s.frames, MLOptions(loss="linear", reject=False))
    item = next(b for b in r.details["budget"] if b["source"] == "camera intrinsics")
    words = item["input_std"]
    assert "fx 3 px" in words and "k1 0.01" in words and "unitless" not in words, words


@pytest.mark.parametrize("given", ["sess/", "sess//", "sess"])
def test_a_folder_is_written_with_one_slash(tmp_path, capfd, monkeypatch, given):
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "--preset", "paper-experiment", "--out", given]) == 0
    out = capfd.readouterr().out
    assert "wrote sess/:" in out and "//" not in out


def _parsers(parser):
    yield parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield from _parsers(sub)


def test_no_parser_accepts_an_abbreviated_option(tmp_path, capfd):
    parsers = list(_parsers(build_parser()))
    assert len(parsers) > 12
    assert all(p.allow_abbrev is False for p in parsers), [
        p.prog for p in parsers if p.allow_abbrev
    ]
    with pytest.raises(SystemExit) as exc:
        main(["calibrate", "--camera", "c.yaml", "--target", "t.yaml", "--observation", "o.json",
              "--out", str(tmp_path / "r.json")])  # fmt: skip
    assert exc.value.code == 2
    assert capfd.readouterr().err == (
        "lightpen calibrate: error: unrecognized argument --observation "
        "(did you mean --observations?)\n"
    )  # it said "one of the arguments --observations --group1 is required"
    with pytest.raises(SystemExit):  # an unknown option where nothing required is missing
        main(["simulate", "--preset", "paper-experiment", "--out", str(tmp_path / "s"), "--sed",
              "3"])  # fmt: skip
    assert "unrecognized arguments: --sed 3" in capfd.readouterr().err


def test_a_picture_given_as_camera_is_said_to_be_one(tmp_path, capfd):
    import cv2

    png = tmp_path / "frame.png"
    png.write_bytes(cv2.imencode(".png", np.zeros((600, 600), np.uint8))[1].tobytes())
    jpg = tmp_path / "camera.yaml"  # a JPEG under a camera file's name
    jpg.write_bytes(cv2.imencode(".jpg", np.zeros((60, 60), np.uint8))[1].tobytes())
    for path, what in ((png, "a PNG image"), (jpg, "a JPEG image")):
        argv = ["plan", "--camera", str(path), "--target", "paper-table1", "--preset",
                "paper-protocol"]  # fmt: skip
        assert main(argv) == 2
        line = capfd.readouterr().err.strip()
        assert line == (
            f"lightpen plan: error: {path}: is {what}, not a camera file: give the camera's "
            "intrinsics as OpenCV YAML/XML or JSON (lightpen camera-calibrate writes one)"
        )


def test_colour_convert_is_documented_in_the_help(capfd):
    with pytest.raises(SystemExit):
        main(["detect", "--help"])
    text = " ".join(capfd.readouterr().out.split())
    assert "{reject,convert}" in text and "convert them to grey" in text


def test_the_completion_instructions_work_on_a_fresh_account(tmp_path):
    from lightpen.cli.completion_command import INSTALL

    home = tmp_path / "home"
    home.mkdir()
    for shell, words in INSTALL.items():
        assert "mkdir -p" in words, shell
    command = INSTALL["bash"].split(": ", 1)[1]
    env = dict(os.environ, HOME=str(home), PATH=os.path.dirname(sys.executable) + os.pathsep
               + os.environ.get("PATH", ""))  # fmt: skip
    done = subprocess.run(["sh", "-c", command], env=env, capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    written = home / ".local/share/bash-completion/completions/lightpen"
    assert "complete" in written.read_text()


def test_the_completion_help_shows_the_instructions(capfd):
    with pytest.raises(SystemExit):
        main(["completion", "--help"])
    text = " ".join(capfd.readouterr().out.split())
    assert "mkdir -p ~/.local/share/bash-completion/completions &&" in text
    assert '"${fpath[1]}' not in text


def test_ref8_shows_no_dz_where_z_is_not_observable():
    """The result said "not observable" while its details showed the LM's dz (-0.10 mm)."""
    from lightpen.calibrate import ref8
    from lightpen.calibrate.result import CalibrationResult
    from lightpen.fileio import to_jsonable
    from lightpen.report import calibration_report

    spec = preset("paper-experiment", 0)  # ref8 on group 1: in-plane rotations only
    frames = simulate_session(spec, 0).frames
    result, raw = ref8.calibrate_ref8_with_raw(spec.camera, spec.target, frames)
    assert any(w.startswith("z of the tip is not observable") for w in result.warnings)
    assert np.isnan(result.tip[2]) and np.isnan(result.details.corrections[2])
    doc = to_jsonable(result.to_json())  # the result file
    assert doc["tip"][2] is None and doc["tip_std"][2] is None
    assert doc["corrections"][2] is None and None not in doc["corrections"][:2]
    assert CalibrationResult.from_json(doc).details.corrections[2] is None  # read back
    html = calibration_report(result, spec.camera, spec.target, frames)
    cell = html.split("corrections (dx, dy, dz)</td>", 1)[1].split("</td>", 1)[0]
    assert cell.count("not observable") == 1 and cell.count(".") == 2, cell  # dx, dy only
    assert np.isfinite(raw).all()  # for the paper's study of the method, not the result
    # the corrections are the LM's less the image noise's bias (two_step.noise_bias): 0.01 mm
    np.testing.assert_allclose(raw[:2], result.details.corrections[:2], atol=0.02)
