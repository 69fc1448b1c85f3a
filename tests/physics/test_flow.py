"""Verification of the Navier-Stokes submodel (fipyseg.physics.flow), MODEL.md eqs. (1)-(2).

Every bound below comes from a refinement study run on this machine (numbers in the
comments). Sections 1-5 and the protocol tests use the structured quads of ColumnGeometry
(orthogonal: the two-point scheme without corrections); section 6 repeats the channel, pipe
and column cases on triangles (Gmsh's unstructured Frontal-Delaunay triangles and randomly
perturbed, randomly split triangles), section 7 the two-phase walls and section 8 the outlet.
"""

from __future__ import annotations

import math
from pathlib import Path

import fipy as fp
import numpy as np
import pytest

from fipyseg.cases.cavity import ghia_re100_rms, ghia_re100_u_at
from fipyseg.core.fields import FieldRegistry
from fipyseg.core.submodel import Submodel
from fipyseg.core.sweep import SweepManager, TimeControl
from fipyseg.errors import SceneError
from fipyseg.geometry import (
    AxisymmetricGmsh2D,
    ColumnGeometry,
    SiloMesh,
    classify_boundaries,
    make_mesh,
    preset_geometry,
)
from fipyseg.physics.domain import BlendedDensity
from fipyseg.physics.flow import (
    NavierStokes,
    PressureBC,
    SlipBC,
    VelocityBC,
    beverloo_flow_rate,
    nested_dissection,
)
from fipyseg.physics.level_set import ConservativeLevelSet
from fipyseg.physics.mixture import Mixture
from fipyseg.verification import two_layer_poiseuille

G = 9.81


class _Properties(Submodel):
    """Fixed density and viscosity (and optionally phi) fields (unregistered: a test helper only)."""

    provides = ("density", "viscosity")

    def __init__(self, rho, eta, phi=None) -> None:
        super().__init__()
        self.rho, self.eta, self.phi = rho, eta, phi

    def setup(self, mesh, fields, context) -> None:
        super().setup(mesh, fields, context)
        x, y = mesh.mesh.cellCenters.value
        fields.provide("density", fp.CellVariable(mesh=mesh.mesh, value=self.rho(x, y)), "test")
        fields.provide("viscosity", fp.CellVariable(mesh=mesh.mesh, value=self.eta(x, y)), "test")
        if self.phi is not None:
            fields.provide("phi", fp.CellVariable(mesh=mesh.mesh, value=self.phi(x, y)), "test")


def rectangle(tmp: Path, height: float, width: float, ny: int, nx: int) -> SiloMesh:
    return make_mesh(ColumnGeometry(height, width, ny, nx), tmp / f"rect_{ny}x{nx}")


def build(silo: SiloMesh, rho=None, eta=None, phi=None, context=None, **kwargs) -> NavierStokes:
    """A set-up solver; ``rho``/``eta``/``phi`` callables (x, y) give property fields."""
    fields = FieldRegistry(silo)
    if rho is not None:
        _Properties(rho, eta, phi).setup(silo, fields, {})
    ns = NavierStokes(**kwargs)
    ns.setup(silo, fields, context or {})
    ns.link()
    return ns


def pipe_solver(silo: SiloMesh, inlet_pressure: float) -> NavierStokes:
    """Axisymmetric pipe along y: the axis at x = 0, ``inlet_pressure`` (Pa) at y = 0, p = 0 at the top."""
    return build(
        silo,
        bcs=[
            SlipBC(lambda x, y: x < 1e-9, math.inf),  # the axis
            PressureBC(lambda x, y: y < 1e-9, inlet_pressure),
            PressureBC("top", 0.0),
        ],
        gravity=0.0,
    )


def steady(ns: NavierStokes, tol: float = 1e-10, max_sweeps: int = 30) -> int:
    for sweeps in range(1, max_sweeps + 1):
        if ns.sweep(math.inf) < tol:
            return sweeps
    return max_sweeps


def relative_divergence(ns: NavierStokes) -> float:
    return float(np.abs(ns.divergence()).max() / np.abs(ns.flux).sum())


def sides(width: float) -> tuple:
    return (lambda x, y: x < 1e-9 * width, lambda x, y: x > width * (1 - 1e-9))


# -- 1. lid-driven cavity, Re = 100 -----------------------------------------------------
def ghia_error(tmp: Path, n: int, **kwargs) -> tuple[float, np.ndarray, NavierStokes, int]:
    silo = rectangle(tmp, 1.0, 1.0, n, n)
    ns = build(silo, bcs=[VelocityBC("top", 1.0, 0.0)], inertia=True, viscosity=0.01, gravity=0.0, **kwargs)
    sweeps = steady(ns)
    u_at = ghia_re100_u_at(silo, ns.velocity.value)
    return ghia_re100_rms(silo, ns.velocity.value), u_at, ns, sweeps


def test_cavity_re100_against_ghia(tmp_path):
    # measured (central, Rhie-Chow): RMS vs Ghia 0.0117 (16^2), 0.00206 (32^2), 0.00144 (64^2),
    # 0.00218 (128^2: Ghia's own error level, their u_min -0.2109 vs -0.2136 here and -0.2140
    # in later spectral work); grid-to-grid differences 0.0102, 0.00299, 0.00083 (order ~1.8)
    results = {n: ghia_error(tmp_path, n) for n in (16, 32, 64)}
    rms = {n: r[0] for n, r in results.items()}
    assert rms[32] < 0.003
    assert rms[64] < 0.002
    assert rms[64] < rms[32] < rms[16]
    d1 = np.sqrt(np.mean((results[16][1] - results[32][1]) ** 2))
    d2 = np.sqrt(np.mean((results[32][1] - results[64][1]) ** 2))
    assert d1 / d2 > 3.0  # measured 3.4
    for _, _, ns, sweeps in results.values():
        assert sweeps <= 8  # Newton: 6-7 sweeps to 1e-10
        assert relative_divergence(ns) < 1e-14


def test_cavity_brezzi_pitkaranta_variant(tmp_path):
    # measured: RMS vs Ghia 0.0204 (16^2), 0.00693 (32^2), 0.00135 (64^2); lower order than Rhie-Chow
    rms, _, ns, _ = ghia_error(tmp_path, 32, pressure_stabilisation="brezzi_pitkaranta")
    assert rms < 0.0085
    assert relative_divergence(ns) < 1e-14


def test_cavity_upwind_is_first_order_but_converges(tmp_path):
    # measured: RMS vs Ghia 0.0283 (16^2), 0.0134 (32^2), 0.0060 (64^2)
    rms, _, _, _ = ghia_error(tmp_path, 32, convection="upwind")
    assert 0.010 < rms < 0.016


