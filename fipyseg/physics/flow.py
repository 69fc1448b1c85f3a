"""Incompressible flow of the two-phase pseudo-fluid, MODEL.md eqs. (1)-(2).

    div u = 0                                                                  (1)
    rho (du/dt + u.grad u) = -grad p + div[eta (grad u + grad u^T)] + rho g   (2)

with cell fields rho (kg/m^3) and eta (Pa s), planar (x, y) or axisymmetric
(r, z) on FiPy meshes whose face areas and cell volumes are weighted by r.

Discretisation: cell-centred finite volumes on FiPy's mesh geometry, one
coupled (u, v, p) linear system per sweep, solved by sparse LU (SuperLU).
:meth:`NavierStokes._assemble` writes eq. (2) as one sum of named operators.
Notation per interior face: ``n`` the unit normal from cell P (``faceCellIDs[0]``)
to cell N, ``t = (-n_y, n_x)``, ``d`` the centre-to-centre distance, ``c`` and
``s`` the cosine and sine of the angle between ``x_N - x_P`` and ``n``, ``a_P``
and ``a_N`` the normal distances of the two centres from the face line.

- Viscous flux, normal part: ``eta_f A (u_N - u_P) / (d c)`` with the harmonic
  face viscosity over the normal distances ``a_P, a_N`` (exact stress
  continuity across a layer interface on a face, on any mesh). Non-orthogonal
  correction ("over-relaxed" decomposition): ``- eta_f A (s / c) du/dt``, the
  tangential derivative taken along the face from its two vertex velocities,
  so that the flux is exact for a linear velocity on any mesh. It vanishes on
  orthogonal faces, where the scheme is the two-point flux unchanged.
- Vertex velocities (for ``du/dt``): least-squares linear fits of the cells
  around a vertex (exact for a linear field), blended towards the
  viscosity-weighted mean where the viscosity around the vertex varies (weight
  ``min eta / max eta`` of the fit), so that a stiff region sets the velocity
  of its boundary vertices; on velocity boundaries the boundary-condition
  value (mean of the adjacent wall faces).
- Transpose term div(eta grad u^T), ``transpose_form``:
  ``"tangential"`` uses the incompressible identity
  ``(grad u)^T n - n div u = J du/dt`` (J a rotation by +90 degrees), i.e. the
  face traction ``eta_f A J du/dt`` (axisymmetric: ``- eta_f A n u_r / r``
  more), with the vertex-based ``du/dt``. For a constant viscosity it sums to
  exactly zero around every cell, as div(eta grad u^T) = eta grad(div u) does.
  ``"gradient"``: the face-normal part ``eta_f n_i (u_N - u_P).n / d`` plus the
  tangential part from least-squares cell gradients interpolated to the face,
  weighted by the face conductance ``eta_f A / d`` (so that a very viscous
  region is not driven by the strain of its soft neighbours). The gradient
  form is first order on triangles (measured 2.5 % error of plane Poiseuille
  on 1232 Gmsh triangles); ``"auto"`` (default) uses it on orthogonal meshes,
  where it is second order and where all earlier verification was done, and
  the tangential form otherwise.
- Pressure and gravity are treated together, face by face ("balanced
  force"): the face force ``R_f = [-(p_N - p_P) + rho_f g.(x_N - x_P)] / d``
  is reconstructed to the cells by a balanced Gauss-Green sum,
  ``V_P f_P = sum_f A n [a-share of d R_f + fbar_f.(x_f - x_I)]``, with ``x_I``
  where the centre line crosses the face and ``fbar`` the interpolated
  least-squares face force (walls: the cell's own least-squares force
  extrapolated). It is exact for a uniform force on any mesh, zero for a
  fluid at rest however sharp its density jump, and conservative: an
  oscillating pressure exerts no net force. ``rho_f`` (``face_density``):
  for the level set's blended density, the mean along the centre line of
  the level set's profile, so that a level layering is the difference of
  one potential and a pressure balances it to round-off; otherwise
  weighted by where the centre line crosses the face (exact for a jump at
  the face). (A purely least-squares
  reconstruction, exact and balanced too, is not conservative; on triangles
  the pressure oscillations that carry the Rhie-Chow flux then biased plane
  Poiseuille flow by 2-3 % at every resolution.) On orthogonal uniform meshes
  the two coincide.
- Pressure-velocity coupling, ``pressure_stabilisation``:
  ``"rhie_chow"`` (default) momentum interpolation in the "H/a" form,
  ``F_f = A [u_f.n + tau_f R_f - (tau f)_f.d_hat + transient part]``, with
  ``tau`` the inverse momentum diagonal per volume (~ h^2 / (4 eta)) and
  ``(.)_f`` the linear interpolation to ``x_I`` plus the skewness correction
  ``(x_f - x_I).t du/dt``; the correction vanishes for a linear pressure.
  ``"brezzi_pitkaranta"``: ``F_f = A [u_f.n + tau_f R_f]``, a pressure
  Laplacian, lower order but a smaller stencil. Either way the continuity
  equation is ``sum_f F_f = 0`` with exactly these fluxes, all implicit, so
  the fluxes handed to the transport equations (``face_velocity . n A = F_f``)
  are divergence-free to solver precision.
- Inertia (optional): non-conservative ``rho_f F_f (u_f - u_P)``, central or
  upwind, Newton- (default) or Picard-linearised about the last sweep.
- Axisymmetric: hoop stress ``-2 eta u_r / r^2`` as an implicit source; the
  shear rate includes the hoop strain u_r / r.
- Linear solver: rows equilibrated, unknowns ordered once per mesh by
  geometric nested dissection (:func:`nested_dissection`) on a sparsity
  pattern fixed per mesh (:class:`SystemPattern`), factorised by MUMPS when
  its library is built (:mod:`fipyseg.physics.mumps`, 2-3x faster) or by
  SuperLU with diagonal pivoting (``linear_solver``, ``lu_ordering``); the
  factors are kept and precondition
  GMRES on the next sweeps' matrices until it needs too many iterations
  (``lu_reuse``, ``linear_tolerance``). See ``docs/flow_formulations.md`` for
  the measurements.

Why not FiPy terms joined with ``&``: FiPy's ``ConvectionTerm`` as the
pressure gradient takes the wall-face pressure equal to the cell value (a
first-order error in the normal gradient that breaks hydrostatic balance at
every wall), and the balanced body force, the Rhie-Chow flux and the implicit
transpose term are face operators with wider stencils that FiPy's terms do
not offer. The operators are assembled from FiPy's mesh data instead.

Boundary conditions are objects over a set of exterior faces, given to the
constructor (:class:`VelocityBC`, :class:`SlipBC`, :class:`PressureBC`).
Faces not covered get the defaults of their boundary name: ``wall`` a Navier
slip wall with ``slip_length`` (0 = no slip; free slip where there is air, see
``air_wall``), ``top`` atmospheric pressure p = 0, ``outlet`` a plug outflow
set by ``outlet_mode``, ``axis`` symmetry. A pressure face is an
outflow/inflow face: p imposed, du/dn = 0.

Walls in two phases (MODEL.md section 4), ``air_wall = "free_slip"`` with a
``phi`` field: the tangential wall conductance of a Navier wall,
``eta A / (lambda + d_n)`` (``d_n`` the normal distance of the wall cell's
centre), is multiplied by ``phi`` of the wall cell (clipped to [0, 1], read
from the last sweep): free slip in air, the granular slip length in
granular material, and a smooth blend across the interface, where the
effective slip length is ``(lambda + d_n) / phi - d_n``.

Outlet (``outlet_mode``): ``"velocity"`` imposes ``outlet_velocity``;
``"flow_rate"`` imposes a volumetric rate ``outlet_flow_rate`` (m^3/s),
exactly through the outlet of an axisymmetric mesh (area ``2 pi int r dr``)
and, on a planar mesh, as the velocity ``Q / (pi (W/2)^2)`` of the real
cylindrical outlet of diameter W = the planar outlet width; ``"beverloo"``
takes Q from :func:`beverloo_flow_rate` (mixture diameter and bulk density
from ``context["mixture"]`` or the parameters); ``"closed"`` makes the outlet
a no-slip wall. :meth:`NavierStokes.outlet_discharge` reports what is imposed.

Known limits: a *sharp* density step across a tilted interface drives
spurious air currents (the discrete pressure cannot be continuous there): use
the smooth profile of the level set (a tanh over about one cell removes it).
Near the axis the r-weighted face fluxes are first order (O(h/r) truncation
in the first cells), as for any finite-volume axisymmetric scheme.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import fipy as fp
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from fipy.tools.numerix import MA
from scipy.sparse.csgraph import maximum_bipartite_matching

from ..core.fields import FieldRegistry
from ..core.registry import Param
from ..core.submodel import FlowModel
from ..errors import SceneError
from ..geometry.mesh import planar_cell_areas, planar_face_lengths
from ..verification.reference import ghia_re100_u_centerline
from . import mumps
from .domain import PROFILE_LIMIT, profile_coordinate

#: A set of boundary faces: a boundary name of the SiloMesh, a boolean array
#: over all faces, or a callable ``(x_face, y_face) -> bool array`` (m).
FaceSelector = str | np.ndarray | Callable[[np.ndarray, np.ndarray], np.ndarray]

#: Beverloo's constants (Nedderman 1992): discharge coefficient C and empty-annulus factor k.
BEVERLOO_C, BEVERLOO_K = 0.58, 1.5

#: A face is treated as orthogonal (no correction terms) below this relative skewness.
_ORTHOGONAL_TOL = 1e-9

#: GMRES with reused LU factors, per factorisation: (iterations at most, iterations beyond which
#: the next sweep factorises afresh). An iteration costs a triangular solve, about 1/25 of a
#: SuperLU and 1/11 of a MUMPS factorisation at 10k cells: a failed attempt costs about one
#: factorisation, a slow success a third of one.
_REUSE_ITERATIONS = {"superlu": (30, 8), "mumps": (12, 4)}

#: after a reused factorisation fails, the next sweeps factorise directly; each further failure in a
#: row doubles how many (up to this many): a failed attempt costs about a factorisation and a half
_REUSE_BACKOFF_MAX = 32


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


@dataclass(frozen=True)
class OutletDischarge:
    """What the outlet imposes (see :meth:`NavierStokes.outlet_discharge`).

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


def _minimum_vertex_cover(bipartite: sp.csr_matrix) -> tuple[np.ndarray, np.ndarray]:
    """Minimum vertex cover ``(rows, columns)`` (boolean masks) of a bipartite graph (König's theorem).

    From a maximum matching: Z = the vertices reachable from the unmatched
    rows by alternating paths (any edge row -> column, matched edge column ->
    row); the cover is the rows outside Z and the columns in Z.
    """
    n_rows, n_cols = bipartite.shape
    match_row = maximum_bipartite_matching(bipartite, perm_type="column")  # row -> column or -1
    match_col = np.full(n_cols, -1)
    matched = match_row >= 0
    match_col[match_row[matched]] = np.flatnonzero(matched)
    z_rows, z_cols = ~matched, np.zeros(n_cols, dtype=bool)
    transpose = bipartite.T.tocsr()
    frontier = z_rows.copy()
    while frontier.any():
        cols = (transpose @ frontier.astype(float) > 0) & ~z_cols
        z_cols |= cols
        rows = np.zeros(n_rows, dtype=bool)
        partner = match_col[cols]
        rows[partner[partner >= 0]] = True
        frontier = rows & ~z_rows
        z_rows |= rows
    return ~z_rows, z_cols


