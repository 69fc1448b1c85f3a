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

import math
from typing import Any

import numpy as np
import scipy.sparse as sp
from fipy.solvers.scipy.linearLUSolver import LinearLUSolver

from ..core.registry import Param

__all__ = ["LINEAR_SOLVER_PARAM", "JacobiBicgstabSolver", "jacobi_bicgstab", "make_transport_solver"]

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
        Accepted max-norm residual relative to ``max |b|`` (-).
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
            # iterated to round-off (BiCGSTAB's 2-norm target): the residual, not only its max-norm
            # bound, sets how well the solve conserves (its sum over the cells)
            y = jacobi_bicgstab(L, b, np.array(x, dtype=float), 1.0 / diag, 1e-15, self.krylov_iterations)
            if (
                y is not None
                and np.all(np.isfinite(y))
                and float(np.abs(L @ y - b).max()) <= self.krylov_tolerance * b_max
            ):
                x[:] = y
                return x
        elif b_max == 0.0 and np.all(diag > 0.0):
            x[:] = 0.0
            return x
        self.fallbacks += 1
        return super()._solve_(L, x, b)


def jacobi_bicgstab(
    matrix: sp.spmatrix, b: np.ndarray, x: np.ndarray, inverse_diagonal: np.ndarray, rtol: float, maxiter: int
) -> np.ndarray | None:
    """BiCGSTAB (van der Vorst 1992) preconditioned by ``inverse_diagonal``; None if it does not converge.

    Iterates from ``x`` (overwritten) until the 2-norm of the recursively
    updated residual is below ``rtol`` times that of ``b``, at most
    ``maxiter`` times, and gives up on a breakdown (``rho`` or ``omega``
    below the square of the machine epsilon, as SciPy's ``bicgstab``). The
    same iteration as SciPy's, on the matrix and arrays directly: SciPy wraps
    both in linear operators, whose calls cost more than the products on a
    few thousand cells.
    """
    tiny = np.finfo(float).eps ** 2
    target = rtol * math.sqrt(float(np.dot(b, b)))
    r = b - matrix @ x
    r_hat = r.copy()
    rho_old = alpha = omega = 1.0
    p = v = np.zeros_like(b)
    for k in range(maxiter):
        if math.sqrt(float(np.dot(r, r))) < target:
            return x
        rho = float(np.dot(r_hat, r))
        if abs(rho) < tiny or (k > 0 and abs(omega) < tiny):
            return None
        p = r.copy() if k == 0 else r + (rho / rho_old) * (alpha / omega) * (p - omega * v)
        p_hat = inverse_diagonal * p
        v = matrix @ p_hat
        rv = float(np.dot(r_hat, v))
        if rv == 0.0:
            return None
        alpha = rho / rv
        s = r - alpha * v
        x += alpha * p_hat
        if math.sqrt(float(np.dot(s, s))) < target:
            return x
        s_hat = inverse_diagonal * s
        t = matrix @ s_hat
        tt = float(np.dot(t, t))
        omega = float(np.dot(t, s)) / tt if tt > 0.0 else 0.0
        x += omega * s_hat
        r = s - omega * t
        rho_old = rho
    return None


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
