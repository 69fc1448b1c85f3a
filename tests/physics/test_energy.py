"""Granular energy balance (fipyseg.physics.energy), MODEL.md eq. (6), against exact solutions.

Every bound is either a round-off bound or the error of the refinement study
run on this machine when the test was written, with a margin of less than 1.5x.
"""

from __future__ import annotations

import math

import fipy as fp
import numpy as np
import pytest
from scipy.optimize import brentq

from fipyseg.core.submodel import Submodel
from fipyseg.core.sweep import SweepManager, TimeControl
from fipyseg.geometry import SiloMesh
from fipyseg.physics import ArtoniRheology, ConstantViscosity, GranularEnergy
from fipyseg.physics.energy import sqrt_chord_mean
from fipyseg.physics.mixture import GRAVITY, Mixture

#: dbar = 0.5 * 0.5 mm + 0.5 * 1.5 mm = 1 mm
MIX = Mixture(d_fine=0.5e-3, d_coarse=1.5e-3, omega0=0.5, rho_bulk=1450.0)
D = MIX.mean_diameter()
RHO = MIX.rho_bulk


class _Given(Submodel):
    """Fixed fields given by value (unregistered test helper): cell fields, face_velocity a vector."""

    name = "test_given"

    def __init__(self, **values) -> None:
        super().__init__()
        self.values = values
        self.provides = tuple(values)

    def setup(self, mesh, fields, context) -> None:
        super().setup(mesh, fields, context)
        m = mesh.mesh
        self.vars = {}
        for key, value in self.values.items():
            if key == "face_velocity":
                var = fp.FaceVariable(mesh=m, rank=1, value=np.outer(value, np.ones(m.numberOfFaces)))
            else:
                x, y = m.cellCenters.value
                var = fp.CellVariable(mesh=m, name=key, value=value(x, y) if callable(value) else value)
            self.vars[key] = var
            fields.provide(key, var, self.name)


def column(ny: int, height: float, nx: int = 1, width: float | None = None) -> SiloMesh:
    """A structured column [0, width] x [0, height]; 'top' is the face y = height."""
    width = height / ny * nx if width is None else width
    mesh = fp.Grid2D(nx=nx, ny=ny, dx=width / nx, dy=height / ny)
    return SiloMesh(mesh=mesh, geometry=None, boundaries={"top": np.asarray(mesh.facesTop.value, dtype=bool)})


def manager(silo, given, energy, rheology, dt: float, max_sweeps: int = 40) -> SweepManager:
    tc = TimeControl(dt=dt, adaptive=False, max_sweeps=max_sweeps)
    return SweepManager(silo, [given, energy, rheology], tc, context={"mixture": MIX})


def sweep_to_convergence(energy: GranularEnergy, dt: float, tol: float = 1e-12, max_sweeps: int = 100):
    energy.begin_step(0.0, dt)
    for n in range(1, max_sweeps + 1):
        r = energy.sweep(dt)
        if r < tol:
            return n, r
    return max_sweeps, r


def test_sqrt_chord_mean():
    a = np.array([0.0, 0.04, 0.09, 1.0, 2.0])
    b = np.array([0.0, 0.04, 0.01, 1e-12, 2.0 * (1 + 1e-9)])
    with np.errstate(invalid="ignore", divide="ignore"):
        chord = np.where(a != b, (2.0 / 3.0) * (a**1.5 - b**1.5) / (a - b), np.sqrt(a))
    np.testing.assert_allclose(sqrt_chord_mean(a, b), chord, rtol=1e-6)  # the chord form loses digits
    np.testing.assert_allclose(sqrt_chord_mean(a[1:3], a[1:3]), np.sqrt(a[1:3]), rtol=1e-15)


# -- 1. homogeneous simple shear: production = dissipation ------------------------------------
@pytest.mark.parametrize("shear_rate", [10.0, 50.0])
def test_simple_shear_newton_converges_to_the_root(shear_rate):
    # Newton from theta = 0.1 reaches the root to round-off within the sweep budget
    silo = column(3, 3e-3, nx=3)
    given = _Given(shear_rate=shear_rate)
    rheo = ArtoniRheology(cap="hard")
    energy = GranularEnergy(rheology=rheo, theta_initial=0.1, steady=True, tolerance=1e-12)
    run = manager(silo, given, energy, rheo, dt=1.0)
    run.run(1.0)
    b = 100.0 * GRAVITY * D

    def balance(t: float) -> float:
        return 0.2 * RHO * D**2 * math.exp(b / t) * shear_rate**2 - RHO * t**1.5 / D

    root = brentq(balance, 1e-2, 10.0, xtol=1e-15, rtol=1e-15)
    theta = np.asarray(energy.theta.value)
    assert np.max(np.abs(theta - root)) / root < 1e-6
    assert run.stats.steps == 1 and run.stats.rejected_steps == 0
    assert run.stats.sweeps <= 15
    diag = energy.diagnostics()
    assert diag["theta_mean"] == pytest.approx(root, rel=1e-6)
    assert diag["theta_min"] == pytest.approx(root, rel=1e-6) and diag["theta_max"] == pytest.approx(root, rel=1e-6)
    if shear_rate == 10.0:  # the MODEL.md scale check: theta ~ 0.07 m^2/s^2
        assert root == pytest.approx(0.0713, abs=5e-4)


