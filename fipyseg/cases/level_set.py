"""Runs with a moving free surface (the conservative level set), and its periodic verification flows.

Zalesak's slotted disk and the reversed single vortex (``zalesak``,
``vortex``): one period of an analytic flow on unstructured triangles, after
which the exact solution is the initial field
(:mod:`fipyseg.verification.level_set_cases`).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..output import plot_cell_field
from ..physics import ConservativeLevelSet
from ..verification.level_set_cases import interface_errors
from .base import Case

if TYPE_CHECKING:
    from ..core.scene import Scene
    from ..physics import FinesTransport
    from .base import Run

#: one period of an analytic flow on unstructured triangles, cell size 0.04 / 0.02 / 0.01 m
#: (coarse / default / fine); the exact final phi is the initial one
_TIME = {"t_end": "auto", "cfl": 0.8}


#: the prescribed flows after whole periods of which the exact phi is the initial one
PERIODIC_FLOW_KINDS = ("rotation", "single_vortex")


def periodic(scene: Scene) -> bool:
    """True if the scene's flow is a prescribed periodic flow (``rotation``, ``single_vortex``)."""
    flow = scene.data["flow"]
    return flow.get("model") == "prescribed_flow" and flow.get("kind") in PERIODIC_FLOW_KINDS


def level_set_results(run: Run, level_set: ConservativeLevelSet) -> dict[str, Any]:
    """The summary entries of a finished level-set verification run.

    The level set's diagnostics (conservation ledger, extremes of phi) and,
    when the flow is periodic (``rotation``, ``single_vortex``), the errors
    of :func:`interface_errors` against the initial phi, exact after whole
    periods (``periods`` says how many were run).
    """
    out: dict[str, Any] = dict(level_set.diagnostics())
    out["epsilon_factor"] = level_set.p["epsilon_factor"]
    out["epsilon_mean_m"] = float(np.mean(level_set.epsilon))
    flow = run.scene.data["flow"]
    if flow.get("model") == "prescribed_flow" and flow.get("kind") in PERIODIC_FLOW_KINDS:
        out["periods"] = run.manager.t / flow["period"]
        out.update(interface_errors(run.manager.mesh.mesh, level_set.phi.value, level_set.phi_initial))
    return out


class LevelSetCase(Case, name="level_set"):
    """A run whose domain is the conservative level set: its ledger, its interface, and errors after whole periods."""

    order = 40

    @classmethod
    def applies(cls, scene: Scene) -> bool:
        from ..core.submodel import DomainModel

        model = scene.data["domain"]["model"]
        return model != "none" and issubclass(DomainModel.lookup(model), ConservativeLevelSet)

    @classmethod
    def presets(cls) -> dict[str, dict[str, Any]]:
        return {
            "zalesak": {
                "scene": {
                    "name": "zalesak",
                    "description": "level set: Zalesak's slotted disk, one solid-body revolution (area and L1 shape "
                    "errors)",
                },
                # the disk about the centre of rotation: the flow is tangential to the boundary
                "geometry": {"kind": "disk", "radius": 0.5, "center_x": 0.5, "center_y": 0.5, "cell_size": 0.02},
                "domain": {"model": "conservative_level_set", "initial_shape": "slotted_disk"},
                "flow": {
                    "model": "prescribed_flow",
                    "kind": "rotation",
                    "period": 1.0,
                    "center_x": 0.5,
                    "center_y": 0.5,
                },
                "segregation": {"model": "none"},
                "time": dict(_TIME),
                "output": {"times": 4},
            },
            "vortex": {
                "scene": {
                    "name": "vortex",
                    "description": "level set: Rider-Kothe single vortex reversed at T/2 = 1 s (area and L1 shape "
                    "errors)",
                },
                "geometry": {"kind": "rectangle", "width": 1.0, "height": 1.0, "cell_size": 0.02},
                "domain": {"model": "conservative_level_set", "initial_shape": "disk"},
                "flow": {"model": "prescribed_flow", "kind": "single_vortex", "period": 2.0},
                "segregation": {"model": "none"},
                "time": dict(_TIME),
                "output": {"times": 4},
            },
        }

    def end_time(self, species: FinesTransport | None) -> float | None:
        """One period of a periodic flow (None for another flow)."""
        return float(self.scene.data["flow"]["period"]) if periodic(self.scene) else None

    def results(self, run: Run, stage: Path, figures: bool) -> dict[str, Any]:
        """Level-set numbers (area and L1 shape errors for periodic flows) and figures/interface.png."""
        level_set = next(sm for sm in run.manager.submodels if isinstance(sm, ConservativeLevelSet))
        out = level_set_results(run, level_set)
        if figures:
            plot_cell_field(
                run.manager.mesh,
                level_set.phi.value,
                stage / "figures" / "interface.png",
                "phi (-)",
                title=(
                    f"{run.scene.name}: phi at t = {run.manager.t:.3g} s; white: phi = 0.5, dashed red: initial"
                    + (
                        f"\narea error {out['area_error']:.1e}, L1 {out['shape_error_l1']:.2e} m^2"
                        if periodic(run.scene)
                        else ""
                    )
                ),
                cmap="cividis",
                vmin=0.0,
                vmax=1.0,
                interface=level_set.phi.value,
                reference_interface=level_set.phi_initial,
            )
        return out
