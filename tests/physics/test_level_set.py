"""Conservative level set: Zalesak's slotted disk and the reversed single vortex on triangles.

The benchmarks are the ``zalesak`` and ``vortex`` scene presets
(:mod:`fipyseg.verification.level_set_cases`), run without output at the
coarse (cell size 0.04 m) and default (0.02 m) resolutions. The L1 shape
error is ``sum |phi - phi_0| V`` (m^2) against the initial smooth profile,
the exact solution of both after one period.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fipyseg.cases.level_set import level_set_results
from fipyseg.core.fields import FieldRegistry
from fipyseg.errors import SceneError
from fipyseg.geometry import RectangleGeometry, make_mesh, preset_geometry
from fipyseg.physics import ConservativeLevelSet, FixedDomain, PrescribedFlow
from fipyseg.physics.level_set import slotted_disk_distance
from fipyseg.scene import load_scene
from fipyseg.verification.level_set_cases import area_inside_contour, interface_errors

from .conftest import net_outflow

RESOLUTIONS = ("coarse", "default")  # fine (0.01 m) takes minutes: see docs/verification.rst


def run_level_set_case(
    name: str,
    workdir: str | Path,
    resolution: str = "default",
    assignments: Sequence[str] = (),
) -> dict[str, Any]:
    """Run a level-set preset in ``workdir`` without writing fields or figures; return its numbers.

    The numbers are those the preset's ``summary.json`` holds
    (:func:`level_set_results`), plus ``cells``, ``steps``,
    ``rejected_steps``, ``max_cfl`` and ``runtime_s`` (wall time of the time
    loop, s).

    Parameters
    ----------
    name
        ``"zalesak"`` or ``"vortex"`` (or any scene whose domain is the level set).
    workdir
        Folder for the mesh.
    resolution
        ``"coarse"``, ``"default"`` or ``"fine"`` (cell size 0.04, 0.02, 0.01 m).
    assignments
        ``--set`` style overrides, e.g. ``"domain.reinit_steps=0"``.
    """
    from fipyseg.runner import build_run

    quiet = ["output.fields=false", "output.figures=false", "output.checkpoint_seconds=0"]
    scene = load_scene(name, [*quiet, *assignments], resolution)
    run = build_run(scene, Path(workdir))
    stats = run.manager.run(run.t_end, run.output_times)
    ls = next(sm for sm in run.manager.submodels if isinstance(sm, ConservativeLevelSet))
    out = level_set_results(run, ls)
    out.update(
        cells=run.manager.mesh.mesh.numberOfCells,
        steps=stats.steps,
        rejected_steps=stats.rejected_steps,
        max_cfl=stats.max_cfl,
        runtime_s=stats.wall_time_s,
    )
    return out


def _report(name: str, rows: list[dict]) -> None:
    for r in rows:
        print(
            f"{name}: cells={r['cells']} steps={r['steps']} {r['runtime_s']:.1f} s "
            f"area_err={r['area_error']:.2e} contour_area_err={r['area_error_contour']:.2e} "
            f"L1={r['shape_error_l1']:.3e} phi in [{r['phi_min_run']:.2e}, 1 - {1 - r['phi_max_run']:.2e}]"
        )


@pytest.fixture(scope="module")
def zalesak(tmp_path_factory) -> list[dict]:
    tmp = tmp_path_factory.mktemp("zalesak")
    rows = [run_level_set_case("zalesak", tmp / res, res) for res in RESOLUTIONS]
    _report("zalesak", rows)
    return rows


@pytest.fixture(scope="module")
def vortex(tmp_path_factory) -> list[dict]:
    tmp = tmp_path_factory.mktemp("vortex")
    rows = [run_level_set_case("vortex", tmp / res, res) for res in RESOLUTIONS]
    _report("vortex", rows)
    return rows


#: L1 shape errors (m^2) at coarse / default, about 15 % above those of the runs in docs/verification.rst
#: (Conservative level set: Zalesak's disk and the single vortex)
L1_BOUNDS = {"zalesak": (0.0123, 0.0069), "vortex": (0.0142, 0.0060)}


@pytest.mark.slow
@pytest.mark.parametrize("name", ["zalesak", "vortex"])
def test_benchmark_conservative_bounded_converging(name, request):
    rows = request.getfixturevalue(name)
    for r in rows:
        assert r["periods"] == pytest.approx(1.0, abs=1e-12)
        assert r["rejected_steps"] == 0 and r["max_cfl"] <= 0.8 + 0.05
        assert r["phi_conservation_error"] < 1e-12  # in domain + out - in = initial, to round-off
        assert r["phi_min_run"] > -1e-6 and r["phi_max_run"] < 1.0 + 1e-6
        # nothing crosses the boundary of either domain, so the area is conserved to round-off
        assert r["area_error"] < 5e-3
        assert r["area_error"] < 1e-12
    l1 = [r["shape_error_l1"] for r in rows]
    assert l1[1] < 0.7 * l1[0]  # decreasing under refinement
    assert l1[0] < L1_BOUNDS[name][0] and l1[1] < L1_BOUNDS[name][1]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["zalesak", "vortex"])
def test_reinitialisation_does_not_hurt(name, request, tmp_path):
    """The tuned re-initialisation lowers the shape error against pure advection (coarse mesh)."""
    with_reinit = request.getfixturevalue(name)[0]
    without = run_level_set_case(name, tmp_path, "coarse", ["domain.reinit_steps=0"])
    print(f"{name} coarse: L1 {with_reinit['shape_error_l1']:.3e} with, {without['shape_error_l1']:.3e} without")
    assert with_reinit["shape_error_l1"] < 0.95 * without["shape_error_l1"]


# -- small cases ----------------------------------------------------------------------------
def _small_case(tmp, cell_size: float = 0.1, kind: str = "rotation", **params) -> ConservativeLevelSet:
    silo = make_mesh(RectangleGeometry(cell_size=cell_size), tmp)
    fields = FieldRegistry(silo)
    flow = PrescribedFlow(**PrescribedFlow.resolve_params({"kind": kind}, "flow"))
    flow.setup(silo, fields, {})
    ls = ConservativeLevelSet(**params)
    ls.setup(silo, fields, {})
    ls.link()
    return ls


def test_fitted_diffusion_keeps_the_profile_steady(tmp_path):
    """The initial tanh profile is (nearly) a steady state of the fitted re-initialisation, not of the plain one."""
    change = {}
    for diffusion in ("fitted", "plain"):
        ls = _small_case(tmp_path / diffusion, 0.04, "rest", initial_shape="disk", reinit_diffusion=diffusion)
        new = ls.reinitialise(ls.phi_initial, 100)
        change[diffusion] = interface_errors(ls.mesh.mesh, new, ls.phi_initial)
        assert change[diffusion]["area_error"] < 1e-13  # conservative
        assert new.min() > -1e-12 and new.max() < 1.0 + 1e-6
    # at h = 0.04 m after 100 pseudo-steps the fitted scheme's errors are an order of magnitude below the
    # plain one's, in L1 and in the contour area (the plain scheme widens the profile to about 2 eps)
    assert change["fitted"]["shape_error_l1"] < 1e-3 < 9e-3 < change["plain"]["shape_error_l1"]
    assert change["fitted"]["area_error_contour"] < 3e-3 < 3e-2 < change["plain"]["area_error_contour"]


@pytest.mark.parametrize("axisymmetric", [False, True], ids=["planar", "axi"])
def test_reinitialisation_keeps_a_silo_bed_at_rest(tmp_path, axisymmetric):
    """Re-initialising a flat bed at rest over and over leaves the bed full and the surface in place.

    The normal comes from the face gradient in the plane of the mesh. FiPy's own face gradient adds
    phi / r to the radial part on axisymmetric meshes (FiPy issue #547), which weakened the
    compression next to the axis: with FiPy's gradient phi fell far below 1 next to the axis after
    300 re-initialisations of 2 pseudo-steps on this coarse mesh; with the plane gradient phi 20 mm
    and more below the surface and the integral of |phi - phi_0| stay within the bounds below, planar
    and axisymmetric alike.
    """
    geometry = preset_geometry("short-funnel", "coarse", axisymmetric=True if axisymmetric else None)
    silo = make_mesh(geometry, tmp_path)
    fields = FieldRegistry(silo)
    flow = PrescribedFlow(**PrescribedFlow.resolve_params({"kind": "rest"}, "flow"))
    flow.setup(silo, fields, {})
    fill = 0.08
    ls = ConservativeLevelSet(fill_height=fill)
    ls.setup(silo, fields, {})
    ls.link()
    phi = ls.phi_initial
    for _ in range(300):
        phi = ls.reinitialise(phi, 2)
    y = np.asarray(silo.mesh.cellCenters.value)[1]
    deep = y < fill - 0.02
    assert deep.sum() > 200
    assert np.abs(phi - ls.phi_initial)[deep].max() < 5e-3
    assert float(((phi - ls.phi_initial) * ls._volume).sum()) == pytest.approx(0.0, abs=1e-13 * ls.initial_volume)
    assert float((np.abs(phi - ls.phi_initial) * ls._volume).sum()) < 1e-2 * ls.initial_volume


def test_initial_shapes(tmp_path):
    ls = _small_case(tmp_path, 0.02, "rest", initial_shape="slotted_disk")
    x, y = ls.mesh.mesh.cellCenters.value
    phi = np.asarray(ls.phi.value)
    # inside the disk away from the slot, in the slot, outside
    assert phi[np.hypot(x - 0.4, y - 0.75) < 0.01].min() > 0.95
    assert phi[(np.abs(x - 0.5) < 0.01) & (y > 0.62) & (y < 0.8)].max() < 0.5
    assert phi[np.hypot(x - 0.5, y - 0.75) > 0.25].max() < 1e-3
    # Zalesak's area: pi r^2 minus the slot inside the disk
    r, w = 0.15, 0.05
    a = w / 2  # the slot cut from the disk: below y = 0.85, above the circle
    exact = np.pi * r**2 - (0.1 * w + a * np.sqrt(r**2 - a**2) + r**2 * np.arcsin(a / r))
    assert area_inside_contour(ls.mesh.mesh, phi) == pytest.approx(exact, rel=0.03)
    d = slotted_disk_distance(np.array([0.5, 0.5, 0.7]), np.array([0.9, 0.7, 0.75]), (0.5, 0.75), r, w, 0.25)
    assert d == pytest.approx([0.0, 0.025, 0.05], abs=1e-12)  # disk top, middle of the slot, outside


def test_fill_height_profile_and_contract(tmp_path):
    ls = _small_case(tmp_path, fill_height=0.4)
    phi = np.asarray(ls.phi.value)
    y = ls.mesh.mesh.cellCenters.value[1]
    assert ls.fields["phi"] is ls.phi
    assert "density" not in ls.fields and ls.provides == ("phi", "phase_flux")
    assert np.all(phi[y < 0.1] > 0.97) and np.all(phi[y > 0.7] < 0.03)
    assert np.allclose(phi, ls.profile(y - 0.4))


def test_interface_width_in_metres_is_the_same_on_every_mesh(tmp_path):
    """``interface_width`` fixes eps in metres: the same eps, and the same initial profile, on two meshes."""
    for h in (0.1, 0.05):
        tied = _small_case(tmp_path / f"tied{h}", h, fill_height=0.4)
        fixed = _small_case(tmp_path / f"fixed{h}", h, fill_height=0.4, interface_width=0.03)
        assert np.allclose(tied.epsilon, 0.5 * tied.h)  # the default follows the cells
        assert np.all(fixed.epsilon == 0.03)
        y = fixed.mesh.mesh.cellCenters.value[1]
        assert np.allclose(fixed.phi.value, 0.5 * (1.0 - np.tanh((y - 0.4) / 0.06)))
        # the re-initialisation with the fixed eps stays conservative and bounded
        new = fixed.reinitialise(fixed.phi_initial, 20)
        assert interface_errors(fixed.mesh.mesh, new, fixed.phi_initial)["area_error"] < 1e-13
        assert new.min() > -1e-12 and new.max() < 1.0 + 1e-6
    with pytest.raises(SceneError, match="interface_width"):
        ConservativeLevelSet.resolve_params({"interface_width": 0.0}, "domain")


def test_sweeps_repeat_and_rollback_restores(tmp_path):
    ls = _small_case(tmp_path, fill_height=0.5, reinit_every=1)
    before = np.array(ls.phi.value, copy=True)
    dt = 0.5 / ls.max_speed_per_size()
    ls.begin_step(0.0, dt)
    ls.sweep(dt)
    first = np.array(ls.phi.value, copy=True)
    assert ls.sweep(dt) < 1e-14  # every sweep restarts from phi.old
    assert np.array_equal(ls.phi.old.value, before)
    ls.rollback()
    assert np.array_equal(ls.phi.value, before)
    assert not np.array_equal(first, before)


def test_uniform_phi_stays_uniform(tmp_path):
    ls = _small_case(tmp_path, fill_height=None, inflow_phi=1.0)
    dt = 0.9 / ls.max_speed_per_size()
    for k in range(5):
        ls.begin_step(k * dt, dt)
        ls.sweep(dt)
        ls.advance(dt)
    assert np.allclose(ls.phi.value, 1.0, atol=1e-13)
    assert ls.conservation_error() < 1e-13


# -- blended density ------------------------------------------------------------------------
def _density_matches(sm, rho_g: float = 1450.0, rho_a: float = 1.2) -> bool:
    phi = np.asarray(sm.fields["phi"].value)
    return np.allclose(sm.fields["density"].value, rho_a + (rho_g - rho_a) * phi, rtol=1e-14, atol=0.0)


def test_level_set_density_follows_phi(tmp_path):
    ls = _small_case(tmp_path, fill_height=0.5, reinit_every=1, granular_density=1450.0, air_density=1.2)
    assert ls.provides == ("phi", "phase_flux", "density")
    rho = ls.fields["density"]
    assert ls.fields.owner("density") == "conservative_level_set" and rho.name == "density"
    assert _density_matches(ls)
    y = ls.mesh.mesh.cellCenters.value[1]
    assert rho.value[y < 0.1].min() > 1400.0 and rho.value[y > 0.9].max() < 2.0
    state0 = ls.state()
    dt = 0.8 / ls.max_speed_per_size()
    ls.begin_step(0.0, dt)
    ls.sweep(dt)
    assert _density_matches(ls)
    ls.rollback()
    assert _density_matches(ls) and np.array_equal(ls.phi.value, state0["phi"])
    for k in range(3):
        ls.begin_step(k * dt, dt)
        ls.sweep(dt)
        ls.advance(dt)
        assert _density_matches(ls)
    moved = np.array(rho.value, copy=True)
    ls.load_state(state0)
    assert _density_matches(ls) and not np.allclose(rho.value, moved)


def test_fixed_domain_density_and_no_level_set_equation(tmp_path):
    silo = make_mesh(RectangleGeometry(cell_size=0.1), tmp_path)
    fields = FieldRegistry(silo)
    params = {"fill_height": 0.5, "granular_density": 600.0, "air_density": 1.2}
    dom = FixedDomain(**FixedDomain.resolve_params(params, "domain"))
    dom.setup(silo, fields, {})
    assert dom.provides == ("phi", "density") and _density_matches(dom, 600.0)
    assert set(np.unique(fields["density"].value)) == {1.2, 600.0}
    bare = FixedDomain(**FixedDomain.resolve_params({}, "domain"))
    assert bare.provides == ("phi",)
    bare.setup(silo, FieldRegistry(silo), {})
    assert "density" not in bare.fields


@pytest.mark.parametrize(
    ("model", "given", "missing"),
    [
        ("conservative_level_set", "granular_density=1450", "domain.air_density"),
        ("conservative_level_set", "air_density=1.2", "domain.granular_density"),
        ("fixed_domain", "granular_density=1450", "domain.air_density"),
    ],
)
def test_densities_come_in_pairs(model, given, missing):
    with pytest.raises(SceneError) as err:
        load_scene("sheared-column", [f"domain.model={model}", f"domain.{given}"], "coarse")
    assert err.value.field == missing


# -- the analytic flows and domains of the benchmarks ---------------------------------------
@pytest.mark.parametrize("name", ["zalesak", "vortex"])
def test_benchmark_flows_are_divergence_free_and_closed(name, tmp_path):
    from fipyseg.runner import build_run

    run = build_run(load_scene(name, ["output.fields=false", "output.figures=false"], "coarse"), tmp_path)
    flow = run.manager.submodel("prescribed_flow")
    mesh = run.manager.mesh.mesh
    assert set(run.manager.mesh.boundaries["wall"].nonzero()[0]) == set(np.flatnonzero(mesh.exteriorFaces.value))
    x, y = mesh.cellCenters.value
    for t in (0.0, 0.3, 0.5, 0.9):
        flow.begin_step(t, 0.2)
        flux = flow.face_flux
        assert np.abs(net_outflow(mesh, flux)).max() < 1e-14
        # tangential to the circle / zero on the square's sides: nothing crosses the boundary
        assert np.abs(flux[np.asarray(mesh.exteriorFaces.value)]).max() < 1e-15
        u = np.asarray(flow.velocity.value)
        if name == "zalesak":
            assert u == pytest.approx(2 * np.pi * np.array([0.5 - y, x - 0.5]), abs=1e-12)
            assert np.all(flow.shear_rate.value == 0.0)
        else:
            c = np.cos(np.pi * (t + 0.1) / 2.0)  # the middle of the step
            ux = 2 * np.sin(np.pi * x) ** 2 * np.sin(np.pi * y) * np.cos(np.pi * y) * c
            assert u[0] == pytest.approx(ux, abs=1e-12)
    if name == "vortex":  # the shear rate sqrt(2 D:D) against central differences of the velocity at cos = 1
        flow.begin_step(0.0, 0.0)

        def vel(px: float, py: float) -> np.ndarray:
            sx, cx, sy, cy = np.sin(np.pi * px), np.cos(np.pi * px), np.sin(np.pi * py), np.cos(np.pi * py)
            return np.array([2 * sx**2 * sy * cy, -2 * sy**2 * sx * cx])

        e = 1e-6
        for i in range(0, mesh.numberOfCells, 97):
            xi, yi = x[i], y[i]
            dudx, dvdx = (vel(xi + e, yi) - vel(xi - e, yi)) / (2 * e)
            dudy, _ = (vel(xi, yi + e) - vel(xi, yi - e)) / (2 * e)
            assert flow.shear_rate.value[i] == pytest.approx(np.hypot(2 * dudx, dudy + dvdx), rel=1e-6, abs=1e-8)


def test_benchmark_geometries(tmp_path):
    from fipyseg.geometry import DiskGeometry, RectangleGeometry

    for geo, area in (
        (RectangleGeometry(width=2.0, x0=-1.0, cell_size=0.1), 2.0),
        (DiskGeometry(cell_size=0.05), None),
    ):
        silo = make_mesh(geo, tmp_path / type(geo).__name__)
        m = silo.mesh
        assert silo.boundaries["wall"].sum() == int(np.asarray(m.exteriorFaces.value).sum())
        assert not any(silo.boundaries[k].any() for k in ("outlet", "top", "axis"))
        total = float(np.sum(m.cellVolumes))
        if area is not None:
            assert total == pytest.approx(area, rel=1e-12)
            assert np.asarray(m.vertexCoords)[0].min() == pytest.approx(-1.0)
        else:  # the inscribed polygon of the circle
            # chords of length ~h lose (h/r)^2 / 6 of the area
            assert geo.planar_area() * (1 - (geo.cell_size / geo.radius) ** 2 / 4) < total < geo.planar_area()
            r = np.hypot(*(np.asarray(m.vertexCoords) - 0.5))
            assert r.max() == pytest.approx(0.5, rel=1e-12)
    # a scene with geometry.kind and --resolution scales the cell size
    assert load_scene("vortex", resolution="fine").geometry.cell_size == 0.01
    assert load_scene("zalesak", resolution="coarse").geometry.cell_size == 0.04
    with pytest.raises(SceneError) as err:
        load_scene("zalesak", ["geometry.cell_size=0"])
    assert err.value.field == "geometry.cell_size"


# -- the phase flux: what the fines are carried by ------------------------------------------
@pytest.mark.parametrize("kind", ["rotation", "single_vortex"])
def test_phase_flux_is_exactly_what_moved_phi(tmp_path, kind):
    """phi_new V = phi_old V - dt sum_f G_f, advection and re-initialisation steps alike."""
    ls = _small_case(tmp_path, 0.05, kind, initial_shape="disk", reinit_every=2)
    dt = 0.5 / ls.max_speed_per_size()
    worst = 0.0
    for k in range(6):  # steps 2, 4, 6 re-initialise
        ls.begin_step(k * dt, dt)
        ls.sweep(dt)
        old, new = np.asarray(ls.phi.old.value), np.asarray(ls.phi.value)
        g = np.asarray(ls.phase_flux.value)
        worst = max(
            worst, np.abs((new - old) * ls._volume + dt * net_outflow(ls.mesh.mesh, g)).max() / ls._volume.max()
        )
        ls.advance(dt)
    assert worst < 1e-12


def test_fines_carried_by_the_phase_flux_stay_uniform_bounded_and_conserved(tmp_path):
    """A moving, re-initialised free surface neither creates nor loses fines, and omega0 stays omega0."""
    from fipyseg.core.sweep import SweepManager, TimeControl
    from fipyseg.physics import CombinedPercolation, ConstantKLaw, FinesTransport, Mixture

    silo = make_mesh(RectangleGeometry(cell_size=0.05), tmp_path)
    mix = Mixture(0.5e-3, 2e-3, 0.3)
    flow = PrescribedFlow(**PrescribedFlow.resolve_params({"kind": "single_vortex"}, "flow"))
    ls = ConservativeLevelSet(initial_shape="disk", reinit_every=2)
    # no shear-driven percolation: K = 0 isolates the bulk transport
    species = FinesTransport(percolation=CombinedPercolation(mixture=mix, k_law=ConstantKLaw(omega0=0.3, value=0.0)))
    run = SweepManager(silo, [flow, ls, species], TimeControl(dt=0.01, cfl=0.5, coupling="staged"))
    run.run(0.5)
    phi = np.asarray(ls.phi.value)
    w = np.asarray(species.omega.value)
    # exact where the material is; cells near the transient-term floor phi_floor
    # (next to empty air) hold no fines worth counting and only stay within [0, 1]
    # (phi_floor = 1e-12: omega is exact to round-off where phi > 1e-6, not where phi is nearer the floor)
    granular = phi > 1e-6
    assert np.abs(w[granular] - 0.3).max() < 1e-10
    assert w.min() >= 0.0 and w.max() <= 1.0
    assert species.conservation_error() < 1e-12
    assert run.stats.steps > 10


def test_direct_advection_and_face_flux_reinitialisation_are_the_fipy_equations(tmp_path):
    """Advection evaluated directly and re-initialisation on a FaceFluxTerm equal FiPy's terms (round-off)."""
    runs = {}
    for fipy_terms in (False, True):
        ls = _small_case(tmp_path / str(fipy_terms), 0.05, "single_vortex", initial_shape="disk", reinit_every=3)
        ls.fipy_terms = fipy_terms
        dt = 0.9 / ls.max_speed_per_size()
        for k in range(8):
            ls.begin_step(k * dt, dt)
            ls.sweep(dt)
            ls.advance(dt)
        runs[fipy_terms] = (np.array(ls.phi.value), np.array(ls.phase_flux.value))
    assert np.ptp(runs[True][0]) > 0.9  # an interface was moved
    np.testing.assert_allclose(runs[False][0], runs[True][0], rtol=0, atol=1e-13)
    np.testing.assert_allclose(runs[False][1], runs[True][1], rtol=0, atol=1e-13)


def test_substepped_advection_is_that_many_short_steps(tmp_path):
    """A step in n sub-steps gives the phi and the phase fluxes of n steps of a nth of it (re-initialisation off)."""
    params = {"initial_shape": "slotted_disk", "reinit_every": 100000}
    sub = _small_case(tmp_path / "sub", 0.04, "rotation", advection_substeps=8, substep_courant=0.9, **params)
    ref = _small_case(tmp_path / "ref", 0.04, "rotation", **params)
    rate = ref.max_speed_per_size()
    assert sub.max_speed_per_size() == pytest.approx(rate / 8, rel=1e-14)
    dt = 3.5 / rate  # Courant number 3.5: 4 sub-steps of 0.875
    sub.begin_step(0.0, dt)
    sub.sweep(dt)
    assert sub.last_substeps == 4
    flux = np.zeros_like(np.asarray(ref.phase_flux.value))
    for _ in range(4):
        ref.begin_step(0.0, dt / 4)
        ref.sweep(dt / 4)
        flux += np.asarray(ref.phase_flux.value) / 4
        ref.advance(dt / 4)
    phi = np.asarray(sub.phi.value)
    assert np.abs(phi - np.asarray(ref.phi.value)).max() < 1e-14
    assert np.abs(np.asarray(sub.phase_flux.value) - flux).max() < 1e-14 * np.abs(flux).max()
    assert phi.min() > -1e-12 and phi.max() < 1.0 + 1e-12
    sub.advance(dt)
    assert sub.conservation_error() < 1e-13
