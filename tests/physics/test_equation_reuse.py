"""Guard against FiPy's stale-stencil caching (upstream issue #1223, FiPy 4.0.3).

In an equation with a DiffusionTerm, FiPy caches the convection stencil with
the diffusion coefficient of the first solve. Every coefficient of the fines
transport changes in time, so the equation reused over many steps must give
the same result as one rebuilt before every sweep. A shear rate that
changes each step makes Fan's diffusion coefficient change too, which is
what exposes the caching with PowerLawConvectionTerm.
"""

from __future__ import annotations

import numpy as np
import pytest

from fipyseg.physics import FinesTransport, PrescribedFlow

from .conftest import make_run


class PulsingShear(PrescribedFlow, name="test_pulsing_shear"):
    """Simple shear whose rate changes every step (exercises changing coefficients)."""

    def begin_step(self, t: float, dt: float) -> None:
        self.shear_rate.setValue(self.p["shear_rate"] * (1.0 + 0.8 * np.sin(40.0 * t)))


class RebuiltEveryTime(FinesTransport, name="test_rebuilt_fines"):
    """Fines transport that rebuilds its FiPy equation before every sweep."""

    def sweep(self, dt: float) -> float:
        self.equation = self.build_equation()
        return super().sweep(dt)


def _final_omega(tmp_path, name: str) -> np.ndarray:
    run = make_run(
        tmp_path / name,
        "sheared-column",
        [
            "geometry.cells_high=40",
            "flow.model=test_pulsing_shear",
            f"segregation.model={name}",
            "segregation.diffusion=fan",
            "segregation.diffusion_params.c_d=2.0",
            "time.t_end=0.4",
            "time.adaptive=false",
            "time.dt=0.01",
        ],
    )
    run.manager.run(run.t_end, [])
    return np.array(run.species.omega.value)


@pytest.mark.slow
def test_reused_equation_matches_rebuilt_equation(tmp_path):
    try:
        reused = _final_omega(tmp_path, "fines_transport")
        rebuilt = _final_omega(tmp_path, "test_rebuilt_fines")
    finally:
        PrescribedFlow._registry.pop("test_pulsing_shear", None)
        FinesTransport._registry.pop("test_rebuilt_fines", None)
    assert np.max(np.abs(reused - 0.2)) > 0.05  # something happened
    assert np.max(np.abs(reused - rebuilt)) < 1e-12
