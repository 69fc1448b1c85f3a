"""Boundary conditions of the flow solver and the classification of the boundary faces.

The conditions (:class:`VelocityBC`, :class:`SlipBC`, :class:`PressureBC`)
are objects over a set of exterior faces (a :data:`FaceSelector`); faces not
covered get the defaults of their boundary name (:func:`default_conditions`).
:func:`classify_faces` turns them into per-face arrays
(:class:`BoundaryFaces`), and :func:`wall_friction` and
:func:`wall_velocity` give the Navier-slip walls' friction and velocity.
What the outlet imposes is an outlet law (:mod:`~fipyseg.physics.flow.outlet`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .operators import FlowGeometry

#: A set of boundary faces: a boundary name of the SiloMesh, a boolean array
#: over all faces, or a callable ``(x_face, y_face) -> bool array`` (m).
FaceSelector = str | np.ndarray | Callable[[np.ndarray, np.ndarray], np.ndarray]

@dataclass(frozen=True)
class VelocityBC:
    """Imposed velocity ``(u, v)`` (m/s) on the selected faces (walls, lid, inflow, outlet)."""

    where: FaceSelector
    u: float = 0.0
    v: float = 0.0


@dataclass(frozen=True)
class SlipBC:
    """Impermeable wall with Navier slip ``u_t - U_t = slip_length * du_t/dn`` (n into the fluid).

    ``slip_length`` (m): 0 is no slip, ``math.inf`` free slip (also a symmetry
    axis). ``(u, v)`` (m/s) is the wall velocity; only its tangential part may
    be non-zero for an impermeable wall, its normal part is imposed as given.
    ``phase``: scale the wall friction by ``phi`` of the wall cell when a
    ``phi`` field exists (free slip in air, ``slip_length`` in granular material).
    """

    where: FaceSelector
    slip_length: float
    u: float = 0.0
    v: float = 0.0
    phase: bool = False


@dataclass(frozen=True)
class PressureBC:
    """Open boundary: pressure ``p`` (Pa) imposed, zero viscous traction ("do nothing")."""

    where: FaceSelector
    p: float = 0.0


BoundaryCondition = VelocityBC | SlipBC | PressureBC


@dataclass(frozen=True, eq=False)
class BoundaryFaces:
    """Per boundary face: its kind (velocity or pressure), slip length, wall velocity and pressure.

    Attributes
    ----------
    outlet_mask
        The faces of the ``outlet`` boundary (bool, all faces).
    is_pressure
        Pressure (open) faces; the other boundary faces are velocity (incl. slip) faces (bool, all faces).
    slip
        Navier slip length (m, all faces; ``math.inf`` free slip).
    phase_wall
        Slip faces whose friction is scaled by ``phi`` (bool, all faces).
    wall_u
        Imposed (wall) velocity (m/s), shape (2, n_faces).
    p_bnd
        Imposed pressure (Pa, all faces).
    bp, bv
        Indices into the geometry's boundary faces ``fb`` of the pressure and the velocity faces.
    wall_friction0
        Friction factor ``d_n / (lambda + d_n)`` of every velocity face (-): 1 no slip, 0 free slip.
    """

    outlet_mask: np.ndarray
    is_pressure: np.ndarray
    slip: np.ndarray
    phase_wall: np.ndarray
    wall_u: np.ndarray
    p_bnd: np.ndarray
    bp: np.ndarray
    bv: np.ndarray
    wall_friction0: np.ndarray


def face_mask(geo: FlowGeometry, silo_mesh: Any, where: FaceSelector) -> np.ndarray:
    """The exterior faces selected by ``where`` (bool, all faces)."""
    exterior = np.zeros(geo.n_faces, dtype=bool)
    exterior[geo.fb] = True
    if isinstance(where, str):
        mask = np.asarray(silo_mesh.boundaries[where], dtype=bool)
    elif callable(where):
        mask = np.asarray(where(geo.xf[0], geo.xf[1]), dtype=bool)
    else:
        mask = np.asarray(where, dtype=bool)
    return mask & exterior


def outlet_faces(geo: FlowGeometry, silo_mesh: Any) -> np.ndarray:
    """The faces of the mesh's ``outlet`` boundary (bool, all faces; none without one)."""
    names = getattr(silo_mesh, "boundaries", {})
    return face_mask(geo, silo_mesh, "outlet") if "outlet" in names else np.zeros(geo.n_faces, dtype=bool)


