import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lightpen.cli import main
from lightpen.target import load_target


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    d = tmp_path_factory.mktemp("sim")
    assert main(["simulate", "--preset", "paper-experiment", "--seed", "3", "--out", str(d)]) == 0
    return d


def _files(d):
    return [str(d / n) for n in ("camera.yaml", "target.yaml", "observations.json")]


def _calibrate(d, out, *extra):
    cam, tgt, obs = _files(d)
    return main(["calibrate", "--camera", cam, "--target", tgt, "--observations", obs,
                 "--out", str(out), *extra])  # fmt: skip


def _one_line_error(capsys, *needles):
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in err, err
    return err


def test_simulate_writes_the_four_files(sim):
    for name in ("camera.yaml", "target.yaml", "observations.json", "truth.json"):
        assert (sim / name).exists()
    truth = json.loads((sim / "truth.json").read_text())
    assert len(truth["frames"]) == 22 and len(truth["tip"]) == 3


def test_simulate_refuses_to_overwrite(sim, capsys):
    assert main(["simulate", "--preset", "paper-experiment", "--out", str(sim)]) == 2
    _one_line_error(capsys, "--force")


@pytest.mark.parametrize("method", ["ml", "two-step", "ref8", "pivot"])
def test_calibrate_result_json(sim, tmp_path, method, capsys):
    out = tmp_path / "r.json"
    code = _calibrate(sim, out, "--method", method)
    truth = json.loads((sim / "truth.json").read_text())
    doc = json.loads(out.read_text())
    for key in ("method", "tip", "tip_std", "tip_cov", "pivot", "rms_px", "frames_used",
                "frames_rejected", "warnings"):  # fmt: skip
        assert key in doc
    assert doc["method"] == method
    if method == "ref8":  # group 1 only: z is not observable -> exit 2, no number for z
        assert code == 2 and doc["tip"][2] is None and doc["tip_std"][2] is None
        _one_line_error(capsys, "z of the tip is not observable", "tilted", "without z")
        return
    assert code == 0
    # mm: several reported sigma of each method at 0.05 px and 1900 mm
    tol = {"ml": 0.1, "two-step": 0.5, "pivot": 8.0}[method]
    assert np.abs(np.array(doc["tip"]) - truth["tip"]).max() < tol
    stdout = capsys.readouterr().out
    assert "tip" in stdout
    # one bound for every method, evaluated at the ml estimate (issue 15), and said so
    assert (
        doc["crlb_rule"].startswith("at the ml estimate") and "the same for every method" in stdout
    )
    ml_out = tmp_path / "ml.json"
    assert method == "ml" or _calibrate(sim, ml_out) == 0
    if method != "ml":
        ml = json.loads(ml_out.read_text())
        np.testing.assert_array_equal(doc["crlb_tip_std"], ml["crlb_tip_std"])
        assert "not a sign that it reaches the bound" in stdout
    # the session's truth.json: the error is printed beside the result
    err = np.array(doc["tip"]) - truth["tip"]
    assert f"truth      error ({', '.join(f'{v:.4f}' for v in err)}) mm" in stdout


def test_write_target_carries_the_tip(sim, tmp_path):
    assert _calibrate(sim, tmp_path / "r.json", "--write-target", str(tmp_path / "cal.yaml")) == 0
    cal = load_target(tmp_path / "cal.yaml")
    doc = json.loads((tmp_path / "r.json").read_text())
    assert np.array_equal(cal.tip, doc["tip"])
    assert np.array_equal(cal.leds, load_target(sim / "target.yaml").leds)


def test_group_files(sim, tmp_path):
    for g in (1, 2):
        doc = json.loads((sim / "observations.json").read_text())
        part = dict(doc, frames=[f for f in doc["frames"] if f["group"] == g])
        for f in part["frames"]:
            del f["group"]
        (tmp_path / f"g{g}.json").write_text(json.dumps(part))
    cam, tgt, _ = _files(sim)
    args = ["calibrate", "--camera", cam, "--target", tgt, "--group1", str(tmp_path / "g1.json"),
            "--group2", str(tmp_path / "g2.json"), "--out", str(tmp_path / "r.json")]  # fmt: skip
    assert main(args) == 0
    assert _calibrate(sim, tmp_path / "r2.json") == 0
    a, b = (json.loads((tmp_path / n).read_text())["tip"] for n in ("r.json", "r2.json"))
    assert a == b


