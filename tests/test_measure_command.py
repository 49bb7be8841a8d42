"""``lightpen measure``: rendered square runs through the command, outputs kept and never
overwritten, interruptions, video, live and bad input."""

from __future__ import annotations

import io
import json
import os

import cv2
import numpy as np
import pytest

from lightpen.camera import load_camera, save_camera
from lightpen.cli import measure_command
from lightpen.detect import detect_images
from lightpen.errors import InputError
from lightpen.features import distance
from lightpen.fileio import write_json
from lightpen.measuring import ImageFiles
from lightpen.observations import save_observations
from lightpen.points_io import read_points_csv
from lightpen.target import load_target, save_target

from .measure_scenes import PAIRS, rendered_run, run_measure, true_distance
from .overlay_checks import led_marked

_run = run_measure


@pytest.fixture(scope="module")
def run_files(tmp_path_factory):
    """A rendered run written as PNG files, with its camera and calibrated target files."""
    folder = tmp_path_factory.mktemp("square")
    camera, target, session, images = rendered_run(seed=7)
    frames = folder / "frames"
    frames.mkdir()
    for name, image in images:
        assert cv2.imwrite(str(frames / f"{name}.png"), image)
    save_camera(camera, folder / "camera.yaml")
    save_target(target, folder / "calibrated.yaml")
    return folder, session, images


def _base(run_files):
    folder = run_files[0]
    return ["--camera", folder / "camera.yaml", "--target", folder / "calibrated.yaml"]


def _check_square(points_csv):
    pts = read_points_csv(points_csv)
    assert pts.names == ("p1", "p2", "p3", "p4")
    for a, b in PAIRS:
        d = distance(pts.points[a], pts.points[b], pts.covariances[a], pts.covariances[b])
        # As in test_measure_run: within 4 reported stds, and stds under 0.1 mm.
        assert abs(d.distance - true_distance(a, b)) < 4 * d.std and d.std < 0.1
    return pts


def test_images_to_frames_points_and_json(run_files, tmp_path, capsys):
    folder, session, _ = run_files
    out, points, js = tmp_path / "frames.csv", tmp_path / "points.csv", tmp_path / "run.json"
    code = _run(
        folder / "frames", *_base(run_files), "--out", out, "--points", points, "--json", js,
        "--window", 0,
    )  # fmt: skip
    assert code == 0
    frames = read_points_csv(out)
    assert frames.names == session.names  # every frame measured, one row each, in order
    assert set(frames.extra) == {"rms_px", "n_leds", "sigma_px"}
    assert all(n == "8" for n in frames.extra["n_leds"])
    tips = frames.points[np.array(session.touched) >= 0]
    assert np.all(np.abs(tips - session.tips[np.array(session.touched) >= 0]) < 2.0)  # mm
    pts = _check_square(points)
    assert pts.extra["frames"] == ("5", "5", "5", "5")
    doc = json.loads(js.read_text())
    assert doc["format"] == "lightpen-measurement" and doc["frames_measured"] == 26
    assert [p["name"] for p in doc["points"]] == ["p1", "p2", "p3", "p4"]
    moving = [n for n, k in zip(session.names, session.touched) if k < 0]
    assert sorted(doc["frames_not_in_points"]) == moving
    assert doc["frames_rejected"] == {} and doc["interrupted"] is False
    o = capsys.readouterr()
    assert o.out.count(" frames\n") == 4 and o.out.startswith("p1  (")
    assert "26 frames, 26 measured, 0 rejected; 4 points" in o.err
    assert "\r" not in o.err  # not a terminal: no live line
    few = tmp_path / "few.csv"
    assert _run(folder / "frames", *_base(run_files), "--out", few, "--max-frames", 4) == 0
    assert read_points_csv(few).names == session.names[:4]


def test_never_overwrites_without_force_and_appends(run_files, tmp_path):
    folder = run_files[0]
    points = tmp_path / "points.csv"
    args = [folder / "frames", *_base(run_files), "--points", points, "--window", 5]
    assert _run(*args) == 0
    before = points.read_bytes()
    with pytest.raises(InputError, match="already exists; use --force"):
        _run(*args)
    assert points.read_bytes() == before
    assert _run(*args, "--append") == 0  # the same four corners again, numbered on
    pts = read_points_csv(points)
    assert pts.names == tuple(f"p{k}" for k in range(1, 9))
    np.testing.assert_allclose(pts.points[4:], pts.points[:4])
    assert _run(*args, "--force") == 0
    assert points.read_bytes() == before
    js = tmp_path / "run.json"
    js.write_text("{}")
    with pytest.raises(InputError, match="--append adds rows to the CSV outputs only"):
        _run(*args, "--append", "--json", js)
    assert js.read_text() == "{}"


