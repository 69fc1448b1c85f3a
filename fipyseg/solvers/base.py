"""The interface of a direct sparse solver backend, and the registry of backends.

A backend factorises square sparse matrices given in compressed sparse
column (CSC) form. A :class:`DirectSolver` instance keeps the analysis
(ordering and symbolic factorisation) of the last sparsity pattern it saw:
the flow's coupled system keeps one pattern per mesh, so only the numerical
factorisation is redone from one flow update to the next. The factors it
returns solve ``A x = b`` (:meth:`Factors.solve`).

Backends register by name (:func:`register_backend`); a plugin may add one.
:mod:`fipyseg.solvers` chooses among them.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, ClassVar

import numpy as np
import scipy.sparse as sp

__all__ = ["BACKENDS", "DirectSolver", "Factors", "register_backend"]


class Factors(ABC):
    """The factors of one matrix: :meth:`solve` gives ``x`` with ``A x = b``."""

    shape: tuple[int, int]

    @abstractmethod
    def solve(self, b: np.ndarray) -> np.ndarray:
        """The solution of ``A x = b`` for a right-hand side of length ``shape[0]`` (a new array)."""


class DirectSolver(ABC):
    """A sparse LU backend: :meth:`factor` a CSC matrix, keeping its pattern's analysis for the next one.

    Subclasses set :attr:`name` and implement :meth:`is_available`,
    :meth:`version` and :meth:`_factor`. ``options`` are the backend's own
    (each backend documents the ones it reads); unknown ones are refused.
    """

    #: the name a scene's ``solver.direct`` (or ``flow.linear_solver``) uses
    name: ClassVar[str] = ""
    #: one line for the docs and ``--help``
    description: ClassVar[str] = ""
    #: the options the constructor accepts, with their defaults
    defaults: ClassVar[dict[str, Any]] = {}

    def __init__(self, **options: Any) -> None:
        unknown = sorted(set(options) - set(self.defaults))
        if unknown:
            allowed = ", ".join(sorted(self.defaults)) or "none"
            raise ValueError(f"{self.name}: unknown option(s) {', '.join(unknown)} (allowed: {allowed})")
        self.options = {**self.defaults, **options}
        self.factorisations = 0
        self.analyses = 0
        self._pattern: tuple[np.ndarray, np.ndarray] | None = None

    @classmethod
    @abstractmethod
    def is_available(cls) -> bool:
        """Whether the backend's library can be imported here."""

    @classmethod
    def unavailable_reason(cls) -> str:
        """Why the backend cannot be used (empty when it can)."""
        return "" if cls.is_available() else f"{cls.name} is not installed"

    @classmethod
    @abstractmethod
    def version(cls) -> str:
        """The library and its version, e.g. ``"SciPy 1.17.1 SuperLU"``."""

    def factor(self, a: sp.csc_matrix) -> Factors:
        """LU factors of the square CSC matrix ``a``; a new pattern is analysed first."""
        a = sp.csc_matrix(a)
        if a.shape[0] != a.shape[1]:
            raise ValueError(f"{self.name}: a {a.shape[0]} x {a.shape[1]} matrix is not square")
        new_pattern = not self._same_pattern(a)
        if new_pattern:
            self._pattern = (a.indptr, a.indices)
            self.analyses += 1
        factors = self._factor(a, new_pattern)
        self.factorisations += 1
        return factors

    def solve(self, a: sp.spmatrix, b: np.ndarray) -> np.ndarray:
        """``x`` with ``a x = b``: one factorisation and one solve."""
        return self.factor(sp.csc_matrix(a)).solve(np.asarray(b, dtype=float))

    def _same_pattern(self, a: sp.csc_matrix) -> bool:
        if self._pattern is None:
            return False
        indptr, indices = self._pattern
        if indptr is a.indptr and indices is a.indices:
            return True
        return np.array_equal(indptr, a.indptr) and np.array_equal(indices, a.indices)

    @abstractmethod
    def _factor(self, a: sp.csc_matrix, new_pattern: bool) -> Factors:
        """Factorise ``a``; ``new_pattern`` says its pattern differs from the last one's (analyse it)."""

    def close(self) -> None:
        """Release what the backend holds outside Python (its factors and analysis)."""
        self._pattern = None


#: name -> backend class, in order of preference for ``"auto"`` (fastest first)
BACKENDS: dict[str, type[DirectSolver]] = {}


def register_backend(cls: type[DirectSolver], *, preference: int | None = None) -> type[DirectSolver]:
    """Add a backend class under ``cls.name`` (at position ``preference`` of the ``"auto"`` order, else last)."""
    if not cls.name:
        raise ValueError(f"{cls.__qualname__} has no name")
    items = [(k, v) for k, v in BACKENDS.items() if k != cls.name]
    position = len(items) if preference is None else max(0, min(preference, len(items)))
    items.insert(position, (cls.name, cls))
    BACKENDS.clear()
    BACKENDS.update(items)
    return cls