def test_out_naming_an_input_is_refused(sim, capsys):
    cam, tgt, obs = _files(sim)
    before = Path(obs).read_text()
    assert _calibrate(sim, obs) == 2
    _one_line_error(capsys, "refusing to overwrite")
    assert Path(obs).read_text() == before
    assert _calibrate(sim, sim / "r.json", "--write-target", tgt) == 2
    _one_line_error(capsys, "--write-target names an input file")


def _bad_obs(sim, tmp_path, edit):
    doc = json.loads((sim / "observations.json").read_text())
    edit(doc)
    p = tmp_path / "obs.json"
    p.write_text(json.dumps(doc) if not isinstance(doc, str) else doc)
    return p


def _run_obs(sim, obs, out, method="two-step"):
    cam, tgt, _ = _files(sim)
    return main(["calibrate", "--camera", cam, "--target", tgt, "--observations", str(obs),
                 "--out", str(out), "--method", method])  # fmt: skip


def test_frame_with_three_leds_is_rejected_and_the_run_goes_on(sim, tmp_path, capsys):
    def edit(doc):
        doc["frames"][0]["points"][3:] = [None] * 5

    obs = _bad_obs(sim, tmp_path, edit)
    assert _run_obs(sim, obs, tmp_path / "r.json") == 0
    doc = json.loads((tmp_path / "r.json").read_text())
    assert doc["frames_rejected"] == ["g1-00"] and "g1-00" not in doc["frames_used"]
    assert "rejected g1-00" in capsys.readouterr().out


@pytest.mark.parametrize(
    "edit, needle",
    [
        (lambda d: d["frames"][1]["points"].pop(), "has 7 points but the target has 8"),
        (lambda d: d["frames"][1]["points"].__setitem__(0, [1.0]), "must be [u, v] or null"),
        (lambda d: d["frames"].__delitem__(slice(2, 11)), "group 1 (in-plane rotations) has 2"),
        (lambda d: d.__setitem__("frames", "x"), "'frames' must be a list"),
    ],
)
def test_bad_observations(sim, tmp_path, capsys, edit, needle):
    obs = _bad_obs(sim, tmp_path, edit)
    assert _run_obs(sim, obs, tmp_path / "r.json") == 2
    _one_line_error(capsys, needle)
    assert not (tmp_path / "r.json").exists()


def test_nan_in_observations(sim, tmp_path, capsys):
    doc = json.loads((sim / "observations.json").read_text())
    doc["frames"][4]["points"][2] = ["SENTINEL", 1.0]
    p = tmp_path / "o.json"
    p.write_text(json.dumps(doc).replace('"SENTINEL"', "NaN"))
    assert _run_obs(sim, p, tmp_path / "r.json") == 2
    _one_line_error(capsys, str(p), "NaN")


@pytest.mark.parametrize(
    "method, needles",
    [
        ("two-step", ["group 2 tilts span only", "z of the tip needs"]),
        ("ml", ["z of the tip is not observable", "add frames tilted", "without z"]),
    ],
)
def test_small_tilt_span(tmp_path, capsys, method, needles):
    import dataclasses

    from lightpen.simulate import preset, simulate_session
    from lightpen.workflows.simulation import write_session

    spec = preset("paper-experiment", 0)
    poses = tuple(
        dataclasses.replace(p, beta_deg=p.beta_deg / 10) if p.group == 2 else p for p in spec.poses
    )
    write_session(simulate_session(dataclasses.replace(spec, poses=poses), 1), str(tmp_path))
    assert _calibrate(tmp_path, tmp_path / "r.json", "--method", method) == 2
    _one_line_error(capsys, *needles)


