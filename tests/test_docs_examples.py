"""The docstrings' examples run as doctests, the API reference's among them (issue 26).

The reference (docs/api.rst) documents every name of ``lightpen.__all__`` from its docstring.
Every example of every module of the package runs here, none skipped, in a folder as its text
says: ``session/`` written by ``lightpen simulate --preset paper-experiment --images --out
session`` and ``run/`` by ``lightpen simulate --measure square --out run``. The examples compare
with the simulator's truth where they show a measured number.
"""

from __future__ import annotations

import doctest
import importlib
import inspect
from pathlib import Path

import pytest

import lightpen
from lightpen.cli import main

# the public names whose reference shows an example (the list may only grow)
WITH_EXAMPLES = {
    "load_camera", "load_target", "load_observations", "read_points_csv", "detect_images",
    "calibrate_session", "calibrate_layout", "calibrate_tip", "robust_pivot", "measure_run",
    "load_tip_covariance", "plan_session", "load_poses", "read_poses", "save_camera",
    "save_target", "save_observations",
}  # fmt: skip
FLAGS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE


def _examples(name: str) -> list[doctest.DocTest]:
    obj = getattr(lightpen, name)
    finder = doctest.DocTestFinder(recurse=inspect.isclass(obj), exclude_empty=True)
    module = inspect.getmodule(obj)
    return [t for t in finder.find(obj, name, module=module, globs={}) if t.examples]


PKG = Path(lightpen.__file__).parent
# every module with an example in a docstring (the API reference's and any other)
MODULES = sorted(
    "lightpen." + ".".join(p.relative_to(PKG).with_suffix("").parts).removesuffix(".__init__")
    for p in PKG.rglob("*.py")
    if ">>> " in p.read_text(encoding="utf-8")
)


def _module_examples(name: str) -> list[doctest.DocTest]:
    module = importlib.import_module(name)
    return [t for t in doctest.DocTestFinder(exclude_empty=True).find(module) if t.examples]


def test_the_names_with_examples():
    have = {name for name in lightpen.__all__ if name != "__version__" and _examples(name)}
    assert WITH_EXAMPLES <= have, sorted(WITH_EXAMPLES - have)
    found = {(t.filename, t.lineno) for m in MODULES for t in _module_examples(m)}
    for name in WITH_EXAMPLES:  # each is run below, with its module's examples
        assert all((t.filename, t.lineno) in found for t in _examples(name)), name


def test_no_example_is_skipped():
    skipped = [
        f"{t.name}: {ex.source.strip()}"
        for m in MODULES
        for t in _module_examples(m)
        for ex in t.examples
        if ex.options.get(doctest.SKIP)
    ]
    assert not skipped, skipped


@pytest.fixture(scope="module")
def folder(tmp_path_factory, rendered_session):
    d = tmp_path_factory.mktemp("examples")
    (d / "session").symlink_to(rendered_session, target_is_directory=True)
    assert main(["simulate", "--measure", "square", "--out", str(d / "run")]) == 0
    return d


@pytest.mark.parametrize("module", MODULES)
def test_the_examples_run(module, folder, monkeypatch):
    monkeypatch.chdir(folder)
    runner, report = doctest.DocTestRunner(optionflags=FLAGS), []
    for test in _module_examples(module):
        runner.run(test, out=report.append)
    assert runner.failures == 0 and runner.tries > 0, "".join(report)
