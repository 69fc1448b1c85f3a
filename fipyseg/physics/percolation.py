"""Percolation and diffusion closures of the fines transport (MODEL.md §3).

Every percolation model gives the downward percolation speed of the fines
relative to the bulk in the factored form

    w_s = q(omega, gamma_dot) * (1 - omega),   q >= 0   (m/s)

so that the segregation flux is ``phi * omega * (1 - omega) * q`` along
gravity. The factor ``omega (1 - omega)`` is what the discretisation in
:mod:`fipyseg.physics.species` keeps bounded; a model only supplies ``q``
(:meth:`PercolationModel.rate`) and, for the Newton linearisation of the
flux, ``dq/domega`` (:meth:`PercolationModel.rate_slope`: central
differences unless the model gives it in closed form; zero exactly for the
models whose ``q`` does not depend on omega).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from ..core.registry import Param, Registered
from .klaws import KLaw
from .mixture import GRAVITY, Mixture


class PercolationModel(Registered, kind="percolation model"):
    """Base class. Subclasses implement :meth:`rate`.

    Parameters
    ----------
    mixture
        The binary mixture (sizes in m).
    k_law
        The K law, for models with ``uses_k_law``.
    """

    uses_k_law: ClassVar[bool] = False
    #: False: percolation also acts where the bulk does not shear.
    needs_shear: ClassVar[bool] = True

    def __init__(self, *, mixture: Mixture, k_law: KLaw | None = None, gravity: float = GRAVITY, **params: Any) -> None:
        self.mixture = mixture
        self.gravity = float(gravity)  # |g| (m/s^2), the scene's
        if self.uses_k_law and k_law is None:
            raise ValueError(f"percolation model {self.name!r} needs a K law")
        self.k_law = k_law
        self.set_params(params)

    def rate(self, omega: np.ndarray, shear_rate: np.ndarray) -> np.ndarray:
        """``q`` (m/s, >= 0) at local fines fraction ``omega`` and shear rate (1/s)."""
        raise NotImplementedError

    def rate_slope(self, omega: np.ndarray, shear_rate: np.ndarray, h: float = 1e-7) -> np.ndarray:
        """``dq/domega`` (m/s), for the Newton linearisation of the flux ``phi q omega (1 - omega)``.

        Central differences of :meth:`rate` over ``omega +- h`` (clipped to
        [0, 1]); a model whose ``q`` has a derivative in closed form
        overrides this with it.
        """
        lo = np.clip(omega - h, 0.0, 1.0)
        hi = np.clip(omega + h, 0.0, 1.0)
        return (np.asarray(self.rate(hi, shear_rate)) - np.asarray(self.rate(lo, shear_rate))) / np.maximum(
            hi - lo, 1e-300
        )


class _OmegaFreeRate:
    """Mixin of the models whose ``q`` does not depend on omega: ``dq/domega = 0`` exactly."""

    def rate_slope(self, omega: np.ndarray, shear_rate: np.ndarray, h: float = 1e-7) -> np.ndarray:
        return np.zeros(np.broadcast(np.asarray(omega), np.asarray(shear_rate)).shape)


class CombinedPercolation(PercolationModel, name="combined"):
    """The paper's eqs. (8)-(9): ``w_s = -K d_c (1 - omega)(1 - d_f/d_c) |gamma_dot|``."""

    description = "the paper's eqs. 8-9: Fan's shear-rate times Hajra's size-difference dependence, with a K law"
    uses_k_law = True

    def rate(self, omega: np.ndarray, shear_rate: np.ndarray) -> np.ndarray:
        m = self.mixture
        return -self.k_law(omega) * m.d_coarse * (1.0 - m.d_fine / m.d_coarse) * np.abs(shear_rate)


class FanPercolation(_OmegaFreeRate, PercolationModel, name="fan"):
    """Fan et al. 2014 / Schlick et al. 2015: ``w_s = C_S d_f ln(d_c/d_f) |gamma_dot| (1 - omega)``."""

    description = "Fan et al. 2014: w_s = C_S d_f ln(d_c/d_f) |gamma_dot| (1 - omega)"
    params = {
        "c_s": Param(0.26, float, 0.0, 100.0, doc=r":math:`C_S` of :math:`q = C_S d_f \ln(d_c/d_f)\,|\dot\gamma|`")
    }

    def rate(self, omega: np.ndarray, shear_rate: np.ndarray) -> np.ndarray:
        m = self.mixture
        return self.c_s * m.d_fine * np.log(m.d_coarse / m.d_fine) * np.abs(np.asarray(shear_rate, dtype=float))


