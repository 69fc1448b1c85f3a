"""The DEM reference scenes (fipyseg.dem): presets, geometry against the DEM records, banded start.

Numbers are checked against the seed records in ``fipyseg/data/dem`` read
here directly (json), not through the code under test. Coarse meshes, a few
steps of one run: the whole file takes well under a minute.
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from fipyseg.cli import main
from fipyseg.dem import DEM_CASES, DEM_DATA, dem_numbers, reference_curve
from fipyseg.discharge import read_curve
from fipyseg.errors import SceneError
from fipyseg.geometry import make_mesh
from fipyseg.physics import ConservativeLevelSet, FinesTransport
from fipyseg.runner import build_run
from fipyseg.scene import SCENE_PRESETS, dump_toml, load_scene, validate_scene

QUICK = ["output.fields=false", "output.figures=false", "output.checkpoint_seconds=0"]


def _records(name: str) -> list[dict]:
    case = DEM_CASES[name]
    return [json.loads((DEM_DATA / case.folder / f"{stem}.json").read_text()) for stem in case.seeds]


def _species(run) -> FinesTransport:
    return next(sm for sm in run.manager.submodels if isinstance(sm, FinesTransport))


def _level_set(run) -> ConservativeLevelSet:
    return next(sm for sm in run.manager.submodels if isinstance(sm, ConservativeLevelSet))


@pytest.fixture(scope="module")
def slab_run(tmp_path_factory):
    """The slab scene built on the coarse mesh (not marched)."""
    scene = load_scene("dem-slab-funnel", QUICK, "coarse")
    return build_run(scene, tmp_path_factory.mktemp("slab"))


def test_presets_are_registered_and_validate(capsys):
    assert main(["scenes"]) == 0
    listed = capsys.readouterr().out
    for name in DEM_CASES:
        assert name in SCENE_PRESETS and name in listed
        scene = load_scene(name, [], "coarse")
        recs = _records(name)
        assert scene.name == name
        assert scene.data["flow"]["model"] == "navier_stokes" and scene.data["flow"]["outlet_mode"] == "velocity"
        assert scene.data["discharge"]["samples"] == 18
        key = "w0_actual_settled" if "w0_actual_settled" in recs[0] else "w0_actual"
        assert scene.mixture.omega0 == pytest.approx(np.mean([r[key] for r in recs]), rel=1e-12)
        assert scene.mixture.d_coarse == pytest.approx(recs[0]["d_coarse_m"])
        assert scene.mixture.d_fine == pytest.approx(recs[0]["d_fines_m"])
        # the outlet discharges the DEM's measured mass rate per metre of depth through the slot
        rate = np.mean([r["discharge_rate_kg_per_s_per_m"] for r in recs])
        width = scene.geometry.outlet_width
        assert scene.data["flow"]["outlet_velocity"] * scene.mixture.rho_bulk * width == pytest.approx(rate)
        assert reference_curve(name).is_file()
        assert all(reference_curve(name, k).is_file() for k in range(1, len(recs) + 1))
    slab = load_scene("dem-slab-funnel")
    assert slab.data["segregation"]["initial_profile"] == "bands"
    assert slab.data["segregation"]["initial_height"] == pytest.approx(slab.data["domain"]["fill_height"])
    assert slab.mixture.rho_bulk == pytest.approx(1588.8, abs=0.1)  # solid fraction 0.6355 x 2500
    for name in ("dem-planar-funnel", "dem-planar-mass", "short-funnel-r4.3-w0.20"):
        assert load_scene(name, [], "coarse").data["segregation"]["initial_profile"] == "uniform"


def test_the_shipped_curves_are_the_shared_ones():
    # the seed-mean curve is the mean of the seed curves (the DEM's own averaging)
    for name, case in DEM_CASES.items():
        x_mean, y_mean = read_curve(reference_curve(name))
        seeds = [read_curve(reference_curve(name, k)) for k in range(1, len(case.seeds) + 1)]
        np.testing.assert_allclose(np.mean([y for _, y in seeds], axis=0), y_mean, atol=2e-5)
        np.testing.assert_allclose(np.mean([x for x, _ in seeds], axis=0), x_mean, atol=2e-5)
    shared = Path(__file__).resolve().parents[2] / "shared" / "data" / "dem"
    if shared.is_dir():
        for path in DEM_DATA.glob("*/*.*"):
            assert path.read_bytes() == (shared / path.parent.name / path.name).read_bytes(), path


@pytest.mark.parametrize("name", list(DEM_CASES))
def test_geometry_matches_the_dem_records(name, tmp_path):
    scene = load_scene(name, [], "coarse")
    geo, rec = scene.geometry, _records(name)[0]
    angle = rec.get("half_angle_deg", rec.get("hopper_half_angle_deg"))
    hopper = rec.get("hopper_top_height_m", rec.get("hopper_height_m"))
    assert geo.bin_width == pytest.approx(rec["bin_width_m"], rel=1e-12)
    assert geo.outlet_width == pytest.approx(rec["outlet_width_m"], rel=1e-12)
    # half-angle from the vertical in both codes: the DEM's hopper height is (W - D0) / 2 / tan(alpha)
    assert geo.hopper_half_angle == pytest.approx(angle, rel=1e-12)
    assert geo.hopper_height == pytest.approx(hopper, rel=1e-9)
    assert hopper == pytest.approx((rec["bin_width_m"] - rec["outlet_width_m"]) / 2 / math.tan(math.radians(angle)))
    silo = make_mesh(geo, tmp_path)
    m = silo.mesh
    xv, yv = np.asarray(m.vertexCoords)
    tol = 1e-9
    assert xv.min() == pytest.approx(-rec["bin_width_m"] / 2, abs=tol)
    assert xv.max() == pytest.approx(rec["bin_width_m"] / 2, abs=tol)
    assert silo.boundary_length("outlet") == pytest.approx(rec["outlet_width_m"], rel=1e-9)
    # every hopper wall face leans alpha from the vertical
    faces = np.flatnonzero(silo.boundaries["wall"] & (np.asarray(m.faceCenters)[1] < hopper))
    ids = np.asarray(m.faceVertexIDs)[:2, faces]
    dx, dy = np.abs(np.diff(xv[ids], axis=0)), np.abs(np.diff(yv[ids], axis=0))
    np.testing.assert_allclose(np.degrees(np.arctan2(dx, dy)), angle, atol=1e-6)
    # the fill: settled bed top of the DEM, granular area within the interface smearing
    if "settled_top_height_m" in rec:
        fill = np.mean([r["settled_top_height_m"] for r in _records(name)])
    else:
        fill = np.mean([r["fill_height_m"]["median"] for r in _records(name)])
    assert scene.data["domain"]["fill_height"] == pytest.approx(fill, rel=1e-12)
    assert geo.top_height > fill + max(2 * geo.cell_size, 0.01)  # an air gap above the bed


def test_banded_start_reproduces_the_dem_bands_and_mean(slab_run):
    recs = _records("dem-slab-funnel")
    bands = np.mean([[b["fines_fraction"] for b in r["settled_bands"]] for r in recs], axis=0)
    omega0 = np.mean([r["w0_actual_settled"] for r in recs])
    top = np.mean([r["settled_top_height_m"] for r in recs])
    species, level_set = _species(slab_run), _level_set(slab_run)
    phi = np.clip(np.asarray(level_set.phi.value), 0.0, 1.0)
    omega = np.asarray(species.omega.value)
    volume = np.asarray(slab_run.manager.mesh.mesh.cellVolumes)
    # the bed fills the silo to the DEM's settled top, within the smearing of the interface
    geo = slab_run.scene.geometry
    bed = geo.volume_below(top)
    assert level_set.initial_volume == pytest.approx(bed, abs=0.1 * geo.cell_size * geo.bin_width)
    # the granular mean is omega0 exactly: the normaliser of the outlet samples is the actual mean
    assert np.sum(phi * omega * volume) / np.sum(phi * volume) == pytest.approx(omega0, rel=1e-12)
    assert slab_run.observers["outlet"].omega0 == pytest.approx(omega0, rel=1e-12)
    # ... reached by one factor close to 1 (the DEM's bands average to its omega0 by mass)
    scale = species.initial_profile_scale
    assert abs(scale - 1.0) < 0.01
    y = np.asarray(slab_run.manager.mesh.mesh.cellCenters)[1]
    k = np.clip(np.floor(y / top * 5).astype(int), 0, 4)
    np.testing.assert_allclose(omega, bands[k] * scale, rtol=1e-12)
    for j in range(5):  # every band holds cells of the granular region
        assert np.any((k == j) & (phi > 0.99))
    assert bands[0] / omega0 == pytest.approx(1.27, abs=0.01) and bands[4] / omega0 == pytest.approx(0.86, abs=0.01)


def test_uniform_start_on_request(tmp_path):
    run = build_run(load_scene("dem-slab-funnel", [*QUICK, "segregation.initial_profile=uniform"], "coarse"), tmp_path)
    species = _species(run)
    assert species.initial_profile_scale == 1.0
    np.testing.assert_array_equal(species.omega.value, run.scene.mixture.omega0)


def test_banded_discharge_conserves_fines(tmp_path):
    # ~2 % discharged: a few steps on the coarse mesh
    scene = load_scene("dem-slab-funnel", [*QUICK, "discharge.stop_fraction=0.02", "output.times=2"], "coarse")
    run = build_run(scene, tmp_path)
    run.manager.run(run.t_end, run.output_times)
    species, level_set, sampler = _species(run), _level_set(run), run.observers["outlet"]
    assert sampler.fraction_discharged >= 0.02 and species.discharged > 0.0
    assert species.conservation_error() < 1e-12 and level_set.conservation_error() < 1e-12
    assert run.observers["fines"].max_error < 1e-12  # at every step
    omega = np.asarray(species.omega.value)
    assert omega.min() >= 0.0 and omega.max() <= 1.0
    # the outlet samples are normalised by the fines inventory over the solids inventory
    assert species.initial_fines == pytest.approx(sampler.omega0 * sampler.initial, rel=1e-9)
    # the first material out is at least as rich as the bottom band (1.27 omega0); percolation
    # towards the outlet adds to it
    assert species.discharged / sampler.solids[-1] / sampler.omega0 > 1.27


def test_banded_scene_round_trips_through_toml():
    scene = load_scene("dem-slab-funnel", [], "coarse")
    again = validate_scene(tomllib.loads(dump_toml(scene.data)), "coarse")  # what scene.toml and --resume read
    assert again.data["segregation"] == scene.data["segregation"]
    assert again.data["segregation"]["initial_bands"] == pytest.approx(list(dem_numbers("dem-slab-funnel").bands))


@pytest.mark.parametrize(
    "value",
    ["[0.2, 1.5, 0.2, 0.2, 0.2]", "[0.2, -0.1, 0.2, 0.2, 0.2]", "[0.2]", "[]", "0.2", "['a', 0.2]", "[true, 0.2]"],
)
def test_bad_bands_are_scene_errors(value):
    with pytest.raises(SceneError, match=r"^segregation\.initial_bands: must be a list of at least two") as info:
        load_scene("dem-slab-funnel", [f"segregation.initial_bands={value}"], "coarse")
    assert "\n" not in str(info.value)


def test_band_scene_checks(tmp_path, capsys):
    with pytest.raises(SceneError, match=r"segregation\.initial_bands: is required"):
        load_scene("dem-planar-funnel", ["segregation.initial_profile=bands"], "coarse")
    with pytest.raises(SceneError, match=r"segregation\.initial_profile: must be one of"):
        load_scene("dem-slab-funnel", ["segregation.initial_profile=linear"], "coarse")
    with pytest.raises(SceneError, match=r"segregation\.initial_height: must be in"):
        load_scene("dem-slab-funnel", ["segregation.initial_height=-1"], "coarse")
    # bands that do not average to omega0: refused when the run is built (the mean needs the mesh)
    with pytest.raises(SceneError, match=r"segregation\.initial_bands: their mean over the initial bed is 0\.3"):
        build_run(load_scene("dem-slab-funnel", ["segregation.initial_bands=[0.3, 0.3]"], "coarse"), tmp_path)
    # the command line: one line, exit code 2
    code = main(["run", "dem-slab-funnel", "--out", str(tmp_path / "x"), "--set", "segregation.initial_bands=[2, 0]"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "segregation.initial_bands" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "x").exists()


def test_dem_numbers_are_seed_means():
    n = dem_numbers("dem-planar-mass")
    recs = _records("dem-planar-mass")
    assert n.seeds == 3 and n.bands is None
    assert n.fill_height == pytest.approx(np.mean([r["fill_height_m"]["median"] for r in recs]))
    # 2D disks: bulk density = grain mass per metre over the bed area, an area fraction of about 0.81
    assert 0.78 < n.rho_bulk / n.particle_density < 0.84


def test_slab_mass_scene_is_the_slab_material_in_the_mass_flow_hopper():
    # the DEM study's second slab hopper (shared data README: 28 mm, 15 deg, the 10 mm slot, the same grain
    # mass; its curve is not shared), everything else from the slab funnel's records
    mass, funnel = load_scene("dem-slab-mass", [], "coarse"), load_scene("dem-slab-funnel", [], "coarse")
    assert "dem-slab-mass" in SCENE_PRESETS and "dem-slab-mass" not in DEM_CASES
    geo = mass.geometry
    assert (geo.bin_width, geo.hopper_half_angle, geo.outlet_width) == pytest.approx((0.028, 15.0, 0.010))
    assert geo.hopper_height == pytest.approx(0.009 / math.tan(math.radians(15.0)))
    # the same grain area per metre of depth as the funnel's settled bed, hopper trapezoid plus bin
    recs = _records("dem-slab-funnel")
    top = np.mean([r["settled_top_height_m"] for r in recs])
    h_f = recs[0]["hopper_top_height_m"]
    area = (0.042 + 0.010) / 2 * h_f + 0.042 * (top - h_f)
    fill = mass.data["domain"]["fill_height"]
    assert (0.028 + 0.010) / 2 * geo.hopper_height + 0.028 * (fill - geo.hopper_height) == pytest.approx(area)
    assert abs(fill - 0.055) < 1e-3 and fill < geo.top_height  # the shared README: bed top about 55 mm
    assert mass.data["segregation"]["initial_profile"] == "uniform"
    assert mass.mixture == funnel.mixture
    assert mass.data["flow"]["outlet_velocity"] == funnel.data["flow"]["outlet_velocity"]
    assert mass.data["segregation"]["k_law_params"] == funnel.data["segregation"]["k_law_params"]


def test_a_dem_discharge_scores_its_outlet_curve_against_the_dem_mean(tmp_path):
    from fipyseg.discharge import compare_curves, read_outlet
    from fipyseg.runner import run_scene

    quiet = ["output.fields=false", "output.figures=false", "discharge.stop_fraction=0.2"]
    summary = run_scene(load_scene("dem-slab-funnel", quiet, "coarse"), tmp_path / "run")
    score = summary["dem_reference"]
    assert score["file"] == reference_curve("dem-slab-funnel").name
    expected = compare_curves(
        read_outlet(tmp_path / "run" / "outlet.csv"), *read_curve(reference_curve("dem-slab-funnel"))
    )
    assert score["nrmse_percent"] == pytest.approx(expected["nrmse_percent"], rel=1e-4)  # outlet.csv rounds to 1e-6
    assert score["warning"] is not None and 0.0 < score["coverage"]["fraction"] < 0.5
    # the held-out curve does not ship: no score for dem-slab-mass
    held_out = run_scene(
        load_scene("dem-slab-mass", [*quiet[:2], "discharge.stop_fraction=0.05"], "coarse"), tmp_path / "m"
    )
    assert "dem_reference" not in held_out
