"""Observers: the progress bar on a terminal, plain lines otherwise; the conservation check."""

from __future__ import annotations

import io
from types import SimpleNamespace

import pytest

from fipyseg.observers import ConservationObserver, ProgressObserver


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def _run(t: float, step: int) -> SimpleNamespace:
    return SimpleNamespace(t=t, step=step, dt=0.1)


def test_progress_bar_draws_on_a_terminal():
    stream = _Tty()
    bar = ProgressObserver(1.0, label="column", stream=stream)
    assert bar.enabled
    bar.on_start(_run(0.0, 0))
    for k in range(1, 11):
        bar.on_step(_run(0.1 * k, k))
    bar.on_finish(_run(1.0, 10))
    text = stream.getvalue()
    assert "column" in text and "t = 1 / 1 s" in text and "step 10" in text


def test_progress_off_a_terminal_is_a_line_every_few_seconds_and_at_the_end():
    clock = iter([100.0, 101.0, 104.0, 105.5, 107.0, 111.0, 112.0]).__next__
    stream = io.StringIO()
    lines = ProgressObserver(2.0, label="my\ncolumn", stream=stream, every_seconds=5.0, clock=clock)
    assert lines.mode == "lines" and lines.enabled
    lines.on_start(_run(0.0, 0))  # clock 100: the start, no line yet
    for k, t in enumerate([0.2, 0.4, 0.6, 1.0, 1.2], start=1):  # clock 101, 104: nothing; 105.5: a line; ...
        lines.on_step(_run(t, k))
    lines.on_finish(_run(2.0, 6))
    out = stream.getvalue().splitlines()
    assert out == [
        # 0.6 of 2 s simulated in 5.5 s of wall time: 1.4 s left takes 12.8 s
        "my column: t = 0.6 / 2 s; step 3, dt 1.00e-01 s; elapsed 0:00:06, ETA 0:00:13",
        # the next line 5.5 s later (clock 111), at 1.2 s
        "my column: t = 1.2 / 2 s; step 5, dt 1.00e-01 s; elapsed 0:00:11, ETA 0:00:07",
        "my column: t = 2 / 2 s; step 6, dt 1.00e-01 s; elapsed 0:00:12, finished",
    ]


def test_progress_lines_without_progress_say_the_eta_is_unknown():
    clock = iter([0.0, 10.0]).__next__
    stream = io.StringIO()
    lines = ProgressObserver(1.0, stream=stream, mode="lines", every_seconds=5.0, clock=clock)
    lines.on_start(_run(0.0, 0))
    lines.on_step(_run(0.0, 1))
    assert stream.getvalue().endswith("elapsed 0:00:10, ETA --\n")


def test_progress_mode_none_is_silent():
    stream = io.StringIO()
    bar = ProgressObserver(1.0, stream=stream, mode="none")
    assert not bar.enabled
    bar.on_start(_run(0.0, 0))
    bar.on_step(_run(0.5, 1))
    bar.on_finish(_run(1.0, 2))
    assert stream.getvalue() == ""
    with pytest.raises(ValueError, match="mode"):
        ProgressObserver(1.0, mode="quiet")


def test_conservation_observer_keeps_the_worst_relative_error():
    values = iter([(1.0, 1.0), (1.0 + 1e-9, 1.0), (1.0 - 3e-9, 1.0)])
    obs = ConservationObserver("fines", lambda: next(values))
    for k in range(3):
        (obs.on_start if k == 0 else obs.on_step)(_run(0.1 * k, k))
    assert abs(obs.max_error - 3e-9) < 1e-15
