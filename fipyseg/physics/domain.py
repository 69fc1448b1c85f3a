"""Fixed granular domain: phi given once, no free-surface equation is built.

Also the blended density of eq. (3) of MODEL.md, shared with the level set:
``rho = rho_a + (rho_g - rho_a) phi`` (kg/m^3), provided as the ``density``
field only when a scene gives both ``granular_density`` and ``air_density``.
"""

from __future__ import annotations

from typing import Any

import fipy as fp
import numpy as np

from ..core.fields import FieldRegistry
from ..core.registry import Param
from ..core.submodel import DomainModel
from ..errors import SceneError

#: Parameters of the blended density, shared by every submodel that provides ``phi``.
DENSITY_PARAMS: dict[str, Param] = {
    "granular_density": Param(
        None,
        float,
        0.0,
        1e5,
        open_low=True,
        unit="kg/m^3",
        doc=r":math:`\rho_g`, the bulk density of the granular phase; with ``air_density``, the submodel provides the "
        r"blended ``density`` :math:`\rho_a + (\rho_g - \rho_a)\phi`; default: none, no ``density`` field (the "
        "silo discharge scenes set ``mixture.rho_bulk``)",
    ),
    "air_density": Param(
        None,
        float,
        0.0,
        1e5,
        open_low=True,
        unit="kg/m^3",
        doc=r":math:`\rho_a`, the density of the air (1.2 for air); with ``granular_density``, the submodel provides "
        "the blended ``density``; default: none, no ``density`` field (the silo discharge scenes set 1.2)",
    ),
}


def check_density_pair(params: dict[str, Any], field: str) -> dict[str, Any]:
    """Refuse one of ``granular_density`` / ``air_density`` without the other (:class:`SceneError`)."""
    given = {k: params.get(k) is not None for k in DENSITY_PARAMS}
    if given["granular_density"] != given["air_density"]:
        missing = "air_density" if given["granular_density"] else "granular_density"
        other = "granular_density" if missing == "air_density" else "air_density"
        raise SceneError(
            f"{field}.{missing}", f"is required when {field}.{other} is given (both in kg/m^3, or neither)"
        )
    return params


#: |s| beyond which the profile 1 / (1 + exp(-s)) rounds to 0 or to within 3e-16 of 1
PROFILE_LIMIT = 36.0


def profile_coordinate(phi: np.ndarray) -> np.ndarray:
    """``s = ln(phi / (1 - phi))`` (1) of the level set's profile ``phi = 1 / (1 + exp(-s))``, within +-36.

    ``s`` is minus the signed distance to the interface over its width eps; phi
    outside [0, 1] (round-off of the advection) is read as its bound.
    """
    phi = np.clip(np.asarray(phi, dtype=float), 0.0, 1.0)
    with np.errstate(divide="ignore"):  # phi = 0 or 1 give -inf or +inf on purpose, clipped here
        return np.clip(np.log(phi) - np.log1p(-phi), -PROFILE_LIMIT, PROFILE_LIMIT)


