"""Assembly of the coupled (u, v, p) system of one sweep as a sum of named operators.

Eq. (2) integrated over each cell (N, per radian axisymmetric) and eq. (1),

    rho V (u - u_old)/dt + rho u.grad u - div[eta (grad u + grad u^T)] + V grad p = V rho g,
    sum_f F_f = 0,

from the face forces of pressure and gravity (:func:`pressure_gravity`), the
Rhie-Chow face fluxes (:func:`rhie_chow_fluxes`), the viscous tractions
(:func:`~.viscous.viscous_tractions`, with the transpose and tangential terms and the
wall friction) and the inertia (:func:`inertia_terms`), joined into 3 x 3
sparse blocks by :func:`assemble_blocks`. The numerical method is described
in :mod:`fipyseg.physics.flow`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..domain import PROFILE_LIMIT, profile_coordinate
from .boundary import BoundaryFaces
from .gradients import TangentialDerivatives
from .operators import FlowGeometry, FlowOperators, _row_scale, _sparse
from .viscous import face_viscosity, viscous_conductance, viscous_tractions, wall_conductance


# -- pressure and gravity ---------------------------------------------------------------
def gravity_face_density(
    geo: FlowGeometry,
    ops: FlowOperators,
    faces: BoundaryFaces,
    rho: np.ndarray,
    rho_f: np.ndarray,
    mode: str,
    law: Any,
    phi_field: Any,
) -> np.ndarray:
    """rho (kg/m^3) of the force rho g.(x_N - x_P) on the interior faces, then the pressure faces.

    ``mode = "profile"`` (``face_density``) with a density blended from ``phi`` (the
    level set's; ``law`` the density's law, ``phi_field`` the ``phi`` cell variable):
    the mean along the centre line of the level set's profile
    (:meth:`~fipyseg.physics.domain.BlendedDensity.segment_means`); on a
    pressure face from the cell to the face, the face's profile coordinate
    extrapolated with the cell's least-squares gradient of it. A level
    layering of one width is then balanced by a pressure to round-off.
    Otherwise the crossing-point weighting ``rho_f`` and, on pressure faces,
    the cell's density ``rho``.
    """
    cells_b = geo.cb[faces.bp]
    if mode != "profile" or law is None or phi_field is None:
        return np.r_[rho_f, rho[cells_b]]
    phi = np.asarray(phi_field.value, dtype=float)
    interior = law.segment_means(phi[geo.c0], phi[geo.c1], geo.path0)
    coordinate = profile_coordinate(phi)
    grad = [g_k @ coordinate for g_k in ops.scalar_grad]
    d_b = geo.d_bnd[:, faces.bp]
    s_face = coordinate[cells_b] + grad[0][cells_b] * d_b[0] + grad[1][cells_b] * d_b[1]
    phi_face = 1.0 / (1.0 + np.exp(-np.clip(s_face, -PROFILE_LIMIT, PROFILE_LIMIT)))
    boundary = law.segment_means(phi[cells_b], phi_face, np.ones(cells_b.size))
    return np.r_[interior, boundary]


def pressure_gravity(
    geo: FlowGeometry, ops: FlowOperators, faces: BoundaryFaces, rho_force: np.ndarray, gravity: float
) -> tuple[np.ndarray, list[np.ndarray]]:
    """grad p - rho g, face by face: the cell force per volume is ``f = -G p + b`` (``G`` = ``ops.grad_p``).

    Returns the constant part of the face forces ``R_f`` (interior faces,
    then pressure faces; N/m^3 with ``rho_force`` (kg/m^3) the density of
    :func:`gravity_face_density`, ``gravity`` = |g| in m/s^2 along -y, the
    imposed pressure of the open faces) and ``b_k`` (N/m^3), its
    reconstruction to the cells.
    """
    g = np.array([0.0, -gravity])
    const = (
        rho_force * (g @ ops.d_force) - np.r_[np.zeros(geo.fi.size), faces.p_bnd[geo.fb[faces.bp]]]
    ) / ops.dist_force
    body = [rx @ const for rx in ops.force_recon]  # b_k (N/m^3)
    return const, body


# -- face fluxes (Rhie-Chow) ------------------------------------------------------------
def stabilisation_time(
    geo: FlowGeometry,
    faces: BoundaryFaces,
    rho: np.ndarray,
    eta: np.ndarray,
    c_visc: np.ndarray,
    u_lag: np.ndarray,
    unsteady: float,
    inertia: bool,
    stabilisation: float,
) -> np.ndarray:
    """tau (m^3 s/kg) per cell: the inverse of the momentum diagonal per volume.

    I.e. the velocity a unit force per volume produces, times
    ``stabilisation``: transient ``rho / dt`` (``unsteady`` = 1/dt, 1/s),
    viscous (the two-point conductances ``c_visc`` and the walls) and, with
    ``inertia``, ``rho |u| / h`` of the last sweep's velocity ``u_lag`` (m/s).
    """
    # tau (m^3 s/kg): the inverse of the momentum diagonal per volume, i.e. the velocity a
    # unit force per volume produces; faces take the mean of their two cells
    nc, bv = geo.n_cells, faces.bv
    vol, area_b = geo.volume, geo.area[geo.fb]
    visc_diag = np.bincount(geo.c0, c_visc, minlength=nc) + np.bincount(geo.c1, c_visc, minlength=nc)
    visc_diag += np.bincount(geo.cb[bv], eta[geo.cb[bv]] * area_b[bv] / geo.dn_bnd[bv], minlength=nc)
    speed_c = np.sqrt((u_lag**2).sum(axis=0))
    a_c = rho * unsteady + visc_diag / vol + inertia * rho * speed_c / np.sqrt(geo.planar_area)
    return stabilisation / a_c


def rhie_chow_fluxes(
    geo: FlowGeometry,
    ops: FlowOperators,
    faces: BoundaryFaces,
    *,
    tau_c: np.ndarray,
    rho: np.ndarray,
    unsteady: float,
    const: np.ndarray,
    body: list[np.ndarray],
    rhie_chow: bool,
    old: Mapping[str, np.ndarray],
    derivatives: tuple | None,
) -> tuple[sp.csr_matrix, sp.csr_matrix, sp.csr_matrix, np.ndarray]:
    """Face fluxes ``F = Fu u + Fv v + Fp p + F0`` (m^2/s, m^3/s per radian axisymmetric), FiPy's face order.

    Interior: ``A [u_f.n + tau_f R_f - (tau f)_f.dhat]``, ``R_f = (-dif p + const) / d``.
    Rhie-Chow (``rhie_chow``) subtracts the interpolated cell term (tau f)
    (nothing is left for a linear pressure) and adds the transient part
    (``unsteady`` = 1/dt, the ``old`` step's velocity and flux);
    Brezzi-Pitkaranta keeps the compact face force alone (a pressure
    Laplacian). ``tau_c`` from :func:`stabilisation_time`, ``const`` and
    ``body`` from :func:`pressure_gravity`, ``derivatives`` the tangential
    face derivatives (:class:`~.gradients.TangentialDerivatives`) or None.
    """
    nf = geo.n_faces
    fi, fb, bp, bv = geo.fi, geo.fb, faces.bp, faces.bv
    area_i, area_b = geo.area[fi], geo.area[fb]
    n_i, n_b = geo.normal[:, fi], geo.normal[:, fb]
    tau_i = ops.interp @ tau_c
    tau_b = tau_c[geo.cb[bp]]
    ni_ = fi.size
    # interior: A [u_f.n + tau_f R_f - (tau f)_f.dhat], R_f = (-dif p + const) / d.
    # Rhie-Chow subtracts the interpolated cell term (tau f) (nothing is left for a linear
    # pressure); Brezzi-Pitkaranta keeps the compact face force alone (a pressure Laplacian)
    # in FiPy's face order: interior rows A tau_f R_f, pressure-face rows A tau_P R_b
    tau_face = np.zeros(nf)
    tau_face[fi] = area_i * tau_i / geo.dist_int
    tau_face[fb[bp]] = area_b[bp] * tau_b / geo.dist_bnd[bp]
    flux_p = _row_scale(ops.rc_dp_all, tau_face)
    flux_0 = np.zeros(nf)
    flux_0[fi] = area_i * tau_i * const[:ni_]
    flux_0[fb[bp]] = area_b[bp] * tau_b * const[ni_:]
    if rhie_chow:
        # tau_P f_P: the velocity a cell force alone would produce, interpolated (the
        # Rhie-Chow "H/a" form); interpolating f and multiplying by tau_f instead is unstable
        # in time at a density jump
        rc_body = [rx @ const for rx in ops.force_ls] if ops.gauss_green else body
        tau_g = [_row_scale(gp, tau_c) for gp in ops.rc_grad_p]
        flux_p = flux_p + ops.f_dot_all[0] @ tau_g[0] + ops.f_dot_all[1] @ tau_g[1]
        flux_0 -= ops.f_dot_all[0] @ (tau_c * rc_body[0]) + ops.f_dot_all[1] @ (tau_c * rc_body[1])
    if rhie_chow and unsteady:
        # transient part of the momentum interpolation (Choi 1999): the old face flux
        # replaces the interpolated old cell velocities
        u_old_c = old["velocity"]
        un_old = np.divide(old["flux"], geo.area, out=np.zeros(nf), where=geo.area > 0)
        w_old = tau_c * rho * unsteady
        ubar_old = (ops.interp @ (w_old * u_old_c[0])) * n_i[0] + (ops.interp @ (w_old * u_old_c[1])) * n_i[1]
        # the weight of the old face flux is the face mean of the cells' tau rho / dt (<= 1):
        # tau_f rho_f / dt instead is >> 1 at a density jump and amplifies the old flux
        flux_0[fi] += area_i * ((ops.interp @ w_old) * un_old[fi] - ubar_old)
    # velocity: interior A n.u at x_I, pressure faces A n.u_P; plus the skewness correction
    # A n.(x_f - x_I).t du/dt (interior) and A n.(x_f - x_P).t du/dt (open faces, du/dn = 0)
    flux_vel = list(ops.flux_vel_base)
    flux_0[fb[bv]] = area_b[bv] * (faces.wall_u[:, fb[bv]] * n_b[:, bv]).sum(axis=0)
    if derivatives is not None and ops.skew_all.any():
        dt_op, dt_const = derivatives[0], derivatives[1]
        an_skew = geo.area * geo.normal * ops.skew_all
        for m in range(2):
            flux_vel[m] = flux_vel[m] + _row_scale(dt_op[0][m], an_skew[0]) + _row_scale(dt_op[1][m], an_skew[1])
        flux_0 += an_skew[0] * dt_const[0] + an_skew[1] * dt_const[1]
    flux_u, flux_v = flux_vel
    return flux_u, flux_v, flux_p, flux_0


# -- inertia ----------------------------------------------------------------------------
@dataclass
class InertiaTerms:
    """rho (u.grad u) of one sweep: the cell operators and right-hand sides (N, per radian axisymmetric).

    ``conv`` the interior-face convection (cells x cells, both velocity
    components), ``newton[i]`` the Newton terms of component i in all
    unknowns (cells x 3 cells), ``conv_b_diag``/``conv_b_rhs`` the inflow
    through velocity faces; None and zeros without inertia.
    """

    conv: sp.csr_matrix | None
    newton: list
    newton_rhs: list
    conv_b_diag: np.ndarray
    conv_b_rhs: np.ndarray

    @classmethod
    def none(cls, n_cells: int) -> InertiaTerms:
        """No inertia (Stokes flow)."""
        nc = n_cells
        return cls(None, [None, None], [np.zeros(nc), np.zeros(nc)], np.zeros(nc), np.zeros((2, nc)))


def inertia_terms(
    geo: FlowGeometry,
    faces: BoundaryFaces,
    *,
    rho: np.ndarray,
    rho_f: np.ndarray,
    u_lag: np.ndarray,
    last_flux: np.ndarray,
    fluxes: tuple,
    convection: str,
    linearization: str,
) -> InertiaTerms:
    """Inertia rho (u.grad u), non-conservative ``rho_f F_f (u_f - u_P)``, face value central or upwind.

    Linearised about the last sweep (velocity ``u_lag`` in m/s, face flux
    ``last_flux``): ``"picard"`` with the last flux, ``"newton"`` adding
    ``(rho_f (F_new - F_lag)) (u_f - u_cell)`` with the new flux
    ``fluxes`` of :func:`rhie_chow_fluxes`. ``rho_f`` (kg/m^3) the interior
    face density, ``rho`` the cells'.
    """
    nc, fi = geo.n_cells, geo.fi
    c0, c1 = geo.c0, geo.c1
    fv_, cv_ = geo.fb[faces.bv], geo.cb[faces.bv]
    flux_u, flux_v, flux_p, flux_0 = fluxes
    out = InertiaTerms.none(nc)
    mass = rho_f * last_flux[fi]
    beta = geo.alpha if convection == "central" else (mass > 0).astype(float)
    k = np.arange(fi.size)
    # cell 0: m (1 - beta)(phi_1 - phi_0); cell 1: -m beta (phi_0 - phi_1)
    a0, a1 = mass * (1.0 - beta), mass * beta
    out.conv = _sparse(
        np.r_[c0, c0, c1, c1],
        np.r_[c0, c1, c1, c0],
        np.r_[-a0, a0, a1, -a1],
        (nc, nc),
    )
    # inflow through velocity faces: m_b (U_w - u_P), m_b < 0
    m_b = np.minimum(rho[cv_] * flux_0[fv_], 0.0)
    out.conv_b_diag = np.bincount(cv_, -m_b, minlength=nc)
    for i in range(2):
        out.conv_b_rhs[i] = np.bincount(cv_, -m_b * faces.wall_u[i, fv_], minlength=nc)
    if linearization == "newton":
        # + (rho_f (F_new - F_lag)) (u_f - u_cell) at the last iterate
        fmat_i = sp.hstack([flux_u[fi], flux_v[fi], flux_p[fi]]).tocsr()
        for i in range(2):
            phi_f = beta * u_lag[i, c0] + (1.0 - beta) * u_lag[i, c1]
            b_i = _sparse(
                np.r_[c0, c1],
                np.r_[k, k],
                np.r_[rho_f * (phi_f - u_lag[i, c0]), -rho_f * (phi_f - u_lag[i, c1])],
                (nc, fi.size),
            )
            out.newton[i] = (b_i @ fmat_i).tocsc()
            out.newton_rhs[i] = b_i @ (last_flux[fi] - flux_0[fi])
    return out


# -- the coupled system -------------------------------------------------------------------
def assemble_blocks(
    geo: FlowGeometry,
    ops: FlowOperators,
    faces: BoundaryFaces,
    derivatives: TangentialDerivatives | None,
    params: Mapping[str, Any],
    *,
    dt: float,
    rho: np.ndarray,
    eta: np.ndarray,
    u_lag: np.ndarray,
    last_flux: np.ndarray,
    old: Mapping[str, np.ndarray],
    friction: np.ndarray,
    density_law: Any,
    phi_field: Any,
) -> tuple[list, np.ndarray, dict]:
    """The 3 x 3 sparse blocks and the right-hand side of the coupled (u, v, p) system of one sweep.

    Parameters
    ----------
    geo, ops, faces
        The mesh, its operators and its boundary faces.
    derivatives
        The tangential face derivatives (vertex-based terms), or None on an orthogonal mesh with
        the gradient transpose form.
    params
        The solver's parameters (``gravity``, ``face_density``, ``face_viscosity``, ``inertia``,
        ``stabilisation``, ``pressure_stabilisation``, ``convection``, ``linearization``).
    dt
        Time step (s); ``math.inf`` for the steady equations.
    rho, eta
        Cell density (kg/m^3) and viscosity (Pa s).
    u_lag, last_flux
        Velocity (m/s) and face flux of the last sweep.
    old
        ``velocity`` and ``flux`` at the start of the step.
    friction
        Friction factor of the velocity faces (-).
    density_law, phi_field
        The density field's law and the ``phi`` field (or None): the gravity face density.

    Returns
    -------
    ``(blocks, rhs, {"flux": (Fu, Fv, Fp, F0)})``: rows x and y momentum (N,
    per radian axisymmetric) and continuity, the face-flux operators of the
    new state.
    """
    nc = geo.n_cells
    bp = faces.bp
    cv_ = geo.cb[faces.bv]
    vol = geo.volume
    rho_f = geo.path0 * rho[geo.c0] + (1.0 - geo.path0) * rho[geo.c1]
    rho_force = gravity_face_density(geo, ops, faces, rho, rho_f, params["face_density"], density_law, phi_field)
    eta_f = face_viscosity(geo, eta, params["face_viscosity"])
    total = ops.cell_sum  # sum over the faces of a cell of the outward flux (cells x faces)

    # --- vertex-based tangential derivatives du_j/dt = dt_op[j][m] @ u_m + dt_const[j] --
    derivs = derivatives(eta, friction) if derivatives is not None else None

    # --- grad p - rho g, face by face: f = -G p + b (per volume) -----------------------
    const, body = pressure_gravity(geo, ops, faces, rho_force, params["gravity"])
    grad_p = ops.grad_p  # G_k, (cells x cells)

    # --- face fluxes F = Fu u + Fv v + Fp p + F0 (Rhie-Chow) ---------------------------
    inertia = params["inertia"]
    unsteady = 0.0 if math.isinf(dt) else 1.0 / dt
    c_visc = viscous_conductance(geo, eta_f)
    tau_c = stabilisation_time(geo, faces, rho, eta, c_visc, u_lag, unsteady, inertia, params["stabilisation"])
    fluxes = rhie_chow_fluxes(
        geo,
        ops,
        faces,
        tau_c=tau_c,
        rho=rho,
        unsteady=unsteady,
        const=const,
        body=body,
        rhie_chow=params["pressure_stabilisation"] == "rhie_chow",
        old=old,
        derivatives=derivs,
    )
    flux_u, flux_v, flux_p, flux_0 = fluxes

    # --- viscous tractions on the faces: force on cell 0 (interior) or the boundary cell, as
    # T[i][m] @ u_m + T0[i] (N, per radian axisymmetric), summed to the cells by cell_sum ---
    wall_e, wall_rhs = wall_conductance(geo, faces, eta, friction)
    traction, traction0 = viscous_tractions(
        geo,
        ops,
        faces,
        eta=eta,
        eta_f=eta_f,
        c_visc=c_visc,
        friction=friction,
        wall_e=wall_e,
        u_lag=u_lag,
        derivatives=derivs,
    )

    # --- inertia: rho (u.grad u), non-conservative, face value central or upwind --------
    if inertia:
        inert = inertia_terms(
            geo,
            faces,
            rho=rho,
            rho_f=rho_f,
            u_lag=u_lag,
            last_flux=last_flux,
            fluxes=fluxes,
            convection=params["convection"],
            linearization=params["linearization"],
        )
    else:
        inert = InertiaTerms.none(nc)
    conv, newton = inert.conv, inert.newton

    # --- eq. (2), integrated over each cell (N), and eq. (1) ---------------------------
    # rho V (u - u_old)/dt + rho u.grad u - div[eta (grad u + grad u^T)] + V grad p = V rho g
    transient = rho * vol * unsteady
    blocks: list[list[Any]] = [[None] * 3 for _ in range(3)]
    rhs = np.zeros(3 * nc)
    u_old = old["velocity"]
    for i in range(2):
        for j in range(2):
            diag = np.bincount(cv_, wall_e[i, j], minlength=nc)
            if i == j:
                diag = diag + transient + inert.conv_b_diag
                if geo.axisymmetric and i == 0:
                    diag = diag + 2.0 * eta * vol / geo.xc[0] ** 2  # hoop stress
            a = sp.diags(diag) if traction[i][j] is None else sp.diags(diag) - total @ traction[i][j]
            if i == j and conv is not None:
                a = a + conv
            if newton[i] is not None:
                a = a + newton[i][:, j * nc : (j + 1) * nc]
            blocks[i][j] = a
        blocks[i][2] = _row_scale(grad_p[i], vol)
        if newton[i] is not None:
            blocks[i][2] = blocks[i][2] + newton[i][:, 2 * nc :]
        wall_i = np.bincount(cv_, wall_rhs[i], minlength=nc)
        rhs[i * nc : (i + 1) * nc] = (
            transient * u_old[i]
            + vol * body[i]
            + total @ traction0[i]
            + wall_i
            + inert.conv_b_rhs[i]
            + inert.newton_rhs[i]
        )
    # sum_f F_f = 0
    blocks[2] = [total @ flux_u, total @ flux_v, total @ flux_p]
    rhs[2 * nc :] = -(total @ flux_0)
    if bp.size == 0:
        # pressure defined up to a constant: pin cell 0; its continuity row is implied by the others
        keep = np.ones(nc)
        keep[0] = 0.0
        blocks[2] = [_row_scale(sp.csr_matrix(b), keep) for b in blocks[2]]
        blocks[2][2] = blocks[2][2] + _sparse(np.array([0]), np.array([0]), np.array([1.0]), (nc, nc))
        rhs[2 * nc] = 0.0
    return blocks, rhs, {"flux": (flux_u, flux_v, flux_p, flux_0)}