# -- 2. two-layer channels, viscosity ratio 1e6 ----------------------------------------
RATIO, H, L, H_INTERFACE = 1e6, 1.0, 0.5, 0.5


def two_layer(tmp: Path, ny: int, top_velocity: float, dp: float) -> tuple[NavierStokes, np.ndarray]:
    silo = rectangle(tmp, H, L, ny, 4)
    left, right = sides(L)
    ns = build(
        silo,
        rho=lambda x, y: np.ones_like(x),
        eta=lambda x, y: np.where(y < H_INTERFACE, RATIO, 1.0),
        bcs=[VelocityBC("top", top_velocity, 0.0), PressureBC(left, dp), PressureBC(right, 0.0)],
        gravity=0.0,
    )
    assert steady(ns) <= 2  # Stokes: one solve, the second sweep confirms
    return ns, silo.mesh.cellCenters.value[1]


def test_two_layer_couette(tmp_path):
    # piecewise linear: reproduced to round-off (measured 3e-12) with the harmonic face viscosity
    ns, y = two_layer(tmp_path, 16, 1.0, 0.0)
    e1, e2 = RATIO, 1.0
    stress = 1.0 / (H_INTERFACE / e1 + (H - H_INTERFACE) / e2)
    exact = np.where(y < H_INTERFACE, stress * y / e1, stress * (H_INTERFACE / e1 + (y - H_INTERFACE) / e2))
    u = ns.velocity.value
    assert np.abs(u[0] - exact).max() / exact.max() < 1e-9
    assert np.abs(u[1]).max() / exact.max() < 1e-9
    assert relative_divergence(ns) < 1e-14


def poiseuille_exact(y: np.ndarray, gradient: float) -> np.ndarray:
    return two_layer_poiseuille(y, H, H_INTERFACE, RATIO, 1.0, gradient)


def test_two_layer_poiseuille_second_order(tmp_path):
    # measured max error / u_max: 6.67e-2 (8), 1.59e-2 (16), 3.92e-3 (32), 9.78e-4 (64 cells high)
    errors = {}
    for ny in (16, 32):
        ns, y = two_layer(tmp_path, ny, 0.0, 1.0 * L)
        exact = poiseuille_exact(y, 1.0)
        errors[ny] = np.abs(ns.velocity.value[0] - exact).max() / exact.max()
        assert np.abs(ns.velocity.value[1]).max() / exact.max() < 1e-9
        assert relative_divergence(ns) < 1e-14
    assert errors[32] < 0.0045
    assert errors[16] / errors[32] > 3.8


@pytest.mark.parametrize(("face_viscosity", "tol"), [("arithmetic", 1e-9), ("harmonic", 3e-3)])
def test_transpose_viscous_term_with_variable_viscosity(tmp_path, face_viscosity, tol):
    # u = (y, 0), eta = 1 + x: div[eta grad u] = 0 but div[eta grad u^T] = (0, d eta/dx) = (0, 1),
    # so the discrete y momentum must carry a force of -1 N/m^3 per volume. Exact for the
    # arithmetic face viscosity (linear eta); the harmonic mean is off by O(h^2): measured 2.2e-3
    silo = rectangle(tmp_path, 1.0, 1.0, 8, 8)
    ns = build(
        silo, rho=lambda x, y: np.ones_like(x), eta=lambda x, y: 1.0 + x, gravity=0.0, face_viscosity=face_viscosity
    )
    x, y = silo.mesh.cellCenters.value
    res = ns.residual(np.array([y, np.zeros_like(y)]), np.zeros_like(y))
    inner = (x > 0.2) & (x < 0.8) & (y > 0.2) & (y < 0.8)
    vol = np.asarray(silo.mesh.cellVolumes)
    assert np.allclose(res[0, inner] / vol[inner], 0.0, atol=1e-9)
    assert np.allclose(res[1, inner] / vol[inner], -1.0, rtol=tol, atol=0.0)


# -- 3. Navier slip ---------------------------------------------------------------------
def test_navier_slip_couette(tmp_path):
    # linear profile: exact to round-off (measured 3e-13 for 8, 16, 32 cells)
    slip, top = 0.2, 1.0
    silo = rectangle(tmp_path, H, 0.25, 16, 2)
    left, right = sides(0.25)
    bottom = lambda x, y: y < 1e-9  # noqa: E731
    ns = build(
        silo,
        bcs=[SlipBC(bottom, slip), VelocityBC("top", top, 0.0), PressureBC(left), PressureBC(right)],
        gravity=0.0,
    )
    steady(ns)
    y = silo.mesh.cellCenters.value[1]
    assert np.abs(ns.velocity.value[0] - top * (slip + y) / (H + slip)).max() < 1e-9
    wall = ns.wall_velocity(np.asarray(ns.velocity.value))
    on_bottom = ns.xf[1, ns.fb[ns.bv]] < 1e-9
    assert np.allclose(wall[0, on_bottom], top * slip / (H + slip), rtol=1e-9)


# -- 4. hydrostatics --------------------------------------------------------------------
@pytest.mark.parametrize("profile", ["sharp", "smooth"])
def test_two_phase_column_at_rest(tmp_path, profile):
    # measured after 1 s (10 steps): max|u| 1.4e-13 (sharp), 1.9e-15 (smooth) m/s; pressure
    # vs rho_g g (h - y) 5.5e-4 (sharp), 6.9e-4 (smooth, the air's weight), vs exact 4e-6, 1.5e-5
    height, width, fill = 0.1, 0.02, 0.06
    if profile == "sharp":
        phi = lambda y: (y < fill).astype(float)  # noqa: E731
    else:
        phi = lambda y: 0.5 * (1 - np.tanh((y - fill) / 0.004))  # noqa: E731
    rho = lambda x, y: 1.2 + (1450 - 1.2) * phi(y)  # noqa: E731
    eta = lambda x, y: 1.8e-5 + (300 - 1.8e-5) * phi(y)  # noqa: E731
    silo = rectangle(tmp_path, height, width, 40, 8)
    ns = NavierStokes(gravity=G)  # walls no slip, open top p = 0 (the defaults of the names)
    manager = SweepManager(silo, [_Properties(rho, eta), ns], TimeControl(dt=0.1, adaptive=False))
    manager.run(1.0)
    assert manager.t == pytest.approx(1.0)
    assert np.abs(ns.velocity.value).max() < 1e-10
    y = silo.mesh.cellCenters.value[1]
    p = np.asarray(ns.pressure.value)
    below = y < fill - 0.01
    assert np.abs(p - 1450 * G * (fill - y))[below].max() / (1450 * G * fill) < 2e-3
    fine = np.linspace(0.0, height, 200001)
    r = rho(0, fine)
    weight = np.r_[0, np.cumsum(0.5 * (r[1:] + r[:-1]) * np.diff(fine))]
    exact = G * (weight[-1] - np.interp(y, fine, weight))
    assert np.abs(p - exact)[below].max() / exact.max() < 1e-4
    assert relative_divergence(ns) < 1e-10 or np.abs(ns.flux).sum() < 1e-12


