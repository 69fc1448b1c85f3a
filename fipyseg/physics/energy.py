"""Fluctuating-energy balance for the granular temperature theta (MODEL.md §2, eq. 6).

    (3/2) rho_g (d theta/dt + u.grad theta) = eta_g gamma_dot^2 + div(kappa grad theta) - z

with the kinetic-theory closures of MODEL.md (**[project choice]**,
coefficients to calibrate):

    kappa = kappa0 rho_g dbar sqrt(theta)        conduction coefficient (kg/(m s))
    z     = zeta0 rho_g theta^(3/2) / dbar        dissipation (W/m^3)

Discretisation (finite volumes, FiPy terms, implicit Euler or quasi-steady):

- ``TransientTerm`` with coefficient (3/2) rho_g w, w the granular weight;
  dropped when ``dt = math.inf`` or ``steady = true`` (quasi-steady theta);
- advection in non-conservative upwind form: an ``UpwindConvectionTerm``
  on the face velocity of the flow (weighted by w on faces) minus the
  implicit source theta_P div_h(w u) (a :class:`_MatrixSourceTerm`, kept on
  the diagonal whatever its sign), so a uniform theta is advected exactly and
  the advective part of the matrix is an M-matrix (its diagonal is the sum of
  the inflow fluxes); no advective flux through the boundary or across the
  interface;
- conduction: ``DiffusionTerm`` with the face coefficient
  ``kappa0 rho_g dbar_f m(theta_P, theta_N)``, where
  ``m(a, b) = (2/3)(a^1.5 - b^1.5)/(a - b) = (2/3)(a + sqrt(ab) + b)/(sqrt(a) + sqrt(b))``
  is the chord mean of sqrt(theta) (Kirchhoff form: the face flux is the
  two-point flux of (2/3) kappa0 rho_g dbar theta^1.5, exact for that
  variable; it tends to sqrt(theta) when a = b). Lagged (Picard) within the
  sweeps;
- production and dissipation as implicit (matrix) sources plus explicit
  sources, linearised about the last sweep theta_k (``linearization``):

  ``"newton"`` (default): P ~ P_k + P'_k (theta - theta_k) with
  P' = (d eta_g/d theta) gamma_dot^2 from :meth:`Rheology.granular_viscosity`;
  the part with P' < 0 (Artoni) is implicit, a part with P' > 0 stays
  explicit. z ~ z_k + (3/2)(z_k / theta_k)(theta - theta_k), i.e. implicit
  coefficient (3/2) z_k / theta_k and explicit source + z_k / 2.
  ``"picard"``: P = P_k explicit, z = (z_k / theta_k) theta.

  In both, the implicit coefficients are >= 0 and the explicit sources are
  >= 0, so each sweep is an M-matrix solve with a non-negative right-hand
  side: theta > 0 at every sweep (positivity-preserving). The floor
  ``theta >= theta_min`` is then applied after each sweep (it binds only where
  nothing produces energy: a static zone decays towards theta_min).
  Newton's update is damped on the growing side only: theta may grow by at
  most ``max_increase`` (default 2) per sweep. Where the cap of eta_g is
  active, dP/dtheta = 0 and the undamped update jumps by orders of
  magnitude, and from there Newton cycles (measured in simple shear: 0.1 ->
  0.039 -> 23 -> 7.8 -> ... -> 0.040 -> 23); the damping changes the path of
  the sweeps, not the converged state. A decrease needs no damping: the
  solve is positivity-preserving.

  Why Newton: in simple shear at equilibrium, the slope of the production
  P(theta) = eta_g(theta) gamma_dot^2 of the Artoni law is
  ``-theta*/theta`` times P/theta against ``1.5`` z/theta for the
  dissipation, about 10 times larger; the Picard map theta -> P(theta)/(z/theta)
  then has a slope ``-(theta*/theta + 1/2)`` ~ -14 at the root and diverges;

- masking: w = phi in cells with ``phi >= phi_cut`` (the granular region),
  w = 0 in air cells, where a penalty row ``C (theta - theta_air) = 0``
  holds theta at ``theta_air`` exactly (the row has no neighbours: the face
  weights min(w_P, w_N) vanish on every face of an air cell, so the
  interface is insulated for conduction and advection alike and the matrix
  stays regular);
- boundaries: walls (and every boundary but ``top``) insulated; ``top``
  either insulated (``theta_top = None``) or a Dirichlet value
  ``theta_top`` (FiPy constraint), active only where the top cell is granular.

The terms above are what :meth:`GranularEnergy.build_equation` builds. Without
``theta_top`` the sweeps solve the same matrix and right-hand side assembled
as one :class:`~fipyseg.physics.face_flux.TwoPointTerm` (the upwind and
conduction fluxes on the faces, the transient term, the implicit coefficient
and the sources on the cells), several times faster;
``fipy_terms = True`` solves FiPy's terms (``tests/physics/test_energy.py``:
the same theta to 1e-12, steady and transient).

Without a ``rheology`` argument the production is eta gamma_dot^2 with eta
from the ``viscosity`` field (read from the previous sweep, explicit): a
Picard production, suitable only for rheologies that do not depend on theta.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import fipy as fp
import numpy as np

from ..core.fields import FieldRegistry
from ..core.registry import Param
from ..core.submodel import EnergyModel
from ..errors import SceneError
from ..geometry.mesh import face_cells
from ..solvers.krylov import LINEAR_SOLVER_PARAM
from .face_flux import CellCoefficientTerm, FaceFluxTerm, TwoPointTerm
from .mixture import Mixture
from .rheology import Rheology


class _MatrixSourceTerm(fp.ImplicitSourceTerm):
    """An ``ImplicitSourceTerm`` kept on the matrix diagonal whatever the sign of its coefficient.

    FiPy's own term moves a coefficient of the "wrong" sign to the right-hand
    side at the current value (a lagged, Picard part). The advective
    correction of eq. (6) is negative in cells whose upstream face is not
    counted (an inflow boundary, the free surface); it belongs in the matrix,
    where the diagonal as a whole stays >= the sum of the inflow fluxes.
    """

    def _getWeight(self, var: Any, transientGeomCoeff: Any = None, diffusionGeomCoeff: Any = None) -> dict:
        zeros = np.zeros(var.shape)
        return {"diagonal": np.ones(var.shape), "old value": zeros, "b vector": zeros, "new value": zeros}


def sqrt_chord_mean(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(2/3)(a^1.5 - b^1.5)/(a - b)`` for a, b >= 0 (m/s for theta in m^2/s^2), ``sqrt(a)`` at a = b.

    Written as ``(2/3)(a + sqrt(ab) + b)/(sqrt(a) + sqrt(b))``: no cancellation.
    """
    sa, sb = np.sqrt(np.maximum(a, 0.0)), np.sqrt(np.maximum(b, 0.0))
    den = sa + sb
    num = (2.0 / 3.0) * (sa * sa + sa * sb + sb * sb)
    return np.divide(num, den, out=np.zeros_like(num), where=den > 0.0)