def test_simple_shear_two_way_uses_the_local_diameter():
    # omega = 0.8: dbar = 0.8 * 0.5 mm + 0.2 * 1.5 mm = 0.7 mm in eta_g, kappa and z alike
    silo = column(2, 2e-3, nx=2)
    rheo = ArtoniRheology(coupling="two_way", cap="hard")
    energy = GranularEnergy(rheology=rheo, theta_initial=0.1, steady=True, tolerance=1e-12)
    run = manager(silo, _Given(shear_rate=10.0, omega=0.8), energy, rheo, dt=1.0)
    run.run(1.0)
    d = 0.7e-3
    b = 100.0 * GRAVITY * d
    root = brentq(lambda t: 0.2 * RHO * d**2 * math.exp(b / t) * 100.0 - RHO * t**1.5 / d, 1e-2, 10.0, xtol=1e-15)
    assert np.max(np.abs(np.asarray(energy.theta.value) - root)) / root < 1e-6
    np.testing.assert_allclose(run.fields["mean_diameter"].value, d, rtol=1e-14)
    assert run.stats.sweeps <= 15


def test_without_rheology_production_from_the_viscosity_field():
    # eta gamma_dot^2 = zeta0 rho theta^1.5 / d with eta fixed: theta = (eta gamma_dot^2 d / (zeta0 rho))^(2/3)
    silo = column(2, 2e-3, nx=2)
    energy = GranularEnergy(theta_initial=0.1, steady=True, zeta0=2.0, tolerance=1e-12)
    assert energy.requires == ("shear_rate", "viscosity") and energy.lagged == ("viscosity",)
    given = _Given(shear_rate=10.0, viscosity=300.0)
    tc = TimeControl(dt=1.0, adaptive=False)
    run = SweepManager(silo, [given, energy], tc, context={"mixture": MIX})
    run.run(1.0)
    exact = (300.0 * 100.0 * D / (2.0 * RHO)) ** (2.0 / 3.0)
    assert np.max(np.abs(np.asarray(energy.theta.value) - exact)) / exact < 1e-10


def test_simple_shear_picard_does_not_converge():
    # the Picard map theta -> P(theta) / (z(theta)/theta) has slope -(theta*/theta + 1/2) ~ -14 at
    # the root: the iterates move away from it even from next to it, then cycle between theta_min and
    # far above the root
    silo = column(1, 1e-3)
    given = _Given(shear_rate=10.0)
    rheo = ArtoniRheology(cap="hard")
    energy = GranularEnergy(rheology=rheo, theta_initial=0.0712, linearization="picard", max_increase=1e300)
    manager(silo, given, energy, rheo, dt=1.0)
    n, r = sweep_to_convergence(energy, math.inf, tol=1e-8, max_sweeps=40)
    assert n == 40 and r > 0.5
    # and Newton from the same start, undamped too, converges
    silo = column(1, 1e-3)
    rheo = ArtoniRheology(cap="hard")
    energy = GranularEnergy(rheology=rheo, theta_initial=0.0712, max_increase=1e300)
    manager(silo, _Given(shear_rate=10.0), energy, rheo, dt=1.0)
    n, r = sweep_to_convergence(energy, math.inf, tol=1e-12)
    assert n <= 6


def test_undamped_newton_cycles_and_damping_fixes_it():
    # from theta = 0.1 the undamped Newton step lands in the capped region (dP/dtheta = 0),
    # from where the iterates jump between it and far above the root: a cycle; max_increase = 2
    # limits the jump out of it, and the sweeps converge
    counts = {}
    for max_increase in (1e300, 2.0):
        silo = column(1, 1e-3)
        rheo = ArtoniRheology(cap="hard")
        energy = GranularEnergy(rheology=rheo, theta_initial=0.1, max_increase=max_increase)
        manager(silo, _Given(shear_rate=10.0), energy, rheo, dt=1.0)
        counts[max_increase] = sweep_to_convergence(energy, math.inf, tol=1e-12, max_sweeps=60)[0]
    assert counts[1e300] == 60
    assert counts[2.0] <= 12


