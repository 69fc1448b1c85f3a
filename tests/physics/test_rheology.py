"""Rheologies (fipyseg.physics.rheology): MODEL.md eqs. (3) and (5), and the mu(I) law.

Every check is against the closed-form law; the bounds are round-off bounds
(the code evaluates the same formula in a different order) unless stated.
"""

from __future__ import annotations

import math

import fipy as fp
import numpy as np
import pytest

from fipyseg.core.fields import FieldRegistry
from fipyseg.core.submodel import Submodel
from fipyseg.core.sweep import SweepManager, TimeControl, dependency_order
from fipyseg.errors import SceneError
from fipyseg.geometry import ColumnGeometry, SiloMesh, make_mesh
from fipyseg.physics import (
    ArtoniRheology,
    ConstantViscosity,
    GranularEnergy,
    MuIRheology,
    NavierStokes,
    PressureBC,
    SlipBC,
    VelocityBC,
)
from fipyseg.physics.mixture import GRAVITY, Mixture

MIX = Mixture(d_fine=0.5e-3, d_coarse=2.0e-3, omega0=0.2, rho_bulk=1450.0)


class _Given(Submodel):
    """Fixed cell fields given by value (unregistered test helper)."""

    name = "test_given"

    def __init__(self, **values: np.ndarray) -> None:
        super().__init__()
        self.values = values
        self.provides = tuple(values)

    def setup(self, mesh, fields, context) -> None:
        super().setup(mesh, fields, context)
        self.vars = {}
        for key, value in self.values.items():
            self.vars[key] = fp.CellVariable(mesh=mesh.mesh, name=key, value=value)
            fields.provide(key, self.vars[key], self.name)


def _silo(n: int) -> SiloMesh:
    return SiloMesh(mesh=fp.Grid2D(nx=n, ny=1, dx=1e-3, dy=1e-3), geometry=None, boundaries={})


def _built(rheology, n: int, mixture: Mixture | None = MIX, **values):
    """Set up and link ``rheology`` on an n-cell mesh with the given fields."""
    silo = _silo(n)
    fields = FieldRegistry(silo)
    context = {} if mixture is None else {"mixture": mixture}
    given = _Given(**values)
    for sm in (given, rheology):
        sm.setup(silo, fields, context)
    for sm in (given, rheology):
        sm.link()
    return rheology, given


def _artoni(theta, eta0=0.2, k_theta=100.0, d=None, rho=MIX.rho_bulk):
    d = MIX.mean_diameter() if d is None else d
    return eta0 * rho * d**2 * np.exp(k_theta * GRAVITY * d / np.asarray(theta))


# -- registration and coupling order ------------------------------------------------------
def test_registered_names():
    assert Submodel.lookup("constant_viscosity") is ConstantViscosity
    assert Submodel.lookup("artoni") is ArtoniRheology
    assert Submodel.lookup("mu_i") is MuIRheology


def test_flow_rheology_loop_is_allowed_and_energy_precedes_artoni():
    flow, mu = NavierStokes(), MuIRheology()
    # mu_i reads shear_rate and pressure lagged: either order is accepted
    assert {sm.name for sm in dependency_order([mu, flow])} == {"mu_i", "navier_stokes"}
    rheo = ArtoniRheology()
    energy = GranularEnergy(rheology=rheo)
    order = [sm.name for sm in dependency_order([rheo, energy, flow])]
    assert order == ["navier_stokes", "granular_energy", "artoni"]


# -- constant and blending (eq. 3) ---------------------------------------------------------
def test_constant_viscosity_without_phi():
    rheo, _ = _built(ConstantViscosity(eta_g=3.5), 4, mixture=None)
    eta, deta = rheo.granular_viscosity()
    assert np.all(eta == 3.5) and np.all(deta == 0.0)
    assert np.all(np.asarray(rheo.viscosity.value) == 3.5)  # phi = 1 without a phi field