class GranularEnergy(EnergyModel, name="granular_energy"):
    """The granular temperature ``theta`` (m^2/s^2) from eq. (6), in the granular region only.

    Parameters
    ----------
    rheology
        The rheology submodel of the scene (one of its submodels, already set
        up when this one links). Its :meth:`~Rheology.granular_viscosity`
        gives eta_g(theta) and d eta_g/d theta for the Newton linearisation of
        the production. ``None``: production from the ``viscosity`` field
        (explicit, lagged).
    initial
        Optional callable ``initial(x, y) -> theta`` (m^2/s^2) for the granular
        cells (default: ``theta_initial``).
    **params
        See :attr:`params`.
    """

    description = "fluctuating-energy balance for theta (eq. 6), Newton-linearised production and dissipation"
    requires = ("shear_rate",)
    provides = ("theta",)
    nonlinear = True
    params = {
        "kappa0": Param(
            1.0,
            float,
            0.0,
            None,
            unit="-",
            doc=r"conduction coefficient :math:`\kappa_0`, to calibrate (silo scenes: 10)",
        ),
        "zeta0": Param(
            1.0,
            float,
            0.0,
            None,
            open_low=True,
            unit="-",
            doc=r"dissipation coefficient :math:`\zeta_0`, to calibrate (silo scenes: 1)",
        ),
        "theta_air": Param(
            0.1, float, 0.0, None, open_low=True, unit="m^2/s^2", doc=r":math:`\theta` held in air cells"
        ),
        "theta_initial": Param(
            None,
            float,
            0.0,
            None,
            open_low=True,
            unit="m^2/s^2",
            doc=r"initial :math:`\theta` in the granular cells; default: ``theta_air``",
        ),
        "theta_min": Param(1e-6, float, 0.0, None, open_low=True, unit="m^2/s^2", doc=r"floor of :math:`\theta`"),
        "theta_top": Param(
            None,
            float,
            0.0,
            None,
            open_low=True,
            unit="m^2/s^2",
            doc=r"Dirichlet :math:`\theta` on ``top`` where the top cell is granular; default: none, insulated",
        ),
        "phi_cut": Param(0.5, float, 0.0, 1.0, open_low=True, doc=r"cells with :math:`\phi` below this are air"),
        "linearization": Param("newton", str, choices=("newton", "picard"), doc="of production and dissipation"),
        "max_increase": Param(
            2.0, float, 1.0, None, open_low=True, doc=r"largest factor by which :math:`\theta` may grow in one sweep"
        ),
        "steady": Param(False, bool, doc=r"quasi-steady :math:`\theta`: no transient term whatever the step"),
        "tolerance": Param(
            1e-8, float, 0.0, 1.0, open_low=True, doc=r"sweep tolerance on :math:`\max|\Delta\theta|/\theta`"
        ),
        "linear_solver": LINEAR_SOLVER_PARAM,
    }

    def __init__(
        self,
        *,
        rheology: Rheology | None = None,
        initial: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
        **params: Any,
    ) -> None:
        full = self.resolve_params(params, "energy")
        super().__init__(**full)
        self.rheology = rheology
        self.initial = initial
        if rheology is None:
            self.requires = ("shear_rate", "viscosity")
            self.lagged = ("viscosity",)
        self.n_sweeps = 0

    # -- set-up -------------------------------------------------------------------------
    def setup(self, mesh: Any, fields: FieldRegistry, context: dict[str, Any]) -> None:
        super().setup(mesh, fields, context)
        mix = context.get("mixture")
        if not isinstance(mix, Mixture):
            raise SceneError("energy", "granular_energy needs the scene's mixture (context['mixture'])")
        self.mixture = mix
        self.rho_g = float(mix.rho_bulk)
        m = mesh.mesh
        x, y = m.cellCenters.value
        p = self.p
        if p["theta_air"] < p["theta_min"]:
            raise SceneError("energy.theta_air", f"must be >= theta_min = {p['theta_min']:g} m^2/s^2")
        t0 = p["theta_air"] if p["theta_initial"] is None else p["theta_initial"]
        value = np.full(m.numberOfCells, t0) if self.initial is None else np.asarray(self.initial(x, y), dtype=float)
        self.theta = fp.CellVariable(mesh=m, name="theta", value=value, hasOld=True)
        fields.provide("theta", self.theta, self.name)

    def link(self) -> None:
        m = self.mesh.mesh
        f = self.fields
        p = self.p
        if self.rheology is not None and self.rheology.fields is None:
            raise SceneError("energy", "the rheology given to granular_energy must be one of the scene's submodels")
        self.phi = f["phi"] if "phi" in f else None
        self.shear_rate = f["shear_rate"]
        self.face_velocity = f["face_velocity"] if "face_velocity" in f else None
        self.viscosity = f["viscosity"] if self.rheology is None else None

        fc = face_cells(m)
        self._interior, self._id0, self._id1 = fc.interior, fc.id0, fc.id1
        self._normals, self._area, self._volume = fc.normals, fc.area, fc.volume

        nc, nf = m.numberOfCells, m.numberOfFaces
        self.transient_coeff = fp.CellVariable(mesh=m, value=0.0)  # kg/m^3
        self.conv_coeff = fp.FaceVariable(mesh=m, rank=1, value=np.zeros((2, nf)))  # kg/(m^2 s)
        self.diff_coeff = fp.FaceVariable(mesh=m, value=0.0)  # kg/(m s)
        self.implicit_coeff = fp.CellVariable(mesh=m, value=0.0)  # kg/(m^3 s)
        self.explicit_source = fp.CellVariable(mesh=m, value=0.0)  # W/m^3
        self._weight = np.ones(nc)
        self._granular = np.ones(nc, dtype=bool)

        self._top = None
        if p["theta_top"] is not None:
            if "top" not in self.mesh.boundaries or not np.any(self.mesh.boundaries["top"]):
                raise SceneError("energy.theta_top", "the mesh has no 'top' boundary")
            self._top = np.asarray(self.mesh.boundaries["top"], dtype=bool)
            self.theta.constrain(p["theta_top"], where=self.mesh.face_mask("top"))

        self.equation_transient = self.build_equation(transient=True)
        self.equation_steady = self.build_equation(transient=False)
        # the same equation as one TwoPointTerm (upwind advection and conduction on the faces, the
        # transient term, the implicit coefficient and the source on the cells), assembled in one
        # pass; FiPy's terms carry the Dirichlet constraint on 'top' (fipy_terms then stays True)
        # A / d of the interior faces (m, or m^2/rad axisymmetric): conduction only crosses those
        self._area_per_distance = np.where(self._interior, self._area / np.asarray(m._cellDistances), 0.0)
        self._cells = CellCoefficientTerm(nc, var=self.theta)
        self._faces = FaceFluxTerm(nf, var=self.theta)
        self.equation_direct = TwoPointTerm(self._cells, self._faces, var=self.theta)
        self.fipy_terms = self._top is not None
        self.solver = self.solvers().transport_solver(self.p["linear_solver"])
        self._update_mask()
        self.theta.setValue(np.where(self._granular, self.theta.value, p["theta_air"]))

    def build_equation(self, transient: bool = True) -> Any:
        """Eq. (6) as FiPy terms on this submodel's coefficient variables."""
        lhs = (
            fp.UpwindConvectionTerm(coeff=self.conv_coeff)  # (3/2) rho w u.grad theta, with the source below
            + _MatrixSourceTerm(coeff=self.implicit_coeff)  # linearised sinks, penalty, advective correction
        )
        if transient:
            lhs = fp.TransientTerm(coeff=self.transient_coeff) + lhs
        return lhs == fp.DiffusionTerm(coeff=self.diff_coeff) + self.explicit_source

    # -- coefficients -------------------------------------------------------------------
    def _phi_values(self) -> np.ndarray:
        if self.phi is None:
            return np.ones(self.mesh.mesh.numberOfCells)
        return np.clip(np.asarray(self.phi.value, dtype=float), 0.0, 1.0)

    def _update_mask(self) -> None:
        phi = self._phi_values()
        self._granular = phi >= self.p["phi_cut"]
        self._weight = np.where(self._granular, phi, 0.0)

    def diameter(self) -> np.ndarray:
        """dbar per cell (m): from the rheology, else the ``mean_diameter`` field, else the initial mixture."""
        nc = self.mesh.mesh.numberOfCells
        if self.rheology is not None:
            try:
                return np.broadcast_to(np.asarray(self.rheology.diameter(), dtype=float), (nc,))
            except SceneError:
                pass
        if "mean_diameter" in self.fields:
            return np.asarray(self.fields["mean_diameter"].value, dtype=float)
        return np.full(nc, self.mixture.mean_diameter())

    def production(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """P = eta_g gamma_dot^2 (W/m^3) and dP/dtheta (kg/(m^3 s)) per cell at ``theta``."""
        gd2 = np.asarray(self.shear_rate.value, dtype=float) ** 2
        if self.rheology is None:
            eta = np.asarray(self.viscosity.value, dtype=float)
            return eta * gd2, np.zeros_like(eta)
        eta, deta = self.rheology.granular_viscosity(theta)
        return eta * gd2, deta * gd2

    def dissipation(self, theta: np.ndarray) -> np.ndarray:
        """z = zeta0 rho_g theta^1.5 / dbar (W/m^3) per cell."""
        return self.p["zeta0"] * self.rho_g * np.maximum(theta, 0.0) ** 1.5 / self.diameter()

    def _update_coefficients(self) -> None:
        """Every coefficient at the current iterate theta_k."""
        p = self.p
        self._update_mask()
        w = self._weight
        th = np.maximum(np.asarray(self.theta.value, dtype=float), p["theta_min"])
        i0, i1, inner = self._id0, self._id1, self._interior
        c = 1.5 * self.rho_g
        d = self.diameter()

        w_f = np.where(inner, np.minimum(w[i0], w[i1]), w[i0])

        # conduction, Kirchhoff chord mean of sqrt(theta) at the faces
        th_b = th[i1].copy()
        if self._top is not None:
            th_b[self._top] = p["theta_top"]
        d_f = 0.5 * (d[i0] + d[i1])
        conduction = w_f * p["kappa0"] * self.rho_g * d_f * sqrt_chord_mean(th[i0], th_b)

        # advection, non-conservative upwind: F (theta_up - theta_P) summed over the faces
        div = np.zeros_like(th)
        un = np.zeros_like(conduction)
        if self.face_velocity is not None:
            un = (np.asarray(self.face_velocity.value) * self._normals).sum(axis=0)
            un = np.where(inner, c * w_f * un, 0.0)
            flux = un * self._area
            np.add.at(div, i0[inner], flux[inner])
            np.add.at(div, i1[inner], -flux[inner])
            div /= self._volume
        correction = -div  # implicit coefficient of theta_P: minus the discrete divergence of (c w u)

        # production and dissipation, linearised about theta_k
        prod, dprod = self.production(th)
        z = self.dissipation(th)
        if p["linearization"] == "newton":
            implicit = w * (np.maximum(-dprod, 0.0) + 1.5 * z / th)
            explicit = w * (prod + np.maximum(-dprod, 0.0) * th + 0.5 * z)
        else:
            implicit = w * z / th
            explicit = w * prod

        # air cells: penalty row C (theta - theta_air) = 0, C the dissipation scale at theta_air
        air = ~self._granular
        penalty = 1.5 * p["zeta0"] * self.rho_g * math.sqrt(p["theta_air"]) / d
        implicit = implicit + np.where(air, penalty, 0.0)
        explicit = explicit + np.where(air, penalty * p["theta_air"], 0.0)

        # with the correction, the advective diagonal is the sum of the counted inflow fluxes
        # (>= 0) and the off-diagonal entries are minus those fluxes: an M-matrix. The coefficients go
        # to the equation that the sweep solves: FiPy's terms or the TwoPointTerm
        if self.fipy_terms:
            self.transient_coeff.setValue(c * w)
            self.diff_coeff.setValue(conduction)
            self.conv_coeff.setValue(un * self._normals)
            self.implicit_coeff.setValue(implicit + correction)
            self.explicit_source.setValue(explicit)
        else:
            faces, cells = self._faces, self._cells
            faces.clear()
            faces.add_diffusion(conduction * self._area_per_distance)
            faces.add_upwind(un * self._area)
            cells.transient[:] = cells.transient_old[:] = c * w
            cells.implicit[:] = implicit + correction
            cells.source[:] = explicit

    # -- time stepping --------------------------------------------------------------------
    def begin_step(self, t: float, dt: float) -> None:
        self.theta.updateOld()

    def sweep(self, dt: float) -> float:
        """One linearised solve of eq. (6); return max over granular cells of ``|dtheta| / theta_k`` (-)."""
        p = self.p
        before = np.maximum(np.array(self.theta.value, dtype=float), p["theta_min"])
        self._update_coefficients()
        steady = p["steady"] or not math.isfinite(dt)
        if self.fipy_terms:
            eq = self.equation_steady if steady else self.equation_transient
        else:
            eq = self.equation_direct
            if steady:
                self._cells.transient[:] = self._cells.transient_old[:] = 0.0
        with np.errstate(invalid="ignore", divide="ignore"):
            if steady:
                eq.solve(var=self.theta, solver=self.solver)
            else:
                eq.solve(var=self.theta, dt=dt, solver=self.solver)
        new = np.asarray(self.theta.value, dtype=float)
        if not np.all(np.isfinite(new)):
            return math.inf
        new = np.clip(new, p["theta_min"], p["max_increase"] * before)
        self.theta.setValue(np.where(self._granular, new, p["theta_air"]))
        self.n_sweeps += 1
        g = self._granular
        if not g.any():
            return 0.0
        return float(np.max(np.abs(np.asarray(self.theta.value)[g] - before[g]) / before[g]))

    def check(self) -> str | None:
        th = np.asarray(self.theta.value)
        if not np.all(np.isfinite(th)):
            return "theta is not finite"
        if th.min() < self.p["theta_min"] * (1.0 - 1e-12):
            return f"theta fell below theta_min (min {th.min():.3g})"
        return None

    def rollback(self) -> None:
        self.theta.setValue(self.theta.old.value)

    # -- diagnostics and persistence ----------------------------------------------------
    def diagnostics(self) -> dict[str, float]:
        """Mean (phi- and volume-weighted), min and max of theta over the granular region (m^2/s^2)."""
        self._update_mask()
        g = self._granular
        th = np.asarray(self.theta.value, dtype=float)
        if not g.any():
            return {"theta_mean": math.nan, "theta_min": math.nan, "theta_max": math.nan, "theta_floored_cells": 0}
        wv = self._weight[g] * self._volume[g]
        return {
            "theta_mean": float(np.sum(wv * th[g]) / np.sum(wv)),
            "theta_min": float(th[g].min()),
            "theta_max": float(th[g].max()),
            "theta_floored_cells": float(np.sum(th[g] <= self.p["theta_min"])),
        }

    def state(self) -> dict[str, np.ndarray]:
        return {"theta": np.array(self.theta.value, dtype=float)}

    def load_state(self, state: dict[str, np.ndarray]) -> None:
        self.theta.setValue(np.asarray(state["theta"], dtype=float))
        self.theta.updateOld()
