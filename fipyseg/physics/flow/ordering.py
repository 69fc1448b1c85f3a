"""Unknown ordering and the fixed sparsity pattern of the coupled (u, v, p) system.

:func:`coupling_graph` lists the cells whose unknowns may couple,
:func:`nested_dissection` orders them to reduce the fill of the LU factors
and :class:`SystemPattern` maps the assembled blocks into one pattern per
mesh, so that the symbolic analysis of the factorisation holds from sweep to
sweep.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp
from fipy.tools.numerix import MA
from scipy.sparse.csgraph import maximum_bipartite_matching

from .operators import _sparse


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

    The schemes of :class:`~fipyseg.physics.flow.NavierStokes` couple a cell with the cells around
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
