"""Whole silo discharges through the command line (coarse planar meshes).

The flow, the rheology, the energy balance, the free surface and the fines
run coupled: solids and fines are conserved with the moving surface, funnel
flow forms a central crater and mass flow keeps the surface nearly flat, and
the run writes what a user opens (outlet.csv, maps, fields). The bounds come
from coarse runs on this machine, with a margin; what the runs give is in
docs/theory.rst (*Silo flow regimes*, *The paper's findings*) and
docs/verification.rst.
"""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from fipyseg.cli import main
from fipyseg.core.sweep import SweepManager
from fipyseg.dem import reference_curve
from fipyseg.discharge import nrmse, read_curve
from fipyseg.runner import RunInterruptedError, run_scene, staging_dir
from fipyseg.scene import load_scene

#: whole silo discharges (minutes in all): deselected by make test-fast
pytestmark = pytest.mark.slow

QUIET = ["--resolution", "coarse", "--no-progress"]


def _run(tmp_path_factory, name: str, *sets: str) -> tuple:
    out = tmp_path_factory.mktemp(name) / "run"
    args = ["run", name, "--out", str(out), *QUIET]
    for s in sets:
        args += ["--set", s]
    assert main(args) == 0
    return out, json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="module")
def funnel(tmp_path_factory):
    return _run(tmp_path_factory, "short-funnel-r4.3-w0.20")


@pytest.fixture(scope="module")
def mass(tmp_path_factory):
    return _run(tmp_path_factory, "short-mass-r4.3-w0.20")


def _scene_toml(out) -> dict:
    import tomllib

    return tomllib.loads((out / "scene.toml").read_text())


def _outlet(out):
    with open(out / "outlet.csv", newline="") as fh:
        reader = csv.DictReader(fh)
        assert reader.fieldnames == ["sample", "mass_discharged", "fines_fraction", "normalized_fines"]
        return [{k: float(v) for k, v in row.items()} for row in reader]


def test_funnel_flow_forms_a_crater_empties_and_conserves(funnel):
    out, s = funnel
    # the stagnant share grows with the mesh, so the coarse mesh's is the smallest (docs/theory.rst, Silo
    # flow regimes); the crater: at 25 % the surface has fallen far more at the centre line than at the wall
    assert s["stagnant_fraction_25"] > 0.15
    # funnel flow by the measure that compares silos (slower than 10 % of the bin's mean descent speed): at
    # least a tenth of the bed at rest, where mass flow rests none (it grows with the mesh; docs/theory.rst,
    # Silo flow regimes)
    assert s["stagnant_fraction_25_bin"] > 0.1
    assert s["surface_drop_center_25_m"] > 3.0 * max(s["surface_drop_wall_25_m"], 1e-3)
    assert s["solids_conservation_error"] < 1e-10
    assert s["fines_conservation_error"] < 1e-10
    assert 0.0 <= s["omega_min"] and s["omega_max"] <= 1.0
    # MODEL.md §6, finding 1: fines gather at the hopper walls below the shear zones (the fines fraction
    # of the granular cells on the walls over the mean at 25 %; docs/theory.rst, The paper's findings)
    assert s["wall_fines_ratio_25"] > 1.1
    assert s["hopper_wall_fines_ratio_25"] > 1.5  # on the inclined walls only
    # the crater's walls avalanche (the Coulomb bound of the rheology): the silo empties, no stall
    assert s["fraction_discharged"] >= 0.95 and s["stop_reason"] == "95% of the solids discharged"
    assert s["discharge_time_s"] is not None
    rows = _outlet(out)
    assert len(rows) == 17  # 18 equal samples, 95 % discharged
    np.testing.assert_allclose([r["mass_discharged"] for r in rows], np.arange(1, 18) / 18, rtol=1e-5)
    assert all(0.0 <= r["fines_fraction"] <= 1.0 for r in rows)
    for name in ("outlet.png", "omega_25.png", "shear_rate_25.png", "omega_00.png"):
        assert (out / "figures" / name).stat().st_size > 1000
    assert (out / "fields" / "fields.pvd").exists() and (out / "surface.csv").exists()


