"""Progress observers: the bar or lines of a run, and the reports of a run in a study."""

from __future__ import annotations

import contextlib
import math
import sys
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from ..core.observers import Observer

if TYPE_CHECKING:
    from ..core.sweep import SweepManager

#: wall time between two progress reports of a running run in a study (s)
REPORT_SECONDS = 0.5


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


class StudyProgressObserver(Observer):
    """Reports a running run's progress to the study: ``events.put((name, kind, data))``.

    ``kind`` is ``"start"`` (``cells``, ``step``, ``done``) then ``"step"``
    (``step``, ``done``) at most every :data:`REPORT_SECONDS`. ``done`` is
    the share of the run done (0..1): the simulated time over the end time,
    or for a discharge the share discharged over ``discharge.stop_fraction``
    if that is further. It changes nothing in the run and keeps no state in
    a checkpoint.
    """

    def __init__(self, name: str, events: Any, t_end: float, stop_fraction: float | None = None) -> None:
        self.name = name
        self.events = events
        self.t_end = t_end
        self.stop_fraction = stop_fraction
        self._last = -math.inf

    def done(self, run: SweepManager) -> float:
        """Share of the run done (0..1)."""
        share = run.t / self.t_end if self.t_end > 0 else 0.0
        if self.stop_fraction:
            outlet = next((ob for ob in run.observers if hasattr(ob, "fraction_discharged")), None)
            if outlet is not None:
                share = max(share, float(outlet.fraction_discharged) / self.stop_fraction)
        return min(max(share, 0.0), 1.0)

    def _put(self, kind: str, data: dict[str, Any]) -> None:
        if self.events is None:
            return
        with contextlib.suppress(Exception):  # a report that cannot be delivered never stops the run
            self.events.put((self.name, kind, data))

    def on_start(self, run: SweepManager) -> None:
        self._last = time.monotonic()
        cells = int(run.mesh.mesh.numberOfCells)
        self._put("start", {"cells": cells, "step": run.step, "done": self.done(run)})

    def on_step(self, run: SweepManager) -> None:
        now = time.monotonic()
        if now - self._last >= REPORT_SECONDS:
            self._last = now
            self._put("step", {"step": run.step, "done": self.done(run)})