def test_blending_eq3_with_phi():
    phi = np.array([0.0, 0.25, 0.5, 1.0, 1.2, -0.1])  # outside [0, 1]: clipped
    rheo, _ = _built(ConstantViscosity(eta_g=10.0, air_viscosity=1e-3), 6, phi=phi)
    expected = 1e-3 + (10.0 - 1e-3) * np.clip(phi, 0.0, 1.0)
    np.testing.assert_allclose(rheo.viscosity.value, expected, rtol=1e-15, atol=0.0)
    assert ConstantViscosity.all_params()["air_viscosity"].default == 1.8e-5


def test_sweep_residual_is_change_of_log_eta_and_relaxation():
    theta = np.full(3, 0.1)
    rheo, given = _built(ArtoniRheology(relaxation=0.5, eta_max=1e300), 3, theta=theta)
    eta0 = np.array(rheo.viscosity.value)
    assert rheo.sweep(1.0) == 0.0
    given.vars["theta"].setValue(0.08)
    target = _artoni(np.full(3, 0.08))
    residual = rheo.sweep(1.0)
    # half of the step in ln(eta): ln eta = (ln eta_old + ln eta_target) / 2
    np.testing.assert_allclose(np.log(rheo.viscosity.value), 0.5 * (np.log(eta0) + np.log(target)), rtol=1e-14)
    assert residual == pytest.approx(0.5 * abs(math.log(target[0] / eta0[0])), rel=1e-12)
    for _ in range(60):
        rheo.sweep(1.0)
    np.testing.assert_allclose(rheo.viscosity.value, target, rtol=1e-13)  # exp(ln eta): ~ ln(eta) eps


# -- Artoni (eq. 5) -------------------------------------------------------------------------
def test_artoni_formula_one_way():
    theta = np.array([0.05, 0.07, 0.1, 0.5, 3.0])
    rheo, _ = _built(ArtoniRheology(eta_max=1e300, cap="hard"), 5, theta=theta)
    eta, _ = rheo.granular_viscosity()
    np.testing.assert_allclose(eta, _artoni(theta), rtol=1e-14)
    # one-way: dbar of the initial mixture, 0.2 * 0.5 mm + 0.8 * 2 mm = 1.7 mm
    np.testing.assert_allclose(rheo.diameter(), 1.7e-3, rtol=1e-15)
    # the MODEL.md scale check: d = 1 mm, theta = 0.07 gives eta_g ~ 3e2 Pa s
    one_mm = Mixture(0.5e-3, 1.5e-3, 0.5)
    r2, _ = _built(ArtoniRheology(), 1, mixture=one_mm, theta=np.array([0.0713]))
    assert 2e2 < r2.granular_viscosity()[0][0] < 4e2


def test_artoni_cap_and_floor_and_no_overflow():
    # cap: exp(B/theta) would overflow a double at theta = 1e-6 (B/theta = 1.7e4);
    # the conftest turns numpy overflow into an error, so this also checks the exponent cap
    theta = np.array([1e-6, 0.0, 1e-3, 0.2])
    rheo, _ = _built(ArtoniRheology(eta_max=1e4, theta_min=1e-9, cap="hard"), 4, theta=theta)
    eta, deta = rheo.granular_viscosity()
    assert np.all(eta[:3] == pytest.approx(1e4, rel=1e-14))
    assert np.all(deta[:3] == 0.0)
    np.testing.assert_allclose(eta[3], _artoni(0.2), rtol=1e-14)
    # floor: with the cap out of reach, theta below theta_min acts as theta_min
    rheo, _ = _built(ArtoniRheology(eta_max=1e300, theta_min=0.05, cap="hard"), 3, theta=np.array([0.01, 0.05, 0.06]))
    eta, deta = rheo.granular_viscosity()
    np.testing.assert_allclose(eta, _artoni([0.05, 0.05, 0.06]), rtol=1e-14)
    assert deta[0] == 0.0 and deta[2] < 0.0
    # a prefactor above the cap: eta_g = eta_max everywhere
    rheo, _ = _built(ArtoniRheology(eta0=1e12, eta_max=10.0, cap="hard"), 2, theta=np.array([0.1, 100.0]))
    np.testing.assert_allclose(rheo.granular_viscosity()[0], 10.0, rtol=1e-14)


