"""The Python API reference's examples run as doctests (issue 26).

The reference (docs/api.rst) documents every name of ``lightpen.__all__`` from its docstring.
Every example there runs here, none skipped, in a folder as its text says: ``session/`` written
by ``lightpen simulate --preset paper-experiment --images --out session`` and ``run/`` by
``lightpen simulate --measure square --out run``. The examples compare with the simulator's
truth where they show a measured number.
"""

from __future__ import annotations

import doctest
import inspect

import pytest

import lightpen
from lightpen.cli import main

# the public names whose reference shows an example (the list may only grow)
WITH_EXAMPLES = {
    "load_camera", "load_target", "load_observations", "read_points_csv", "detect_images",
    "calibrate_session", "calibrate_layout", "calibrate_tip", "robust_pivot", "measure_run",
    "load_tip_covariance",
}  # fmt: skip
FLAGS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE


def _examples(name: str) -> list[doctest.DocTest]:
    obj = getattr(lightpen, name)
    finder = doctest.DocTestFinder(recurse=inspect.isclass(obj), exclude_empty=True)
    module = inspect.getmodule(obj)
    return [t for t in finder.find(obj, name, module=module, globs={}) if t.examples]


PUBLIC = [n for n in lightpen.__all__ if n != "__version__"]
FOUND = {name: _examples(name) for name in PUBLIC}


def test_the_names_with_examples():
    have = {name for name, tests in FOUND.items() if tests}
    assert WITH_EXAMPLES <= have, sorted(WITH_EXAMPLES - have)


def test_no_example_is_skipped():
    skipped = [
        f"{t.name}: {ex.source.strip()}"
        for tests in FOUND.values()
        for t in tests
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


@pytest.mark.parametrize("name", sorted(n for n, tests in FOUND.items() if tests))
def test_the_example_runs(name, folder, monkeypatch):
    monkeypatch.chdir(folder)
    runner, report = doctest.DocTestRunner(optionflags=FLAGS), []
    for test in FOUND[name]:
        runner.run(test, out=report.append)
    assert runner.failures == 0 and runner.tries > 0, "".join(report)