# -- 2. conduction-dissipation layer -------------------------------------------------------
def layer_error(ny: int, kappa0: float = 1.0, zeta0: float = 1.0) -> tuple[float, int]:
    """Max |theta - exact| / theta_w of the steady layer on ny cells, and the sweeps used."""
    ell = D * math.sqrt(2.0 * kappa0 / (3.0 * zeta0))
    length, theta_w = 3.0 * ell, 0.05
    silo = column(ny, length)
    rheo = ConstantViscosity()
    energy = GranularEnergy(
        rheology=rheo, kappa0=kappa0, zeta0=zeta0, theta_top=theta_w, theta_initial=0.01, tolerance=1e-12
    )
    manager(silo, _Given(shear_rate=0.0), energy, rheo, dt=1.0)
    n, _ = sweep_to_convergence(energy, math.inf, tol=1e-12)
    y = silo.mesh.cellCenters.value[1]
    # s = theta^1.5 obeys s'' = s / ell^2, s'(0) = 0 (insulated bottom), s(L) = s_w
    exact = (theta_w**1.5 * np.cosh(y / ell) / np.cosh(length / ell)) ** (2.0 / 3.0)
    return float(np.max(np.abs(np.asarray(energy.theta.value) - exact)) / theta_w), n


def test_conduction_dissipation_layer_second_order():
    # second order (the orders approach 2 under refinement); the Picard sweeps of the conduction
    # coefficient do not grow with the resolution
    errors, sweeps = {}, {}
    for ny in (10, 20, 40, 80):
        errors[ny], sweeps[ny] = layer_error(ny)
    orders = [math.log2(errors[a] / errors[2 * a]) for a in (10, 20, 40)]
    assert errors[80] < 1.5e-4
    assert min(orders) >= 1.8
    assert max(sweeps.values()) <= 20


def test_layer_with_other_coefficients():
    # ell changes with kappa0 / zeta0; the error at 40 cells for (4, 0.5) is that of (1, 1): L / ell is the same
    err, _ = layer_error(40, kappa0=4.0, zeta0=0.5)
    assert err < 6e-4


# -- 3. transient decay of a uniform theta ----------------------------------------------------
def decay_error(n_steps: int, t_end: float, theta0: float, zeta0: float, velocity) -> float:
    silo = column(4, 4e-3, nx=2)
    given = _Given(shear_rate=0.0, face_velocity=velocity) if velocity is not None else _Given(shear_rate=0.0)
    rheo = ConstantViscosity()
    energy = GranularEnergy(rheology=rheo, zeta0=zeta0, theta_initial=theta0, tolerance=1e-11)
    run = manager(silo, given, energy, rheo, dt=t_end / n_steps)
    run.run(t_end)
    assert run.stats.steps == n_steps and run.stats.max_sweeps_in_step <= 6
    theta = np.asarray(energy.theta.value)
    assert np.ptp(theta) <= 1e-14 * theta.max()  # stays uniform, with or without advection
    exact = (theta0**-0.5 + zeta0 * t_end / (3.0 * D)) ** -2
    return abs(theta[0] - exact) / exact


@pytest.mark.parametrize("velocity", [None, (0.3, -0.7)])
def test_transient_decay_first_order(velocity):
    # (3/2) d theta/dt = -zeta0 theta^1.5 / d: theta = (theta0^-1/2 + zeta0 t / (3 d))^-2.
    # implicit Euler, relative errors at t = 10 ms (about one decay time 3 d / sqrt(theta0)): first order,
    # the same with advection
    t_end, theta0, zeta0 = 0.01, 0.1, 1.0
    errors = {n: decay_error(n, t_end, theta0, zeta0, velocity) for n in (10, 20, 40)}
    orders = [math.log2(errors[a] / errors[2 * a]) for a in (10, 20)]
    assert all(0.95 <= q <= 1.05 for q in orders)
    assert errors[40] < 3e-2