@pytest.mark.parametrize(
    "which, text, needle",
    [
        ("camera.yaml", None, "no such file"),
        ("camera.yaml", "%YAML:1.0\n---\ncamera_matrix: [1, 2\n", "not a valid OpenCV"),
        ("camera.yaml", '{"camera_matrix": [[0, 0, 1], [0, 1, 1], [0, 0, 1]], "image_width": 4, '
                        '"image_height": 4}', "not a camera matrix"),
        ("target.yaml", "name: [unclosed\n", "not valid YAML"),
        ("target.yaml", "leds: [[0, 0, 0], [1, 0, 0]]\n", "at least 4 LEDs"),
        ("observations.json", "{", "not valid JSON"),
    ],
)  # fmt: skip
def test_bad_files(sim, tmp_path, capsys, which, text, needle):
    files = dict(zip(("camera.yaml", "target.yaml", "observations.json"), _files(sim)))
    bad = tmp_path / (which if not (text or "").startswith("{") or which != "camera.yaml"
                      else "camera.json")  # fmt: skip
    if text is not None:
        bad.write_text(text)
    files[which] = str(bad)
    args = [
        "calibrate",
        "--camera",
        files["camera.yaml"],
        "--target",
        files["target.yaml"],
        "--observations",
        files["observations.json"],
        "--out",
        str(tmp_path / "r.json"),
    ]
    assert main(args) == 2
    _one_line_error(capsys, str(bad), needle)


def test_usage_errors_are_one_line(capsys):
    with pytest.raises(SystemExit) as info:
        main(["calibrate", "--camera", "x"])
    assert info.value.code == 2
    _one_line_error(capsys, "required")


def test_reproduce_small(tmp_path, capsys):
    assert main(["reproduce", "--runs", "4", "--out", str(tmp_path / "p.json")]) == 0
    out = capsys.readouterr().out
    assert "corrected-tip std" in out and "0.044" in out
    doc = json.loads((tmp_path / "p.json").read_text())
    assert doc["runs"] == 4 and len(doc["ours"]["corrected_tip_std_mm"]) == 3


def _demo_tip_error(out: str, label: str = "ml (default)") -> tuple[np.ndarray, np.ndarray]:
    line = next(ln for ln in out.splitlines() if ln.startswith(label))
    nums = [float(x) for x in line.replace("(", ",").replace(")", ",").split(",")[1:]
            if x.strip() and x.strip()[0] in "-0123456789"]  # fmt: skip
    return np.array(nums[3:6]), np.array(nums[6:9])


def test_demo_from_pixels(tmp_path, capsys):
    # a real pen (the default): rendered frames -> detection -> calibration; with the layout
    # refined the truth lies within 3 std of the budget's total, and LED centres are as
    # imprecise as real ones (0.03-0.1 px, the paper assumes 0.05)
    assert main(["demo", "--out", str(tmp_path / "d")]) == 0
    out = capsys.readouterr().out
    # its target file says what it rendered: 5 mm LEDs whose centres appear 0.02 mm deep
    written = load_target(tmp_path / "d" / "target.yaml")
    assert (written.led_diameter_mm, written.led_depth_mm) == (5.0, 0.02)
    assert "rendered the paper's experiment" in out and "a real pen" in out
    rms = float(out.split("; LED centres ")[1].split(" px")[0])
    assert 0.03 < rms < 0.1, out
    err, std = _demo_tip_error(out, "ml --refine-target")
    assert np.all(np.abs(err) < 3 * std), out
    # ml on the files as given is not confidently wrong: within 3 total std (an honest std is
    # crossed with a chance of 0.27 % an axis; a 95 % interval would fail one seed in 20).
    # Its honesty over seeds is benchmarks/demo_pixels.py's; the centres' lack of a bias with
    # the view is tests/test_detect_e2e.py's.
    err, std = _demo_tip_error(out)
    assert np.all(np.abs(err) < 3 * std), out


def test_demo_of_a_perfect_pen(capsys):
    # the renderer's noise gives ~0.001 mm std, the perspective offset is corrected
    assert main(["demo", "--ideal"]) == 0
    out = capsys.readouterr().out
    assert "22 of 22 frames identified" in out and "a real pen" not in out
    err, std = _demo_tip_error(out)
    assert np.all(np.abs(err) < 3 * std), out