def test_outlet_composition_does_not_depend_on_the_numerical_air_viscosity(funnel, tmp_path_factory):
    # MODEL.md §1: the air viscosity of FLOW_CLOSURE (1e-2 Pa s) only conditions the flow system: the
    # physical 1.8e-5 Pa s (viscosity ratio 5.6e9) moves the samples and the stagnant share far less than
    # the bounds (coarse, first 30 %; docs/theory.rst, Silo flow regimes)
    out_ref, s_ref = funnel
    out, s = _run(
        tmp_path_factory, "short-funnel-r4.3-w0.20", "discharge.stop_fraction=0.3", "rheology.air_viscosity=1.8e-5"
    )
    ref, air = _outlet(out_ref)[:5], _outlet(out)
    assert len(air) == len(ref) == 5  # the reference is the whole discharge: its first 30 %
    change = max(abs(a["normalized_fines"] - r["normalized_fines"]) for a, r in zip(air, ref, strict=True))
    assert change < 1e-3
    assert abs(s["stagnant_fraction_25"] - s_ref["stagnant_fraction_25"]) < 1e-4
    assert s["solids_conservation_error"] < 1e-10


def test_mass_flow_whole_discharge_conserves_solids_and_fines(mass):
    out, s = mass
    # mass flow: the whole bed moves (docs/theory.rst, Silo flow regimes)
    assert s["stagnant_fraction_25"] < 0.05 and s["stagnant_fraction_25_bin"] < 0.05
    assert s["fraction_discharged"] >= 0.95 and s["stop_reason"] == "95% of the solids discharged"
    # MODEL.md §6, finding 2: fines gather along the inclined walls (the fines fraction of the granular
    # cells on the walls over the mean at 25 %; docs/theory.rst, The paper's findings)
    assert s["wall_fines_ratio_25"] > 1.3
    assert s["hopper_wall_fines_ratio_25"] > 1.4  # on the inclined walls only
    assert s["solids_conservation_error"] < 5e-3  # the bound; the free surface conserves to round-off
    assert s["fines_conservation_error"] < 1e-4
    # nearly flat: the centre line falls less than twice as far as the wall (funnel flow: over 3 times)
    drop_c, drop_w = s["surface_drop_center_25_m"], s["surface_drop_wall_25_m"]
    assert drop_w > 0.0 and drop_c < 2.0 * drop_w
    rows = _outlet(out)
    full = int(s["fraction_discharged"] * 18 + 1e-9)
    assert len(rows) in (full, full + 1)  # a last partial sample is kept when it holds half a sample
    assert rows[-1]["mass_discharged"] <= s["fraction_discharged"] + 1e-9
    # the samples hold the fines that left: their mean fraction is near omega0 = 0.2
    mean = np.mean([r["fines_fraction"] for r in rows])
    assert 0.15 < mean < 0.3


@pytest.mark.xfail(
    strict=True,
    raises=AssertionError,
    reason="MODEL.md §6 finding 2 is not reproduced at the paper's K (docs/theory.rst, where the mass-flow "
    "deviation comes from): the wall layers and the converging flow's lead send the fines ahead",
)
def test_mass_flow_outlet_stays_within_15_percent_of_omega0_after_the_first_sample(mass):
    # the outlet runs fines-rich early and short of fines at the end, with the other size ratio and the
    # inverse K law too; the deviation is proportional to K, and the band holds only at a fraction of the
    # paper's |K| = 3.92, a smaller one on finer meshes (docs/theory.rst, The paper's findings); strict: a
    # model that reproduces the finding turns this into a failure, to be moved to the passing tests
    y = np.array([r["normalized_fines"] for r in _outlet(mass[0])])
    assert np.max(np.abs(y[1:] - 1.0)) <= 0.15


