"""Observers: everything that is not physics (progress, checks, output)."""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .sweep import SweepManager


class Observer:
    """Base class; override any of the hooks.

    ``persist`` names the attributes (JSON-serialisable) that a checkpoint
    saves and a resumed run restores.
    """

    persist: tuple[str, ...] = ()

    def state(self) -> dict[str, Any]:
        """The attributes named in :attr:`persist`."""
        return {name: getattr(self, name) for name in self.persist}

    def load_state(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state` returned."""
        for name in self.persist:
            if name in state:
                setattr(self, name, state[name])

    def on_start(self, run: SweepManager) -> None:
        """Called once before the first step of :meth:`SweepManager.run`."""

    def on_step(self, run: SweepManager) -> None:
        """Called after every accepted step."""

    def on_between_steps(self, run: SweepManager) -> None:
        """Called between two steps, once every observer's :meth:`on_step` of the first has run.

        The whole state of the run, the observers' records included, is then
        that of the step just taken: this is where checkpoints are written.
        Not called after the last step of a run.
        """

    def on_output(self, run: SweepManager) -> None:
        """Called at t = 0, at every output time and at the end time."""

    def on_finish(self, run: SweepManager) -> None:
        """Called once when :meth:`SweepManager.run` returns."""


class ProgressObserver(Observer):
    """Progress of a run: a rich bar on a terminal, otherwise a plain line every few seconds.

    A line (mode ``"lines"``) reads e.g. ``short-funnel-r4.3-w0.20: 41.2%
    discharged, t = 1.87 s; step 420, dt 2.10e-03 s; elapsed 0:00:15, ETA
    0:00:21``: the label, the measure's text, the step, the time step, the
    wall time since the start and the estimated wall time left (from the
    progress made since the start). One is written every ``every_seconds``
    of wall time, and a last one at the end.

    Parameters
    ----------
    t_end
        End time of the run (s).
    label
        Text in front of the bar or line (the scene name).
    stream
        Where to write (default: standard error).
    force
        Draw the bar even when ``stream`` is not a terminal.
    measure
        Optional callable ``measure(run) -> (done, total, text)`` of the
        progress (e.g. the fraction of a silo discharged); default: the
        simulated time against ``t_end``.
    mode
        ``"auto"``: the bar on a terminal (or with ``force``), lines
        otherwise; ``"bar"``, ``"lines"``, or ``"none"`` (nothing).
    every_seconds
        Wall time between two lines (s).
    clock
        Wall clock in seconds (default :func:`time.monotonic`).
    """

    MODES = ("auto", "bar", "lines", "none")

    def __init__(
        self,
        t_end: float,
        label: str = "running",
        stream: Any = None,
        force: bool = False,
        measure: Callable[[SweepManager], tuple[float, float, str]] | None = None,
        mode: str = "auto",
        every_seconds: float = 5.0,
        clock: Callable[[], float] | None = None,
    ) -> None:
        import time

        if mode not in self.MODES:
            raise ValueError(f"mode must be one of {', '.join(self.MODES)}, got {mode!r}")
        self.t_end = t_end
        self.label = label
        self.measure = measure or (lambda run: (min(run.t, t_end), t_end, f"t = {run.t:.4g} / {t_end:.4g} s"))
        self.stream = stream or sys.stderr
        if mode == "auto":
            tty = bool(getattr(self.stream, "isatty", lambda: False)())
            mode = "bar" if force or tty else "lines"
        #: what is shown: ``"bar"``, ``"lines"`` or ``"none"``
        self.mode = mode
        self.enabled = mode != "none"
        self.every_seconds = every_seconds
        self._clock = clock or time.monotonic
        self._started = 0.0
        self._last_line = 0.0
        self._done_at_start = 0.0
        self._progress = None
        self._task = None

    def on_start(self, run: SweepManager) -> None:
        if self.mode == "lines":
            self._started = self._last_line = self._clock()
            self._done_at_start = self.measure(run)[0]
            return
        if self.mode != "bar":
            return
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        self._progress = Progress(
            TextColumn(f"{self.label}"),
            BarColumn(),
            TextColumn("{task.fields[text]}"),
            TextColumn("step {task.fields[step]}  dt {task.fields[dt]:.2e} s"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=Console(file=self.stream),
            transient=False,
        )
        self._progress.start()
        done, total, text = self.measure(run)
        self._task = self._progress.add_task(self.label, total=total, step=run.step, dt=run.dt, text=text)
        self._progress.update(self._task, completed=done)

    def _update(self, run: SweepManager) -> None:
        done, total, text = self.measure(run)
        self._progress.update(self._task, completed=min(done, total), step=run.step, dt=run.dt, text=text)

    @staticmethod
    def hms(seconds: float) -> str:
        """``H:MM:SS`` of a duration in seconds (``--`` if it is negative or not finite)."""
        import math

        if not math.isfinite(seconds) or seconds < 0:
            return "--"
        s = round(seconds)
        return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"

    def line(self, run: SweepManager, now: float | None = None, finished: bool = False) -> str:
        """One progress line (without the newline) at the run's present state, at wall time ``now`` (s)."""
        done, total, text = self.measure(run)
        elapsed = (self._clock() if now is None else now) - self._started
        if finished:
            left = "finished"
        else:
            gained = done - self._done_at_start
            rate = gained / elapsed if elapsed > 0 else 0.0
            left = f"ETA {self.hms((total - done) / rate)}" if gained > 0 and rate > 0 and total >= done else "ETA --"
        label = " ".join(self.label.split())
        return f"{label}: {text}; step {run.step}, dt {run.dt:.2e} s; elapsed {self.hms(elapsed)}, {left}"

    def _write_line(self, run: SweepManager, now: float, finished: bool = False) -> None:
        self.stream.write(self.line(run, now, finished) + "\n")
        self.stream.flush()
        self._last_line = now

    def on_step(self, run: SweepManager) -> None:
        if self._progress is not None:
            self._update(run)
        elif self.mode == "lines":
            now = self._clock()
            if now - self._last_line >= self.every_seconds:
                self._write_line(run, now)

    def on_finish(self, run: SweepManager) -> None:
        if self._progress is not None:
            self._update(run)
            self._progress.stop()
            self._progress = None
        elif self.mode == "lines":
            self._write_line(run, self._clock(), finished=True)


class ConservationObserver(Observer):
    """Track a conserved quantity after every step and keep the worst error.

    Parameters
    ----------
    name
        Label of the quantity (e.g. ``"fines"``).
    balance
        Callable returning ``(in_domain + left - entered, initial)``, in any
        consistent unit; the relative error is ``|balance - initial| / initial``.
    """

    persist = ("max_error", "history")

    def __init__(self, name: str, balance: Any) -> None:
        self.name = name
        self.balance = balance
        self.max_error = 0.0
        self.history: list[tuple[float, float]] = []

    def _record(self, run: SweepManager) -> None:
        now, initial = self.balance()
        err = abs(now - initial) / abs(initial) if initial else abs(now)
        self.max_error = max(self.max_error, err)
        self.history.append((run.t, err))

    def on_step(self, run: SweepManager) -> None:
        self._record(run)

    def on_start(self, run: SweepManager) -> None:
        if not self.history:  # a resumed run keeps its record
            self._record(run)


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

    Checkpoints are written between steps (:meth:`Observer.on_between_steps`),
    when every observer has recorded the step. By wall time, the first comes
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
