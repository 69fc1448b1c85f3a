"""Silo discharges: the paper's silos (Ketterhagen 2007, Arteaga & Tüzün 1990) and the DEM reference discharges.

A discharge is a silo geometry with the Navier-Stokes flow: an outlet sampler,
the flow regime, maps of the fields, a stop once ``discharge.stop_fraction``
has left (:mod:`fipyseg.silo`). The DEM discharges (:mod:`fipyseg.dem`) are
discharges of the same kind whose presets follow the DEM studies' silos and
mixtures; where the DEM study's mean curve ships with the package it is
compared with the outlet curve.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..dem import dem_presets, reference_curve
from ..geometry.shapes import SiloGeometry
from ..silo import discharge_observers, discharge_presets, discharge_results, discharge_time_estimate
from .base import Case

if TYPE_CHECKING:
    from ..core.observers import Observer
    from ..core.scene import Scene
    from ..core.submodel import Submodel
    from ..core.sweep import SweepManager
    from ..physics import FinesTransport
    from .base import Run


def is_discharge(resolved: dict[str, Any], geometry: Any) -> bool:
    """True for a silo whose flow is solved (a discharge scene)."""
    return isinstance(geometry, SiloGeometry) and resolved["flow"]["model"] == "navier_stokes"


#: ``t_end = "auto"`` of a discharge, in steady discharge times (fill volume over the outlet rate):
#: a funnel-flow silo needs several, the more the finer its mesh (its outlet draws air late on)
END_FACTOR = 5.0


class SiloDischarge(Case, name="silo_discharge"):
    """A silo that discharges through its outlet: the paper's 14 cases."""

    order = 50

    @classmethod
    def applies(cls, scene: Scene) -> bool:
        return is_discharge(scene.data, scene.geometry)

    @classmethod
    def presets(cls) -> dict[str, dict[str, Any]]:
        return discharge_presets()

    def end_time(self, species: FinesTransport | None) -> float | None:
        """``END_FACTOR`` steady discharge times (refused for a closed outlet)."""
        return END_FACTOR * discharge_time_estimate(self.scene)

    def observers(self, submodels: list[Submodel], species: FinesTransport | None) -> dict[str, Observer]:
        return discharge_observers(self.scene, submodels, self.scene.mixture.omega0)

    def progress(self, observers: dict[str, Observer]) -> Callable[[SweepManager], tuple[float, float, str]] | None:
        """The fraction discharged against ``discharge.stop_fraction``."""
        stop = self.scene.data["discharge"]["stop_fraction"]

        def measure(run: SweepManager) -> tuple[float, float, str]:
            done = observers["outlet"].fraction_discharged
            return done, stop, f"{done:.1%} discharged, t = {run.t:.3g} s"

        return measure

    def results(self, run: Run, stage: Path, figures: bool) -> dict[str, Any]:
        return discharge_results(run, stage, figures)


class DemDischarge(SiloDischarge, name="dem_discharge"):
    """A discharge of a DEM study's silo and mixture; its outlet curve against the DEM mean where it ships.

    It replaces :class:`SiloDischarge` for the scenes it applies to (:func:`~fipyseg.cases.base.cases_for`).
    """

    order = 60

    @classmethod
    def applies(cls, scene: Scene) -> bool:
        return is_discharge(scene.data, scene.geometry) and scene.name in cls.presets()

    @classmethod
    def presets(cls) -> dict[str, dict[str, Any]]:
        return dem_presets()

    def reference(self) -> Path | None:
        """The DEM study's mean outlet curve of this preset, or None where it does not ship."""
        try:
            path = reference_curve(self.scene.name)
        except (KeyError, FileNotFoundError, ValueError):
            return None
        return path if path.is_file() else None

    def results(self, run: Run, stage: Path, figures: bool) -> dict[str, Any]:
        """The discharge's results, and ``dem_reference``: the outlet curve against the DEM mean where it ships."""
        from ..analysis.curves import compare_curves, read_curve

        out = super().results(run, stage, figures)
        path = self.reference()
        rows = run.observers["outlet"].samples()
        if path is not None and rows:
            score = compare_curves(rows, *read_curve(path))
            out["dem_reference"] = {"file": path.name, **score}
        return out