def test_mass_flow_outlet_stays_within_15_percent_at_the_k_calibrated_to_the_dem(tmp_path_factory):
    # MODEL.md §6 finding 2 with a K fitted to data: K is fitted to the DEM slab's funnel discharge (fipyseg
    # calibrate, coarse), then the same spheres discharge from the study's mass-flow hopper (dem-slab-mass; its
    # DEM curve is not shared). The fit is flat over a valley of K; the mass hopper at the fitted K stays
    # within the band, at the paper's K far outside it (docs/theory.rst, The paper's findings; docs/dem.rst)
    cal = tmp_path_factory.mktemp("calibrate-dem") / "cal"
    reference = reference_curve("dem-slab-funnel")
    argv = ["calibrate", "--case", f"dem-slab-funnel={reference}", "--out", str(cal), *QUIET]
    argv += ["--set", "output.fields=false", "--set", "output.figures=false", "--bounds", "0.05", "5"]
    assert main(argv + ["--xtol", "0.05", "--jobs", "1"]) == 0
    with open(cal / "calibration.csv", newline="") as fh:
        fit = next(csv.DictReader(fh))
    k = float(fit["K_best"])
    # K inside the flat valley of the fit, and a fit that beats the flat curve at 1 (predicting no segregation)
    ref_x, ref_y = read_curve(reference)
    assert fit["converged"] == "true" and -0.6 < k < -0.25
    assert float(fit["nrmse_best"]) < nrmse(ref_x, np.ones_like(ref_x), ref_x, ref_y)

    def discharge(*sets: str) -> tuple[np.ndarray, dict]:
        out, summary = _run(tmp_path_factory, "dem-slab-mass", "output.fields=false", "output.figures=false", *sets)
        return np.array([r["normalized_fines"] for r in _outlet(out)]), summary

    y, s = discharge(f"segregation.k_law_params.value={k}")
    assert s["fraction_discharged"] >= 0.95 and s["stagnant_fraction_25"] < 0.05  # mass flow
    assert s["solids_conservation_error"] < 1e-10 and s["fines_conservation_error"] < 1e-10
    assert len(y) == 17 and np.max(np.abs(y[1:] - 1.0)) <= 0.15
    # and the fines gather along the inclined walls, the finding's other half, over the whole valley of the fit
    # (without percolation the ratio stays at 1)
    assert s["hopper_wall_fines_ratio_25"] > 1.05
    # the scene takes the funnel's outlet speed (not measured in this hopper): the curve does not depend on it
    u = load_scene("dem-slab-mass").data["flow"]["outlet_velocity"]
    fast, _ = discharge(f"segregation.k_law_params.value={k}", f"flow.outlet_velocity={1.5 * u}")
    assert np.max(np.abs(fast - y)) < 0.01
    paper, _ = discharge()  # the paper's K
    assert np.max(np.abs(paper - 1.0)) > 0.5


@pytest.mark.parametrize(
    ("case", "axisymmetric", "whole"),
    [
        ("short-mass-r4.3-w0.20", False, False),
        ("short-mass-r4.3-w0.20", True, False),
        ("tall-mass-r4-w0.20", False, True),
    ],
    ids=["short-planar", "short-axi", "tall-planar"],
)
def test_free_slip_mass_flow_outlet_is_the_percolation_lead_of_a_radial_flow(
    tmp_path_factory, case, axisymmetric, whole
):
    # With (effectively) free-slip walls the hopper's flow is Jenike's radial field, and the outlet
    # follows the ideal model of fipyseg.verification.radial_lead while the fines come from the
    # hopper's initial content (each run's distance from the model: docs/verification.rst, Mass flow in an
    # ideal hopper: the lead of the fines). Later samples of the short silo leave the model (the flat
    # surface descends through the radial field, which the model does not follow). The tall silo's bin
    # holds 79 % of the fill, which leaves as the model's plug, so the model covers all its samples. The
    # bounds leave room for the model's own simplifications: the percolation is vertical, its radial
    # part >= cos 15 deg = 0.966, which is worth up to 0.006 on a lead of 0.17 (the difference does not
    # shrink with the mesh).
    from fipyseg.verification import radial_lead_for_scene

    sets = ["flow.slip_length=1.0", "output.fields=false", f"geometry.axisymmetric={str(axisymmetric).lower()}"]
    out, s = _run(tmp_path_factory, case, *sets)
    assert s["fraction_discharged"] >= 0.95 and s["stagnant_fraction_25"] < 0.05
    rows = _outlet(out)
    edges = np.array([r["mass_discharged"] for r in rows])
    ideal = radial_lead_for_scene(load_scene(str(out / "scene.toml")), edges)
    n = len(rows) if whole else ideal.radial_samples
    assert n >= 8 and ideal.normalized_fines[0] > 1.1  # the comparison covers a strong lead
    y = np.array([r["normalized_fines"] for r in rows[:n]])
    np.testing.assert_allclose(y, ideal.normalized_fines[:n], atol=0.03 if whole else 0.02)


