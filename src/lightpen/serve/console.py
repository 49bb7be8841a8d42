"""The console's engine: a measuring run on a live source, with a state for the page.

:class:`Console` runs in a thread of its own (:meth:`Console.run`): it takes each frame from the
source, detects and measures it (:func:`lightpen.measuring.measure_source_frame`), feeds the
still-window averager (:class:`lightpen.measuring.StillAverager`) in ``measure`` mode or the
pivot session (:class:`PivotSession`) in ``calibrate`` mode, writes every measured frame and
point through :class:`lightpen.measuring.RunFiles` as it comes (the files ``lightpen measure``
writes), and hands a snapshot of its state to ``publish`` after every frame.

Commands from the page (:meth:`Console.take`, :meth:`Console.set_mode`, :meth:`Console.calibrate`,
:meth:`Console.reset_session`) are queued and carried out between two frames, so the averager and
the session are only ever touched by the engine's thread. The calibration itself (and the
guidance's estimates during the session) runs on a worker thread so frames keep coming.

The library never prints: what the console has to say is in the state (``message``, and the
calibration's ``status``).
"""

from __future__ import annotations

import base64
import os
import queue
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..calibrate import calibrate
from ..calibrate.layout import LayoutOptions
from ..camera import Camera
from ..detect import DetectOptions, FrameDetector, _jit
from ..errors import InputError, LightpenError
from ..fileio import to_jsonable
from ..measuring import RunFiles, StillAverager, StillConfig, measure_source_frame
from ..observations import Frame
from ..planning import plan_poses
from ..session_poses import PoseSpec, pose_angles_deg
from ..target import Target
from ..workflows import CalibrationFiles, calibrate_frames, write_calibration, write_report

__all__ = ["ConsoleOptions", "Console", "PivotSession", "CALIBRATION_FILES"]

REPORT_WAIT_S = 10.0  # how long the console's end waits for a calibration report being written

CALIBRATION_FILES = {
    "result": "calibration.json",
    "target": "calibrated-target.yaml",
    "report": "calibration-report.html",
    "observations": "pivot-observations.json",
}


@dataclass(frozen=True)
class ConsoleOptions:
    """How the console measures, calibrates and shows.

    Parameters
    ----------
    still : StillConfig
        How frames become points.
    sigma_px : float, optional
        Known image noise; default fitted per frame.
    tip_cov : ndarray of shape (3, 3), optional
        Covariance of the calibrated tip, added to every frame and point.
    led_diameter_mm : float, optional
        Perspective correction of the LED centres (None: none).
    prefix : str
        Points are named PREFIX1, PREFIX2, ...
    first_index : int
    preview_width : int
        Width of the frame shown on the page, px (the frame is downscaled to it).
    preview_hz : float
        Most frame images a second sent to the page (the state goes with every frame).
    jpeg_quality : int
    calibration_std_mm : float
        Requested precision of the calibrated tip: the session is done when the estimate's std
        is at most this on every axis.
    min_step_deg : float
        A frame joins the pivot session if its rotation differs from the last one taken by at
        least this much (a still pen adds no new pose, only more of the same).
    max_session_frames : int
    estimate_every : int
        Re-estimate the tip (and the guidance) after this many new session frames (or a tenth
        of the session, if more).
    suggestions : int
        Poses suggested next.
    truth_tip : ndarray of shape (3,), optional
        The true tip (a simulation), shown beside the estimate.
    track : bool
        Detection's tracking mode (search only near the last frame's LEDs). Off by default:
        the whole frame is searched (6-7 ms for a 2048 x 2560 frame instead of 3), so that the
        page marks every spot detection saw, the lights that are not LEDs among them.
    mode : str
        The mode at the start: ``measure`` or ``calibrate`` (e.g. for a folder of pivot
        images, which the console reads at once).
    refine_target : bool
        The final calibration also refines the LED layout
        (:func:`lightpen.calibrate.layout.calibrate_target`); the calibrated target file then
        carries the refined layout with its ``led_std``.
    """

    still: StillConfig = field(default_factory=StillConfig)
    sigma_px: float | None = None
    tip_cov: np.ndarray | None = None
    led_diameter_mm: float | None = None
    prefix: str = "p"
    first_index: int = 1
    preview_width: int = 512
    preview_hz: float = 10.0
    jpeg_quality: int = 80
    calibration_std_mm: float = 0.05
    min_step_deg: float = 2.0
    max_session_frames: int = 300
    estimate_every: int = 4
    suggestions: int = 3
    truth_tip: np.ndarray | None = None
    refine_target: bool = False
    track: bool = False
    mode: str = "measure"


