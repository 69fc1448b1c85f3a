"""The sheared column (Gray & Thornton 2005): segregation under uniform shear, against the exact shock solution."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import SceneError
from ..geometry import ColumnGeometry
from ..observers import ColumnProfileObserver, SegregationIndexObserver
from ..output import plot_column_profiles
from ..verification import gray_thornton_profile
from .base import Case

if TYPE_CHECKING:
    from ..core.observers import Observer
    from ..core.scene import Scene
    from ..core.submodel import Submodel
    from ..physics import FinesTransport
    from .base import Run

#: ``t_end = "auto"`` of the column, in exact segregation times H / q
END_FACTOR = 1.5


def segregation_time(scene: Scene, species: FinesTransport) -> float:
    """H / q of the sheared column at omega0 (s): the exact time of complete segregation."""
    geo = scene.geometry
    gd = scene.data["flow"].get("shear_rate", 0.0)
    q = float(species.percolation.rate(np.array([scene.mixture.omega0]), np.array([gd]))[0])
    return geo.height / q if q > 0 else math.inf


class ShearedColumn(Case, name="sheared_column"):
    """A column of fines and coarse grains under a prescribed shear: profiles over height, segregation index."""

    order = 10

    @classmethod
    def applies(cls, scene: Scene) -> bool:
        return isinstance(scene.geometry, ColumnGeometry) and scene.data["segregation"]["model"] != "none"

    @classmethod
    def presets(cls) -> dict[str, dict[str, Any]]:
        return {
            "sheared-column": {
                "scene": {
                    "name": "sheared-column",
                    "description": "Gray-Thornton sheared column: segregation under uniform shear, exact shock "
                    "solution",
                },
                "geometry": {"preset": "sheared-column"},
                "mixture": {"d_fine": 0.521e-3, "d_coarse": 2.24e-3, "omega0": 0.2, "rho_bulk": 1450.0},
                "flow": {"model": "prescribed_flow", "kind": "simple_shear", "shear_rate": 10.0},
                "segregation": {"percolation": "combined", "k_law": "constant"},
                "time": {"t_end": "auto", "cfl": 0.5},
                "output": {"times": 30},
            }
        }

    def end_time(self, species: FinesTransport | None) -> float | None:
        """``END_FACTOR`` exact segregation times H / q."""
        if species is None:
            return None
        t = END_FACTOR * segregation_time(self.scene, species)
        if not math.isfinite(t):
            raise SceneError(
                "time.t_end",
                "cannot be 'auto': the percolation speed at omega0 is zero "
                "(no shear, or K clipped to 0); give the end time in seconds",
            )
        return t

    def observers(self, submodels: list[Submodel], species: FinesTransport | None) -> dict[str, Observer]:
        if species is None:
            return {}
        return {
            "profiles": ColumnProfileObserver(),
            "segregation_index": SegregationIndexObserver(self.scene.mixture.omega0),
        }

    def exact(self, run: Run) -> Any:
        """The exact Gray-Thornton profile ``(z, t) -> omega`` for a constant K without diffusion, else None."""
        scene = self.scene
        if run.species is None or scene.data["segregation"]["diffusion"] != "none":
            return None
        t_seg = segregation_time(scene, run.species)
        if not math.isfinite(t_seg) or scene.data["segregation"].get("k_law", "constant") != "constant":
            return None
        q = scene.geometry.height / t_seg
        return lambda z, t: gray_thornton_profile(z, t, scene.geometry.height, q, scene.mixture.omega0)

    def results(self, run: Run, stage: Path, figures: bool) -> dict[str, Any]:
        """profiles.csv (and figures/profiles.png); the segregation time and index against the exact H / q."""
        if "profiles" not in run.observers:
            return {}
        seg = run.observers["segregation_index"]
        exact = segregation_time(run.scene, run.species)
        out: dict[str, Any] = {
            "segregation_time_s": seg.segregation_time,
            "segregation_time_exact_s": exact,
            # meaningful for a constant K (exact H/q); for other laws H/q is taken at omega0
            "segregation_time_relative_error": None
            if seg.segregation_time is None
            else seg.segregation_time / exact - 1.0,
            "segregation_index_crossings_s": {f"{k:g}": v for k, v in seg.crossing_times.items()},
            "segregation_index_final": seg.history[-1][1],
        }
        run.observers["profiles"].write_csv(stage / "profiles.csv")
        if figures:
            plot_column_profiles(
                run.observers["profiles"].rows,
                stage / "figures" / "profiles.png",
                self.exact(run),
                title=f"{run.scene.name}: fines fraction over height",
            )
        return out