def test_funnel_flow_outlet_turns_coarse_then_fines_rise_at_the_end(funnel):
    # MODEL.md §6, finding 3 (the part reproduced): once the material first above the outlet has
    # left, the outlet runs short of fines while fines gather in the stagnant zones, and they come
    # out at the end (the first samples are fines-rich, not coarse; the curve: docs/theory.rst, The
    # paper's findings)
    y = [r["normalized_fines"] for r in _outlet(funnel[0])]
    middle = min(y[5:13])  # 28-72 % discharged
    assert middle < 0.8
    assert max(y[-2:]) > 1.2 and max(y[-2:]) > middle + 0.5


@pytest.mark.xfail(
    strict=True,
    raises=AssertionError,
    reason="MODEL.md §6 finding 1 (coarse first) holds in the cylinder, not in the planar slice, far more of "
    "whose bed flows at any outlet speed (docs/theory.rst, the cylindrical silos)",
)
def test_planar_funnel_flow_outlet_runs_coarse_first(funnel):
    # the first samples are fines-rich on every mesh (docs/theory.rst, The paper's findings); strict: a
    # planar model that gives the paper's coarse start turns this into a failure
    y = [r["normalized_fines"] for r in _outlet(funnel[0])]
    assert y[0] < 1.0 and max(y[1:5]) < 0.95


def test_axisymmetric_funnel_flow_outlet_runs_coarse_first_and_fines_last(tmp_path_factory):
    # MODEL.md §6, finding 1, in the cylindrical silo of the experiments: the fines percolate out of
    # the crater's flowing surface layer into the resting bed below it and gather above the hopper
    # wall, so the surface material that feeds the outlet is coarse; the trapped fines leave last.
    # The first sample still holds the material first above the outlet; its excess shrinks with
    # the mesh. The last samples (89 and 94 % discharged) hold the trapped fines; which of the two
    # holds more depends on details of the discretisation (the gravity force's face density moves
    # the 16th sample a long way on this coarse mesh), so the last one is asserted and
    # both against the coarse middle
    out, s = _run(tmp_path_factory, "short-funnel-r4.3-w0.20", "geometry.axisymmetric=true", "output.fields=false")
    assert s["fraction_discharged"] >= 0.95 and s["stop_reason"] == "95% of the solids discharged"
    assert s["solids_conservation_error"] < 1e-10 and s["fines_conservation_error"] < 1e-10
    # 1 % of the outlet speed is 1.5 times the cylinder bin's mean descent speed (0.68 % of the outlet
    # speed), so a plug-flowing bin would count as stagnant in the first measure; the second counts
    # what moves slower than a tenth of that descent speed: at least a quarter of the bed (docs/theory.rst,
    # Silo flow regimes)
    assert s["stagnant_fraction_25"] > 0.5
    assert s["stagnant_fraction_25_bin"] > 0.25
    y = [r["normalized_fines"] for r in _outlet(out)]
    assert len(y) == 17
    assert y[0] < 1.3 and max(y[1:13]) < 0.95  # coarse from the second sample to 72 % discharged
    assert min(y) < 0.6
    assert y[-1] > 1.5 and min(y[-2:]) > max(y[1:13]) + 0.3  # the fines come out at the end
    # the fines above the hopper wall at 25 %, on the inclined walls (on all walls the resting material on
    # the cylinder's wall dilutes them)
    assert s["hopper_wall_fines_ratio_25"] > 1.15


def _max_deviation(out, samples: int) -> float:
    """Largest |normalised fines - 1| over the first ``samples`` outlet samples."""
    return max(abs(r["normalized_fines"] - 1.0) for r in _outlet(out)[:samples])


