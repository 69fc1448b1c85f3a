"""SciPy's SuperLU (Li 2005), the backend that is always there."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import scipy
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .base import DirectSolver, Factors

__all__ = ["SuperLU"]


class _SuperLUFactors(Factors):
    def __init__(self, lu: Any) -> None:
        self.lu = lu
        self.shape = lu.shape

    def solve(self, b: np.ndarray) -> np.ndarray:
        return self.lu.solve(b)


class SuperLU(DirectSolver):
    """SciPy's SuperLU: no analysis is kept (SciPy does not expose it), each matrix is factorised whole.

    Options
    -------
    ordering
        ``"natural"`` (the matrix is already in a fill-reducing order, e.g.
        the flow's nested dissection) or one of SuperLU's column orderings
        (``"MMD_AT_PLUS_A"``, ``"COLAMD"``, ``"MMD_ATA"``).
    diagonal_pivoting
        Threshold pivoting that prefers the diagonal (SuperLU's
        ``SymmetricMode``, ``diag_pivot_thresh = 0.01``: a diagonal pivot
        unless it is 100 times smaller than its column's largest entry), as
        for structurally symmetric systems in a symmetric order; else
        SuperLU's partial pivoting.
    """

    name: ClassVar[str] = "superlu"
    description: ClassVar[str] = "SciPy's SuperLU (always available)"
    defaults: ClassVar[dict[str, Any]] = {"ordering": "COLAMD", "diagonal_pivoting": False}

    @classmethod
    def is_available(cls) -> bool:
        return True

    @classmethod
    def version(cls) -> str:
        return f"SciPy {scipy.__version__} SuperLU"

    def _factor(self, a: sp.csc_matrix, new_pattern: bool) -> Factors:
        ordering = str(self.options["ordering"])
        spec = "NATURAL" if ordering.lower() == "natural" else ordering
        if self.options["diagonal_pivoting"]:
            lu = spla.splu(a, permc_spec=spec, diag_pivot_thresh=0.01, options={"SymmetricMode": True})
        else:
            lu = spla.splu(a, permc_spec=spec)
        return _SuperLUFactors(lu)
