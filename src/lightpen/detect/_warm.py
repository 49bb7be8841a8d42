"""The background compile of detection's kernels (started by :mod:`lightpen.detect._jit`).

``python -m lightpen.detect._warm LOCK RECORD [WAIT_S [PARENT]]`` (with
``LIGHTPEN_JIT=compile``): waits until the process that started it (PARENT, its process id)
exits, or ``WAIT_S`` seconds (default 300: a command is not slowed down by the compile
competing for the cores; the console asks for less, so that it switches to the compiled
kernels soon), then detects small simulated frames, 8- and 16-bit, with each centring, from
scratch and seeded, so that numba compiles (and caches) each kernel with the argument types
detection gives it; then writes the names of the compiled kernels to RECORD (atomically) and
removes LOCK.
"""

from __future__ import annotations

import json
import os
import sys
import time

import numpy as np

WAIT_S = 300.0


def _frames():
    """Small frames of the paper's bar (8-bit, Gaussian spots of 2.5 px std on a noisy
    background) at a few tilts, with their camera and target."""
    import cv2

    from ..camera import Camera
    from ..target import builtin_target

    w, h, f = 512, 720, 1800.0
    K = np.array([[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]])
    camera = Camera(K, np.zeros(5), w, h)
    target = builtin_target("paper-table1")
    rng = np.random.default_rng(5)
    yy, xx = np.mgrid[0:h, 0:w]
    images = []
    for ax, ay in ((0.0, 0.0), (0.15, 0.05), (0.3, 0.1), (0.1, 0.35), (-0.2, 0.25), (0.4, -0.2)):
        R, _ = cv2.Rodrigues(np.array([ax, ay, 0.05]))
        centre = target.leds.mean(axis=0)
        points = (target.leds - centre) @ R.T + np.array([0.0, 0.0, 1200.0])
        uv = camera.project(points)
        image = 20.0 + 2.0 * rng.standard_normal((h, w))
        for u, v in uv:
            image += 200.0 * np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * 2.5**2))
        images.append(np.clip(np.rint(image), 0, 255).astype(np.uint8))
    return images, camera, target


def compile_kernels() -> list[str]:
    """Detect the frames of :func:`_frames` every way detection runs; the names of the kernels
    compiled."""
    from . import _jit
    from .options import DetectOptions
    from .pipeline import FrameDetector, detect_frame

    images, camera, target = _frames()
    for image in (images[0], images[0].astype(np.uint16) * 257):
        for centring in ("centroid", "disc"):
            detect_frame(image, target, camera, DetectOptions(centring=centring))
            detect_frame(image, target, None, DetectOptions(centring=centring))
    for track in (False, True):
        detector = FrameDetector(target, camera, DetectOptions(centring="disc", track=track))
        for image in images:
            detector(image)
    return [k.name for k in _jit._KERNELS if len(k.dispatcher.signatures) > 0]


def wait_for_parent(parent: int, wait_s: float) -> float:
    """Sleep while ``parent`` (the starter's process id, as it gave it) is this process's
    parent, at most ``wait_s`` seconds; the seconds waited.

    The starter's id comes from the starter: a command that exits before this process's
    imports are done has already left it to init, and waiting for ``os.getppid()`` to change
    from what it reads then would wait the whole ``wait_s``.
    """
    start = time.monotonic()
    while os.getppid() == parent and time.monotonic() - start < wait_s:
        time.sleep(0.2)
    return time.monotonic() - start


def main(argv: list[str]) -> int:
    lock, record = argv[:2]
    wait_s = float(argv[2]) if len(argv) > 2 else WAIT_S
    try:
        os.nice(10)
    except (AttributeError, OSError):
        pass
    wait_for_parent(int(argv[3]) if len(argv) > 3 else os.getppid(), wait_s)
    try:
        names = compile_kernels()
        tmp = f"{record}.{os.getpid()}.tmp"
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump({"kernels": names}, f)
        os.replace(tmp, record)
    finally:
        try:
            os.unlink(lock)
        except OSError:
            pass
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