def nested_dissection(graph: sp.spmatrix, points: np.ndarray, leaf: int = 32) -> np.ndarray:
    """Fill-reducing order of the nodes of a symmetric sparse ``graph`` by geometric nested dissection.

    The node set is split at the median of ``points`` (2, n) (m) along its
    longer extent; the separator is a minimum vertex cover of the edges across
    the cut (:func:`_minimum_vertex_cover`), so that removing it disconnects
    the halves. Each half is ordered recursively (sets of at most ``leaf``
    nodes as they come), the separator last: elimination in this order fills
    in only within the halves and the separators, as it should for a 2D mesh.
    On the flow matrices of the silo meshes (4k-80k cells, ``bench/bench_flow.py``)
    it gives half the fill of SuperLU's COLAMD and 15-30 % less than
    MMD_AT_PLUS_A, and factorises 5-7x and 1.7-2.7x faster than they do.

    Returns
    -------
    A permutation of ``range(n)``.
    """
    graph = sp.csr_matrix(graph)
    n = graph.shape[0]
    order: list[np.ndarray] = []
    # explicit stack, children before separators: ("split", nodes) or ("emit", nodes)
    stack: list[tuple[str, np.ndarray]] = [("split", np.arange(n))]
    while stack:
        action, nodes = stack.pop()
        if action == "emit" or nodes.size <= leaf:
            order.append(nodes)
            continue
        x = points[:, nodes]
        axis = int(np.argmax(np.ptp(x, axis=1)))
        upper = x[axis] > np.median(x[axis])
        if upper.all() or not upper.any():
            order.append(nodes)
            continue
        low, high = nodes[~upper], nodes[upper]
        cut = (graph[low][:, high] != 0).astype(np.int8).tocsr()
        rows = np.flatnonzero(np.diff(cut.indptr) > 0)
        cols = np.flatnonzero(np.bincount(cut.indices, minlength=high.size) > 0)
        cover_rows, cover_cols = _minimum_vertex_cover(cut[rows][:, cols].tocsr())
        in_low = np.zeros(low.size, dtype=bool)
        in_low[rows[cover_rows]] = True
        in_high = np.zeros(high.size, dtype=bool)
        in_high[cols[cover_cols]] = True
        stack.append(("emit", np.r_[low[in_low], high[in_high]]))
        stack.append(("split", high[~in_high]))
        stack.append(("split", low[~in_low]))
    return np.concatenate(order)


def coupling_graph(mesh: Any) -> sp.csr_matrix:
    """Cells whose unknowns may couple in the flow system: a shared vertex or a common face neighbour.

    The schemes of :class:`NavierStokes` couple a cell with the cells around
    its vertices (tangential and transpose terms) and with its face
    neighbours' face neighbours (Rhie-Chow flux, cell gradients). Returns the
    symmetric (cells x cells) structure, the diagonal included (values 1).
    """
    nc = int(mesh.numberOfCells)
    ids = np.asarray(mesh.faceCellIDs.filled(-1))
    fv = np.asarray(MA.filled(mesh.faceVertexIDs, -1))
    # cell-vertex incidence through the faces of each cell
    cv = [(ids[s], fv[k]) for s in range(2) for k in range(fv.shape[0])]
    pc = np.concatenate([c for c, _ in cv])
    pv = np.concatenate([v for _, v in cv])
    keep = (pc >= 0) & (pv >= 0)
    incidence = _sparse(pc[keep], pv[keep], np.ones(int(keep.sum())), (nc, int(pv.max()) + 1))
    f = np.flatnonzero((ids[0] >= 0) & (ids[1] >= 0))  # interior faces
    pairs = _sparse(np.r_[ids[0, f], ids[1, f]], np.r_[ids[1, f], ids[0, f]], np.ones(2 * f.size), (nc, nc))
    neighbours = pairs + sp.identity(nc, format="csr")
    graph = (incidence @ incidence.T + neighbours @ neighbours).tocsr()
    graph.data[:] = 1.0
    return graph


