"""K laws: the percolation coefficient K of the combined model (MODEL.md §3).

Sign convention of the paper (y up): K < 0 means fines move down. Every law
is evaluated at ``max(omega, omega_min)`` (the inverse laws are singular at
omega = 0) and, by default, clipped to K <= 0 (no upward percolation).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..core.registry import Param, Registered


def paper_constant_k(omega0: float) -> float:
    """The paper's correlation of optimal constant K with omega0: 2.4 - 7.9 (1 - omega0)."""
    return 2.4 - 7.9 * (1.0 - omega0)


class KLaw(Registered, kind="K law"):
    """Base class: ``K(omega)`` (dimensionless). Subclasses implement :meth:`raw`."""

    params = {
        "omega_min": Param(
            1e-3, float, 0.0, 0.5, open_low=True, doc=r"floor :math:`\omega_{\min}` of :math:`\omega` in the law"
        ),
        "clip_positive": Param(True, bool, doc=r"clip :math:`K` to :math:`K \le 0` (no upward percolation)"),
    }

    def __init__(self, *, omega0: float, **params: Any) -> None:
        self.omega0 = omega0
        self.set_params(params)

    def raw(self, omega: np.ndarray) -> np.ndarray:
        """K at ``omega`` (already floored at ``omega_min``), before clipping."""
        raise NotImplementedError

    def __call__(self, omega: np.ndarray | float) -> np.ndarray:
        """K at local fines fraction ``omega`` (floored, clipped as configured)."""
        k = self.raw(np.maximum(np.asarray(omega, dtype=float), self.omega_min))
        return np.minimum(k, 0.0) if self.clip_positive else k


class ConstantKLaw(KLaw, name="constant"):
    """K = value; default: the paper's correlation at the scene's omega0."""

    description = "constant K (default: the paper's correlation 2.4 - 7.9 (1 - omega0))"
    params = {
        "value": Param(
            None,
            float,
            -1e3,
            1e3,
            doc=r":math:`K`; default: the paper's correlation :math:`2.4 - 7.9(1 - \omega_0)` at ``mixture.omega0``",
        )
    }

    def __init__(self, **kw: Any) -> None:
        super().__init__(**kw)
        if self.value is None:
            self.value = paper_constant_k(self.omega0)

    def raw(self, omega: np.ndarray) -> np.ndarray:
        return np.full_like(omega, self.value)


class LinearKLaw(KLaw, name="linear"):
    """Hajra-type K = k_t + k_s (1 - omega), the paper's K_T = 2.4, K_S = -7.9."""

    description = "Hajra-type linear law K = k_t + k_s (1 - omega)"
    params = {
        "k_t": Param(
            2.4, float, -1e3, 1e3, doc=r":math:`k_t` of :math:`K = k_t + k_s (1 - \omega)`, the paper's :math:`K_T`"
        ),
        "k_s": Param(
            -7.9, float, -1e3, 1e3, doc=r":math:`k_s` of :math:`K = k_t + k_s (1 - \omega)`, the paper's :math:`K_S`"
        ),
    }

    def raw(self, omega: np.ndarray) -> np.ndarray:
        return self.k_t + self.k_s * (1.0 - omega)


class InverseKLaw(KLaw, name="inverse"):
    """K = a + b / omega (short silos in the paper).

    Default a, b: the line through the paper's constant-K correlation at
    omega = 0.05 and 0.5 in the variable 1/omega (a project choice, to be
    calibrated).
    """

    description = "K = a + b / omega (floored at omega_min)"
    params = {
        "a": Param(-1.155, float, -1e3, 1e3, doc=r":math:`a` of :math:`K = a + b/\omega`"),
        "b": Param(-0.1975, float, -1e3, 1e3, doc=r":math:`b` of :math:`K = a + b/\omega`"),
    }

    def raw(self, omega: np.ndarray) -> np.ndarray:
        return self.a + self.b / omega


class InverseSquareKLaw(KLaw, name="inverse_square"):
    """K = a + b / omega^2 (tall silos in the paper); defaults as for ``inverse``."""

    description = "K = a + b / omega^2 (floored at omega_min)"
    params = {
        "a": Param(-1.5141, float, -1e3, 1e3, doc=r":math:`a` of :math:`K = a + b/\omega^2`"),
        "b": Param(-0.0089773, float, -1e3, 1e3, doc=r":math:`b` of :math:`K = a + b/\omega^2`"),
    }

    def raw(self, omega: np.ndarray) -> np.ndarray:
        return self.a + self.b / omega**2
