"""Free surface by a conservative level set (MODEL.md §1; Olsson & Kreiss 2005).

The indicator phi (0 = air, 1 = granular) obeys

    d(phi)/dt + div(u phi) = 0                                    (advection)
    d(phi)/dtau + div(phi (1 - phi) n_hat) = div(eps grad phi)    (re-initialisation)

with n_hat = grad(phi)/|grad(phi)| and eps = ``epsilon_factor`` times the local
cell size h (m; h is the mean planar edge length of a cell). Both are in
divergence form, so both conserve the sum of phi V up to what crosses the
boundary.

Discretisation (finite volumes on any FiPy mesh, unstructured triangles
included):

- advection: explicit two-stage SSP Runge-Kutta (Heun). Every stage is one
  flux-corrected-transport (FCT, Zalesak 1979) step: the low-order part is
  FiPy's ``ExplicitUpwindConvectionTerm`` on the interior faces, the
  high-order flux uses the linear upwind reconstruction
  ``phi_up + grad(phi)_up . (x_f - x_up)``, and the antidiffusive difference
  is limited (Zalesak's limiter, with the local min/max of the old and the
  low-order solution, clipped to [0, 1]) and enters the FiPy equation as the
  divergence of a face flux. The stage being explicit, its FiPy equation is
  a diagonal system; it is evaluated directly, ``phi - dt div(F) / V`` with
  the same face fluxes F (``fipy_terms = True`` solves the FiPy equation
  instead; both agree to round-off). Boundary faces carry outflow of the cell value
  and inflow of ``inflow_phi``; both are counted in a ledger. Each stage is
  bounded for Courant number ``dt * (outflow of a cell / its volume) <= 1``, so phi stays
  in [0, 1] (Heun's average is a convex combination). With
  ``advection_substeps = n > 1`` a step is advected in as many equal
  sub-steps as keep each at ``substep_courant``, all with the step's
  velocity; ``max_speed_per_size`` is then the Courant rate over n, so that
  a step at a CFL number up to ``substep_courant`` takes at most n of them
  and the level set no longer sets the step on its own.
- re-initialisation: every ``reinit_every`` physical steps,
  ``reinit_steps`` implicit pseudo-time steps of length
  ``reinit_dtau_factor * h_min`` (pseudo-time in m: the compressive
  "velocity" is 1), skipped while the Courant numbers summed since the
  last one stay below ``reinit_min_motion`` (nothing has moved: the
  re-initialisation would only act on the discrete profile's own error,
  about 1e-2 in phi on triangles, and set a bed at rest in motion). The
  compressive flux is the two-point flux
  ``|n_hat . n_f| A phi_from (1 - phi_to)`` from the cell n_hat points away
  from to the one it points to (monotone, vanishes at phi = 0 and 1); n_hat
  is frozen at the start of each re-initialisation (Olsson, Kreiss & Zahedi
  2007) from the face gradient of phi (``reinit_normal = "phi"``) or of
  the mapped distance ``eps ln(phi / (1 - phi))`` (``"distance"``): FiPy's
  ``faceGrad`` formula, with the cell gradient in the (r, z) plane on
  axisymmetric meshes (:func:`~fipyseg.geometry.mesh.face_gradient_operator`). Each
  pseudo-step is solved by Newton's method (``reinit_iterations``): the
  linearisation ``(1 - b*) a - a* b + a* b*`` of ``a (1 - b)`` is two FiPy
  ``UpwindConvectionTerm`` (one carrying phi_from forward, one phi_to
  back, both upwind: an M-matrix) plus the divergence of an explicit face
  flux, with ``TransientTerm`` and ``DiffusionTerm`` (solved with both
  upwind parts and the diffusion as one
  :class:`~fipyseg.physics.face_flux.FaceFluxTerm`, and the transient term
  and the explicit divergence as one
  :class:`~fipyseg.physics.face_flux.CellCoefficientTerm`, assembled
  together as one :class:`~fipyseg.physics.face_flux.TwoPointTerm`;
  ``fipy_terms = True`` uses FiPy's own terms, the same result to
  round-off). The converged
  nonlinear step is monotone, with 0 and 1 as solutions, so phi stays in
  [0, 1] (the former linearisation, upwind in phi_from with the lagged
  speed 1 - phi_to, kept only phi >= 0: it overshot 1 by 1e-4 in the
  single vortex, and beyond the bound at eps = 0.35 h). No flux crosses the
  boundary, so the re-initialisation conserves the sum of phi V.
- fitted diffusion (``reinit_diffusion = "fitted"``, the default): the
  upwind compressive flux balances a plain diffusion eps (phi_to -
  phi_from) / d only for a profile of width h / ln(1 + h / eps), about
  twice eps at eps = h/2, so re-initialisation would widen the initial
  profile. The diffusion coefficient of each face is therefore
  ``eps x / (exp(x) - 1)`` with ``x = s d / eps`` (d the distance between
  the cell centres; Scharfetter-Gummel / Il'in exponential fitting): the
  profile ``(1 - tanh(dist / (2 eps))) / 2`` is then a discrete steady state
  across every face (exact in 1D), and for x -> 0 (faces along the
  interface) the coefficient is eps. ``"plain"`` keeps eps on every face.

Every sweep also records the ``phase_flux`` field: the face fluxes of phi
it applied over the step, as a rate (advection: the mean of the two Heun
stages; re-initialisation: the flux of each pseudo-step at its solution,
times dtau / dt), so that ``phi_new V = phi_old V - dt sum_f phase_flux``
holds exactly, face by face. The fines transport carries the fines with
these fluxes: exactly the granular material the level set moves.

``sweep`` always restarts from ``phi.old``, so repeated sweeps of a step
(driven by other, nonlinear submodels) give the same phi.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import fipy as fp
import numpy as np

from ..core.fields import FieldRegistry
from ..core.registry import Param
from ..core.submodel import DomainModel, fraction_bounds_problem
from ..geometry.mesh import face_cells, face_gradient_operator, gauss_gradient_operator
from ..solvers.krylov import LINEAR_SOLVER_PARAM
from .domain import DENSITY_PARAMS, BlendedDensity, check_density_pair
from .face_flux import CellCoefficientTerm, FaceFluxTerm, TwoPointTerm

#: initial interfaces a scene can name (``domain.initial_shape``)
INITIAL_SHAPES = ("flat", "disk", "slotted_disk")


def disk_distance(x: np.ndarray, y: np.ndarray, center: tuple[float, float], radius: float) -> np.ndarray:
    """Signed distance (m) to the circle of ``radius`` (m) about ``center`` (m), positive outside."""
    return np.hypot(np.asarray(x) - center[0], np.asarray(y) - center[1]) - radius


def slotted_disk_distance(
    x: np.ndarray,
    y: np.ndarray,
    center: tuple[float, float],
    radius: float,
    slot_width: float,
    slot_length: float,
) -> np.ndarray:
    """Signed distance (m) to Zalesak's slotted disk, positive outside (approximate near the slot corners).

    The slot, ``slot_width`` wide (m) and centred on the vertical through the
    centre, is cut from the bottom of the disk up to ``slot_length`` (m)
    above it (Zalesak 1979: radius 15, slot 5 x 25 on a 100 x 100 square).
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    disk = disk_distance(x, y, center, radius)
    bottom = center[1] - radius - slot_width  # below the disk, so that the slot opens cleanly
    top = center[1] - radius + slot_length
    qx = np.abs(x - center[0]) - 0.5 * slot_width
    qy = np.abs(y - 0.5 * (bottom + top)) - 0.5 * (top - bottom)
    box = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0)) + np.minimum(np.maximum(qx, qy), 0.0)
    return np.maximum(disk, -box)