def test_appends_to_a_points_file_of_an_older_version(run_files, tmp_path):
    # A points CSV written before the ball columns (ball_diameter, ball_diameter_std, axis_x,
    # axis_y, axis_z) existed: --append adds them, empty (unknown) for the old rows.
    folder = run_files[0]
    points = tmp_path / "points.csv"
    args = [folder / "frames", *_base(run_files), "--points", points, "--window", 5]
    assert _run(*args) == 0
    lines = points.read_text().splitlines()
    cut = len(lines[0].split(",")) - 5
    assert lines[0].split(",")[cut:] == ["ball_diameter", "ball_diameter_std", "axis_x",
                                         "axis_y", "axis_z"]  # fmt: skip
    old = "# an older lightpen's run\n" + "".join(
        ",".join(line.split(",")[:cut]) + "\n" for line in lines
    )
    points.write_text(old)
    before = read_points_csv(points)
    assert _run(*args, "--append") == 0
    pts = read_points_csv(points)
    assert pts.names == tuple(f"p{k}" for k in range(1, 9))
    np.testing.assert_array_equal(pts.points[:4], before.points)
    np.testing.assert_array_equal(pts.covariances[:4], before.covariances)
    assert pts.extra["axis_x"][:4] == ("",) * 4 and all(pts.extra["axis_x"][4:])
    assert points.read_text().startswith("# an older lightpen's run\n")


def test_outputs_naming_inputs_are_refused(run_files, tmp_path):
    folder = run_files[0]
    image = sorted((folder / "frames").iterdir())[0]
    with pytest.raises(InputError, match="names an input file"):
        _run(folder / "frames", *_base(run_files), "--out", image, "--force")
    with pytest.raises(InputError, match="names an input file"):
        _run(folder / "frames", *_base(run_files), "--json", folder / "camera.yaml", "--force")
    same = tmp_path / "x.csv"
    with pytest.raises(InputError, match="named by two outputs|name the same file"):
        _run(folder / "frames", *_base(run_files), "--out", same, "--points", same)
    assert not same.exists()


class _Interrupting(ImageFiles):
    """Image files that raise KeyboardInterrupt (Ctrl-C) after ``after`` frames; before each
    frame it records how many rows the outputs hold on disk (what a crash would leave)."""

    after = 0
    watch: tuple = ()
    seen: list = []

    def __iter__(self):
        for k, item in enumerate(super().__iter__()):
            type(self).seen.append([_rows(p) for p in self.watch])
            if k == self.after:
                raise KeyboardInterrupt
            yield item


def _rows(path) -> int:
    if not os.path.exists(path):
        return -1
    with open(path, encoding="utf-8") as fh:
        lines = [x for x in fh.read().splitlines() if x]
    return len(lines) - 1  # the header


def test_interruption_keeps_every_row(run_files, tmp_path, monkeypatch, capsys):
    folder, session, _ = run_files
    out, points, js = tmp_path / "frames.csv", tmp_path / "points.csv", tmp_path / "run.json"
    k = 16  # corners 1 and 2 done, corner 3 has 2 frames
    monkeypatch.setattr(_Interrupting, "after", k)
    monkeypatch.setattr(_Interrupting, "watch", (out, points))
    monkeypatch.setattr(_Interrupting, "seen", [])
    monkeypatch.setattr(measure_command, "ImageFiles", _Interrupting)
    code = _run(
        folder / "frames", *_base(run_files), "--out", out, "--points", points, "--json", js,
        "--window", 0, "--min-frames", 2,
    )  # fmt: skip
    assert code == 130
    # Flushed row by row: before frame j was read, the files on disk already held its j
    # predecessors' rows, and every point closed so far: p1 closes at frame 6 (the second
    # transit frame confirms the move that frame 5 began), p2 at frame 13.
    seen = _Interrupting.seen
    assert [s[0] for s in seen] == list(range(k + 1))
    assert [s[1] for s in seen] == [0] * 7 + [1] * 7 + [2] * 3
    assert read_points_csv(out).names == session.names[:k]
    pts = read_points_csv(points)
    # p1, p2, and the open window of 2 frames at the third corner, flushed by the interruption.
    assert pts.names == ("p1", "p2", "p3") and pts.extra["frames"] == ("5", "5", "2")
    assert pts.extra["closed_by"] == ("motion", "motion", "end")
    doc = json.loads(js.read_text())
    assert doc["interrupted"] is True and len(doc["points"]) == 3
    err = capsys.readouterr().err
    assert f"interrupted: kept {k} frames, {k} measured, 0 rejected; 3 points" in err