def _vec(v, digits: int = 4):
    """A vector for JSON: rounded numbers, None for non-finite entries."""
    if v is None:
        return None
    return [round(float(x), digits) if np.isfinite(x) else None for x in np.asarray(v, float)]


def _num(x, digits: int = 4):
    return None if x is None or not np.isfinite(x) else round(float(x), digits)


class PivotSession:
    """The frames of a pivot session collected live, and what they are worth.

    Parameters
    ----------
    min_step_deg : float
    max_frames : int
    """

    def __init__(self, min_step_deg: float = 2.0, max_frames: int = 300):
        self.min_step = np.deg2rad(min_step_deg)
        self.max_frames = int(max_frames)
        self.frames: list[Frame] = []
        self.rotations: list[np.ndarray] = []
        self.tips: list[np.ndarray] = []  # tip in the camera frame with the current target
        self.sigmas: list[float] = []
        self.offered = 0

    def __len__(self) -> int:
        return len(self.frames)

    def offer(self, name: str, points: np.ndarray, R: np.ndarray, tip, sigma_px: float) -> bool:
        """Take a measured frame into the session if it adds a new pose; True if taken."""
        self.offered += 1
        if len(self.frames) >= self.max_frames:
            return False
        if self.rotations:
            c = (np.trace(self.rotations[-1].T @ R) - 1.0) / 2.0
            if np.arccos(np.clip(c, -1.0, 1.0)) < self.min_step:
                return False
        self.frames.append(Frame(name, np.asarray(points, float).copy()))
        self.rotations.append(np.asarray(R, float))
        self.tips.append(np.asarray(tip, float))
        self.sigmas.append(float(sigma_px))
        return True

    def poses(self) -> tuple:
        """The frames' (gamma, beta) as PoseSpec (the simulator's angle convention)."""
        return tuple(PoseSpec(None, *pose_angles_deg(R)) for R in self.rotations)

    def pivot_guess(self) -> np.ndarray:
        return np.median(np.array(self.tips), axis=0)

    def sigma_guess(self) -> float:
        s = np.array(self.sigmas)
        s = s[np.isfinite(s) & (s > 0)]
        return float(np.median(s)) if len(s) else 0.05


def _estimate(camera: Camera, target: Target, frames, poses, pivot, sigma, options) -> dict:
    """The tip estimate, its bound and the guidance for a session so far (worker thread)."""
    out: dict = {"frames": len(frames), "estimate": None, "error": None}
    tip, crlb_std = target.tip, None
    if len(frames) >= 3:
        try:
            r = calibrate("ml", camera, target, frames)
            crlb_std = getattr(r.details, "crlb_tip_std", None)
            out["estimate"] = {
                "tip": _vec(np.where(r.observable, r.tip, np.nan)),
                "tip_std": _vec(np.where(r.observable, r.tip_std, np.nan)),
                "pivot": _vec(r.pivot, 3),
                "rms_px": _num(r.rms_px),
                "frames_used": len(r.frames_used),
                "frames_rejected": len(r.frames_rejected),
                "warnings": list(r.warnings),
            }
            if np.all(r.observable):
                tip, pivot = r.tip, r.pivot
                sigma = float(getattr(r.details, "sigma_px", sigma) or sigma)
        except LightpenError as exc:
            out["error"] = exc.message
    else:
        out["error"] = "a session needs at least 3 frames"
    plan = plan_poses(
        camera, target, poses, pivot=pivot, sigma_px=max(sigma, 1e-3), tip=tip,
        suggest=options.suggestions,
    )  # fmt: skip
    bound = crlb_std if crlb_std is not None else plan.tip_std
    if crlb_std is not None:
        bound = np.where(np.isfinite(plan.tip_std), crlb_std, np.inf)
    out["bound_std"] = _vec(bound)
    # A warning the estimate gives too (the same subject before its colon, as "z of the tip is
    # not observable") is shown once: the estimate's, from the frames themselves.
    said = (
        set() if out["estimate"] is None else {w.split(":")[0] for w in out["estimate"]["warnings"]}
    )
    out["plan_warnings"] = [w for w in dict.fromkeys(plan.warnings) if w.split(":")[0] not in said]
    out["suggestions"] = [
        {"gamma_deg": round(s.pose.gamma_deg, 1), "beta_deg": round(s.pose.beta_deg, 1),
         "bound_after": _vec(s.tip_std)}
        for s in plan.suggestions
    ]  # fmt: skip
    est = out["estimate"]
    std = None if est is None else est["tip_std"]
    out["reached"] = bool(
        std is not None
        and all(s is not None for s in std)
        and max(std) <= options.calibration_std_mm
    )
    return out


