"""Intel oneMKL PARDISO (Schenk & Gärtner 2004) through the ``pypardiso`` package.

A parallel multifrontal/supernodal sparse LU. The analysis (METIS nested
dissection and the symbolic factorisation) is done once per sparsity
pattern, each matrix of that pattern is then only factorised numerically.
The settings make the analysis depend on the pattern alone, not on the
values: no scaling and no weighted matching (``iparm[10] = iparm[12] = 0``),
small pivots perturbed to 1e-13 of the matrix's norm and corrected by up to
two steps of iterative refinement. So a run that restores a checkpoint,
whose first matrix is not the first matrix of the run, factorises as the
uninterrupted run does. ``pypardiso`` needs the ``mkl`` wheels, which exist
for x86-64 Linux and Windows.
"""

from __future__ import annotations

import copy
import ctypes
import importlib.metadata
import os
from typing import Any, ClassVar

import numpy as np
import scipy.sparse as sp

from .base import DirectSolver, Factors

__all__ = ["Pardiso"]

#: PARDISO's matrix type of a real unsymmetric matrix
_REAL_UNSYMMETRIC = 11

#: the iparm entries set (0-based index -> value); iparm[0] = 1 says they are given
_IPARM = {
    0: 1,  # these values, not PARDISO's defaults
    1: 2,  # METIS nested dissection
    7: 2,  # at most two steps of iterative refinement
    9: 13,  # pivots below 1e-13 ||A|| perturbed
    10: 0,  # no scaling (it would depend on the first matrix's values)
    11: 2,  # solve with the transpose of what is factorised: the CSC arrays are given as CSR
    12: 0,  # no weighted matching (likewise)
}

#: the max-norm residual, relative to the right-hand side's, beyond which a solve with perturbed pivots
#: is an error (the refinement steps bring a regular system's far below)
SINGULAR_RESIDUAL = 1e-8

_availability: tuple[bool, str] | None = None
#: a solver whose loaded MKL library the others share: pypardiso looks the library up anew for each
#: solver it makes, which takes a large fraction of a second
_template: Any = None


def _check() -> tuple[bool, str]:
    global _availability, _template
    if _availability is None:
        try:
            import pypardiso

            _template = pypardiso.PyPardisoSolver()  # loads MKL's runtime library
        except Exception as exc:  # ImportError, or an MKL that does not load
            _availability = (False, f"pypardiso is not usable here ({type(exc).__name__}: {exc})")
        else:
            _availability = (True, "")
            if not os.environ.get("MKL_NUM_THREADS"):
                # one thread: PARDISO's parallel factorisation differs in the last bits from run to run
                _template.libmkl.MKL_Set_Num_Threads(ctypes.c_int(1))
    return _availability


def _new_handle() -> Any:
    """A pypardiso solver with a handle of its own, on the MKL library already loaded."""
    _check()
    solver = copy.copy(_template)
    solver.pt = np.zeros_like(_template.pt)
    solver.iparm = np.zeros_like(_template.iparm)
    solver.perm = np.zeros(0, dtype=np.int32)
    solver.mtype = _REAL_UNSYMMETRIC
    return solver


class _PardisoFactors(Factors):
    def __init__(self, owner: Pardiso, transposed: sp.csr_matrix, generation: int) -> None:
        self.owner = owner
        self.transposed = transposed
        self.generation = generation
        self.shape = transposed.shape

    def solve(self, b: np.ndarray) -> np.ndarray:
        """The solution; a RuntimeError where perturbed pivots leave it far from solving the system."""
        if self.generation != self.owner.generation:
            raise RuntimeError("pardiso: these factors were replaced by a later factorisation")
        b = np.ascontiguousarray(b, dtype=float)
        x = self.owner._call(33, self.transposed, b)
        perturbed = int(self.owner._solver.iparm[13])
        if perturbed:  # a (near-)singular matrix: the refinement may not have made up for the perturbation
            residual = float(np.abs(self.transposed.T @ x - b).max())
            if not residual <= SINGULAR_RESIDUAL * float(np.abs(b).max()):
                raise RuntimeError(
                    f"pardiso: the matrix is numerically singular ({perturbed} pivots perturbed, "
                    f"residual {residual:.3g} of a right-hand side of {float(np.abs(b).max()):.3g})"
                )
        return x


class Pardiso(DirectSolver):
    """oneMKL PARDISO; one set of factors per instance (a new :meth:`factor` replaces the last).

    PARDISO runs on one thread unless ``MKL_NUM_THREADS`` asks for more: its
    parallel factorisation is not reproducible to the last bit (two runs of
    the same scene, or a run and its resumed copy, would then differ by
    round-off).
    """

    name: ClassVar[str] = "pardiso"
    description: ClassVar[str] = "oneMKL PARDISO through pypardiso (x86-64 Linux and Windows)"
    defaults: ClassVar[dict[str, Any]] = {}

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        self._solver: Any = None
        self.generation = 0

    @classmethod
    def is_available(cls) -> bool:
        return _check()[0]

    @classmethod
    def unavailable_reason(cls) -> str:
        return _check()[1]

    @classmethod
    def version(cls) -> str:
        try:
            mkl = importlib.metadata.version("mkl")
        except importlib.metadata.PackageNotFoundError:
            mkl = "?"
        return f"oneMKL {mkl} PARDISO (pypardiso {importlib.metadata.version('pypardiso')})"

    def _call(self, phase: int, transposed: sp.csr_matrix, b: np.ndarray) -> np.ndarray:
        from pypardiso.pardiso_wrapper import PyPardisoError

        self._solver.set_phase(phase)
        try:
            return self._solver._call_pardiso(transposed, b)
        except PyPardisoError as exc:
            raise RuntimeError(f"pardiso: phase {phase} failed ({exc})") from None

    def _factor(self, a: sp.csc_matrix, new_pattern: bool) -> Factors:
        if not a.has_sorted_indices:
            a = a.sorted_indices()
        # the CSC arrays of A are the CSR arrays of its transpose; iparm[11] = 2 solves with A
        transposed = sp.csr_matrix((a.data, a.indices, a.indptr), shape=a.shape)
        dummy = np.zeros(a.shape[0])
        if new_pattern or self._solver is None:
            self._release()
            self._solver = _new_handle()
            for index, value in _IPARM.items():
                self._solver.iparm[index] = value
            self._call(11, transposed, dummy)
        self._call(22, transposed, dummy)
        self.generation += 1
        return _PardisoFactors(self, transposed, self.generation)

    def close(self) -> None:
        super().close()
        self._release()

    def _release(self) -> None:
        if self._solver is not None:
            try:
                self._solver.free_memory(everything=True)
            except Exception:
                pass
            self._solver = None
        self.generation += 1

    def __del__(self) -> None:
        self.close()
