"""The binary mixture: particle sizes, initial composition, bulk density."""

from __future__ import annotations

from dataclasses import dataclass

from ..core.submodel import STANDARD_GRAVITY

#: ``|g|`` (m/s^2) where a scene gives none; g points along -y
GRAVITY = STANDARD_GRAVITY


@dataclass(frozen=True)
class Mixture:
    """A binary mixture of fines and coarse grains of one material.

    Parameters
    ----------
    d_fine, d_coarse
        Particle diameters (m), ``0 < d_fine < d_coarse``.
    omega0
        Initial mass fraction of fines, in (0, 1).
    rho_bulk
        Bulk density of the granular material (kg/m^3).
    """

    d_fine: float
    d_coarse: float
    omega0: float
    rho_bulk: float = 1450.0

    def __post_init__(self) -> None:
        if not 0.0 < self.d_fine < self.d_coarse:
            raise ValueError("mixture.d_fine must be positive and smaller than mixture.d_coarse")
        if not 0.0 < self.omega0 < 1.0:
            raise ValueError("mixture.omega0 must be in (0, 1)")

    @property
    def size_ratio(self) -> float:
        """d_coarse / d_fine (-)."""
        return self.d_coarse / self.d_fine

    def mean_diameter(self, omega: float | None = None) -> float:
        """Mass-averaged diameter (m) at fines fraction ``omega`` (default ``omega0``)."""
        w = self.omega0 if omega is None else omega
        return w * self.d_fine + (1.0 - w) * self.d_coarse
