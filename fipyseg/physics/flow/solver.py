"""Linear-solve policy of the coupled (u, v, p) system of the flow solver.

Rows equilibrated, unknowns ordered once per mesh by geometric nested
dissection in a pattern fixed per mesh, LU factorised by the run's direct
solver (:mod:`fipyseg.solvers`: PARDISO, SuperLU or PETSc); the factors
are kept and precondition GMRES on the next sweeps' matrices until it
needs too many iterations, with a back-off of the reuse after failures.
:class:`CoupledSolver` holds that state, which a checkpoint saves
(:meth:`CoupledSolver.state`) so that a resumed run solves as an
uninterrupted one.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ...solvers import DirectSolver, SolverService, default_service
from .ordering import SystemPattern, nested_dissection

#: GMRES with reused LU factors, per factorisation: (iterations at most, iterations beyond which
#: the next sweep factorises afresh). An iteration costs a triangular solve: a smaller share of a
#: SuperLU factorisation than of a multifrontal one (PARDISO, MUMPS), so that a failed attempt
#: costs about one factorisation and a slow success a third of one.
_REUSE_ITERATIONS = {"superlu": (30, 8), "multifrontal": (12, 4)}

#: ``flow.linear_solver`` -> (backend, its options); "auto" is the run's backend
_FLOW_BACKENDS = {"mumps": ("petsc", {"factor_package": "mumps"})}

#: after a reused factorisation fails, the next sweeps factorise directly; each further failure in a
#: row doubles how many (up to this many): a failed attempt costs about a factorisation and a half
_REUSE_BACKOFF_MAX = 32


class CoupledSolver:
    """Sparse LU of the coupled system, its reuse as a GMRES preconditioner and the state of both.

    Parameters
    ----------
    params
        The flow solver's parameters, read at every solve: ``linear_solver``
        (at :meth:`setup`), ``lu_ordering``, ``lu_reuse`` and ``linear_tolerance``.

    Attributes
    ----------
    backend
        The name of the direct solver that factorises (:mod:`fipyseg.solvers`).
    direct
        That solver (:class:`~fipyseg.solvers.DirectSolver`), which keeps the pattern's analysis.
    factorisations
        LU factorisations so far.
    last_lu_time
        Wall-clock time (s) of the last solve's factorisation (0 if reused).
    last_linear_iterations
        GMRES iterations of the last solve (0 for a fresh factorisation or an
        unchanged solution).
    lu, lu_matrix
        The kept factors (with ``solve(b)`` and ``shape``) and the matrix they factorise.
    last_x
        The last solution, in the unknown order.
    pattern
        The :class:`~.ordering.SystemPattern` of the matrices.
    ordering
        The permutation of the unknowns (``lu_ordering = "nested_dissection"``), computed once per mesh.
    """

    def __init__(self, params: Mapping[str, Any]) -> None:
        self.p = params
        self.last_lu_time = 0.0
        self.last_linear_iterations = 0
        self.factorisations = 0
        self.lu: Any = None
        self.lu_matrix: sp.csc_matrix | None = None  # the matrix of the factors in lu
        self.reuse_skip = 0  # sweeps left that factorise without trying the last factors
        self.reuse_backoff = 1  # sweeps skipped after the next failed reuse
        self.pattern: SystemPattern | None = None
        self.last_x: np.ndarray | None = None
        self.ordering: np.ndarray | None = None
        self.coupling: sp.csr_matrix | None = None
        self.points: np.ndarray | None = None
        self.n_cells = 0
        self.direct: DirectSolver | None = None
        self.direct_ordering: str | None = None  # lu_ordering the direct solver was made for
        self.services: SolverService = default_service()
        self.backend = ""

    def setup(self, coupling: sp.csr_matrix, points: np.ndarray, services: SolverService | None = None) -> None:
        """Attach a mesh (its :func:`~.ordering.coupling_graph`, cell centres ``points`` (2, n_cells), m).

        ``services`` is the run's :class:`~fipyseg.solvers.SolverService`
        (None: the default one); ``linear_solver`` chooses among its backends.
        """
        self.coupling = coupling
        self.points = points
        self.n_cells = int(coupling.shape[0])
        self.ordering = None
        self.services = services or default_service()
        name, _ = _FLOW_BACKENDS.get(self.p["linear_solver"], (self.p["linear_solver"], {}))
        self.backend = self.services.backend_name(name, "flow.linear_solver")
        self.close()

    def direct_solver(self, ordering: str) -> DirectSolver:
        """The direct solver for ``lu_ordering`` (made anew when the ordering changes)."""
        if self.direct is None or self.direct_ordering != ordering:
            self.close()
            _, options = _FLOW_BACKENDS.get(self.p["linear_solver"], ("", {}))
            # SuperLU: in the nested-dissection order as given, or with one of its own orderings;
            # threshold pivoting that prefers the diagonal with the symmetric orderings
            natural = ordering == "nested_dissection"
            self.direct = self.services.direct_solver(
                self.backend,
                ordering="natural" if natural else ordering,
                diagonal_pivoting=ordering in ("nested_dissection", "MMD_AT_PLUS_A"),
                **options,
            )
            self.direct_ordering = ordering
        return self.direct

    def close(self) -> None:
        """Release the direct solver's factors and analysis."""
        if self.direct is not None:
            self.direct.close()
        self.direct = None
        self.direct_ordering = None

    def solve(self, blocks: list, rhs: np.ndarray) -> np.ndarray:
        """Solve the row-equilibrated system: GMRES preconditioned by the last LU factors, else a new LU.

        ``blocks`` are the 3 x 3 CSR blocks of the (u, v, p) system. Rows are
        scaled by their largest entry (momentum rows scale with eta,
        continuity rows with h^2); the matrix is put in a pattern fixed per
        mesh (:class:`~.ordering.SystemPattern`). With ``lu_ordering =
        "nested_dissection"`` the unknowns are permuted once per mesh
        (:func:`~.ordering.nested_dissection` on the :func:`~.ordering.coupling_graph`,
        the three unknowns of a cell together) and the factorisation keeps that order:
        the run's direct solver (:mod:`fipyseg.solvers`; PARDISO and PETSc
        analyse the pattern once and choose their own ordering, SuperLU
        keeps the given order with ``SymmetricMode``, diagonal pivots unless
        one is 100x smaller than the column's largest entry).
        ``MMD_AT_PLUS_A`` uses the same pivoting, the other SuperLU orderings
        its default partial pivoting. A reused factorisation is accepted when
        GMRES brings the max-norm residual below ``linear_tolerance`` times
        the right-hand side within 30 iterations (PARDISO, PETSc: 12); after
        more than 8 (PARDISO, PETSc: 4) the next sweep factorises afresh.
        After a failed reuse the next sweep factorises without trying; after
        k failures in a row, the next 2^(k-1) sweeps (at most 32).
        """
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
        perm = self.unknown_order()
        if perm is not None:
            b_vec = b_vec[perm]
        if self.pattern is None or self.pattern.perm is not perm:
            self.pattern = SystemPattern(self.coupling, nc, perm)
        a = self.pattern.matrix(csr, scale)
        x = None
        self.last_linear_iterations = 0
        self.last_lu_time = 0.0
        if self.p["lu_reuse"] and self.lu is not None and self.lu.shape == a.shape:
            if self.reuse_skip > 0:
                self.reuse_skip -= 1
            else:
                x = self.reuse_solve(a, b_vec)
                if x is None:
                    self.reuse_skip = self.reuse_backoff
                    self.reuse_backoff = min(2 * self.reuse_backoff, _REUSE_BACKOFF_MAX)
                else:
                    self.reuse_backoff = 1
        if x is None:
            start = time.perf_counter()
            self.lu = self.factorise(a, ordering)
            self.lu_matrix = a
            self.factorisations += 1
            self.last_lu_time = time.perf_counter() - start
            x = self.lu.solve(b_vec)
        self.last_x = x
        if perm is not None:
            out = np.empty_like(x)
            out[perm] = x
            x = out
        return x

    def unknown_order(self) -> np.ndarray | None:
        """The permutation of the unknowns (``lu_ordering = "nested_dissection"``, computed once), else None."""
        if self.p["lu_ordering"] != "nested_dissection":
            return None
        nc = self.n_cells
        if self.ordering is None or self.ordering.size != 3 * nc:
            cells = nested_dissection(self.coupling, self.points)
            self.ordering = (cells[:, None] + nc * np.arange(3)[None, :]).ravel()
        return self.ordering

    def factorise(self, a: sp.csc_matrix, ordering: str) -> Any:
        """LU factors of ``a`` (in :attr:`pattern`), with a ``solve(b)`` method and a ``shape``."""
        return self.direct_solver(ordering).factor(a)

    def reuse_solve(self, a: sp.csc_matrix, b: np.ndarray) -> np.ndarray | None:
        """GMRES on ``a x = b`` preconditioned by the stored LU factors; None if it does not converge.

        The last solution is kept if it still solves the system to the tolerance;
        otherwise GMRES starts from one correction of it, ``x0 = x_last + LU^-1 (b - a x_last)``,
        which is already the answer when only the right-hand side has changed.
        """
        lu = self.lu
        tol = self.p["linear_tolerance"]
        b_max = float(np.abs(b).max())
        if b_max == 0.0:
            return np.zeros_like(b)
        last = self.last_x if self.last_x is not None and self.last_x.size == b.size else np.zeros_like(b)
        residual = b - a @ last
        if float(np.abs(residual).max()) <= tol * b_max:
            self.last_linear_iterations = 0
            return last.copy()  # the last solution still solves the system
        x0 = last + lu.solve(residual)
        if float(np.abs(a @ x0 - b).max()) <= tol * b_max:
            self.last_linear_iterations = 1
            return x0
        count = [0]
        most, slow = _REUSE_ITERATIONS["superlu" if self.backend == "superlu" else "multifrontal"]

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
            self.lu = None  # converged, but slowly: factorise afresh at the next sweep
        return x

    # -- persistence --------------------------------------------------------------------
    def state(self) -> dict[str, np.ndarray]:
        """The reuse counters, the last solution and, while its factors are reused, the matrix last factorised.

        With the cell graph of the matrix pattern (:class:`~.ordering.SystemPattern`, which
        may have grown), so that :meth:`load_state` factorises the same
        matrix in the same pattern: the next sweeps then solve as they would
        have without the checkpoint.
        """
        out = {"counters": np.array([self.reuse_skip, self.reuse_backoff, self.factorisations], dtype=np.int64)}
        if self.last_x is not None:
            out["last_x"] = np.array(self.last_x, dtype=float)
        if self.lu is not None and self.lu_matrix is not None and self.pattern is not None:
            out["lu_matrix"] = np.array(self.lu_matrix.data, dtype=float)
            out["graph_indptr"] = np.array(self.pattern.graph.indptr, dtype=np.int64)
            out["graph_indices"] = np.array(self.pattern.graph.indices, dtype=np.int64)
            out["graph_growths"] = np.array(self.pattern.growths, dtype=np.int64)
        return out

    def load_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore what :meth:`state` returned (the mesh attached by :meth:`setup`)."""
        if not state:
            return
        counters = np.asarray(state["counters"]).ravel()
        if counters.size != 3:
            raise ValueError(f"counters of size {counters.size}, not 3")
        self.reuse_skip, self.reuse_backoff, self.factorisations = (int(v) for v in counters)
        n = 3 * self.n_cells
        self.last_x = None
        if "last_x" in state:
            if np.shape(state["last_x"]) != (n,):
                raise ValueError(f"a last solution of shape {np.shape(state['last_x'])}, not ({n},)")
            self.last_x = np.array(state["last_x"], dtype=float)
        self.lu = self.lu_matrix = None
        if "lu_matrix" not in state:
            return
        nc = self.n_cells
        indptr, indices = np.asarray(state["graph_indptr"]), np.asarray(state["graph_indices"])
        if indptr.shape != (nc + 1,) or indices.shape != (int(indptr[-1]),) or indices.size == 0:
            raise ValueError("a matrix pattern of another mesh")
        if indices.min() < 0 or indices.max() >= nc:
            raise ValueError("a matrix pattern of another mesh")
        graph = sp.csr_matrix((np.ones(indices.size), indices, indptr), shape=(nc, nc))
        self.pattern = SystemPattern(graph, nc, self.unknown_order())
        self.pattern.growths = int(np.asarray(state["graph_growths"]))
        data = np.asarray(state["lu_matrix"], dtype=float)
        if data.shape != (self.pattern.size,):
            raise ValueError(f"a matrix of {data.size} entries in a pattern of {self.pattern.size}")
        a = sp.csc_matrix((data.copy(), self.pattern.indices, self.pattern.indptr), shape=(n, n))
        a.has_sorted_indices = True
        self.lu = self.factorise(a, self.p["lu_ordering"])
        self.lu_matrix = a