def test_funnel_flow_segregates_more_at_the_outlet_than_mass_flow(funnel, mass):
    # MODEL.md §6, finding 3, over the first 30 % discharged (5 samples; docs/theory.rst, The paper's
    # findings). Over its whole discharge the mass-flow silo deviates most in its last sample (the fines
    # are spent)
    funnel_dev = _max_deviation(funnel[0], 5)
    mass_dev = _max_deviation(mass[0], 5)
    assert funnel_dev > 1.2 * mass_dev


@pytest.fixture(scope="module")
def funnel_cases(tmp_path_factory):
    """The funnel-flow silo with the other size ratio and the other fines fractions, to 17 % (3 samples)."""
    names = ("short-funnel-r1.9-w0.20", "short-funnel-r4.3-w0.05", "short-funnel-r4.3-w0.50")
    return {name: _run(tmp_path_factory, name, "discharge.stop_fraction=0.17")[0] for name in names}


def test_outlet_segregation_grows_with_size_ratio_and_falls_with_omega0(funnel, funnel_cases):
    # MODEL.md §6, finding 3, over the first three samples (docs/theory.rst, The paper's findings)
    dev = {name: _max_deviation(out, 3) for name, out in funnel_cases.items()}
    base = _max_deviation(funnel[0], 3)
    assert base > 1.2 * dev["short-funnel-r1.9-w0.20"]
    assert dev["short-funnel-r4.3-w0.05"] > 1.2 * base > 1.2 * 1.2 * dev["short-funnel-r4.3-w0.50"]


def test_tall_silo_has_a_transient_a_pseudo_steady_stage_and_a_final_transient(tmp_path_factory):
    # MODEL.md §6, finding 4 (paper: the pseudo-steady stage from about 18 % to about 78 %; the stages of
    # this model: docs/theory.rst, The paper's findings)
    out, s = _run(tmp_path_factory, "tall-funnel-r4-w0.20")
    assert s["fraction_discharged"] >= 0.95
    assert s["solids_conservation_error"] < 1e-10 and s["fines_conservation_error"] < 1e-10
    y = [r["normalized_fines"] for r in _outlet(out)]
    start, end = s["outlet"]["steady_stage_start"], s["outlet"]["steady_stage_end"]
    assert y[0] > 1.1  # an initial excess of fines
    assert start <= 0.2 and end >= 0.7  # a long pseudo-steady stage within 15 % of omega0 ...
    assert min(y[int(round(end * 18)) :]) < 0.85  # ... and a final transient after it


