"""``lightpen detect`` on rendered folders: observations out, bad input exit 2."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from lightpen import cli
from lightpen.camera import save_camera
from lightpen.cli import detect_command
from lightpen.errors import InputError
from lightpen.observations import load_observations
from lightpen.simulate.render import RenderOptions, write_session_images
from lightpen.target import save_target

from .render_scenes import small_session


def run(argv: list[str], capsys=None) -> int:
    """The detect sub-command as ``lightpen`` runs it (InputError -> exit status 2)."""
    parser = argparse.ArgumentParser(prog="lightpen")
    detect_command.add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["detect", *argv])
    try:
        return args.func(args)
    except InputError as exc:
        print(f"lightpen detect: error: {exc}")
        return 2


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    d = tmp_path_factory.mktemp("scene")
    s = small_session(seed=21)
    write_session_images(s, d, RenderOptions(hot_pixels=10, reflections=1), rng=22)
    save_camera(s.spec.camera, str(d / "camera.yaml"))
    save_target(s.spec.target, str(d / "target.yaml"))
    truth = {
        f["name"]: f["points_true"]
        for f in json.loads((d / "images-truth.json").read_text())["frames"]
    }
    return d, truth


def test_detect_writes_observations(scene, capsys):
    d, truth = scene
    out = d / "obs1.json"
    argv = [str(d / "group1"), "--target", str(d / "target.yaml"), "--camera",
            str(d / "camera.yaml"), "--group", "1", "--out", str(out)]  # fmt: skip
    assert run(argv) == 0
    text = capsys.readouterr().out
    assert "frames identified" in text and "wrote" in text
    frames = load_observations(str(out), n_leds=8)
    assert len(frames) >= 3 and all(f.group == 1 for f in frames)
    for f in frames:
        want = np.array([[np.nan, np.nan] if p is None else p for p in truth[f.name]])
        found = np.isfinite(f.points[:, 0])
        assert np.all(np.hypot(*(f.points[found] - want[found]).T) < 0.05)
    doc = json.loads(out.read_text())
    assert doc["format"] == "lightpen-observations" and isinstance(doc["rejected"], dict)
    # An existing output is not replaced without --force.
    assert run(argv) == 2
    assert "already exists" in capsys.readouterr().out
    assert run([*argv, "--force", "--centring", "centroid", "--track", "--led-diameter", "5"]) == 0
    assert len(load_observations(str(out), n_leds=8)) == len(frames)
    assert run([*argv, "--force", "--led-diameter", "-1"]) == 2


def test_without_camera_the_paper_bar_gives_nothing_usable(scene, capsys):
    d, _ = scene
    argv = [str(d / "group2"), "--target", str(d / "target.yaml"), "--out", str(d / "x.json")]
    assert run(argv) == 2
    msg = capsys.readouterr().out
    assert "no usable frame" in msg and "camera" in msg
    assert not (d / "x.json").exists()


def test_bad_inputs_exit_2(scene, tmp_path, capsys):
    d, _ = scene
    (tmp_path / "empty").mkdir()
    tgt = ["--target", str(d / "target.yaml")]
    assert run([str(tmp_path / "empty"), *tgt, "--out", str(tmp_path / "o.json")]) == 2
    assert "no image files" in capsys.readouterr().out
    # --out naming an input image is refused; the image is untouched.
    img = d / "group1" / "g1-00.png"
    before = img.read_bytes()
    assert run([str(img), *tgt, "--out", str(img), "--force"]) == 2
    assert "input file" in capsys.readouterr().out and img.read_bytes() == before
    assert (
        run([str(img), "--target", str(tmp_path / "none.yaml"), "--out", str(tmp_path / "o.json")])
        == 2
    )
    assert "no such file" in capsys.readouterr().out


@pytest.mark.skipif(
    "detect" not in cli.COMMANDS, reason="detect not yet registered in lightpen.cli"
)
def test_registered_in_main(scene, tmp_path):
    d, _ = scene
    argv = ["detect", str(d / "group1"), "--target", str(d / "target.yaml"), "--camera",
            str(d / "camera.yaml"), "--out", str(tmp_path / "o.json")]  # fmt: skip
    assert cli.main(argv) == 0