@pytest.mark.parametrize("stabilisation", ["rhie_chow", "brezzi_pitkaranta"])
def test_sharp_column_stays_at_rest_over_many_steps(tmp_path, stabilisation):
    # a time-step instability of the momentum interpolation at a density jump grew
    # here by ~2x per step before the transient term used the cells' tau rho / dt
    phi = lambda y: (y < 0.06).astype(float)  # noqa: E731
    silo = rectangle(tmp_path, 0.1, 0.02, 40, 8)
    ns = build(
        silo,
        rho=lambda x, y: 1.2 + 1448.8 * phi(y),
        eta=lambda x, y: 1.8e-5 + 300 * phi(y),
        pressure_stabilisation=stabilisation,
    )
    for _ in range(40):
        ns.begin_step(0.0, 0.1)
        ns.sweep(0.1)
        ns.sweep(0.1)
    assert np.abs(ns.velocity.value).max() < 1e-10  # measured 2.5e-13 (RC), 1.6e-13 (BP)


class _Viscosity(Submodel):
    """A fixed viscosity field from phi (unregistered: a test helper only)."""

    provides = ("viscosity",)

    def __init__(self, granular: float, air: float) -> None:
        super().__init__()
        self.granular, self.air = granular, air

    def setup(self, mesh, fields, context) -> None:
        super().setup(mesh, fields, context)
        self.viscosity = fields.provide("viscosity", fp.CellVariable(mesh=mesh.mesh, value=self.air), "test")

    def link(self) -> None:
        phi = np.asarray(self.fields["phi"].value)
        self.viscosity.setValue(self.air + (self.granular - self.air) * phi)


def closed_bed(silo: SiloMesh, face_density: str, **level_set: float) -> tuple[SweepManager, NavierStokes, object]:
    """A closed funnel silo filled to 60 mm, the level set's density, at rest (a manager of 0.05 s steps)."""
    ls = ConservativeLevelSet(fill_height=0.06, granular_density=1450.0, air_density=1.2, **level_set)
    ns = NavierStokes(gravity=G, outlet_mode="closed", slip_length=0.002, face_density=face_density)
    manager = SweepManager(silo, [ls, _Viscosity(1e5, 1e-3), ns], TimeControl(dt=0.05, adaptive=False))
    return manager, ns, ls


@pytest.mark.parametrize("face_density", ["profile", "crossing"])
def test_level_layering_of_the_level_set_stays_at_rest_on_triangles(tmp_path, face_density):
    # with the mean density of the level set's profile along the centre lines, a level tanh layering on
    # triangles is balanced by a pressure to round-off, and phi does not change (the re-initialisations
    # are skipped). The crossing-point weighting of the cells' densities is exact only for a jump at a
    # face: the bed moves
    silo = make_mesh(preset_geometry("short-funnel", "coarse"), tmp_path / "funnel")
    manager, ns, ls = closed_bed(silo, face_density, interface_width=0.003)
    phi0 = np.array(ls.phi.value)
    manager.run(1.0)
    speed = np.hypot(*np.asarray(ns.velocity.value))
    if face_density == "profile":
        assert speed.max() < 1e-15
        assert np.array_equal(np.asarray(ls.phi.value), phi0)
        assert ls.reinit_skipped == 2 and ls.motion < 1e-8
    else:
        assert speed[phi0 > 0.5].max() > 1e-9


def test_bed_with_a_width_per_cell_is_not_a_level_layering(tmp_path):
    # eps per cell (the default) makes the initial density no function of height on an unstructured
    # mesh: no pressure balances it and the diffuse model's bed moves (docs/verification.rst, the
    # stress suite's static bed)
    silo = make_mesh(preset_geometry("short-funnel", "coarse"), tmp_path / "funnel")
    manager, ns, _ = closed_bed(silo, "profile")
    manager.run(0.05)
    assert np.hypot(*np.asarray(ns.velocity.value)).max() > 1e-9


def test_profile_face_density_is_the_mean_of_the_profile():
    from scipy.integrate import quad

    law = BlendedDensity(1450.0, 1.2)
    s0, s1 = np.array([-3.0, 0.5, 2.0, 1.0, 40.0, -40.0]), np.array([1.0, 0.5 + 1e-5, -2.5, 1.0 + 2e-3, -40.0, 20.0])
    phi0, phi1 = 1.0 / (1.0 + np.exp(-s0)), 1.0 / (1.0 + np.exp(-s1))
    mean = law.segment_means(phi0, phi1, np.full(s0.size, 0.25))
    for k in range(4):  # the mean of the logistic over [s0, s1], by quadrature
        integral, _ = quad(lambda t: 1.0 / (1.0 + np.exp(-t)), s0[k], s1[k], epsabs=0.0, epsrel=1e-13)
        assert mean[k] == pytest.approx(law.values(integral / (s1[k] - s0[k])), rel=1e-12)
    # both ends saturated on opposite sides: the jump is placed where the centre line crosses the face
    assert mean[4] == law.values(0.25)
    # beyond the limit a coordinate is read as -36; near phi = 1 it is known from phi only to
    # eps / (1 - phi) (here 5e-8 at s = 20), hence the wider tolerance
    integral, _ = quad(lambda t: 1.0 / (1.0 + np.exp(-t)), -36.0, 20.0, epsabs=0.0, epsrel=1e-13)
    assert mean[5] == pytest.approx(law.values(integral / 56.0), rel=1e-8)


