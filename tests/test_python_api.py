"""The Python API page (docs/guide/python-api.md) runs as written, and gives the command line's
numbers and files."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
import pytest

import lightpen
from lightpen.cli import main

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "guide" / "python-api.md"


def _api_blocks(page: Path = PAGE) -> list[str]:
    return re.findall(r"```python\n(.*?)```", page.read_text(encoding="utf-8"), flags=re.S)


@pytest.fixture(scope="module")
def folder(tmp_path_factory, rendered_session):
    """A folder with ``session/`` in it (``simulate --preset paper-experiment --images``)."""
    d = tmp_path_factory.mktemp("api")
    (d / "session").symlink_to(rendered_session, target_is_directory=True)
    return d


def test_the_readme_blocks_run(folder, capsys):
    blocks = _api_blocks()
    assert len(blocks) >= 3
    here = os.getcwd()
    os.chdir(folder)
    try:
        namespace: dict = {}
        for code in blocks:
            exec(compile(code, str(PAGE), "exec"), namespace)
    finally:
        os.chdir(here)
    assert (folder / "calibrated.yaml").exists() and (folder / "refined.yaml").exists()
    assert (folder / "calibrated-by-api.yaml").exists() and (folder / "result.json").exists()
    truth = json.loads((folder / "session" / "truth.json").read_text())
    r = namespace["result"]
    assert np.all(np.abs(r.tip - truth["tip"]) < 4 * r.tip_std)
    assert len(namespace["run"].points) >= 1


def test_the_library_gives_the_command_lines_tip(folder, capsys):
    s = folder / "session"
    out = folder / "cli.json"
    args = ["calibrate", "--camera", str(s / "camera.yaml"), "--target", str(s / "target.yaml"),
            "--observations", str(s), "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    cli = json.loads(out.read_text())
    camera = lightpen.load_camera(s / "camera.yaml")
    target = lightpen.load_target(s / "target.yaml")
    assert target.led_diameter_mm is not None  # the perspective correction is in play
    r = lightpen.calibrate_session(camera, target, s)
    np.testing.assert_allclose(r.tip, cli["tip"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(r.tip_std, cli["tip_std"], rtol=1e-9)


def test_the_readmes_python_block_runs(folder, capsys):
    (code,) = _api_blocks(ROOT / "README.md")
    here = os.getcwd()
    os.chdir(folder)
    try:
        namespace: dict = {}
        exec(compile(code, "README.md", "exec"), namespace)
    finally:
        os.chdir(here)
    assert np.all(np.isfinite(namespace["result"].tip))


def test_the_public_names():
    for name in lightpen.__all__:
        assert getattr(lightpen, name) is not None
    with pytest.raises(AttributeError):
        lightpen.no_such_name  # noqa: B018


def test_the_cli_the_api_and_the_console_write_the_same_files(tmp_path, capsys):
    """One workflow (lightpen.workflows) behind the three entry points: byte-equal files."""
    from lightpen.serve import Console

    sim = tmp_path / "sim"
    assert main(["simulate", "--preset", "paper-experiment", "--seed", "4", "--out", str(sim)]) == 0
    s = tmp_path / "session"  # the session without its truth.json: the console has none
    s.mkdir()
    for name in ("camera.yaml", "target.yaml", "observations.json"):
        (s / name).write_bytes((sim / name).read_bytes())
    names = {"result": "calibration.json", "target": "calibrated-target.yaml",
             "report": "calibration-report.html"}  # fmt: skip
    cli, api = tmp_path / "cli", tmp_path / "api"
    cli.mkdir(), api.mkdir()
    args = ["calibrate", "--camera", str(s / "camera.yaml"), "--target", str(s / "target.yaml"),
            "--observations", str(s / "observations.json"), "--out", str(cli / names["result"]),
            "--write-target", str(cli / names["target"]),
            "--report", str(cli / names["report"])]  # fmt: skip
    assert main(args) == 0
    camera = lightpen.load_camera(s / "camera.yaml")
    target = lightpen.load_target(s / "target.yaml")
    lightpen.calibrate_session(
        camera, target, s / "observations.json", out=api / names["result"],
        write_target=api / names["target"], report=api / names["report"],
    )  # fmt: skip
    console = Console(camera, target, [], None, None, str(tmp_path / "console"))
    frames = lightpen.load_observations(s / "observations.json", target.n_leds)
    console._cmd_calibrated(console._calibrate_files(frames, target))  # "Calibrate now"
    assert console.calibration["status"] == "done"
    console.download("report")  # written on a thread of its own: wait for it
    for name in names.values():
        want = (cli / name).read_bytes()
        assert len(want) > 100
        assert (api / name).read_bytes() == want, name
        assert (tmp_path / "console" / name).read_bytes() == want, name
    obs = json.loads((tmp_path / "console" / "pivot-observations.json").read_text())
    assert obs["frames"] == json.loads((s / "observations.json").read_text())["frames"]


def test_the_api_reference_documents_every_public_name():
    text = (ROOT / "docs" / "api.rst").read_text(encoding="utf-8")
    entries = set(re.findall(r"^   (\w+)$", text, flags=re.M))
    assert entries == set(lightpen.__all__) - {"__version__"}


def test_the_cli_reference_is_the_parsers(monkeypatch):
    """docs/cli.md is generated from build_parser() at every docs build (docs/_ext): every
    command's --help, as the parser prints it."""
    import importlib.util

    from lightpen.cli import COMMANDS, build_parser

    spec = importlib.util.spec_from_file_location(
        "cli_reference", ROOT / "docs" / "_ext" / "cli_reference.py"
    )
    assert spec is not None and spec.loader is not None
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    text = gen.page()
    assert "cli_reference" in (ROOT / "docs" / "conf.py").read_text()
    monkeypatch.setenv("COLUMNS", "100")
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert set(sub.choices) == set(COMMANDS)
    assert parser.format_help() in text
    for name, p in sub.choices.items():
        assert f"## lightpen {name}\n" in text and p.format_help() in text, name
        assert any(a.option_strings == ["-h", "--help"] for a in p._actions), name  # in full


def test_the_names_that_moved_still_work_with_a_warning():
    from lightpen.calibrate import calibrate_target
    from lightpen.measuring.tip import tip_in_camera

    assert "calibrate_target" not in lightpen.__all__ and "tip_in_camera" not in lightpen.__all__
    with pytest.warns(DeprecationWarning, match="lightpen.calibrate.calibrate_target"):
        assert lightpen.calibrate_target is calibrate_target
    with pytest.warns(DeprecationWarning, match="lightpen.measuring.tip.tip_in_camera"):
        assert lightpen.tip_in_camera is tip_in_camera
    assert lightpen.calibrate_tip is lightpen.calibrate.calibrate  # the method dispatcher
