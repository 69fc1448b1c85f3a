"""The linear-solver service: one place that chooses and builds every linear solver of a run.

The flow's coupled (u, v, p) system is factorised by a direct sparse solver
(:mod:`~fipyseg.physics.flow.solver` keeps and reuses its factors); the
transport equations (fines, level set, granular energy) are solved by
Jacobi-preconditioned BiCGSTAB with the same direct solver as the fallback
(:mod:`.krylov`). The direct backends (:mod:`.base`):

``superlu``
    SciPy's SuperLU, always there.
``pardiso``
    oneMKL PARDISO through ``pypardiso`` (installed with fipyseg on x86-64
    Linux and Windows); about twice as fast as SuperLU on the flow's systems
    (``bench/bench_solvers.py``, :doc:`/performance`).
``petsc``
    PETSc's LU through ``petsc4py`` (``make petsc``), with MUMPS where PETSc
    was built with it.

A scene chooses with ``[solver] direct`` (``"auto"``: the environment's
``FIPY_SOLVERS``, FiPy's convention, if it says ``petsc`` or ``scipy``, else
the fastest backend installed, in the order of :data:`~.base.BACKENDS`) and
passes PETSc options with ``[solver] petsc_options``. ``flow.linear_solver``
may name another backend for the flow alone. Under ``FIPY_SOLVERS=petsc``
FiPy's matrices are PETSc's, and the transport equations use FiPy's own
PETSc LU.

A plugin can add a backend: subclass :class:`~fipyseg.solvers.base.DirectSolver` and
:func:`register_backend` it.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

from ..errors import SceneError
from .base import BACKENDS, DirectSolver, Factors, register_backend
from .pardiso import Pardiso
from .petsc import Petsc
from .superlu import SuperLU

__all__ = [
    "BACKENDS",
    "DirectSolver",
    "Factors",
    "SolverService",
    "default_service",
    "register_backend",
    "resolve_direct",
]

register_backend(Pardiso)
register_backend(SuperLU)
register_backend(Petsc)

#: what ``FIPY_SOLVERS`` (FiPy's solver suite) selects for ``solver.direct = "auto"``
SUITE_BACKENDS = {"scipy": "superlu", "petsc": "petsc"}


def resolve_direct(name: str = "auto", environ: Mapping[str, str] | None = None, field: str = "solver.direct") -> str:
    """The backend that ``name`` selects here: ``"auto"`` resolved, a name checked; SceneError if not usable."""
    environ = os.environ if environ is None else environ
    if name == "auto":
        suite = environ.get("FIPY_SOLVERS", "").strip().lower()
        if suite in SUITE_BACKENDS:
            name = SUITE_BACKENDS[suite]
            field = f"FIPY_SOLVERS={suite}"
        else:
            return next(n for n, cls in BACKENDS.items() if cls.is_available())
    cls = BACKENDS.get(name)
    if cls is None:
        raise SceneError(field, f"unknown direct solver {name!r} (allowed: auto, {', '.join(BACKENDS)})")
    if not cls.is_available():
        reason = cls.unavailable_reason() or "it is not installed"
        raise SceneError(field, f"the {name!r} solver cannot be used here: {reason}")
    return name


class SolverService:
    """Builds the run's linear solvers from its ``[solver]`` section.

    Parameters
    ----------
    direct
        ``"auto"`` or a backend name (:data:`~.base.BACKENDS`).
    petsc_options
        PETSc options for the ``petsc`` backend (a string, ``"-name value ..."``).
    environ
        Where ``FIPY_SOLVERS`` is read (default: the process environment).
    """

    def __init__(self, direct: str = "auto", petsc_options: str = "", environ: Mapping[str, str] | None = None) -> None:
        self.environ = os.environ if environ is None else environ
        self.direct_name = resolve_direct(direct, self.environ)
        self.petsc_options = petsc_options

    @classmethod
    def from_section(cls, section: Mapping[str, Any] | None) -> SolverService:
        """The service of a scene's resolved ``[solver]`` section (None: the defaults)."""
        section = section or {}
        return cls(section.get("direct", "auto"), section.get("petsc_options", ""))

    def backend_name(self, name: str | None = None, field: str = "solver.direct") -> str:
        """The backend that ``name`` (None or ``"auto"``: the service's own) selects."""
        if name in (None, "auto"):
            return self.direct_name
        return resolve_direct(name, self.environ, field)

    def direct_solver(self, name: str | None = None, **options: Any) -> DirectSolver:
        """A new direct solver (its own analysis and factors) of the backend ``name`` (None: the service's).

        ``options`` the backend does not take are dropped (e.g. SuperLU's
        ``ordering`` for PARDISO), so a caller can state what it wants of
        any backend.
        """
        cls = BACKENDS[self.backend_name(name)]
        if cls is Petsc:
            options.setdefault("petsc_options", self.petsc_options)
        return cls(**{k: v for k, v in options.items() if k in cls.defaults})

    def transport_solver(self, method: str) -> Any:
        """The FiPy solver of a transport equation: ``"bicgstab"`` (with the direct fallback) or ``"lu"``.

        Under another FiPy solver suite than SciPy's (``FIPY_SOLVERS=petsc``)
        the matrices are that suite's: both give its ``LinearLUSolver``.
        """
        import fipy as fp
        from fipy.solvers import solver_suite

        from .krylov import DirectTransportSolver, JacobiBicgstabSolver

        if solver_suite != "scipy":
            return fp.LinearLUSolver(tolerance=1e-15)
        direct = self.direct_solver()
        return DirectTransportSolver(direct) if method == "lu" else JacobiBicgstabSolver(direct)

    def describe(self) -> dict[str, str]:
        """What a run's summary records: the direct backend and its library version."""
        return {"direct": self.direct_name, "version": BACKENDS[self.direct_name].version()}


_default: SolverService | None = None


def default_service() -> SolverService:
    """The service of a scene without a ``[solver]`` section (for submodels used outside a run)."""
    global _default
    if _default is None:
        _default = SolverService()
    return _default