# -- 5. axisymmetric Poiseuille ---------------------------------------------------------
def test_axisymmetric_pipe_poiseuille(tmp_path):
    # measured max error / u_max: 3.92e-3 (8), 9.78e-4 (16), 2.44e-4 (32 cells over R);
    # flow rate error 1.6e-2, 3.9e-3, 9.8e-4
    radius, length, gradient = 0.2, 1.0, 1.0
    errors = {}
    for nr in (8, 16):
        geometry = ColumnGeometry(length, radius, 10, nr)
        planar = make_mesh(geometry, tmp_path / f"pipe{nr}")
        mesh = AxisymmetricGmsh2D(str(planar.msh_path))
        silo = SiloMesh(mesh=mesh, geometry=geometry, boundaries=classify_boundaries(mesh, geometry))
        ns = pipe_solver(silo, gradient * length)
        assert steady(ns) <= 2
        r = mesh.cellCenters.value[0]
        exact = gradient * (radius**2 - r**2) / 4.0
        errors[nr] = np.abs(ns.velocity.value[1] - exact).max() / exact.max()
        top = ns.xf[1, ns.fb] > length * (1 - 1e-9)
        rate = 2 * math.pi * ns.flux[ns.fb][top].sum()
        assert rate == pytest.approx(math.pi * gradient * radius**4 / 8, rel=5e-3 if nr == 16 else 2e-2)
        assert relative_divergence(ns) < 1e-14
        assert np.abs(ns.velocity.value[0]).max() < 1e-12
    assert errors[16] < 1.5e-3
    assert errors[8] / errors[16] > 3.8


# -- the field contract and the Submodel protocol ---------------------------------------
def test_field_contract_and_face_fluxes(tmp_path):
    silo = rectangle(tmp_path, 1.0, 1.0, 8, 8)
    fields = FieldRegistry(silo)
    ns = NavierStokes(bcs=[VelocityBC("top", 1.0, 0.0)], inertia=True, viscosity=0.01, gravity=0.0)
    ns.setup(silo, fields, {})
    ns.link()
    for name in ("velocity", "face_velocity", "pressure", "shear_rate"):
        assert fields.owner(name) == "navier_stokes"
    steady(ns)
    m = silo.mesh
    # the transported flux: face_velocity . n A, exactly the continuity fluxes
    flux = (np.asarray(fields["face_velocity"].value) * np.asarray(m.faceNormals)).sum(axis=0) * m._faceAreas
    assert np.allclose(flux, ns.flux, rtol=0, atol=1e-15)
    assert relative_divergence(ns) < 1e-14
    assert np.all(np.asarray(fields["shear_rate"].value) >= 0)
    assert ns.diagnostics()["flow_divergence_relative"] < 1e-14


def test_shear_rate_of_simple_shear(tmp_path):
    silo = rectangle(tmp_path, H, 0.25, 8, 2)
    left, right = sides(0.25)
    ns = build(silo, bcs=[VelocityBC("top", 2.0, 0.0), PressureBC(left), PressureBC(right)], gravity=0.0)
    steady(ns)
    assert np.allclose(ns.shear_rate.value, 2.0, rtol=1e-9)


def test_rollback_and_state_round_trip(tmp_path):
    silo = rectangle(tmp_path, 1.0, 1.0, 8, 8)
    ns = build(silo, bcs=[VelocityBC("top", 1.0, 0.0)], viscosity=0.01, gravity=0.0)
    ns.begin_step(0.0, 0.1)
    ns.sweep(0.1)
    saved = ns.state()
    ns.begin_step(0.1, 0.1)
    ns.sweep(0.1)
    assert not np.allclose(ns.state()["velocity"], saved["velocity"])
    ns.rollback()
    for key, value in saved.items():
        assert np.array_equal(ns.state()[key], value)
    fresh = build(silo, bcs=[VelocityBC("top", 1.0, 0.0)], viscosity=0.01, gravity=0.0)
    fresh.load_state(saved)
    assert np.array_equal(np.asarray(fresh.face_velocity.value), np.asarray(ns.face_velocity.value))


@pytest.mark.parametrize("ratio", [1e4, 1e8])
def test_very_viscous_inclusion_moves_rigidly(tmp_path, ratio):
    # a block `ratio` times more viscous inside the Re = 100 cavity. Its core strain rate
    # must fall like 1/ratio (measured core/outside median: 2.8e-4 for 1e4, 2.8e-8 for 1e8;
    # with geometric least-squares weights in the transpose term it stalled at 0.11 for any
    # ratio). The Newton sweeps reach ~1e-8 for 1e8 (condition number ~1e16 after row scaling)
    silo = rectangle(tmp_path, 1.0, 1.0, 32, 32)
    block = lambda x, y: (x > 0.25) & (x < 0.75) & (y > 0.25) & (y < 0.5)  # noqa: E731
    ns = build(
        silo,
        rho=lambda x, y: np.ones_like(x),
        eta=lambda x, y: np.where(block(x, y), 0.01 * ratio, 0.01),
        bcs=[VelocityBC("top", 1.0, 0.0)],
        inertia=True,
        gravity=0.0,
    )
    residuals = [ns.sweep(math.inf) for _ in range(10)]
    assert min(residuals) < 1e-7
    assert relative_divergence(ns) < 1e-12
    x, y = silo.mesh.cellCenters.value
    core = (x > 0.3) & (x < 0.7) & (y > 0.3) & (y < 0.45)
    strain = np.asarray(ns.shear_rate.value)
    assert np.median(strain[core]) / np.median(strain[~block(x, y)]) < 5.0 / ratio


@pytest.mark.parametrize("axisymmetric", [True, False])
def test_silo_discharge_smoke(tmp_path, axisymmetric):
    # the default boundary names of a silo (unstructured triangles): slip walls, open top,
    # plug outlet, symmetry axis; the discharged volume enters as air through the top
    silo = make_mesh(preset_geometry("short-funnel", "coarse", axisymmetric=axisymmetric), tmp_path / "silo")
    y = silo.mesh.cellCenters.value[1]
    fill = float(np.quantile(y, 0.75))
    phi = lambda y: 0.5 * (1 - np.tanh((y - fill) / 0.002))  # noqa: E731
    props = _Properties(lambda x, y: 1.2 + 1448.8 * phi(y), lambda x, y: 1e-2 + 300 * phi(y))
    ns = NavierStokes(outlet_velocity=0.01, slip_length=0.002, inertia=True)
    manager = SweepManager(silo, [props, ns], TimeControl(dt=1e-3, max_sweeps=15))
    manager.run(0.01)
    assert relative_divergence(ns) < 1e-12
    outlet = silo.boundaries["outlet"][ns.fb]
    top = silo.boundaries["top"][ns.fb]
    out_flux = ns.flux[ns.fb][outlet].sum()
    expected = 0.01 * silo.mesh._faceAreas[ns.fb][outlet].sum()  # r-weighted when axisymmetric
    assert out_flux == pytest.approx(expected, rel=1e-12)
    assert ns.flux[ns.fb][top].sum() == pytest.approx(-out_flux, rel=1e-9)
    speed = np.sqrt((np.asarray(ns.velocity.value) ** 2).sum(axis=0))
    assert speed.max() < 0.05  # measured 0.0103 (axisymmetric), 0.0102 (planar) m/s


