"""The ``navier_stokes`` flow submodel: the coupled (u, v, p) solver of MODEL.md eqs. (1)-(2).

:class:`NavierStokes` owns the mesh data (:class:`~.operators.FlowGeometry`,
:class:`~.operators.FlowOperators`), the boundary faces
(:class:`~.boundary.BoundaryFaces`) and the linear solver
(:class:`~.solver.CoupledSolver`); a sweep assembles the system
(:func:`~.assembly.assemble_blocks`) about the last one and solves it. The
numerical method is described in :mod:`fipyseg.physics.flow`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import fipy as fp
import numpy as np
import scipy.sparse as sp

from ...core.fields import FieldRegistry
from ...core.registry import Param
from ...core.submodel import FlowModel
from .assembly import assemble_blocks
from .boundary import (
    BoundaryCondition,
    classify_faces,
    default_conditions,
    outlet_faces,
    wall_friction,
    wall_velocity,
)
from .gradients import TangentialDerivatives, shear_rate, velocity_gradient
from .operators import FlowGeometry, FlowOperators
from .ordering import SystemPattern, coupling_graph
from .outlet import BEVERLOO_C, BEVERLOO_K, OutletDischarge, OutletLaw, outlet_setup
from .solver import CoupledSolver

#: the objects whose attributes read as the model's own (``ns.xc``, ``ns.fb``, ``ns.bv``, ``ns.cell_sum``, ...)
_MESH_DATA = ("geometry", "boundary", "operators")


class NavierStokes(FlowModel, name="navier_stokes"):
    """Coupled velocity-pressure solver of eqs. (1)-(2) with variable rho and eta.

    Parameters
    ----------
    bcs
        Boundary conditions, applied in order over the defaults of the
        boundary names (later entries win on shared faces).
    **params
        See :attr:`params`.

    Notes
    -----
    ``rho`` and ``eta`` are the ``density`` and ``viscosity`` fields if another
    submodel provides them (read from the last sweep, so a rheology that
    depends on ``shear_rate`` may come after this submodel), otherwise the
    constants ``density`` and ``viscosity``; ``phi`` (if provided) sets the
    phase of the walls. Steady states: sweep with ``dt = math.inf`` (no
    transient term) or march in pseudo-time.
    """

    description = "incompressible Stokes / Navier-Stokes, coupled (u, v, p) with Rhie-Chow fluxes"
    provides = ("velocity", "face_velocity", "pressure", "shear_rate")
    nonlinear = True
    params = {
        "inertia": Param(
            False, bool, doc=r"include :math:`\rho\,\mathbf u\cdot\nabla\mathbf u` (``false``: Stokes flow)"
        ),
        "density": Param(
            1.0,
            float,
            0.0,
            None,
            open_low=True,
            unit="kg/m^3",
            doc=r":math:`\rho` where no submodel provides ``density``",
        ),
        "viscosity": Param(
            1.0,
            float,
            0.0,
            None,
            open_low=True,
            unit="Pa s",
            doc=r":math:`\eta` where no submodel provides ``viscosity``",
        ),
        "gravity": Param(
            None,
            float,
            0.0,
            None,
            unit="m/s^2",
            doc=r":math:`|\mathbf g|`, along :math:`-y`; default: the scene's, ``scene.gravity``",
        ),
        "slip_length": Param(
            0.0,
            float,
            0.0,
            None,
            unit="m",
            doc=r"Navier slip length :math:`\lambda` of the ``wall`` boundary (0: no slip)",
        ),
        "air_wall": Param(
            "free_slip",
            str,
            choices=("free_slip", "same"),
            doc=r"``wall`` in air: free slip (the wall friction scaled by :math:`\phi` of the wall cell), or the same "
            "slip length everywhere",
        ),
        "outlet_mode": Param(
            "velocity",
            str,
            choices=lambda: tuple(OutletLaw.registered()),
            doc="the outlet law (``fipyseg.physics.flow.OutletLaw``, a registry a plugin extends) that sets the plug "
            "outflow at the ``outlet``: ``outlet_velocity``, ``outlet_flow_rate``, Beverloo's rate, or a no-slip "
            'wall; ``time.t_end = "auto"`` takes the discharge time from the same law',
        ),
        "outlet_velocity": Param(0.0, float, 0.0, None, unit="m/s", doc="``velocity``: plug outflow speed"),
        "outlet_flow_rate": Param(
            0.0,
            float,
            0.0,
            None,
            unit="m^3/s",
            doc="``flow_rate``: volumetric rate of the real outlet (planar meshes: its plug speed over the planar "
            "width)",
        ),
        "beverloo_c": Param(
            BEVERLOO_C, float, 0.0, None, open_low=True, doc="``beverloo``: Beverloo's discharge coefficient :math:`C`"
        ),
        "beverloo_k": Param(
            BEVERLOO_K, float, 0.0, None, doc="``beverloo``: Beverloo's empty-annulus factor :math:`k`"
        ),
        "particle_diameter": Param(
            None,
            float,
            0.0,
            None,
            open_low=True,
            unit="m",
            doc="``beverloo``: the mean particle diameter :math:`d`; default: the mixture's mean diameter",
        ),
        "bulk_density": Param(
            None,
            float,
            0.0,
            None,
            open_low=True,
            unit="kg/m^3",
            doc=r"``beverloo``: the bulk density :math:`\rho_b`; default: the mixture's ``rho_bulk``",
        ),
        "convection": Param(
            "central", str, choices=("central", "upwind"), doc=r"face value in :math:`\mathbf u\cdot\nabla\mathbf u`"
        ),
        "linearization": Param(
            "newton",
            str,
            choices=("newton", "picard"),
            doc=r"of :math:`\mathbf u\cdot\nabla\mathbf u` about the last sweep",
        ),
        "face_viscosity": Param("harmonic", str, choices=("harmonic", "arithmetic"), doc=r":math:`\eta` at faces"),
        "face_density": Param(
            "profile",
            str,
            choices=("profile", "crossing"),
            doc=r":math:`\rho` at faces in the gravity force: the mean of the level set's profile along the centre "
            r"line (a density blended from :math:`\phi`), or weighted by where the centre line crosses the face",
        ),
        "transpose_form": Param(
            "auto",
            str,
            choices=("auto", "tangential", "gradient"),
            doc=r":math:`\nabla\cdot(\eta\nabla\mathbf u^{\mathsf T})`: vertex tangential derivatives, cell "
            "gradients, or by mesh orthogonality (``auto``)",
        ),
        "force_reconstruction": Param(
            "auto",
            str,
            choices=("auto", "gauss_green", "least_squares"),
            doc="cell force from the face forces: balanced Gauss–Green, least squares, or by mesh orthogonality "
            "(``auto``)",
        ),
        "stabilisation": Param(
            1.0, float, 0.0, None, open_low=True, doc=r"factor on the stabilisation time scale :math:`\tau`"
        ),
        "pressure_stabilisation": Param(
            "rhie_chow",
            str,
            choices=("rhie_chow", "brezzi_pitkaranta"),
            doc=r"the face fluxes' correction: Rhie–Chow, :math:`\tau\,(R_f - f_f\cdot d)`, or Brezzi–Pitkäranta, "
            r":math:`\tau R_f` (:doc:`theory`)",
        ),
        "linear_solver": Param(
            "auto",
            str,
            choices=("auto", "pardiso", "superlu", "petsc", "mumps"),
            doc='sparse LU of the coupled system: the run\'s direct solver (``"auto"``, ``solver.direct``), or a '
            'backend of :mod:`fipyseg.solvers` for the flow alone; ``"mumps"`` is PETSc\'s MUMPS. A backend that is '
            "not installed is refused (:doc:`howto`, *Linear solvers*)",
        ),
        "lu_ordering": Param(
            "nested_dissection",
            str,
            choices=("nested_dissection", "MMD_AT_PLUS_A", "COLAMD", "MMD_ATA", "NATURAL"),
            doc="fill-reducing ordering of the sparse LU: geometric nested dissection, or one of SuperLU's (with "
            "PARDISO and PETSc, the SuperLU orderings let them choose their own)",
        ),
        "lu_reuse": Param(
            True,
            bool,
            doc="precondition GMRES with the last LU factors; factorise afresh when it needs more than 8 iterations "
            "(PARDISO, PETSc: 4; at most 30 iterations, PARDISO, PETSc: 12)",
        ),
        "linear_tolerance": Param(
            1e-13,
            float,
            0.0,
            1e-6,
            open_low=True,
            doc="max-norm residual of a reused-LU solve, relative to the right-hand side",
        ),
        "velocity_scale": Param(
            1e-6, float, 0.0, None, open_low=True, unit="m/s", doc="floor of the velocity scale of the sweep residual"
        ),
        "tolerance": Param(
            1e-8,
            float,
            0.0,
            1.0,
            open_low=True,
            doc=r"sweep tolerance on :math:`\max|\Delta\mathbf u|/\max|\mathbf u|`",
        ),
        "cfl_weight": Param(
            1.0,
            float,
            0.0,
            1.0,
            doc="weight of the flow's :math:`|u_n|`/(centre distance) in the step's CFL rate (0: the implicit flow "
            "does not limit the step)",
        ),
    }

    def __init__(self, *, bcs: Sequence[BoundaryCondition] = (), **params: Any) -> None:
        full = self.resolve_params(params, "flow")
        super().__init__(**full)
        self.bcs = list(bcs)
        self.last_solve_time = 0.0
        self.last_assembly_time = 0.0
        self.solver = CoupledSolver(self.p)

    # -- set-up -------------------------------------------------------------------------
    def setup(self, mesh: Any, fields: FieldRegistry, context: dict[str, Any]) -> None:
        super().setup(mesh, fields, context)
        self.gravity_param()
        m = mesh.mesh
        self.axisymmetric = bool(getattr(mesh, "axisymmetric", False))
        self.mixture = context.get("mixture") if context else None
        geo = self.geometry = FlowGeometry(m, self.axisymmetric, self.p["transpose_form"])
        self.coupling = coupling_graph(m)  # cells that may couple in the system
        outlet_mask = outlet_faces(geo, mesh)
        self._outlet = outlet_setup(geo, mesh, outlet_mask, self.p, self.mixture)
        defaults = default_conditions(
            mesh, self.p["slip_length"], self.p["air_wall"] == "free_slip", self._outlet.velocity
        )
        faces = self.boundary = classify_faces(geo, mesh, defaults + self.bcs, outlet_mask)
        self.operators = FlowOperators(geo, faces.bp, faces.bv, self.p["force_reconstruction"])
        self.derivatives = TangentialDerivatives(geo, faces) if geo.use_vertices else None
        self.solver.setup(self.coupling, geo.xc, context.get("solvers") if context else None)
        nc, nf = geo.n_cells, geo.n_faces
        self.velocity = fp.CellVariable(mesh=m, name="velocity", rank=1, value=np.zeros((2, nc)))
        self.face_velocity = fp.FaceVariable(mesh=m, name="face_velocity", rank=1, value=np.zeros((2, nf)))
        self.pressure = fp.CellVariable(mesh=m, name="pressure", value=0.0)
        self.shear_rate = fp.CellVariable(mesh=m, name="shear_rate", value=0.0)
        self.flux = np.zeros(nf)  # volumetric face flux along FiPy's face normal (m^2/s or m^3/s/rad)
        for name in self.provides:
            fields.provide(name, getattr(self, name), self.name)
        self._old: dict[str, np.ndarray] = self.state()
        self._saved: dict[str, np.ndarray] = self.state()
        self.density_field = None
        self.density_law = None
        self.viscosity_field = None
        self.phi_field = None

    def link(self) -> None:
        f = self.fields
        self.density_field = f["density"] if "density" in f else None
        self.density_law = f.law("density") if "density" in f else None
        self.viscosity_field = f["viscosity"] if "viscosity" in f else None
        self.phi_field = f["phi"] if "phi" in f else None

    def __getattr__(self, name: str) -> Any:
        """The mesh data read as attributes of the model: ``ns.xc``, ``ns.fb``, ``ns.bv``, ``ns.cell_sum``, ...

        Looked up (only when the model has no attribute of that name) in its
        :class:`~.operators.FlowGeometry`, :class:`~.boundary.BoundaryFaces`
        and :class:`~.operators.FlowOperators`, in that order.
        """
        if not name.startswith("__"):
            for holder in _MESH_DATA:
                data = self.__dict__.get(holder)
                if data is not None and hasattr(data, name):
                    return getattr(data, name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    # -- the linear solver's state, read (and some of it set) through the model -----------
    @property
    def backend(self) -> str:
        """The direct solver that factorises the coupled system (a name of :mod:`fipyseg.solvers`)."""
        return self.solver.backend

    @property
    def factorisations(self) -> int:
        """LU factorisations so far."""
        return self.solver.factorisations

    @property
    def last_lu_time(self) -> float:
        """Wall-clock time (s) of the last sweep's factorisation (0 if the factors were reused)."""
        return self.solver.last_lu_time

    @property
    def last_linear_iterations(self) -> int:
        """GMRES iterations of the last sweep's solve."""
        return self.solver.last_linear_iterations

    # the factors, the last solution and the unknown order under the model's former names (the bench
    # scripts reset or share them between runs)
    @property
    def _lu(self) -> Any:
        return self.solver.lu

    @_lu.setter
    def _lu(self, value: Any) -> None:
        self.solver.lu = value

    @property
    def _last_x(self) -> np.ndarray | None:
        return self.solver.last_x

    @_last_x.setter
    def _last_x(self, value: np.ndarray | None) -> None:
        self.solver.last_x = value

    @property
    def _ordering(self) -> np.ndarray | None:
        return self.solver.ordering

    @_ordering.setter
    def _ordering(self, value: np.ndarray | None) -> None:
        self.solver.ordering = value

    @property
    def _pattern(self) -> SystemPattern | None:
        return self.solver.pattern

    # -- outlet ----------------------------------------------------------------------------
    def outlet_discharge(self) -> OutletDischarge:
        """The imposed outlet plug velocity (m/s) and volumetric rate (m^3/s), see :class:`OutletDischarge`."""
        return self._outlet

    # -- properties ---------------------------------------------------------------------
    def properties(self) -> tuple[np.ndarray, np.ndarray]:
        """Cell density (kg/m^3) and viscosity (Pa s) used by the next sweep."""
        nc = self.geometry.n_cells
        rho = (
            np.asarray(self.density_field.value, dtype=float)
            if self.density_field is not None
            else np.full(nc, self.p["density"])
        )
        eta = (
            np.asarray(self.viscosity_field.value, dtype=float)
            if self.viscosity_field is not None
            else np.full(nc, self.p["viscosity"])
        )
        return rho, eta

    def wall_friction(self) -> np.ndarray:
        """Friction factor ``g = d_n / (lambda + d_n)`` of every velocity face (-), times ``phi`` on phase walls.

        1 is no slip, 0 free slip; the tangential wall conductance is
        ``eta A g / d_n``. ``phi`` (clipped to [0, 1]) is the wall cell's value
        of the ``phi`` field, when there is one.
        """
        return wall_friction(self.geometry, self.boundary, self.phi_field)

    # -- cell gradient of the velocity --------------------------------------------------
    def wall_velocity(self, u: np.ndarray) -> np.ndarray:
        """Velocity (2, n_boundary_faces) on the velocity faces implied by the BCs and cell values ``u``."""
        return wall_velocity(self.geometry, self.boundary, self.wall_friction(), u)

    def velocity_gradient(self, u: np.ndarray) -> np.ndarray:
        """Cell gradient ``G[i, k] = du_i/dx_k`` (2, 2, n_cells) (1/s), least squares, BC values at walls."""
        return velocity_gradient(self.geometry, self.operators, self.boundary, self.wall_friction(), u)

    def compute_shear_rate(self, u: np.ndarray) -> np.ndarray:
        """``|gamma_dot| = sqrt(2 D:D)`` (1/s) at cells; axisymmetric adds the hoop strain u_r / r."""
        return shear_rate(self.velocity_gradient(u), u, self.geometry.xc[0], self.axisymmetric)

    # -- the coupled system -------------------------------------------------------------
    def _assemble(self, dt: float, rho: np.ndarray, eta: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray, dict]:
        """The coupled system ``matrix @ [u, v, p] = rhs`` of one sweep and the face-flux operators."""
        blocks, rhs, parts = self._assemble_blocks(dt, rho, eta)
        return sp.bmat(blocks, format="csr"), rhs, parts

    def _assemble_blocks(self, dt: float, rho: np.ndarray, eta: np.ndarray) -> tuple[list, np.ndarray, dict]:
        """The 3 x 3 blocks, the right-hand side and the face-flux operators (:func:`~.assembly.assemble_blocks`)."""
        return assemble_blocks(
            self.geometry,
            self.operators,
            self.boundary,
            self.derivatives,
            self.p,
            dt=dt,
            rho=rho,
            eta=eta,
            u_lag=np.asarray(self.velocity.value, dtype=float),
            last_flux=self.flux,
            old=self._old,
            friction=self.wall_friction(),
            density_law=self.density_law,
            phi_field=self.phi_field,
        )

    def residual(self, velocity: np.ndarray, pressure: np.ndarray, dt: float = math.inf) -> np.ndarray:
        """Residual of the discrete eqs. (2) and (1) for a trial state, linearised about the current one.

        Parameters
        ----------
        velocity
            Trial cell velocity, shape (2, n_cells) (m/s).
        pressure
            Trial cell pressure (Pa).
        dt
            Time step (s); ``math.inf`` for the steady equations.

        Returns
        -------
        Array (3, n_cells): x and y momentum (N, per radian axisymmetric), written as
        ``transient + inertia - viscous + pressure - body force``, and the net outward
        volumetric flux (m^2/s or m^3/s per radian).
        """
        matrix, rhs, _ = self._assemble(dt, *self.properties())
        x = np.r_[np.asarray(velocity, dtype=float).ravel(), np.asarray(pressure, dtype=float)]
        return (matrix @ x - rhs).reshape(3, self.geometry.n_cells)

    def _solve(self, blocks: list, rhs: np.ndarray) -> np.ndarray:
        """Solve the coupled system of the 3 x 3 ``blocks`` for ``rhs`` (see :meth:`~.solver.CoupledSolver.solve`)."""
        return self.solver.solve(blocks, rhs)

    # -- time stepping ------------------------------------------------------------------
    def begin_step(self, t: float, dt: float) -> None:
        self._old = self.state()

    def sweep(self, dt: float) -> float:
        """Assemble and solve eqs. (1)-(2) once about the last sweep; return max|du| / max|u| (-)."""
        rho, eta = self.properties()
        start = time.perf_counter()
        blocks, rhs, parts = self._assemble_blocks(dt, rho, eta)
        self.last_assembly_time = time.perf_counter() - start
        try:
            x = self._solve(blocks, rhs)
        except RuntimeError:  # singular factor: report a failed sweep, the manager rolls back
            return math.inf
        if not np.all(np.isfinite(x)):
            return math.inf
        self.last_solve_time = time.perf_counter() - start
        nc = self.geometry.n_cells
        u_new = np.array([x[:nc], x[nc : 2 * nc]])
        p_new = x[2 * nc :]
        fu, fv, fp_, f0 = parts["flux"]
        flux = fu @ u_new[0] + fv @ u_new[1] + fp_ @ p_new + f0
        u_prev = np.array(self.velocity.value, dtype=float)  # a copy: setValue writes in place
        self._set(u_new, p_new, flux)
        scale = max(float(np.abs(u_new).max()), self.p["velocity_scale"])
        return float(np.abs(u_new - u_prev).max() / scale)

    def _set(self, u: np.ndarray, p: np.ndarray, flux: np.ndarray) -> None:
        self.velocity.setValue(u)
        self.pressure.setValue(p)
        self.flux = np.array(flux, dtype=float)
        geo = self.geometry
        un = np.divide(self.flux, geo.area, out=np.zeros_like(self.flux), where=geo.area > 0)
        self.face_velocity.setValue(un * geo.normal)
        self.shear_rate.setValue(self.compute_shear_rate(u))

    def check(self) -> str | None:
        if not (np.all(np.isfinite(self.velocity.value)) and np.all(np.isfinite(self.pressure.value))):
            return "velocity or pressure is not finite"
        return None

    def rollback(self) -> None:
        self.load_state(self._old)

    def max_speed_per_size(self) -> float:
        """``cfl_weight`` times max over faces of ``|u . n|`` / (centre distance; twice it on the boundary) (1/s)."""
        if self.p["cfl_weight"] == 0.0:
            return 0.0
        geo = self.geometry
        un = np.divide(np.abs(self.flux), geo.area, out=np.zeros_like(self.flux), where=geo.area > 0)
        size = np.zeros(geo.n_faces)
        size[geo.fi], size[geo.fb] = geo.dist_int, 2.0 * geo.dist_bnd
        return self.p["cfl_weight"] * float(np.max(un / size))

    # -- diagnostics and persistence ----------------------------------------------------
    def divergence(self) -> np.ndarray:
        """Net outward volumetric flux of every cell (m^2/s planar, m^3/s per radian axisymmetric)."""
        geo = self.geometry
        net = np.zeros(geo.n_cells)
        np.add.at(net, geo.c0, self.flux[geo.fi])
        np.add.at(net, geo.c1, -self.flux[geo.fi])
        np.add.at(net, geo.cb, self.flux[geo.fb])
        return net

    def diagnostics(self) -> dict[str, float]:
        total = float(np.abs(self.flux).sum())
        return {
            "flow_max_speed": float(np.sqrt((np.asarray(self.velocity.value) ** 2).sum(axis=0)).max()),
            "flow_divergence_relative": float(np.abs(self.divergence()).max() / total) if total > 0 else 0.0,
        }

    def state(self) -> dict[str, np.ndarray]:
        return {
            "velocity": np.array(self.velocity.value, dtype=float),
            "pressure": np.array(self.pressure.value, dtype=float),
            "flux": np.array(self.flux, dtype=float),
        }

    def load_state(self, state: dict[str, np.ndarray]) -> None:
        self._set(np.asarray(state["velocity"]), np.asarray(state["pressure"]), np.asarray(state["flux"]))

    def solver_state(self) -> dict[str, np.ndarray]:
        """The reuse counters, the last solution and, while its factors are reused, the matrix last factorised.

        With the cell graph of the matrix pattern (:class:`SystemPattern`, which
        may have grown), so that :meth:`load_solver_state` factorises the same
        matrix in the same pattern: the next sweeps then solve as they would
        have without the checkpoint (:meth:`~.solver.CoupledSolver.state`).
        """
        return self.solver.state()

    def load_solver_state(self, state: dict[str, np.ndarray]) -> None:
        self.solver.load_state(state)
