"""The field contract: the named variables that submodels exchange.

Every submodel reads and writes FiPy variables through one
:class:`FieldRegistry`, by name. The names and their meaning are fixed here,
so that a flow solver, a level set or a prescribed flow can replace one
another without the consumers noticing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

#: name -> (description, unit). A submodel may only provide names listed here.
FIELD_CONTRACT: dict[str, tuple[str, str]] = {
    "velocity": ("bulk velocity at cell centres (CellVariable, rank 1)", "m/s"),
    "face_velocity": (
        "bulk velocity at faces (FaceVariable, rank 1); its normal component times the "
        "face area is the volumetric flux used by every transport equation, and it is "
        "discretely divergence-free",
        "m/s",
    ),
    "shear_rate": ("|gamma_dot| = sqrt(2 D:D) at cell centres (CellVariable)", "1/s"),
    "phi": ("granular indicator, 0 = air, 1 = granular (CellVariable)", "1"),
    "phase_flux": (
        "net flux of phi through every face over the last step, time-averaged (FaceVariable, "
        "scalar, along FiPy's face normal, outward on the boundary): phi_new V = phi_old V - "
        "dt * (sum of the outward fluxes) holds exactly, re-initialisation included",
        "m^3/s",
    ),
    "density": ("blended density, eq. (3) (CellVariable)", "kg/m^3"),
    "viscosity": ("blended dynamic viscosity, eq. (3) (CellVariable)", "Pa s"),
    "pressure": ("pressure (CellVariable)", "Pa"),
    "theta": ("granular temperature (CellVariable)", "m^2/s^2"),
    "omega": ("mass fraction of fines in the granular phase (CellVariable)", "1"),
    "mean_diameter": ("local mass-averaged particle diameter (CellVariable)", "m"),
}


@dataclass
class FieldRegistry:
    """Named FiPy variables shared by the submodels of one scene.

    Parameters
    ----------
    mesh
        The :class:`fipyseg.geometry.SiloMesh` all fields live on.
    """

    mesh: Any

    def __post_init__(self) -> None:
        self._fields: dict[str, Any] = {}
        self._owner: dict[str, str] = {}
        self._law: dict[str, Any] = {}

    def provide(self, name: str, variable: Any, owner: str, law: Any = None) -> Any:
        """Register ``variable`` under ``name`` on behalf of submodel ``owner``.

        ``law`` optionally names the object that computes the field from others
        (e.g. the blended density from ``phi``), for consumers that need more
        than its cell values (:meth:`law`).
        """
        if name not in FIELD_CONTRACT:
            raise KeyError(f"field {name!r} is not part of the field contract ({', '.join(FIELD_CONTRACT)})")
        if name in self._fields:
            raise KeyError(f"field {name!r} is provided twice: by {self._owner[name]!r} and {owner!r}")
        self._fields[name] = variable
        self._owner[name] = owner
        if law is not None:
            self._law[name] = law
        return variable

    def __getitem__(self, name: str) -> Any:
        try:
            return self._fields[name]
        except KeyError:
            raise KeyError(
                f"field {name!r} has not been provided (have: {', '.join(self._fields) or 'none'})"
            ) from None

    def __contains__(self, name: str) -> bool:
        return name in self._fields

    def names(self) -> list[str]:
        """Names of the fields provided so far, in order of provision."""
        return list(self._fields)

    def owner(self, name: str) -> str:
        """Name of the submodel that provides ``name``."""
        return self._owner[name]

    def law(self, name: str) -> Any:
        """The object that computes field ``name`` from others, or None when its provider gave none."""
        return self._law.get(name)