def test_bad_parameter_is_a_scene_error():
    with pytest.raises(SceneError):
        NavierStokes(convection="quick")
    with pytest.raises(SceneError):
        NavierStokes(viscosity=-1.0)


# -- 6. triangles: non-orthogonal correction, tangential transpose term, balanced Gauss-Green --
def _silo_from_msh(path: Path, geometry: ColumnGeometry, axisymmetric: bool) -> SiloMesh:
    mesh = (AxisymmetricGmsh2D if axisymmetric else fp.Gmsh2D)(str(path))
    return SiloMesh(mesh=mesh, geometry=geometry, boundaries=classify_boundaries(mesh, geometry), msh_path=path)


def gmsh_rectangle(tmp: Path, width: float, height: float, h: float, axisymmetric=False, split_y=None) -> SiloMesh:
    """Gmsh's Frontal-Delaunay triangles (size h, 5 smoothing passes, as the silo meshes) on a rectangle.

    ``split_y``: a mesh line at that height, so that a layer interface lies on faces.
    """
    import gmsh

    path = tmp / f"gmsh_{width}_{height}_{h:.6f}_{split_y}_{int(axisymmetric)}.msh"
    gmsh.initialize(readConfigFiles=False, interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("rectangle")
        geo = gmsh.model.geo
        heights = [0.0] + ([split_y] if split_y else []) + [height]
        left = [geo.addPoint(0.0, y, 0.0, h) for y in heights]
        right = [geo.addPoint(width, y, 0.0, h) for y in heights]
        across = [geo.addLine(a, b) for a, b in zip(left, right, strict=True)]
        for k in range(len(heights) - 1):
            up_left, up_right = geo.addLine(left[k], left[k + 1]), geo.addLine(right[k], right[k + 1])
            geo.addPlaneSurface([geo.addCurveLoop([across[k], up_right, -across[k + 1], -up_left])])
        geo.synchronize()
        for name, value in (("General.NumThreads", 1), ("Mesh.Algorithm", 6), ("Mesh.Smoothing", 5)):
            gmsh.option.setNumber(name, value)
        gmsh.option.setNumber("Mesh.MshFileVersion", 2.2)
        gmsh.model.mesh.generate(2)
        gmsh.write(str(path))
    finally:
        gmsh.finalize()
    return _silo_from_msh(path, ColumnGeometry(height, width, 1, 1), axisymmetric)


def perturbed_triangles(
    tmp: Path, width: float, height: float, nx: int, ny: int, axisymmetric=False, fixed_y=(), seed=0
) -> SiloMesh:
    """A grid of nx x ny squares, each split along a random diagonal, inner vertices moved by up to 1/4 cell.

    Max non-orthogonality 46-63 degrees (mean 14-16): far worse than Gmsh's triangles. Rows of
    vertices at the heights ``fixed_y`` move only sideways (a layer interface on faces).
    """
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.linspace(0, width, nx + 1), np.linspace(0, height, ny + 1), indexing="ij")
    inner_x, inner_y = (x > 0) & (x < width), (y > 0) & (y < height)
    for fixed in fixed_y:
        inner_y &= np.abs(y - fixed) > 1e-12
    x = x + inner_x * rng.uniform(-0.25, 0.25, x.shape) * width / nx
    y = y + inner_y * rng.uniform(-0.25, 0.25, y.shape) * height / ny
    ids = np.arange(x.size).reshape(x.shape) + 1
    flip = rng.random((nx, ny)) < 0.5
    triangles = []
    for i in range(nx):
        for j in range(ny):
            a, b, c, d = ids[i, j], ids[i + 1, j], ids[i + 1, j + 1], ids[i, j + 1]
            triangles += [(a, b, c), (a, c, d)] if flip[i, j] else [(a, b, d), (b, c, d)]
    lines = ["$MeshFormat", "2.2 0 8", "$EndMeshFormat", "$Nodes", str(x.size)]
    coords = zip(x.ravel(), y.ravel(), strict=True)
    lines += [f"{k + 1} {float(xv)!r} {float(yv)!r} 0" for k, (xv, yv) in enumerate(coords)]
    lines += ["$EndNodes", "$Elements", str(len(triangles))]
    lines += [f"{k + 1} 2 2 1 1 {a} {b} {c}" for k, (a, b, c) in enumerate(triangles)]
    path = tmp / f"perturbed_{nx}x{ny}_{seed}_{int(axisymmetric)}.msh"
    path.write_text("\n".join([*lines, "$EndElements", ""]))
    return _silo_from_msh(path, ColumnGeometry(height, width, ny, nx), axisymmetric)


def observed_order(sizes: list[float], errors: list[float]) -> float:
    """Least-squares slope of log(error) against log(cell size) (-)."""
    return float(np.polyfit(np.log(sizes), np.log(errors), 1)[0])


def triangle_channel(silo: SiloMesh, ratio: float) -> tuple[float, float]:
    """Plane Poiseuille (two layers, interface y = H/2, viscosity ratio ``ratio``): max error and cross flow."""
    left, right = sides(L)
    ns = build(
        silo,
        rho=lambda x, y: np.ones_like(x),
        eta=lambda x, y: np.where(y < H_INTERFACE, ratio, 1.0),
        bcs=[VelocityBC("top", 0.0, 0.0), PressureBC(left, 1.0 * L), PressureBC(right, 0.0)],
        gravity=0.0,
    )
    assert ns.tangential and ns.gauss_green  # "auto" on a non-orthogonal mesh
    assert steady(ns) <= 2
    assert relative_divergence(ns) < 1e-13
    y = silo.mesh.cellCenters.value[1]
    exact = two_layer_poiseuille(y, H, H_INTERFACE, ratio, 1.0, 1.0)
    u = ns.velocity.value
    return float(np.abs(u[0] - exact).max() / exact.max()), float(np.abs(u[1]).max() / exact.max())


