"""Every import of the library looks up the layer table of docs/architecture.md, never down.

The table is read from the docs page itself (one source for the docs and the check). Every module
of ``src/lightpen`` must be in exactly one layer; every import (module-level or inside a function,
absolute or relative, ``from . import x`` and ``from .. import x`` included) must name a module of
the importer's layer or of one above it. The suite shows that the check catches what it claims:
it plants upward imports and a module without a layer in a copy of the package.
"""

from __future__ import annotations

import ast
import pathlib
import re
import shutil

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PKG = ROOT / "src" / "lightpen"
DOC = ROOT / "docs" / "architecture.md"
SIMULATING = {"cli/demo_command", "cli/simulate_command", "cli/simulate_fixture",
              "cli/reproduce_command", "cli/serve_command", "workflows/simulation"}  # fmt: skip


def layer_table(doc: pathlib.Path = DOC) -> list[list[str]]:
    """The rows of the "Layers" table, top first: each row's module names (``x/`` a package)."""
    section = doc.read_text(encoding="utf-8").split("## Layers", 1)[1].split("\n## ", 1)[0]
    rows = []
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) >= 2 and re.match(r"\d+\.", cells[0]):
            rows.append(re.findall(r"`([^`]+)`", cells[1]))
    return rows


def module_key(path: pathlib.Path, pkg: pathlib.Path) -> str:
    """``calibrate/ml/solver`` for its file; a package is its ``__init__``."""
    return path.relative_to(pkg).with_suffix("").as_posix()


def _is_module(pkg: pathlib.Path, parts: list[str]) -> str | None:
    """The key of the module or package ``parts`` names, or None if there is none."""
    p = pkg.joinpath(*parts)
    if parts and p.with_suffix(".py").is_file():
        return "/".join(parts)
    if (p / "__init__.py").is_file():
        return "/".join([*parts, "__init__"])
    return None


def imports(path: pathlib.Path, pkg: pathlib.Path) -> set[str]:
    """The modules of the package that a file imports, as keys; every import form resolved."""
    key = module_key(path, pkg)
    here = key.split("/")[:-1]  # the importer's package
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                if node.level - 1 > len(here):
                    raise AssertionError(f"{key}: import beyond the package")
                base = here[: len(here) - (node.level - 1)]
                mod = base + (node.module.split(".") if node.module else [])
            elif node.module and node.module.split(".")[0] == "lightpen":
                mod = node.module.split(".")[1:]
            else:
                continue
            for alias in node.names:  # `from .. import api`: a module, else a name in `..`
                found = _is_module(pkg, [*mod, alias.name]) or _is_module(pkg, mod)
                if found is None:
                    raise AssertionError(f"{key}: cannot resolve {'.'.join(mod)}")
                out.add(found)
        elif isinstance(node, ast.Import):
            for alias in node.names:
                parts = alias.name.split(".")
                if parts[0] == "lightpen":
                    found = _is_module(pkg, parts[1:])
                    if found is None:
                        raise AssertionError(f"{key}: cannot resolve {alias.name}")
                    out.add(found)
    return out


def _layer_of(key: str, rows: list[list[str]]) -> list[int]:
    return [
        i
        for i, names in enumerate(rows)
        for name in names
        if (name.endswith("/") and key.startswith(name)) or key == name
    ]


def check(pkg: pathlib.Path = PKG, doc: pathlib.Path = DOC) -> list[str]:
    """Every problem: a module in no layer or in two, an import of a lower layer."""
    rows = layer_table(doc)
    files = sorted(p for p in pkg.rglob("*.py") if "__pycache__" not in p.parts)
    layer, problems = {}, []
    for f in files:
        key = module_key(f, pkg)
        found = _layer_of(key, rows)
        if len(found) != 1:
            where = "no layer" if not found else f"layers {[i + 1 for i in found]}"
            problems.append(f"{key} is in {where} of {doc.name}")
        else:
            layer[key] = found[0]
    for f in files:
        key = module_key(f, pkg)
        for mod in sorted(imports(f, pkg)):
            if key in layer and mod in layer and layer[mod] > layer[key]:
                problems.append(
                    f"{key} (layer {layer[key] + 1}) imports {mod} (layer {layer[mod] + 1})"
                )
    return problems


def test_the_table_has_the_layers():
    rows = layer_table()
    assert len(rows) >= 10 and rows[0][0] == "__init__" and "cli/" in rows[-1]


def test_every_module_has_one_layer_and_imports_look_up():
    problems = check()
    assert not problems, "\n".join(problems)


def test_every_import_form_is_resolved():
    found = imports(PKG / "calibrate" / "ml" / "estimator.py", PKG)
    assert {"model/bundle", "calibrate/result"} <= found  # relative, with a module
    assert "__init__" in imports(PKG / "report" / "calibration_page.py", PKG)  # from .. import x
    assert "cli/__init__" in imports(PKG / "cli" / "demo_command.py", PKG)  # from . import x
    cli = imports(PKG / "cli" / "calibrate_command.py", PKG)
    assert "workflows/__init__" in cli  # a package: its __init__
    assert "detect/__init__" in cli  # inside a function (_detect_options)


