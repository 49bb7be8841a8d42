"""The test suite's cost, test by test, in CPU seconds: configurations side by side in one run.

On a shared machine wall times swing with the load; the CPU time a test's process (and the
processes it waits for) spends on it does much less. Each configuration runs ``python -m pytest
ARGS`` (the default: the README's command, the fast set) with an empty ``NUMBA_CACHE_DIR`` (a
fresh clone) and this module loaded as a plugin in every test process: it records each test's
CPU seconds (``resource.getrusage`` of the process and its waited-for children, setup to
teardown: a session fixture's cost goes to the first test that asks for it) and when the test
ended after the session started (wall). Printed per configuration: pytest's summary line, the
wall time, the CPU seconds of the whole run (every process pytest waited for), the sum over
tests, the tests finished by 15, 30, 60 and 120 s and by when half and 90 % of them had (how
soon ``pytest -x`` reaches a failing test), the load before and after; then the costliest tests
and modules with each configuration's CPU seconds side by side.

Run: ``.venv/bin/python -P benchmarks/suite_cpu.py [--config NAME=ENV ...] [--top 30]
[-- PYTEST ARGS]``, e.g. ``--config jit=LIGHTPEN_JIT=compile --config plain=LIGHTPEN_JIT=off``
(a configuration: a name, ``=``, then space-separated ``VAR=value`` settings, or none, and
``@DIR`` to run in another checkout, e.g. a ``git worktree add --detach DIR main``, with this
Python and its installed lightpen: the tests and their order of that checkout, this library).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections import defaultdict

import pytest

_OUT = "SUITE_CPU_OUT"


def _cpu() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


_START = float(os.environ.get("SUITE_CPU_START", time.time()))


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """(The plugin, in each test process.) One JSON line per test: its CPU seconds, its end."""
    folder = os.environ.get(_OUT)
    c0 = _cpu()
    yield
    if folder:
        line = {"test": item.nodeid, "cpu": _cpu() - c0, "end": time.time() - _START}
        worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
        with open(os.path.join(folder, f"{worker}.jsonl"), "a", encoding="utf-8") as f:
            f.write(json.dumps(line) + "\n")


def _parse_config(text: str) -> tuple[str, dict[str, str], str | None]:
    name, _, rest = text.partition("=")
    words = rest.split()
    where = [w[1:] for w in words if w.startswith("@")]
    env = dict(w.split("=", 1) for w in words if not w.startswith("@"))
    return name, env, where[0] if where else None


def _run(name: str, env_changes: dict[str, str], where: str | None, args: list[str]) -> dict:
    here = os.path.dirname(os.path.abspath(__file__))
    with tempfile.TemporaryDirectory(prefix="suite-cpu-") as tmp:
        out = os.path.join(tmp, "tests")
        os.makedirs(out)
        start = time.time()
        env = dict(os.environ, NUMBA_CACHE_DIR=os.path.join(tmp, "numba"), **env_changes)
        env[_OUT], env["SUITE_CPU_START"] = out, repr(start)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (here, env.get("PYTHONPATH")) if p)
        load0, c0 = os.getloadavg(), _cpu()
        done = subprocess.run(
            [sys.executable, "-m", "pytest", "-p", "suite_cpu", "-p", "no:cacheprovider", *args],
            env=env,
            cwd=where,
            capture_output=True,
            text=True,
        )
        wall, cpu, load1 = time.time() - start, _cpu() - c0, os.getloadavg()
        tests: dict[str, dict] = {}
        for file in os.listdir(out):
            with open(os.path.join(out, file), encoding="utf-8") as f:
                for line in f:
                    row = json.loads(line)
                    tests[row["test"]] = row
    lines = [s for s in done.stdout.splitlines() if s.strip()]
    return {
        "name": name,
        "summary": lines[-1].strip("= ") if lines else done.stderr[-500:],
        "wall": wall,
        "cpu": cpu,
        "tests": tests,
        "load": (load0, load1),
        "status": done.returncode,
    }


def _report(runs: list[dict], top: int) -> None:
    for r in runs:
        ends = sorted(t["end"] for t in r["tests"].values())
        by = " ".join(f"{s} s: {sum(e <= s for e in ends)}" for s in (15, 30, 60, 120))
        if ends:
            half, most = ends[len(ends) // 2], ends[int(0.9 * (len(ends) - 1))]
            by += f" (half by {half:.0f} s, 90 % by {most:.0f} s)"
        load = " -> ".join(" ".join(f"{v:.2f}" for v in lo) for lo in r["load"])
        print(f"[{r['name']}] {r['summary']} (exit {r['status']})")
        tests = sum(t["cpu"] for t in r["tests"].values())
        print(
            f"    wall {r['wall']:.1f} s, CPU {r['cpu']:.1f} s (tests {tests:.1f} s); "
            f"tests finished by {by}; load {load}"
        )
    names = [r["name"] for r in runs]
    key = runs[0]["tests"]
    head = " ".join(f"{n:>9}" for n in names)
    print(f"\ncostliest tests (CPU s, by [{names[0]}]):\n{head}  test")
    for test in sorted(key, key=lambda t: -key[t]["cpu"])[:top]:
        cells = " ".join(
            f"{r['tests'][test]['cpu']:9.1f}" if test in r["tests"] else f"{'-':>9}" for r in runs
        )
        print(f"{cells}  {test}")
    modules: list[dict[str, float]] = []
    for r in runs:
        sums: dict[str, float] = defaultdict(float)
        for test, row in r["tests"].items():
            sums[test.split("::")[0]] += row["cpu"]
        modules.append(sums)
    print(f"\ncostliest modules (CPU s):\n{head}  module")
    for module in sorted(modules[0], key=lambda m: -modules[0][m])[:top]:
        print(" ".join(f"{m.get(module, 0.0):9.1f}" for m in modules) + f"  {module}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", action="append", default=[], help="NAME=VAR=value ...")
    parser.add_argument("--top", type=int, default=30)
    parser.add_argument("pytest_args", nargs="*", help="after --: pytest's arguments")
    ns = parser.parse_args(argv)
    configs = [_parse_config(c) for c in ns.config] or [("default", {}, None)]
    runs = [_run(name, env, where, ns.pytest_args) for name, env, where in configs]
    _report(runs, ns.top)
    return 0


if __name__ == "__main__":
    sys.exit(main())
