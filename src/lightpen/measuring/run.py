"""A measuring run: measured frames through a still-window averager, step by step.

:func:`run_steps` is the loop the command line streams to its files (one :class:`Step` per frame,
then one for the end of the run); :func:`measure_points` collects a whole run in memory.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass

from .frames import FrameOutcome
from .still import StillAverager, StillConfig

__all__ = ["Step", "MeasureResult", "run_steps", "measure_points"]


@dataclass(frozen=True)
class Step:
    """What one frame did.

    Parameters
    ----------
    outcome : FrameOutcome or None
        The frame; None for the final step (end of the run).
    points : tuple of AveragedPoint
        Points this step closed.
    """

    outcome: FrameOutcome | None
    points: tuple


def run_steps(outcomes: Iterable[FrameOutcome], averager: StillAverager) -> Iterator[Step]:
    """Feed measured frames to ``averager``; one step per frame, then a final one.

    An exception from ``outcomes`` (a failing camera, an interruption) propagates; the caller
    can still call ``averager.finish()`` for the open window.
    """
    for outcome in outcomes:
        points = averager.add(outcome.name, outcome.tip) if outcome.ok else ()
        yield Step(outcome, points)
    yield Step(None, averager.finish())


@dataclass(frozen=True)
class MeasureResult:
    """A whole run.

    Parameters
    ----------
    points : tuple of AveragedPoint
    frames : tuple of FrameOutcome
        Every frame, in order.
    rejected : dict of str to str
        Frames that gave no tip, with the reason.
    skipped : dict of str to str
        Measured frames that went into no point, with the reason.
    """

    points: tuple
    frames: tuple
    rejected: dict
    skipped: dict

    @property
    def measured(self) -> tuple:
        """The frames that gave a tip."""
        return tuple(f for f in self.frames if f.ok)


def measure_points(
    outcomes: Iterable[FrameOutcome],
    config: StillConfig | None = None,
    tip_cov=None,
    prefix: str = "p",
) -> MeasureResult:
    """Run every frame through a :class:`StillAverager` and collect the points.

    Parameters
    ----------
    outcomes : iterable of FrameOutcome
        E.g. from :func:`~lightpen.measuring.frames.measure_images`.
    config : StillConfig, optional
    tip_cov : ndarray of shape (3, 3), optional
        Covariance of the calibrated tip, mm^2.
    prefix : str
    """
    averager = StillAverager(config, tip_cov, prefix)
    frames, points = [], []
    for step in run_steps(outcomes, averager):
        if step.outcome is not None:
            frames.append(step.outcome)
        points.extend(step.points)
    rejected = {f.name: f.reason for f in frames if not f.ok}
    return MeasureResult(tuple(points), tuple(frames), rejected, dict(averager.skipped))