# the examples, each an upward import the earlier test let through, and one absolute
PLANTS = [
    ("camera.py", "from .detect import spots", "camera (layer 2) imports detect/spots (layer 5)"),
    ("features/line.py", "from ..serve import console",
     "features/line (layer 6) imports serve/console (layer 10)"),
    ("report/html.py", "from ..serve import server",
     "report/html (layer 8) imports serve/server (layer 10)"),
    ("calibrate/two_step.py", "from .. import sessions",
     "calibrate/two_step (layer 4) imports sessions (layer 5)"),
    ("detect/pipeline.py", "from .. import api",
     "detect/pipeline (layer 5) imports api (layer 10)"),
    ("model/lm.py", "import lightpen.workflows.calibration",
     "model/lm (layer 3) imports workflows/calibration (layer 9)"),
]  # fmt: skip


@pytest.fixture(scope="module")
def copy(tmp_path_factory) -> pathlib.Path:
    dst = tmp_path_factory.mktemp("layers") / "lightpen"
    shutil.copytree(PKG, dst, ignore=shutil.ignore_patterns("__pycache__", "*.so"))
    return dst


@pytest.mark.parametrize(("file", "line", "says"), PLANTS)
def test_an_upward_import_planted_in_a_copy_fails_the_check(copy, file, line, says):
    path = copy / file
    before = path.read_text(encoding="utf-8")
    try:  # inside a function: imports there count as much as at the top
        path.write_text(before + f"\n\ndef _planted():\n    {line}\n", encoding="utf-8")
        problems = check(copy)
    finally:
        path.write_text(before, encoding="utf-8")
    assert problems == [says]


def test_a_module_without_a_layer_fails_the_check(copy):
    stray = copy / "stray.py"
    stray.write_text('"""A module no layer names."""\n', encoding="utf-8")
    try:
        problems = check(copy)
    finally:
        stray.unlink()
    assert problems == ["stray is in no layer of architecture.md"]


def test_only_the_simulator_and_the_simulating_commands_import_it():
    bad = [
        f"{module_key(f, PKG)} imports {m}"
        for f in sorted(PKG.rglob("*.py"))
        if not module_key(f, PKG).startswith("simulate/") and module_key(f, PKG) not in SIMULATING
        for m in imports(f, PKG)
        if m.startswith("simulate/")
    ]
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize(
    ("old", "new", "name"),
    [
        ("lightpen.protocol", "lightpen.session_poses", "PoseSpec"),
        ("lightpen.measuring.calibration", "lightpen.measuring.tip_covariance",
         "load_tip_covariance"),
    ],
)  # fmt: skip
def test_a_renamed_module_still_imports_with_a_warning(old, new, name):
    import importlib
    import sys

    new_module = importlib.import_module(new)
    sys.modules.pop(old, None)
    with pytest.warns(DeprecationWarning, match=new.replace(".", r"\.")):
        old_module = importlib.import_module(old)
    assert getattr(old_module, name) is getattr(new_module, name)
    bad = [
        f"{module_key(f, PKG)} imports {m}"
        for f in sorted(PKG.rglob("*.py"))
        for m in imports(f, PKG)
        if m == old.removeprefix("lightpen.").replace(".", "/")
    ]
    assert not bad, "the library imports the old name: " + ", ".join(bad)


def long_functions(pkg: pathlib.Path = PKG, limit: int = 100) -> list[str]:
    """Functions over ``limit`` lines, docstring excluded; compiled kernels (``@jit``, numba's
    ``@njit``) are exempt (their loops are the point)."""
    found = []
    for path in sorted(pkg.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                continue
            names = {ast.unparse(d).split("(")[0].split(".")[-1] for d in node.decorator_list}
            if names & {"jit", "njit"}:
                continue
            first = node.body[0]
            doc = isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant)
            skip = first.end_lineno - first.lineno + 1 if doc else 0  # type: ignore[operator]
            lines = node.end_lineno - node.lineno + 1 - skip  # type: ignore[operator]
            if lines > limit:
                found.append(f"{module_key(path, pkg)}::{node.name} {lines} lines")
    return found


def test_no_function_is_over_100_lines():
    assert not long_functions(), long_functions()


def test_the_length_check_finds_a_long_function(tmp_path):
    copy = tmp_path / "lightpen"
    copy.mkdir()
    body = "".join(f"    x{i} = {i}\n" for i in range(101))
    (copy / "long.py").write_text(f'def f():\n    """Doc."""\n{body}\n\n@jit\ndef g():\n{body}')
    assert long_functions(copy) == ["long::f 102 lines"]