def test_video_input(run_files, tmp_path):
    folder, _, images = run_files
    video = tmp_path / "run.avi"
    h, w = images[0][1].shape
    # FFV1 is lossless (checked in test_measure_run): the LED images are the rendered ones.
    # A lossy codec (MJPG) moves spot centres by its artefacts and would need looser bounds.
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"FFV1"), 10.0, (w, h), False)
    if not writer.isOpened():
        pytest.skip("this OpenCV build cannot write FFV1")
    for _, image in images:
        writer.write(image)
    writer.release()
    points, out = tmp_path / "points.csv", tmp_path / "frames.csv"
    assert _run("--video", video, *_base(run_files), "--points", points, "--out", out) == 0
    assert read_points_csv(out).names == tuple(f"run-{k:05d}" for k in range(len(images)))
    from_video = _check_square(points)
    images_points = tmp_path / "from-images.csv"
    assert _run(folder / "frames", *_base(run_files), "--points", images_points) == 0
    # Same pixels, tracking mode on for the video: the same points to far below their stds.
    np.testing.assert_allclose(from_video.points, read_points_csv(images_points).points, atol=1e-6)


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_live_line_on_a_terminal(run_files, tmp_path, monkeypatch, capsys):
    folder, _, images = run_files
    video = tmp_path / "cam.avi"
    h, w = images[0][1].shape
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"FFV1"), 10.0, (w, h), False)
    if not writer.isOpened():
        pytest.skip("this OpenCV build cannot write FFV1")
    for _, image in images[:12]:
        writer.write(image)
    writer.release()
    tty = _Tty()
    monkeypatch.setattr("sys.stderr", tty)
    points = tmp_path / "points.csv"
    # A stream URL stands in for a camera (VideoCapture opens both the same way).
    assert _run("--live", video, *_base(run_files), "--points", points, "--window", 5) == 0
    text = tty.getvalue()
    assert "\rlive-000000: tip (" in text and "| window 1/5 std" in text
    assert "point taken: move to the next" in text
    assert read_points_csv(points).names == ("p1", "p2")
    assert "p1  (" in capsys.readouterr().out


def test_observations_source_and_calibration_covariance(run_files, tmp_path):
    folder, session, _ = run_files
    camera_args = _base(run_files)
    obs = tmp_path / "obs.json"
    frames = [type(f)(f.name, f.points + 0.0) for f in session.frames]
    save_observations(frames, obs)  # noise-free points: give the noise
    plain, withcal = tmp_path / "plain.csv", tmp_path / "cal.csv"
    args = ["--observations", obs, *camera_args, "--sigma-px", 0.05, "--window", 0]
    assert _run(*args, "--points", plain) == 0
    cal = tmp_path / "result.json"
    tip_std = np.array([0.05, 0.02, 0.1])
    write_json(cal, {"tip": session.spec.target.tip, "tip_cov": np.diag(tip_std**2)})
    assert _run(*args, "--points", withcal, "--calibration", cal) == 0
    a, b = read_points_csv(plain), read_points_csv(withcal)
    np.testing.assert_allclose(a.points, b.points)
    # The systematic share is added once per point: about the tip std itself (rotated), far
    # above the image-noise std of the average.
    extra = np.sqrt(np.diagonal(b.covariances - a.covariances, axis1=1, axis2=2))
    assert np.all(np.sort(extra, axis=1)[:, -1] > 0.8 * tip_std.max())
    write_json(cal, {"tip": [0.0, 0.0, 0.0], "tip_cov": np.eye(3).tolist()})
    with pytest.raises(InputError, match="not the calibration of this target"):
        _run(*args, "--points", tmp_path / "x.csv", "--calibration", cal)


