"""Viscous terms of the flow solver: div[eta (grad u + grad u^T)] as face tractions.

The face viscosity (:func:`face_viscosity`), the two-point normal
conductance (:func:`viscous_conductance`), the Navier-slip walls
(:func:`wall_conductance`) and the face tractions (:func:`viscous_tractions`)
with the non-orthogonal correction and the transpose term in its
``"tangential"`` (:func:`vertex_tractions`) or ``"gradient"``
(:func:`gradient_transpose`) form. Tractions are forces on cell 0 of an
interior face (the boundary cell of a boundary face), N (per radian
axisymmetric), written ``T[i][m] @ u_m + T0[i]``.
"""

from __future__ import annotations

import numpy as np

from .boundary import BoundaryFaces
from .gradients import gradient_operator
from .operators import FlowGeometry, FlowOperators, _add, _row_scale


# -- face properties ------------------------------------------------------------------
def face_viscosity(geo: FlowGeometry, eta: np.ndarray, mode: str) -> np.ndarray:
    """eta (Pa s) on the interior faces: ``mode = "harmonic"`` over the normal distances, else arithmetic."""
    e0, e1 = eta[geo.c0], eta[geo.c1]
    if mode == "harmonic":
        return 1.0 / (geo.path0 / e0 + (1.0 - geo.path0) / e1)
    return geo.alpha * e0 + (1.0 - geo.alpha) * e1


def viscous_conductance(geo: FlowGeometry, eta_f: np.ndarray) -> np.ndarray:
    """Two-point normal conductance ``eta_f A / (d c)`` of the interior faces (Pa s m, per radian axisymmetric)."""
    return eta_f * geo.area[geo.fi] / (geo.dist_int * geo.cos_int)