def test_artoni_smooth_cap_is_the_harmonic_blend_and_differentiable():
    theta = np.array([1e-6, 0.05, 0.1, 0.12, 0.2, 1.0])
    eta_max = 1e4
    rheo, _ = _built(ArtoniRheology(eta_max=eta_max, theta_min=1e-9), theta.size, theta=theta)
    eta, deta = rheo.granular_viscosity()
    raw = np.array([np.inf if t < 1e-3 else _artoni(t) for t in theta])
    np.testing.assert_allclose(eta, 1.0 / (1.0 / raw + 1.0 / eta_max), rtol=1e-12)
    assert np.all(eta <= eta_max)
    h = 1e-5 * theta
    up, _ = rheo.granular_viscosity(theta + h)
    down, _ = rheo.granular_viscosity(theta - h)
    # near the cap eta ~ eta_max and the difference quotient keeps only ~5 digits (round-off)
    np.testing.assert_allclose(deta[1:], ((up - down) / (2 * h))[1:], rtol=1e-4)
    assert np.all(deta <= 0.0) and abs(deta[0]) < 1e-300  # deep in the cap the slope vanishes smoothly


def test_artoni_two_way_uses_local_omega_and_provides_mean_diameter():
    omega = np.array([0.0, 0.2, 0.5, 1.0, 1.3])
    theta = np.full(5, 0.2)
    rheo = ArtoniRheology(coupling="two_way", eta_max=1e300, cap="hard")
    assert rheo.requires == ("theta", "omega") and "mean_diameter" in rheo.provides
    rheo, _ = _built(rheo, 5, theta=theta, omega=omega)
    w = np.clip(omega, 0.0, 1.0)
    d = w * MIX.d_fine + (1.0 - w) * MIX.d_coarse
    np.testing.assert_allclose(rheo.diameter(), d, rtol=1e-15)
    rheo.sweep(1.0)
    np.testing.assert_allclose(rheo.fields["mean_diameter"].value, d, rtol=1e-15)
    eta, _ = rheo.granular_viscosity()
    np.testing.assert_allclose(eta, [_artoni(0.2, d=di)[()] for di in d], rtol=1e-14)


def test_artoni_derivative_against_finite_differences():
    theta = np.array([0.04, 0.06, 0.1, 0.3, 1.0])
    rheo, _ = _built(ArtoniRheology(eta_max=1e300, cap="hard"), 5, theta=theta)
    _, deta = rheo.granular_viscosity(theta)
    h = 1e-6 * theta
    up, _ = rheo.granular_viscosity(theta + h)
    down, _ = rheo.granular_viscosity(theta - h)
    fd = (up - down) / (2.0 * h)
    # central differences: truncation ~ (h^2/6) eta''' / eta' ~ 1e-9 here, round-off ~ 1e-10
    np.testing.assert_allclose(deta, fd, rtol=1e-7)
    assert np.all(deta < 0.0)


def test_artoni_coulomb_bound_is_a_harmonic_blend_with_the_frictional_viscosity():
    # eta_c = mu_c max(p, 0) / sqrt(gd^2 + gd_min^2) + eta_min, blended as 1/eta_g = 1/eta + 1/eta_c
    theta = np.array([1e-6, 0.05, 0.1, 0.2, 0.2, 1.0])
    shear = np.array([0.0, 1e-2, 1.0, 10.0, 10.0, 100.0])
    pressure = np.array([500.0, 200.0, 700.0, 0.0, -50.0, 1e3])
    rheo = ArtoniRheology(friction_limit=0.8, shear_rate_min=1e-3, eta_min=2e-3, theta_min=1e-9)
    assert set(rheo.requires) == {"theta", "shear_rate", "pressure"}
    assert set(rheo.lagged) == {"shear_rate", "pressure"}
    plain, _ = _built(ArtoniRheology(theta_min=1e-9), theta.size, theta=theta)
    eta_a, deta_a = plain.granular_viscosity()
    rheo, _ = _built(rheo, theta.size, theta=theta, shear_rate=shear, pressure=pressure)
    eta, deta = rheo.granular_viscosity()
    bound = 0.8 * np.maximum(pressure, 0.0) / np.sqrt(shear**2 + 1e-6) + 2e-3
    np.testing.assert_allclose(rheo.coulomb_viscosity(), bound, rtol=1e-14)
    np.testing.assert_allclose(eta, 1.0 / (1.0 / eta_a + 1.0 / bound), rtol=1e-13)
    # the shear stress never exceeds the frictional one (plus the floor's share)
    assert np.all(eta * shear <= 0.8 * np.maximum(pressure, 0.0) + 2e-3 * shear + 1e-12)
    # at p <= 0 (the free surface) the granular viscosity is the floor, whatever theta
    np.testing.assert_allclose(eta[3:5], 1.0 / (1.0 / eta_a[3:5] + 1.0 / 2e-3), rtol=1e-13)
    # d eta_g / d theta: the chain rule through the blend, against central differences
    np.testing.assert_allclose(deta, deta_a * (eta / eta_a) ** 2, rtol=1e-13)
    h = 1e-5 * theta
    fd = (rheo.granular_viscosity(theta + h)[0] - rheo.granular_viscosity(theta - h)[0]) / (2 * h)
    np.testing.assert_allclose(deta[1:], fd[1:], rtol=1e-4)
    # without the bound (the default) nothing changes and no flow field is needed
    assert ArtoniRheology().requires == ("theta",)