# measured max error / u_max at 8, 16, 32 cells across (88-1232 Gmsh triangles, 64-1024 perturbed),
# fitted order, and max|v| / u_max on the finest mesh:
#   one viscosity, Gmsh:      6.1e-3, 1.9e-3, 4.3e-4 (order 1.91), 1.5e-4; the scheme of the quads (no
#                             corrections, least-squares force, gradient transpose term): 0.163, 0.094, 0.051
#   one viscosity, perturbed: 1.5e-2, 3.7e-3, 1.2e-3 (order 1.80), 7.7e-4; without: 0.67, 1.32, 0.33
#   ratio 1e6, Gmsh:          2.4e-2, 7.6e-3, 1.7e-3 (order 1.90), 5.9e-4
#   ratio 1e6, perturbed:     4.1e-2, 1.5e-2, 4.4e-3 (order 1.62), 2.9e-3
@pytest.mark.parametrize(
    ("mesh", "ratio", "finest", "order", "cross_flow"),
    [
        ("gmsh", 1.0, 6e-4, 1.7, 3e-4),
        ("perturbed", 1.0, 1.8e-3, 1.6, 1.5e-3),
        ("gmsh", RATIO, 2.5e-3, 1.7, 1e-3),
        ("perturbed", RATIO, 6.5e-3, 1.5, 5e-3),
    ],
)
def test_plane_poiseuille_on_triangles(tmp_path, mesh, ratio, finest, order, cross_flow):
    errors, cross = [], []
    for n in (8, 16, 32):
        if mesh == "gmsh":
            silo = gmsh_rectangle(tmp_path, L, H, H / n, split_y=H_INTERFACE)
        else:
            silo = perturbed_triangles(tmp_path, L, H, n // 2, n, fixed_y=(H_INTERFACE,), seed=n)
        err, cr = triangle_channel(silo, ratio)
        errors.append(err)
        cross.append(cr)
    assert errors[-1] < finest
    assert observed_order([1 / 8, 1 / 16, 1 / 32], errors) > order
    assert cross[-1] < cross_flow


# measured max error / u_max at 8, 16, 32 cells over R (pipe 2R long: 314-4770 Gmsh triangles,
# 256-4096 perturbed): Gmsh 3.7e-3, 1.2e-3, 2.9e-4 (order 1.83), flow rate +6.9e-3, +1.6e-3, +5.0e-4;
# perturbed 6.1e-3, 1.3e-3, 4.7e-4 (order 1.85), flow rate +1.1e-2, +2.6e-3, +4.5e-4
@pytest.mark.parametrize(("mesh", "finest", "rate_error"), [("gmsh", 4e-4, 7e-4), ("perturbed", 6.5e-4, 7e-4)])
def test_axisymmetric_pipe_poiseuille_on_triangles(tmp_path, mesh, finest, rate_error):
    radius, length, gradient = 0.2, 0.4, 1.0
    errors = []
    for n in (8, 16, 32):
        if mesh == "gmsh":
            silo = gmsh_rectangle(tmp_path, radius, length, radius / n, axisymmetric=True)
        else:
            silo = perturbed_triangles(tmp_path, radius, length, n, 2 * n, axisymmetric=True, seed=n)
        ns = pipe_solver(silo, gradient * length)
        assert steady(ns) <= 2
        assert relative_divergence(ns) < 1e-14
        r = silo.mesh.cellCenters.value[0]
        exact = gradient * (radius**2 - r**2) / 4.0
        errors.append(np.abs(ns.velocity.value[1] - exact).max() / exact.max())
        assert np.abs(ns.velocity.value[0]).max() / exact.max() < 4e-3  # measured 3.7e-3 at n = 8
    top = ns.xf[1, ns.fb] > length * (1 - 1e-9)
    rate = 2 * math.pi * ns.flux[ns.fb][top].sum()
    assert rate == pytest.approx(math.pi * gradient * radius**4 / 8, rel=rate_error)
    assert errors[-1] < finest
    assert observed_order([1 / 8, 1 / 16, 1 / 32], errors) > 1.6


@pytest.mark.parametrize("mesh", ["gmsh", "perturbed"])
def test_linear_shear_is_exact_on_triangles(tmp_path, mesh):
    # every operator is exact for a linear velocity: measured max error 5e-15 (Gmsh), 1.5e-14 (perturbed)
    silo = (
        gmsh_rectangle(tmp_path, 0.5, 1.0, 1 / 12) if mesh == "gmsh" else perturbed_triangles(tmp_path, 0.5, 1, 6, 12)
    )
    left, right = sides(0.5)
    ns = build(silo, bcs=[VelocityBC("top", 1.0, 0.0), PressureBC(left), PressureBC(right)], gravity=0.0)
    steady(ns)
    y = silo.mesh.cellCenters.value[1]
    assert np.abs(ns.velocity.value[0] - y).max() < 1e-12
    assert np.abs(ns.velocity.value[1]).max() < 1e-12
    assert np.allclose(ns.shear_rate.value, 1.0, rtol=1e-10)


@pytest.mark.parametrize(("profile", "split", "bound"), [("smooth", False, 1e-6), ("sharp", True, 1e-10)])
def test_two_phase_column_at_rest_on_triangles(tmp_path, profile, split, bound):
    # Gmsh triangles, 2.5 mm (~780 cells), 10 steps of 0.1 s. measured max|u|: tanh over 4 mm 6.9e-7 m/s
    # (the scheme of the quads on the same mesh: 5.2e-7); a sharp step with a mesh line at the surface
    # 1.1e-12 m/s (the quads' scheme 1.1e-7). Not tested, because it fails with any of the schemes: a
    # sharp step across triangles, whose cell-wise density is not stratified (25 m/s here, 18.5 m/s with
    # the quads' scheme); the level set's phi is smooth
    height, width, fill = 0.1, 0.02, 0.06
    if profile == "sharp":
        phi = lambda y: (y < fill).astype(float)  # noqa: E731
    else:
        phi = lambda y: 0.5 * (1 - np.tanh((y - fill) / 0.004))  # noqa: E731
    silo = gmsh_rectangle(tmp_path, width, height, 0.0025, split_y=fill if split else None)
    rho = lambda x, y: 1.2 + (1450 - 1.2) * phi(y)  # noqa: E731
    eta = lambda x, y: 1.8e-5 + (300 - 1.8e-5) * phi(y)  # noqa: E731
    ns = NavierStokes(gravity=G)
    manager = SweepManager(silo, [_Properties(rho, eta), ns], TimeControl(dt=0.1, adaptive=False))
    manager.run(1.0)
    assert ns.tangential and ns.gauss_green
    assert np.abs(ns.velocity.value).max() < bound
    y = silo.mesh.cellCenters.value[1]
    p = np.asarray(ns.pressure.value)
    below = y < fill - 0.01
    # measured 7.6e-4 (smooth: the air's weight), 5.5e-4 (sharp)
    assert np.abs(p - 1450 * G * (fill - y))[below].max() / (1450 * G * fill) < 1e-3


# -- 7. walls in two phases: free slip in air, Navier slip in granular material --------------
def test_phase_wall_couette_is_free_in_air(tmp_path):
    # the bottom is the default 'wall' (slip length 0.2 m), the lid moves at 1 m/s, open ends.
    # Linear profiles, exact to round-off (measured 1e-14): granular (phi = 1) the Navier-slip
    # Couette, air (phi = 0) a plug moving with the lid; air_wall = "same" keeps the slip length
    slip, top = 0.2, 1.0
    silo = rectangle(tmp_path, H, 0.25, 16, 2)
    left, right = sides(0.25)
    y = silo.mesh.cellCenters.value[1]
    cases = [(1.0, "free_slip", top * (slip + y) / (H + slip)), (0.0, "free_slip", top + 0 * y)]
    cases.append((0.0, "same", top * (slip + y) / (H + slip)))
    for phi, air_wall, exact in cases:
        ns = build(
            silo,
            rho=lambda x, y: np.ones_like(x),
            eta=lambda x, y: np.ones_like(x),
            phi=lambda x, y, phi=phi: np.full_like(x, phi),
            bcs=[VelocityBC("top", top, 0.0), PressureBC(left), PressureBC(right)],
            slip_length=slip,
            air_wall=air_wall,
            gravity=0.0,
        )
        steady(ns)
        assert np.abs(ns.velocity.value[0] - exact).max() < 1e-12
        assert np.abs(ns.velocity.value[1]).max() < 1e-12


def test_phase_wall_channel_granular_side_slips_air_side_free(tmp_path):
    # vertical channel 1 m wide, driven by gravity (rho = 1, eta = 1, open top and bottom): the
    # left half granular (phi = 1, its wall slips with lambda = 0.1 m), the right half air (its
    # wall frictionless). Exact: v = (rho g / eta)(x^2/2 - W x - lambda W); with air_wall = "same"
    # v = (rho g / 2 eta) x (x - W) - lambda rho g W / (2 eta). measured max error / max|v| at
    # 32 cells across: 2.0e-4 (free slip), 7.0e-4 (same)
    width, slip = 1.0, 0.1
    silo = rectangle(tmp_path, 0.25, width, 2, 32)
    x = silo.mesh.cellCenters.value[0]
    gravity = G
    exact = {
        "free_slip": gravity * (x**2 / 2 - width * x - slip * width),
        "same": gravity / 2 * x * (x - width) - slip * gravity * width / 2,
    }
    for air_wall, v_exact in exact.items():
        ns = build(
            silo,
            rho=lambda x, y: np.ones_like(x),
            eta=lambda x, y: np.ones_like(x),
            phi=lambda x, y: (x < width / 2).astype(float),
            bcs=[PressureBC(lambda x, y: y < 1e-9, 0.0)],  # the bottom is open too
            slip_length=slip,
            air_wall=air_wall,
            gravity=gravity,
        )
        assert steady(ns) <= 2
        v = np.asarray(ns.velocity.value[1])
        assert np.abs(v - v_exact).max() / np.abs(v_exact).max() < (4e-4 if air_wall == "free_slip" else 1.4e-3)
        assert np.abs(ns.velocity.value[0]).max() < 1e-9 * np.abs(v_exact).max()
        right_wall = ns.xf[0, ns.fb[ns.bv]] > width * (1 - 1e-9)
        wall = ns.wall_velocity(np.asarray(ns.velocity.value))
        cell = np.asarray(ns.velocity.value)[1, ns.cb[ns.bv]]
        if air_wall == "free_slip":
            assert np.allclose(wall[1, right_wall], cell[right_wall], rtol=1e-12)  # no friction in air
        else:
            assert np.all(np.abs(wall[1, right_wall]) < 0.9 * np.abs(cell[right_wall]))


def test_phase_wall_friction_is_scaled_by_phi(tmp_path):
    # the blend: tangential conductance eta A d_n / (lambda + d_n) / d_n times phi of the wall cell
    silo = rectangle(tmp_path, 1.0, 1.0, 4, 4)
    phi = lambda x, y: np.clip(1.5 * x - 0.25, -1, 2)  # noqa: E731  (clipped to [0, 1] by the solver)
    ns = build(silo, rho=lambda x, y: np.ones_like(x), eta=lambda x, y: np.ones_like(x), phi=phi, slip_length=0.1)
    dn = ns.dn_bnd[ns.bv]
    x = ns.xc[0, ns.cb[ns.bv]]
    expected = np.clip(phi(x, 0), 0, 1) * dn / (0.1 + dn)
    assert np.allclose(ns.wall_friction(), expected, rtol=1e-14, atol=0)
    unphased = build(silo, slip_length=0.1)  # no phi field: the slip length everywhere
    assert np.allclose(unphased.wall_friction(), dn / (0.1 + dn), rtol=1e-14)


# -- 8. the outlet: imposed velocity, flow rate, Beverloo's rate, closed -----------------------
def outlet_flux(ns: NavierStokes, silo: SiloMesh) -> float:
    """Net outward flux through the 'outlet' faces: m^3/s (axisymmetric, times 2 pi) or m^2/s (planar)."""
    out = ns.flux[silo.boundaries["outlet"]].sum()
    return float(2 * math.pi * out if silo.axisymmetric else out)


def short_mass(tmp: Path, axisymmetric: bool) -> SiloMesh:
    return make_mesh(preset_geometry("short-mass", "coarse", axisymmetric=axisymmetric), tmp / f"mass{axisymmetric}")


def test_outlet_flow_rate_is_imposed_exactly_when_axisymmetric(tmp_path):
    silo = short_mass(tmp_path, axisymmetric=True)
    rate = 1.5e-4  # m^3/s, the paper's mass-flow silo
    ns = build(silo, outlet_mode="flow_rate", outlet_flow_rate=rate, viscosity=10.0, density=1450.0)
    ns.sweep(math.inf)
    assert outlet_flux(ns, silo) == pytest.approx(rate, rel=1e-12)
    top = 2 * math.pi * ns.flux[silo.boundaries["top"]].sum()
    assert top == pytest.approx(-rate, rel=1e-9)  # what leaves enters as air through the top
    report = ns.outlet_discharge()
    outlet_area = 2 * math.pi * silo.mesh._faceAreas[silo.boundaries["outlet"]].sum()  # 2 pi int r dr
    assert outlet_area == pytest.approx(math.pi * 0.0125**2, rel=1e-12)
    assert report.velocity == pytest.approx(rate / outlet_area, rel=1e-14)
    assert report.flow_rate == rate and report.outlet_diameter == 0.025
    assert math.isnan(report.mass_rate)  # no bulk density known
    assert np.allclose(ns.face_velocity.value[1][silo.boundaries["outlet"]], -report.velocity, rtol=1e-12)


def test_outlet_flow_rate_planar_imposes_the_velocity_of_the_cylindrical_outlet(tmp_path):
    silo = short_mass(tmp_path, axisymmetric=False)
    rate, width = 1.5e-4, 0.025
    ns = build(silo, outlet_mode="flow_rate", outlet_flow_rate=rate, viscosity=10.0)
    ns.sweep(math.inf)
    velocity = rate / (math.pi * (width / 2) ** 2)
    assert ns.outlet_discharge().velocity == pytest.approx(velocity, rel=1e-14)
    assert outlet_flux(ns, silo) == pytest.approx(velocity * width, rel=1e-12)  # m^2/s per metre of depth
    assert ns.outlet_discharge().mesh_flux == pytest.approx(velocity * width, rel=1e-12)


def test_beverloo_flow_rate_scaling():
    d, rho_b, g = 1e-3, 1450.0, 9.81
    w = beverloo_flow_rate(0.025, d, rho_b)
    assert w == pytest.approx(0.58 * rho_b * math.sqrt(g) * (0.025 - 1.5 * d) ** 2.5, rel=1e-14)
    for d0 in (0.0125, 0.05, 0.1):
        ratio = beverloo_flow_rate(d0, d, rho_b) / w
        assert ratio == pytest.approx(((d0 - 1.5 * d) / (0.025 - 1.5 * d)) ** 2.5, rel=1e-13)
    assert beverloo_flow_rate(0.025, d, 600.0) / 600.0 == pytest.approx(w / rho_b, rel=1e-14)  # Q: no rho_b
    assert beverloo_flow_rate(0.025, d, rho_b, c=0.64, k=2.0, gravity=1.62) == pytest.approx(
        0.64 * rho_b * math.sqrt(1.62) * (0.025 - 2e-3) ** 2.5, rel=1e-14
    )
    assert beverloo_flow_rate(1.4e-3, d, rho_b) == 0.0  # D0 < k d: the outlet arches
    with pytest.raises(ValueError):
        beverloo_flow_rate(0.025, -1e-3, rho_b)


def test_beverloo_outlet_from_the_mixture(tmp_path):
    silo = short_mass(tmp_path, axisymmetric=True)
    mixture = Mixture(d_fine=1e-3, d_coarse=2e-3, omega0=0.5, rho_bulk=1450.0)  # mean d 1.5 mm
    ns = build(silo, outlet_mode="beverloo", viscosity=10.0, context={"mixture": mixture})
    mass = beverloo_flow_rate(0.025, 1.5e-3, 1450.0)
    report = ns.outlet_discharge()
    assert report.mass_rate == pytest.approx(mass, rel=1e-14)
    assert report.flow_rate == pytest.approx(mass / 1450.0, rel=1e-14)
    ns.sweep(math.inf)
    assert outlet_flux(ns, silo) == pytest.approx(mass / 1450.0, rel=1e-12)
    # parameters win over the mixture; without either Beverloo has no particle size
    own = build(silo, outlet_mode="beverloo", particle_diameter=3e-3, bulk_density=600.0, context={"mixture": mixture})
    assert own.outlet_discharge().mass_rate == pytest.approx(beverloo_flow_rate(0.025, 3e-3, 600.0), rel=1e-14)
    with pytest.raises(ValueError, match="beverloo"):
        build(silo, outlet_mode="beverloo")


def test_closed_outlet_is_a_no_slip_wall(tmp_path):
    silo = short_mass(tmp_path, axisymmetric=True)
    ns = build(silo, outlet_mode="closed", outlet_velocity=0.01, viscosity=10.0, density=1450.0)
    ns.sweep(math.inf)
    assert ns.outlet_discharge().velocity == 0.0 and ns.outlet_discharge().flow_rate == 0.0
    assert np.all(ns.flux[silo.boundaries["outlet"]] == 0.0)
    assert abs(ns.flux[silo.boundaries["top"]].sum()) < 1e-18  # nothing leaves, nothing enters
    on_outlet = silo.boundaries["outlet"][ns.fb[ns.bv]]
    assert np.all(ns.wall_velocity(np.asarray(ns.velocity.value))[:, on_outlet] == 0.0)  # no slip
    assert np.abs(ns.velocity.value).max() < 1e-9  # a fluid at rest in a closed silo


# -- 9. the linear solver: orderings and the reuse of LU factors --------------------------------
def test_lu_orderings_and_factor_reuse_agree(tmp_path):
    silo = make_mesh(preset_geometry("short-funnel", "coarse"), tmp_path / "funnel")
    y = silo.mesh.cellCenters.value[1]
    rng = np.random.default_rng(0)
    eta0 = np.where(y < np.quantile(y, 0.7), 10 ** rng.uniform(2, 5, y.size), 1e-2)
    props = {"rho": lambda x, y: np.where(y < np.quantile(y, 0.7), 1450.0, 1.2), "eta": lambda x, y: eta0}
    solutions = {}
    for ordering in ("nested_dissection", "MMD_AT_PLUS_A", "COLAMD"):
        ns = build(silo, **props, outlet_velocity=0.01, slip_length=0.002, lu_ordering=ordering)
        ns.sweep(math.inf)
        solutions[ordering] = np.r_[ns.velocity.value.ravel(), ns.pressure.value]
    scale = np.abs(solutions["COLAMD"]).max()
    for ordering in ("nested_dissection", "MMD_AT_PLUS_A"):
        assert np.abs(solutions[ordering] - solutions["COLAMD"]).max() < 1e-9 * scale
    # the order is a permutation of the cells
    order = nested_dissection(ns.cell_sum @ ns.cell_sum.T, ns.xc)
    assert np.array_equal(np.sort(order), np.arange(ns.n_cells))
    # a 1 % change of the viscosity: GMRES on the old factors, the same answer as a new factorisation
    reuse = build(silo, **props, outlet_velocity=0.01, slip_length=0.002)
    reuse.sweep(math.inf)
    reuse.viscosity_field.setValue(eta0 * (1 + 0.01 * np.sin(y * 300)))
    reuse.sweep(math.inf)
    assert reuse.factorisations == 1 and 1 < reuse.last_linear_iterations <= 30  # measured 7
    changed = {"rho": props["rho"], "eta": lambda x, y: eta0 * (1 + 0.01 * np.sin(y * 300))}
    fresh = build(silo, **changed, outlet_velocity=0.01, slip_length=0.002)
    fresh.sweep(math.inf)
    a = np.r_[reuse.velocity.value.ravel(), reuse.pressure.value]
    b = np.r_[fresh.velocity.value.ravel(), fresh.pressure.value]
    assert np.abs(a - b).max() < 1e-9 * np.abs(b).max()
    assert relative_divergence(reuse) < 1e-12
