"""The user documentation says what the code does (issue 26): README for users only, the same
first-run figures wherever they are quoted, every command and every documented option present,
the docs built with warnings as errors in CI."""

from __future__ import annotations

import re
from pathlib import Path

from lightpen.cli import COMMANDS

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")
GETTING_STARTED = (ROOT / "docs" / "getting-started.md").read_text(encoding="utf-8")

# phrases of a lab notebook (the README had 84 lines of development history)
HISTORY = ["the code before", "today", "used to", "previously", "no longer", "was fixed",
           "we tried", "old vs new", "before this change", "issue "]  # fmt: skip


def test_the_readme_is_user_documentation():
    lines = README.splitlines()
    assert len(lines) <= 450
    low = README.lower()
    assert not [h for h in HISTORY if h in low], [h for h in HISTORY if h in low]
    for heading in ("## Install and first run", "## A day with lightpen", "## Documentation"):
        assert heading in README, heading
    assert (ROOT / "CHANGELOG.md").stat().st_size > 1000


def _paragraph_after_install(text: str) -> str:
    demo = "python3 -m venv .venv && .venv/bin/pip install -q -e . && .venv/bin/lightpen demo"
    block = f"```sh\n{demo}\n```\n"
    assert block in text
    return text.split(block, 1)[1].split("\n\n", 1)[0]


def test_the_first_run_reads_the_same_in_the_readme_and_the_docs():
    """The first-run times were quoted differently in three places."""
    readme = _paragraph_after_install(README)
    assert readme == _paragraph_after_install(GETTING_STARTED)
    assert "first run" in readme and "docs/benchmarks/speed.md" in readme
    speed = (ROOT / "docs" / "benchmarks" / "speed.md").read_text(encoding="utf-8")
    for figure in re.findall(r"(\d+\.\d+) s", readme):  # each figure from the benchmark's page
        assert f"| {figure} |" in speed, figure


def test_the_readme_names_every_command_and_colour_convert():
    table = README.split("## The commands", 1)[1].split("\n## ", 1)[0]
    missing = [c for c in COMMANDS if f"`lightpen {c}" not in table]
    assert not missing, missing
    assert "--colour convert" in table


def test_the_day_block_has_no_shell_syntax():
    """tests/test_cli.py runs the README's day block command by command in this process: the
    same as the shell only while the block has nothing but commands, comments and line
    continuations (no variables, globs, pipes, redirections or command lists)."""
    block = README.split("## A day with lightpen", 1)[1].split("```sh\n", 1)[1].split("```", 1)[0]
    code = "\n".join(ln for ln in block.splitlines() if not ln.lstrip().startswith("#"))
    assert not re.search(r"[$*?|<>;&`~]", code), code


def test_ci_builds_the_docs_with_warnings_as_errors():
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    assert "sphinx-build -W --keep-going" in ci and "-b html docs docs/_build/html" in ci
    extra = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    assert re.search(r'^docs = \[.*"sphinx', extra, flags=re.M)


def _resolve(dotted: str):
    import importlib

    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        for attr in parts[i:]:
            obj = getattr(obj, attr)
        return obj
    raise ImportError(dotted)


def test_every_name_the_docs_give_exists():
    """A rename leaves no page naming what is gone (old names still import, with a warning)."""
    import warnings

    pages = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md")), ROOT / "docs" / "api.rst"]
    names = set()
    for page in pages:
        if "_build" not in page.parts:
            names |= set(re.findall(r"`(lightpen(?:\.\w+)+)", page.read_text(encoding="utf-8")))
    assert len(names) > 30
    missing = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        for name in sorted(names):
            try:
                _resolve(name)
            except (ImportError, AttributeError):
                missing.append(name)
    assert not missing, missing