def test_artoni_needs_a_mixture():
    with pytest.raises(SceneError, match="mixture"):
        _built(ArtoniRheology(), 1, mixture=None, theta=np.array([0.1]))


# -- mu(I) ---------------------------------------------------------------------------------
MU_S, MU_2 = math.tan(math.radians(20.9)), math.tan(math.radians(32.76))


def _mu(i, mu_s=MU_S, mu_2=MU_2, i0=0.279):
    """Jop et al. (2006): mu(I) = mu_s + (mu_2 - mu_s) / (I0 / I + 1)."""
    return mu_s + (mu_2 - mu_s) / (i0 / i + 1.0)


def test_mu_i_defaults_and_formula():
    par = MuIRheology.all_params()
    assert par["mu_s"].default == MU_S  # 0.38186
    assert par["mu_2"].default == MU_2  # 0.64347
    assert par["i0"].default == 0.279 and par["particle_density"].default == 2500.0
    gd = np.array([0.5, 5.0, 50.0])
    p = np.array([2e3, 1e3, 5e2])
    rheo, _ = _built(MuIRheology(particle_diameter=1e-3, eta_max=1e300, eta_min=1e-300), 3, shear_rate=gd, pressure=p)
    i = gd * 1e-3 / np.sqrt(p / 2500.0)
    eta, deta = rheo.granular_viscosity()
    np.testing.assert_allclose(eta, _mu(i) * p / np.sqrt(gd**2 + 1e-3**2), rtol=1e-14)
    assert np.all(deta == 0.0)


def test_mu_i_limits():
    rheo, _ = _built(MuIRheology(particle_diameter=1e-3), 1, shear_rate=np.array([1.0]), pressure=np.array([1e3]))
    mu_s, mu_2 = rheo.p["mu_s"], rheo.p["mu_2"]
    # I -> 0 (no shear) gives mu_s exactly; small I: mu - mu_s = (mu_2 - mu_s) I / I0 to first order
    assert rheo.friction(np.array([0.0]), np.array([1e3]))[0] == mu_s
    i = 1e-8
    gd = i * math.sqrt(1e3 / 2500.0) / 1e-3
    assert abs(rheo.friction(np.array([gd]), np.array([1e3]))[0] - mu_s) <= (mu_2 - mu_s) * i / 0.279 * (1 + 1e-6)
    # I -> inf gives mu_2: |mu - mu_2| = (mu_2 - mu_s) I0 / (I0 + I)
    for p_small in (1e-6, 0.0, -5.0):  # p floored at 0: I = inf
        mu = rheo.friction(np.array([10.0]), np.array([p_small]))[0]
        i = 10.0 * 1e-3 / math.sqrt(max(p_small, 0.0) / 2500.0) if p_small > 0 else math.inf
        assert abs(mu - mu_2) <= (mu_2 - mu_s) * 0.279 / (0.279 + i) * (1 + 1e-12) + 1e-15


