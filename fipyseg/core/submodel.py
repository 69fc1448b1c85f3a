"""The unit of physics: a submodel owns FiPy variables and equations.

A submodel declares the fields it ``requires`` and ``provides`` (names of
:data:`fipyseg.core.fields.FIELD_CONTRACT`), and the
:class:`~fipyseg.core.sweep.SweepManager` calls, every time step::

    begin_step(t, dt)   remember the old state
    sweep(dt)           one (nonlinear) sweep; returns a residual
    ...                 (repeated until every residual is below tolerance)
    check()             physical validity of the swept state (bounds, NaN)
    advance(dt)         the step is accepted
    rollback()          or: the step is rejected; restore the old state

Every submodel has one role, the abstract class it derives from: a
:class:`DomainModel` (the granular indicator ``phi``), a :class:`FlowModel`
(the velocity), a :class:`~fipyseg.physics.rheology.Rheology` (the
viscosity), an :class:`EnergyModel` (the granular temperature) or a
:class:`TransportModel` (the fines). A scene's slot for a role accepts only
that role's names. Subclass a role's class with a ``name`` to register a new
submodel::

    class MyFlow(FlowModel, name="my_flow"):
        provides = ("velocity", "face_velocity", "shear_rate")
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from .fields import FieldRegistry
from .registry import Registered

#: ``|g|`` (m/s^2) where a scene gives none (g points along -y)
STANDARD_GRAVITY = 9.81


def fraction_bounds_problem(name: str, values: np.ndarray, tolerance: float) -> str | None:
    """Why a fraction field (in [0, 1]) is unacceptable, or ``None``: not finite, or outside by > ``tolerance``."""
    v = np.asarray(values)
    if not np.all(np.isfinite(v)):
        return f"{name} is not finite"
    if v.min() < -tolerance or v.max() > 1.0 + tolerance:
        return f"{name} left [0, 1] (min {v.min():.3g}, max {v.max():.3g})"
    return None


class Submodel(Registered, kind="submodel"):
    """Base class of every submodel.

    Parameters
    ----------
    params
        Validated parameters (see :attr:`params` of each subclass).
    """

    requires: ClassVar[tuple[str, ...]] = ()
    provides: ClassVar[tuple[str, ...]] = ()
    #: fields required but read from the previous sweep: they do not order
    #: the submodels, so they may form a coupling loop.
    lagged: ClassVar[tuple[str, ...]] = ()
    #: True when :meth:`sweep` must be repeated until converged.
    nonlinear: ClassVar[bool] = False
    #: coupling stage for ``time.coupling = "staged"``: 0 the flow (velocity,
    #: rheology, energy), 1 what the flow carries (free surface, fines).
    stage: ClassVar[int] = 0

    def __init__(self, **params: Any) -> None:
        self.p = params
        self.mesh = None
        self.fields: FieldRegistry | None = None
        self.tolerance: float = float(params.get("tolerance", 1e-8))

    # -- set-up -------------------------------------------------------------------------
    def setup(self, mesh: Any, fields: FieldRegistry, context: dict[str, Any]) -> None:
        """Create variables and register the provided fields.

        ``mesh`` is a :class:`fipyseg.geometry.SiloMesh`; ``context`` holds the
        scene-wide data (``mixture``, ``gravity``, ``solvers``, ...).
        """
        self.mesh = mesh
        self.fields = fields
        self.context = context or {}

    def scene_gravity(self) -> float:
        """``|g|`` (m/s^2) of the scene (``scene.gravity``, in the context), :data:`STANDARD_GRAVITY` without one."""
        return float(getattr(self, "context", {}).get("gravity", STANDARD_GRAVITY))

    def solvers(self) -> Any:
        """The run's :class:`~fipyseg.solvers.SolverService` (in the context), the default one without it."""
        service = getattr(self, "context", {}).get("solvers")
        if service is None:
            from ..solvers import default_service

            service = default_service()
        return service

    def gravity_param(self, key: str = "gravity") -> float:
        """The submodel's own ``key`` parameter (m/s^2) if given, else the scene's gravity; stored in ``p``."""
        if self.p.get(key) is None:
            self.p[key] = self.scene_gravity()
        return float(self.p[key])

    def link(self) -> None:
        """Build equations once every submodel has provided its fields."""

    # -- time stepping ------------------------------------------------------------------
    def begin_step(self, t: float, dt: float) -> None:
        """Called before the first sweep of a step (store old values)."""

    def sweep(self, dt: float) -> float:
        """Perform one sweep over time step ``dt`` (s) and return a residual."""
        return 0.0

    def check(self) -> str | None:
        """Return a message if the swept state is unacceptable, else ``None``."""
        return None

    def advance(self, dt: float) -> None:
        """Accept the step of length ``dt`` (s)."""

    def rollback(self) -> None:
        """Reject the step: restore the state saved by :meth:`begin_step`."""

    def max_speed_per_size(self) -> float:
        """max ``|speed|`` / cell size over the mesh (1/s): dt times this is the CFL number."""
        return 0.0

    def target_sweeps(self) -> int | None:
        """The ``time.target_sweeps`` this submodel needs when the scene leaves it unset, or None.

        A submodel whose sweeps converge linearly needs a number of sweeps per
        step that a smaller step hardly lowers; below twice it, the step
        control would shrink dt and never let it grow back.
        """
        return None

    # -- diagnostics and persistence ----------------------------------------------------
    def diagnostics(self) -> dict[str, float]:
        """Scalar quantities for the summary (e.g. conservation errors)."""
        return {}

    def state(self) -> dict[str, np.ndarray]:
        """Arrays that fully describe the submodel state (for checkpoints)."""
        return {}

    def load_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore what :meth:`state` returned."""

    def solver_state(self) -> dict[str, np.ndarray]:
        """Arrays of what the solver carries from sweep to sweep besides :meth:`state` (for checkpoints).

        E.g. the matrix whose LU factors later sweeps reuse and the last
        solution: what a resumed run needs to repeat the uninterrupted one
        to the last bit. Their shapes may change during a run (an entry may be
        absent). A rejected step does not roll them back.
        """
        return {}

    def load_solver_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore what :meth:`solver_state` returned, after :meth:`load_state`.

        Raises ``ValueError`` (or ``KeyError``) for arrays it cannot use.
        """


class DomainModel(Submodel):
    """Role: where the granular material is, the indicator ``phi`` (scene section ``domain``)."""

    role = "domain model"


class FlowModel(Submodel):
    """Role: the bulk velocity and its face fluxes (scene section ``flow``)."""

    role = "flow model"


class EnergyModel(Submodel):
    """Role: the granular temperature ``theta`` (scene section ``energy``)."""

    role = "energy model"


class TransportModel(Submodel):
    """Role: the fines' mass fraction ``omega`` (scene key ``segregation.model``)."""

    role = "transport model"
