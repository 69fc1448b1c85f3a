"""The kind of a run: its presets, its end-time rule, its observers and its results.

A :class:`Case` is a registered class (``class MyCase(Case, name="my_case")``)
that says of a validated scene whether it is one of its runs
(:meth:`Case.applies`). The runner asks every registered case and lets each
one that applies add what its kind of run needs, without knowing the kinds:
the end time for ``time.t_end = "auto"``, observers, summary entries, result
files and figures. A scene may be several kinds at once (a silo discharge
also has a free surface); cases are consulted in :attr:`Case.order`.
A case's :meth:`Case.presets` are the scenes ``fipyseg run NAME`` knows.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from ..core.observers import Observer
from ..core.registry import Registered
from ..core.scene import Scene
from ..core.submodel import Submodel
from ..core.sweep import SweepManager
from ..physics import FinesTransport


class Case(Registered, kind="case"):
    """Base of the kinds of run. Subclass with a ``name``; override what the kind needs.

    Parameters
    ----------
    scene
        The validated scene the case applies to.
    """

    #: cases are consulted in this order (lower first): the first end-time rule wins
    order: ClassVar[int] = 100

    def __init__(self, scene: Scene) -> None:
        self.scene = scene

    @classmethod
    def applies(cls, scene: Scene) -> bool:
        """True if ``scene`` is a run of this kind."""
        return False

    @classmethod
    def presets(cls) -> dict[str, dict[str, Any]]:
        """Preset scenes of this kind, by name (nested dicts as a scene file holds them)."""
        return {}

    def end_time(self, species: FinesTransport | None) -> float | None:
        """The end time (s) of ``time.t_end = "auto"``, or None when the kind has no rule.

        Raises :class:`~fipyseg.errors.SceneError` (naming ``time.t_end``) when
        the rule does not give a finite time for this scene.
        """
        return None

    def observers(self, submodels: list[Submodel], species: FinesTransport | None) -> dict[str, Observer]:
        """Observers the kind needs, by name (the names are the keys of ``Run.observers``)."""
        return {}

    def progress(self, observers: dict[str, Observer]) -> Callable[[SweepManager], tuple[float, float, str]] | None:
        """A progress measure ``run -> (done, target, text)`` for the progress display, or None (simulated time)."""
        return None

    def results(self, run: Run, stage: Path, figures: bool) -> dict[str, Any]:
        """Write the kind's result files (and figures) into ``stage``; return its summary entries."""
        return {}


@dataclass
class Run:
    """A built run: mesh, manager and the observers that produce results."""

    scene: Scene
    manager: SweepManager
    t_end: float
    output_times: list[float]
    species: FinesTransport | None
    observers: dict[str, Observer] = field(default_factory=dict)
    #: the kinds of run the scene is (:func:`fipyseg.cases.cases_for`), in their order
    cases: list[Case] = field(default_factory=list)


def cases_for(scene: Scene) -> list[Case]:
    """The registered cases that apply to ``scene``, in :attr:`Case.order`, built for it.

    Where a case and a subclass of it both apply, the subclass (the more
    specific kind) replaces it.
    """
    applying = [c for c in Case.registered().values() if c.applies(scene)]
    kinds = [c for c in applying if not any(o is not c and issubclass(o, c) for o in applying)]
    return [kind(scene) for kind in sorted(kinds, key=lambda c: (c.order, c.name))]


def case_presets() -> dict[str, dict[str, Any]]:
    """Every registered case's presets, by name, in the order of the cases (a name given twice is a bug)."""
    out: dict[str, dict[str, Any]] = {}
    for kind in sorted(Case.registered().values(), key=lambda c: (c.order, c.name)):
        for name, data in kind.presets().items():
            if name in out:
                raise ValueError(f"preset {name!r} is given by two cases ({kind.name} and another)")
            out[name] = data
    return out