def default_conditions(
    silo_mesh: Any, slip_length: float, phase_walls: bool, outlet_velocity: float
) -> list[BoundaryCondition]:
    """The conditions of the boundary names the mesh has, before the user's.

    ``wall`` a Navier slip wall with ``slip_length`` (m; its friction scaled
    by ``phi`` when ``phase_walls``), ``top`` atmospheric pressure p = 0,
    ``outlet`` a plug outflow of ``outlet_velocity`` (m/s, downwards
    positive), ``axis`` symmetry (free slip).
    """
    defaults: list[BoundaryCondition] = []
    names = getattr(silo_mesh, "boundaries", {})
    if "wall" in names:
        defaults.append(SlipBC("wall", slip_length, phase=phase_walls))
    if "top" in names:
        defaults.append(PressureBC("top", 0.0))
    if "outlet" in names:
        defaults.append(VelocityBC("outlet", 0.0, -outlet_velocity))
    if "axis" in names:
        defaults.append(SlipBC("axis", math.inf))
    return defaults


def classify_faces(
    geo: FlowGeometry, silo_mesh: Any, conditions: Sequence[BoundaryCondition], outlet_mask: np.ndarray
) -> BoundaryFaces:
    """Per boundary face: kind (velocity or pressure), slip length, wall velocity, pressure.

    ``conditions`` are applied in order (later entries win on shared faces).
    """
    nf = geo.n_faces
    is_pressure = np.zeros(nf, dtype=bool)  # otherwise: velocity (incl. slip) face
    slip = np.zeros(nf)
    phase_wall = np.zeros(nf, dtype=bool)
    wall_u = np.zeros((2, nf))
    p_bnd = np.zeros(nf)
    for bc in conditions:
        mask = face_mask(geo, silo_mesh, bc.where)
        if isinstance(bc, PressureBC):
            is_pressure[mask] = True
            p_bnd[mask] = bc.p
        else:
            is_pressure[mask] = False
            slip[mask] = bc.slip_length if isinstance(bc, SlipBC) else 0.0
            phase_wall[mask] = isinstance(bc, SlipBC) and bc.phase
            wall_u[:, mask] = np.array([[bc.u], [bc.v]])
    pb = is_pressure[geo.fb]
    bp, bv = np.flatnonzero(pb), np.flatnonzero(~pb)  # indices into fb
    # friction factor of a Navier wall, d_n / (lambda + d_n): 1 no slip, 0 free slip
    lam, dn = slip[geo.fb[bv]], geo.dn_bnd[bv]
    finite = np.where(np.isinf(lam), 0.0, lam)
    wall_friction0 = np.where(np.isinf(lam), 0.0, dn / (finite + dn))
    return BoundaryFaces(outlet_mask, is_pressure, slip, phase_wall, wall_u, p_bnd, bp, bv, wall_friction0)


# -- walls -----------------------------------------------------------------------------
def wall_friction(geo: FlowGeometry, faces: BoundaryFaces, phi_field: Any | None) -> np.ndarray:
    """Friction factor ``g = d_n / (lambda + d_n)`` of every velocity face (-), times ``phi`` on phase walls.

    1 is no slip, 0 free slip; the tangential wall conductance is
    ``eta A g / d_n``. ``phi`` (clipped to [0, 1]) is the wall cell's value
    of the ``phi_field`` (a FiPy cell variable), when there is one.
    """
    g = faces.wall_friction0
    if phi_field is None:
        return g
    phase = faces.phase_wall[geo.fb[faces.bv]]
    if not phase.any():
        return g
    phi = np.clip(np.asarray(phi_field.value, dtype=float)[geo.cb[faces.bv]], 0.0, 1.0)
    return np.where(phase, g * phi, g)


def wall_velocity(geo: FlowGeometry, faces: BoundaryFaces, friction: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Velocity (2, n_velocity_faces) (m/s) on the velocity faces implied by the BCs and cell values ``u`` (m/s).

    ``friction`` is the friction factor of the velocity faces (:func:`wall_friction`): the
    cell's share of the tangential wall velocity is ``1 - friction``.
    """
    f, c = geo.fb[faces.bv], geo.cb[faces.bv]
    n = geo.normal[:, f]
    share, t = 1.0 - friction, geo.tangent[:, f]
    wall = faces.wall_u[:, f]
    un_wall = (wall * n).sum(axis=0)
    ut_wall = (wall * t).sum(axis=0)
    ut_cell = (u[:, c] * t).sum(axis=0)
    # u_b = (lam u_P + dn U_w) / (lam + dn) along t; lam = inf: u_b = u_P
    ut = share * ut_cell + (1.0 - share) * ut_wall
    return un_wall * n + ut * t
