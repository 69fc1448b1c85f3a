"""The observer protocol: everything that is not physics (progress, checks, output) watches a run through it.

The concrete observers live in :mod:`fipyseg.observers`.
"""

from __future__ import annotations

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