class SystemPattern:
    """The sparsity pattern of the coupled (u, v, p) matrix: dense 3 x 3 blocks on the cells' :func:`coupling_graph`.

    The assembly drops entries that cancel to zero (SciPy's sparse sums and
    products), so the blocks' own pattern changes from sweep to sweep by a
    few entries. Mapped into this fixed superset (the missing entries as
    explicit zeros), the matrix keeps one pattern per mesh: the symbolic
    analysis of the factorisation holds from sweep to sweep, and depends on
    the mesh only (a resumed run factorises exactly as an uninterrupted one).
    Entries are stored in the CSC order of ``P A P^T``, ``P`` the unknown
    order ``perm`` (None: the natural one). A block entry between cells the
    graph does not couple (not expected) adds that pair of cells to the
    graph; :attr:`growths` counts that.
    """

    def __init__(self, graph: sp.spmatrix, n_cells: int, perm: np.ndarray | None) -> None:
        self.n_cells = n_cells
        self.n = 3 * n_cells
        self.perm = perm
        self._inverse = np.arange(self.n)
        if perm is not None:
            self._inverse[perm] = np.arange(self.n)
        self.growths = 0
        self._build(sp.csr_matrix(graph))

    def _build(self, graph: sp.csr_matrix) -> None:
        graph = graph.copy()
        graph.sum_duplicates()
        graph.sort_indices()
        graph.data[:] = 1.0
        self.graph = graph
        nc, n = self.n_cells, self.n
        rows = np.repeat(np.arange(nc), np.diff(graph.indptr))
        self._cell_keys = rows.astype(np.int64) * nc + graph.indices  # sorted: the graph's CSR order
        keys = {
            (i, j): self._inverse[graph.indices + j * nc].astype(np.int64) * n + self._inverse[rows + i * nc]
            for i in range(3)
            for j in range(3)
        }
        self.keys = np.sort(np.concatenate(list(keys.values())))
        self.indices = (self.keys % n).astype(np.int32)
        self.columns = (self.keys // n).astype(np.int32)
        self.indptr = np.r_[0, np.cumsum(np.bincount(self.columns, minlength=n))].astype(np.int32)
        # position in the pattern of every graph entry, for each block
        self._place = {ij: np.searchsorted(self.keys, k) for ij, k in keys.items()}
        # per block (i, j): its last structure (indptr, indices) and (positions, global rows)
        self._blocks: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}

    @property
    def size(self) -> int:
        """Number of stored entries."""
        return int(self.keys.size)

    def positions(self, blocks: dict[tuple[int, int], sp.csr_matrix]) -> dict[tuple[int, int], tuple]:
        """For each CSR block ``(i, j)`` (n_cells x n_cells): (positions of its entries, their global rows).

        Kept per block while its structure holds; the graph grows first if a
        block couples cells it does not.
        """
        nc = self.n_cells

        def cell_keys(b: sp.csr_matrix) -> tuple[np.ndarray, np.ndarray]:
            rows = np.repeat(np.arange(nc), np.diff(b.indptr))
            return rows, rows.astype(np.int64) * nc + b.indices

        def holds(ij: tuple[int, int], b: sp.csr_matrix) -> bool:
            hit = self._blocks.get(ij)
            return hit is not None and np.array_equal(hit[0], b.indptr) and np.array_equal(hit[1], b.indices)

        located = {ij: cell_keys(b) for ij, b in blocks.items() if not holds(ij, b)}
        outside = []
        for _, keys in located.values():
            where = np.minimum(np.searchsorted(self._cell_keys, keys), self._cell_keys.size - 1)
            outside.append(keys[self._cell_keys[where] != keys])
        pairs = np.unique(np.concatenate(outside)) if outside else np.zeros(0, dtype=np.int64)
        if pairs.size:
            self.growths += 1
            pairs = np.r_[pairs, (pairs % nc) * nc + pairs // nc]  # symmetric
            self._build(self.graph + _sparse(pairs // nc, pairs % nc, np.ones(pairs.size), (nc, nc)))
            located = {ij: cell_keys(b) for ij, b in blocks.items()}  # the build emptied the cache
        for (i, j), (rows, keys) in located.items():
            pos = self._place[(i, j)][np.searchsorted(self._cell_keys, keys)]
            b = blocks[(i, j)]
            self._blocks[(i, j)] = (b.indptr.copy(), b.indices.copy(), pos, rows + i * nc)
        return {ij: self._blocks[ij][2:] for ij in blocks}

    def matrix(self, blocks: dict[tuple[int, int], sp.csr_matrix], scale: np.ndarray) -> sp.csc_matrix:
        """``P diag(scale) A P^T`` in this pattern, ``A`` given by its non-empty CSR blocks."""
        where = self.positions(blocks)  # first: it may grow the pattern
        data = np.zeros(self.size)
        for key, (pos, rows) in where.items():
            data[pos] = blocks[key].data * scale[rows]
        a = sp.csc_matrix((data, self.indices, self.indptr), shape=(self.n, self.n))
        a.has_sorted_indices = True
        return a


class NavierStokes(FlowModel, name="navier_stokes"):
    """Coupled velocity-pressure solver of eqs. (1)-(2) with variable rho and eta.

    Parameters
    ----------
    bcs
        Boundary conditions, applied in order over the defaults of the
        boundary names (later entries win on shared faces).
    **params
        See :attr:`params`.

    Notes
    -----
    ``rho`` and ``eta`` are the ``density`` and ``viscosity`` fields if another
    submodel provides them (read from the last sweep, so a rheology that
    depends on ``shear_rate`` may come after this submodel), otherwise the
    constants ``density`` and ``viscosity``; ``phi`` (if provided) sets the
    phase of the walls. Steady states: sweep with ``dt = math.inf`` (no
    transient term) or march in pseudo-time.
    """

    description = "incompressible Stokes / Navier-Stokes, coupled (u, v, p) with Rhie-Chow fluxes"
    provides = ("velocity", "face_velocity", "pressure", "shear_rate")
    nonlinear = True
    params = {
        "inertia": Param(False, bool, doc="include rho u.grad u (False: Stokes flow)"),
        "density": Param(1.0, float, 0.0, None, open_low=True, unit="kg/m^3", doc="rho without a density field"),
        "viscosity": Param(1.0, float, 0.0, None, open_low=True, unit="Pa s", doc="eta without a viscosity field"),
        "gravity": Param(9.81, float, 0.0, None, unit="m/s^2", doc="|g|; g points along -y"),
        "slip_length": Param(0.0, float, 0.0, None, unit="m", doc="Navier slip length of the 'wall' boundary"),
        "air_wall": Param(
            "free_slip",
            str,
            choices=("free_slip", "same"),
            doc="'wall' where phi = 0: free slip (friction scaled by phi), or the same slip length",
        ),
        "outlet_mode": Param(
            "velocity",
            str,
            choices=("velocity", "flow_rate", "beverloo", "closed"),
            doc="what sets the plug outflow at the 'outlet'",
        ),
        "outlet_velocity": Param(0.0, float, 0.0, None, unit="m/s", doc="plug outflow speed (outlet_mode velocity)"),
        "outlet_flow_rate": Param(
            0.0, float, 0.0, None, unit="m^3/s", doc="volumetric rate of the real outlet (outlet_mode flow_rate)"
        ),
        "beverloo_c": Param(BEVERLOO_C, float, 0.0, None, open_low=True, doc="Beverloo's discharge coefficient C"),
        "beverloo_k": Param(BEVERLOO_K, float, 0.0, None, doc="Beverloo's empty-annulus factor k"),
        "particle_diameter": Param(
            None, float, 0.0, None, open_low=True, unit="m", doc="mean d for Beverloo (default: the mixture's)"
        ),
        "bulk_density": Param(
            None, float, 0.0, None, open_low=True, unit="kg/m^3", doc="rho_b for Beverloo (default: the mixture's)"
        ),
        "convection": Param("central", str, choices=("central", "upwind"), doc="face value in u.grad u"),
        "linearization": Param("newton", str, choices=("newton", "picard"), doc="of u.grad u about the last sweep"),
        "face_viscosity": Param("harmonic", str, choices=("harmonic", "arithmetic"), doc="eta at faces"),
        "face_density": Param(
            "profile",
            str,
            choices=("profile", "crossing"),
            doc="rho at faces in the gravity force: mean along the centre line of the level set's profile "
            "(a density blended from phi), or weighted by where the centre line crosses the face",
        ),
        "transpose_form": Param(
            "auto",
            str,
            choices=("auto", "tangential", "gradient"),
            doc="div(eta grad u^T): vertex tangential derivatives, cell gradients, or by mesh orthogonality",
        ),
        "force_reconstruction": Param(
            "auto",
            str,
            choices=("auto", "gauss_green", "least_squares"),
            doc="cell force from the face forces: balanced Gauss-Green, least squares, or by mesh orthogonality",
        ),
        "stabilisation": Param(1.0, float, 0.0, None, open_low=True, doc="factor on the stabilisation time scale tau"),
        "pressure_stabilisation": Param(
            "rhie_chow",
            str,
            choices=("rhie_chow", "brezzi_pitkaranta"),
            doc="face flux correction tau (R_f - f_f.d) or tau R_f",
        ),
        "linear_solver": Param(
            "auto",
            str,
            choices=("auto", "mumps", "superlu"),
            doc="sparse LU of the coupled system: MUMPS, SciPy's SuperLU, or MUMPS where its library is built (auto)",
        ),
        "lu_ordering": Param(
            "nested_dissection",
            str,
            choices=("nested_dissection", "MMD_AT_PLUS_A", "COLAMD", "MMD_ATA", "NATURAL"),
            doc="fill-reducing ordering: geometric nested dissection, or SuperLU's (MUMPS then chooses its own)",
        ),
        "lu_reuse": Param(
            True, bool, doc="precondition GMRES with the last LU factors, refactorise when it does not converge"
        ),
        "linear_tolerance": Param(
            1e-13, float, 0.0, 1e-6, open_low=True, doc="max-norm residual of a reused-LU solve, relative to the rhs"
        ),
        "velocity_scale": Param(
            1e-6, float, 0.0, None, open_low=True, unit="m/s", doc="floor of the velocity scale of the residual"
        ),
        "tolerance": Param(1e-8, float, 0.0, 1.0, open_low=True, doc="sweep tolerance on max|du| / max|u|"),
        "cfl_weight": Param(
            1.0,
            float,
            0.0,
            1.0,
            doc="weight of the flow's speed / size in the step's CFL rate (0: the implicit flow does not limit it)",
        ),
    }

    def __init__(self, *, bcs: Sequence[BoundaryCondition] = (), **params: Any) -> None:
        full = self.resolve_params(params, "flow")
        super().__init__(**full)
        self.bcs = list(bcs)
        self.last_solve_time = 0.0
        self.last_lu_time = 0.0
        self.last_linear_iterations = 0
        self.last_assembly_time = 0.0
        self.factorisations = 0
        self._lu: Any = None
        self._lu_matrix: sp.csc_matrix | None = None  # the matrix of the factors in _lu
        self._reuse_skip = 0  # sweeps left that factorise without trying the last factors
        self._reuse_backoff = 1  # sweeps skipped after the next failed reuse
        self._pattern: SystemPattern | None = None
        self._mumps: tuple[SystemPattern, int, mumps.MumpsLU] | None = None  # (pattern, its growths, factors)
        self._last_x: np.ndarray | None = None
        solver = self.p["linear_solver"]
        if solver == "mumps" and not mumps.available():
            raise SceneError(
                "flow.linear_solver",
                f"'mumps' needs the MUMPS library ({mumps.unavailable_reason()}); allowed: auto, mumps, superlu",
            )
        self.use_mumps = solver == "mumps" or (solver == "auto" and mumps.available())

    # -- set-up -------------------------------------------------------------------------
    def setup(self, mesh: Any, fields: FieldRegistry, context: dict[str, Any]) -> None:
        super().setup(mesh, fields, context)
        m = mesh.mesh
        self.axisymmetric = bool(getattr(mesh, "axisymmetric", False))
        self.mixture = context.get("mixture") if context else None
        self._build_geometry(m)
        self._classify_faces(mesh)
        self._build_operators()
        nc, nf = self.n_cells, self.n_faces
        self.velocity = fp.CellVariable(mesh=m, name="velocity", rank=1, value=np.zeros((2, nc)))
        self.face_velocity = fp.FaceVariable(mesh=m, name="face_velocity", rank=1, value=np.zeros((2, nf)))
        self.pressure = fp.CellVariable(mesh=m, name="pressure", value=0.0)
        self.shear_rate = fp.CellVariable(mesh=m, name="shear_rate", value=0.0)
        self.flux = np.zeros(nf)  # volumetric face flux along FiPy's face normal (m^2/s or m^3/s/rad)
        for name in self.provides:
            fields.provide(name, getattr(self, name), self.name)
        self._old: dict[str, np.ndarray] = self.state()
        self._saved: dict[str, np.ndarray] = self.state()
        self.density_field = None
        self.density_law = None
        self.viscosity_field = None
        self.phi_field = None

    def link(self) -> None:
        f = self.fields
        self.density_field = f["density"] if "density" in f else None
        self.density_law = f.law("density") if "density" in f else None
        self.viscosity_field = f["viscosity"] if "viscosity" in f else None
        self.phi_field = f["phi"] if "phi" in f else None

    def _build_geometry(self, m: Any) -> None:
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
        form = self.p["transpose_form"]
        self.tangential = form == "tangential" or (form == "auto" and not self.orthogonal)
        self.use_vertices = self.tangential or not self.orthogonal
        self.coupling = coupling_graph(m)  # cells that may couple in the system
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

    def _face_mask(self, silo_mesh: Any, where: FaceSelector) -> np.ndarray:
        exterior = np.zeros(self.n_faces, dtype=bool)
        exterior[self.fb] = True
        if isinstance(where, str):
            mask = np.asarray(silo_mesh.boundaries[where], dtype=bool)
        elif callable(where):
            mask = np.asarray(where(self.xf[0], self.xf[1]), dtype=bool)
        else:
            mask = np.asarray(where, dtype=bool)
        return mask & exterior

    def _classify_faces(self, silo_mesh: Any) -> None:
        """Per boundary face: kind (velocity or pressure), slip length, wall velocity, pressure."""
        defaults: list[BoundaryCondition] = []
        names = getattr(silo_mesh, "boundaries", {})
        if "wall" in names:
            defaults.append(SlipBC("wall", self.p["slip_length"], phase=self.p["air_wall"] == "free_slip"))
        if "top" in names:
            defaults.append(PressureBC("top", 0.0))
        self.outlet_mask = (
            self._face_mask(silo_mesh, "outlet") if "outlet" in names else np.zeros(self.n_faces, dtype=bool)
        )
        self._outlet = self._outlet_setup(silo_mesh)
        if "outlet" in names:
            defaults.append(VelocityBC("outlet", 0.0, -self._outlet.velocity))
        if "axis" in names:
            defaults.append(SlipBC("axis", math.inf))
        nf = self.n_faces
        self.is_pressure = np.zeros(nf, dtype=bool)  # otherwise: velocity (incl. slip) face
        self.slip = np.zeros(nf)
        self.phase_wall = np.zeros(nf, dtype=bool)
        self.wall_u = np.zeros((2, nf))
        self.p_bnd = np.zeros(nf)
        for bc in defaults + self.bcs:
            mask = self._face_mask(silo_mesh, bc.where)
            if isinstance(bc, PressureBC):
                self.is_pressure[mask] = True
                self.p_bnd[mask] = bc.p
            else:
                self.is_pressure[mask] = False
                self.slip[mask] = bc.slip_length if isinstance(bc, SlipBC) else 0.0
                self.phase_wall[mask] = isinstance(bc, SlipBC) and bc.phase
                self.wall_u[:, mask] = np.array([[bc.u], [bc.v]])
        pb = self.is_pressure[self.fb]
        self.bp, self.bv = np.flatnonzero(pb), np.flatnonzero(~pb)  # indices into fb
        # friction factor of a Navier wall, d_n / (lambda + d_n): 1 no slip, 0 free slip
        lam, dn = self.slip[self.fb[self.bv]], self.dn_bnd[self.bv]
        finite = np.where(np.isinf(lam), 0.0, lam)
        self.wall_friction0 = np.where(np.isinf(lam), 0.0, dn / (finite + dn))

    # -- outlet ----------------------------------------------------------------------------
    def _outlet_setup(self, silo_mesh: Any) -> OutletDischarge:
        """The plug velocity of the outlet from ``outlet_mode`` (see :class:`OutletDischarge`)."""
        mode = self.p["outlet_mode"]
        faces = np.flatnonzero(self.outlet_mask)
        mesh_area = float(self.area[faces].sum())  # m (planar) or m^2 per radian (axisymmetric)
        diameter = self._outlet_diameter(silo_mesh, faces)
        real_area = math.nan
        if faces.size:
            real_area = 2.0 * math.pi * mesh_area if self.axisymmetric else math.pi * (0.5 * diameter) ** 2
        rho_b = self._mixture_value("bulk_density", "rho_bulk")
        if mode == "closed":
            velocity, rate = 0.0, 0.0
        elif mode == "velocity":
            velocity = float(self.p["outlet_velocity"])
            rate = velocity * real_area if faces.size else 0.0
        else:
            if not faces.size:
                raise ValueError(f"outlet_mode {mode!r} needs a mesh with an 'outlet' boundary")
            if mode == "flow_rate":
                rate = float(self.p["outlet_flow_rate"])
            else:
                d = self._mixture_value("particle_diameter", "mean_diameter")
                if d is None or rho_b is None:
                    raise ValueError(
                        "outlet_mode 'beverloo' needs particle_diameter and bulk_density (params or context mixture)"
                    )
                mass = beverloo_flow_rate(
                    diameter, d, rho_b, self.p["beverloo_c"], self.p["beverloo_k"], self.p["gravity"]
                )
                rate = mass / rho_b
            velocity = rate / real_area
        mass_rate = rate * rho_b if rho_b is not None else math.nan
        return OutletDischarge(mode, velocity, rate, mass_rate, diameter, velocity * mesh_area)

    def _mixture_value(self, param: str, attribute: str) -> float | None:
        """A parameter if given, else the context mixture's attribute (a method is called), else None."""
        if self.p.get(param) is not None:
            return float(self.p[param])
        if self.mixture is None or not hasattr(self.mixture, attribute):
            return None
        value = getattr(self.mixture, attribute)
        return float(value() if callable(value) else value)

    def _outlet_diameter(self, silo_mesh: Any, faces: np.ndarray) -> float:
        """Outlet diameter (m): the geometry's ``outlet_width`` if it has one, else from the outlet vertices."""
        if not faces.size:
            return math.nan
        width = getattr(getattr(silo_mesh, "geometry", None), "outlet_width", None)
        if width is not None:
            return float(width)
        m = silo_mesh.mesh
        verts = np.asarray(MA.filled(m.faceVertexIDs, 0))[:2, faces].ravel()
        x = np.asarray(m.vertexCoords, dtype=float)[0, verts]
        return float(2.0 * x.max()) if self.axisymmetric else float(x.max() - x.min())

    def outlet_discharge(self) -> OutletDischarge:
        """The imposed outlet plug velocity (m/s) and volumetric rate (m^3/s), see :class:`OutletDischarge`."""
        return self._outlet

    # -- mesh-only operators ------------------------------------------------------------
    def _build_operators(self) -> None:
        """Mesh-only sparse operators (cells x faces and faces x cells), built once."""
        nc, ni, nf = self.n_cells, self.fi.size, self.n_faces
        fi, fb = self.fi, self.fb
        k = np.arange(ni)
        # (phi_1 - phi_0) on interior faces
        self.dif = _sparse(np.r_[k, k], np.r_[self.c0, self.c1], np.r_[-np.ones(ni), np.ones(ni)], (ni, nc))
        # sum over the faces of a cell of a flux oriented 0 -> 1 (outward of cell 0)
        self.sum_int = -self.dif.T.tocsr()
        nb = fb.size
        self.sum_bnd = _sparse(self.cb, np.arange(nb), np.ones(nb), (nc, nb))
        self.cell_sum = _sparse(
            np.r_[self.c0, self.c1, self.cb],
            np.r_[fi, fi, fb],
            np.r_[np.ones(ni), -np.ones(ni), np.ones(nb)],
            (nc, nf),
        )
        self.interp = _sparse(np.r_[k, k], np.r_[self.c0, self.c1], np.r_[self.alpha, 1.0 - self.alpha], (ni, nc))
        self.pick_bnd = _sparse(np.arange(nb), self.cb, np.ones(nb), (nb, nc))
        # the same in FiPy's face order (faces x cells): interior differences and interpolation,
        # the cell of a boundary face
        self.dif_all = _sparse(np.r_[fi, fi], np.r_[self.c0, self.c1], np.r_[-np.ones(ni), np.ones(ni)], (nf, nc))
        self.interp_all = _sparse(np.r_[fi, fi], np.r_[self.c0, self.c1], np.r_[self.alpha, 1.0 - self.alpha], (nf, nc))
        bp, bv = self.bp, self.bv
        self.pick_p_all = _sparse(fb[bp], self.cb[bp], np.ones(bp.size), (nf, nc))
        # embedding of interior / pressure-face rows into all faces
        self.embed_int = _sparse(fi, k, np.ones(ni), (nf, ni))
        self.embed_p = _sparse(fb[bp], np.arange(bp.size), np.ones(bp.size), (nf, bp.size))

        def reconstruction(extra: np.ndarray) -> tuple[sp.csr_matrix, sp.csr_matrix]:
            """Least-squares cell vectors from the interior faces plus the boundary faces ``extra``."""
            return _reconstruction(
                nc,
                np.r_[self.c0, self.cb[extra]],
                np.r_[self.c1, -np.ones(extra.size, dtype=int)],
                np.hstack([self.dhat_int, self.dhat_bnd[:, extra]]),
                np.r_[self.area[fi] / self.dist_int, self.area[fb[extra]] / self.dist_bnd[extra]],
            )

        # force: interior faces + pressure faces (a wall carries its own normal force)
        self.force_ls = reconstruction(bp)
        # the cell gradient of a scalar from its interior differences (exact for a linear field)
        scaled_dif = (sp.diags(1.0 / self.dist_int) @ self.dif).tocsr()
        self.scalar_grad = [(rx @ scaled_dif).tocsr() for rx in reconstruction(np.zeros(0, dtype=int))]
        recon = self.p["force_reconstruction"]
        self.gauss_green = recon == "gauss_green" or (recon == "auto" and not self.orthogonal)
        self.force_recon = self._balanced_gauss_green(self.force_ls) if self.gauss_green else self.force_ls
        # velocity gradient: interior faces + velocity faces (known wall values)
        self.grad_recon = reconstruction(bv)
        # pressure differences on the force faces: p_1 - p_0, and 0 - p_P on pressure faces
        self.dp = sp.vstack([self.dif, -self.pick_bnd[bp]]).tocsr()
        self.dist_force = np.r_[self.dist_int, self.dist_bnd[bp]]
        self.d_force = np.hstack([self.d_int, self.d_bnd[:, bp]])
        self.dhat_force = np.hstack([self.dhat_int, self.dhat_bnd[:, bp]])
        # G_k: the pressure part of the cell force per volume, f = -G p + b
        scaled_dp = sp.diags(1.0 / self.dist_force) @ self.dp
        self.grad_p = [(rx @ scaled_dp).tocsr() for rx in self.force_recon]
        # the Rhie-Chow term subtracts the least-squares cell force (exact for a linear pressure
        # like the momentum's force, and a 1-ring stencil where the Gauss-Green force has 2 rings)
        self.rc_grad_p = [(rx @ scaled_dp).tocsr() for rx in self.force_ls] if self.gauss_green else self.grad_p
        # Rhie-Chow: the interpolated cell term along dhat
        self.f_dot = [(sp.diags(self.dhat_int[k_]) @ self.interp).tocsr() for k_ in range(2)]
        self.f_dot_b = [(sp.diags(self.dhat_bnd[k_, bp]) @ self.pick_bnd[bp]).tocsr() for k_ in range(2)]
        # in FiPy's face order: the Rhie-Chow pressure difference (interior -(p_1 - p_0), pressure
        # faces p_P), the interpolated cell term along dhat, and the face velocity A n.u
        self.rc_dp_all = (
            self.embed_int @ (-self.dif) + _sparse(fb[bp], self.cb[bp], np.ones(bp.size), (nf, nc))
        ).tocsr()
        self.f_dot_all = [
            (
                self.embed_int @ _row_scale(self.f_dot[k_], self.area[fi])
                + self.embed_p @ _row_scale(self.f_dot_b[k_], self.area[fb[bp]])
            ).tocsr()
            for k_ in range(2)
        ]
        to_faces = self.interp_all + self.pick_p_all
        self.flux_vel_base = [_row_scale(to_faces, self.area * self.normal[j]) for j in range(2)]
        self.skew_all = np.zeros(nf)
        if self.use_vertices:
            self.skew_all[fi[self.nonorth_int]] = self.skew_int[self.nonorth_int]
            open_skew = bp[self.nonorth_bnd[bp]]
            self.skew_all[fb[open_skew]] = self.dt_bnd[open_skew]
        self.sin_over_cos = np.where(self.nonorth_int, self.sin_int / self.cos_int, 0.0)
        self._face_cache: tuple | None = None
        # axisymmetric transpose term: 1 / r at faces (0 on the axis, where the area is 0)
        r_f = self.xf[0]
        self.inv_r_face = np.divide(1.0, r_f, out=np.zeros(nf), where=r_f > 0) if self.axisymmetric else None
        self._ordering: np.ndarray | None = None

    def _balanced_gauss_green(self, ls: tuple[sp.csr_matrix, sp.csr_matrix]) -> tuple[sp.csr_matrix, sp.csr_matrix]:
        """Cell force per volume from the face forces R: conservative, balanced and exact for a uniform force.

        ``V_P f_P = sum_f A n [w_P d R_f + fbar_f.(x_f - x_I)] + walls + E_P f_P^LS``:
        ``w_P d`` the part of the centre line from P to the face, ``fbar`` the
        linear interpolation of the least-squares cell forces ``ls`` (a face
        value, so the term cancels between the two cells), a wall face the
        cell's own least-squares force extrapolated to it, and (axisymmetric)
        ``E_P = sum_f l^3 n t_r t^T / 12`` the part of ``int r n (x - x_P)^T``
        the face-centre rule misses. The pressure part of the interior sum
        telescopes over the cells, unlike a least-squares fit of the faces.
        """
        nc, ni = self.n_cells, self.fi.size
        fi, fb, bp, bv = self.fi, self.fb, self.bp, self.bv
        n_forces = ni + bp.size
        n_i, area_i = self.normal[:, fi], self.area[fi]
        d = self.dist_int
        k = np.arange(ni)
        x_cross = self.xc[:, self.c0] + self.path0 * self.d_int
        skew = self.xf[:, fi] - x_cross
        fbar = [(self.interp @ lk).tocsr() for lk in ls]
        e_kj = None
        if self.axisymmetric:
            # E_P: for every face of the cell with its outward n and t (a sign change for cell 1)
            ell = self.face_length
            e_kj = np.zeros((2, 2, nc))
            for kk in range(2):
                for j in range(2):
                    e = ell**3 * self.normal[kk] * self.tangent[0] * self.tangent[j] / 12.0
                    e_kj[kk, j] = (
                        np.bincount(self.c0, e[fi], minlength=nc)
                        - np.bincount(self.c1, e[fi], minlength=nc)
                        + np.bincount(self.cb, e[fb], minlength=nc)
                    )
        out = []
        fvb, fpb = fb[bv], fb[bp]
        for kk in range(2):
            own = _sparse(
                np.r_[self.c0, self.c1],
                np.r_[k, k],
                np.r_[area_i * n_i[kk] * self.path0 * d, area_i * n_i[kk] * (1.0 - self.path0) * d],
                (nc, n_forces),
            )
            tangential = sum(
                (self.sum_int @ sp.diags(area_i * n_i[kk] * skew[j]) @ fbar[j] for j in range(2)),
                start=sp.csr_matrix((nc, n_forces)),
            )
            open_faces = _sparse(
                self.cb[bp],
                ni + np.arange(bp.size),
                self.area[fpb] * self.normal[kk, fpb] * self.dist_bnd[bp],
                (nc, n_forces),
            )
            walls = sp.csr_matrix((nc, n_forces))
            for j in range(2):
                w_kj = np.bincount(self.cb[bv], self.area[fvb] * self.normal[kk, fvb] * self.d_bnd[j, bv], minlength=nc)
                if e_kj is not None:
                    w_kj = w_kj + e_kj[kk, j]
                walls = walls + sp.diags(w_kj) @ ls[j]
            out.append((sp.diags(1.0 / self.volume) @ (own + tangential + open_faces + walls)).tocsr())
        return out[0], out[1]

    # -- properties ---------------------------------------------------------------------
    def properties(self) -> tuple[np.ndarray, np.ndarray]:
        """Cell density (kg/m^3) and viscosity (Pa s) used by the next sweep."""
        nc = self.n_cells
        rho = (
            np.asarray(self.density_field.value, dtype=float)
            if self.density_field is not None
            else np.full(nc, self.p["density"])
        )
        eta = (
            np.asarray(self.viscosity_field.value, dtype=float)
            if self.viscosity_field is not None
            else np.full(nc, self.p["viscosity"])
        )
        return rho, eta

    def _gravity_face_density(self, rho: np.ndarray, rho_f: np.ndarray) -> np.ndarray:
        """rho (kg/m^3) of the force rho g.(x_N - x_P) on the interior faces, then the pressure faces.

        ``face_density = "profile"`` with a density blended from ``phi`` (the
        level set's): the mean along the centre line of the level set's profile
        (:meth:`~fipyseg.physics.domain.BlendedDensity.segment_means`); on a
        pressure face from the cell to the face, the face's profile coordinate
        extrapolated with the cell's least-squares gradient of it. A level
        layering of one width is then balanced by a pressure to round-off.
        Otherwise the crossing-point weighting ``rho_f`` and, on pressure faces,
        the cell's density ``rho``.
        """
        cells_b = self.cb[self.bp]
        law = self.density_law
        if self.p["face_density"] != "profile" or law is None or self.phi_field is None:
            return np.r_[rho_f, rho[cells_b]]
        phi = np.asarray(self.phi_field.value, dtype=float)
        interior = law.segment_means(phi[self.c0], phi[self.c1], self.path0)
        coordinate = profile_coordinate(phi)
        grad = [g_k @ coordinate for g_k in self.scalar_grad]
        d_b = self.d_bnd[:, self.bp]
        s_face = coordinate[cells_b] + grad[0][cells_b] * d_b[0] + grad[1][cells_b] * d_b[1]
        phi_face = 1.0 / (1.0 + np.exp(-np.clip(s_face, -PROFILE_LIMIT, PROFILE_LIMIT)))
        boundary = law.segment_means(phi[cells_b], phi_face, np.ones(cells_b.size))
        return np.r_[interior, boundary]

    def _face_viscosity(self, eta: np.ndarray) -> np.ndarray:
        e0, e1 = eta[self.c0], eta[self.c1]
        if self.p["face_viscosity"] == "harmonic":
            return 1.0 / (self.path0 / e0 + (1.0 - self.path0) / e1)
        return self.alpha * e0 + (1.0 - self.alpha) * e1

    def wall_friction(self) -> np.ndarray:
        """Friction factor ``g = d_n / (lambda + d_n)`` of every velocity face (-), times ``phi`` on phase walls.

        1 is no slip, 0 free slip; the tangential wall conductance is
        ``eta A g / d_n``. ``phi`` (clipped to [0, 1]) is the wall cell's value
        of the ``phi`` field, when there is one.
        """
        g = self.wall_friction0
        if self.phi_field is None:
            return g
        phase = self.phase_wall[self.fb[self.bv]]
        if not phase.any():
            return g
        phi = np.clip(np.asarray(self.phi_field.value, dtype=float)[self.cb[self.bv]], 0.0, 1.0)
        return np.where(phase, g * phi, g)

    # -- cell gradient of the velocity --------------------------------------------------
    def _wall_share(self) -> tuple[np.ndarray, np.ndarray]:
        """Per velocity face: the cell's share of the tangential wall velocity and its tangent."""
        f = self.fb[self.bv]
        return 1.0 - self.wall_friction(), self.tangent[:, f]

    def wall_velocity(self, u: np.ndarray) -> np.ndarray:
        """Velocity (2, n_boundary_faces) on the velocity faces implied by the BCs and cell values ``u``."""
        f, c = self.fb[self.bv], self.cb[self.bv]
        n = self.normal[:, f]
        share, t = self._wall_share()
        wall = self.wall_u[:, f]
        un_wall = (wall * n).sum(axis=0)
        ut_wall = (wall * t).sum(axis=0)
        ut_cell = (u[:, c] * t).sum(axis=0)
        # u_b = (lam u_P + dn U_w) / (lam + dn) along t; lam = inf: u_b = u_P
        ut = share * ut_cell + (1.0 - share) * ut_wall
        return un_wall * n + ut * t

    def _gradient_operator(self, u: np.ndarray, eta: np.ndarray | None = None) -> tuple[list, list]:
        """Cell gradient as a linear map: ``du_j/dx_k = sum_m G[j][k][m] @ u_m + c[j][k]``.

        On slip walls the face velocity depends on the cell velocity (``u`` is
        only used for its shape); elsewhere the wall values are constants.
        With ``eta`` (cell viscosity, Pa s) the least-squares weights are the
        face viscous conductances ``eta_f A / d`` instead of ``A / d``.
        """
        nc, bv = self.n_cells, self.bv
        f, c = self.fb[bv], self.cb[bv]
        share, t = self._wall_share()
        wall_const = self.wall_velocity(np.zeros_like(u))  # u_b for u_P = 0
        pick = self.pick_bnd[bv]
        inv_d = 1.0 / self.dist_bnd[bv]
        ops: list = [[[None, None], [None, None]], [[None, None], [None, None]]]
        consts: list = [[None, None], [None, None]]
        recon = self.grad_recon
        if eta is not None:
            # a stiff cell next to a soft one must not take its velocity gradient from the
            # soft side: weighted by conductance, the gradient of a very viscous inclusion is
            # its own (with geometric weights, eta_stiff * the soft side's strain acted inside
            # the inclusion and it deformed whatever its viscosity)
            recon = _reconstruction(
                nc,
                np.r_[self.c0, c],
                np.r_[self.c1, -np.ones(bv.size, dtype=int)],
                np.hstack([self.dhat_int, self.dhat_bnd[:, bv]]),
                np.r_[self._face_viscosity(eta) * self.area[self.fi] / self.dist_int, eta[c] * self.area[f] * inv_d],
            )
        for j in range(2):
            e_j = np.r_[np.zeros(self.fi.size), wall_const[j] * inv_d]
            d_jm = []
            for m in range(2):
                inner = self.dif.multiply((j == m) / self.dist_int[:, None]).tocsr()
                wall = sp.diags((share * t[j] * t[m] - (j == m)) * inv_d) @ pick
                d_jm.append(sp.vstack([inner, wall]).tocsr())
            for k in range(2):
                consts[j][k] = recon[k] @ e_j
                for m in range(2):
                    ops[j][k][m] = recon[k] @ d_jm[m]
        return ops, consts

    def velocity_gradient(self, u: np.ndarray) -> np.ndarray:
        """Cell gradient ``G[i, k] = du_i/dx_k`` (2, 2, n_cells) (1/s), least squares, BC values at walls."""
        ub = self.wall_velocity(u)
        gx, gy = self.grad_recon
        grad = np.zeros((2, 2, self.n_cells))
        for i in range(2):
            r = np.r_[
                (self.dif @ u[i]) / self.dist_int,
                (ub[i] - u[i, self.cb[self.bv]]) / self.dist_bnd[self.bv],
            ]
            grad[i, 0], grad[i, 1] = gx @ r, gy @ r
        return grad

    def compute_shear_rate(self, u: np.ndarray) -> np.ndarray:
        """``|gamma_dot| = sqrt(2 D:D)`` (1/s) at cells; axisymmetric adds the hoop strain u_r / r."""
        g = self.velocity_gradient(u)
        two_dd = 2.0 * (g[0, 0] ** 2 + g[1, 1] ** 2) + (g[0, 1] + g[1, 0]) ** 2
        if self.axisymmetric:
            two_dd = two_dd + 2.0 * (u[0] / self.xc[0]) ** 2
        return np.sqrt(two_dd)

    # -- vertex velocities --------------------------------------------------------------
    def _vertex_operator(self, eta: np.ndarray, friction: np.ndarray) -> tuple[list, list]:
        """Vertex velocity as a linear map of the cell velocities: ``u_v,j = sum_m V[j][m] @ u_m + c[j]``.

        Interior and open-boundary vertices: the weighted least-squares linear
        fit of the cells around the vertex (weights ``eta_c / |x_c - x_v|``,
        exact for a linear field; a degenerate stencil falls back to its mean),
        blended towards the weighted mean by ``1 - min eta / max eta`` over the
        vertex. Vertices on velocity faces: the mean of the BC velocities of
        those faces (:meth:`wall_velocity`).
        """
        nc, nv = self.n_cells, self.n_vertices
        pv, pc, dx = self.v_pv, self.v_pc, self.v_dx
        eta_c = eta[pc]
        w = eta_c / self.v_dist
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
        starts = self.v_starts
        ratio = np.minimum.reduceat(eta_c, starts) / np.maximum.reduceat(eta_c, starts)
        beta = np.repeat(ratio, np.diff(np.r_[starts, pv.size]))
        coef = beta * fit + (1.0 - beta) * w / wsum[pv]
        # velocity-boundary vertices take the BC values of their faces
        bv = self.bv
        fvel = self.fb[bv]
        wall_vertices = np.r_[self.face_vertices[0, fvel], self.face_vertices[1, fvel]]
        wall_faces = np.r_[np.arange(bv.size), np.arange(bv.size)]
        count = np.bincount(wall_vertices, minlength=nv)
        on_wall = count > 0
        free = ~on_wall[pv]
        base = _sparse(pv[free], pc[free], coef[free], (nv, nc))
        share = 1.0 - friction
        t = self.tangent[:, fvel]
        wall_const = self.wall_velocity(np.zeros((2, nc)))
        wv = 1.0 / count[wall_vertices]
        cells = self.cb[bv][wall_faces]
        ops: list = [[None, None], [None, None]]
        consts: list = [None, None]
        for j in range(2):
            consts[j] = np.bincount(wall_vertices, wv * wall_const[j][wall_faces], minlength=nv)
            for m in range(2):
                vals = wv * share[wall_faces] * t[j][wall_faces] * t[m][wall_faces]
                walls = _sparse(wall_vertices, cells, vals, (nv, nc))
                ops[j][m] = (base + walls) if j == m else walls
        return ops, consts

    # -- the coupled system -------------------------------------------------------------
    def _face_derivatives(self, eta: np.ndarray, friction: np.ndarray) -> tuple:
        """Tangential face derivatives ``du_j/dt = D[j][m] @ u_m + d[j]`` (1/s) and face-mean u_r, cached."""
        cache = self._face_cache
        if cache is not None and np.array_equal(cache[0], eta) and np.array_equal(cache[1], friction):
            return cache[2]
        vop, vconst = self._vertex_operator(eta, friction)
        dt_op = [[(self.v_diff @ vop[j][m]).tocsr() for m in range(2)] for j in range(2)]
        dt_const = [self.v_diff @ vconst[j] for j in range(2)]
        ur_face = ur_const = None
        if self.axisymmetric and self.tangential:
            ur_face = [(self.v_mean @ vop[0][m]).tocsr() for m in range(2)]
            ur_const = self.v_mean @ vconst[0]
        out = (dt_op, dt_const, ur_face, ur_const)
        self._face_cache = (eta.copy(), friction.copy(), out)
        return out

    # -- the coupled system -------------------------------------------------------------
    def _assemble(self, dt: float, rho: np.ndarray, eta: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray, dict]:
        """The coupled system ``matrix @ [u, v, p] = rhs`` of one sweep and the face-flux operators."""
        blocks, rhs, parts = self._assemble_blocks(dt, rho, eta)
        return sp.bmat(blocks, format="csr"), rhs, parts

    def _assemble_blocks(self, dt: float, rho: np.ndarray, eta: np.ndarray) -> tuple[list, np.ndarray, dict]:
        nc, nf = self.n_cells, self.n_faces
        fi, fb, bp, bv = self.fi, self.fb, self.bp, self.bv
        u_lag = np.asarray(self.velocity.value, dtype=float)
        vol, area_i, area_b = self.volume, self.area[fi], self.area[fb]
        n_i, n_b = self.normal[:, fi], self.normal[:, fb]
        g = np.array([0.0, -self.p["gravity"]])
        rho_f = self.path0 * rho[self.c0] + (1.0 - self.path0) * rho[self.c1]
        rho_force = self._gravity_face_density(rho, rho_f)
        eta_f = self._face_viscosity(eta)
        friction = self.wall_friction()
        total = self.cell_sum  # sum over the faces of a cell of the outward flux (cells x faces)

        # --- vertex-based tangential derivatives du_j/dt = dt_op[j][m] @ u_m + dt_const[j] --
        if self.use_vertices:
            dt_op, dt_const, ur_face, ur_const = self._face_derivatives(eta, friction)

        # --- grad p - rho g, face by face: f = -G p + b (per volume) -----------------------
        const = (rho_force * (g @ self.d_force) - np.r_[np.zeros(fi.size), self.p_bnd[fb[bp]]]) / self.dist_force
        grad_p = self.grad_p  # G_k, (cells x cells)
        body = [rx @ const for rx in self.force_recon]  # b_k (N/m^3)

        # --- face fluxes F = Fu u + Fv v + Fp p + F0 (Rhie-Chow) ---------------------------
        inertia = self.p["inertia"]
        unsteady = 0.0 if math.isinf(dt) else 1.0 / dt
        # tau (m^3 s/kg): the inverse of the momentum diagonal per volume, i.e. the velocity a
        # unit force per volume produces; faces take the mean of their two cells
        c_visc = eta_f * area_i / (self.dist_int * self.cos_int)
        visc_diag = np.bincount(self.c0, c_visc, minlength=nc) + np.bincount(self.c1, c_visc, minlength=nc)
        visc_diag += np.bincount(self.cb[bv], eta[self.cb[bv]] * area_b[bv] / self.dn_bnd[bv], minlength=nc)
        speed_c = np.sqrt((u_lag**2).sum(axis=0))
        a_c = rho * unsteady + visc_diag / vol + inertia * rho * speed_c / np.sqrt(self.planar_area)
        tau_c = self.p["stabilisation"] / a_c
        tau_i = self.interp @ tau_c
        tau_b = tau_c[self.cb[bp]]
        ni_ = fi.size
        # interior: A [u_f.n + tau_f R_f - (tau f)_f.dhat], R_f = (-dif p + const) / d.
        # Rhie-Chow subtracts the interpolated cell term (tau f) (nothing is left for a linear
        # pressure); Brezzi-Pitkaranta keeps the compact face force alone (a pressure Laplacian)
        rc = self.p["pressure_stabilisation"] == "rhie_chow"
        # in FiPy's face order: interior rows A tau_f R_f, pressure-face rows A tau_P R_b
        tau_face = np.zeros(nf)
        tau_face[fi] = area_i * tau_i / self.dist_int
        tau_face[fb[bp]] = area_b[bp] * tau_b / self.dist_bnd[bp]
        flux_p = _row_scale(self.rc_dp_all, tau_face)
        flux_0 = np.zeros(nf)
        flux_0[fi] = area_i * tau_i * const[:ni_]
        flux_0[fb[bp]] = area_b[bp] * tau_b * const[ni_:]
        if rc:
            # tau_P f_P: the velocity a cell force alone would produce, interpolated (the
            # Rhie-Chow "H/a" form); interpolating f and multiplying by tau_f instead is unstable
            # in time at a density jump
            rc_body = [rx @ const for rx in self.force_ls] if self.gauss_green else body
            tau_g = [_row_scale(gp, tau_c) for gp in self.rc_grad_p]
            flux_p = flux_p + self.f_dot_all[0] @ tau_g[0] + self.f_dot_all[1] @ tau_g[1]
            flux_0 -= self.f_dot_all[0] @ (tau_c * rc_body[0]) + self.f_dot_all[1] @ (tau_c * rc_body[1])
        if rc and unsteady:
            # transient part of the momentum interpolation (Choi 1999): the old face flux
            # replaces the interpolated old cell velocities
            u_old_c = self._old["velocity"]
            un_old = np.divide(self._old["flux"], self.area, out=np.zeros(nf), where=self.area > 0)
            w_old = tau_c * rho * unsteady
            ubar_old = (self.interp @ (w_old * u_old_c[0])) * n_i[0] + (self.interp @ (w_old * u_old_c[1])) * n_i[1]
            # the weight of the old face flux is the face mean of the cells' tau rho / dt (<= 1):
            # tau_f rho_f / dt instead is >> 1 at a density jump and amplifies the old flux
            flux_0[fi] += area_i * ((self.interp @ w_old) * un_old[fi] - ubar_old)
        # velocity: interior A n.u at x_I, pressure faces A n.u_P; plus the skewness correction
        # A n.(x_f - x_I).t du/dt (interior) and A n.(x_f - x_P).t du/dt (open faces, du/dn = 0)
        flux_vel = list(self.flux_vel_base)
        flux_0[fb[bv]] = area_b[bv] * (self.wall_u[:, fb[bv]] * n_b[:, bv]).sum(axis=0)
        if self.use_vertices and self.skew_all.any():
            an_skew = self.area * self.normal * self.skew_all
            for m in range(2):
                flux_vel[m] = flux_vel[m] + _row_scale(dt_op[0][m], an_skew[0]) + _row_scale(dt_op[1][m], an_skew[1])
            flux_0 += an_skew[0] * dt_const[0] + an_skew[1] * dt_const[1]
        flux_u, flux_v = flux_vel

        # --- viscous tractions on the faces: force on cell 0 (interior) or the boundary cell, as
        # T[i][m] @ u_m + T0[i] (N, per radian axisymmetric), summed to the cells by cell_sum ---
        c_n = np.zeros(nf)
        c_n[fi] = c_visc
        lap = _row_scale(self.dif_all, c_n)  # two-point normal flux eta_f A (u_N - u_P) / (d c)
        traction: list = [[lap, None], [None, lap]]
        traction0 = [np.zeros(nf), np.zeros(nf)]
        # walls: flux E (U_w - u_P), E = eta A [n n^T / d_n + g t t^T / d_n], g the friction factor
        fv_, cv_ = fb[bv], self.cb[bv]
        nw, tw = self.normal[:, fv_], self.tangent[:, fv_]
        dn = self.dn_bnd[bv]
        wall_e = eta[cv_] * self.area[fv_] * (nw[:, None] * nw[None, :] + tw[:, None] * tw[None, :] * friction) / dn
        wall_rhs = (wall_e * self.wall_u[None, :, fv_]).sum(axis=1)
        if self.use_vertices:
            # du_j/dt terms as face coefficients: coef[i][j] multiplies du_j/dt in traction i
            coef = [[np.zeros(nf), np.zeros(nf)], [np.zeros(nf), np.zeros(nf)]]
            # non-orthogonal correction - eta_f A (s / c) du_i/dt
            corr = np.zeros(nf)
            corr[fi] = -eta_f * area_i * self.sin_over_cos
            coef[0][0] += corr
            coef[1][1] += corr
            if self.tangential:
                # div(eta grad u^T) as the traction eta A J du/dt, J (a, b) = (-b, a), all faces
                eta_face = np.zeros(nf)
                eta_face[fi], eta_face[fb] = eta_f, eta[self.cb]
                c_j = eta_face * self.area
                coef[0][1] -= c_j
                coef[1][0] += c_j
            # walls, with the cell's tangential offset d_t from the face: E (U_w - u_P - d_t du/dt)
            offset = self.nonorth_bnd[bv] & (friction > 0)
            if offset.any():
                for i in range(2):
                    for j in range(2):
                        coef[i][j][fv_[offset]] -= wall_e[i, j][offset] * self.dt_bnd[bv][offset]
            for i in range(2):
                for m in range(2):
                    terms = [_row_scale(dt_op[j][m], coef[i][j]) for j in range(2) if coef[i][j].any()]
                    if self.tangential and self.axisymmetric:
                        # the hoop part of div u: - eta A n u_r / r
                        terms.append(_row_scale(ur_face[m], -c_j * self.inv_r_face * self.normal[i]))
                    for term in terms:
                        traction[i][m] = _add(traction[i][m], term)
                traction0[i] += coef[i][0] * dt_const[0] + coef[i][1] * dt_const[1]
                if self.tangential and self.axisymmetric:
                    traction0[i] -= c_j * self.inv_r_face * self.normal[i] * ur_const
        else:
            self._gradient_transpose(traction, traction0, eta, eta_f, c_visc, u_lag)

        # --- inertia: rho (u.grad u), non-conservative, face value central or upwind --------
        conv = None
        newton: list = [None, None]
        newton_rhs = [np.zeros(nc), np.zeros(nc)]
        conv_b_diag, conv_b_rhs = np.zeros(nc), np.zeros((2, nc))
        if inertia:
            mass = rho_f * self.flux[fi]
            beta = self.alpha if self.p["convection"] == "central" else (mass > 0).astype(float)
            k = np.arange(fi.size)
            # cell 0: m (1 - beta)(phi_1 - phi_0); cell 1: -m beta (phi_0 - phi_1)
            a0, a1 = mass * (1.0 - beta), mass * beta
            conv = _sparse(
                np.r_[self.c0, self.c0, self.c1, self.c1],
                np.r_[self.c0, self.c1, self.c1, self.c0],
                np.r_[-a0, a0, a1, -a1],
                (nc, nc),
            )
            # inflow through velocity faces: m_b (U_w - u_P), m_b < 0
            m_b = np.minimum(rho[cv_] * flux_0[fv_], 0.0)
            conv_b_diag = np.bincount(cv_, -m_b, minlength=nc)
            for i in range(2):
                conv_b_rhs[i] = np.bincount(cv_, -m_b * self.wall_u[i, fv_], minlength=nc)
            if self.p["linearization"] == "newton":
                # + (rho_f (F_new - F_lag)) (u_f - u_cell) at the last iterate
                fmat_i = sp.hstack([flux_u[fi], flux_v[fi], flux_p[fi]]).tocsr()
                for i in range(2):
                    phi_f = beta * u_lag[i, self.c0] + (1.0 - beta) * u_lag[i, self.c1]
                    b_i = _sparse(
                        np.r_[self.c0, self.c1],
                        np.r_[k, k],
                        np.r_[rho_f * (phi_f - u_lag[i, self.c0]), -rho_f * (phi_f - u_lag[i, self.c1])],
                        (nc, fi.size),
                    )
                    newton[i] = (b_i @ fmat_i).tocsc()
                    newton_rhs[i] = b_i @ (self.flux[fi] - flux_0[fi])

        # --- eq. (2), integrated over each cell (N), and eq. (1) ---------------------------
        # rho V (u - u_old)/dt + rho u.grad u - div[eta (grad u + grad u^T)] + V grad p = V rho g
        transient = rho * vol * unsteady
        blocks: list[list[Any]] = [[None] * 3 for _ in range(3)]
        rhs = np.zeros(3 * nc)
        u_old = self._old["velocity"]
        for i in range(2):
            for j in range(2):
                diag = np.bincount(cv_, wall_e[i, j], minlength=nc)
                if i == j:
                    diag = diag + transient + conv_b_diag
                    if self.axisymmetric and i == 0:
                        diag = diag + 2.0 * eta * vol / self.xc[0] ** 2  # hoop stress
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
                transient * u_old[i] + vol * body[i] + total @ traction0[i] + wall_i + conv_b_rhs[i] + newton_rhs[i]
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

    def _gradient_transpose(
        self,
        traction: list,
        traction0: list,
        eta: np.ndarray,
        eta_f: np.ndarray,
        c_visc: np.ndarray,
        u_lag: np.ndarray,
    ) -> None:
        """Add the ``"gradient"`` form of div(eta grad u^T) to the face tractions (in place).

        Face-normal part ``eta_f A n_i (u_N - u_P).n / d``; tangential part
        ``eta_f A t_i n_j t_k (du_j/dx_k)_f`` from the conductance-weighted
        least-squares cell gradients interpolated to the face; open faces take
        the whole ``eta A n_j du_j/dx_i`` from the cell gradient, so that with
        du/dn = 0 a fully developed flow leaves the domain unchanged.
        """
        nf = self.n_faces
        fi, fb, bp = self.fi, self.fb, self.bp
        n_i = self.normal[:, fi]
        t_i = self.tangent[:, fi]
        area_i = self.area[fi]
        c_old = np.zeros(nf)
        c_old[fi] = c_visc * self.cos_int  # eta_f A / d
        for i in range(2):
            for j in range(2):
                traction[i][j] = _add(traction[i][j], _row_scale(self.dif_all, c_old * self.normal[i] * self.normal[j]))
        grad_op, grad_const = self._gradient_operator(u_lag, eta)
        to_faces = self.interp_all + self.pick_p_all  # interior: interpolation; open faces: the cell
        fpb = fb[bp]
        for j in range(2):
            for k in range(2):
                face_grad = [to_faces @ grad_op[j][k][m] for m in range(2)]
                face_const = to_faces @ grad_const[j][k]
                for i in range(2):
                    coef = np.zeros(nf)
                    coef[fi] = eta_f * area_i * t_i[i] * n_i[j] * t_i[k]
                    if k == i:
                        coef[fpb] = eta[self.cb[bp]] * self.area[fpb] * self.normal[j, fpb]
                    if not coef.any():
                        continue
                    for m in range(2):
                        traction[i][m] = _add(traction[i][m], _row_scale(face_grad[m], coef))
                    traction0[i] = traction0[i] + coef * face_const

    def residual(self, velocity: np.ndarray, pressure: np.ndarray, dt: float = math.inf) -> np.ndarray:
        """Residual of the discrete eqs. (2) and (1) for a trial state, linearised about the current one.

        Parameters
        ----------
        velocity
            Trial cell velocity, shape (2, n_cells) (m/s).
        pressure
            Trial cell pressure (Pa).
        dt
            Time step (s); ``math.inf`` for the steady equations.

        Returns
        -------
        Array (3, n_cells): x and y momentum (N, per radian axisymmetric), written as
        ``transient + inertia - viscous + pressure - body force``, and the net outward
        volumetric flux (m^2/s or m^3/s per radian).
        """
        matrix, rhs, _ = self._assemble(dt, *self.properties())
        x = np.r_[np.asarray(velocity, dtype=float).ravel(), np.asarray(pressure, dtype=float)]
        return (matrix @ x - rhs).reshape(3, self.n_cells)

    def _solve(self, blocks: list, rhs: np.ndarray) -> np.ndarray:
        """Solve the row-equilibrated system: GMRES preconditioned by the last LU factors, else a new LU.

        ``blocks`` are the 3 x 3 CSR blocks of the (u, v, p) system. Rows are
        scaled by their largest entry (momentum rows scale with eta,
        continuity rows with h^2); the matrix is put in a pattern fixed per
        mesh (:class:`SystemPattern`). With ``lu_ordering =
        "nested_dissection"`` the unknowns are permuted once per mesh
        (:func:`nested_dissection` on the :func:`coupling_graph`, the three
        unknowns of a cell together) and the factorisation keeps that order:
        MUMPS (analysed once per pattern; threshold pivoting, row and column
        scaling at each factorisation) or SuperLU (``NATURAL``,
        ``SymmetricMode``, diagonal pivots unless one is 100x smaller than
        the column's largest entry). ``MMD_AT_PLUS_A`` uses the same
        pivoting, the other SuperLU orderings its default partial pivoting;
        with these, MUMPS chooses its own ordering. A reused factorisation is
        accepted when GMRES brings the max-norm residual below
        ``linear_tolerance`` times the right-hand side within 30 iterations
        (MUMPS: 12); after more than 8 (MUMPS: 4) the next sweep factorises
        afresh. After a failed reuse the next sweep factorises without
        trying; after k failures in a row, the next 2^(k-1) sweeps (at most
        32).
        """
        import time

        nc = self.n_cells
        ordering = self.p["lu_ordering"]
        csr: dict[tuple[int, int], sp.csr_matrix] = {}
        rowmax = np.zeros(3 * nc)
        for i in range(3):
            for j in range(3):
                b = sp.csr_matrix(blocks[i][j])
                if b.nnz == 0:
                    continue
                csr[(i, j)] = b
                counts = np.diff(b.indptr)
                filled = counts > 0
                np.maximum.at(
                    rowmax, i * nc + np.flatnonzero(filled), np.maximum.reduceat(np.abs(b.data), b.indptr[:-1][filled])
                )
        scale = 1.0 / np.maximum(rowmax, 1e-300)
        b_vec = scale * rhs
        perm = self._unknown_order()
        if perm is not None:
            b_vec = b_vec[perm]
        if self._pattern is None or self._pattern.perm is not perm:
            self._pattern = SystemPattern(self.coupling, nc, perm)
        a = self._pattern.matrix(csr, scale)
        x = None
        self.last_linear_iterations = 0
        self.last_lu_time = 0.0
        if self.p["lu_reuse"] and self._lu is not None and self._lu.shape == a.shape:
            if self._reuse_skip > 0:
                self._reuse_skip -= 1
            else:
                x = self._reuse_solve(a, b_vec)
                if x is None:
                    self._reuse_skip = self._reuse_backoff
                    self._reuse_backoff = min(2 * self._reuse_backoff, _REUSE_BACKOFF_MAX)
                else:
                    self._reuse_backoff = 1
        if x is None:
            start = time.perf_counter()
            self._lu = self._factorise(a, ordering)
            self._lu_matrix = a
            self.factorisations += 1
            self.last_lu_time = time.perf_counter() - start
            x = self._lu.solve(b_vec)
        self._last_x = x
        if perm is not None:
            out = np.empty_like(x)
            out[perm] = x
            x = out
        return x

    def _unknown_order(self) -> np.ndarray | None:
        """The permutation of the unknowns (``lu_ordering = "nested_dissection"``, computed once), else None."""
        if self.p["lu_ordering"] != "nested_dissection":
            return None
        nc = self.n_cells
        if self._ordering is None or self._ordering.size != 3 * nc:
            cells = nested_dissection(self.coupling, self.xc)
            self._ordering = (cells[:, None] + nc * np.arange(3)[None, :]).ravel()
        return self._ordering

    def _factorise(self, a: sp.csc_matrix, ordering: str) -> Any:
        """LU factors of ``a`` (in :attr:`_pattern`), with a ``solve(b)`` method and a ``shape``."""
        if self.use_mumps:
            pattern, held = self._pattern, self._mumps
            if held is None or held[0] is not pattern or held[1] != pattern.growths:
                if held is not None:
                    held[2].close()
                order = np.arange(pattern.n) if pattern.perm is not None else None
                lu = mumps.MumpsLU(pattern.n, pattern.indices, pattern.columns, order)
                self._mumps = held = (pattern, pattern.growths, lu)
            return held[2].factor(a.data)
        if ordering in ("nested_dissection", "MMD_AT_PLUS_A"):
            spec = "NATURAL" if ordering == "nested_dissection" else ordering
            return spla.splu(a, permc_spec=spec, diag_pivot_thresh=0.01, options={"SymmetricMode": True})
        return spla.splu(a, permc_spec=ordering)

    def _reuse_solve(self, a: sp.csc_matrix, b: np.ndarray) -> np.ndarray | None:
        """GMRES on ``a x = b`` preconditioned by the stored LU factors; None if it does not converge.

        The last solution is kept if it still solves the system to the tolerance;
        otherwise GMRES starts from one correction of it, ``x0 = x_last + LU^-1 (b - a x_last)``,
        which is already the answer when only the right-hand side has changed.
        """
        lu = self._lu
        tol = self.p["linear_tolerance"]
        b_max = float(np.abs(b).max())
        if b_max == 0.0:
            return np.zeros_like(b)
        last = self._last_x if self._last_x is not None and self._last_x.size == b.size else np.zeros_like(b)
        residual = b - a @ last
        if float(np.abs(residual).max()) <= tol * b_max:
            self.last_linear_iterations = 0
            return last.copy()  # the last solution still solves the system
        x0 = last + lu.solve(residual)
        if float(np.abs(a @ x0 - b).max()) <= tol * b_max:
            self.last_linear_iterations = 1
            return x0
        count = [0]
        most, slow = _REUSE_ITERATIONS["mumps" if self.use_mumps else "superlu"]

        def callback(_: Any) -> None:
            count[0] += 1

        precond = spla.LinearOperator(a.shape, matvec=lu.solve, dtype=float)
        x, _ = spla.gmres(
            a,
            b,
            x0=x0,
            rtol=0.1 * tol,
            atol=0.0,
            restart=most,
            maxiter=1,
            M=precond,
            callback=callback,
            callback_type="pr_norm",
        )
        self.last_linear_iterations = 1 + count[0]
        if not np.all(np.isfinite(x)) or float(np.abs(a @ x - b).max()) > tol * b_max:
            return None
        if self.last_linear_iterations > slow:
            self._lu = None  # converged, but slowly: factorise afresh at the next sweep
        return x

    # -- time stepping ------------------------------------------------------------------
    def begin_step(self, t: float, dt: float) -> None:
        self._old = self.state()

    def sweep(self, dt: float) -> float:
        """Assemble and solve eqs. (1)-(2) once about the last sweep; return max|du| / max|u| (-)."""
        import time

        rho, eta = self.properties()
        start = time.perf_counter()
        blocks, rhs, parts = self._assemble_blocks(dt, rho, eta)
        self.last_assembly_time = time.perf_counter() - start
        try:
            x = self._solve(blocks, rhs)
        except RuntimeError:  # singular factor: report a failed sweep, the manager rolls back
            return math.inf
        if not np.all(np.isfinite(x)):
            return math.inf
        self.last_solve_time = time.perf_counter() - start
        nc = self.n_cells
        u_new = np.array([x[:nc], x[nc : 2 * nc]])
        p_new = x[2 * nc :]
        fu, fv, fp_, f0 = parts["flux"]
        flux = fu @ u_new[0] + fv @ u_new[1] + fp_ @ p_new + f0
        u_prev = np.array(self.velocity.value, dtype=float)  # a copy: setValue writes in place
        self._set(u_new, p_new, flux)
        scale = max(float(np.abs(u_new).max()), self.p["velocity_scale"])
        return float(np.abs(u_new - u_prev).max() / scale)

    def _set(self, u: np.ndarray, p: np.ndarray, flux: np.ndarray) -> None:
        self.velocity.setValue(u)
        self.pressure.setValue(p)
        self.flux = np.array(flux, dtype=float)
        un = np.divide(self.flux, self.area, out=np.zeros_like(self.flux), where=self.area > 0)
        self.face_velocity.setValue(un * self.normal)
        self.shear_rate.setValue(self.compute_shear_rate(u))

    def check(self) -> str | None:
        if not (np.all(np.isfinite(self.velocity.value)) and np.all(np.isfinite(self.pressure.value))):
            return "velocity or pressure is not finite"
        return None

    def rollback(self) -> None:
        self.load_state(self._old)

    def max_speed_per_size(self) -> float:
        """``cfl_weight`` times max over faces of ``|u . n|`` / (centre distance; twice it on the boundary) (1/s)."""
        if self.p["cfl_weight"] == 0.0:
            return 0.0
        un = np.divide(np.abs(self.flux), self.area, out=np.zeros_like(self.flux), where=self.area > 0)
        size = np.zeros(self.n_faces)
        size[self.fi], size[self.fb] = self.dist_int, 2.0 * self.dist_bnd
        return self.p["cfl_weight"] * float(np.max(un / size))

    # -- diagnostics and persistence ----------------------------------------------------
    def divergence(self) -> np.ndarray:
        """Net outward volumetric flux of every cell (m^2/s planar, m^3/s per radian axisymmetric)."""
        net = np.zeros(self.n_cells)
        np.add.at(net, self.c0, self.flux[self.fi])
        np.add.at(net, self.c1, -self.flux[self.fi])
        np.add.at(net, self.cb, self.flux[self.fb])
        return net

    def diagnostics(self) -> dict[str, float]:
        total = float(np.abs(self.flux).sum())
        return {
            "flow_max_speed": float(np.sqrt((np.asarray(self.velocity.value) ** 2).sum(axis=0)).max()),
            "flow_divergence_relative": float(np.abs(self.divergence()).max() / total) if total > 0 else 0.0,
        }

    def state(self) -> dict[str, np.ndarray]:
        return {
            "velocity": np.array(self.velocity.value, dtype=float),
            "pressure": np.array(self.pressure.value, dtype=float),
            "flux": np.array(self.flux, dtype=float),
        }

    def load_state(self, state: dict[str, np.ndarray]) -> None:
        self._set(np.asarray(state["velocity"]), np.asarray(state["pressure"]), np.asarray(state["flux"]))

    def solver_state(self) -> dict[str, np.ndarray]:
        """The reuse counters, the last solution and, while its factors are reused, the matrix last factorised.

        With the cell graph of the matrix pattern (:class:`SystemPattern`, which
        may have grown), so that :meth:`load_solver_state` factorises the same
        matrix in the same pattern: the next sweeps then solve as they would
        have without the checkpoint.
        """
        out = {"counters": np.array([self._reuse_skip, self._reuse_backoff, self.factorisations], dtype=np.int64)}
        if self._last_x is not None:
            out["last_x"] = np.array(self._last_x, dtype=float)
        if self._lu is not None and self._lu_matrix is not None and self._pattern is not None:
            out["lu_matrix"] = np.array(self._lu_matrix.data, dtype=float)
            out["graph_indptr"] = np.array(self._pattern.graph.indptr, dtype=np.int64)
            out["graph_indices"] = np.array(self._pattern.graph.indices, dtype=np.int64)
            out["graph_growths"] = np.array(self._pattern.growths, dtype=np.int64)
        return out

    def load_solver_state(self, state: dict[str, np.ndarray]) -> None:
        if not state:
            return
        counters = np.asarray(state["counters"]).ravel()
        if counters.size != 3:
            raise ValueError(f"counters of size {counters.size}, not 3")
        self._reuse_skip, self._reuse_backoff, self.factorisations = (int(v) for v in counters)
        n = 3 * self.n_cells
        self._last_x = None
        if "last_x" in state:
            if np.shape(state["last_x"]) != (n,):
                raise ValueError(f"a last solution of shape {np.shape(state['last_x'])}, not ({n},)")
            self._last_x = np.array(state["last_x"], dtype=float)
        self._lu = self._lu_matrix = None
        if "lu_matrix" not in state:
            return
        nc = self.n_cells
        indptr, indices = np.asarray(state["graph_indptr"]), np.asarray(state["graph_indices"])
        if indptr.shape != (nc + 1,) or indices.shape != (int(indptr[-1]),) or indices.size == 0:
            raise ValueError("a matrix pattern of another mesh")
        if indices.min() < 0 or indices.max() >= nc:
            raise ValueError("a matrix pattern of another mesh")
        graph = sp.csr_matrix((np.ones(indices.size), indices, indptr), shape=(nc, nc))
        self._pattern = SystemPattern(graph, nc, self._unknown_order())
        self._pattern.growths = int(np.asarray(state["graph_growths"]))
        data = np.asarray(state["lu_matrix"], dtype=float)
        if data.shape != (self._pattern.size,):
            raise ValueError(f"a matrix of {data.size} entries in a pattern of {self._pattern.size}")
        a = sp.csc_matrix((data.copy(), self._pattern.indices, self._pattern.indptr), shape=(n, n))
        a.has_sorted_indices = True
        self._lu = self._factorise(a, self.p["lu_ordering"])
        self._lu_matrix = a


class LidDrivenCavity(NavierStokes, name="lid_driven_cavity"):
    """The lid-driven square cavity: the top moves at ``lid_velocity``, the other walls stick.

    The viscosity is set from the Reynolds number, eta = rho U L / Re with L
    the cavity height; inertia is on and gravity off.
    """

    description = "lid-driven cavity at a given Reynolds number (verification against Ghia et al. 1982)"
    params = {
        "reynolds": Param(100.0, float, 0.0, 1e4, open_low=True, doc="Re = rho U L / eta"),
        "lid_velocity": Param(1.0, float, 0.0, None, open_low=True, unit="m/s", doc="lid speed U"),
        "inertia": Param(True, bool, doc="include rho u.grad u"),
        "gravity": Param(0.0, float, 0.0, None, unit="m/s^2", doc="|g|"),
    }

    def __init__(self, **params: Any) -> None:
        super().__init__(**params)
        self.bcs = [VelocityBC("top", self.p["lid_velocity"], 0.0)]

    def setup(self, mesh: Any, fields: FieldRegistry, context: dict[str, Any]) -> None:
        x, y = np.asarray(mesh.mesh.vertexCoords)
        height = float(y.max() - y.min())
        self.p["viscosity"] = self.p["density"] * self.p["lid_velocity"] * height / self.p["reynolds"]
        super().setup(mesh, fields, context)


def centerline_profile(
    silo: Any, velocity: np.ndarray, lid_velocity: float, line: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Velocity (lid units) along the ``vertical`` (x = 0.5) or ``horizontal`` (y = 0.5) centre line.

    Cell values of the two rows/columns of cells either side of the line are
    averaged, and the wall (and lid) values added at the ends. Returns the
    positions along the line (in units of the cavity size) and u, v there.
    """
    x, y = np.asarray(silo.mesh.cellCenters.value)
    vx, vy = np.asarray(silo.mesh.vertexCoords)
    size = vx.max() - vx.min()
    xs, ys = (x - vx.min()) / size, (y - vy.min()) / size
    u, v = np.asarray(velocity) / lid_velocity
    h = np.sqrt(np.asarray(silo.mesh.cellVolumes).min()) / size
    across, along = (xs, ys) if line == "vertical" else (ys, xs)
    near = np.abs(across - 0.5) < 0.6 * h
    pos = np.unique(np.round(along[near], 9))
    mean_u = np.array([u[near & (np.abs(along - p) < 1e-8)].mean() for p in pos])
    mean_v = np.array([v[near & (np.abs(along - p) < 1e-8)].mean() for p in pos])
    top_u = 1.0 if line == "vertical" else 0.0  # the lid closes the vertical line
    return np.r_[0.0, pos, 1.0], np.r_[0.0, mean_u, top_u], np.r_[0.0, mean_v, 0.0]


def cavity_centerlines(silo: Any, velocity: np.ndarray, lid_velocity: float, n_points: int = 101) -> list[tuple]:
    """Rows ``(line, x, y, u, v)`` on both centre lines, interpolated linearly to ``n_points`` each.

    x, y in units of the cavity size, u, v in lid units (see :func:`centerline_profile`).
    """
    s = np.linspace(0.0, 1.0, n_points)
    rows: list[tuple] = []
    for line in ("vertical", "horizontal"):
        pos, u, v = centerline_profile(silo, velocity, lid_velocity, line)
        uu, vv = np.interp(s, pos, u), np.interp(s, pos, v)
        for k, p in enumerate(s):
            rows.append((line, 0.5, p, uu[k], vv[k]) if line == "vertical" else (line, p, 0.5, uu[k], vv[k]))
    return rows


def ghia_re100_u_at(silo: Any, velocity: np.ndarray, lid_velocity: float = 1.0) -> np.ndarray:
    """u / U on the vertical centre line at the heights of Ghia et al.'s table (Re = 100)."""
    pos, u, _ = centerline_profile(silo, velocity, lid_velocity, "vertical")
    return np.interp(ghia_re100_u_centerline()[:, 0], pos, u)


def ghia_re100_rms(silo: Any, velocity: np.ndarray, lid_velocity: float = 1.0) -> float:
    """RMS difference of u / U on the vertical centre line from Ghia et al. (1982), Re = 100."""
    ref = ghia_re100_u_centerline()
    return float(np.sqrt(np.mean((ghia_re100_u_at(silo, velocity, lid_velocity) - ref[:, 1]) ** 2)))
