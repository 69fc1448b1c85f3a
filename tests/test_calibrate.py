"""Calibration of K: recovery of a known K from a synthetic reference, the K(omega0) line, bad input.

The recovery runs are real discharges, made cheap: the coarse short funnel-flow
silo meshed at 12 mm (221 cells, no outlet refinement), a first step of 10 ms,
CFL 4, stopped at 10 % discharged (3 of 30 equal samples): 13 steps, about
1.5 s of CPU time per run (2.5 s of wall time on a two-core machine running
four other jobs). The time steps are far too long for an accurate outlet
curve; what is tested is that the minimiser finds the K that made the
reference, through real runs.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
from cli_errors import one_line_error as _one_line_error

from fipyseg.calibrate import fit_correlation, outlet_curve, parse_case
from fipyseg.cli import main
from fipyseg.errors import SceneError
from fipyseg.outdir import write_marker
from fipyseg.runner import run_scene
from fipyseg.scene import load_scene

CHEAP = [
    "discharge.samples=30",
    "discharge.stop_fraction=0.1",
    "geometry.cell_size=0.012",
    "geometry.outlet_refinement=1.0",
    "time.cfl=4",
    "time.dt=0.01",
]
#: the true K of the synthetic references (the values the calibration must find)
TRUE_K = {"short-funnel-r4.3-w0.20": -3.0, "short-funnel-r4.3-w0.50": -1.5}
XTOL = 0.02
QUIET_RUN = ["output.fields=false", "output.figures=false", "output.checkpoint_seconds=0"]


def _write_reference(run_dir: Path, path: Path, xname: str) -> Path:
    x, y = outlet_curve(run_dir)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow((xname, "normalized_fines"))
        w.writerows(zip(x, y, strict=True))
    return path


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    """Synthetic references at the true K, then `fipyseg calibrate` of both cases in two processes."""
    root = tmp_path_factory.mktemp("calibrate")
    refs = {}
    for k, (name, k_true) in enumerate(TRUE_K.items()):
        scene = load_scene(name, [*CHEAP, *QUIET_RUN, f"segregation.k_law_params.value={k_true}"], "coarse")
        run_scene(scene, root / f"truth_{name}")
        # the second reference uses the DEM files' abscissa name
        xname = "mass_discharged" if k == 0 else "mass_discharged_mid"
        refs[name] = _write_reference(root / f"truth_{name}", root / f"{name}.csv", xname)
    second = list(TRUE_K)[1]
    cases_file = root / "cases.toml"
    cases_file.write_text(f'[[case]]\nname = "{second}"\nscene = "{second}"\nreference = "{refs[second].name}"\n')
    out = root / "cal"
    first = list(TRUE_K)[0]
    argv = ["calibrate", "--case", f"{first}={refs[first]}", "--cases", str(cases_file), "--out", str(out)]
    argv += ["--bounds", "0.5", "20", "--xtol", str(XTOL), "--max-evaluations", "12", "--jobs", "2"]
    for s in CHEAP:
        argv += ["--set", s]
    assert main(argv) == 0
    return out, refs


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.slow
def test_calibration_recovers_the_true_k(calibrated):
    # the references are runs at the true K: the minimiser finds it to its tolerance at a near-zero NRMSE,
    # where a trial point far from it scores several per cent
    out, _ = calibrated
    rows = {r["case"]: r for r in _rows(out / "calibration.csv")}
    assert list(rows) == list(TRUE_K)
    for name, k_true in TRUE_K.items():
        r = rows[name]
        assert r["converged"] == "true", r["message"]
        assert float(r["K_best"]) == pytest.approx(k_true, rel=XTOL)  # the minimiser's tolerance on K
        assert float(r["nrmse_best"]) < 0.5  # % ; each per cent off in K costs a fraction of a per cent here
        assert 3 <= int(r["evaluations"]) <= 12
        assert float(r["omega0"]) == pytest.approx(float(name[-4:]))
        assert float(r["size_ratio"]) == pytest.approx(2.24 / 0.521, rel=1e-3)


@pytest.mark.slow
def test_every_evaluation_is_a_recorded_run(calibrated):
    out, _ = calibrated
    evals = _rows(out / "evaluations.csv")
    assert list(evals[0]) == ["case", "K", "nrmse", "run_dir", "wall_s", "error"]
    per_case = {name: [e for e in evals if e["case"] == name] for name in TRUE_K}
    for name, rows in per_case.items():
        cal = next(r for r in _rows(out / "calibration.csv") if r["case"] == name)
        assert len(rows) == int(cal["evaluations"])
        assert len({e["K"] for e in rows}) == len(rows)  # cached: no K runs twice
        for e in rows:
            run = out / e["run_dir"]
            assert run.parent == out / "runs" / name and run.name == f"K_{e['K']}"
            assert float(e["K"]) < 0 and e["error"] == "" and float(e["wall_s"]) > 0
            scene = (run / "scene.toml").read_text()
            assert f"value = {float(e['K'])!r}" in scene  # the run used the K it is filed under
            summary = json.loads((run / "summary.json").read_text())
            assert summary["fraction_discharged"] >= 0.1
        best = min(rows, key=lambda e: float(e["nrmse"]))
        assert float(best["K"]) == pytest.approx(float(cal["K_best"]), rel=1e-6)


@pytest.mark.slow
def test_correlation_and_figures(calibrated):
    out, _ = calibrated
    corr = json.loads((out / "correlation.json").read_text())
    ks = {r["case"]: float(r["K_best"]) for r in _rows(out / "calibration.csv")}
    (w1, k1), (w2, k2) = ((0.2, ks["short-funnel-r4.3-w0.20"]), (0.5, ks["short-funnel-r4.3-w0.50"]))
    b = (k2 - k1) / (w2 - w1)
    assert corr["b"] == pytest.approx(b, rel=1e-5) and corr["a"] == pytest.approx(k1 - b * w1, rel=1e-5)
    assert corr["r2"] == pytest.approx(1.0)
    assert [c["case"] for c in corr["cases"]] == list(TRUE_K)
    # the line through the true values is K = -4 + 5 omega0
    assert corr["b"] == pytest.approx(5.0, abs=0.3) and corr["a"] == pytest.approx(-4.0, abs=0.15)
    figs = out / "figures"
    for name in ("K_vs_omega0.png", *(f"{c}_fit.png" for c in TRUE_K)):
        assert (figs / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    settings = json.loads((out / "settings.json").read_text())
    assert settings["bounds_abs_K"] == [0.5, 20.0] and len(settings["cases"]) == 2


def test_fit_correlation_exact_line():
    w = [0.05, 0.2, 0.35, 0.5]
    k = [2.4 - 7.9 * (1.0 - x) for x in w]  # the paper's correlation: a = -5.5, b = 7.9
    c = fit_correlation(w, k)
    assert abs(c.a - (-5.5)) < 1e-12 and abs(c.b - 7.9) < 1e-12
    assert c.r2 == pytest.approx(1.0, abs=1e-12)
    assert float(c(0.2)) == pytest.approx(-3.92, abs=1e-12)
    two = fit_correlation([0.1, 0.3], [-4.0, -2.0])
    assert abs(two.a - (-5.0)) < 1e-12 and abs(two.b - 10.0) < 1e-12
    noisy = fit_correlation([0.0, 0.5, 1.0], [0.0, 1.0, 0.0])
    assert noisy.b == pytest.approx(0.0, abs=1e-12) and noisy.r2 == pytest.approx(0.0, abs=1e-12)


def test_fit_correlation_needs_two_distinct_omega0():
    with pytest.raises(ValueError, match="2 distinct omega0"):
        fit_correlation([0.2, 0.2, 0.2], [-3.0, -3.1, -2.9])
    with pytest.raises(ValueError, match="2 distinct omega0"):
        fit_correlation([0.2], [-3.0])
    with pytest.raises(ValueError, match="one length"):
        fit_correlation([0.2, 0.5], [-3.0])


# -- bad input: one line, exit code 2, nothing written ------------------------------------
@pytest.fixture
def reference(tmp_path) -> Path:
    path = tmp_path / "ref.csv"
    path.write_text("mass_discharged,normalized_fines\n0.1,1.2\n0.5,1.0\n0.9,0.8\n")
    return path


CASE = "short-funnel-r4.3-w0.20"


@pytest.mark.parametrize("bounds", [["5", "1"], ["0", "10"], ["-3", "-1"], ["2", "2"], ["1", "5000"]])
def test_bad_bounds(tmp_path, capsys, reference, bounds):
    out = tmp_path / "never"
    msg = _one_line_error(
        capsys, ["calibrate", "--case", f"{CASE}={reference}", "--out", str(out), "--bounds", *bounds]
    )
    assert "--bounds" in msg and "0 < KMIN < KMAX" in msg
    assert not out.exists()


@pytest.mark.parametrize(
    ("extra", "field"),
    [
        (["--xtol", "0"], "--xtol"),
        (["--max-evaluations", "1"], "--max-evaluations"),
        (["--jobs", "0"], "--jobs"),
        (["--set", "segregation.k_law_params.value=-2"], "--set"),
        (["--set", "mixture.omega0=2"], "mixture.omega0"),
        (["--set", "segregation.k_law=linear"], "segregation.k_law"),
    ],
)
def test_bad_settings(tmp_path, capsys, reference, extra, field):
    out = tmp_path / "never"
    msg = _one_line_error(capsys, ["calibrate", "--case", f"{CASE}={reference}", "--out", str(out), *extra])
    assert f" {field}" in msg
    assert not out.exists()


def test_bad_cases(tmp_path, capsys, reference):
    out = tmp_path / "never"
    base = ["calibrate", "--out", str(out)]
    assert "does not exist" in _one_line_error(capsys, [*base, "--case", f"{CASE}={tmp_path / 'missing.csv'}"])
    assert "unknown preset" in _one_line_error(capsys, [*base, "--case", f"no-such-silo={reference}"])
    assert "not a silo discharge" in _one_line_error(capsys, [*base, "--case", f"sheared-column={reference}"])
    assert "SCENE=REFERENCE.csv" in _one_line_error(capsys, [*base, "--case", CASE])
    assert "two cases" in _one_line_error(
        capsys, [*base, "--case", f"{CASE}={reference}", "--case", f"{CASE}={reference}"]
    )
    assert "at least one case" in _one_line_error(capsys, base)
    bad_ref = tmp_path / "bad.csv"
    bad_ref.write_text("x,y\n1,2\n")
    assert "normalized_fines" in _one_line_error(capsys, [*base, "--case", f"{CASE}={bad_ref}"])
    cases = tmp_path / "cases.toml"
    cases.write_text(f'[[case]]\nscene = "{CASE}"\nreference = "ref.csv"\ncolour = "red"\n')
    assert "colour" in _one_line_error(capsys, [*base, "--cases", str(cases)])
    assert not out.exists()


def test_existing_folder_is_kept_without_force(tmp_path, capsys, reference):
    out = tmp_path / "cal"
    out.mkdir()
    (out / "precious.txt").write_text("earlier work")
    argv = ["calibrate", "--case", f"{CASE}={reference}", "--out", str(out)]
    assert "--force" in _one_line_error(capsys, argv)
    # --force replaces only a folder fipyseg wrote (a settings.json alone does not make one)
    (out / "settings.json").write_text("{}")
    assert "not written by fipyseg" in _one_line_error(capsys, [*argv, "--force"])
    assert (out / "precious.txt").read_text() == "earlier work"
    # with --force, bad input still deletes nothing, even in a folder that carries the marker
    write_marker(out, "calibration")
    assert "--bounds" in _one_line_error(capsys, [*argv, "--force", "--bounds", "3", "1"])
    assert (out / "precious.txt").exists()


def test_parse_case_names_the_case():
    c = parse_case("some/dir/my-silo.toml=ref.csv", ["a.b=1"], "default")
    assert c.name == "my-silo" and c.scene == "some/dir/my-silo.toml" and c.reference == Path("ref.csv")
    assert c.assignments == ("a.b=1",) and c.resolution == "default"
    with pytest.raises(SceneError, match="--case"):
        parse_case("=ref.csv")


@pytest.mark.slow
def test_the_fitted_values_are_a_scene_fragment_that_run_applies(calibrated, tmp_path, capsys):
    import tomllib

    from fipyseg.calibrate import calibration_assignments

    out, _ = calibrated
    fitted = tomllib.loads((out / "fitted.toml").read_text())
    ks = {r["case"]: float(r["K_best"]) for r in _rows(out / "calibration.csv")}
    assert {c["case"]: c["set"]["segregation.k_law_params.value"] for c in fitted["cases"]} == pytest.approx(ks)
    corr = json.loads((out / "correlation.json").read_text())
    assert fitted["correlation"]["a"] == corr["a"] and fitted["correlation"]["b"] == corr["b"]
    # a calibrated scene gets its own K, another one K(omega0) of the line
    first = "short-funnel-r4.3-w0.20"
    assert calibration_assignments(out, first, 0.2) == [f"segregation.k_law_params.value={ks[first]!r}"]
    line = corr["a"] + corr["b"] * 0.35
    assert calibration_assignments(out, "short-funnel-r1.9-w0.35", 0.35) == [f"segregation.k_law_params.value={line!r}"]
    run = tmp_path / "run"
    argv = ["run", first, "--calibration", str(out), "--out", str(run), "--resolution", "coarse", "--no-progress"]
    argv += [w for s in [*CHEAP, *QUIET_RUN] for w in ("--set", s)]
    assert main(argv) == 0
    scene = tomllib.loads((run / "scene.toml").read_text())
    assert scene["segregation"]["k_law_params"]["value"] == pytest.approx(ks[first], rel=1e-12)
    # a --set of the same key wins
    again = tmp_path / "again"
    assert main([*argv[:5], str(again), *argv[6:], "--set", "segregation.k_law_params.value=-1.25"]) == 0
    assert tomllib.loads((again / "scene.toml").read_text())["segregation"]["k_law_params"]["value"] == -1.25


def test_a_calibration_folder_without_a_fit_is_one_line(tmp_path, capsys):
    from fipyseg.calibrate import calibration_assignments

    with pytest.raises(SceneError, match=r"^--calibration: .* holds no fitted.toml"):
        calibration_assignments(tmp_path, "short-funnel-r4.3-w0.20", 0.2)
    (tmp_path / "fitted.toml").write_text('cases = [{case = "a", scene = "short-mass-r4.3-w0.20", set = {x = 1.0}}]\n')
    with pytest.raises(SceneError, match=r"has no fit for 'short-funnel-r4.3-w0.20' and no K\(omega0\) line"):
        calibration_assignments(tmp_path, "short-funnel-r4.3-w0.20", 0.2)
    assert calibration_assignments(tmp_path, "short-mass-r4.3-w0.20", 0.2) == ["x=1.0"]
    (tmp_path / "fitted.toml").write_text("cases = 3\n")
    with pytest.raises(SceneError, match="is not a fitted.toml"):
        calibration_assignments(tmp_path, "short-funnel-r4.3-w0.20", 0.2)
    out = tmp_path / "run"
    msg = _one_line_error(
        capsys, ["run", "short-funnel-r4.3-w0.20", "--calibration", str(tmp_path / "none"), "--out", str(out)]
    )
    assert "--calibration" in msg and not out.exists()