class Console:
    """A live measuring run with a state for the page (module docstring).

    Parameters
    ----------
    camera : Camera
    target : Target
        The pen measured with (its tip calibrated); a calibration made in the console replaces
        it for the frames that follow.
    source : iterable of SourceFrame
        A frame source; ``set_mode("pivot" | "measure")`` is called on it when the console's
        mode changes, if it has one (the simulated pen does).
    options : ConsoleOptions, optional
    files : RunFiles, optional
        Where frames and points are written as they come (closed by :meth:`run` at its end).
    calibration_dir : str or PathLike, optional
        Folder for the calibration's files (created if missing); read once per calibration, so
        a PathLike can give each calibration a new folder.
    publish : callable, optional
        Called from the engine's thread after every frame as ``publish(console, seq, arrival)``;
        ``arrival`` is the ``time.perf_counter()`` at which the frame arrived.
    """

    def __init__(
        self,
        camera: Camera,
        target: Target,
        source,
        options: ConsoleOptions | None = None,
        files: RunFiles | None = None,
        calibration_dir: str | os.PathLike | None = None,
        publish=None,
    ):
        self.camera = camera
        self.target = target
        self.source = source
        self.options = options or ConsoleOptions()
        self.files = files
        self.calibration_dir = calibration_dir
        self.publish = publish
        self.tip_cov = self.options.tip_cov
        self._detector = self._make_detector()
        _jit.compile_soon()  # a first run's console switches to the compiled loops soon
        self._averager = StillAverager(
            self.options.still, self.tip_cov, self.options.prefix, self.options.first_index
        )
        self._commands: queue.Queue = queue.Queue()
        self._lock = threading.Lock()
        self._worker = _Worker()
        self._job: object | None = None  # the job submitted, until it reports
        self.mode = "measure"
        self.session = PivotSession(self.options.min_step_deg, self.options.max_session_frames)
        self.points: list = []
        self.frames_total = self.frames_measured = 0
        self.frames_dropped = 0  # live frames the engine could not keep up with
        self.seq = 0
        self.source_ended = False
        self.error: str | None = None
        self.message = "measuring: rest the tip on a point"
        self._last: tuple | None = None  # (item, outcome, detection) of the last frame
        self._arrivals: deque = deque(maxlen=30)
        self.latency_ms: dict[str, float | None] = {
            "processing": None,
            "pushed": None,
            "page": None,
        }
        self._jpeg: bytes | None = None
        self._jpeg_seq = -1
        self._jpeg_time = 0.0
        self._guidance: dict | None = None
        self._estimated_at = 0
        self._generation = 0
        self._skip_next = False
        self.calibration: dict = {"status": "idle"}
        self._downloads: dict[str, str] = {}
        # (path, result, target, frames) of a report not yet written
        self._report: tuple | None = None
        self._report_lock = threading.Lock()
        self.report_written: str | None = None  # the last report written, its path
        self._report_thread: threading.Thread | None = None
        self.stop_event = threading.Event()
        if self.options.mode != "measure":
            self.set_mode(self.options.mode)
            self._do_commands()
            self._skip_next = False

    def _make_detector(self) -> FrameDetector:
        options = DetectOptions(
            track=self.options.track,
            colour="convert",
            led_diameter_mm=self.options.led_diameter_mm,
        )
        return FrameDetector(self.target, self.camera, options)

    # -- commands (any thread) ---------------------------------------------------------------

    def take(self) -> None:
        """Close the open window into a point now (the page's "take point")."""
        self._commands.put(("take", None))

    def set_mode(self, mode: str | None) -> None:
        """``measure`` or ``calibrate``."""
        if mode not in ("measure", "calibrate"):
            raise InputError(f"unknown mode {mode!r}; known: measure, calibrate", "mode")
        self._commands.put(("mode", mode))

    def calibrate(self) -> None:
        """Calibrate the tip from the session so far (on the worker thread)."""
        self._commands.put(("calibrate", None))

    def reset_session(self) -> None:
        """Forget the pivot session's frames."""
        self._commands.put(("reset", None))

    def stop(self) -> None:
        self.stop_event.set()
        close = getattr(self.source, "close", None)
        if close is not None and getattr(self.source, "kind", "") == "simulated":
            close()  # wakes the simulated pen from its frame-rate sleep

    def download(self, key: str) -> str | None:
        """Path of a calibration file offered for download (a key of CALIBRATION_FILES).

        The HTML report is written in the background as soon as the calibration is done; asked
        for before that, this call waits for it.
        """
        with self._lock:
            path, report = self._downloads.get(key), self._report
        if key != "report" or path is None or report is None:
            return path
        self._write_report(report)
        return path

    def _report_job(self, report) -> None:
        try:
            self._write_report(report)
        except Exception as exc:  # a failing disk: said on the page, the console goes on
            with self._lock:
                self.message = f"the calibration report could not be written: {exc}"

    def _write_report(self, report: tuple) -> None:
        """Write the calibration's HTML report (once: the first caller writes it, the others
        wait for it)."""
        with self._report_lock:
            with self._lock:
                if self._report is not report:  # written already, or a newer calibration's
                    return
            path, cal = report
            write_report(cal, self.camera, path)  # the report of lightpen calibrate --report
            with self._lock:
                if self._report is report:
                    self._report = None
                    self.report_written = report[0]

    # -- the engine thread -------------------------------------------------------------------

    def run(self, linger: bool = False) -> None:
        """Take frames until the source ends or :meth:`stop`; closes the files at the end.

        Parameters
        ----------
        linger : bool
            After the source's last frame, go on carrying out commands (a calibration of the
            session so far, a mode switch) until :meth:`stop`, as a server does.
        """
        try:
            try:
                # A camera runs on its own: frames the engine has no time for are dropped. The
                # simulated pen renders each frame when asked, so it never runs ahead.
                live = (
                    getattr(self.source, "live", False)
                    and getattr(self.source, "kind", "") != "simulated"
                )
                frames = self._latest() if live else None
                for item, arrival in frames or ((f, time.perf_counter()) for f in self.source):
                    if self.stop_event.is_set():
                        break
                    self._do_commands()
                    self._frame(item, arrival)
            except LightpenError as exc:
                with self._lock:
                    self.error = exc.message
            self._do_commands()
            with self._lock:
                if self.mode == "measure":  # the open window, as measure does at the end
                    self._record(self._averager.finish())
                self.source_ended = True
                if not self.stop_event.is_set():
                    self.message = "the source has no more frames"
            self._published()
            while linger and not self.stop_event.wait(0.1):
                if not self._commands.empty():
                    self._do_commands()
                    self._published()
        finally:
            if self.files is not None:
                self.files.close()
            self._worker.shutdown()
            if self._report_thread is not None:
                # a few seconds for the report to be done; it is written whole or not at all
                # (atomically), so a process that exits meanwhile leaves no half page
                self._report_thread.join(REPORT_WAIT_S)
            self._published()

    def _latest(self):
        """A live source's frames with their arrival times, the newest first: a reader thread
        takes each frame from the source as it comes; a frame the engine has not taken when the
        next one arrives is dropped (counted in ``frames_dropped``), so above its capacity the
        console shows the camera's latest frame, never a growing backlog. Errors of the source
        are raised here, in the engine's thread."""
        slot: list = []  # [(item, arrival)] or [None] at the end, or [exception]
        ready = threading.Condition()

        def read() -> None:
            end: object = None
            try:
                for item in self.source:
                    arrival = time.perf_counter()
                    with ready:
                        if slot and slot[0] is not None:
                            self.frames_dropped += 1
                        slot[:] = [(item, arrival)]
                        ready.notify()
                    if self.stop_event.is_set():
                        break
            except Exception as exc:  # handed to the engine's thread
                end = exc
            with ready:
                slot.append(end if end is not None else None)
                ready.notify()

        reader = threading.Thread(target=read, name="lightpen-frames", daemon=True)
        reader.start()
        while True:
            with ready:
                while not slot:
                    ready.wait(0.1)
                    if self.stop_event.is_set():
                        return
                got = slot.pop(0)
            if got is None:
                return
            if isinstance(got, Exception):
                raise got
            yield got

    def _published(self) -> None:
        if self.publish is not None:
            self.publish(self, self.seq, time.perf_counter())

    def _do_commands(self) -> None:
        while True:
            try:
                what, arg = self._commands.get_nowait()
            except queue.Empty:
                return
            with self._lock:
                getattr(self, f"_cmd_{what}")(arg)

    def _cmd_take(self, _) -> None:
        if self.source_ended:
            self.message = "the source has no more frames: nothing to take"
            return
        if self.mode != "measure":
            self.message = "take point works in measure mode"
            return
        pts = self._averager.take()
        self._record(pts)
        if not pts:
            self.message = "no open window to take: rest the tip on a point"

    def _cmd_mode(self, mode: str) -> None:
        if mode == self.mode:
            return
        if self.mode == "measure":
            self._record(self._averager.finish())
        else:
            self._averager = StillAverager(
                self.options.still, self.tip_cov, self.options.prefix,
                self._averager.next_index,
            )  # fmt: skip
        self.mode = mode
        self._skip_next = True  # the frame in hand was taken before the switch
        set_source_mode = getattr(self.source, "set_mode", None)
        if set_source_mode is not None:
            set_source_mode("pivot" if mode == "calibrate" else "measure")
        self.message = (
            "calibrating: rest the tip in the cone and turn the pen as the page suggests"
            if mode == "calibrate"
            else "measuring: rest the tip on a point"
        )

    def _cmd_reset(self, _) -> None:
        self.session = PivotSession(self.options.min_step_deg, self.options.max_session_frames)
        self._generation += 1
        self._guidance = None
        self._estimated_at = 0
        self.calibration = {"status": "idle"}
        self.message = "pivot session cleared"

    def _cmd_calibrate(self, _) -> None:
        if self.calibration.get("status") == "running":
            return
        if len(self.session) < 3:
            self.message = "calibrate: the session needs at least 3 frames"
            return
        frames = list(self.session.frames)
        self.calibration = {"status": "running", "frames": len(frames)}
        self._worker.submit(self._calibrate_job, frames, self.target)

    def _cmd_calibrated(self, done: dict) -> None:
        self.calibration = done["state"]
        if done.get("target") is not None:
            self.target = done["target"]
            self.tip_cov = done["tip_cov"]
            self._detector = self._make_detector()
            self._averager = StillAverager(
                self.options.still, self.tip_cov, self.options.prefix,
                self._averager.next_index,
            )  # fmt: skip
            self._downloads = done["downloads"]
            self._report = done["report"]
            # written now, with the other files, on a thread of its own (the guidance's
            # estimates go on meanwhile); a download asked for before it is done waits for it
            self._report_thread = threading.Thread(
                target=self._report_job, args=(self._report,), name="lightpen-report", daemon=True
            )
            self._report_thread.start()
            self.message = "calibrated: the console now measures with the calibrated tip"
        else:
            self.message = f"calibration failed: {self.calibration.get('error')}"

    def _cmd_guidance(self, arg) -> None:
        generation, guidance = arg
        self._job = None
        if generation == self._generation:  # not of a session cleared since
            self._guidance = guidance

    def _record(self, points) -> None:
        for p in points:
            self.points.append(p)
            if self.files is not None:
                self.files.point(p)
            self.message = f"{p.name} taken ({p.n_frames} frames, {p.closed_by})"

    def _frame(self, item, arrival: float) -> None:
        outcome, detection = measure_source_frame(item, self._detector, self.options.sigma_px)
        with self._lock:
            self.frames_total += 1
            self.seq += 1
            self._arrivals.append(arrival)
            self._last = (item, outcome, detection)
            m = outcome.tip
            if m is not None:  # outcome.ok
                self.frames_measured += 1
                if self.files is not None:
                    self.files.frame(outcome)
                if self.mode == "measure":
                    self._record(self._averager.add(outcome.name, m))
                elif self._skip_next:
                    self._skip_next = False
                elif detection is not None:  # always, for a measured frame
                    self.session.offer(
                        outcome.name, detection.points, m.pose.R, m.tip_in_camera, m.sigma_px
                    )
                    self._maybe_estimate()
            self._preview(item, arrival)
            self.latency_ms["processing"] = round(1e3 * (time.perf_counter() - arrival), 2)
        if self.publish is not None:
            self.publish(self, self.seq, arrival)

    def _maybe_estimate(self) -> None:
        n = len(self.session)
        if self._job is not None or n == 0:
            return
        every = max(self.options.estimate_every, n // 10)  # a long session: less often
        if self._guidance is not None and n - self._estimated_at < every:
            return
        self._estimated_at = n
        s = self.session
        args = (self.camera, self.target, list(s.frames), s.poses(), s.pivot_guess(),
                s.sigma_guess(), self.options)  # fmt: skip
        self._job = self._worker.submit(self._estimate_job, self._generation, *args)

    def _estimate_job(self, generation: int, *args) -> None:
        try:
            g = _estimate(*args)
        except Exception as exc:  # the guidance must never stop the console
            g = {"frames": len(args[2]), "error": f"guidance failed: {exc}", "estimate": None}
        self._commands.put(("guidance", (generation, g)))

    def _calibrate_job(self, frames, target: Target) -> None:
        try:
            done = self._calibrate_files(frames, target)
        except Exception as exc:  # an InputError or a failing disk: said on the page
            msg = exc.message if isinstance(exc, InputError) else f"{type(exc).__name__}: {exc}"
            done = {"state": {"status": "failed", "error": msg, "frames": len(frames)}}
        self._commands.put(("calibrated", done))

    def _calibrate_files(self, frames, target: Target) -> dict:
        layout = LayoutOptions() if self.options.refine_target else None
        cal = calibrate_frames(self.camera, target, [frames], "ml", None, layout)
        result, calibrated = cal.result, cal.calibrated
        state = {
            "status": "done",
            "method": cal.method,
            "frames": len(frames),
            "tip": _vec(np.where(result.observable, result.tip, np.nan)),
            "tip_std": _vec(result.tip_std),
            "crlb_tip_std": _vec(getattr(result.details, "crlb_tip_std", None)),
            "rms_px": _num(result.rms_px),
            "frames_rejected": len(result.frames_rejected),
            "warnings": list(result.warnings),
        }
        if not cal.observable:
            missing = "/".join(a for a, ok in zip("xyz", result.observable) if not ok)
            state.update(status="failed", error=f"{missing} of the tip is not observable yet")
            return {"state": state}
        if self.calibration_dir is None:
            raise InputError("no folder for the calibration's files", "calibration_dir")
        folder = os.fspath(self.calibration_dir)  # a PathLike may name a new folder each time
        os.makedirs(folder, exist_ok=True)
        paths = {k: os.path.join(folder, name) for k, name in CALIBRATION_FILES.items()}
        files = CalibrationFiles(paths["result"], paths["target"], None, paths["observations"])
        write_calibration(cal, self.camera, files)  # the files of lightpen calibrate
        # The report's figures take seconds to render: only when it is first asked for.
        report = (paths["report"], cal)
        state["files"] = {k: os.path.basename(p) for k, p in paths.items()}
        state["folder"] = folder
        cov = 0.5 * (result.tip_cov + result.tip_cov.T)
        return {"state": state, "target": calibrated, "tip_cov": cov, "downloads": paths,
                "report": report}  # fmt: skip

    def _preview(self, item, arrival: float) -> None:
        if item.image is None:
            return
        if self._jpeg is not None and arrival - self._jpeg_time < 1.0 / self.options.preview_hz:
            return
        img = item.image
        if img.dtype != np.uint8:
            img = (img >> 8).astype(np.uint8)
        h, w = img.shape[:2]
        scale = min(1.0, self.options.preview_width / w)
        small = cv2.resize(img, (max(1, round(w * scale)), max(1, round(h * scale))),
                           interpolation=cv2.INTER_AREA)  # fmt: skip
        ok, buf = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, self.options.jpeg_quality])
        if ok:
            self._jpeg = buf.tobytes()
            self._jpeg_seq = self.seq
            self._jpeg_time = arrival

    # -- the state ---------------------------------------------------------------------------

    def jpeg(self) -> tuple[int, bytes | None]:
        """(frame number, JPEG bytes) of the last preview."""
        with self._lock:
            return self._jpeg_seq, self._jpeg

    def state(self, with_image: bool = False) -> dict:
        """Everything the page shows, as plain JSON values (see the README, "Live console")."""
        with self._lock:
            return self._state(with_image)

    def _fps(self) -> float | None:
        a = self._arrivals
        if len(a) < 2 or a[-1] <= a[0]:
            return None
        return round((len(a) - 1) / (a[-1] - a[0]), 2)

    def _state(self, with_image: bool) -> dict:
        _, outcome, _ = self._last if self._last else (None, None, None)
        tip = tip_std = None
        if outcome is not None and outcome.ok:
            tip, tip_std = _vec(outcome.tip.tip_in_camera), _vec(outcome.tip.std, 5)
        points = [
            {
                "name": p.name,
                "point": _vec(p.point),
                "std": _vec(p.std, 5),
                "frames": p.n_frames,
                "closed_by": p.closed_by,
            }
            for p in self.points
        ]
        distances = [
            {"from": a.name, "to": b.name, "mm": _num(np.linalg.norm(b.point - a.point))}
            for a, b in zip(self.points, self.points[1:])
        ]
        doc = {
            "format": "lightpen-console",
            "version": 1,
            "mode": self.mode,
            "frames": self.frames_total,
            "frames_measured": self.frames_measured,
            "frames_dropped": self.frames_dropped,
            "seq": self.seq,
            "tip": tip,
            "tip_std": tip_std,
            "still": self._still_state(outcome),
            "points": points,
            "distances": distances,
            "frame": self._frame_state(),
            "fps": self._fps(),
            "latency_ms": dict(self.latency_ms),
            "source": getattr(self.source, "description", "") or type(self.source).__name__,
            "source_ended": self.source_ended,
            "error": self.error,
            "message": self.message,
            "target": {"name": self.target.name, "tip": _vec(self.target.tip)},
            "truth_tip": _vec(self.options.truth_tip),
            "calibration": self._calibration_state(),
            "outputs": {
                "frames_csv": None if self.files is None else self.files.frames_path,
                "points_csv": None if self.files is None else self.files.points_path,
            },
        }
        if with_image and self._jpeg is not None:
            doc["image"] = {
                "seq": self._jpeg_seq,
                "jpeg": base64.b64encode(self._jpeg).decode("ascii"),
            }
        return to_jsonable(doc)

    def _frame_state(self) -> dict | None:
        """The last frame: its LEDs, spots and fit."""
        _, outcome, detection = self._last if self._last else (None, None, None)
        if outcome is None:
            return None
        frame = {
            "name": outcome.name,
            "seq": self.seq,
            "ok": outcome.ok,
            "reason": outcome.reason,
            "width": self.camera.width,
            "height": self.camera.height,
            "leds": None,
            "spots": [],
            "rms_px": None,
            "n_leds": None,
        }
        if outcome.ok:
            frame["rms_px"], frame["n_leds"] = _num(outcome.tip.rms_px), outcome.tip.n_leds
        if detection is not None:
            frame["leds"] = [
                _vec(p, 2) if np.all(np.isfinite(p)) else None for p in detection.points
            ]
            frame["spots"] = _spots(detection)
        return frame

    def _still_state(self, outcome) -> dict:
        """The still window of measure mode."""
        cfg = self.options.still
        ws = self._averager.state() if self.mode == "measure" else None
        if self.mode != "measure":
            still = {"state": "pivot", "frames": 0}
        elif ws is None or outcome is None or not outcome.ok:
            still = {"state": "none", "frames": 0}
        elif ws.held:
            still = {"state": "held", "frames": ws.n_frames, "point": _vec(ws.point)}
        else:
            still = {
                "state": "still" if ws.n_frames >= cfg.min_frames else "moving",
                "frames": ws.n_frames,
                "point": _vec(ws.point),
                "std": _vec(ws.std, 5),
            }
        still["window"] = cfg.window
        return still

    def _calibration_state(self) -> dict:
        """The pivot session, its guidance and the calibration's result."""
        s = self.session
        return {
            "frames": len(s),
            "frames_offered": s.offered,
            "coverage": [
                [round(g, 2), round(b, 2)] for g, b in (pose_angles_deg(R) for R in s.rotations)
            ],
            "requested_std_mm": self.options.calibration_std_mm,
            "guidance": self._guidance,
            "result": dict(self.calibration),
        }


