"""Velocity reconstructions of the flow solver: cell gradients, vertex velocities and face derivatives.

Every reconstruction is a linear map of the cell velocities (m/s) plus the
boundary-condition values of the velocity faces (:func:`~.boundary.wall_velocity`):
the least-squares cell gradient (:func:`gradient_operator`,
:func:`velocity_gradient`), the vertex velocities (:func:`vertex_operator`)
and from them the tangential derivatives along the faces
(:class:`TangentialDerivatives`).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .boundary import BoundaryFaces, wall_velocity
from .operators import FlowGeometry, FlowOperators, _inv_2x2, _reconstruction, _sparse


# -- cell gradient of the velocity --------------------------------------------------
def gradient_operator(
    geo: FlowGeometry,
    ops: FlowOperators,
    faces: BoundaryFaces,
    friction: np.ndarray,
    u: np.ndarray,
    eta: np.ndarray | None = None,
    eta_f: np.ndarray | None = None,
) -> tuple[list, list]:
    """Cell gradient as a linear map: ``du_j/dx_k = sum_m G[j][k][m] @ u_m + c[j][k]`` (1/s).

    On slip walls the face velocity depends on the cell velocity (``u`` is
    only used for its shape); elsewhere the wall values are constants.
    ``friction`` is the friction factor of the velocity faces. With ``eta``
    (cell viscosity, Pa s) and ``eta_f`` (its interior-face values) the
    least-squares weights are the face viscous conductances ``eta_f A / d``
    instead of ``A / d``.
    """
    nc, bv = geo.n_cells, faces.bv
    f, c = geo.fb[bv], geo.cb[bv]
    share, t = 1.0 - friction, geo.tangent[:, f]
    wall_const = wall_velocity(geo, faces, friction, np.zeros_like(u))  # u_b for u_P = 0
    pick = ops.pick_bnd[bv]
    inv_d = 1.0 / geo.dist_bnd[bv]
    grad_ops: list = [[[None, None], [None, None]], [[None, None], [None, None]]]
    consts: list = [[None, None], [None, None]]
    recon = ops.grad_recon
    if eta is not None:
        # a stiff cell next to a soft one must not take its velocity gradient from the
        # soft side: weighted by conductance, the gradient of a very viscous inclusion is
        # its own (with geometric weights, eta_stiff * the soft side's strain acted inside
        # the inclusion and it deformed whatever its viscosity)
        recon = _reconstruction(
            nc,
            np.r_[geo.c0, c],
            np.r_[geo.c1, -np.ones(bv.size, dtype=int)],
            np.hstack([geo.dhat_int, geo.dhat_bnd[:, bv]]),
            np.r_[eta_f * geo.area[geo.fi] / geo.dist_int, eta[c] * geo.area[f] * inv_d],
        )
    for j in range(2):
        e_j = np.r_[np.zeros(geo.fi.size), wall_const[j] * inv_d]
        d_jm = []
        for m in range(2):
            inner = ops.dif.multiply((j == m) / geo.dist_int[:, None]).tocsr()
            wall = sp.diags((share * t[j] * t[m] - (j == m)) * inv_d) @ pick
            d_jm.append(sp.vstack([inner, wall]).tocsr())
        for k in range(2):
            consts[j][k] = recon[k] @ e_j
            for m in range(2):
                grad_ops[j][k][m] = recon[k] @ d_jm[m]
    return grad_ops, consts


def velocity_gradient(
    geo: FlowGeometry, ops: FlowOperators, faces: BoundaryFaces, friction: np.ndarray, u: np.ndarray
) -> np.ndarray:
    """Cell gradient ``G[i, k] = du_i/dx_k`` (2, 2, n_cells) (1/s), least squares, BC values at walls."""
    ub = wall_velocity(geo, faces, friction, u)
    gx, gy = ops.grad_recon
    grad = np.zeros((2, 2, geo.n_cells))
    for i in range(2):
        r = np.r_[
            (ops.dif @ u[i]) / geo.dist_int,
            (ub[i] - u[i, geo.cb[faces.bv]]) / geo.dist_bnd[faces.bv],
        ]
        grad[i, 0], grad[i, 1] = gx @ r, gy @ r
    return grad


def shear_rate(grad: np.ndarray, u: np.ndarray, r: np.ndarray, axisymmetric: bool) -> np.ndarray:
    """``|gamma_dot| = sqrt(2 D:D)`` (1/s) at cells from the gradient ``grad`` (1/s).

    Axisymmetric adds the hoop strain ``u_r / r`` (``u`` the cell velocity in
    m/s, ``r`` the cells' radii in m).
    """
    g = grad
    two_dd = 2.0 * (g[0, 0] ** 2 + g[1, 1] ** 2) + (g[0, 1] + g[1, 0]) ** 2
    if axisymmetric:
        two_dd = two_dd + 2.0 * (u[0] / r) ** 2
    return np.sqrt(two_dd)


# -- vertex velocities --------------------------------------------------------------
def vertex_operator(
    geo: FlowGeometry, faces: BoundaryFaces, eta: np.ndarray, friction: np.ndarray
) -> tuple[list, list]:
    """Vertex velocity as a linear map of the cell velocities: ``u_v,j = sum_m V[j][m] @ u_m + c[j]`` (m/s).

    Interior and open-boundary vertices: the weighted least-squares linear
    fit of the cells around the vertex (weights ``eta_c / |x_c - x_v|``,
    exact for a linear field; a degenerate stencil falls back to its mean),
    blended towards the weighted mean by ``1 - min eta / max eta`` over the
    vertex. Vertices on velocity faces: the mean of the BC velocities of
    those faces (:func:`~.boundary.wall_velocity`). ``eta`` is the cell
    viscosity (Pa s), ``friction`` the friction factor of the velocity faces.
    """
    nc, nv = geo.n_cells, geo.n_vertices
    pv, pc, dx = geo.v_pv, geo.v_pc, geo.v_dx
    eta_c = eta[pc]
    w = eta_c / geo.v_dist
    wsum = np.bincount(pv, w, minlength=nv)
    xbar = np.array([np.bincount(pv, w * dx[0], minlength=nv), np.bincount(pv, w * dx[1], minlength=nv)]) / wsum
    dc = dx - xbar[:, pv]
    c00 = np.bincount(pv, w * dc[0] * dc[0], minlength=nv)
    c01 = np.bincount(pv, w * dc[0] * dc[1], minlength=nv)
    c11 = np.bincount(pv, w * dc[1] * dc[1], minlength=nv)
    i00, i01, i11 = _inv_2x2(c00, c01, c11, rcond=1e-8)
    # u_v = ubar - b.xbar with b = C^+ sum w (dx - xbar) u
    bx = i00[pv] * dc[0] + i01[pv] * dc[1]
    by = i01[pv] * dc[0] + i11[pv] * dc[1]
    fit = w * (1.0 / wsum[pv] - (xbar[0, pv] * bx + xbar[1, pv] * by))
    starts = geo.v_starts
    ratio = np.minimum.reduceat(eta_c, starts) / np.maximum.reduceat(eta_c, starts)
    beta = np.repeat(ratio, np.diff(np.r_[starts, pv.size]))
    coef = beta * fit + (1.0 - beta) * w / wsum[pv]
    # velocity-boundary vertices take the BC values of their faces
    bv = faces.bv
    fvel = geo.fb[bv]
    wall_vertices = np.r_[geo.face_vertices[0, fvel], geo.face_vertices[1, fvel]]
    wall_faces = np.r_[np.arange(bv.size), np.arange(bv.size)]
    count = np.bincount(wall_vertices, minlength=nv)
    on_wall = count > 0
    free = ~on_wall[pv]
    base = _sparse(pv[free], pc[free], coef[free], (nv, nc))
    share = 1.0 - friction
    t = geo.tangent[:, fvel]
    wall_const = wall_velocity(geo, faces, friction, np.zeros((2, nc)))
    wv = 1.0 / count[wall_vertices]
    cells = geo.cb[bv][wall_faces]
    vops: list = [[None, None], [None, None]]
    consts: list = [None, None]
    for j in range(2):
        consts[j] = np.bincount(wall_vertices, wv * wall_const[j][wall_faces], minlength=nv)
        for m in range(2):
            vals = wv * share[wall_faces] * t[j][wall_faces] * t[m][wall_faces]
            walls = _sparse(wall_vertices, cells, vals, (nv, nc))
            vops[j][m] = (base + walls) if j == m else walls
    return vops, consts


class TangentialDerivatives:
    """Tangential face derivatives of the velocity from the vertex velocities, for a mesh and its BCs.

    Calling it with the cell viscosity ``eta`` (Pa s) and the friction
    factor of the velocity faces returns ``(D, d, ur_face, ur_const)``:
    ``du_j/dt = D[j][m] @ u_m + d[j]`` (1/s) on every face and, when the
    mesh is axisymmetric and the transpose term tangential, the face-mean
    ``u_r = ur_face[m] @ u_m + ur_const`` (m/s) (else None, None). The last
    result is kept while ``eta`` and the friction stay the same.
    """

    def __init__(self, geo: FlowGeometry, faces: BoundaryFaces) -> None:
        self.geo, self.faces = geo, faces
        self._cache: tuple | None = None

    def __call__(self, eta: np.ndarray, friction: np.ndarray) -> tuple:
        cache = self._cache
        if cache is not None and np.array_equal(cache[0], eta) and np.array_equal(cache[1], friction):
            return cache[2]
        geo = self.geo
        vop, vconst = vertex_operator(geo, self.faces, eta, friction)
        dt_op = [[(geo.v_diff @ vop[j][m]).tocsr() for m in range(2)] for j in range(2)]
        dt_const = [geo.v_diff @ vconst[j] for j in range(2)]
        ur_face = ur_const = None
        if geo.axisymmetric and geo.tangential:
            ur_face = [(geo.v_mean @ vop[0][m]).tocsr() for m in range(2)]
            ur_const = geo.v_mean @ vconst[0]
        out = (dt_op, dt_const, ur_face, ur_const)
        self._cache = (eta.copy(), friction.copy(), out)
        return out
