"""How soon after its calibration the live console has written the calibration report.

A real console (:class:`lightpen.serve.Console`, no server) in calibrate mode is fed the
simulated pen's pivot frames (a real pen, full-size frames rendered as fast as they can be)
until its session holds ``--frames`` frames; then it is told to calibrate, as the page's
button does. Printed: the seconds from the calibration's result (its state turning ``done``)
to the report being on disk (the console writes it in the background, with the other files),
side by side with :func:`lightpen.workflows.write_report` writing the same report
of the same frames alone in this process. Issue 25's target: within 5 s for 300 frames.

    .venv/bin/python -P benchmarks/console_report.py [--frames 300]
"""

from __future__ import annotations

import os

os.environ.setdefault("LIGHTPEN_JIT", "compile")  # the compiled detection loops

import argparse  # noqa: E402
import shutil  # noqa: E402
import tempfile  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402

from lightpen.serve import Console, ConsoleOptions  # noqa: E402
from lightpen.simulate.pen import SimulatedPen  # noqa: E402
from lightpen.simulate.render import RenderOptions  # noqa: E402
from lightpen.workflows import write_report  # noqa: E402


def _load() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def _until(test, timeout: float, step: float = 0.005) -> float:
    """Poll ``test`` until true; the perf_counter time it first was."""
    end = time.monotonic() + timeout
    while not test():
        if time.monotonic() > end:
            raise TimeoutError("timed out")
        time.sleep(step)
    return time.perf_counter()


class _Console(Console):
    """The console, keeping what its report was written from."""

    report_args: tuple | None = None

    def _report_job(self, report) -> None:
        self.report_args = report
        super()._report_job(report)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=300, help="frames in the pivot session")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    folder = tempfile.mkdtemp(prefix="lightpen-console-report-")
    try:
        pen = SimulatedPen(
            rate_hz=10.0, realtime=False, max_frames=20 * args.frames, seed=args.seed,
            mode="pivot", render=RenderOptions(supersample=2),
        )  # fmt: skip
        scene = pen.scene
        options = ConsoleOptions(
            mode="calibrate", estimate_every=10**6, max_session_frames=args.frames
        )
        console = _Console(scene.camera, scene.target, pen, options, None, folder)
        engine = threading.Thread(target=console.run, kwargs={"linger": True})
        t0 = time.perf_counter()
        engine.start()
        try:
            _until(lambda: len(console.session) >= args.frames or console.source_ended, 3600)
            pen.close()
            frames = len(console.session)
            print(
                f"{frames} pivot frames taken in {time.perf_counter() - t0:.0f} s; load {_load()}"
            )
            console.calibrate()
            done = _until(
                lambda: console.calibration.get("status") not in (None, "idle", "running"), 600
            )
            status = console.calibration.get("status")
            if status != "done":
                print(f"calibration {status}: {console.calibration.get('error')}")
                return 1
            written = _until(lambda: console.report_written is not None, 600)
            report = console.report_written
        finally:
            console.stop()
            engine.join(60)
        in_console = written - done
        # The same report, of the same frames, written alone.
        path, cal = console.report_args
        t = time.perf_counter()
        write_report(cal, scene.camera, os.path.join(folder, "alone.html"))
        alone = time.perf_counter() - t
        print(
            f"console: report of {frames} frames on disk {in_console:.2f} s after the calibration "
            f"(target 5 s); the same report written alone {alone:.2f} s "
            f"(console / alone {in_console / alone:.2f}); {os.path.getsize(report) / 1e6:.1f} MB; "
            f"load {_load()}"
        )
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