class BlendedDensity:
    """The ``density`` field ``rho_a + (rho_g - rho_a) phi`` (kg/m^3) of a submodel that provides ``phi``.

    Parameters
    ----------
    granular_density, air_density
        rho_g and rho_a (kg/m^3).
    """

    def __init__(self, granular_density: float, air_density: float) -> None:
        self.granular_density = float(granular_density)
        self.air_density = float(air_density)
        self.variable: fp.CellVariable | None = None

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> BlendedDensity | None:
        """The blend of a submodel's parameters, or None when they give no densities."""
        if params.get("granular_density") is None or params.get("air_density") is None:
            return None
        return cls(params["granular_density"], params["air_density"])

    def values(self, phi: np.ndarray) -> np.ndarray:
        """rho (kg/m^3) for the indicator values ``phi``."""
        return self.air_density + (self.granular_density - self.air_density) * np.asarray(phi, dtype=float)

    def provide(self, phi: fp.CellVariable, fields: FieldRegistry, owner: str) -> fp.CellVariable:
        """Create the ``density`` CellVariable from ``phi`` and register it on behalf of ``owner``."""
        self.variable = fp.CellVariable(mesh=phi.mesh, name="density", value=self.values(phi.value))
        fields.provide("density", self.variable, owner, law=self)
        return self.variable

    def segment_means(self, phi0: np.ndarray, phi1: np.ndarray, weight0: np.ndarray) -> np.ndarray:
        """Mean density (kg/m^3) along the lines between cells of indicator ``phi0`` and ``phi1``.

        ``phi`` is taken to follow the level set's equilibrium profile
        ``1 / (1 + exp(-s))`` with ``s`` linear along each line, so the mean of
        ``phi`` is ``(softplus(s1) - softplus(s0)) / (s1 - s0)``. For a layer of
        one width whose level lines are level (a bed at rest), ``rho_f g.(x1 -
        x0)`` is then exactly the difference of one potential between the two
        cells, which a pressure balances to round-off; the crossing-point
        weighting ``weight0 rho0 + (1 - weight0) rho1`` is exact only for a
        density that jumps at the face. Where both ends are saturated on
        opposite sides (a jump sharper than the arithmetic resolves) that
        weighting is kept, and ``phi`` outside [0, 1] (round-off of the
        advection) is read as its bound.
        """
        phi0, phi1 = np.clip(phi0, 0.0, 1.0), np.clip(phi1, 0.0, 1.0)
        s0, s1 = profile_coordinate(phi0), profile_coordinate(phi1)
        ds = s1 - s0
        small = np.abs(ds) < 1e-3
        mid = 0.5 * (s0 + s1)
        sig = 1.0 / (1.0 + np.exp(-mid))
        # the mean of the logistic over a short interval: sigma(m) + sigma''(m) ds^2 / 24
        near = sig + sig * (1.0 - sig) * (1.0 - 2.0 * sig) * ds**2 / 24.0
        far = (np.logaddexp(0.0, s1) - np.logaddexp(0.0, s0)) / np.where(small, 1.0, ds)
        mean_phi = np.where(small, near, far)
        jump = (np.abs(s0) >= PROFILE_LIMIT) & (np.abs(s1) >= PROFILE_LIMIT) & (s0 * s1 < 0.0)
        mean_phi = np.where(jump, weight0 * phi0 + (1.0 - weight0) * phi1, mean_phi)
        return self.values(mean_phi)

    def update(self, phi: np.ndarray) -> None:
        """Recompute the field from the current ``phi``."""
        if self.variable is not None:
            self.variable.setValue(self.values(phi))


class FixedDomain(DomainModel, name="fixed_domain"):
    """phi = 1 below ``fill_height`` (m; default: everywhere), 0 above; constant in time.

    With ``granular_density`` and ``air_density`` (kg/m^3) it also provides
    the blended ``density`` of eq. (3).
    """

    description = "a fixed fill: phi = 1 below a height, no level-set equation"
    provides = ("phi",)
    params = {
        "fill_height": Param(
            None, float, 0.0, None, unit="m", doc="top of the granular region; default: the whole domain"
        ),
        **DENSITY_PARAMS,
    }

    def __init__(self, **params: Any) -> None:
        super().__init__(**check_density_pair(params, "domain"))
        self.density = BlendedDensity.from_params(params)
        if self.density is not None:
            self.provides = ("phi", "density")

    @classmethod
    def resolve_params(cls, given: dict[str, Any] | None, field: str) -> dict[str, Any]:
        """Validate the parameters (see :meth:`Registered.resolve_params`), densities given in pairs."""
        return check_density_pair(super().resolve_params(given, field), field)

    def setup(self, mesh: Any, fields: FieldRegistry, context: dict[str, Any]) -> None:
        super().setup(mesh, fields, context)
        y = mesh.mesh.cellCenters.value[1]
        top = self.p.get("fill_height")
        value = 1.0 if top is None else (y <= top).astype(float)
        self.phi = fp.CellVariable(mesh=mesh.mesh, name="phi", value=value, hasOld=True)
        fields.provide("phi", self.phi, self.name)
        if self.density is not None:
            self.density.provide(self.phi, fields, self.name)
