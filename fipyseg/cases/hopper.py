"""The hopper sector: steady converging flow of a wedge hopper (speed ~ 1/r), fed at omega0 from the top."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from ..geometry import HopperSectorGeometry
from .base import Case

if TYPE_CHECKING:
    from ..core.scene import Scene
    from ..physics import FinesTransport

#: ``t_end = "auto"`` of a radial hopper flow, in residence times (interior volume over the flow rate)
END_FACTOR = 2.0


class HopperSector(Case, name="hopper_sector"):
    """A wedge (or cone) of a hopper with a prescribed radial flow."""

    order = 20

    @classmethod
    def applies(cls, scene: Scene) -> bool:
        return isinstance(scene.geometry, HopperSectorGeometry)

    @classmethod
    def presets(cls) -> dict[str, dict[str, Any]]:
        return {
            "hopper-sector": {
                "scene": {
                    "name": "hopper-sector",
                    "description": "steady converging flow of a 30 deg wedge hopper (speed ~ 1/r), fed at omega0 "
                    "from the top",
                },
                "geometry": {"preset": "hopper-sector"},
                "mixture": {"d_fine": 0.521e-3, "d_coarse": 2.24e-3, "omega0": 0.2, "rho_bulk": 1450.0},
                "flow": {"model": "prescribed_flow", "kind": "radial_hopper", "flow_rate": 2e-4},
                "segregation": {"percolation": "combined", "k_law": "constant"},
                "time": {"t_end": "auto", "cfl": 1.0},
                "output": {"times": 20},
            }
        }

    def end_time(self, species: FinesTransport | None) -> float | None:
        """``END_FACTOR`` residence times of the radial hopper flow (None for another flow)."""
        flow = self.scene.data["flow"]
        if flow.get("kind") != "radial_hopper":
            return None
        return END_FACTOR * self.scene.geometry.interior_volume() / flow["flow_rate"]