def test_demo_from_points(capsys):
    assert main(["demo", "--points", "--seed", "2"]) == 0
    out = capsys.readouterr().out
    err, std = _demo_tip_error(out)
    assert np.all(np.abs(err) < 4 * std), out


@pytest.fixture(scope="module")
def images4(tmp_path_factory):
    """``simulate --preset paper-experiment --seed 4 --images``: the session's files and its
    22 rendered frames (group1/, group2/), rendered once for the tests that calibrate them
    (on one worker: tests/conftest.py's SHARED_FIXTURES); read only."""
    d = tmp_path_factory.mktemp("images4") / "s"
    assert main(["simulate", "--preset", "paper-experiment", "--seed", "4", "--images",
                 "--out", str(d)]) == 0  # fmt: skip
    return d


def test_simulate_images_then_calibrate_the_folder(images4, tmp_path, capsys):
    d = images4
    assert len(list((d / "group1").glob("*.png"))) == 11
    assert len(list((d / "group2").glob("*.png"))) == 11
    cam, tgt = str(d / "camera.yaml"), str(d / "target.yaml")
    args = ["calibrate", "--camera", cam, "--target", tgt, "--out", str(tmp_path / "r.json"),
            "--led-diameter", "5"]  # fmt: skip
    assert main(args + ["--observations", str(d)]) == 0
    doc = json.loads((tmp_path / "r.json").read_text())
    truth = json.loads((d / "truth.json").read_text())
    err = np.array(doc["tip"]) - truth["tip"]
    assert np.all(np.abs(err) < 4 * np.array(doc["tip_std"])), (err, doc["tip_std"])
    # the two folders as --group1/--group2 give the same frames, with groups, for two-step
    args2 = ["calibrate", "--camera", cam, "--target", tgt, "--out", str(tmp_path / "r2.json"),
             "--group1", str(d / "group1"), "--group2", str(d / "group2"), "--method",
             "two-step"]  # fmt: skip
    assert main(args2) == 0
    assert json.loads((tmp_path / "r2.json").read_text())["method"] == "two-step"
    # an empty folder: one line, exit 2
    (tmp_path / "empty").mkdir()
    args3 = ["calibrate", "--camera", cam, "--target", tgt, "--out", str(tmp_path / "r3.json"),
             "--observations", str(tmp_path / "empty")]  # fmt: skip
    assert main(args3) == 2
    _one_line_error(capsys, "no image files found")


def test_console_script_has_no_traceback(tmp_path):
    # through a real process, as a user runs it
    exe = os.path.join(os.path.dirname(sys.executable), "lightpen")
    cmd = [exe] if os.path.exists(exe) else [sys.executable, "-m", "lightpen"]
    p = subprocess.run(
        cmd + ["calibrate", "--camera", str(tmp_path / "none.yaml"), "--target", "paper-table1",
               "--observations", str(tmp_path / "o.json"), "--out", str(tmp_path / "r.json")],
        capture_output=True, text=True,
    )  # fmt: skip
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "Traceback" not in p.stderr
    assert "none.yaml: no such file" in p.stderr


def test_simulated_images_carry_the_led_diameter_to_calibrate(images4, tmp_path, capsys):
    # simulate --images writes the rendered LED size into target.yaml; calibrate on the image
    # folder then corrects the perspective offsets without being told (as with --led-diameter 5)
    d = images4
    assert load_target(d / "target.yaml").led_diameter_mm == 5.0  # RenderOptions' default
    capsys.readouterr()

    def calibrate(name, *extra):
        args = ["calibrate", "--camera", str(d / "camera.yaml"), "--target", str(d / "target.yaml"),
                "--observations", str(d), "--out", str(tmp_path / name), *extra]  # fmt: skip
        assert main(args) == 0
        out = capsys.readouterr().out
        return json.loads((tmp_path / name).read_text()), next(
            ln for ln in out.splitlines() if "perspective" in ln
        )

    default, line = calibrate("r.json", "--write-target", str(tmp_path / "calibrated.yaml"))
    assert line == "detection  perspective correction: LED diameter 5 mm (target file)"
    flag, line = calibrate("r5.json", "--led-diameter", "5")
    assert "(--led-diameter)" in line
    off, line = calibrate("r0.json", "--no-perspective-correction")
    assert "off" in line
    assert default["tip"] == flag["tip"] and default["tip_std"] == flag["tip_std"]
    truth = np.array(json.loads((d / "truth.json").read_text())["tip"])
    std = np.array(default["tip_std"])  # about 0.001 mm
    assert np.all(np.abs(np.array(default["tip"]) - truth) < 4 * std), (default["tip"], std)
    # the uncorrected centres (0.004-0.008 px off on the tilted frames) move the tip's z by
    # about 3 of its std (0.003 mm with seed 4 and 6): the correction is not applied there
    assert abs(off["tip"][2] - default["tip"][2]) > 1.5 * std[2], (off["tip"], default["tip"])
    # the calibrated target keeps the LED size for measure and detect
    assert load_target(tmp_path / "calibrated.yaml").led_diameter_mm == 5.0


