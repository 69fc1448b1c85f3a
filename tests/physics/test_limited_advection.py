"""The limited (TVD) advection of the fines, ``segregation.advection = "van_leer" | "minmod"``.

Verified against exact solutions (docs/verification.rst, "Limited advection"):

- solid-body rotation of a smooth bump of omega on triangles (a quarter
  revolution, exact: the rotated bump), at CFL 0.2 so that the spatial
  error dominates implicit Euler's: the L1 error and its order against
  upwind's at cell sizes 0.04, 0.02 m;
- the same rotation of a slotted disk of omega in {0, 1} at CFL 0.8 and 4:
  bounded to 1e-9 (a converged iterate outside [0, 1] turns the faces about
  the offending cells first order for the rest of the step; few faces in a
  step), conservative, and more accurate than upwind in L1, at CFL 0.8 and
  at CFL 4, where the limiter is scaled down by the faces' Courant numbers;
- the Gray-Thornton sheared column (shocks of the percolation flux, which
  the limited scheme reconstructs too): mean |omega - exact| at 100 cells
  against upwind's.

The errors each case gives are in that section of docs/verification.rst.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fipyseg.cases import segregation_time
from fipyseg.physics import FinesTransport
from fipyseg.physics.species import tvd_limiter
from fipyseg.verification import gray_thornton_fronts

from .conftest import make_run

#: mesh-convergence runs of the limited advection: deselected by make test-fast
pytestmark = pytest.mark.slow

BUMP = (0.5, 0.75, 0.08)  # centre x, y (m) and width (m) of the Gaussian bump
SLOT = (0.5, 0.75, 0.15, 0.025, 0.85)  # centre x, y, radius, slot half-width, slot top (m)


def _bump(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    cx, cy, s = BUMP
    return 0.2 + 0.6 * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * s**2))


def _slotted(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    cx, cy, r, half, top = SLOT
    inside = ((x - cx) ** 2 + (y - cy) ** 2 < r**2) & ~((np.abs(x - cx) < half) & (y < top))
    return inside.astype(float)


class BumpFines(FinesTransport, name="test_bump_fines"):
    """Fines transport started from the smooth bump (extension by subclassing)."""

    def __init__(self, **kwargs):
        super().__init__(initial=_bump, **kwargs)


class SlottedFines(FinesTransport, name="test_slotted_fines"):
    """Fines transport started from the slotted disk of omega in {0, 1}."""

    def __init__(self, **kwargs):
        super().__init__(initial=_slotted, **kwargs)


@pytest.fixture(autouse=True, scope="module")
def _unregister():
    yield
    for name in ("test_bump_fines", "test_slotted_fines"):
        FinesTransport._registry.pop(name, None)


ROTATION = """
[scene]
name = "rotating-fines"
[geometry]
kind = "disk"
radius = 0.5
center_x = 0.5
center_y = 0.5
cell_size = {h}
[domain]
model = "fixed_domain"
[flow]
model = "prescribed_flow"
kind = "rotation"
period = 1.0
center_x = 0.5
center_y = 0.5
[segregation]
model = "{model}"
percolation = "combined"
k_law = "constant"
advection = "{scheme}"
tolerance = {tolerance}
[time]
t_end = 0.25
cfl = {cfl}
target_sweeps = 40
max_sweeps = 80
[output]
times = 2
"""


def _rotate(tmp_path, model: str, scheme: str, h: float, cfl: float, tolerance: float = 1e-6):
    """A quarter revolution of omega (no shear: no percolation); returns the run and the exact omega."""
    path = tmp_path / f"{model}-{scheme}-{h}-{cfl}.toml"
    path.write_text(ROTATION.format(h=h, model=model, scheme=scheme, cfl=cfl, tolerance=tolerance))
    run = make_run(tmp_path / path.stem, str(path), [], "default")
    run.manager.run(0.25, [])
    x, y = run.manager.mesh.mesh.cellCenters.value
    # the exact solution: the initial field at the point rotated back by a quarter turn
    a = -0.5 * math.pi
    xb = 0.5 + math.cos(a) * (x - 0.5) - math.sin(a) * (y - 0.5)
    yb = 0.5 + math.sin(a) * (x - 0.5) + math.cos(a) * (y - 0.5)
    exact = (_bump if model == "test_bump_fines" else _slotted)(xb, yb)
    return run, exact


def test_limiters_lie_in_the_tvd_region():
    r = np.linspace(-3.0, 10.0, 2601)
    for scheme in ("van_leer", "minmod"):
        psi = tvd_limiter(r, scheme)
        assert np.all(psi[r <= 0] == 0.0)
        assert np.all(psi <= 2.0) and np.all(psi <= 2.0 * np.maximum(r, 0.0) + 1e-15)
        assert tvd_limiter(np.array([1.0]), scheme)[0] == pytest.approx(1.0)  # second order where smooth
    with pytest.raises(ValueError, match="limiter"):
        tvd_limiter(r, "superbee")


def test_rotation_of_a_smooth_bump_converges_faster_than_upwind(tmp_path):
    sizes = (0.04, 0.02)
    errors = {}
    for scheme in ("upwind", "van_leer"):
        errors[scheme] = []
        for h in sizes:
            run, exact = _rotate(tmp_path, "test_bump_fines", scheme, h, cfl=0.2)
            vol = np.asarray(run.manager.mesh.mesh.cellVolumes)
            w = np.asarray(run.species.omega.value)
            errors[scheme].append(float(np.sum(np.abs(w - exact) * vol) / np.sum((exact - 0.2) * vol)))
            assert run.species.conservation_error() < 1e-12
            assert 0.2 - 1e-9 < w.min() and w.max() < 0.8
    order = {s: math.log(e[0] / e[1]) / math.log(sizes[0] / sizes[1]) for s, e in errors.items()}
    print(f"rotation L1: {errors}, orders {order}")
    assert errors["van_leer"][-1] < 0.3 * errors["upwind"][-1]
    assert errors["van_leer"][-1] < 0.07
    assert order["van_leer"] > 1.05 and order["upwind"] < 0.85


@pytest.mark.parametrize("cfl", [0.8, 4.0])
def test_rotation_of_a_slotted_disk_stays_bounded(tmp_path, cfl):
    tolerance = 1e-8
    run, exact = _rotate(tmp_path, "test_slotted_fines", "van_leer", 0.04, cfl=cfl, tolerance=tolerance)
    w = np.asarray(run.species.omega.value)
    assert run.manager.stats.rejected_steps == 0
    assert w.min() > -1e-9 and w.max() < 1.0 + 1e-9
    faces = run.species.diagnostics()["limited_first_order_faces_max"]
    print(f"slotted disk, CFL {cfl}: at most {faces} faces kept upwind in a step")
    assert faces < 0.05 * run.manager.mesh.mesh.numberOfFaces  # the scheme stays limited almost everywhere
    assert run.species.conservation_error() < 1e-12
    upwind, _ = _rotate(tmp_path, "test_slotted_fines", "upwind", 0.04, cfl=cfl, tolerance=tolerance)
    vol = np.asarray(run.manager.mesh.mesh.cellVolumes)
    err = np.sum(np.abs(w - exact) * vol)
    err_upwind = np.sum(np.abs(np.asarray(upwind.species.omega.value) - exact) * vol)
    print(f"slotted disk, CFL {cfl}: L1 {err:.4g} against upwind's {err_upwind:.4g}")
    # above a face Courant number of 1 the limiter is scaled down by 1/c (implicit Euler's own
    # diffusion dominates there): at CFL 4 the scheme is close to upwind, and must not be worse
    assert err < (0.8 if cfl <= 1.0 else 1.0) * err_upwind


def _column_error(tmp_path, scheme: str, n: int = 100) -> tuple[float, np.ndarray]:
    h, omega0 = 0.05, 0.2
    run = make_run(
        tmp_path / scheme,
        "sheared-column",
        [f"geometry.cells_high={n}", "time.cfl=1.0", "segregation.k_law_params.value=-3.9"]
        + [f"segregation.advection={scheme}", "time.target_sweeps=40", "time.max_sweeps=80"],
        "default",
    )
    q = 3.9 * 2.24e-3 * (1 - 0.521 / 2.24) * 10.0  # m/s, as in test_verification
    t = 0.5 * segregation_time(run.scene, run.species)
    run.manager.run(t, [])
    y = np.asarray(run.manager.mesh.mesh.cellCenters.value[1])
    z, inv = np.unique(np.round(y, 12), return_inverse=True)
    w = np.bincount(inv, weights=run.species.omega.value) / np.bincount(inv)
    lower, upper = gray_thornton_fronts(t, h, q, omega0)
    exact = np.where(z < lower, 1.0, np.where(z > upper, 0.0, omega0))
    assert run.species.conservation_error() < 1e-12
    return float(np.mean(np.abs(w - exact))), np.asarray(run.species.omega.value)


def test_gray_thornton_shocks_are_sharper_and_bounded(tmp_path):
    upwind, _ = _column_error(tmp_path, "upwind")
    for scheme in ("van_leer", "minmod"):
        err, w = _column_error(tmp_path, scheme)
        assert err < 0.65 * upwind
        assert w.min() > -1e-9 and w.max() < 1.0 + 1e-9


@pytest.mark.parametrize(
    ("sets", "expected"),
    [([], 8), (["segregation.advection=van_leer"], 12), (["segregation.advection=minmod", "time.target_sweeps=5"], 5)],
)
def test_limited_scenes_default_to_a_larger_sweep_target(tmp_path, sets, expected):
    # however small the step, the limited scheme needs about as many sweeps a step as the usual target
    # of 8 lets the step grow at (4 or fewer): with 8, a fine funnel-flow silo's step kept falling
    run = make_run(tmp_path, "sheared-column", sets, "coarse")
    assert run.manager.time.target_sweeps == expected
