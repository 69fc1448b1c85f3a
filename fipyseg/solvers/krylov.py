"""The transport equations' solver: Jacobi-preconditioned BiCGSTAB, the service's direct solver as the fallback.

The fines transport, the level set's re-initialisation and the granular
energy balance solve, at every sweep, a system whose matrix is the transient
term plus upwind and diffusive (two-point) fluxes: a positive diagonal that
carries most of the weight. On such a matrix BiCGSTAB preconditioned by the
inverse diagonal converges in a few iterations, far cheaper than a sparse
LU factorisation.

:class:`JacobiBicgstabSolver` is a FiPy solver (``eq.solve(..., solver=s)``).
A solve is accepted only when the max-norm residual is at most
``tolerance`` times the largest entry of the right-hand side; otherwise
(no convergence in ``iterations``, a breakdown, a non-positive diagonal, a
non-finite result) the system is solved by a direct solver of
:mod:`fipyseg.solvers` (the run's backend), and :attr:`fallbacks` counts
it. BiCGSTAB is iterated to round-off, because the residual's sum over the
cells is what the solve loses of a conserved quantity (the level set's
re-initialisation conserves to 1e-13 over 100 pseudo-steps with it). Far
beyond Courant number 1 the diagonal no longer dominates and BiCGSTAB
breaks down (Courant number 15 on a grid,
``tests/physics/test_linear_solver.py``): the direct solver then takes
over, at the cost of the failed attempt. :class:`DirectTransportSolver`
always solves directly (``linear_solver = "lu"`` in the submodels that use
it).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import scipy.sparse as sp
from fipy.solvers.scipy.linearLUSolver import LinearLUSolver

from ..core.registry import Param
from .base import DirectSolver

__all__ = ["LINEAR_SOLVER_PARAM", "DirectTransportSolver", "JacobiBicgstabSolver", "jacobi_bicgstab"]

#: the ``linear_solver`` parameter of the submodels that solve through :meth:`SolverService.transport_solver`
LINEAR_SOLVER_PARAM = Param(
    "bicgstab",
    str,
    choices=("bicgstab", "lu"),
    doc="linear solver of the submodel's equation (the fines transport, the level set's re-initialisation, the "
    "energy balance): Jacobi-preconditioned BiCGSTAB iterated to round-off, the run's direct solver "
    "(``solver.direct``) when it fails (``fipyseg.solvers.krylov``), or the direct solver",
)


class DirectTransportSolver(LinearLUSolver):
    """A FiPy solver (SciPy suite) that factorises every system with a :class:`~.base.DirectSolver`.

    Parameters
    ----------
    direct
        The backend (None: the default service's); its analysis is kept while
        the matrices keep their pattern.
    """

    def __init__(self, direct: DirectSolver | None = None) -> None:
        super().__init__(tolerance=1e-15)
        if direct is None:
            from . import default_service

            direct = default_service().direct_solver()
        self.direct = direct
        self.solves = 0
        self.fallbacks = 0

    def _solve_(self, L: Any, x: np.ndarray, b: np.ndarray) -> np.ndarray:
        self.solves += 1
        return self._direct_solve(L, x, b)

    def _direct_solve(self, L: Any, x: np.ndarray, b: np.ndarray) -> np.ndarray:
        x[:] = self.direct.solve(sp.csc_matrix(L), np.asarray(b, dtype=float))
        return x


class JacobiBicgstabSolver(DirectTransportSolver):
    """BiCGSTAB preconditioned by the inverse diagonal; the direct solver when it does not reach the tolerance.

    Parameters
    ----------
    direct
        The fallback's backend (None: the default service's).
    tolerance:
        Accepted max-norm residual relative to ``max |b|`` (-).
    iterations:
        Most BiCGSTAB iterations before the LU fallback.
    """

    def __init__(self, direct: DirectSolver | None = None, tolerance: float = 1e-13, iterations: int = 100) -> None:
        super().__init__(direct)
        self.krylov_tolerance = float(tolerance)
        self.krylov_iterations = int(iterations)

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
        return self._direct_solve(L, x, b)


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