def test_discharge_resumes_to_the_same_result(tmp_path, monkeypatch, capsys):
    sets = ["discharge.stop_fraction=0.08", "output.checkpoint_steps=20", "output.checkpoint_seconds=0"]
    scene = lambda: load_scene("short-funnel-r4.3-w0.20", sets, "coarse")  # noqa: E731
    reference = tmp_path / "reference"
    run_scene(scene(), reference)
    original = SweepManager.advance_one

    def stop_at_step_45(self, dt):
        if self.step == 45:
            raise KeyboardInterrupt
        return original(self, dt)

    out = tmp_path / "interrupted"
    monkeypatch.setattr(SweepManager, "advance_one", stop_at_step_45)
    with pytest.raises(RunInterruptedError):
        run_scene(scene(), out)
    monkeypatch.undo()
    assert (staging_dir(out) / "checkpoint.npz").exists()
    capsys.readouterr()
    assert main(["run", "--resume", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert printed[1].startswith("outlet: 1 sample, normalised fines") and printed[2].startswith("stopped: 8% of")
    a = json.loads((reference / "summary.json").read_text())
    b = json.loads((out / "summary.json").read_text())
    for key in ("steps", "flow_updates", "unconverged_flow_updates", "worst_flow_residual_submodel"):
        assert a[key] == b[key], key
    for key in (
        "worst_flow_residual_ratio",
        "fraction_discharged",
        "fines_in_domain",
        "omega_min",
        "omega_max",
        "discharge_time_s",
    ):
        assert b[key] == pytest.approx(a[key], rel=1e-9, abs=1e-12), key
    assert (out / "outlet.csv").read_text() == (reference / "outlet.csv").read_text()


def test_discharge_scene_checks(capsys):
    from fipyseg.errors import SceneError

    with pytest.raises(SceneError, match="domain.model"):
        load_scene("short-funnel-r4.3-w0.20", ["domain.model=fixed_domain"], "coarse")
    with pytest.raises(SceneError, match="discharge.stop_fraction"):
        load_scene("short-funnel-r4.3-w0.20", ["discharge.stop_fraction=1.5"], "coarse")
    with pytest.raises(SceneError, match="discharge"):
        load_scene("sheared-column", ["discharge.samples=3"], "coarse")
    with pytest.raises(SceneError, match="energy.model"):
        load_scene("short-funnel-r4.3-w0.20", ["rheology.model=none"], "coarse")
    for maps, why in (
        ("[0.97]", "never reached"),
        ("[]", "list of 1 to 20"),
        ("0.3", "list of 1 to 20"),
        ("[0.5, -0.1]", "in \\[0, 1\\]"),
        ("[0.1, 0.1]", "distinct"),
    ):
        with pytest.raises(SceneError, match=f"discharge.map_fractions: .*{why}"):
            load_scene("short-funnel-r4.3-w0.20", [f"discharge.map_fractions={maps}"], "coarse")
    # the default maps are those the run reaches
    short = load_scene("short-funnel-r4.3-w0.20", ["discharge.stop_fraction=0.3"], "coarse")
    assert short.data["discharge"]["map_fractions"] == [0.0, 0.25]
    args = ["run", "short-funnel-r4.3-w0.20", "--out", "/nonexistent/x", "--set", "discharge.map_fractions=[2]"]
    assert main([*args, "--no-progress"]) == 2
    assert "discharge.map_fractions" in capsys.readouterr().err
    assert main(["run", "short-funnel", "--out", "/nonexistent/x", "--no-progress"]) == 2
    assert "short-funnel-r4.3-w0.20" in capsys.readouterr().err


def test_maps_are_drawn_at_the_chosen_fractions(tmp_path_factory):
    out, s = _run(
        tmp_path_factory,
        "short-mass-r4.3-w0.20",
        "discharge.stop_fraction=0.06",
        "discharge.map_fractions=[0.05, 0.025]",
        "output.fields=false",
    )
    figures = {p.name for p in (out / "figures").iterdir()}
    for name in ("omega", "shear_rate", "speed"):
        assert {f"{name}_2.5.png", f"{name}_05.png"} <= figures
    assert not any(f.endswith(("_00.png", "_25.png")) for f in figures)
    # the 25 % snapshot behind the wall ratio is taken whatever maps are drawn: not reached here
    assert s["wall_fines_ratio_25"] is None and s["hopper_wall_fines_ratio_25"] is None
    assert _scene_toml(out)["discharge"]["map_fractions"] == [0.025, 0.05]


def test_axisymmetric_discharge_takes_55_ml_samples(tmp_path_factory):
    from fipyseg.geometry import preset_info

    out, s = _run(
        tmp_path_factory,
        "short-mass-r4.3-w0.20",
        "geometry.axisymmetric=true",
        "discharge.stop_fraction=0.06",
        "discharge.sample_volume=55e-6",
    )
    rows = _outlet(out)
    assert len(rows) == 1
    info = preset_info("short-mass", "coarse", True)
    fill = info.geometry.volume_below(info.fill_height)  # m^3 of the cylindrical silo
    assert rows[0]["mass_discharged"] == pytest.approx(55e-6 / fill, rel=0.01)  # phi-smearing of the fill
    assert s["solids_conservation_error"] < 1e-10 and s["fines_conservation_error"] < 1e-10


def test_discharge_that_reaches_its_end_time_says_so(tmp_path_factory):
    out, s = _run(tmp_path_factory, "short-mass-r4.3-w0.20", "time.t_end=0.02", "output.fields=false")
    assert s["fraction_discharged"] < 0.05
    assert s["stop_reason"] == "end time reached (time.t_end = 0.02 s)"
