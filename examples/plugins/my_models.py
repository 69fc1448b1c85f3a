"""A plugin: a K law and a percolation model that fipyseg's commands load with ``--plugin``.

Nothing here is part of fipyseg. Load it and pick its classes by name::

    fipyseg run sheared-column --plugin examples/plugins/my_models.py \\
        --set segregation.k_law=saturating_k --set segregation.k_law_params.omega_s=0.1 --out DIR

or list it in a scene file, ``[plugins] load = ["my_models.py"]`` (relative
to the scene file). Without the plugin the names are refused (exit 2).
"""

from __future__ import annotations

import numpy as np

from fipyseg import KLaw, Param, PercolationModel


class SaturatingKLaw(KLaw, name="saturating_k"):
    """K = k0 / (1 + omega / omega_s) (dimensionless): percolation that weakens as the mixture fills with fines."""

    description = "K = k0 / (1 + omega / omega_s)"
    params = {
        "k0": Param(-3.9, float, -1e3, 0.0, doc="K at omega = 0 (-)"),
        "omega_s": Param(0.2, float, 0.0, 10.0, open_low=True, doc="fines fraction at which K has halved (-)"),
    }

    def raw(self, omega: np.ndarray) -> np.ndarray:
        return self.k0 / (1.0 + omega / self.omega_s)


class SquaredFanPercolation(PercolationModel, name="fan_squared"):
    """w_s = c d_f ln(d_c / d_f) |gamma_dot| (1 - omega)^2 (m/s): Fan's percolation, slower in a fines-rich mixture."""

    description = "w_s = c d_f ln(d_c/d_f) |gamma_dot| (1 - omega)^2"
    params = {"c": Param(0.26, float, 0.0, 10.0, doc="coefficient c (-)")}

    def rate(self, omega: np.ndarray, shear_rate: np.ndarray) -> np.ndarray:
        m = self.mixture
        return self.c * m.d_fine * np.log(m.d_coarse / m.d_fine) * np.abs(shear_rate) * (1.0 - omega) ** 2