@pytest.mark.parametrize(
    "extra, message",
    [
        ((), "give exactly one frame source"),
        (("IMG", "--video", "V"), "IMAGES and --video"),
        (("IMG", "--window", -1), "window must be >= 1"),
        (("IMG", "--sigma-px", 0), "positive number of px"),
        (("--video", "NOTVIDEO"), "cannot open as a video"),
        (("--live", "NOSTREAM"), "cannot open"),
        (("MISSING",), "no such file or folder"),
        (("BAD",), "no usable frame in 2 (first: bad-0: cannot decode"),
    ],
)
def test_bad_input_is_one_line(run_files, tmp_path, extra, message):
    folder = run_files[0]
    bad = tmp_path / "bad"
    bad.mkdir()
    for k in range(2):
        (bad / f"bad-{k}.png").write_bytes(b"garbage")
    (tmp_path / "v.avi").write_bytes(b"\0" * 64)
    subst = {
        "IMG": folder / "frames",
        "V": tmp_path / "v.avi",
        "NOTVIDEO": tmp_path / "v.avi",
        "NOSTREAM": tmp_path / "none.mjpg",
        "MISSING": tmp_path / "missing",
        "BAD": bad,
    }
    argv = [subst.get(a, a) if isinstance(a, str) else a for a in extra]
    out = tmp_path / "frames.csv"
    with pytest.raises(InputError, match=message.replace("(", r"\(")):
        _run(*argv, *_base(run_files), "--out", out)
    assert not out.exists()  # nothing left behind


def test_genicam_without_harvesters(run_files, tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "harvesters", None)
    monkeypatch.setitem(sys.modules, "harvesters.core", None)
    with pytest.raises(InputError, match="pip install harvesters"):
        _run("--genicam", tmp_path / "p.cti", *_base(run_files))


def test_led_diameter_from_the_target_file(run_files, tmp_path):
    # the calibrated target carrying led_diameter corrects as --led-diameter does
    folder = run_files[0]
    with_size = tmp_path / "calibrated5.yaml"
    target = load_target(folder / "calibrated.yaml")
    save_target(target.with_led_diameter(5.0), with_size)  # RenderOptions' default LEDs

    def tips(target_file, *extra):
        out = tmp_path / "frames.csv"
        argv = [folder / "frames", "--camera", folder / "camera.yaml", "--target", target_file,
                "--out", out, "--force", *extra]  # fmt: skip
        assert _run(*argv) == 0
        return read_points_csv(out).points

    from_file = tips(with_size)
    by_flag = tips(folder / "calibrated.yaml", "--led-diameter", "5")
    uncorrected = tips(with_size, "--no-perspective-correction")
    assert np.array_equal(from_file, by_flag)
    # the offsets are <= 0.005 px (12 px spots of 5 mm LEDs at 1700 mm, f = 4000 px): 0.002 mm
    # at the LEDs, a few times that at the tip (measured 0.0013 mm); above the 1e-5 mm of a CSV cell
    shift = np.abs(uncorrected - from_file).max()
    assert 1e-5 < shift < 0.05, shift


def test_overlays_of_measured_frames_show_their_leds(run_files, tmp_path):
    folder = run_files[0]
    ov = tmp_path / "ov"
    args = [folder / "frames", *_base(run_files), "--max-frames", 3]
    assert _run(*args, "--overlay", ov, "--report", tmp_path / "run.html") == 0
    page = (tmp_path / "run.html").read_text()
    assert "Frames to look at" in page and page.count('alt="detection overlay of ') == 3
    files = sorted((folder / "frames").glob("*.png"))[:3]
    frames, _ = detect_images([str(p) for p in files], load_target(folder / "calibrated.yaml"),
                              load_camera(folder / "camera.yaml"))  # fmt: skip
    assert sorted(p.stem for p in ov.glob("*.png")) == [f.name for f in frames]
    for f in frames:
        picture = cv2.imread(str(ov / f"{f.name}.png"))
        assert all(led_marked(picture, x, y) for x, y in f.points[np.isfinite(f.points[:, 0])])
    with pytest.raises(InputError, match="needs images"):
        _run("--observations", tmp_path / "none.json", *_base(run_files), "--overlay", ov)
