"""The lid-driven square cavity: a verification of the flow solver against Ghia, Ghia & Shin (1982)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..output import plot_cavity_centerlines
from ..physics import LidDrivenCavity
from ..physics.flow import cavity_centerlines, ghia_re100_rms
from .base import Case

if TYPE_CHECKING:
    from ..runner import Run
    from ..scene import Scene

#: the Reynolds number of Ghia et al.'s tabulated centre lines that the run is compared with
GHIA_REYNOLDS = 100.0


class Cavity(Case, name="cavity"):
    """A flow of the ``lid_driven_cavity`` model (or a subclass): centre lines, and their error at Re = 100."""

    order = 30

    @classmethod
    def applies(cls, scene: Scene) -> bool:
        from ..core.submodel import FlowModel

        model = scene.data["flow"]["model"]
        return model != "none" and issubclass(FlowModel.lookup(model), LidDrivenCavity)

    @classmethod
    def presets(cls) -> dict[str, dict[str, Any]]:
        return {
            "cavity": {
                "scene": {
                    "name": "cavity",
                    "description": "lid-driven square cavity (Re = 100 by default), centre lines against Ghia et al. "
                    "1982",
                },
                "geometry": {"preset": "cavity"},
                "domain": {"model": "none"},
                "flow": {"model": "lid_driven_cavity", "reynolds": 100.0},
                "segregation": {"model": "none"},
                # two implicit steps of 1000 lid times: the transient term is negligible, each step a steady solve
                "time": {"t_end": 2000.0, "dt": 1000.0, "adaptive": False, "max_sweeps": 40},
                "output": {"times": 2},
            }
        }

    def results(self, run: Run, stage: Path, figures: bool) -> dict[str, Any]:
        """centerlines.csv (line,x,y,u,v in lid units), and the RMS error against Ghia at Re = 100."""
        cavity = next(sm for sm in run.manager.submodels if isinstance(sm, LidDrivenCavity))
        rows = cavity_centerlines(run.manager.mesh, cavity.velocity.value, cavity.p["lid_velocity"])
        with open(stage / "centerlines.csv", "w") as fh:
            fh.write("line,x,y,u,v\n")
            fh.writelines(f"{line},{x:.6g},{y:.6g},{u:.9g},{v:.9g}\n" for line, x, y, u, v in rows)
        out: dict[str, Any] = {"reynolds": cavity.p["reynolds"], "centerline_points_per_line": len(rows) // 2}
        if cavity.p["reynolds"] == GHIA_REYNOLDS:
            out["ghia_rms_u"] = ghia_re100_rms(run.manager.mesh, cavity.velocity.value, cavity.p["lid_velocity"])
        out.update(cavity.diagnostics())
        if figures:
            plot_cavity_centerlines(rows, stage / "figures" / "centerlines.png", cavity.p["reynolds"])
        return out
