"""Every registered percolation model (x every K law where it applies) on both prescribed flows.

As Dedalus tests every registered timestepper, this runs every registered
closure and asserts the guarantees of the transport scheme: omega in [0, 1]
to 1e-9, no NaN, fines conserved (closed column: 1e-8 relative; hopper with
an outlet: in domain + discharged - fed = initial to 1e-6). The steps are
fixed (CFL about 0.5 for constant K on these meshes): the guarantees must
hold for the step given, and a step that fails to converge fails the test.
The hopper runs with the upwind and with the limited (van Leer) advection.
"""

from __future__ import annotations

import numpy as np
import pytest

from fipyseg.physics import KLaw, PercolationModel


def _cases() -> list[tuple[str, str | None]]:
    out = []
    for name, cls in sorted(PercolationModel.registered().items()):
        if cls.uses_k_law:
            out.extend((name, k) for k in sorted(KLaw.registered()))
        else:
            out.append((name, None))
    return out


CASES = _cases()


def _sets(percolation: str, k_law: str | None) -> list[str]:
    sets = [f"segregation.percolation={percolation}"]
    if k_law is not None:
        sets.append(f"segregation.k_law={k_law}")
    return sets


def test_every_builtin_combination_is_covered():
    assert len(CASES) >= 7
    assert ("combined", "inverse_square") in CASES and ("christakis", None) in CASES


def _assert_guarantees(run, closed: bool) -> None:
    sp = run.species
    w = np.asarray(sp.omega.value)
    assert np.all(np.isfinite(w))
    assert w.min() >= -1e-9 and w.max() <= 1.0 + 1e-9
    tol = 1e-8 if closed else 1e-6
    assert sp.conservation_error() < tol
    assert run.observers["fines"].max_error < tol
    assert run.manager.stats.steps > 0


@pytest.mark.parametrize(("percolation", "k_law"), CASES)
def test_sheared_column(run_scene_quiet, percolation, k_law):
    run = run_scene_quiet(
        "sheared-column",
        _sets(percolation, k_law) + ["geometry.cells_high=40", "time.t_end=1.0", "time.adaptive=false", "time.dt=0.01"],
    )
    _assert_guarantees(run, closed=True)
    sp = run.species
    w = np.asarray(sp.omega.value)
    y = np.asarray(run.manager.mesh.mesh.cellCenters.value[1])
    # fines moved down (the segregation flux points along gravity)
    assert w[y < 0.01].mean() > 0.2 > w[y > 0.04].mean()


@pytest.mark.parametrize("advection", ["upwind", "van_leer"])
@pytest.mark.parametrize("axisymmetric", [False, True], ids=["wedge", "cone"])
@pytest.mark.parametrize(("percolation", "k_law"), CASES)
def test_converging_hopper(run_scene_quiet, percolation, k_law, axisymmetric, advection):
    geometry = f"geometry.axisymmetric={str(axisymmetric).lower()}"
    # the limited scheme's deferred correction converges linearly: with inverse_square on the cone
    # a step took a median 6.5 sweeps and up to 32 (Newton with upwind: 3), so it gets a larger budget
    sweeps = "time.max_sweeps=80" if advection != "upwind" else "time.max_sweeps=40"
    run = run_scene_quiet(
        "hopper-sector",
        _sets(percolation, k_law)
        + [geometry, f"segregation.advection={advection}", sweeps, "time.t_end=8.0", "time.adaptive=false"]
        + ["time.dt=0.1"],
    )
    _assert_guarantees(run, closed=False)
    sp = run.species
    assert sp.discharged > 0.0 and sp.fed > 0.0
