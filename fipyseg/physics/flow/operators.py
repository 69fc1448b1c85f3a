"""Mesh operators of the flow solver: sparse helpers, the face geometry and the finite-volume operators.

:class:`FlowGeometry` holds what depends on the mesh alone (centres, normals,
distances, the non-orthogonality of the faces and the vertex incidences),
:class:`FlowOperators` the sparse operators built once from it and the kind
of every boundary face (velocity or pressure): face differences and
interpolation, cell sums, the least-squares and the balanced Gauss-Green
reconstructions of a cell force from the face forces.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp
from fipy.tools.numerix import MA

from ...geometry.mesh import planar_cell_areas, planar_face_lengths

#: A face is treated as orthogonal (no correction terms) below this relative skewness.
_ORTHOGONAL_TOL = 1e-9


def _sparse(rows: np.ndarray, cols: np.ndarray, vals: np.ndarray, shape: tuple[int, int]) -> sp.csr_matrix:
    return sp.csr_matrix((vals, (rows, cols)), shape=shape)


def _row_scale(matrix: sp.spmatrix, factor: np.ndarray) -> sp.csr_matrix:
    """``diag(factor) @ matrix`` without a matrix product: the CSR data scaled row by row."""
    m = sp.csr_matrix(matrix)
    return sp.csr_matrix((m.data * np.repeat(factor, np.diff(m.indptr)), m.indices, m.indptr), shape=m.shape)


def _add(a: sp.spmatrix | None, b: sp.spmatrix) -> sp.spmatrix:
    """``a + b`` where ``a`` may be None (nothing yet)."""
    return b if a is None else a + b


def _inv_2x2(m00: np.ndarray, m01: np.ndarray, m11: np.ndarray, rcond: float = 1e-10) -> tuple[np.ndarray, ...]:
    """Pseudo-inverse ``(i00, i01, i11)`` of stacked symmetric positive semi-definite 2x2 matrices.

    Full-rank matrices are inverted in closed form; where the smaller
    eigenvalue is below ``rcond`` times the larger one (rank one: the faces of
    a corner triangle along one line) the rank-one pseudo-inverse ``M / trace^2``
    is used, and a zero matrix maps to zero.
    """
    trace = m00 + m11
    det = m00 * m11 - m01 * m01
    tr2 = trace * trace
    full = det > rcond * tr2
    safe_det = np.where(full, det, 1.0)
    safe_tr2 = np.where(tr2 > 0, tr2, 1.0)
    i00 = np.where(full, m11 / safe_det, np.where(tr2 > 0, m00 / safe_tr2, 0.0))
    i01 = np.where(full, -m01 / safe_det, np.where(tr2 > 0, m01 / safe_tr2, 0.0))
    i11 = np.where(full, m00 / safe_det, np.where(tr2 > 0, m11 / safe_tr2, 0.0))
    return i00, i01, i11


def _reconstruction(
    n_cells: int, c0: np.ndarray, c1: np.ndarray, dhat: np.ndarray, weight: np.ndarray
) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """Least-squares map from face values along ``dhat`` to cell vectors.

    For faces s joining cells ``c0[s]`` and ``c1[s]`` (``-1``: boundary face of
    ``c0``), returns ``(Rx, Ry)`` (cells x faces) with
    ``q_P = M_P^-1 sum_s w_s dhat_s r_s``, ``M_P = sum_s w_s dhat_s dhat_s^T``:
    exact when ``r_s = q . dhat_s`` for a uniform vector q. Cells whose faces
    do not span the plane (a triangle in a corner) get the pseudo-inverse.
    Vectorised: the 2x2 matrices are summed with ``bincount`` and inverted in
    closed form.
    """
    both = c1 >= 0
    cells = np.concatenate([c0, c1[both]])
    faces = np.concatenate([np.arange(c0.size), np.flatnonzero(both)])
    wd = (weight * dhat)[:, faces]  # (2, incidences)
    dh = dhat[:, faces]
    m00 = np.bincount(cells, wd[0] * dh[0], minlength=n_cells)
    m01 = np.bincount(cells, wd[0] * dh[1], minlength=n_cells)
    m11 = np.bincount(cells, wd[1] * dh[1], minlength=n_cells)
    i00, i01, i11 = _inv_2x2(m00, m01, m11)
    vx = i00[cells] * wd[0] + i01[cells] * wd[1]
    vy = i01[cells] * wd[0] + i11[cells] * wd[1]
    shape = (n_cells, c0.size)
    return _sparse(cells, faces, vx, shape), _sparse(cells, faces, vy, shape)


class FlowGeometry:
    """The mesh-only arrays of the flow solver, built once from a FiPy mesh.

    Parameters
    ----------
    m
        The FiPy mesh (lengths in m; face areas and cell volumes weighted by r
        when axisymmetric).
    axisymmetric
        Whether the mesh is an (r, z) mesh.
    transpose_form
        ``transpose_form`` of :class:`~fipyseg.physics.flow.NavierStokes`:
        with the mesh's orthogonality it decides whether the vertex velocities
        are needed.

    Notes
    -----
    Interior faces ``fi`` join cells ``c0`` (``faceCellIDs[0]``) and ``c1``;
    boundary faces ``fb`` belong to cells ``cb``. Distances are in m, areas in
    m (planar, per metre of depth) or m^2 per radian (axisymmetric).
    """

    def __init__(self, m: Any, axisymmetric: bool, transpose_form: str) -> None:
        self.axisymmetric = axisymmetric
        ids = np.asarray(m.faceCellIDs.filled(-1))
        self.n_cells, self.n_faces = int(m.numberOfCells), int(m.numberOfFaces)
        interior = np.asarray(m.interiorFaces.value, dtype=bool)
        self.fi = np.flatnonzero(interior)  # interior faces
        self.c0, self.c1 = ids[0, self.fi], ids[1, self.fi]
        self.fb = np.flatnonzero(~interior)  # boundary faces
        self.cb = ids[0, self.fb]
        self.xc = np.asarray(m.cellCenters.value, dtype=float)
        self.xf = np.asarray(m.faceCenters.value, dtype=float)
        self.normal = np.asarray(m.faceNormals, dtype=float)
        self.tangent = np.array([-self.normal[1], self.normal[0]])
        self.area = np.asarray(m._faceAreas, dtype=float)
        self.face_length = np.asarray(planar_face_lengths(m), dtype=float)
        self.volume = np.asarray(m.cellVolumes, dtype=float)
        self.planar_area = planar_cell_areas(m)
        # centre-to-centre vectors (interior) and centre-to-face vectors (boundary)
        self.d_int = self.xc[:, self.c1] - self.xc[:, self.c0]
        self.d_bnd = self.xf[:, self.fb] - self.xc[:, self.cb]
        n_i, t_i = self.normal[:, self.fi], self.tangent[:, self.fi]
        if np.any((self.d_int * n_i).sum(axis=0) <= 0):
            raise ValueError("face normals must point from faceCellIDs[0] to faceCellIDs[1]")
        self.dist_int = np.sqrt((self.d_int**2).sum(axis=0))
        self.dist_bnd = np.sqrt((self.d_bnd**2).sum(axis=0))
        self.dhat_int = self.d_int / self.dist_int
        self.dhat_bnd = self.d_bnd / self.dist_bnd
        # cosine and sine of the angle between the centre line and the face normal
        self.cos_int = (self.dhat_int * n_i).sum(axis=0)
        self.sin_int = (self.dhat_int * t_i).sum(axis=0)
        # normal (two-point wall gradient) and tangential offsets of a boundary face from its cell
        self.dn_bnd = (self.d_bnd * self.normal[:, self.fb]).sum(axis=0)
        self.dt_bnd = (self.d_bnd * self.tangent[:, self.fb]).sum(axis=0)
        # normal distances of the two centres from the face line: the cell-0 share of the
        # centre line (exact face density and harmonic viscosity for a jump on the face) and
        # the interpolation weight of cell 0 at x_I, where the centre line crosses the face
        a0 = ((self.xf[:, self.fi] - self.xc[:, self.c0]) * n_i).sum(axis=0)
        a1 = ((self.xc[:, self.c1] - self.xf[:, self.fi]) * n_i).sum(axis=0)
        floor = 1e-3 * (a0 + a1)
        a0, a1 = np.maximum(a0, floor), np.maximum(a1, floor)
        self.path0 = a0 / (a0 + a1)
        self.alpha = 1.0 - self.path0
        x_cross = self.xc[:, self.c0] + self.path0 * self.d_int
        self.skew_int = ((self.xf[:, self.fi] - x_cross) * t_i).sum(axis=0)  # (x_f - x_I).t (m)
        # faces where the correction terms act (orthogonal faces keep the two-point scheme exactly)
        self.nonorth_int = (np.abs(self.sin_int) > _ORTHOGONAL_TOL) | (
            np.abs(self.skew_int) > _ORTHOGONAL_TOL * self.dist_int
        )
        self.nonorth_bnd = np.abs(self.dt_bnd) > _ORTHOGONAL_TOL * self.dist_bnd
        self.orthogonal = not (self.nonorth_int.any() or self.nonorth_bnd.any())
        form = transpose_form
        self.tangential = form == "tangential" or (form == "auto" and not self.orthogonal)
        self.use_vertices = self.tangential or not self.orthogonal
        if self.use_vertices:
            self._build_vertices(m)

    def _build_vertices(self, m: Any) -> None:
        """Mesh-only data of the vertex velocities: cell incidences and the face difference operators."""
        fv = np.asarray(MA.filled(m.faceVertexIDs, -1))[:2]
        xv = np.asarray(m.vertexCoords, dtype=float)
        nv, nc, nf = xv.shape[1], self.n_cells, self.n_faces
        ids = np.asarray(m.faceCellIDs.filled(-1))
        pv = np.concatenate([fv[0], fv[1], fv[0], fv[1]])
        pc = np.concatenate([ids[0], ids[0], ids[1], ids[1]])
        keep = (pc >= 0) & (pv >= 0)
        key = np.unique(pv[keep].astype(np.int64) * (nc + 1) + pc[keep])
        self.v_pv, self.v_pc = (key // (nc + 1)).astype(np.intp), (key % (nc + 1)).astype(np.intp)
        dx = self.xc[:, self.v_pc] - xv[:, self.v_pv]
        self.v_dx = dx
        self.v_dist = np.sqrt((dx**2).sum(axis=0))
        self.v_starts = np.flatnonzero(np.r_[True, np.diff(self.v_pv) > 0])  # pv is sorted
        self.n_vertices = nv
        # D_t u = S @ u_vertex: the difference along t = (-n_y, n_x) over the planar face length
        edge = xv[:, fv[1]] - xv[:, fv[0]]
        ell = np.sqrt((edge**2).sum(axis=0))
        sign = np.sign((edge * self.tangent).sum(axis=0)) / ell
        f = np.arange(nf)
        self.v_diff = _sparse(np.r_[f, f], np.r_[fv[1], fv[0]], np.r_[sign, -sign], (nf, nv))
        self.v_mean = _sparse(np.r_[f, f], np.r_[fv[1], fv[0]], np.full(2 * nf, 0.5), (nf, nv))
        self.face_vertices = fv


class FlowOperators:
    """Sparse operators (cells x faces and faces x cells) of a mesh and its boundary kinds, built once.

    Parameters
    ----------
    geo
        The mesh's :class:`FlowGeometry`.
    bp, bv
        Indices into ``geo.fb`` of the pressure and the velocity (incl. slip)
        boundary faces.
    force_reconstruction
        ``"gauss_green"``, ``"least_squares"`` or ``"auto"`` (Gauss-Green on
        non-orthogonal meshes): the cell force from the face forces.
    """

    def __init__(self, geo: FlowGeometry, bp: np.ndarray, bv: np.ndarray, force_reconstruction: str) -> None:
        nc, ni, nf = geo.n_cells, geo.fi.size, geo.n_faces
        fi, fb = geo.fi, geo.fb
        k = np.arange(ni)
        # (phi_1 - phi_0) on interior faces
        self.dif = _sparse(np.r_[k, k], np.r_[geo.c0, geo.c1], np.r_[-np.ones(ni), np.ones(ni)], (ni, nc))
        # sum over the faces of a cell of a flux oriented 0 -> 1 (outward of cell 0)
        self.sum_int = -self.dif.T.tocsr()
        nb = fb.size
        self.sum_bnd = _sparse(geo.cb, np.arange(nb), np.ones(nb), (nc, nb))
        self.cell_sum = _sparse(
            np.r_[geo.c0, geo.c1, geo.cb],
            np.r_[fi, fi, fb],
            np.r_[np.ones(ni), -np.ones(ni), np.ones(nb)],
            (nc, nf),
        )
        self.interp = _sparse(np.r_[k, k], np.r_[geo.c0, geo.c1], np.r_[geo.alpha, 1.0 - geo.alpha], (ni, nc))
        self.pick_bnd = _sparse(np.arange(nb), geo.cb, np.ones(nb), (nb, nc))
        # the same in FiPy's face order (faces x cells): interior differences and interpolation,
        # the cell of a boundary face
        self.dif_all = _sparse(np.r_[fi, fi], np.r_[geo.c0, geo.c1], np.r_[-np.ones(ni), np.ones(ni)], (nf, nc))
        self.interp_all = _sparse(np.r_[fi, fi], np.r_[geo.c0, geo.c1], np.r_[geo.alpha, 1.0 - geo.alpha], (nf, nc))
        self.pick_p_all = _sparse(fb[bp], geo.cb[bp], np.ones(bp.size), (nf, nc))
        # embedding of interior / pressure-face rows into all faces
        self.embed_int = _sparse(fi, k, np.ones(ni), (nf, ni))
        self.embed_p = _sparse(fb[bp], np.arange(bp.size), np.ones(bp.size), (nf, bp.size))

        def reconstruction(extra: np.ndarray) -> tuple[sp.csr_matrix, sp.csr_matrix]:
            """Least-squares cell vectors from the interior faces plus the boundary faces ``extra``."""
            return _reconstruction(
                nc,
                np.r_[geo.c0, geo.cb[extra]],
                np.r_[geo.c1, -np.ones(extra.size, dtype=int)],
                np.hstack([geo.dhat_int, geo.dhat_bnd[:, extra]]),
                np.r_[geo.area[fi] / geo.dist_int, geo.area[fb[extra]] / geo.dist_bnd[extra]],
            )

        # force: interior faces + pressure faces (a wall carries its own normal force)
        self.force_ls = reconstruction(bp)
        # the cell gradient of a scalar from its interior differences (exact for a linear field)
        scaled_dif = (sp.diags(1.0 / geo.dist_int) @ self.dif).tocsr()
        self.scalar_grad = [(rx @ scaled_dif).tocsr() for rx in reconstruction(np.zeros(0, dtype=int))]
        recon = force_reconstruction
        self.gauss_green = recon == "gauss_green" or (recon == "auto" and not geo.orthogonal)
        self.force_recon = (
            balanced_gauss_green(geo, bp, bv, self.interp, self.sum_int, self.force_ls)
            if self.gauss_green
            else self.force_ls
        )
        # velocity gradient: interior faces + velocity faces (known wall values)
        self.grad_recon = reconstruction(bv)
        # pressure differences on the force faces: p_1 - p_0, and 0 - p_P on pressure faces
        self.dp = sp.vstack([self.dif, -self.pick_bnd[bp]]).tocsr()
        self.dist_force = np.r_[geo.dist_int, geo.dist_bnd[bp]]
        self.d_force = np.hstack([geo.d_int, geo.d_bnd[:, bp]])
        self.dhat_force = np.hstack([geo.dhat_int, geo.dhat_bnd[:, bp]])
        # G_k: the pressure part of the cell force per volume, f = -G p + b
        scaled_dp = sp.diags(1.0 / self.dist_force) @ self.dp
        self.grad_p = [(rx @ scaled_dp).tocsr() for rx in self.force_recon]
        # the Rhie-Chow term subtracts the least-squares cell force (exact for a linear pressure
        # like the momentum's force, and a 1-ring stencil where the Gauss-Green force has 2 rings)
        self.rc_grad_p = [(rx @ scaled_dp).tocsr() for rx in self.force_ls] if self.gauss_green else self.grad_p
        # Rhie-Chow: the interpolated cell term along dhat
        self.f_dot = [(sp.diags(geo.dhat_int[k_]) @ self.interp).tocsr() for k_ in range(2)]
        self.f_dot_b = [(sp.diags(geo.dhat_bnd[k_, bp]) @ self.pick_bnd[bp]).tocsr() for k_ in range(2)]
        # in FiPy's face order: the Rhie-Chow pressure difference (interior -(p_1 - p_0), pressure
        # faces p_P), the interpolated cell term along dhat, and the face velocity A n.u
        self.rc_dp_all = (
            self.embed_int @ (-self.dif) + _sparse(fb[bp], geo.cb[bp], np.ones(bp.size), (nf, nc))
        ).tocsr()
        self.f_dot_all = [
            (
                self.embed_int @ _row_scale(self.f_dot[k_], geo.area[fi])
                + self.embed_p @ _row_scale(self.f_dot_b[k_], geo.area[fb[bp]])
            ).tocsr()
            for k_ in range(2)
        ]
        to_faces = self.interp_all + self.pick_p_all
        self.flux_vel_base = [_row_scale(to_faces, geo.area * geo.normal[j]) for j in range(2)]
        self.skew_all = np.zeros(nf)
        if geo.use_vertices:
            self.skew_all[fi[geo.nonorth_int]] = geo.skew_int[geo.nonorth_int]
            open_skew = bp[geo.nonorth_bnd[bp]]
            self.skew_all[fb[open_skew]] = geo.dt_bnd[open_skew]
        self.sin_over_cos = np.where(geo.nonorth_int, geo.sin_int / geo.cos_int, 0.0)
        # axisymmetric transpose term: 1 / r at faces (0 on the axis, where the area is 0)
        r_f = geo.xf[0]
        self.inv_r_face = np.divide(1.0, r_f, out=np.zeros(nf), where=r_f > 0) if geo.axisymmetric else None


def balanced_gauss_green(
    geo: FlowGeometry,
    bp: np.ndarray,
    bv: np.ndarray,
    interp: sp.csr_matrix,
    sum_int: sp.csr_matrix,
    ls: tuple[sp.csr_matrix, sp.csr_matrix],
) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """Cell force per volume from the face forces R: conservative, balanced and exact for a uniform force.

    ``V_P f_P = sum_f A n [w_P d R_f + fbar_f.(x_f - x_I)] + walls + E_P f_P^LS``:
    ``w_P d`` the part of the centre line from P to the face, ``fbar`` the
    linear interpolation of the least-squares cell forces ``ls`` (a face
    value, so the term cancels between the two cells), a wall face the
    cell's own least-squares force extrapolated to it, and (axisymmetric)
    ``E_P = sum_f l^3 n t_r t^T / 12`` the part of ``int r n (x - x_P)^T``
    the face-centre rule misses. The pressure part of the interior sum
    telescopes over the cells, unlike a least-squares fit of the faces.

    ``interp`` and ``sum_int`` are the interior-face interpolation to ``x_I``
    and the cell sum of the interior faces (:class:`FlowOperators`); the
    returned maps (cells x force faces) give N/m^3 per unit face force.
    """
    nc, ni = geo.n_cells, geo.fi.size
    fi, fb = geo.fi, geo.fb
    n_forces = ni + bp.size
    n_i, area_i = geo.normal[:, fi], geo.area[fi]
    d = geo.dist_int
    k = np.arange(ni)
    x_cross = geo.xc[:, geo.c0] + geo.path0 * geo.d_int
    skew = geo.xf[:, fi] - x_cross
    fbar = [(interp @ lk).tocsr() for lk in ls]
    e_kj = None
    if geo.axisymmetric:
        # E_P: for every face of the cell with its outward n and t (a sign change for cell 1)
        ell = geo.face_length
        e_kj = np.zeros((2, 2, nc))
        for kk in range(2):
            for j in range(2):
                e = ell**3 * geo.normal[kk] * geo.tangent[0] * geo.tangent[j] / 12.0
                e_kj[kk, j] = (
                    np.bincount(geo.c0, e[fi], minlength=nc)
                    - np.bincount(geo.c1, e[fi], minlength=nc)
                    + np.bincount(geo.cb, e[fb], minlength=nc)
                )
    out = []
    fvb, fpb = fb[bv], fb[bp]
    for kk in range(2):
        own = _sparse(
            np.r_[geo.c0, geo.c1],
            np.r_[k, k],
            np.r_[area_i * n_i[kk] * geo.path0 * d, area_i * n_i[kk] * (1.0 - geo.path0) * d],
            (nc, n_forces),
        )
        tangential = sum(
            (sum_int @ sp.diags(area_i * n_i[kk] * skew[j]) @ fbar[j] for j in range(2)),
            start=sp.csr_matrix((nc, n_forces)),
        )
        open_faces = _sparse(
            geo.cb[bp],
            ni + np.arange(bp.size),
            geo.area[fpb] * geo.normal[kk, fpb] * geo.dist_bnd[bp],
            (nc, n_forces),
        )
        walls = sp.csr_matrix((nc, n_forces))
        for j in range(2):
            w_kj = np.bincount(geo.cb[bv], geo.area[fvb] * geo.normal[kk, fvb] * geo.d_bnd[j, bv], minlength=nc)
            if e_kj is not None:
                w_kj = w_kj + e_kj[kk, j]
            walls = walls + sp.diags(w_kj) @ ls[j]
        out.append((sp.diags(1.0 / geo.volume) @ (own + tangential + open_faces + walls)).tocsr())
    return out[0], out[1]