def test_mu_i_regularisation_and_bounds():
    gd = np.array([0.0, 1e-5, 1.0, 10.0, 10.0])
    p = np.array([1e3, 1e3, 1e3, -10.0, 1e9])
    rheo, _ = _built(
        MuIRheology(particle_diameter=1e-3, shear_rate_min=1e-3, eta_max=1e5, eta_min=1e-2),
        5,
        shear_rate=gd,
        pressure=p,
    )
    eta, _ = rheo.granular_viscosity()
    mu_s = rheo.p["mu_s"]
    # at rest: finite, mu_s p / gamma_min (capped at eta_max here: 0.38 * 1e3 / 1e-3 = 3.8e5 > 1e5)
    assert eta[0] == 1e5
    # gamma_dot = 1e-5 << gamma_min: still mu_s p / sqrt(gd^2 + gm^2), capped
    assert eta[1] == 1e5
    # gamma_dot >> gamma_min: eta -> mu p / gamma_dot, relative difference gm^2 / (2 gd^2) = 5e-7
    i = 1e-3 / math.sqrt(1e3 / 2500.0)
    assert eta[2] == pytest.approx(_mu(i) * 1e3 / 1.0, rel=6e-7)
    assert eta[3] == 1e-2  # p < 0: floored at 0, eta_g at its floor
    assert eta[4] == 1e5  # cap
    free, _ = _built(
        MuIRheology(particle_diameter=1e-3, shear_rate_min=1e-3, eta_max=1e300),
        1,
        shear_rate=np.array([0.0]),
        pressure=np.array([1e3]),
    )
    assert free.granular_viscosity()[0][0] == pytest.approx(mu_s * 1e3 / 1e-3, rel=1e-14)


# -- coupled with the flow --------------------------------------------------------------------
def test_couette_flow_mu_i_and_energy_coupled(tmp_path):
    # plane Couette at a uniform pressure p0: the linear profile is the solution for any uniform
    # eta, so eta = mu(I) p0 / sqrt(gd^2 + gm^2) and theta = (eta gd^2 d / (zeta0 rho))^(2/3) exactly.
    # The flow reads the viscosity field, the rheology the flow's shear rate and pressure (lagged),
    # the energy both. The coupled sweeps converge to the exact eta and theta, well within the bounds below.
    height, width, lid, p0 = 0.01, 0.0025, 0.1, 500.0
    silo = make_mesh(ColumnGeometry(height, width, 8, 2), tmp_path / "couette")
    flow = NavierStokes(
        bcs=[
            SlipBC(lambda x, y: y < 1e-9, 0.0),
            VelocityBC("top", lid, 0.0),
            PressureBC(lambda x, y: x < 1e-9 * width, p0),
            PressureBC(lambda x, y: x > width * (1 - 1e-9), p0),
        ],
        gravity=0.0,
    )
    rheo = MuIRheology()
    energy = GranularEnergy(rheology=rheo, theta_initial=0.1)
    one_mm = Mixture(0.5e-3, 1.5e-3, 0.5)
    run = SweepManager(silo, [rheo, energy, flow], TimeControl(dt=1.0, adaptive=False), context={"mixture": one_mm})
    for sm in run.submodels:
        sm.begin_step(0.0, math.inf)
    sweeps, converged = 0, False
    while not converged and sweeps < 40:  # steady: dt = inf for the flow and the energy
        sweeps += 1
        residuals = {sm.name: sm.sweep(math.inf) for sm in run.submodels}
        converged = all(residuals[sm.name] <= sm.tolerance for sm in run.submodels)
    assert converged and sweeps <= 10
    gd, d = lid / height, one_mm.mean_diameter()
    eta = _mu(gd * d / math.sqrt(p0 / 2500.0)) * p0 / math.sqrt(gd**2 + 1e-3**2)
    theta = (eta * gd**2 * d / one_mm.rho_bulk) ** (2.0 / 3.0)
    assert np.max(np.abs(np.asarray(rheo.viscosity.value) / eta - 1.0)) < 1e-9
    assert np.max(np.abs(np.asarray(energy.theta.value) / theta - 1.0)) < 1e-9
    assert np.max(np.abs(np.asarray(flow.shear_rate.value) / gd - 1.0)) < 1e-9