class _Worker:
    """One thread running jobs in turn (the estimates and the calibration).

    :meth:`shutdown` drops the jobs not started and waits for the running one: a process that
    exits while a thread is inside OpenCV's or numba's native code can abort, so the console
    always ends its worker before it returns.
    """

    def __init__(self):
        self._jobs: queue.Queue = queue.Queue()
        self._thread: threading.Thread | None = None

    def submit(self, fn, *args) -> object:
        if self._thread is None:
            self._thread = threading.Thread(target=self._loop, name="lightpen-calibrate",
                                            daemon=True)  # fmt: skip
            self._thread.start()
        self._jobs.put((fn, args))
        return fn

    def _loop(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:
                return
            fn, args = job
            fn(*args)

    def shutdown(self, timeout: float = 60.0) -> None:
        """Drop the pending jobs, wait (at most ``timeout`` s) for the running one."""
        while True:
            try:
                self._jobs.get_nowait()
            except queue.Empty:
                break
        self._jobs.put(None)
        if self._thread is not None:
            self._thread.join(timeout)


def _spots(detection) -> list:
    """Every spot of a frame: its LED number (1-based) or why it is not an LED."""
    spots = detection.spots
    if spots is None:
        return []
    idx = detection.identification.index
    led_of = {int(j): i + 1 for i, j in enumerate(idx) if j >= 0}
    out = []
    for j in range(len(spots)):
        led = led_of.get(j)
        if led is not None:
            why = None
        elif spots.saturated[j] > 0:
            why = "saturated"
        elif spots.elongation[j] > 2.0:
            why = "elongated"
        elif not spots.fit_ok[j]:
            why = "centre fit failed"
        elif detection.ok:
            why = "not on the target"
        else:
            why = detection.reason or "not identified"
        x, y = spots.xy[j]
        out.append({"x": round(float(x), 2), "y": round(float(y), 2), "led": led, "reason": why})
    return out
