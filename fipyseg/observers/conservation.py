"""Conservation check: the worst relative error of a conserved quantity over a run."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from ..core.observers import Observer

if TYPE_CHECKING:
    from ..core.sweep import SweepManager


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
