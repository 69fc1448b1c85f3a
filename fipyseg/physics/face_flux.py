"""A FiPy term for implicit two-point face fluxes given by their coefficients.

FiPy's convection terms build their face weights from a coefficient field
through several layers of lazily evaluated variables; for an equation whose
coefficients all change at every sweep (the fines transport), that building
is most of the cost of a sweep. :class:`FaceFluxTerm` takes the two weights
of every face directly,

    F_f = c1_f v_1 + c2_f v_2        (m^3/s per unit of v; m^2/s planar)

the flux out of cell 1 into cell 2 of face f (FiPy's ``faceCellIDs`` order:
the face normal points from cell 1 to cell 2), and enters a FiPy equation
like any other term: on the left-hand side it adds ``sum_f F_f`` to cell 1
and subtracts it from cell 2, exactly the matrix of a FiPy convection term
with ``c1 = G alpha`` and ``c2 = G (1 - alpha)`` (``G`` the face's volumetric
coefficient, ``alpha`` its upwind weight). Only interior faces carry a flux;
what crosses the boundary belongs in source terms. Several upwind fluxes are
one term: :meth:`FaceFluxTerm.add_upwind` adds ``G`` to ``c1`` where
``G > 0`` and to ``c2`` where ``G < 0``, as ``UpwindConvectionTerm`` does
(``tests/physics/test_face_flux.py`` checks both against each other);
:meth:`FaceFluxTerm.add_diffusion` adds a two-point diffusive flux, as
FiPy's ``DiffusionTerm`` assembles it without boundary conditions.

:class:`CellCoefficientTerm` does the same for the cell terms: the transient
term, an implicit sink and an explicit source of one equation,

    a v / dt + c v - s    (per unit volume; on the left-hand side)

with the old value weighted by ``a_old``, assembled as one diagonal and one
right-hand side instead of FiPy's ``TransientTerm``, ``ImplicitSourceTerm``
and source variable, each of which builds and adds its own sparse matrix
through lazily evaluated coefficient variables.

:class:`TwoPointTerm` is the sum of one of each as a single FiPy term. On
FiPy's SciPy matrices it writes the values of a sparsity pattern computed
once per mesh (one ``numpy.bincount`` over the face and cell coefficients),
where FiPy's sum of two terms builds four face matrices and a diagonal, adds
them and zeroes its cached matrices entry by entry at every assembly
(a small fraction of that sum's time a sweep; both times on the default
silo mesh: docs/performance.md, *Where the default scene's time goes*;
``tests/physics/test_face_flux.py`` checks the matrix and the right-hand
side against that sum). Under another
FiPy solver suite, or with boundary conditions, it assembles through the two
terms.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp
from fipy.matrices.scipyMatrix import _ScipyMeshMatrix
from fipy.terms.cellTerm import CellTerm
from fipy.terms.faceTerm import FaceTerm

__all__ = ["CellCoefficientTerm", "FaceFluxTerm", "TwoPointTerm"]


class _ScalableTerm:
    """Negation and ``number * term`` through the subclass's ``_scaled(factor)``, as FiPy's term algebra needs.

    Listed before FiPy's term class in the bases: FiPy's ``Term`` defines both
    operators as not implemented.
    """

    def _scaled(self, factor: float) -> Any:
        raise NotImplementedError

    def __neg__(self) -> Any:
        return self._scaled(-1.0)

    def __mul__(self, other: Any) -> Any:
        if not isinstance(other, (int, float)):
            return NotImplemented
        return self._scaled(float(other))

    __rmul__ = __mul__


class FaceFluxTerm(_ScalableTerm, FaceTerm):
    """Implicit face fluxes ``F_f = c1_f v_1 + c2_f v_2`` (see the module docstring).

    Parameters
    ----------
    n_faces
        Number of faces of the mesh.
    var
        The FiPy variable the term applies to (optional, as for FiPy's terms).
    """

    def __init__(self, n_faces: int, var: Any = None) -> None:
        FaceTerm.__init__(self, coeff=1.0, var=var)
        self.c1 = np.zeros(n_faces)
        self.c2 = np.zeros(n_faces)

    def __repr__(self) -> str:
        return f"FaceFluxTerm(faces={self.c1.size})"

    def _scaled(self, factor: float) -> FaceFluxTerm:
        out = FaceFluxTerm(self.c1.size, var=self.var)
        out.c1, out.c2 = factor * self.c1, factor * self.c2
        return out

    def clear(self) -> None:
        """Set every weight to zero."""
        self.c1[:] = 0.0
        self.c2[:] = 0.0

    def add_upwind(self, flux: np.ndarray) -> None:
        """Add the upwind flux of the face coefficients ``flux`` (m^3/s, from cell 1 to cell 2)."""
        flux = np.asarray(flux, dtype=float)
        self.c1 += np.maximum(flux, 0.0)
        self.c2 += np.minimum(flux, 0.0)

    def add_diffusion(self, conductance: np.ndarray) -> None:
        """Add the diffusive flux ``g (v_1 - v_2)`` of the face conductances ``g = D A / d`` (m^3/s).

        Zero ``g`` on the boundary faces gives FiPy's natural (no-flux) condition.
        """
        g = np.asarray(conductance, dtype=float)
        self.c1 += g
        self.c2 -= g

    # -- FiPy's term interface ------------------------------------------------------------
    def _checkVar(self, var: Any) -> None:
        FaceTerm._checkVar(self, var)
        if self.c1.size != var.mesh.numberOfFaces:
            raise ValueError(f"FaceFluxTerm has {self.c1.size} faces, the mesh {var.mesh.numberOfFaces}")

    def _getWeight(self, var: Any, transientGeomCoeff: Any = None, diffusionGeomCoeff: Any = None) -> dict:
        return {"implicit": None}  # the weights are the coefficients themselves

    def _getCoeffMatrix_(self, var: Any, weight: Any) -> dict[str, np.ndarray]:
        # read at every assembly: nothing is cached between sweeps
        return {"cell 1 diag": self.c1, "cell 1 offdiag": self.c2, "cell 2 diag": -self.c2, "cell 2 offdiag": -self.c1}

    def _getDefaultSolver(self, var: Any, solver: Any, *args: Any, **kwargs: Any) -> Any:
        from fipy.solvers import DefaultAsymmetricSolver

        return solver or DefaultAsymmetricSolver(*args, **kwargs)


class CellCoefficientTerm(_ScalableTerm, CellTerm):
    """``a v / dt + c v - s`` per unit volume, the old value weighted by ``a_old`` (module docstring).

    The arrays ``transient`` (a), ``transient_old`` (a_old), ``implicit`` (c,
    1/s) and ``source`` (s, units of v per second) are read at every
    assembly. The matrix is ``V (a / dt + c)`` on the diagonal and the
    right-hand side ``V (a_old v_old / dt + s)``, ``V`` the cell volumes: the
    sum of FiPy's ``TransientTerm(a)`` (with ``a_old = a``),
    ``ImplicitSourceTerm(c)`` (``c >= 0``, which FiPy puts on the diagonal)
    and the source ``s`` on the right-hand side.

    Parameters
    ----------
    n_cells
        Number of cells of the mesh.
    var
        The FiPy variable the term applies to (optional, as for FiPy's terms).
    """

    def __init__(self, n_cells: int, var: Any = None) -> None:
        CellTerm.__init__(self, coeff=1.0, var=var)
        self.transient = np.zeros(n_cells)
        self.transient_old = np.zeros(n_cells)
        self.implicit = np.zeros(n_cells)
        self.source = np.zeros(n_cells)

    def __repr__(self) -> str:
        return f"CellCoefficientTerm(cells={self.source.size})"

    def _scaled(self, factor: float) -> CellCoefficientTerm:
        out = CellCoefficientTerm(self.source.size, var=self.var)
        out.transient, out.transient_old = factor * self.transient, factor * self.transient_old
        out.implicit, out.source = factor * self.implicit, factor * self.source
        return out

    # -- FiPy's term interface ------------------------------------------------------------
    def _checkVar(self, var: Any) -> None:
        CellTerm._checkVar(self, var)
        if self.source.size != var.mesh.numberOfCells:
            raise ValueError(f"CellCoefficientTerm has {self.source.size} cells, the mesh {var.mesh.numberOfCells}")

    def _checkDt(self, dt: Any) -> float:
        if dt is None:
            if np.any(self.transient) or np.any(self.transient_old):
                raise TypeError("`dt` must be specified.")
            return 1.0
        return float(dt)

    def _buildMatrix(
        self,
        var: Any,
        SparseMatrix: Any,  # noqa: N803 (FiPy's argument name)
        boundaryConditions: Any = (),  # noqa: N803
        dt: Any = None,
        transientGeomCoeff: Any = None,  # noqa: N803
        diffusionGeomCoeff: Any = None,  # noqa: N803
    ) -> tuple[Any, Any, np.ndarray]:
        diagonal, b = self._diagonal_and_rhs(var, dt)
        matrix = self._getMatrix(SparseMatrix=SparseMatrix, mesh=var.mesh, nonZerosPerRow=1)
        matrix.addAtDiagonal(diagonal)
        return (var, matrix, b)

    def _diagonal_and_rhs(self, var: Any, dt: Any) -> tuple[np.ndarray, np.ndarray]:
        """The matrix diagonal ``V (a / dt + c)`` and the right-hand side ``V (a_old v_old / dt + s)``."""
        dt = self._checkDt(dt)
        volume = np.asarray(var.mesh.cellVolumes)
        old = np.asarray(var.old.value, dtype=float)
        return volume * (self.transient / dt + self.implicit), volume * (self.transient_old * old / dt + self.source)


class TwoPointTerm(_ScalableTerm, FaceTerm):
    """``cells + faces`` as one FiPy term, assembled in one pass on FiPy's SciPy matrices.

    The term holds the two terms, not copies: coefficients written into
    ``cells`` and ``faces`` between sweeps are what the next assembly uses.
    Negation and scaling by a number give a term on the same two, scaled.

    Parameters
    ----------
    cells, faces
        The cell terms (transient, implicit sink, source) and the face fluxes.
    var
        The FiPy variable the term applies to (optional, as for FiPy's terms).
    scale
        Factor on the whole term (-): what negation and ``number * term`` give.
    """

    def __init__(self, cells: CellCoefficientTerm, faces: FaceFluxTerm, var: Any = None, scale: float = 1.0) -> None:
        FaceTerm.__init__(self, coeff=1.0, var=var if var is not None else (faces.var or cells.var))
        self.cells, self.faces, self.scale = cells, faces, float(scale)
        self._pattern: tuple | None = None

    def __repr__(self) -> str:
        return f"TwoPointTerm({self.cells!r}, {self.faces!r}, scale={self.scale:g})"

    def _scaled(self, factor: float) -> TwoPointTerm:
        out = TwoPointTerm(self.cells, self.faces, var=self.var, scale=factor * self.scale)
        out._pattern = self._pattern  # the same mesh and faces: the sparsity pattern is shared
        return out

    # -- FiPy's term interface ------------------------------------------------------------
    def _checkVar(self, var: Any) -> None:
        self.cells._checkVar(var)
        self.faces._checkVar(var)

    def _getDefaultSolver(self, var: Any, solver: Any, *args: Any, **kwargs: Any) -> Any:
        return self.faces._getDefaultSolver(var, solver, *args, **kwargs)

    def _sparsity(self, mesh: Any) -> tuple:
        """CSR ``indptr`` and ``indices`` of the diagonal and the interior faces' pairs, and where each
        coefficient goes in the CSR values: the faces' ``c1`` at (1, 1), ``c2`` at (1, 2), ``-c1`` at
        (2, 1), ``-c2`` at (2, 2), then the diagonal (computed once per mesh)."""
        if self._pattern is None or self._pattern[0] is not mesh:
            n = mesh.numberOfCells
            interior = np.flatnonzero(np.asarray(mesh.interiorFaces))
            id1, id2 = (np.asarray(ids)[interior].astype(np.int64) for ids in mesh._adjacentCellIDs)
            cells = np.arange(n, dtype=np.int64)
            rows = np.concatenate([id1, id1, id2, id2, cells])
            cols = np.concatenate([id1, id2, id1, id2, cells])
            keys, slots = np.unique(rows * n + cols, return_inverse=True)
            indptr = np.searchsorted(keys // n, np.arange(n + 1)).astype(np.int32)
            indices = (keys % n).astype(np.int32)
            self._pattern = (mesh, interior, indptr, indices, slots.ravel(), keys.size)
        return self._pattern

    def _buildMatrix(
        self,
        var: Any,
        SparseMatrix: Any,  # noqa: N803 (FiPy's argument name)
        boundaryConditions: Any = (),  # noqa: N803
        dt: Any = None,
        transientGeomCoeff: Any = None,  # noqa: N803
        diffusionGeomCoeff: Any = None,  # noqa: N803
    ) -> tuple[Any, Any, np.ndarray]:
        mesh = var.mesh
        scipy_matrix = isinstance(SparseMatrix, type) and issubclass(SparseMatrix, _ScipyMeshMatrix)
        if boundaryConditions or not scipy_matrix or mesh.communicator.Nproc > 1:
            cells, faces = (
                (self.cells, self.faces) if self.scale == 1.0 else (self.scale * self.cells, self.scale * self.faces)
            )
            var, matrix, b = faces._buildMatrix(var, SparseMatrix, boundaryConditions, dt)
            _, cell_matrix, cell_b = cells._buildMatrix(var, SparseMatrix, (), dt)
            matrix += cell_matrix
            return (var, matrix, b + cell_b)
        diagonal, b = self.cells._diagonal_and_rhs(var, dt)
        _, interior, indptr, indices, slots, nnz = self._sparsity(mesh)
        c1, c2 = self.faces.c1[interior], self.faces.c2[interior]
        values = np.bincount(slots, weights=np.concatenate([c1, c2, -c1, -c2, diagonal]), minlength=nnz)
        matrix = self._getMatrix(SparseMatrix=SparseMatrix, mesh=mesh)
        n = mesh.numberOfCells
        csr = sp.csr_matrix((self.scale * values, indices, indptr), shape=(n, n), copy=False)
        csr.has_sorted_indices = True
        matrix.matrix = csr
        return (var, matrix, self.scale * b)

    def _getMatrix(self, SparseMatrix: Any, mesh: Any, nonZerosPerRow: Any = 0) -> Any:  # noqa: N803
        # the values are written whole at every assembly: FiPy's zeroing of the cached matrix is not needed
        if not hasattr(self, "_sparsematrix"):
            self._sparsematrix = SparseMatrix(mesh=mesh, nonZerosPerRow=nonZerosPerRow)
        return self._sparsematrix
