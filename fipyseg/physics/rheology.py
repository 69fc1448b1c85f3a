"""Viscosity of the two-phase pseudo-fluid (MODEL.md §2, eqs. 3 and 5).

Every rheology provides the ``viscosity`` field, the blend of eq. (3),

    eta = eta_air + (eta_g - eta_air) phi,

with ``phi`` the granular indicator (read from the ``phi`` field when a
submodel provides it, else phi = 1 everywhere, clipped to [0, 1]) and
``eta_g`` the granular viscosity of the chosen law:

- ``constant_viscosity``: a constant ``eta_g`` (for verification);
- ``artoni``: the granular-temperature law of Artoni et al. (2009), eq. (5),
  ``eta_g = eta0 rho_g dbar^2 exp(k_theta g dbar / theta)``, capped at
  ``eta_max`` with theta floored at ``theta_min`` (MODEL.md project choice);
- ``mu_i``: the regularised mu(I) law of Jop, Forterre & Pouliquen (2006).

The field is recomputed at every sweep from the current fields. Fields that
the flow provides (``shear_rate``, ``pressure``) are declared ``lagged``: the
rheology may sweep before or after the flow, so the flow-rheology coupling
loop is allowed by :func:`fipyseg.core.sweep.dependency_order`; the loop is
a Picard iteration that the SweepManager repeats until every residual is
below tolerance. ``relaxation`` < 1 under-relaxes the viscosity update in
``log eta`` between sweeps (it changes the iteration, not the converged
state).

:meth:`Rheology.granular_viscosity` gives ``eta_g`` and its derivative with
respect to theta per cell: the energy submodel uses it to linearise its
production term by Newton.
"""

from __future__ import annotations

import math
from typing import Any

import fipy as fp
import numpy as np

from ..core.fields import FieldRegistry
from ..core.registry import Param
from ..core.submodel import Submodel
from ..errors import SceneError
from .mixture import Mixture

#: dynamic viscosity of air at room temperature (Pa s)
AIR_VISCOSITY = 1.8e-5


