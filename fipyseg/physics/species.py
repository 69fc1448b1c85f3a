"""Fines transport with a shear-driven percolation flux (MODEL.md §3, eq. 7).

In conservative form, with phi the granular indicator, u the bulk velocity,
w_s = q (1 - omega) the percolation speed along gravity (unit vector g_hat):

    d(phi omega)/dt + div(u phi omega) + div(phi omega w_s g_hat) = div(phi D grad omega)

Discretisation (finite volumes, implicit Euler, Newton or Picard sweeps):

- bulk advection: upwind on the product phi*omega with the discretely
  divergence-free face fluxes of the flow submodel; with a moving free
  surface that provides ``phase_flux`` (the level set's own fluxes of phi),
  the fines are carried by exactly those fluxes, omega upwinded: the
  granular material the level set moves is the material that carries the
  fines, so a uniform omega stays uniform and omega stays bounded however
  the level set limits or re-initialises phi;
- percolation: the two-point flux  F = phi_f q_f omega_from (1 - omega_to)
  from the cell the fines leave to the cell they enter (monotone in both
  arguments). Every sweep is exactly conservative. At convergence of the
  sweeps, omega >= 0 and (by the same argument for the coarse fraction
  1 - omega, which sees the mirror flux) omega <= 1 hold for any dt.
  ``linearization = "newton"`` (default) linearises a (1 - b) about the last
  iterate: an upwind convection of omega_from with speed q (1 - b_k), a
  reverse upwind convection of omega_to with speed q a_k, and the explicit
  remainder q a_k b_k, which converges quadratically for a q that does not
  depend on omega. ``"picard"`` keeps only the first part, with each sweep
  an M-matrix solve (omega >= 0 at every sweep, linear convergence);
- outflow/inflow through the boundary as implicit/explicit sources, so the
  fines that leave are counted exactly;
- optional physical diffusion (two-point flux, no non-orthogonal correction);
- ``advection = "van_leer"`` or ``"minmod"``: limited (TVD) second-order
  face values of omega instead of the upwind ones, in the bulk advection
  (omega_f = omega_U + psi(r)/2 (omega_D - omega_U)) and in the
  percolation's two-point flux (a* (1 - b*), each side reconstructed
  towards the other), with r from the gradient of omega in the cell the
  value is reconstructed from (Darwish & Moukalled 2003), its far value
  clamped to the range of that cell's neighbours, so that a face value lies
  between the two cells' values. The second-order part is a deferred
  (explicit) source, so each sweep keeps the upwind matrix and stays
  exactly conservative; the sweeps converge linearly, not quadratically
  (such a scene's ``time.target_sweeps`` defaults to 12).
  The converged bulk advection is bounded (psi <= 2 and psi <= 2 r); an
  unconverged iterate need not be, so a posteriori: when the sweeps have
  converged to an omega outside [0, 1] (beyond ``bounds_tolerance``), the
  faces of the cells outside and of their neighbours are made first order
  for the rest of the step and the sweeps go on
  (``limited_first_order_faces_max`` in the diagnostics counts them). It
  acts where the cell, its neighbours and the other cell are all granular
  (phi >= 1/2); at the free surface the scheme is upwind. Where a face's
  Courant number c exceeds 1, psi is scaled by 1/c: there implicit Euler's
  own diffusion exceeds upwinding's, and the scaling keeps the sweeps
  contracting at large steps. Time stays implicit Euler (first order).

"Exactly conservative" is up to the linear solve: ``linear_solver =
"bicgstab"`` (default) iterates Jacobi-preconditioned BiCGSTAB to round-off
and falls back to the run's direct solver (:mod:`fipyseg.solvers`);
``"lu"`` always solves directly.

The upwind scheme adds a numerical diffusion of order |v| h / 2; it is
reported in :meth:`FinesTransport.diagnostics` apart from the physical one.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import fipy as fp
import numpy as np

from ..core.fields import FieldRegistry
from ..core.registry import Param
from ..core.submodel import TransportModel, fraction_bounds_problem
from ..errors import SceneError
from ..geometry.mesh import face_cells, gauss_gradient_operator
from ..solvers.krylov import LINEAR_SOLVER_PARAM
from .face_flux import CellCoefficientTerm, FaceFluxTerm, TwoPointTerm
from .mixture import Mixture
from .percolation import DiffusionModel, NoDiffusion, PercolationModel

#: unit vector along gravity
G_HAT = np.array([0.0, -1.0])

#: initial fines profiles a scene can name (``segregation.initial_profile``)
INITIAL_PROFILES = ("uniform", "bands")
#: largest relative gap between omega0 and the granular mean of the raw banded profile
BANDS_MEAN_TOLERANCE = 0.05
#: face values of omega in the fluxes (``segregation.advection``): upwind or a TVD limiter
ADVECTION_SCHEMES = ("upwind", "van_leer", "minmod")
#: phi from which a cell counts as granular for the limited advection's stencil (-)
LIMITED_PHI_MIN = 0.5
#: ``time.target_sweeps`` of a scene with the limited advection that leaves it unset: its
#: sweeps converge linearly, 4-5 a step even at a Courant number of 0.07
LIMITED_TARGET_SWEEPS = 12


def tvd_limiter(r: np.ndarray, scheme: str) -> np.ndarray:
    """The flux limiter psi(r) (-) of a TVD scheme: 0 for r <= 0, psi <= 2 and psi <= 2 r.

    ``"van_leer"``: (r + |r|) / (1 + |r|); ``"minmod"``: max(0, min(1, r)).
    """
    r = np.asarray(r, dtype=float)
    if scheme == "van_leer":
        return (r + np.abs(r)) / (1.0 + np.abs(r))
    if scheme == "minmod":
        return np.clip(r, 0.0, 1.0)
    raise ValueError(f"no TVD limiter {scheme!r}; choose one of {ADVECTION_SCHEMES[1:]}")


def banded_profile(bands: list[float], height: float) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """``initial(x, y) -> omega`` of equal-height bands from the outlet ``y = 0`` up to ``height`` (m).

    ``bands[0]`` is the bottom band; heights below 0 take the bottom value,
    heights above ``height`` the top one.
    """
    values = np.asarray(bands, dtype=float)

    def initial(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        k = np.floor(np.asarray(y, dtype=float) / height * values.size).astype(int)
        return values[np.clip(k, 0, values.size - 1)]

    return initial


def check_bands(field: str, value: Any) -> list[float] | None:
    """``segregation.initial_bands``: None, or a list of at least two fractions in [0, 1]; SceneError otherwise."""
    if value is None:
        return None
    ok = isinstance(value, (list, tuple)) and len(value) >= 2
    ok = ok and all(isinstance(v, (int, float)) and not isinstance(v, bool) and 0.0 <= v <= 1.0 for v in value)
    if not ok:
        raise SceneError(
            field, f"must be a list of at least two fines fractions in [0, 1], bottom band first, got {value!r}"
        )
    return [float(v) for v in value]


class FinesTransport(TransportModel, name="fines_transport"):
    """Transport of the fines mass fraction ``omega`` with percolation.

    Parameters
    ----------
    percolation
        The percolation model (gives ``q``, m/s).
    diffusion
        The physical diffusion model (default: none, and no diffusion term is built).
    initial
        Optional callable ``initial(x, y) -> omega``; default: the
        ``initial_profile`` parameter, uniform omega0 or ``"bands"``: equal-height bands of
        ``initial_bands`` up to ``initial_height`` (m), scaled by one factor so
        that their granular mean (sum phi omega V / sum phi V) is exactly
        omega0, the normaliser of the outlet samples.
    """

    description = "fines transport, conservative form of the paper's eq. 7, with a percolation model"
    requires = ("phi", "face_velocity", "shear_rate")
    provides = ("omega",)
    nonlinear = True
    stage = 1
    params = {
        "tolerance": Param(1e-10, float, 0.0, 1.0, open_low=True, doc=r"sweep tolerance on :math:`\max|\Delta\omega|`"),
        "bounds_tolerance": Param(1e-9, float, 0.0, 1.0, doc=r"allowed excursion of :math:`\omega` outside [0, 1]"),
        "phi_floor": Param(
            1e-12,
            float,
            0.0,
            1.0,
            open_low=True,
            doc=r"floor of :math:`\phi` in the transient term (empty air cells)",
        ),
        "feed_omega": Param(
            None,
            float,
            0.0,
            1.0,
            doc=r":math:`\omega` of material entering the domain; default: ``mixture.omega0``",
        ),
        "linearization": Param("newton", str, choices=("newton", "picard"), doc="sweep linearisation of the flux"),
        "advection": Param(
            "upwind",
            str,
            choices=ADVECTION_SCHEMES,
            doc=r"face values of :math:`\omega` in the bulk and percolation fluxes: first-order upwind, or a TVD "
            "limiter, second order in space (a deferred correction; the sweeps converge linearly; faces of cells "
            "that converge outside [0, 1] fall back to upwind for the step); :ref:`theory-limited`",
        ),
        "linear_solver": LINEAR_SOLVER_PARAM,
        "percolation_cfl_weight": Param(
            1.0,
            float,
            0.0,
            1.0,
            doc="weight of the percolation speed in the CFL rate (1: full; the scheme is bounded at any step; "
            "silo scenes: 0)",
        ),
        "initial_profile": Param(
            "uniform",
            str,
            choices=INITIAL_PROFILES,
            doc=r"initial :math:`\omega`: uniform ``mixture.omega0``, or equal-height ``bands`` scaled by one factor "
            "to the granular mean ``omega0`` (``dem-slab-funnel``: the DEM's settled bands)",
        ),
        "initial_bands": Param(
            None,
            float,
            doc=r"``bands``: :math:`\omega` of each band of equal height, the bottom (outlet) band first",
        ),
        "initial_height": Param(
            None,
            float,
            0.0,
            None,
            open_low=True,
            unit="m",
            doc="``bands``: top of the banded bed above the outlet; default: ``domain.fill_height``",
        ),
    }

    @classmethod
    def resolve_params(cls, given: dict[str, Any] | None, field: str) -> dict[str, Any]:
        """Validate the parameters (see :meth:`Registered.resolve_params`); ``initial_bands`` is a list."""
        given = dict(given or {})
        bands = check_bands(f"{field}.initial_bands", given.pop("initial_bands", None))
        out = super().resolve_params(given, field)
        out["initial_bands"] = bands
        if out["initial_profile"] == "bands" and bands is None:
            raise SceneError(f"{field}.initial_bands", "is required with initial_profile = 'bands'")
        return out

    def __init__(
        self,
        *,
        percolation: PercolationModel,
        diffusion: DiffusionModel | None = None,
        initial: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
        **params: Any,
    ) -> None:
        full = self.resolve_params(params, "segregation")
        super().__init__(**full)
        self.percolation = percolation
        self.diffusion = diffusion or NoDiffusion(mixture=percolation.mixture)
        self.initial = initial
        self.mixture: Mixture = percolation.mixture
        # the TVD limiter of the face values of omega, or None for upwind
        self._limiter: str | None = self.p["advection"] if self.p["advection"] != "upwind" else None

    # -- set-up -------------------------------------------------------------------------
    def setup(self, mesh: Any, fields: FieldRegistry, context: dict[str, Any]) -> None:
        super().setup(mesh, fields, context)
        m = mesh.mesh
        x, y = m.cellCenters.value
        initial = self.initial
        self._banded = initial is None and self.p["initial_profile"] == "bands"
        if self._banded:
            if self.p["initial_height"] is None:
                raise SceneError("segregation.initial_height", "is required with initial_profile = 'bands'")
            initial = banded_profile(self.p["initial_bands"], self.p["initial_height"])
        value = np.full(m.numberOfCells, self.mixture.omega0) if initial is None else initial(x, y)
        self.omega = fp.CellVariable(mesh=m, name="omega", value=value, hasOld=True)
        fields.provide("omega", self.omega, self.name)
        feed = self.p["feed_omega"]
        self.feed_omega = self.mixture.omega0 if feed is None else feed

    def link(self) -> None:
        m = self.mesh.mesh
        f = self.fields
        self.phi = f["phi"]
        self.face_velocity = f["face_velocity"]
        self.shear_rate = f["shear_rate"]
        # the free surface's own phi fluxes, when it provides them: the fines then move with
        # exactly the granular material the level set moves (bounded and conservative)
        self.phase_flux = f["phase_flux"] if "phase_flux" in f else None

        fc = face_cells(m)
        self._interior, self._id0, self._id1 = fc.interior, fc.id0, fc.id1
        self._normals, self._area, self._volume = fc.normals, fc.area, fc.volume
        self._exterior = ~self._interior
        self._gn = self._normals.T @ G_HAT  # g_hat . n, n pointing from cell 0 to cell 1
        self._distance = np.asarray(m._cellDistances)
        self._area_safe = np.where(self._area > 0, self._area, 1.0)  # m^2 (m planar), no zero divisor

        n_faces = m.numberOfFaces
        self.phi_eff = fp.CellVariable(mesh=m, value=1.0)
        self.bulk_coeff = fp.FaceVariable(mesh=m, rank=1, value=np.zeros((2, n_faces)))
        self.perc_coeff = fp.FaceVariable(mesh=m, rank=1, value=np.zeros((2, n_faces)))
        self.perc_reverse = fp.FaceVariable(mesh=m, rank=1, value=np.zeros((2, n_faces)))
        self.newton_source = fp.CellVariable(mesh=m, value=0.0)  # 1/s, explicit part of the linearised flux
        self._newton = self.p["linearization"] == "newton"
        self.diff_coeff = fp.FaceVariable(mesh=m, value=0.0)
        self.out_rate = fp.CellVariable(mesh=m, value=0.0)  # 1/s, implicit outflow
        self.in_source = fp.CellVariable(mesh=m, value=0.0)  # 1/s, explicit inflow of fines
        self.phase_change = fp.CellVariable(mesh=m, value=0.0)  # 1/s, omega_old d(phi)/dt
        self.limited_source = fp.CellVariable(mesh=m, value=0.0)  # 1/s, deferred TVD correction
        self._first_order = np.zeros(n_faces, dtype=bool)  # faces kept upwind in this step
        self.first_order_faces_max = 0  # most faces kept upwind in one step (a posteriori)
        if self._limiter is not None:
            self._grad = gauss_gradient_operator(m)
            self._centers = np.asarray(m.cellCenters.value, dtype=float)
            self._faces_all = np.flatnonzero(self._interior)
        self._with_diffusion = not isinstance(self.diffusion, NoDiffusion)
        self.flux_term = FaceFluxTerm(n_faces)
        self.cell_term = CellCoefficientTerm(m.numberOfCells)

        self.equation = self.build_equation()
        self.solver = self.solvers().transport_solver(self.p["linear_solver"])

        self._phi_eff_old = self._phi_eff_now()
        self.initial_profile_scale = self._scale_bands_to_omega0() if self._banded else 1.0
        self.initial_fines = self.fines_in_domain()
        self.discharged = 0.0
        self.fed = 0.0
        self._num_diff = 0.0
        self._phys_diff = 0.0
        self._update_coefficients(dt=None)

    def build_equation(self, convection: str = "face_flux") -> Any:
        """The FiPy equation of eq. (7) in conservative form, on this submodel's coefficients.

        ``convection = "face_flux"`` (what the submodel solves): the bulk
        advection and the percolation are one :class:`FaceFluxTerm` of the
        upwind fluxes, and the transient term, the outflow and the explicit
        sources one :class:`CellCoefficientTerm` (the old value weighted by
        the old phi), both assembled as one :class:`TwoPointTerm`. ``"upwind_terms"``: FiPy's own terms, the fluxes as
        ``UpwindConvectionTerm`` of the face coefficient fields
        ``bulk_coeff``, ``perc_coeff`` and ``perc_reverse``, with
        ``TransientTerm``, ``ImplicitSourceTerm`` and the sources as cell
        variables (the same matrix, assembled several times slower; kept as
        the reference the tests compare with).
        """
        if convection not in ("face_flux", "upwind_terms"):
            raise ValueError(f"convection must be 'face_flux' or 'upwind_terms', not {convection!r}")
        self._fipy_coefficients = convection == "upwind_terms"
        if convection == "face_flux":
            equation = TwoPointTerm(self.cell_term, self.flux_term)
            if self._with_diffusion:
                return equation == fp.DiffusionTerm(coeff=self.diff_coeff)  # div(phi D grad omega)
            return equation == 0.0
        transport = fp.UpwindConvectionTerm(coeff=self.bulk_coeff) + fp.UpwindConvectionTerm(coeff=self.perc_coeff)
        if self._newton:
            transport = transport + fp.UpwindConvectionTerm(coeff=self.perc_reverse)
        lhs = (
            fp.TransientTerm(coeff=self.phi_eff)
            + transport  # div(u phi omega) + div(phi omega w_s g_hat)
            + fp.ImplicitSourceTerm(coeff=self.out_rate)  # what leaves through the outlet
        )
        rhs = self.in_source - self.phase_change
        if self._newton:
            rhs = rhs + self.newton_source
        if self._limiter is not None:
            rhs = rhs + self.limited_source
        if self._with_diffusion:
            rhs = fp.DiffusionTerm(coeff=self.diff_coeff) + rhs  # div(phi D grad omega)
        return lhs == rhs

    def _scale_bands_to_omega0(self) -> float:
        """Scale the banded omega so that its granular mean is omega0; return the factor (-)."""
        phi = np.clip(np.asarray(self.phi.value, dtype=float), 0.0, 1.0)
        w = np.asarray(self.omega.value, dtype=float)
        solids = float(np.sum(phi * self._volume))
        if solids <= 0.0:
            return 1.0
        mean = float(np.sum(phi * w * self._volume)) / solids
        omega0 = self.mixture.omega0
        if not abs(mean / omega0 - 1.0) <= BANDS_MEAN_TOLERANCE:
            raise SceneError(
                "segregation.initial_bands",
                f"their mean over the initial bed is {mean:.4g}, more than {BANDS_MEAN_TOLERANCE:.0%} "
                f"from mixture.omega0 = {omega0:.4g}: make them agree",
            )
        scale = omega0 / mean
        if w.max() * scale > 1.0:
            raise SceneError("segregation.initial_bands", f"scaled to the mean omega0 = {omega0:.4g}, they exceed 1")
        self.omega.setValue(w * scale)
        self.omega.updateOld()
        return scale

    # -- coefficients -------------------------------------------------------------------
    def _phi_eff_now(self) -> np.ndarray:
        return np.maximum(np.asarray(self.phi.value, dtype=float), self.p["phi_floor"])

    def _update_coefficients(self, dt: float | None) -> None:
        """Evaluate every coefficient at the current iterate of omega (Picard).

        The weights go into the two direct terms; the FiPy coefficient variables
        (``bulk_coeff``, ``perc_coeff``, ``perc_reverse``, ``newton_source``,
        ``phi_eff``, ``phase_change``) are filled only for the reference
        formulation (``build_equation("upwind_terms")``), which reads them.
        """
        w = np.asarray(self.omega.value)
        phi = np.asarray(self.phi.value, dtype=float)  # raw: fluxes vanish exactly in air
        i0, i1, inner = self._id0, self._id1, self._interior
        flux = (np.asarray(self.face_velocity.value) * self._normals).sum(axis=0) * self._area

        # bulk advection: upwind on phi*omega through the interior faces; the phi flux is the
        # free surface's own (phase_flux) or the upwind phi times the volumetric flux
        if self.phase_flux is not None:
            phi_flux = np.asarray(self.phase_flux.value, dtype=float)
        else:
            phi_flux = np.where(flux >= 0.0, phi[i0], phi[i1]) * flux
        bulk = np.where(inner, phi_flux, 0.0)  # m^3/s (m^2/s planar), from cell 0 to cell 1
        self._bulk_speed = np.abs(bulk) / self._area_safe  # m/s, normal to the faces
        reference = self._fipy_coefficients  # FiPy's terms read the coefficient variables below
        if reference:
            self.bulk_coeff.setValue(bulk / self._area_safe * self._normals)
        terms = self.flux_term
        terms.clear()
        terms.add_upwind(bulk)

        # percolation: two-point flux f = q(omega_f) a (1 - b), a = omega of the cell
        # the fines leave, b = omega of the cell they enter, omega_f = (a + b)/2
        omega_f = 0.5 * (w[i0] + w[i1])
        shear_f = 0.5 * (self.shear_rate.value[i0] + self.shear_rate.value[i1])
        q = np.asarray(self.percolation.rate(omega_f, shear_f), dtype=float)
        downward = q * self._gn > 0.0  # fines cross the face from cell 0 to cell 1
        from_cell = np.where(downward, i0, i1)
        to_cell = np.where(downward, i1, i0)
        a, b = w[from_cell], w[to_cell]
        phi_f = np.where(inner, np.minimum(phi[i0], phi[i1]), 0.0)  # vanishes where either side is air
        # magnitude from -> to: f = |q| a (1 - b). A FiPy coefficient kappa * g_hat has
        # c.n = kappa g.n and upwinds on the cell c points away from, so with
        # sigma = sign(q): kappa = sigma phi X is an upwind flux |g.n| phi X a (X >= 0)
        # and kappa = sigma phi Y (Y <= 0) one on b, both from -> to.
        sigma = np.sign(q)
        qa = np.abs(q)
        if self._newton:
            # linearise about the iterate (a_k, b_k); implicit only the parts of the
            # right sign (each sweep stays an M-matrix solve), the rest explicit
            dqa = sigma * self.percolation.rate_slope(omega_f, shear_f)
            f_k = qa * a * (1.0 - b)
            forward = np.maximum(qa * (1.0 - b) + 0.5 * dqa * a * (1.0 - b), 0.0)
            reverse = np.minimum(-qa * a + 0.5 * dqa * a * (1.0 - b), 0.0)
            remainder = f_k - forward * a - reverse * b
            if reference:
                self.perc_reverse.setValue(sigma * phi_f * reverse * G_HAT[:, None])
            terms.add_upwind(sigma * phi_f * reverse * self._gn * self._area)
            x = sigma * self._gn * phi_f * self._area * remainder  # oriented from cell 0 to cell 1
            src = np.zeros_like(w)
            np.add.at(src, i0[inner], -x[inner])
            np.add.at(src, i1[inner], x[inner])
            newton_source = src / self._volume
            if reference:
                self.newton_source.setValue(newton_source)
        else:
            forward = qa * (1.0 - b)
        if reference:
            self.perc_coeff.setValue(sigma * phi_f * forward * G_HAT[:, None])
        terms.add_upwind(sigma * phi_f * forward * self._gn * self._area)
        speed = qa * (1.0 - b) * phi_f * np.abs(self._gn)  # normal percolation speed
        # limited advection: the second-order part of the fluxes, oriented from cell 0 to cell 1
        # (m^3/s), a deferred source; psi of the bulk faces for the diagnostics
        psi = None
        if self._limiter is not None:
            # the percolation flux's sensitivity to the two cells' omega (m^3/s), for the Courant number
            slope = forward - reverse if self._newton else forward
            weight = self._courant_weight(self._bulk_speed + slope * phi_f * np.abs(self._gn), dt)
            recon = self._reconstruction(w, phi, weight)
            up = np.where(bulk >= 0.0, i0, i1)
            w_up, psi = recon(up, np.where(bulk >= 0.0, i1, i0))
            correction = bulk * (w_up - w[up])
            # the two-point flux of the reconstructed values: a* (1 - b*) for a (1 - b)
            a_face, _ = recon(from_cell, to_cell)
            b_face, _ = recon(to_cell, from_cell)
            correction += sigma * self._gn * phi_f * self._area * qa * (a_face * (1.0 - b_face) - a * (1.0 - b))
            correction = np.where(inner, correction, 0.0)
            limited = np.zeros_like(w)
            np.add.at(limited, i0, -correction)
            np.add.at(limited, i1, correction)
            limited /= self._volume
            if reference:
                self.limited_source.setValue(limited)

        if self._with_diffusion:
            d = np.asarray(self.diffusion.coefficient(shear_f), dtype=float)
            self.diff_coeff.setValue(np.where(inner, phi_f * d, 0.0))
            self._phys_diff = float(d[inner].max()) if inner.any() else 0.0

        # boundary: outflow (implicit in omega) and inflow of feed material
        out_rate = np.zeros_like(w)
        in_src = np.zeros_like(w)
        ext = self._exterior
        if self.phase_flux is None:
            phi_flux = flux * phi[i0]
        out = ext & (phi_flux > 0.0)
        inn = ext & (phi_flux < 0.0)
        np.add.at(out_rate, i0[out], phi_flux[out])
        np.add.at(in_src, i0[inn], -phi_flux[inn] * self.feed_omega)
        self.out_rate.setValue(out_rate / self._volume)
        self.in_source.setValue(in_src / self._volume)

        phi_eff = self._phi_eff_now()
        if reference:
            self.phi_eff.setValue(phi_eff)
            if dt is not None:
                self.phase_change.setValue(np.asarray(self.omega.old.value) * (phi_eff - self._phi_eff_old) / dt)
        cells = self.cell_term
        cells.transient[:] = phi_eff
        cells.transient_old[:] = self._phi_eff_old
        cells.implicit[:] = out_rate / self._volume
        cells.source[:] = in_src / self._volume
        if self._newton:
            cells.source += newton_source
        bulk_speed = np.abs(flux / self._area_safe)
        if psi is not None:
            bulk_speed = bulk_speed * (1.0 - 0.5 * psi)  # the first-order part the limiter leaves
            cells.source += limited
        self._num_diff = float(np.max(0.5 * (bulk_speed + np.abs(speed)) * self._distance * inner))

    def _courant_weight(self, speed: np.ndarray, dt: float | None) -> np.ndarray:
        """Per face, min(1, 1/c) with c = speed dt / (distance of the cell centres) (-).

        ``speed`` (m/s): the normal bulk speed plus the percolation flux's
        sensitivity, as the CFL control measures them. Where c > 1, implicit
        Euler's own diffusion, c |v| h / 2, exceeds upwinding's, so a
        second-order face value buys little there; the limiter is scaled down
        by 1/c, which keeps psi in the TVD region and the deferred
        correction's sweeps contracting at any dt. 1 without a step (``dt`` None).
        """
        if dt is None:
            return np.ones_like(speed)
        return 1.0 / np.maximum(np.abs(speed) * dt / self._distance, 1.0)

    def _reconstruction(
        self, w: np.ndarray, phi: np.ndarray, weight: np.ndarray
    ) -> Callable[[np.ndarray, np.ndarray], tuple]:
        """The limited (TVD) reconstruction of ``w`` at the faces, for one iterate.

        Returns ``value(src, dst) -> (omega_face, psi)``: per face, the value
        of omega at the face seen from the cell ``src`` towards its neighbour
        ``dst``, ``omega_src + psi(r) (omega_dst - omega_src) / 2`` with
        ``r = (omega_src - omega_far) / (omega_dst - omega_src)`` and the far
        value ``omega_far = omega_dst - 2 grad(omega)_src . (x_dst - x_src)``
        clamped to the range of omega over ``src`` and its neighbours, so
        that the face value lies between omega_src and omega_dst. psi = 0 (the
        first-order value) unless ``src``, its neighbours and ``dst`` are all
        granular (phi >= 1/2), and on boundary faces (``src == dst``); psi is
        multiplied by ``weight`` (per face, in [0, 1]).
        """
        faces = self._faces_all
        a0, a1 = self._id0[faces], self._id1[faces]
        lo, hi, phi_min = w.copy(), w.copy(), phi.copy()
        for c, other in ((a0, a1), (a1, a0)):
            np.minimum.at(lo, c, w[other])
            np.maximum.at(hi, c, w[other])
            np.minimum.at(phi_min, c, phi[other])
        gx, gy = self._grad[0] @ w, self._grad[1] @ w
        centers, scheme = self._centers, self._limiter

        def value(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            d = centers[:, dst] - centers[:, src]
            far = np.clip(w[dst] - 2.0 * (gx[src] * d[0] + gy[src] * d[1]), lo[src], hi[src])
            jump = w[dst] - w[src]
            with np.errstate(invalid="ignore", divide="ignore"):
                r = np.where(jump != 0.0, (w[src] - far) / jump, 0.0)
            active = (phi_min[src] >= LIMITED_PHI_MIN) & (phi[dst] >= LIMITED_PHI_MIN) & (src != dst)
            active &= ~self._first_order
            psi = np.where(active, weight * tvd_limiter(r, scheme), 0.0)
            return w[src] + 0.5 * psi * jump, psi

        return value

    # -- time stepping --------------------------------------------------------------------
    def begin_step(self, t: float, dt: float) -> None:
        self.omega.updateOld()
        # phi.old is phi itself for a phase provider that keeps no old value
        self._phi_eff_old = np.maximum(np.asarray(self.phi.old.value, dtype=float), self.p["phi_floor"])
        self._first_order[:] = False

    def sweep(self, dt: float) -> float:
        before = np.array(self.omega.value, copy=True)
        self._update_coefficients(dt)
        # FiPy's upwind weights divide convection by diffusion: 0/0 on faces where
        # both vanish (walls, air) is expected and harmless there
        with np.errstate(invalid="ignore", divide="ignore"):
            self.equation.sweep(var=self.omega, dt=dt, solver=self.solver)
        change = float(np.max(np.abs(self.omega.value - before)))
        if self._limiter is not None and change <= self.tolerance:
            # a posteriori: a converged iterate that leaves [0, 1] turns the faces about the cells
            # that left it first order for the rest of the step, and the sweeps go on
            w = np.asarray(self.omega.value)
            tol = self.p["bounds_tolerance"]
            out = (w < -tol) | (w > 1.0 + tol)
            # the faces of the cells outside and of their neighbours, which feed them
            near = out.copy()
            faces = out[self._id0] | out[self._id1]
            near[self._id0[faces]] = True
            near[self._id1[faces]] = True
            touching = near[self._id0] | near[self._id1]
            if (touching & ~self._first_order).any():
                self._first_order |= touching
                self.first_order_faces_max = max(self.first_order_faces_max, int(self._first_order.sum()))
                return max(change, 2.0 * self.tolerance)
        return change

    def check(self) -> str | None:
        return fraction_bounds_problem("omega", self.omega.value, self.p["bounds_tolerance"])

    def advance(self, dt: float) -> None:
        w = np.asarray(self.omega.value)
        self.discharged += dt * float(np.sum(self.out_rate.value * self._volume * w))
        self.fed += dt * float(np.sum(self.in_source.value * self._volume))

    def rollback(self) -> None:
        self.omega.setValue(self.omega.old.value)
        self._update_coefficients(dt=None)

    def max_speed_per_size(self) -> float:
        """max over interior faces of the characteristic speed / cell distance (1/s).

        The speed is the chord slope ``|f(a) - f(b)| / |a - b|`` of the percolation
        flux function f(omega) = q(omega) omega (1 - omega) between the two
        cells (its derivative where they are equal), plus the bulk normal
        speed. The chord, not q itself, matters: with K = a + b/omega, q
        grows like 1/omega but the flux stays finite as omega -> 0. The inverse laws
        remain stiff: across [0, omega_min] their flux rises from 0 to a finite
        value, so a smeared coarse front carries chord speeds ~ 1/omega_min.
        Only faces between granular cells (phi >= 1/2 on both sides) count.
        """
        inner = self._interior
        if not inner.any():
            return 0.0
        w = np.asarray(self.omega.value)
        i0, i1 = self._id0[inner], self._id1[inner]
        shear = np.asarray(self.shear_rate.value)
        gn = np.abs(self._gn[inner])

        shear_f = 0.5 * (shear[i0] + shear[i1])

        def f(omega: np.ndarray) -> np.ndarray:
            return np.asarray(self.percolation.rate(omega, shear_f), dtype=float) * omega * (1.0 - omega)

        a, b = w[i0], w[i1]
        close = np.abs(b - a) < 1e-6
        lo = np.where(close, np.clip(np.minimum(a, b) - 1e-6, 0.0, 1.0), a)
        hi = np.where(close, np.clip(np.maximum(a, b) + 1e-6, 0.0, 1.0), b)
        chord = np.abs(f(hi) - f(lo)) / np.abs(hi - lo)
        # the scheme is implicit and bounded at any step: the rate serves accuracy, so it is
        # taken in the granular region only (both cells phi >= 1/2); in interface and air
        # cells the shear rate of the blended, air-like fluid is large and percolates nothing
        phi = np.asarray(self.phi.value, dtype=float)
        granular = np.minimum(phi[i0], phi[i1]) >= 0.5
        if not granular.any():
            return 0.0
        un = self._bulk_speed[inner]
        weight = self.p["percolation_cfl_weight"]
        return float(np.max(((weight * chord * gn + un) / self._distance[inner])[granular]))

    def target_sweeps(self) -> int | None:
        """:data:`LIMITED_TARGET_SWEEPS` with the limited advection, else None (the default)."""
        return LIMITED_TARGET_SWEEPS if self._limiter is not None else None

    # -- diagnostics ----------------------------------------------------------------------
    def fines_in_domain(self) -> float:
        """Volume of fines in the domain, sum of phi omega V (FiPy measure)."""
        return float(np.sum(self._phi_eff_now() * np.asarray(self.omega.value) * self._volume))

    def fines_balance(self) -> tuple[float, float]:
        """(in domain + discharged - fed, initial), for a conservation observer."""
        return self.fines_in_domain() + self.discharged - self.fed, self.initial_fines

    def conservation_error(self) -> float:
        """``|in domain + discharged - fed - initial| / initial``."""
        now, initial = self.fines_balance()
        return abs(now - initial) / initial

    def diagnostics(self) -> dict[str, float]:
        granular = np.asarray(self.phi.value) > 0.5
        w = np.asarray(self.omega.value)[granular] if granular.any() else np.asarray(self.omega.value)
        return {
            "fines_conservation_error": self.conservation_error(),
            "fines_initial": self.initial_fines,
            "fines_in_domain": self.fines_in_domain(),
            "fines_discharged": self.discharged,
            "fines_fed": self.fed,
            "omega_min": float(w.min()),
            "omega_max": float(w.max()),
            "numerical_diffusion_max_m2_s": self._num_diff,
            "physical_diffusion_max_m2_s": self._phys_diff,
            "limited_first_order_faces_max": self.first_order_faces_max,
        }

    def state(self) -> dict[str, np.ndarray]:
        return {
            "omega": np.array(self.omega.value),
            "ledger": np.array([self.initial_fines, self.discharged, self.fed]),
            "first_order_faces_max": np.array(self.first_order_faces_max),
        }

    def load_state(self, state: dict[str, np.ndarray]) -> None:
        self.omega.setValue(state["omega"])
        self.omega.updateOld()
        self.initial_fines, self.discharged, self.fed = (float(v) for v in state["ledger"])
        self.first_order_faces_max = int(state.get("first_order_faces_max", 0))
        self._update_coefficients(dt=None)