# -- viscous tractions ------------------------------------------------------------------
def wall_conductance(
    geo: FlowGeometry, faces: BoundaryFaces, eta: np.ndarray, friction: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Walls: the flux ``E (U_w - u_P)``, ``E = eta A [n n^T / d_n + g t t^T / d_n]``, ``g`` the friction factor.

    Returns ``E`` (2, 2, n_velocity_faces) (Pa s m, per radian axisymmetric)
    and ``E U_w`` (2, n_velocity_faces) (N).
    """
    # walls: flux E (U_w - u_P), E = eta A [n n^T / d_n + g t t^T / d_n], g the friction factor
    fv_, cv_ = geo.fb[faces.bv], geo.cb[faces.bv]
    nw, tw = geo.normal[:, fv_], geo.tangent[:, fv_]
    dn = geo.dn_bnd[faces.bv]
    wall_e = eta[cv_] * geo.area[fv_] * (nw[:, None] * nw[None, :] + tw[:, None] * tw[None, :] * friction) / dn
    wall_rhs = (wall_e * faces.wall_u[None, :, fv_]).sum(axis=1)
    return wall_e, wall_rhs


def viscous_tractions(
    geo: FlowGeometry,
    ops: FlowOperators,
    faces: BoundaryFaces,
    *,
    eta: np.ndarray,
    eta_f: np.ndarray,
    c_visc: np.ndarray,
    friction: np.ndarray,
    wall_e: np.ndarray,
    u_lag: np.ndarray,
    derivatives: tuple | None,
) -> tuple[list, list]:
    """Viscous tractions on the faces: force on cell 0 (interior) or the boundary cell.

    As ``T[i][m] @ u_m + T0[i]`` (N, per radian axisymmetric), summed to the
    cells by ``cell_sum``: the two-point normal flux ``eta_f A (u_N - u_P) / (d c)``
    plus, with the tangential face ``derivatives`` (:class:`~.gradients.TangentialDerivatives`),
    :func:`vertex_tractions`, else :func:`gradient_transpose`.
    """
    nf = geo.n_faces
    c_n = np.zeros(nf)
    c_n[geo.fi] = c_visc
    lap = _row_scale(ops.dif_all, c_n)  # two-point normal flux eta_f A (u_N - u_P) / (d c)
    traction: list = [[lap, None], [None, lap]]
    traction0 = [np.zeros(nf), np.zeros(nf)]
    if derivatives is not None:
        vertex_tractions(geo, ops, faces, traction, traction0, eta, eta_f, friction, wall_e, derivatives)
    else:
        gradient_transpose(geo, ops, faces, traction, traction0, eta, eta_f, c_visc, friction, u_lag)
    return traction, traction0


def vertex_tractions(
    geo: FlowGeometry,
    ops: FlowOperators,
    faces: BoundaryFaces,
    traction: list,
    traction0: list,
    eta: np.ndarray,
    eta_f: np.ndarray,
    friction: np.ndarray,
    wall_e: np.ndarray,
    derivatives: tuple,
) -> None:
    """Add the terms in the tangential face derivatives du_j/dt to the face tractions (in place).

    The non-orthogonal correction ``- eta_f A (s / c) du_i/dt``, the
    ``"tangential"`` transpose term ``eta A J du/dt`` (axisymmetric:
    ``- eta A n u_r / r`` more) and the walls' tangential offset
    ``E (U_w - u_P - d_t du/dt)``.
    """
    nf = geo.n_faces
    fi, fb, bv = geo.fi, geo.fb, faces.bv
    fv_ = fb[bv]
    area_i = geo.area[fi]
    dt_op, dt_const, ur_face, ur_const = derivatives
    # du_j/dt terms as face coefficients: coef[i][j] multiplies du_j/dt in traction i
    coef = [[np.zeros(nf), np.zeros(nf)], [np.zeros(nf), np.zeros(nf)]]
    # non-orthogonal correction - eta_f A (s / c) du_i/dt
    corr = np.zeros(nf)
    corr[fi] = -eta_f * area_i * ops.sin_over_cos
    coef[0][0] += corr
    coef[1][1] += corr
    if geo.tangential:
        # div(eta grad u^T) as the traction eta A J du/dt, J (a, b) = (-b, a), all faces
        eta_face = np.zeros(nf)
        eta_face[fi], eta_face[fb] = eta_f, eta[geo.cb]
        c_j = eta_face * geo.area
        coef[0][1] -= c_j
        coef[1][0] += c_j
    # walls, with the cell's tangential offset d_t from the face: E (U_w - u_P - d_t du/dt)
    offset = geo.nonorth_bnd[bv] & (friction > 0)
    if offset.any():
        for i in range(2):
            for j in range(2):
                coef[i][j][fv_[offset]] -= wall_e[i, j][offset] * geo.dt_bnd[bv][offset]
    for i in range(2):
        for m in range(2):
            terms = [_row_scale(dt_op[j][m], coef[i][j]) for j in range(2) if coef[i][j].any()]
            if geo.tangential and geo.axisymmetric:
                # the hoop part of div u: - eta A n u_r / r
                terms.append(_row_scale(ur_face[m], -c_j * ops.inv_r_face * geo.normal[i]))
            for term in terms:
                traction[i][m] = _add(traction[i][m], term)
        traction0[i] += coef[i][0] * dt_const[0] + coef[i][1] * dt_const[1]
        if geo.tangential and geo.axisymmetric:
            traction0[i] -= c_j * ops.inv_r_face * geo.normal[i] * ur_const


def gradient_transpose(
    geo: FlowGeometry,
    ops: FlowOperators,
    faces: BoundaryFaces,
    traction: list,
    traction0: list,
    eta: np.ndarray,
    eta_f: np.ndarray,
    c_visc: np.ndarray,
    friction: np.ndarray,
    u_lag: np.ndarray,
) -> None:
    """Add the ``"gradient"`` form of div(eta grad u^T) to the face tractions (in place).

    Face-normal part ``eta_f A n_i (u_N - u_P).n / d``; tangential part
    ``eta_f A t_i n_j t_k (du_j/dx_k)_f`` from the conductance-weighted
    least-squares cell gradients interpolated to the face; open faces take
    the whole ``eta A n_j du_j/dx_i`` from the cell gradient, so that with
    du/dn = 0 a fully developed flow leaves the domain unchanged.
    """
    nf = geo.n_faces
    fi, fb, bp = geo.fi, geo.fb, faces.bp
    n_i = geo.normal[:, fi]
    t_i = geo.tangent[:, fi]
    area_i = geo.area[fi]
    c_old = np.zeros(nf)
    c_old[fi] = c_visc * geo.cos_int  # eta_f A / d
    for i in range(2):
        for j in range(2):
            traction[i][j] = _add(traction[i][j], _row_scale(ops.dif_all, c_old * geo.normal[i] * geo.normal[j]))
    grad_op, grad_const = gradient_operator(geo, ops, faces, friction, u_lag, eta, eta_f)
    to_faces = ops.interp_all + ops.pick_p_all  # interior: interpolation; open faces: the cell
    fpb = fb[bp]
    for j in range(2):
        for k in range(2):
            face_grad = [to_faces @ grad_op[j][k][m] for m in range(2)]
            face_const = to_faces @ grad_const[j][k]
            for i in range(2):
                coef = np.zeros(nf)
                coef[fi] = eta_f * area_i * t_i[i] * n_i[j] * t_i[k]
                if k == i:
                    coef[fpb] = eta[geo.cb[bp]] * geo.area[fpb] * geo.normal[j, fpb]
                if not coef.any():
                    continue
                for m in range(2):
                    traction[i][m] = _add(traction[i][m], _row_scale(face_grad[m], coef))
                traction0[i] = traction0[i] + coef * face_const