class Rheology(Submodel):
    """Base of the rheologies: the blended ``viscosity`` field of eq. (3).

    Subclasses implement :meth:`granular_viscosity`. Not registered itself.

    Parameters
    ----------
    **params
        See :attr:`params` (``air_viscosity`` in Pa s, ``relaxation``, ``tolerance``).
    """

    role = "rheology"
    provides = ("viscosity",)
    nonlinear = True
    params = {
        "air_viscosity": Param(
            AIR_VISCOSITY,
            float,
            0.0,
            None,
            open_low=True,
            unit="Pa s",
            doc=r":math:`\eta_a` of eq. (3); 1.8e-5 Pa s is air, a larger value may be used for conditioning (silo "
            "scenes: 1e-2)",
        ),
        "relaxation": Param(
            1.0,
            float,
            0.0,
            1.0,
            open_low=True,
            doc=r"under-relaxation of the update in :math:`\ln\eta` between sweeps (1: none)",
        ),
        "tolerance": Param(1e-6, float, 0.0, 1.0, open_low=True, doc=r"sweep tolerance on :math:`\max|\Delta\ln\eta|`"),
    }

    def __init__(self, **params: Any) -> None:
        full = self.resolve_params(params, "rheology")
        super().__init__(**full)
        self.mixture: Mixture | None = None
        self.phi = None
        self._saved = None

    # -- set-up -------------------------------------------------------------------------
    def setup(self, mesh: Any, fields: FieldRegistry, context: dict[str, Any]) -> None:
        super().setup(mesh, fields, context)
        m = mesh.mesh
        self.mixture = context.get("mixture")
        self.n_cells = m.numberOfCells
        self.viscosity = fp.CellVariable(mesh=m, name="viscosity", value=self.p["air_viscosity"])
        fields.provide("viscosity", self.viscosity, self.name)

    def link(self) -> None:
        self.phi = self.fields["phi"] if "phi" in self.fields else None
        self.viscosity.setValue(self.blended_viscosity())
        self._saved = np.array(self.viscosity.value, dtype=float)

    def require_mixture(self) -> Mixture:
        """The scene's mixture (from the set-up context); :class:`SceneError` if there is none."""
        if self.mixture is None:
            raise SceneError("rheology", f"{self.name!r} needs the scene's mixture (context['mixture'])")
        return self.mixture

    # -- the law ------------------------------------------------------------------------
    def granular_viscosity(self, theta: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Granular viscosity ``eta_g`` (Pa s) and ``d eta_g / d theta`` (Pa s^3/m^2) per cell.

        Parameters
        ----------
        theta
            Granular temperature per cell (m^2/s^2); default: the ``theta`` field
            (ignored by laws that do not depend on theta, whose derivative is 0).
        """
        raise NotImplementedError

    def diameter(self) -> np.ndarray:
        """Particle diameter used by the law, per cell (m): the mixture's initial mean diameter."""
        return np.full(self.n_cells, self.require_mixture().mean_diameter())

    def phi_values(self) -> np.ndarray:
        """The granular indicator per cell, clipped to [0, 1] (1 without a ``phi`` field)."""
        if self.phi is None:
            return np.ones(self.n_cells)
        return np.clip(np.asarray(self.phi.value, dtype=float), 0.0, 1.0)

    def blended_viscosity(self) -> np.ndarray:
        """eta = eta_air + (eta_g - eta_air) phi per cell (Pa s), eq. (3), from the current fields."""
        eta_g, _ = self.granular_viscosity()
        eta_air = self.p["air_viscosity"]
        return eta_air + (eta_g - eta_air) * self.phi_values()

    # -- time stepping ------------------------------------------------------------------
    def begin_step(self, t: float, dt: float) -> None:
        self._saved = np.array(self.viscosity.value, dtype=float)

    def sweep(self, dt: float) -> float:
        """Recompute the viscosity field; return max ``|ln eta_new - ln eta_previous|`` (-)."""
        before = np.array(self.viscosity.value, dtype=float)
        target = self.blended_viscosity()
        if not np.all(np.isfinite(target)) or np.any(target <= 0.0):
            return math.inf
        alpha = self.p["relaxation"]
        new = target if alpha == 1.0 else np.exp((1.0 - alpha) * np.log(before) + alpha * np.log(target))
        self.viscosity.setValue(new)
        return float(np.max(np.abs(np.log(new) - np.log(before))))

    def check(self) -> str | None:
        eta = np.asarray(self.viscosity.value)
        if not np.all(np.isfinite(eta)) or np.any(eta <= 0.0):
            return "viscosity is not finite and positive"
        return None

    def rollback(self) -> None:
        if self._saved is not None:
            self.viscosity.setValue(self._saved)

    # -- diagnostics and persistence ----------------------------------------------------
    def diagnostics(self) -> dict[str, float]:
        eta_g, _ = self.granular_viscosity()
        granular = self.phi_values() >= 0.5
        vals = eta_g[granular] if granular.any() else eta_g
        return {"eta_g_min_Pa_s": float(vals.min()), "eta_g_max_Pa_s": float(vals.max())}

    def state(self) -> dict[str, np.ndarray]:
        return {"viscosity": np.array(self.viscosity.value, dtype=float)}

    def load_state(self, state: dict[str, np.ndarray]) -> None:
        self.viscosity.setValue(np.asarray(state["viscosity"], dtype=float))
        self._saved = np.array(self.viscosity.value, dtype=float)


class ConstantViscosity(Rheology, name="constant_viscosity"):
    """A constant granular viscosity ``eta_g`` (Pa s), for verification."""

    description = "constant granular viscosity, blended with air by phi (eq. 3)"
    params = {
        "eta_g": Param(1.0, float, 0.0, None, open_low=True, unit="Pa s", doc=r"the granular viscosity :math:`\eta_g`"),
    }

    def granular_viscosity(self, theta: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``eta_g`` = the parameter (Pa s) in every cell, and a zero derivative."""
        return np.full(self.n_cells, self.p["eta_g"]), np.zeros(self.n_cells)


class ArtoniRheology(Rheology, name="artoni"):
    """Granular-temperature viscosity of Artoni et al. (2009), MODEL.md eq. (5).

    ``eta_g = eta0 rho_g dbar^2 exp(theta_star / theta)``, ``theta_star = k_theta g dbar``,
    with ``eta0 = 0.2`` 1/s and ``k_theta = 100`` (the reference paper's values),
    ``rho_g`` the bulk density of the mixture (kg/m^3) and ``dbar`` the mean
    diameter (m). **[project choice]** theta is floored at ``theta_min`` and
    ``eta_g <= eta_max``, so that ``exp`` never overflows; a static zone is a
    very viscous one. ``cap = "smooth"`` (default) blends the law with the cap
    harmonically, ``eta_g = 1 / (1 / eta_A + 1 / eta_max)`` (evaluated in
    logarithms, so it never overflows): eta_g and its derivative are
    continuous, which the Newton linearisation of the energy balance needs
    (at the kink of a hard cap, dP/dtheta jumps from 0 to its largest value
    and the sweeps cycle between both sides: measured in the silo start-up).
    ``cap = "hard"``: the exponent is clipped at ``ln(eta_max / (eta0 rho_g dbar^2))``.

    **[project choice]** ``friction_limit`` = mu_c > 0 adds a Coulomb bound on
    the shear stress, ``|tau| <= mu_c p``: ``eta_g = 1 / (1 / eta + 1 / eta_c)``
    with ``eta_c = mu_c max(p, 0) / sqrt(gamma_dot^2 + gamma_min^2) + eta_min``
    (:meth:`coulomb_viscosity`; ``p`` and ``gamma_dot`` lagged, from the last
    flow sweep). The law alone has no yield: material at rest is at the cap
    however steep its free surface, so a funnel-flow crater keeps vertical
    walls and the outlet draws air (a coarse funnel-flow discharge without
    the bound slows down early on and takes far more steps to reach 50 %
    discharged). Under the bound a face steeper than the friction angle
    yields and avalanches, while deep static material (high ``p``, small shear rate)
    keeps the capped viscosity. Requires then ``shear_rate`` and ``pressure``.

    ``coupling = "one_way"`` (the paper): ``dbar`` is the mean diameter of the
    initial mixture. ``"two_way"``: ``dbar = omega d_f + (1 - omega) d_c`` from
    the local ``omega`` field (clipped to [0, 1]); the submodel then also
    provides the ``mean_diameter`` field (m).

    Requires the ``theta`` field (the ``granular_energy`` submodel).
    """

    description = "Artoni et al. (2009) viscosity exp(k_theta g d / theta), capped (eq. 5)"
    params = {
        "eta0": Param(0.2, float, 0.0, None, open_low=True, unit="1/s", doc=r":math:`\eta_0` of eq. (5)"),
        "k_theta": Param(100.0, float, 0.0, None, unit="-", doc=r":math:`\theta^* = k_\theta g\bar d`"),
        "gravity": Param(
            None,
            float,
            0.0,
            None,
            unit="m/s^2",
            doc=r":math:`g` in :math:`\theta^*`; default: the scene's, ``scene.gravity``",
        ),
        "eta_max": Param(
            1e5, float, 0.0, None, open_low=True, unit="Pa s", doc=r"cap :math:`\eta_{\max}` of :math:`\eta_g`"
        ),
        "theta_min": Param(1e-6, float, 0.0, None, open_low=True, unit="m^2/s^2", doc=r"floor of :math:`\theta`"),
        "cap": Param(
            "smooth",
            str,
            choices=("smooth", "hard"),
            doc=r"``smooth``: the harmonic blend :math:`\eta_g = 1/(1/\eta_A + 1/\eta_{\max})`; ``hard``: clip at "
            r":math:`\eta_{\max}`",
        ),
        "coupling": Param(
            "one_way",
            str,
            choices=("one_way", "two_way"),
            doc=r":math:`\bar d` of the initial mixture, or :math:`\omega d_f + (1-\omega) d_c` from the local "
            "``omega`` (then also provides ``mean_diameter``)",
        ),
        "friction_limit": Param(
            0.0,
            float,
            0.0,
            None,
            doc=r":math:`\mu_c` of the Mohr–Coulomb bound :math:`|\tau| \le c + \mu_c p`, blended as "
            r":math:`1/\eta_g = 1/\eta + 1/\eta_c` (0: no bound; above 0 the submodel requires ``shear_rate`` and "
            "``pressure``)",
        ),
        "shear_rate_min": Param(
            1e-3,
            float,
            0.0,
            None,
            open_low=True,
            unit="1/s",
            doc=r"regularisation of :math:`|\dot\gamma|` in the bound",
        ),
        "cohesion": Param(
            0.0, float, 0.0, None, unit="Pa", doc=r":math:`c` of the bound (its yield stress at :math:`p = 0`)"
        ),
        "eta_min": Param(
            1e-3, float, 0.0, None, open_low=True, unit="Pa s", doc=r"floor of the bound's viscosity :math:`\eta_c`"
        ),
    }

    def __init__(self, **params: Any) -> None:
        super().__init__(**params)
        two_way = self.p["coupling"] == "two_way"
        # instance attributes: what the scene's dependency order sees
        requires = ("theta", "omega") if two_way else ("theta",)
        if self.p["friction_limit"] > 0.0:
            requires += ("shear_rate", "pressure")
            self.lagged = ("shear_rate", "pressure")
        self.requires = requires
        self.provides = ("viscosity", "mean_diameter") if two_way else ("viscosity",)
        self.theta = None
        self.omega = None
        self.shear_rate = None
        self.pressure = None

    def setup(self, mesh: Any, fields: FieldRegistry, context: dict[str, Any]) -> None:
        super().setup(mesh, fields, context)
        self.gravity_param()
        mix = self.require_mixture()
        self.rho_g = float(mix.rho_bulk)
        if "mean_diameter" in self.provides:
            self.mean_diameter = fp.CellVariable(mesh=mesh.mesh, name="mean_diameter", value=mix.mean_diameter())
            fields.provide("mean_diameter", self.mean_diameter, self.name)

    def link(self) -> None:
        self.theta = self.fields["theta"]
        if "omega" in self.requires:
            self.omega = self.fields["omega"]
        if "pressure" in self.requires:
            self.shear_rate = self.fields["shear_rate"]
            self.pressure = self.fields["pressure"]
        super().link()

    def diameter(self) -> np.ndarray:
        """dbar per cell (m): initial mixture (one-way) or ``omega d_f + (1 - omega) d_c`` (two-way)."""
        mix = self.require_mixture()
        if self.omega is None:
            return np.full(self.n_cells, mix.mean_diameter())
        w = np.clip(np.asarray(self.omega.value, dtype=float), 0.0, 1.0)
        return w * mix.d_fine + (1.0 - w) * mix.d_coarse

    def granular_viscosity(self, theta: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """eta_g (Pa s) and d eta_g / d theta (Pa s^3/m^2) per cell, eq. (5) with cap and floor.

        The derivative is zero where the floor is active. With the hard cap it
        is ``-eta_g theta_star / theta^2`` (negative) below the cap and zero
        on it; with the smooth cap ``-eta_g s theta_star / theta^2``, with
        ``s = eta_g / eta_A`` in (0, 1].
        """
        p = self.p
        th = np.asarray(self.theta.value if theta is None else theta, dtype=float)
        th = np.broadcast_to(th, (self.n_cells,))
        d = self.diameter()
        theta_c = np.maximum(th, p["theta_min"])
        theta_star = p["k_theta"] * p["gravity"] * d
        prefactor = p["eta0"] * self.rho_g * d**2
        exponent = theta_star / theta_c
        exponent_max = np.log(p["eta_max"] / prefactor)  # < 0 when even theta -> inf exceeds the cap
        if p["cap"] == "smooth":
            # eta_g = eta_max / (1 + e^x); share s = eta_g / eta_A = 1 / (1 + e^-x)
            x = exponent_max - exponent  # ln(eta_max / eta_A)
            eta = p["eta_max"] * np.exp(-np.logaddexp(0.0, x))
            share = np.exp(-np.logaddexp(0.0, -x))
            deta = np.where(th > p["theta_min"], -eta * share * theta_star / theta_c**2, 0.0)
        else:
            capped = exponent >= exponent_max
            eta = prefactor * np.exp(np.minimum(exponent, exponent_max))
            free = ~capped & (th > p["theta_min"])
            deta = np.where(free, -eta * theta_star / theta_c**2, 0.0)
        if self.pressure is None:
            return eta, deta
        # Coulomb bound, blended harmonically: 1/eta_g = 1/eta + 1/eta_c, so that
        # d eta_g / d theta = (eta_g / eta)^2 d eta / d theta
        bound = self.coulomb_viscosity()
        total = 1.0 / (1.0 / eta + 1.0 / bound)
        return total, deta * (total / eta) ** 2

    def coulomb_viscosity(self) -> np.ndarray:
        """``eta_c = (c + mu_c max(p, 0)) / sqrt(gamma_dot^2 + gamma_min^2) + eta_min`` per cell (Pa s).

        The Mohr-Coulomb limit of the shear stress, ``|tau| <= c + mu_c p``
        (``c`` = ``cohesion``), from the last flow sweep's pressure and shear rate.
        """
        p = self.p
        gd = np.abs(np.asarray(self.shear_rate.value, dtype=float))
        pr = np.maximum(np.asarray(self.pressure.value, dtype=float), 0.0)
        return (p["cohesion"] + p["friction_limit"] * pr) / np.sqrt(gd**2 + p["shear_rate_min"] ** 2) + p["eta_min"]

    def sweep(self, dt: float) -> float:
        residual = super().sweep(dt)
        if "mean_diameter" in self.provides:
            self.mean_diameter.setValue(self.diameter())
        return residual

    def diagnostics(self) -> dict[str, float]:
        out = super().diagnostics()
        th = np.maximum(np.asarray(self.theta.value, dtype=float), self.p["theta_min"])
        d = self.diameter()
        prefactor = self.p["eta0"] * self.rho_g * d**2
        capped = self.p["k_theta"] * self.p["gravity"] * d / th >= np.log(self.p["eta_max"] / prefactor)
        granular = self.phi_values() >= 0.5
        out["eta_g_capped_fraction"] = float(capped[granular].mean()) if granular.any() else 0.0
        return out


class MuIRheology(Rheology, name="mu_i"):
    """Regularised mu(I) law (Jop, Forterre & Pouliquen 2006, Nature 441, 727-730).

    ``mu(I) = mu_s + (mu_2 - mu_s) / (I0 / I + 1)``, ``I = gamma_dot d / sqrt(p / rho_s)``,
    ``eta_g = mu(I) p / sqrt(gamma_dot^2 + gamma_min^2)``, clipped to
    ``[eta_min, eta_max]``, with the pressure ``p`` floored at 0 (Pa), the
    shear rate ``gamma_dot = |gamma_dot|`` (1/s) and ``gamma_min`` =
    ``shear_rate_min`` (1/s) the regularisation. ``mu`` is evaluated as
    ``mu_s + (mu_2 - mu_s) a / (a + b)`` with ``a = gamma_dot d`` and
    ``b = I0 sqrt(p / rho_s)``, which is the same law and finite at I = 0 and
    I = inf (``mu_s`` where both vanish).

    Defaults for glass beads as given to this project from Jop et al. (2006):
    ``mu_s = tan(20.9 deg)``, ``mu_2 = tan(32.76 deg)``, ``I0 = 0.279``; the
    particle density ``rho_s`` = 2500 kg/m^3 is a generic glass value (check
    the paper's before relying on it). ``particle_diameter`` defaults to the mean
    diameter of the initial mixture. The cap ``eta_max`` plays the role of the
    maximum viscosity of the Basilisk ``granular.h`` sandbox (Lagrée, Staron &
    Popinet 2011); ``eta_min`` is a numerical floor for p <= 0 (free surface).

    Requires ``shear_rate`` and ``pressure`` (both lagged: read from the
    previous sweep of the flow).
    """

    description = "regularised mu(I) law of Jop, Forterre & Pouliquen (2006)"
    requires = ("shear_rate", "pressure")
    lagged = ("shear_rate", "pressure")
    params = {
        "mu_s": Param(
            math.tan(math.radians(20.9)),
            float,
            0.0,
            None,
            doc=r"static friction coefficient :math:`\mu_s` (default :math:`\tan 20.9°`)",
        ),
        "mu_2": Param(
            math.tan(math.radians(32.76)),
            float,
            0.0,
            None,
            doc=r"limiting friction coefficient :math:`\mu_2` (default :math:`\tan 32.76°`)",
        ),
        "i0": Param(0.279, float, 0.0, None, open_low=True, doc=":math:`I_0`"),
        "particle_density": Param(
            2500.0, float, 0.0, None, open_low=True, unit="kg/m^3", doc=r"particle density :math:`\rho_s` in :math:`I`"
        ),
        "particle_diameter": Param(
            None,
            float,
            0.0,
            None,
            open_low=True,
            unit="m",
            doc=":math:`d` in :math:`I`; default: the mean diameter of the initial mixture",
        ),
        "shear_rate_min": Param(
            1e-3, float, 0.0, None, open_low=True, unit="1/s", doc=r"regularisation :math:`\dot\gamma_{\min}`"
        ),
        "eta_max": Param(1e5, float, 0.0, None, open_low=True, unit="Pa s", doc=r"upper bound of :math:`\eta_g`"),
        "eta_min": Param(
            1e-3,
            float,
            0.0,
            None,
            open_low=True,
            unit="Pa s",
            doc=r"lower bound of :math:`\eta_g` (where :math:`p \le 0`: the free surface)",
        ),
    }

    def setup(self, mesh: Any, fields: FieldRegistry, context: dict[str, Any]) -> None:
        super().setup(mesh, fields, context)
        d = self.p["particle_diameter"]
        self.d = float(self.require_mixture().mean_diameter() if d is None else d)
        if self.p["eta_min"] > self.p["eta_max"]:
            raise SceneError("rheology.eta_min", "must not exceed eta_max")

    def link(self) -> None:
        self.shear_rate = self.fields["shear_rate"]
        self.pressure = self.fields["pressure"]
        super().link()

    def diameter(self) -> np.ndarray:
        """d per cell (m)."""
        return np.full(self.n_cells, self.d)

    def friction(self, shear_rate: np.ndarray, pressure: np.ndarray) -> np.ndarray:
        """mu(I) (-) for shear rate (1/s) and pressure (Pa, floored at 0)."""
        p = self.p
        a = np.abs(np.asarray(shear_rate, dtype=float)) * self.d
        b = p["i0"] * np.sqrt(np.maximum(np.asarray(pressure, dtype=float), 0.0) / p["particle_density"])
        total = a + b
        frac = np.divide(a, total, out=np.zeros_like(total), where=total > 0.0)
        return p["mu_s"] + (p["mu_2"] - p["mu_s"]) * frac

    def granular_viscosity(self, theta: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """eta_g (Pa s) from the current shear rate and pressure fields; derivative 0 (no theta)."""
        p = self.p
        gd = np.abs(np.asarray(self.shear_rate.value, dtype=float))
        pr = np.maximum(np.asarray(self.pressure.value, dtype=float), 0.0)
        eta = self.friction(gd, pr) * pr / np.sqrt(gd**2 + p["shear_rate_min"] ** 2)
        return np.clip(eta, p["eta_min"], p["eta_max"]), np.zeros(self.n_cells)