def test_refine_target_shows_the_sessions_truth_and_its_bound_rule(sim, tmp_path, capsys):
    """Issue 26: --refine-target ignored the session's truth.json (plain ml showed it), and its
    report's caption read "is evaluated once, : it is the least std"."""
    report = tmp_path / "r.html"
    assert _calibrate(sim, tmp_path / "r.json", "--refine-target", "--report", str(report)) == 0
    out = capsys.readouterr().out
    doc = json.loads((tmp_path / "r.json").read_text())
    truth = json.loads((sim / "truth.json").read_text())
    err = np.array(doc["tip"]) - truth["tip"]
    assert f"truth      error ({', '.join(f'{v:.4f}' for v in err)}) mm" in out
    assert str(sim / "truth.json") in out
    html = report.read_text()
    assert "true tip (simulation)" in html and "error = tip - truth" in html
    assert "evaluated once, :" not in html
    assert "evaluated once, at this estimate, with the LED layout unknown" in html
    # the error is the simulator's: within a few of the reported std (mm, 22 frames, 0.05 px)
    assert np.all(np.abs(err) < 5 * np.array(doc["tip_std_total"]))


def _day_commands(text: str, section: str = "## A day with lightpen") -> list[list[str]]:
    """The commands of the first ``sh`` block after ``section``, continuation lines joined."""
    import re
    import shlex

    block = re.search(re.escape(section) + r"\n.*?```sh\n(.*?)```", text, flags=re.S)
    assert block, section
    joined = block.group(1).replace("\\\n", " ")
    return [shlex.split(line) for line in joined.splitlines() if line.strip() and line[0] != "#"]


def test_the_readmes_day_runs_as_written_and_is_the_examples(tmp_path, monkeypatch, capsys):
    """Issue 26: the README's day block failed as written (two --out result.json, files that
    simulate does not write, measure refused the session's camera for the run)."""
    root = Path(__file__).resolve().parents[1]
    commands = _day_commands((root / "README.md").read_text())
    script = (root / "examples" / "day_with_lightpen.sh").read_text()
    body = script.split('cd "$out"\n', 1)[1].split("\necho ", 1)[0]
    body = "## A day with lightpen\n```sh\n" + body + "```"
    assert _day_commands(body.replace('"$L" ', "lightpen ")) == commands
    docs = (root / "docs" / "getting-started.md").read_text()
    assert _day_commands(docs) == commands
    assert len(commands) >= 8 and all(c[0] == "lightpen" for c in commands)
    monkeypatch.chdir(tmp_path)
    for argv in commands:  # in this process: as the shell runs them, without 8 start-ups
        assert main(argv[1:]) == 0, argv
    out = capsys.readouterr().out
    assert "truth      error" in out  # the session's truth.json, beside the calibrated tip
    for name in ("result.json", "calibrated.yaml", "calibration.html", "layout.json",
                 "probe-calibrated.yaml", "frames.csv", "points.csv", "plane.json"):  # fmt: skip
        assert (tmp_path / name).stat().st_size > 0, name
    # the run's points come back where the simulated pen touched them (mm, a few std)
    from lightpen.points_io import read_points_csv

    got, want = read_points_csv("points.csv"), read_points_csv("run/truth-points.csv")
    assert np.abs(got.points - want.points).max() < 2.0
