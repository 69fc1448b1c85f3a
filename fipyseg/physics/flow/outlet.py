"""The outlet: outlet laws (a registry, ``flow.outlet_mode``), Beverloo's rate and the outlet's plug outflow.

:func:`outlet_setup` turns the law of ``outlet_mode`` into the plug outflow
of the mesh's ``outlet`` boundary (:class:`OutletDischarge`). The laws:
``"velocity"`` (an imposed plug speed), ``"flow_rate"`` (an imposed
volumetric rate of the real outlet), ``"beverloo"`` (Beverloo's
correlation, :func:`beverloo_flow_rate`) and ``"closed"``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from fipy.tools.numerix import MA

from ...core.registry import Registered
from .operators import FlowGeometry

__all__ = [
    "BEVERLOO_C",
    "BEVERLOO_K",
    "BeverlooOutlet",
    "ClosedOutlet",
    "FlowRateOutlet",
    "OutletDischarge",
    "OutletLaw",
    "VelocityOutlet",
    "beverloo_flow_rate",
    "outlet_setup",
]

#: Beverloo's constants (Nedderman 1992): discharge coefficient C and empty-annulus factor k.
BEVERLOO_C, BEVERLOO_K = 0.58, 1.5


@dataclass(frozen=True)
class OutletDischarge:
    """What the outlet imposes (see :meth:`~fipyseg.physics.flow.NavierStokes.outlet_discharge`).

    Attributes
    ----------
    mode
        ``outlet_mode`` of the solver.
    velocity
        Plug outflow speed (m/s), downwards positive; 0 for a closed outlet.
    flow_rate
        Volumetric rate of the real (cylindrical) outlet (m^3/s): exactly
        through the mesh's outlet when axisymmetric, ``velocity * pi (D/2)^2``
        when planar.
    mass_rate
        ``flow_rate * rho_bulk`` (kg/s); NaN when no bulk density is known.
    outlet_diameter
        Outlet diameter D (m): twice the outlet radius (axisymmetric) or the
        outlet width (planar); NaN without an outlet.
    mesh_flux
        The flux through the mesh's outlet faces in the solver's units: m^2/s
        (per metre of depth) planar, m^3/s per radian axisymmetric.
    """

    mode: str
    velocity: float
    flow_rate: float
    mass_rate: float
    outlet_diameter: float
    mesh_flux: float


def beverloo_flow_rate(
    outlet_diameter: float,
    particle_diameter: float,
    rho_bulk: float,
    c: float = BEVERLOO_C,
    k: float = BEVERLOO_K,
    gravity: float = 9.81,
) -> float:
    """Beverloo's mass discharge rate ``W = C rho_b sqrt(g) (D0 - k d)^(5/2)`` (kg/s) of a circular outlet.

    Parameters
    ----------
    outlet_diameter
        Outlet diameter D0 (m).
    particle_diameter
        Mean particle diameter d (m).
    rho_bulk
        Bulk density rho_b of the granular material (kg/m^3).
    c, k
        Discharge coefficient C (-) and empty-annulus factor k (-), Nedderman (1992).
    gravity
        Magnitude of the gravitational acceleration g (m/s^2).

    Returns
    -------
    The mass rate (kg/s); 0 when the effective diameter ``D0 - k d`` is not
    positive (no flow: the outlet arches).
    """
    for name, value in (("outlet_diameter", outlet_diameter), ("particle_diameter", particle_diameter)):
        if not value > 0 or not math.isfinite(value):
            raise ValueError(f"{name} must be a finite number > 0 m, got {value!r}")
    if not rho_bulk > 0 or not math.isfinite(rho_bulk):
        raise ValueError(f"rho_bulk must be a finite number > 0 kg/m^3, got {rho_bulk!r}")
    if not gravity >= 0 or c < 0 or k < 0:
        raise ValueError("gravity, c and k must not be negative")
    effective = outlet_diameter - k * particle_diameter
    if effective <= 0.0:
        return 0.0
    return float(c * rho_bulk * math.sqrt(gravity) * effective**2.5)


class OutletLaw(Registered, kind="outlet law"):
    """What sets the outflow of the outlet: a registered law, picked by ``flow.outlet_mode``.

    A law gives the volumetric rate Q (m^3/s) of the real outlet, a
    cylindrical one of diameter D (the planar mesh's outlet width, MODEL.md
    §4), from the flow solver's parameters and the scene's mixture; the
    outlet's plug speed is Q over the outlet's area. The silo's steady
    discharge time (``time.t_end = "auto"``) comes from the same law. A
    plugin adds a law by subclassing with ``name=...``.
    """

    role = "outlet law"
    #: whether the law needs the mesh to have an ``outlet`` boundary
    needs_outlet: ClassVar[bool] = True
    #: whether the outlet lets anything out (a closed one has no discharge time)
    discharges: ClassVar[bool] = True

    def flow_rate(self, diameter: float, area: float, params: Mapping[str, Any], mixture: Any) -> float:
        """Q (m^3/s) through an outlet of diameter ``diameter`` (m) and area ``area`` (m^2)."""
        raise NotImplementedError

    def plug(self, diameter: float, area: float, params: Mapping[str, Any], mixture: Any) -> tuple[float, float]:
        """(plug speed (m/s), Q (m^3/s)); ``area`` is NaN where the mesh has no outlet."""
        rate = self.flow_rate(diameter, area, params, mixture)
        return rate / area, rate


class VelocityOutlet(OutletLaw, name="velocity"):
    """The plug speed ``outlet_velocity`` (m/s) imposed; Q is that speed times the outlet's area."""

    needs_outlet = False

    def flow_rate(self, diameter: float, area: float, params: Mapping[str, Any], mixture: Any) -> float:
        return float(params["outlet_velocity"]) * area

    def plug(self, diameter: float, area: float, params: Mapping[str, Any], mixture: Any) -> tuple[float, float]:
        velocity = float(params["outlet_velocity"])
        return velocity, velocity * area if math.isfinite(area) else 0.0