def cell_sizes(mesh: fp.meshes.mesh.Mesh) -> np.ndarray:
    """Mean planar edge length of every cell (m), from the vertex coordinates.

    Independent of the axisymmetric r-scaling of face areas.
    """
    verts = np.asarray(mesh.vertexCoords)
    fv = mesh.faceVertexIDs
    fv = np.asarray(fv.filled(0) if np.ma.isMaskedArray(fv) else fv)
    length = np.hypot(*(verts[:, fv[1]] - verts[:, fv[0]]))
    cf = mesh.cellFaceIDs
    mask = np.ma.getmaskarray(cf)
    ids = np.asarray(cf.filled(0) if np.ma.isMaskedArray(cf) else cf)
    per = np.where(mask, 0.0, length[ids])
    return per.sum(axis=0) / (~mask).sum(axis=0)


class ConservativeLevelSet(DomainModel, name="conservative_level_set"):
    """Moving free surface: conservative level set with FCT advection and re-initialisation.

    The initial interface is ``initial_shape``: ``"flat"`` (phi = 1 below
    ``fill_height``, m; everywhere without it), ``"disk"`` or
    ``"slotted_disk"`` (``shape_center_x``, ``shape_center_y``,
    ``shape_radius``, ``slot_width``, ``slot_length``, all m; the defaults
    are the benchmark's on the unit square). With ``granular_density`` and
    ``air_density`` (kg/m^3) it also provides the blended ``density``
    ``rho_a + (rho_g - rho_a) phi`` of eq. (3), kept equal to that of the
    current phi.

    Parameters
    ----------
    initial_distance
        Optional callable ``d(x, y)`` (m), the signed distance to the initial
        interface, positive in air; overrides ``initial_shape``.
        The initial phi is ``(1 - tanh(d / (2 eps))) / 2``, the equilibrium
        profile of the re-initialisation.
    """

    description = "moving free surface: conservative level set (Olsson & Kreiss 2005), FCT advection"
    requires = ("face_velocity",)
    provides = ("phi", "phase_flux")
    stage = 1
    params = {
        "fill_height": Param(
            None,
            float,
            unit="m",
            doc=r"``flat``: the initial interface height, :math:`\phi = 1` below; default: the whole domain",
        ),
        "initial_shape": Param(
            "flat",
            str,
            choices=INITIAL_SHAPES,
            doc="initial interface: flat at ``fill_height``, a disk, Zalesak's slotted disk",
        ),
        "shape_center_x": Param(0.5, float, unit="m", doc="``disk``, ``slotted_disk``: centre, :math:`x`"),
        "shape_center_y": Param(0.75, float, unit="m", doc="``disk``, ``slotted_disk``: centre, :math:`y`"),
        "shape_radius": Param(
            0.15, float, 0.0, None, open_low=True, unit="m", doc="``disk``, ``slotted_disk``: radius"
        ),
        "slot_width": Param(
            0.05,
            float,
            0.0,
            None,
            open_low=True,
            unit="m",
            doc="``slotted_disk``: width of the slot, cut from the bottom of the disk",
        ),
        "slot_length": Param(
            0.25,
            float,
            0.0,
            None,
            open_low=True,
            unit="m",
            doc="``slotted_disk``: length of the slot, from the bottom of the disk",
        ),
        "epsilon_factor": Param(
            0.5,
            float,
            0.0,
            10.0,
            open_low=True,
            doc=r"interface thickness :math:`\varepsilon` = factor × h, the mean edge length of each cell",
        ),
        "interface_width": Param(
            None,
            float,
            0.0,
            None,
            open_low=True,
            unit="m",
            doc=r":math:`\varepsilon` in metres on every cell, the same on every mesh (replaces ``epsilon_factor`` × "
            "h; for mesh studies: :doc:`verification`, *Convergence of whole discharges*); default: none, "
            "``epsilon_factor`` × h",
        ),
        "reinit_steps": Param(2, int, 0, 1000, doc="pseudo-time steps per re-initialisation (0: none)"),
        "reinit_every": Param(10, int, 1, 100000, doc="re-initialise every this many time steps"),
        "reinit_min_motion": Param(
            1e-8,
            float,
            0.0,
            1.0,
            doc="skip a due re-initialisation while the Courant numbers summed since the last stay below this "
            "(nothing has moved)",
        ),
        "linear_solver": LINEAR_SOLVER_PARAM,
        "reinit_dtau_factor": Param(
            0.5, float, 0.0, 100.0, open_low=True, doc="pseudo-time step = factor × smallest h (m)"
        ),
        "reinit_diffusion": Param(
            "fitted",
            str,
            choices=("fitted", "plain"),
            doc="``fitted``: the diffusion coefficient of each face is fitted so that the initial profile is a "
            r"discrete steady state (:doc:`verification`); ``plain``: :math:`\varepsilon` on every face",
        ),
        "reinit_normal": Param(
            "phi",
            str,
            choices=("phi", "distance"),
            doc=r"normal from :math:`\nabla\phi` or from the mapped distance :math:`\varepsilon\ln(\phi/(1-\phi))`",
        ),
        "reinit_iterations": Param(
            4, int, 1, 100, doc="Newton iterations of the compressive flux per pseudo-step (1: linearised once)"
        ),
        "inflow_phi": Param(0.0, float, 0.0, 1.0, doc=r":math:`\phi` of what enters through the boundary"),
        "bounds_tolerance": Param(
            1e-6,
            float,
            0.0,
            1.0,
            doc=r"allowed excursion of :math:`\phi` outside [0, 1] (a step beyond it is rejected)",
        ),
        "high_order": Param(True, bool, doc="FCT correction on (``false``: plain upwind)"),
        "advection_substeps": Param(
            1,
            int,
            1,
            64,
            doc="most explicit sub-steps of the advection in one step; with n > 1 the level set's CFL rate is "
            "divided by n, and a step is advected in as many sub-steps as keep each at ``substep_courant`` (1: none)",
        ),
        "substep_courant": Param(
            0.9,
            float,
            0.0,
            1.0,
            open_low=True,
            doc="Courant number of one advection sub-step (``advection_substeps`` > 1)",
        ),
        **DENSITY_PARAMS,
    }

    def __init__(self, *, initial_distance: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None, **params):
        super().__init__(**self.resolve_params(params, "domain"))
        self.initial_distance = initial_distance
        self.density = BlendedDensity.from_params(self.p)
        if self.density is not None:
            self.provides = ("phi", "phase_flux", "density")

    @classmethod
    def resolve_params(cls, given: dict[str, Any] | None, field: str) -> dict[str, Any]:
        """Validate the parameters (see :meth:`Registered.resolve_params`), densities given in pairs."""
        return check_density_pair(super().resolve_params(given, field), field)

    def initial_signed_distance(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Signed distance (m) to the initial interface at points (m), positive in air."""
        p = self.p
        if self.initial_distance is not None:
            return np.asarray(self.initial_distance(x, y), dtype=float)
        center = (p["shape_center_x"], p["shape_center_y"])
        if p["initial_shape"] == "disk":
            return disk_distance(x, y, center, p["shape_radius"])
        if p["initial_shape"] == "slotted_disk":
            return slotted_disk_distance(x, y, center, p["shape_radius"], p["slot_width"], p["slot_length"])
        if p["fill_height"] is not None:
            return np.asarray(y, dtype=float) - p["fill_height"]
        return np.full(np.shape(y), -np.inf)

    # -- set-up -------------------------------------------------------------------------
    def setup(self, mesh: Any, fields: FieldRegistry, context: dict[str, Any]) -> None:
        super().setup(mesh, fields, context)
        m = mesh.mesh
        fc = face_cells(m)
        self._interior, self._id0, self._id1 = fc.interior, fc.id0, fc.id1
        self._normals, self._area, self._volume = fc.normals, fc.area, fc.volume
        self._xf = np.asarray(m.faceCenters.value)
        self._xc = np.asarray(m.cellCenters.value)
        # cell and face gradients in the plane of the mesh (on axisymmetric meshes FiPy's own carry a
        # spurious phi / r in the radial part, see gauss_gradient_operator)
        self._grad_op = gauss_gradient_operator(m)
        self._face_grad_op = face_gradient_operator(m, self._grad_op)
        self.h = cell_sizes(m)
        # m, per cell: tied to the mesh (the interface is a few cells wide on every mesh), or a width in metres
        # that a mesh refinement resolves better instead of narrowing (docs/verification.rst, discharge convergence)
        width = self.p["interface_width"]
        self.epsilon = np.full_like(self.h, width) if width is not None else self.p["epsilon_factor"] * self.h

        self.phi_initial = self.profile(self.initial_signed_distance(*self._xc))
        self.phi = fp.CellVariable(mesh=m, name="phi", value=self.phi_initial, hasOld=True)
        fields.provide("phi", self.phi, self.name)
        self.phase_flux = fp.FaceVariable(mesh=m, name="phase_flux", value=0.0)
        fields.provide("phase_flux", self.phase_flux, self.name)
        self._step_flux = np.zeros(m.numberOfFaces)
        if self.density is not None:
            self.density.provide(self.phi, fields, self.name)

        # work variables of the FiPy equations. fipy_terms = False (default): the explicit advection
        # stage self._advect is evaluated directly (the same update, without a diagonal solve) and the
        # re-initialisation's upwind fluxes are one FaceFluxTerm; True: FiPy's own terms
        # (tests/physics/test_level_set.py checks that both agree to round-off). Either way the
        # gradients are the sparse operators above
        self.fipy_terms = False
        self._stage = fp.CellVariable(mesh=m, name="phi_stage", value=self.phi.value, hasOld=True)
        self._u_inner = fp.FaceVariable(mesh=m, rank=1, value=np.zeros((2, m.numberOfFaces)))
        self._extra_flux = fp.FaceVariable(mesh=m, rank=1, value=np.zeros((2, m.numberOfFaces)))
        self._advect = (
            fp.TransientTerm(var=self._stage)
            + fp.ExplicitUpwindConvectionTerm(coeff=self._u_inner, var=self._stage)
            + self._extra_flux.divergence
            == 0.0
        )
        # re-initialisation, Newton-linearised compressive flux (see reinitialise)
        self._compress_from = fp.FaceVariable(mesh=m, rank=1, value=np.zeros((2, m.numberOfFaces)))
        self._compress_to = fp.FaceVariable(mesh=m, rank=1, value=np.zeros((2, m.numberOfFaces)))
        self._compress_rest = fp.FaceVariable(mesh=m, rank=1, value=np.zeros((2, m.numberOfFaces)))
        # face eps (m); also on boundary faces, where no diffusive flux passes (FiPy's natural condition) but a
        # zero would make FiPy's convection weights 0/0
        self._eps_f = 0.5 * (self.epsilon[self._id0] + self.epsilon[self._id1])
        self._dist = np.asarray(m._cellDistances)
        self._eps_face = fp.FaceVariable(mesh=m, value=self._eps_f)
        forward = fp.UpwindConvectionTerm(coeff=self._compress_from, var=self._stage)
        back = fp.UpwindConvectionTerm(coeff=self._compress_to, var=self._stage)
        compress = forward + back + self._compress_rest.divergence
        self._reinit_fipy = fp.TransientTerm(var=self._stage) + compress == fp.DiffusionTerm(
            coeff=self._eps_face, var=self._stage
        )
        # the same equation with both upwind parts and the diffusion as one FaceFluxTerm, and the
        # transient term and the explicit part's divergence (evaluated in NumPy) as one cell term
        self._compress_term = FaceFluxTerm(m.numberOfFaces, var=self._stage)
        self._reinit_cells = CellCoefficientTerm(m.numberOfCells, var=self._stage)
        self._reinit_cells.transient[:] = 1.0
        self._reinit_cells.transient_old[:] = 1.0
        self._reinit = TwoPointTerm(self._reinit_cells, self._compress_term, var=self._stage)
        self.dtau = self.p["reinit_dtau_factor"] * float(self.h.min())
        self._solver = self.solvers().transport_solver(self.p["linear_solver"])

        self.initial_volume = self.volume()
        self.outflow = 0.0  # sum of phi V that left through the boundary
        self.inflow = 0.0  # ... and that entered
        self._step_out = 0.0
        self._step_in = 0.0
        self.steps = 0
        self.limiter_mean = 1.0
        self.newton_iterations_max = 0  # most Newton iterations a re-initialisation pseudo-step took
        self.last_substeps = 1  # advection sub-steps of the last sweep
        # Courant numbers summed over the accepted steps since the last re-initialisation (a measure, in
        # cells, of how far advection has moved the profile)
        self.motion = 0.0
        self._step_reinit = False
        self.reinit_skipped = 0  # due re-initialisations skipped because nothing had moved
        self.phi_min_run = float(self.phi_initial.min())  # extremes over every accepted step
        self.phi_max_run = float(self.phi_initial.max())

    def profile(self, d: np.ndarray) -> np.ndarray:
        """The equilibrium profile ``(1 - tanh(d / (2 eps))) / 2`` of a signed distance d (m)."""
        with np.errstate(invalid="ignore"):
            return 0.5 * (1.0 - np.tanh(np.asarray(d) / (2.0 * self.epsilon)))

    def link(self) -> None:
        self.face_velocity = self.fields["face_velocity"]

    # -- fluxes -------------------------------------------------------------------------
    def face_flux(self) -> np.ndarray:
        """Volumetric flux through every face along FiPy's face normal (m^3/s, FiPy measure)."""
        return (np.asarray(self.face_velocity.value) * self._normals).sum(axis=0) * self._area

    def _gradient(self, values: np.ndarray) -> np.ndarray:
        """Cell gradient of ``values`` (1/m), :func:`~fipyseg.geometry.mesh.gauss_gradient_operator`."""
        return np.vstack([self._grad_op[0] @ values, self._grad_op[1] @ values])

    def _fct_stage(self, start: np.ndarray, flux: np.ndarray, dt: float) -> tuple[np.ndarray, float, float]:
        """One forward-Euler FCT step from ``start``; returns (phi, outflow, inflow) (flows in phi V)."""
        i0, i1, inner = self._id0, self._id1, self._interior
        vol = self._volume
        ext = ~inner
        out = ext & (flux > 0.0)
        inn = ext & (flux < 0.0)
        bflux = np.zeros_like(flux)  # boundary flux of phi, outward positive (per unit time)
        bflux[out] = flux[out] * start[i0[out]]
        bflux[inn] = flux[inn] * self.p["inflow_phi"]

        # low-order (upwind) solution, for the limiter bounds
        up = np.where(flux >= 0.0, start[i0], start[i1])
        f_low = np.where(inner, flux * up, bflux)
        div_low = np.zeros_like(start)
        np.add.at(div_low, i0, f_low)
        np.add.at(div_low, i1[inner], -f_low[inner])
        low = start - dt * div_low / vol

        anti = np.zeros_like(flux)
        if self.p["high_order"]:
            grad = self._gradient(start)
            upc = np.where(flux >= 0.0, i0, i1)
            high = up + np.einsum("ij,ij->j", grad[:, upc], self._xf - self._xc[:, upc])
            anti = np.where(inner, flux * (high - up), 0.0)
            # prelimiting (Zalesak): cancel a correction that runs down the low-order gradient
            anti = np.where(anti * (low[i1] - low[i0]) < 0.0, 0.0, anti)
            anti = self._limit(anti, start, low, dt)
        # the face flux of phi this stage applies (upwind + limited correction; boundary)
        self._stage_flux = np.where(inner, flux * up + anti, bflux)
        if self.fipy_terms:
            ext_total = np.where(inner, anti, bflux)
            # faces on the symmetry axis of an axisymmetric mesh have no area (and no flux)
            area = np.where(self._area > 0.0, self._area, 1.0)
            self._u_inner.setValue(np.where(inner, flux / area, 0.0) * self._normals)
            self._extra_flux.setValue(ext_total / area * self._normals)
            self._stage.setValue(start)
            self._stage.updateOld()
            self._advect.solve(var=self._stage, dt=dt, solver=self._solver)
            new = np.array(self._stage.value, copy=True)
        else:
            # the same explicit update without the diagonal solve: phi - dt div(F) / V
            div = np.zeros_like(start)
            np.add.at(div, i0, self._stage_flux)
            np.add.at(div, i1[inner], -self._stage_flux[inner])
            new = start - dt * div / vol
        return (
            new,
            dt * float(bflux[out].sum()),
            -dt * float(bflux[inn].sum()),
        )

    def _limit(self, anti: np.ndarray, start: np.ndarray, low: np.ndarray, dt: float) -> np.ndarray:
        """Zalesak's limiter on the interior antidiffusive fluxes ``anti`` (oriented cell 0 -> 1)."""
        i0, i1, inner = self._id0, self._id1, self._interior
        a0, a1 = i0[inner], i1[inner]
        both = np.maximum(start, low)
        lo_both = np.minimum(start, low)
        hi = both.copy()
        lo = lo_both.copy()
        np.maximum.at(hi, a0, both[a1])
        np.maximum.at(hi, a1, both[a0])
        np.minimum.at(lo, a0, lo_both[a1])
        np.minimum.at(lo, a1, lo_both[a0])
        hi = np.minimum(hi, 1.0)
        lo = np.maximum(lo, 0.0)
        a = dt * anti[inner]
        p_plus = np.zeros_like(start)
        p_minus = np.zeros_like(start)
        np.add.at(p_plus, a1, np.maximum(a, 0.0))  # cell 1 gains a > 0
        np.add.at(p_minus, a0, np.maximum(a, 0.0))
        np.add.at(p_plus, a0, np.maximum(-a, 0.0))
        np.add.at(p_minus, a1, np.maximum(-a, 0.0))
        q_plus = np.maximum(hi - low, 0.0) * self._volume
        q_minus = np.maximum(low - lo, 0.0) * self._volume
        with np.errstate(divide="ignore", invalid="ignore"):
            r_plus = np.where(p_plus > 0.0, np.minimum(1.0, q_plus / p_plus), 1.0)
            r_minus = np.where(p_minus > 0.0, np.minimum(1.0, q_minus / p_minus), 1.0)
        c = np.where(a > 0.0, np.minimum(r_minus[a0], r_plus[a1]), np.minimum(r_plus[a0], r_minus[a1]))
        out = np.zeros_like(anti)
        out[inner] = c * anti[inner]
        active = a != 0.0
        self.limiter_mean = float(c[active].mean()) if active.any() else 1.0
        return out

    def advect(self, start: np.ndarray, dt: float, weight: float = 1.0) -> np.ndarray:
        """Heun (SSP-RK2) step of the advection from ``start`` over ``dt`` (s).

        Its face fluxes enter the step's ``phase_flux`` times ``weight`` (a
        sub-step of ``dt = step / n`` has the weight ``1 / n``).
        """
        flux = self.face_flux()
        one, out1, in1 = self._fct_stage(start, flux, dt)
        first = self._stage_flux
        two, out2, in2 = self._fct_stage(one, flux, dt)
        self._step_out += 0.5 * (out1 + out2)
        self._step_in += 0.5 * (in1 + in2)
        # Heun's average of the stages: phi_new = start - dt div(0.5 (G1 + G2)) / V
        self._step_flux += 0.5 * weight * (first + self._stage_flux)
        return 0.5 * (start + two)

    def substeps(self, dt: float) -> int:
        """Number of advection sub-steps of a step ``dt`` (s): 1, or enough for ``substep_courant`` each."""
        if self.p["advection_substeps"] <= 1:
            return 1
        return max(1, math.ceil(dt * self._courant_rate() / self.p["substep_courant"] * (1.0 - 1e-12)))

    def reinitialise(self, start: np.ndarray, steps: int, dt: float | None = None) -> np.ndarray:
        """``steps`` implicit pseudo-time steps of the re-initialisation from ``start``.

        With the physical step ``dt`` (s), the face fluxes of phi that the
        pseudo-steps applied are added to the step's ``phase_flux`` as a rate
        over ``dt`` (the re-initialisation moves granular material too).
        """
        if steps <= 0:
            return start
        inner, i0, i1 = self._interior, self._id0, self._id1
        if self.p["reinit_normal"] == "distance":
            q = np.clip(start, 1e-12, 1.0 - 1e-12)
            level = self.epsilon * np.log(q / (1.0 - q))
        else:
            level = start
        fg = np.vstack([self._face_grad_op[0] @ level, self._face_grad_op[1] @ level])
        self._stage.setValue(start)
        mag = np.hypot(*fg)
        tiny = 1e-12 / float(self.h.min())
        s = np.where(inner & (mag > tiny), (fg * self._normals).sum(axis=0) / np.maximum(mag, tiny), 0.0)
        if self.p["reinit_diffusion"] == "fitted":
            x = np.abs(s) * self._dist / self._eps_f
            with np.errstate(invalid="ignore", divide="ignore"):
                fit = np.where(x > 1e-8, x / np.expm1(x), 1.0)
            self._eps_face.setValue(self._eps_f * fit)
        toward = np.where(s >= 0.0, i1, i0)  # the cell n_hat points to, across each face
        away = np.where(s >= 0.0, i0, i1)
        conductance = np.where(inner, np.asarray(self._eps_face.value) * self._area / self._dist, 0.0)
        n = self._normals
        for _ in range(steps):
            self._stage.updateOld()
            for k in range(self.p["reinit_iterations"]):
                phi = np.array(self._stage.value, copy=True)
                a, b = phi[away], phi[toward]
                # s a (1 - b) ~ s (1 - b*) a - s a* b + s a* b*: both implicit parts upwind (an M-matrix)
                if self.fipy_terms:
                    self._compress_from.setValue(s * (1.0 - b) * n)
                    self._compress_to.setValue(-s * a * n)
                    self._compress_rest.setValue(s * a * b * n)
                    self._reinit_fipy.solve(var=self._stage, dt=self.dtau, solver=self._solver)
                else:
                    term = self._compress_term
                    term.clear()
                    term.add_diffusion(conductance)
                    term.add_upwind(s * (1.0 - b) * self._area)
                    term.add_upwind(-s * a * self._area)
                    rest = s * a * b * self._area  # from cell 0 to cell 1; zero on boundary faces
                    div = np.zeros_like(phi)
                    np.add.at(div, i0, rest)
                    np.add.at(div, i1[inner], -rest[inner])
                    self._reinit_cells.source[:] = -div / self._volume
                    self._reinit.solve(var=self._stage, dt=self.dtau, solver=self._solver)
                self.newton_iterations_max = max(self.newton_iterations_max, k + 1)
                if np.max(np.abs(np.asarray(self._stage.value) - phi)) < 1e-12:
                    break
            if dt is not None:
                # the flux of the equation just solved, at its solution: compressive part
                # s A [(1 - b*) a - a* b + a* b*] (upwind, as in FiPy's terms) minus the diffusion
                new = np.asarray(self._stage.value)
                area = self._area
                comp = s * area * ((1.0 - b) * new[away] - a * new[toward] + a * b)
                diff = np.asarray(self._eps_face.value) * area * (new[i1] - new[i0]) / self._dist
                self._step_flux += np.where(inner, comp - diff, 0.0) * (self.dtau / dt)
        return np.array(self._stage.value, copy=True)

    # -- time stepping --------------------------------------------------------------------
    def begin_step(self, t: float, dt: float) -> None:
        self.phi.updateOld()

    def sweep(self, dt: float) -> float:
        before = np.array(self.phi.value, copy=True)
        self._step_out = 0.0
        self._step_in = 0.0
        self._step_flux = np.zeros(self._area.size)
        new = np.asarray(self.phi.old.value, dtype=float)
        n = self.substeps(dt)
        for _ in range(n):
            new = self.advect(new, dt / n, 1.0 / n)
        self.last_substeps = n
        self._step_reinit = False
        if (self.steps + 1) % self.p["reinit_every"] == 0:
            # re-initialisation repairs what advection did to the profile; with nothing moved it would
            # only act on the profile's own discretisation error and move a bed at rest
            if self.motion + dt * self._courant_rate() >= self.p["reinit_min_motion"]:
                new = self.reinitialise(new, self.p["reinit_steps"], dt)
                self._step_reinit = True
        self.phi.setValue(new)
        self.phase_flux.setValue(self._step_flux)
        self._sync_density()
        return float(np.max(np.abs(new - before)))

    def _sync_density(self) -> None:
        if self.density is not None:
            self.density.update(self.phi.value)

    def check(self) -> str | None:
        problem = fraction_bounds_problem("phi", self.phi.value, self.p["bounds_tolerance"])
        if problem is None or "left [0, 1]" not in problem:
            return problem
        # the explicit advection is bounded only up to a Courant number of 1 per (sub-)step
        return f"{problem}; explicit advection beyond Courant 1: raise domain.advection_substeps or lower the step"

    def advance(self, dt: float) -> None:
        self.outflow += self._step_out
        self.inflow += self._step_in
        self.steps += 1
        if self._step_reinit:
            self.motion = 0.0
        else:
            self.motion += dt * self._courant_rate()
            if self.steps % self.p["reinit_every"] == 0:
                self.reinit_skipped += 1
        phi = np.asarray(self.phi.value)
        self.phi_min_run = min(self.phi_min_run, float(phi.min()))
        self.phi_max_run = max(self.phi_max_run, float(phi.max()))
        self._sync_density()

    def rollback(self) -> None:
        self.phi.setValue(self.phi.old.value)
        self.phase_flux.setValue(0.0)
        self._sync_density()

    def max_speed_per_size(self) -> float:
        """The advection's Courant rate (:meth:`_courant_rate`, 1/s) over ``advection_substeps``.

        With sub-steps, a step of ``cfl / max_speed_per_size()`` (``cfl`` at most
        ``substep_courant``) takes at most ``advection_substeps`` of them.
        """
        return self._courant_rate() / self.p["advection_substeps"]

    def _courant_rate(self) -> float:
        """max over cells of (sum of outgoing face fluxes) / volume (1/s): dt times this <= 1 keeps phi bounded."""
        flux = self.face_flux()
        out = np.zeros_like(self._volume)
        np.add.at(out, self._id0, np.maximum(flux, 0.0))
        inner = self._interior
        np.add.at(out, self._id1[inner], np.maximum(-flux[inner], 0.0))
        return float(np.max(out / self._volume))

    # -- diagnostics ----------------------------------------------------------------------
    def volume(self) -> float:
        """Granular volume, sum of phi V (m^3 planar per unit depth, m^3/rad axisymmetric)."""
        return float(np.sum(np.asarray(self.phi.value) * self._volume))

    def conservation_error(self) -> float:
        """``|in domain + out - in - initial| / initial``."""
        if self.initial_volume == 0.0:
            return 0.0
        return abs(self.volume() + self.outflow - self.inflow - self.initial_volume) / self.initial_volume

    def diagnostics(self) -> dict[str, float]:
        phi = np.asarray(self.phi.value)
        return {
            "phi_conservation_error": self.conservation_error(),
            "phi_volume": self.volume(),
            "phi_outflow": self.outflow,
            "phi_inflow": self.inflow,
            "phi_min": float(phi.min()),
            "phi_max": float(phi.max()),
            "phi_min_run": self.phi_min_run,
            "phi_max_run": self.phi_max_run,
            "fct_limiter_mean": self.limiter_mean,
            "reinit_newton_iterations_max": self.newton_iterations_max,
            "reinit_skipped": self.reinit_skipped,
        }

    def state(self) -> dict[str, np.ndarray]:
        return {
            "phi": np.array(self.phi.value),
            "ledger": np.array(
                [
                    self.initial_volume,
                    self.outflow,
                    self.inflow,
                    float(self.steps),
                    self.phi_min_run,
                    self.phi_max_run,
                    float(self.newton_iterations_max),
                    self.motion,
                    float(self.reinit_skipped),
                ]
            ),
        }

    def load_state(self, state: dict[str, np.ndarray]) -> None:
        self.phi.setValue(state["phi"])
        self.phi.updateOld()
        ledger = [float(v) for v in state["ledger"]]
        self.initial_volume, self.outflow, self.inflow = ledger[:3]
        self.steps = int(ledger[3])
        if len(ledger) >= 6:  # older checkpoints hold no extremes
            self.phi_min_run, self.phi_max_run = ledger[4:6]
        if len(ledger) >= 7:  # ... nor the most Newton iterations so far
            self.newton_iterations_max = int(ledger[6])
        if len(ledger) >= 9:  # ... nor the motion since the last re-initialisation
            self.motion, self.reinit_skipped = ledger[7], int(ledger[8])
        self.phase_flux.setValue(0.0)
        self._sync_density()
