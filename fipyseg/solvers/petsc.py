"""PETSc's direct solvers through ``petsc4py``: MUMPS where PETSc was built with it, else PETSc's own LU.

A KSP of type ``preonly`` with an LU preconditioner on one process
(``COMM_SELF``): the symbolic factorisation is kept while the matrix keeps
its pattern, each new matrix of it is factorised numerically. PETSc's
options database reaches the solver under the prefix ``fipyseg_`` (the
``petsc_options`` of a scene's ``[solver]`` section are put there), e.g.
``-fipyseg_mat_mumps_icntl_14 50``. ``make petsc`` installs petsc4py.
"""

from __future__ import annotations

import itertools
import shlex
from typing import Any, ClassVar

import numpy as np
import scipy.sparse as sp

from .base import DirectSolver, Factors

__all__ = ["Petsc"]

_instances = itertools.count()


def _petsc() -> Any:
    from petsc4py import PETSc

    return PETSc


class _PetscFactors(Factors):
    def __init__(self, owner: Petsc, generation: int, n: int) -> None:
        self.owner = owner
        self.generation = generation
        self.shape = (n, n)

    def solve(self, b: np.ndarray) -> np.ndarray:
        owner = self.owner
        if self.generation != owner.generation:
            raise RuntimeError("petsc: these factors were replaced by a later factorisation")
        owner._b.setArray(np.ascontiguousarray(b, dtype=float))
        # the matrix held is the transpose of A (its CSR arrays are A's CSC ones)
        owner._ksp.solveTranspose(owner._b, owner._x)
        return np.array(owner._x.getArray(), dtype=float)


class Petsc(DirectSolver):
    """PETSc LU on one process; ``factor_package`` ``"auto"`` takes MUMPS where PETSc has it.

    Options
    -------
    factor_package
        ``"auto"``, ``"mumps"``, ``"superlu"``, ``"umfpack"`` or ``"petsc"``
        (PETSc's own LU, which does not pivot: it shifts zero pivots).
    petsc_options
        PETSc options (a string, e.g. ``"-mat_mumps_icntl_14 50"``), put in
        the options database under this solver's prefix.
    """

    name: ClassVar[str] = "petsc"
    description: ClassVar[str] = "PETSc LU through petsc4py (MUMPS where PETSc was built with it)"
    defaults: ClassVar[dict[str, Any]] = {"factor_package": "auto", "petsc_options": ""}

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        self.generation = 0
        self._ksp: Any = None
        self._mat: Any = None
        self._b: Any = None
        self._x: Any = None
        self.prefix = f"fipyseg_{next(_instances)}_"

    @classmethod
    def is_available(cls) -> bool:
        try:
            _petsc()
        except Exception:
            return False
        return True

    @classmethod
    def unavailable_reason(cls) -> str:
        try:
            _petsc()
        except Exception as exc:
            return f"petsc4py is not importable ({type(exc).__name__}: {exc}; 'make petsc' installs it)"
        return ""

    @classmethod
    def version(cls) -> str:
        PETSc = _petsc()  # noqa: N806 (petsc4py's name)
        major, minor, patch = PETSc.Sys.getVersion()
        mumps = " with MUMPS" if PETSc.Sys.hasExternalPackage("mumps") else ""
        return f"PETSc {major}.{minor}.{patch}{mumps}"

    @classmethod
    def has_package(cls, name: str) -> bool:
        """Whether the PETSc here was built with the external package ``name`` (e.g. ``"mumps"``)."""
        return cls.is_available() and bool(_petsc().Sys.hasExternalPackage(name))

    def factor_package(self) -> str:
        """The package that factorises: the option, or for ``"auto"`` MUMPS if PETSc has it, else ``"petsc"``."""
        package = str(self.options["factor_package"])
        if package != "auto":
            return package
        return "mumps" if _petsc().Sys.hasExternalPackage("mumps") else "petsc"

    def _factor(self, a: sp.csc_matrix, new_pattern: bool) -> Factors:
        PETSc = _petsc()  # noqa: N806 (petsc4py's name)
        n = a.shape[0]
        indptr = a.indptr.astype(PETSc.IntType)
        indices = a.indices.astype(PETSc.IntType)
        if new_pattern or self._ksp is None:
            self._release()
            opts = PETSc.Options(self.prefix)
            for key, value in _parse_options(str(self.options["petsc_options"])):
                opts[key] = value
            self._mat = PETSc.Mat().createAIJ(size=(n, n), csr=(indptr, indices, a.data), comm=PETSc.COMM_SELF)
            ksp = PETSc.KSP().create(comm=PETSc.COMM_SELF)
            ksp.setOptionsPrefix(self.prefix)
            ksp.setType("preonly")
            pc = ksp.getPC()
            pc.setType("lu")
            pc.setFactorSolverType(self.factor_package())
            if self.factor_package() == "petsc":
                pc.setFactorOrdering("natural")
                pc.setFactorShift(PETSc.Mat.FactorShiftType.NONZERO, 1e-14)
            ksp.setOperators(self._mat)
            ksp.setFromOptions()
            self._ksp = ksp
            self._b, self._x = self._mat.createVecs()
        else:
            self._mat.setValuesCSR(indptr, indices, a.data)
            self._mat.assemble()
            self._ksp.setOperators(self._mat)
        self._ksp.setUp()
        self.generation += 1
        return _PetscFactors(self, self.generation, n)

    def close(self) -> None:
        super().close()
        self._release()

    def _release(self) -> None:
        for name in ("_ksp", "_mat", "_b", "_x"):
            obj = getattr(self, name, None)
            if obj is not None:
                obj.destroy()
                setattr(self, name, None)
        self.generation = getattr(self, "generation", 0) + 1

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass


def _parse_options(text: str) -> list[tuple[str, str]]:
    """``"-a 1 -b -c x"`` as ``[("a", "1"), ("b", ""), ("c", "x")]`` (a PETSc options string)."""
    out: list[tuple[str, str]] = []
    words = shlex.split(text)
    i = 0
    while i < len(words):
        word = words[i]
        if not word.startswith("-") or len(word) < 2:
            raise ValueError(f"petsc_options: {word!r} is not an option (-name [value])")
        value = ""
        if i + 1 < len(words) and not _is_option(words[i + 1]):
            value = words[i + 1]
            i += 1
        out.append((word.lstrip("-"), value))
        i += 1
    return out


def _is_option(word: str) -> bool:
    if not word.startswith("-") or len(word) < 2:
        return False
    try:
        float(word)
    except ValueError:
        return True
    return False
