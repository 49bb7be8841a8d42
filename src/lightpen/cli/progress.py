"""Progress of long steps, on terminals only: the one helper every command uses.

A :class:`Progress` writes one line to stderr that it rewrites in place (``\\r``), and only

- when the stream is a terminal (``isatty()``): logs, pipes and files never get ``\\r`` bars;
- once the step has run for :data:`DELAY_S` (1 s): quick steps print nothing;
- at most every :data:`INTERVAL_S`: a fast loop does not flood the terminal.

The line is cleared when the step ends, so the command's own output follows on a clean line.
Library functions take a plain ``progress(done, total)`` callable; commands pass a Progress.
"""

from __future__ import annotations

import sys
import time

__all__ = ["DELAY_S", "INTERVAL_S", "Progress", "StatusLine", "is_terminal"]

DELAY_S = 1.0  # a step shorter than this shows no progress
INTERVAL_S = 0.1  # redraw at most 10 times a second


def is_terminal(stream) -> bool:
    """True if ``stream`` is an interactive terminal."""
    isatty = getattr(stream, "isatty", None)
    try:
        return bool(isatty and isatty())
    except (ValueError, OSError):  # a closed stream
        return False


class Progress:
    """``progress(done, total)`` drawn as ``label [#####.....] done/total`` on a terminal.

    Parameters
    ----------
    label : str
        What is being done (``detect``, ``reproduce``).
    stream : file-like, optional
        Default ``sys.stderr`` (looked up when the Progress is made, so tests can capture it).
    delay, interval : float
        Seconds before the first draw and between draws.
    clock : callable, optional
        Monotonic seconds (for tests).
    """

    def __init__(self, label: str, stream=None, delay=DELAY_S, interval=INTERVAL_S, clock=None):
        self.label = label
        self.stream = sys.stderr if stream is None else stream
        self.on = is_terminal(self.stream)
        self.delay = delay
        self.interval = interval
        self.clock = clock or time.monotonic
        self.start = self.clock()
        self.last: float | None = None
        self.shown = False

    def __call__(self, done: int, total: int, note: str = "") -> None:
        if not self.on:
            return
        now = self.clock()
        if now - self.start < self.delay:
            return
        if self.last is not None and now - self.last < self.interval and done < total:
            return
        self.last = now
        width = 30
        filled = width * done // total if total > 0 else width
        bar = "#" * filled + "." * (width - filled)
        text = f"{self.label} [{bar}] {done}/{total}" + (f" {note}" if note else "")
        self.stream.write("\r" + text + "\x1b[K")
        self.stream.flush()
        self.shown = True

    def close(self) -> None:
        """Clear the line, if one was drawn."""
        if self.on and self.shown:
            self.stream.write("\r\x1b[K")
            self.stream.flush()
            self.shown = False

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class StatusLine:
    """One updating status line on a terminal (nothing when the stream is not a TTY).

    Parameters
    ----------
    stream : file-like
    """

    def __init__(self, stream):
        self.stream = stream
        self.on = is_terminal(stream)
        self.shown = False

    def show(self, text: str) -> None:
        """Replace the line by ``text``."""
        if self.on:
            self.stream.write("\r" + text + "\x1b[K")
            self.stream.flush()
            self.shown = True

    def clear(self) -> None:
        """Clear the line, so that other output follows on a clean line."""
        if self.on and self.shown:
            self.stream.write("\r\x1b[K")
            self.stream.flush()
            self.shown = False
