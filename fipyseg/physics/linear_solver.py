"""A FiPy linear solver for the transient transport matrices: Jacobi-BiCGSTAB, FiPy's LU as the fallback.

The fines transport, the level set's re-initialisation and the granular
energy balance solve, at every sweep, a system whose matrix is the transient
term plus upwind and diffusive (two-point) fluxes: a positive diagonal that
carries most of the weight. On such a
matrix BiCGSTAB preconditioned by the inverse diagonal converges in a few
iterations (7-9 on the default silo mesh, 3853 cells), about a tenth of
the time of a sparse LU factorisation, which FiPy's ``LinearLUSolver``
computes afresh at every solve.

:class:`JacobiBicgstabSolver` is a FiPy solver (``eq.solve(..., solver=s)``).
A solve is accepted only when the max-norm residual is at most
``tolerance`` times the largest entry of the right-hand side; otherwise
(no convergence in ``iterations``, a breakdown, a non-positive diagonal, a
non-finite result) the system is solved by FiPy's LU, and :attr:`fallbacks`
counts it. BiCGSTAB is iterated to round-off, because the residual's sum
over the cells is what the solve loses of a conserved quantity (the level
set's re-initialisation conserves to 1e-13 over 100 pseudo-steps with it).
Far beyond Courant number 1 the diagonal no longer dominates and BiCGSTAB
breaks down (Courant number 15 on a grid, ``tests/physics/test_linear_solver.py``):
the LU then takes over, at the cost of the failed attempt.
``linear_solver = "lu"`` in the submodels that use it keeps FiPy's LU.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse.linalg as spla
from fipy.solvers.scipy.linearLUSolver import LinearLUSolver

from ..core.registry import Param

__all__ = ["LINEAR_SOLVER_PARAM", "JacobiBicgstabSolver", "make_transport_solver"]

#: the ``linear_solver`` parameter of the submodels that solve with :func:`make_transport_solver`
LINEAR_SOLVER_PARAM = Param(
    "bicgstab",
    str,
    choices=("bicgstab", "lu"),
    doc="linear solver: Jacobi-preconditioned BiCGSTAB (FiPy's LU if it fails) or FiPy's LU",
)


class JacobiBicgstabSolver(LinearLUSolver):
    """BiCGSTAB preconditioned by the inverse diagonal; FiPy's LU when it does not reach the tolerance.

    Parameters
    ----------
    tolerance:
        Accepted max-norm residual relative to max |b| (-).
    iterations:
        Most BiCGSTAB iterations before the LU fallback.
    """

    def __init__(self, tolerance: float = 1e-13, iterations: int = 100) -> None:
        super().__init__(tolerance=1e-15)
        self.krylov_tolerance = float(tolerance)
        self.krylov_iterations = int(iterations)
        self.solves = 0
        self.fallbacks = 0

    def _solve_(self, L: Any, x: np.ndarray, b: np.ndarray) -> np.ndarray:
        self.solves += 1
        diag = L.diagonal()
        b_max = float(np.abs(b).max())
        if b_max > 0.0 and np.all(diag > 0.0) and np.all(np.isfinite(b)):
            inverse = 1.0 / diag
            precond = spla.LinearOperator(L.shape, matvec=lambda v: inverse * v, dtype=float)
            # iterated to round-off (BiCGSTAB's 2-norm target): the residual, not only its max-norm
            # bound, sets how well the solve conserves (its sum over the cells)
            y, info = spla.bicgstab(
                L,
                b,
                x0=np.array(x, dtype=float),
                rtol=1e-15,
                atol=0.0,
                maxiter=self.krylov_iterations,
                M=precond,
            )
            if info == 0 and np.all(np.isfinite(y)) and float(np.abs(L @ y - b).max()) <= self.krylov_tolerance * b_max:
                x[:] = y
                return x
        elif b_max == 0.0 and np.all(diag > 0.0):
            x[:] = 0.0
            return x
        self.fallbacks += 1
        return super()._solve_(L, x, b)


def make_transport_solver(name: str) -> Any:
    """The FiPy solver named by a ``linear_solver`` parameter (``"bicgstab"`` or ``"lu"``).

    :class:`JacobiBicgstabSolver` works on SciPy matrices: under another FiPy
    solver suite (``FIPY_SOLVERS=petsc``, possibly in parallel) both names give
    that suite's ``LinearLUSolver``.
    """
    import fipy as fp
    from fipy.solvers import solver_suite

    if name == "lu" or solver_suite != "scipy":
        return fp.LinearLUSolver(tolerance=1e-15)
    return JacobiBicgstabSolver()