# -- 4. masking: granular region only ----------------------------------------------------
def _masked_problem(ny: int, phi_granular: float, air_rows: int):
    """Steady theta with shear production, conduction and advection; phi = 0 above row ny."""
    height = 1e-3 * (ny + air_rows)
    silo = column(ny + air_rows, height, nx=3)
    h = 1e-3 * ny

    def phi(x, y):
        return np.where(y < h, phi_granular, 0.0)

    def shear(x, y):
        return 5.0 + 20.0 * y / h

    given = _Given(shear_rate=shear, phi=phi, face_velocity=(0.0, -0.02))
    rheo = ArtoniRheology(cap="hard")
    energy = GranularEnergy(rheology=rheo, theta_initial=0.08, theta_air=0.3, tolerance=1e-13)
    manager(silo, given, energy, rheo, dt=1.0)
    n, _ = sweep_to_convergence(energy, math.inf, tol=1e-13)
    return np.asarray(energy.theta.value), n, energy


def test_masking_air_is_held_and_interface_is_insulated():
    ny, nx = 10, 3
    alone, n_alone, _ = _masked_problem(ny, 1.0, air_rows=0)
    masked, n_masked, energy = _masked_problem(ny, 1.0, air_rows=6)
    granular = slice(0, ny * nx)  # Grid2D numbers cells row by row from the bottom
    assert np.all(masked[ny * nx :] == 0.3)  # theta_air exactly
    # no conduction or advection across the interface: the same as the granular region alone
    assert np.max(np.abs(masked[granular] - alone) / alone) < 1e-12
    assert np.ptp(alone) > 0.1 * alone.mean()  # conduction, production and advection are all active
    assert n_alone <= 15 and n_masked <= 15
    diag = energy.diagnostics()
    assert diag["theta_max"] == pytest.approx(alone.max(), rel=1e-12)
    # a uniform phi weight in the granular region cancels
    weighted, _, _ = _masked_problem(ny, 0.7, air_rows=6)
    assert np.max(np.abs(weighted[granular] - alone) / alone) < 1e-12


@pytest.mark.parametrize("dt", [math.inf, 2e-3])
def test_direct_assembly_is_fipys_terms(dt):
    """The equation as one TwoPointTerm gives FiPy's terms' theta to round-off, steady and transient."""
    ny, air_rows = 10, 4
    h = 1e-3 * ny
    silo = column(ny + air_rows, 1e-3 * (ny + air_rows), nx=3)
    results = {}
    for fipy_terms in (False, True):
        given = _Given(
            shear_rate=lambda x, y: 5.0 + 20.0 * y / h,
            phi=lambda x, y: np.where(y < h, 0.8, 0.0),
            face_velocity=(0.01, -0.02),
        )
        rheo = ArtoniRheology(cap="hard")
        energy = GranularEnergy(rheology=rheo, theta_initial=0.08, theta_air=0.3, tolerance=1e-13)
        manager(silo, given, energy, rheo, dt=1.0)
        energy.fipy_terms = fipy_terms
        for _ in range(1 if math.isinf(dt) else 3):
            sweep_to_convergence(energy, dt, tol=1e-13)
        results[fipy_terms] = np.array(energy.theta.value)
    assert np.ptp(results[True]) > 0.01  # theta changed: the comparison is not trivial
    assert np.max(np.abs(results[False] - results[True]) / results[True]) < 1e-12


def test_top_dirichlet_is_inactive_above_air():
    ny, nx = 6, 3
    silo = column(ny + 2, 8e-3, nx=nx)
    given = _Given(shear_rate=10.0, phi=lambda x, y: np.where(y < 6e-3, 1.0, 0.0))
    rheo = ArtoniRheology(cap="hard")
    energy = GranularEnergy(rheology=rheo, theta_top=1.0, steady=True, tolerance=1e-12)
    manager(silo, given, energy, rheo, dt=1.0)
    sweep_to_convergence(energy, math.inf)
    b = 100.0 * GRAVITY * D
    root = brentq(lambda t: 0.2 * RHO * D**2 * math.exp(b / t) * 100.0 - RHO * t**1.5 / D, 1e-2, 10.0, xtol=1e-15)
    assert np.max(np.abs(np.asarray(energy.theta.value)[: ny * nx] - root)) / root < 1e-10


def test_rollback_and_state():
    silo = column(2, 2e-3)
    rheo = ArtoniRheology(cap="hard")
    energy = GranularEnergy(rheology=rheo, theta_initial=0.1)
    manager(silo, _Given(shear_rate=10.0), energy, rheo, dt=1e-3)
    before = np.array(energy.theta.value)
    energy.begin_step(0.0, 1e-3)
    energy.sweep(1e-3)
    assert not np.allclose(energy.theta.value, before)
    saved = energy.state()
    energy.rollback()
    np.testing.assert_array_equal(energy.theta.value, before)
    energy.load_state(saved)
    np.testing.assert_array_equal(energy.theta.value, saved["theta"])
    assert energy.check() is None
