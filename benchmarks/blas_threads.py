"""NumPy's BLAS threads on the library's small matrices: its default threads against one, side by
side in one run, in CPU and wall seconds per call.

The test suite runs one process per core (pytest-xdist); each process's BLAS (OpenBLAS, one
thread per core by default) then shares the same cores with the other's, and its threads spin
waiting for each other. ``tests/conftest.py`` sets ``OPENBLAS_NUM_THREADS=1`` (and the like) for
the test processes; this measures why. Each configuration runs in a fresh process (the threads
are fixed when NumPy is imported), ``--procs`` of them at once (2: as the test suite's two
workers), each timing ``np.linalg.eigh`` and ``np.linalg.pinv`` of symmetric matrices of the
sizes the fits meet (30 x 30: an uncertainty budget's inputs; 200 x 200: a many-frame fit).

Run: ``.venv/bin/python -P benchmarks/blas_threads.py [--repeat 20] [--procs 2]``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

_CHILD = """
import json, sys, time
import numpy as np
rng = np.random.default_rng(0)
out = {}
for n in (10, 30, 60, 200):
    A = rng.standard_normal((n, n))
    A = A @ A.T + n * np.eye(n)
    pinv = lambda a: np.linalg.pinv(a, hermitian=True)
    for name, f in (("eigh", np.linalg.eigh), ("pinv", pinv)):
        f(A)
        t, c = time.perf_counter(), time.process_time()
        for _ in range(int(sys.argv[1])):
            f(A)
        k = int(sys.argv[1])
        out[f"{name} {n}"] = ((time.perf_counter() - t) / k, (time.process_time() - c) / k)
print(json.dumps(out))
"""

_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def _run(threads: str | None, repeat: int, procs: int) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in _VARS}
    if threads is not None:
        env.update({k: threads for k in _VARS})
    cmd = [sys.executable, "-c", _CHILD, str(repeat)]
    runs = [subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, text=True) for _ in range(procs)]
    results = [json.loads(p.communicate()[0]) for p in runs]
    return {k: tuple(sum(r[k][i] for r in results) / procs for i in (0, 1)) for k in results[0]}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=20)
    parser.add_argument("--procs", type=int, default=2)
    ns = parser.parse_args(argv)
    load0 = os.getloadavg()
    default = _run(None, ns.repeat, ns.procs)
    one = _run("1", ns.repeat, ns.procs)
    load1 = os.getloadavg()
    print(f"{ns.procs} processes at once, {ns.repeat} calls each; per call, ms")
    print(f"{'':10} {'default CPU':>12} {'1 thread CPU':>13} {'ratio':>6} "
          f"{'default wall':>13} {'1 thread wall':>14}")  # fmt: skip
    for key, (wall, cpu) in default.items():
        w1, c1 = one[key]
        print(f"{key:10} {1e3 * cpu:12.2f} {1e3 * c1:13.2f} {cpu / c1:6.1f} "
              f"{1e3 * wall:13.2f} {1e3 * w1:14.2f}")  # fmt: skip
    load = " -> ".join(" ".join(f"{v:.2f}" for v in lo) for lo in (load0, load1))
    print(f"load (1, 5, 15 min) {load}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
