"""Verification of the fines transport against exact solutions (MODEL.md §7).

Tolerances come from the refinement study in docs/verification.rst: front
errors are below 0.3 cells at 50-400 cells; t(S = 0.99) / (H / q) - 1 is
0.34, 0.11, 0.027 at 50, 100, 200 cells (CFL 1); the logistic L1 error is
3.2 / N (first order, upwind).
"""

from __future__ import annotations

import numpy as np
import pytest

from fipyseg.cases import segregation_time
from fipyseg.verification import gray_thornton_fronts, logistic_profile, logistic_z0

from .conftest import make_run

H = 0.05
OMEGA0 = 0.2
Q = 3.9 * 2.24e-3 * (1 - 0.521 / 2.24) * 10.0  # m/s, combined model, K = -3.9, 10 1/s


def _column_profile(run):
    y = np.asarray(run.manager.mesh.mesh.cellCenters.value[1])
    w = np.asarray(run.species.omega.value)
    z, inv = np.unique(np.round(y, 12), return_inverse=True)
    return z, np.bincount(inv, weights=w) / np.bincount(inv)


def _fronts(z, w, lower_exact):
    """Heights where omega crosses (1 + omega0)/2 (fines front) and omega0/2 (coarse front)."""
    below = z < 0.5 * H
    lower = np.interp(-(1 + OMEGA0) / 2, -w[below], z[below])
    above = z > lower_exact
    upper = np.interp(OMEGA0 / 2, w[above][::-1], z[above][::-1])
    return lower, upper


def test_gray_thornton_shocks_and_complete_segregation(tmp_path):
    n = 200
    run = make_run(
        tmp_path,
        "sheared-column",
        [f"geometry.cells_high={n}", "time.cfl=1.0", "segregation.k_law_params.value=-3.9"],
        "default",
    )
    t_seg = segregation_time(run.scene, run.species)
    assert t_seg == pytest.approx(H / Q, rel=1e-12)
    cell = H / n
    for frac in (0.25, 0.5, 0.75):
        run.manager.run(frac * t_seg)
        lower_x, upper_x = gray_thornton_fronts(frac * t_seg, H, Q, OMEGA0)
        lower, upper = _fronts(*_column_profile(run), lower_x)
        assert abs(lower - lower_x) < 2 * cell
        assert abs(upper - upper_x) < 2 * cell
    run.manager.run(1.5 * t_seg)
    seg = run.observers["segregation_index"]
    assert seg.segregation_time == pytest.approx(t_seg, rel=0.05)
    # segregation index grows linearly, S = q t / H, before the fronts meet
    hist = np.array(seg.history)
    early = hist[:, 0] < 0.7 * t_seg
    assert np.max(np.abs(hist[early, 1] - Q * hist[early, 0] / H)) < 1e-3
    z, w = _column_profile(run)
    assert np.all(w[z < 0.8 * OMEGA0 * H] > 0.999) and np.all(w[z > 1.2 * OMEGA0 * H] < 1e-3)
    assert run.species.conservation_error() < 1e-12


@pytest.mark.slow
def test_logistic_steady_state_converges_at_first_order(tmp_path):
    diffusion = Q * H / 20  # Peclet 20: interface width D/q = H/20
    z0 = logistic_z0(H, Q, diffusion, OMEGA0)
    sizes = [50, 100, 200, 400, 800]
    errors = []
    for n in sizes:
        run = make_run(
            tmp_path / str(n),
            "sheared-column",
            [
                f"geometry.cells_high={n}",
                "segregation.k_law_params.value=-3.9",
                "segregation.diffusion=constant",
                f"segregation.diffusion_params.value={diffusion}",
                "time.t_end=15.0",
                "time.cfl=50",
                "output.times=3",
            ],
            "default",
        )
        run.manager.run(15.0)
        y = np.asarray(run.manager.mesh.mesh.cellCenters.value[1])
        vol = np.asarray(run.manager.mesh.mesh.cellVolumes)
        exact = logistic_profile(y, Q, diffusion, z0)
        errors.append(np.sum(np.abs(run.species.omega.value - exact) * vol) / np.sum(exact * vol))
        diag = run.species.diagnostics()
        assert diag["physical_diffusion_max_m2_s"] == pytest.approx(diffusion)
        # upwind numerical diffusion |v| h / 2, reported apart from the physical one
        assert diag["numerical_diffusion_max_m2_s"] == pytest.approx(0.5 * Q * H / n, rel=0.05)
    assert errors[-1] < 0.01
    order = -np.polyfit(np.log(sizes), np.log(errors), 1)[0]
    assert 0.9 < order < 1.2
    assert all(e2 < e1 for e1, e2 in zip(errors, errors[1:], strict=False))