class FlowRateOutlet(OutletLaw, name="flow_rate"):
    """The volumetric rate ``outlet_flow_rate`` (m^3/s) of the real outlet imposed (a feeder)."""

    def flow_rate(self, diameter: float, area: float, params: Mapping[str, Any], mixture: Any) -> float:
        return float(params["outlet_flow_rate"])


class BeverlooOutlet(OutletLaw, name="beverloo"):
    """Beverloo's rate (:func:`beverloo_flow_rate`) for the outlet diameter, d and the bulk density.

    d and rho_b are ``particle_diameter`` and ``bulk_density`` where given,
    else the mixture's mean diameter and bulk density.
    """

    def flow_rate(self, diameter: float, area: float, params: Mapping[str, Any], mixture: Any) -> float:
        d = mixture_value(params, mixture, "particle_diameter", "mean_diameter")
        rho_b = mixture_value(params, mixture, "bulk_density", "rho_bulk")
        if d is None or rho_b is None:
            raise ValueError(
                "outlet_mode 'beverloo' needs particle_diameter and bulk_density (params or context mixture)"
            )
        c, k, g = params["beverloo_c"], params["beverloo_k"], params["gravity"]
        return beverloo_flow_rate(diameter, d, rho_b, c, k, g) / rho_b


class ClosedOutlet(OutletLaw, name="closed"):
    """No outflow: the outlet is a no-slip wall."""

    needs_outlet = False
    discharges = False

    def flow_rate(self, diameter: float, area: float, params: Mapping[str, Any], mixture: Any) -> float:
        return 0.0

    def plug(self, diameter: float, area: float, params: Mapping[str, Any], mixture: Any) -> tuple[float, float]:
        return 0.0, 0.0


def outlet_setup(
    geo: FlowGeometry, silo_mesh: Any, outlet_mask: np.ndarray, params: Mapping[str, Any], mixture: Any
) -> OutletDischarge:
    """The plug velocity of the outlet from ``outlet_mode`` (see :class:`OutletDischarge`).

    ``params`` are the flow solver's (``outlet_mode``, ``outlet_velocity``,
    ``outlet_flow_rate``, the Beverloo constants, ``gravity``,
    ``particle_diameter`` and ``bulk_density``); ``mixture`` (or None) gives
    the particle diameter and bulk density the parameters do not.
    """
    mode = params["outlet_mode"]
    faces = np.flatnonzero(outlet_mask)
    mesh_area = float(geo.area[faces].sum())  # m (planar) or m^2 per radian (axisymmetric)
    diameter = outlet_diameter_of(silo_mesh, faces, geo.axisymmetric)
    real_area = math.nan
    if faces.size:
        real_area = 2.0 * math.pi * mesh_area if geo.axisymmetric else math.pi * (0.5 * diameter) ** 2
    rho_b = mixture_value(params, mixture, "bulk_density", "rho_bulk")
    law = OutletLaw.lookup(mode, "flow.outlet_mode")()
    if law.needs_outlet and not faces.size:
        raise ValueError(f"outlet_mode {mode!r} needs a mesh with an 'outlet' boundary")
    velocity, rate = law.plug(diameter, real_area, params, mixture)
    mass_rate = rate * rho_b if rho_b is not None else math.nan
    return OutletDischarge(mode, velocity, rate, mass_rate, diameter, velocity * mesh_area)


def mixture_value(params: Mapping[str, Any], mixture: Any, param: str, attribute: str) -> float | None:
    """A parameter if given, else the context mixture's attribute (a method is called), else None."""
    if params.get(param) is not None:
        return float(params[param])
    if mixture is None or not hasattr(mixture, attribute):
        return None
    value = getattr(mixture, attribute)
    return float(value() if callable(value) else value)


def outlet_diameter_of(silo_mesh: Any, faces: np.ndarray, axisymmetric: bool) -> float:
    """Outlet diameter (m): the geometry's ``outlet_width`` if it has one, else from the outlet vertices."""
    if not faces.size:
        return math.nan
    width = getattr(getattr(silo_mesh, "geometry", None), "outlet_width", None)
    if width is not None:
        return float(width)
    m = silo_mesh.mesh
    verts = np.asarray(MA.filled(m.faceVertexIDs, 0))[:2, faces].ravel()
    x = np.asarray(m.vertexCoords, dtype=float)[0, verts]
    return float(2.0 * x.max()) if axisymmetric else float(x.max() - x.min())