class HajraPercolation(_OmegaFreeRate, PercolationModel, name="hajra"):
    """Hajra, Shi & McCarthy 2012: w_s = K_H (d_c - d_f)(1 - omega), no shear dependence."""

    description = "Hajra et al. 2012: w_s = K_H (d_c - d_f)(1 - omega), acts without shear"
    needs_shear = False
    params = {"k_h": Param(5.0, float, 0.0, 1e6, unit="1/s", doc=":math:`K_H` of :math:`q = K_H (d_c - d_f)`")}

    def rate(self, omega: np.ndarray, shear_rate: np.ndarray) -> np.ndarray:
        m = self.mixture
        return np.full_like(np.asarray(omega, dtype=float), self.k_h * (m.d_coarse - m.d_fine))


class ChristakisPercolation(_OmegaFreeRate, PercolationModel, name="christakis"):
    """Gravity-driven void percolation after Christakis et al. 2002/2006.

    w_s = C_P sqrt(g d_f) (1 - omega) max(0, 1 - R_c d_f/d_c). This is a form
    following their description (speed set by gravity, fine size and available
    void), not their equation, which was not available.
    """

    description = "Christakis-type void percolation: w_s = C_P sqrt(g d_f)(1 - omega) max(0, 1 - R_c d_f/d_c)"
    needs_shear = False
    params = {
        "c_p": Param(0.01, float, 0.0, 100.0, doc=":math:`C_P`"),
        "r_c": Param(1.0, float, 0.0, 100.0, doc=r":math:`R_c`: no percolation for :math:`d_f/d_c \ge 1/R_c`"),
    }

    def rate(self, omega: np.ndarray, shear_rate: np.ndarray) -> np.ndarray:
        m = self.mixture
        q = self.c_p * np.sqrt(self.gravity * m.d_fine) * max(0.0, 1.0 - self.r_c * m.d_fine / m.d_coarse)
        return np.full_like(np.asarray(omega, dtype=float), q)


class DiffusionModel(Registered, kind="diffusion model"):
    """Physical diffusion D (m^2/s) of the fines: the flux is ``-phi D grad(omega)``."""

    def __init__(self, *, mixture: Mixture, **params: Any) -> None:
        self.mixture = mixture
        self.set_params(params)

    def coefficient(self, shear_rate: np.ndarray) -> np.ndarray:
        """D (m^2/s) at the given shear rate (1/s)."""
        raise NotImplementedError


class NoDiffusion(DiffusionModel, name="none"):
    """No physical diffusion (no diffusion term is built)."""

    description = "no physical diffusion"

    def coefficient(self, shear_rate: np.ndarray) -> np.ndarray:
        return np.zeros_like(np.asarray(shear_rate, dtype=float))


class ConstantDiffusion(DiffusionModel, name="constant"):
    """Constant D (m^2/s), for verification."""

    description = "constant D"

    params = {"value": Param(1e-6, float, 0.0, 1.0, open_low=True, unit="m^2/s", doc=":math:`D`")}

    def coefficient(self, shear_rate: np.ndarray) -> np.ndarray:
        return np.full_like(np.asarray(shear_rate, dtype=float), self.value)


class FanDiffusion(DiffusionModel, name="fan"):
    """Fan et al. 2014: ``D = c_d |gamma_dot| d_mean^2`` with c_d = 0.042."""

    description = "Fan et al. 2014: D = 0.042 |gamma_dot| d^2 (d the initial mean diameter)"
    params = {"c_d": Param(0.042, float, 0.0, 10.0, doc=r":math:`c_d` of :math:`D = c_d |\dot\gamma| \bar d^2`")}

    def coefficient(self, shear_rate: np.ndarray) -> np.ndarray:
        return self.c_d * np.abs(np.asarray(shear_rate, dtype=float)) * self.mixture.mean_diameter() ** 2
