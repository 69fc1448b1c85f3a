"""Exceptions that the command line turns into one-line messages."""

from __future__ import annotations


def one_line(text: object) -> str:
    """``text`` with every character that would break or hide a line (newlines, other controls) escaped."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(text))


class FipysegError(Exception):
    """Base class of the errors fipyseg reports to users without a traceback."""


class SceneError(FipysegError):
    """Invalid input: a scene value out of range, of the wrong type, or unknown.

    Parameters
    ----------
    field
        Dotted path of the offending entry, e.g. ``"mixture.omega0"``.
    message
        What is wrong and what is allowed, e.g. ``"must be in (0, 1), got 1.5"``.
    """

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}" if field else message)


class TimeStepError(FipysegError):
    """A time step could not be completed (no convergence or bounds lost)."""


class RunInterruptedError(FipysegError):
    """A run stopped after writing a checkpoint; ``fipyseg run --resume`` continues it.

    Parameters
    ----------
    message
        One line: why the run stopped, where its checkpoint is and the command that continues it.
    exit_code
        The command line's exit code: 130 for Ctrl-C, 1 for a run that failed (e.g. a time step).
    """

    def __init__(self, message: str, exit_code: int = 1) -> None:
        self.exit_code = exit_code
        super().__init__(message)


class RunStoppedError(FipysegError):
    """A run stopped before its end (a time step that could not be completed).

    What it computed up to its last accepted step was written like a
    finished run's results, with ``summary.json``'s ``status`` = ``"stopped"``
    and the reason in ``stop_message``.
    """
