"""Checkpoints: written between steps, every so many steps or at a wall-time interval that adapts to their cost."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from ..core.observers import Observer

if TYPE_CHECKING:
    from ..core.sweep import SweepManager

#: wall time (s) from the start of a run to its first checkpoint: a run stopped later can be resumed
FIRST_CHECKPOINT_S = 5.0
#: largest share of the wall time spent writing checkpoints (-), when the cap allows it
CHECKPOINT_SHARE = 0.02


def checkpoint_interval(
    write_s: float, cap_s: float, first_s: float = FIRST_CHECKPOINT_S, share: float = CHECKPOINT_SHARE
) -> float:
    """Wall time (s) from one checkpoint to the next, given what the last one took to write.

    ``write_s / share`` (so that checkpoints take at most ``share`` of the
    wall time), at least ``first_s`` and at most ``cap_s`` (all in s). The
    first checkpoint of a run comes after ``min(first_s, cap_s)``.
    """
    return min(cap_s, max(first_s, write_s / share))


class CheckpointObserver(Observer):
    """Write a checkpoint every ``every_steps`` steps, and by wall time at an interval that adapts to its cost.

    Checkpoints are written between steps
    (:meth:`~fipyseg.core.observers.Observer.on_between_steps`), when every
    observer has recorded the step. By wall time, the first comes
    :data:`FIRST_CHECKPOINT_S` after the start of the run (or after
    ``every_seconds``, if shorter); each next one after
    :func:`checkpoint_interval` of the time the last one took to write: 50
    times that (at most :data:`CHECKPOINT_SHARE` of the run), at least
    :data:`FIRST_CHECKPOINT_S` and at most ``every_seconds``.

    Parameters
    ----------
    path
        The ``.npz`` file, rewritten in place (atomically).
    every_steps
        Steps between checkpoints (0: only by wall time).
    every_seconds
        Longest wall-clock time between checkpoints (s; 0: only by steps).
    """

    def __init__(self, path: Any, every_steps: int = 0, every_seconds: float = 60.0) -> None:
        import time

        self.path = path
        self.every_steps = every_steps
        self.every_seconds = every_seconds
        self._clock = time.perf_counter
        self._last = self._clock()
        self.interval = min(FIRST_CHECKPOINT_S, every_seconds)  #: wall time (s) to the next checkpoint
        self.written = 0
        self.write_s: list[float] = []  #: wall time (s) each checkpoint of this run took to write

    def on_start(self, run: SweepManager) -> None:
        self._last = self._clock()
        self.interval = min(FIRST_CHECKPOINT_S, self.every_seconds)

    def on_between_steps(self, run: SweepManager) -> None:
        due_steps = self.every_steps > 0 and run.step % self.every_steps == 0
        due_time = self.every_seconds > 0 and self._clock() - self._last >= self.interval
        if due_steps or due_time:
            start = self._clock()
            run.checkpoint(self.path)
            self._last = self._clock()
            self.write_s.append(self._last - start)
            self.interval = checkpoint_interval(self.write_s[-1], self.every_seconds)
            self.written += 1
