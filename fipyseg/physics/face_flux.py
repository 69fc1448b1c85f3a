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
(``tests/physics/test_face_flux.py`` checks both against each other).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from fipy.terms.faceTerm import FaceTerm

__all__ = ["FaceFluxTerm"]


class FaceFluxTerm(FaceTerm):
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

    def __neg__(self) -> FaceFluxTerm:
        out = FaceFluxTerm(self.c1.size, var=self.var)
        out.c1, out.c2 = -self.c1, -self.c2
        return out

    def __mul__(self, other: Any) -> FaceFluxTerm:
        if not isinstance(other, (int, float)):
            return NotImplemented
        out = FaceFluxTerm(self.c1.size, var=self.var)
        out.c1, out.c2 = other * self.c1, other * self.c2
        return out

    __rmul__ = __mul__

    def clear(self) -> None:
        """Set every weight to zero."""
        self.c1[:] = 0.0
        self.c2[:] = 0.0

    def add_upwind(self, flux: np.ndarray) -> None:
        """Add the upwind flux of the face coefficients ``flux`` (m^3/s, from cell 1 to cell 2)."""
        flux = np.asarray(flux, dtype=float)
        self.c1 += np.maximum(flux, 0.0)
        self.c2 += np.minimum(flux, 0.0)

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
