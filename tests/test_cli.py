"""The command line contract: scenes, mesh, run, and bad input (one line, exit code 2, nothing written)."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import numpy as np
import pytest
from cli_errors import one_line_error as _one_line_error

from fipyseg.cli import main

FAST = ["--set", "geometry.cells_high=40", "--resolution", "coarse", "--no-progress"]


def test_scenes_lists_presets_with_descriptions(capsys):
    assert main(["scenes"]) == 0
    out = capsys.readouterr().out
    for name in ("sheared-column", "hopper-sector", "short-funnel", "short-mass", "tall-funnel", "tall-mass"):
        line = next(ln for ln in out.splitlines() if ln.strip().startswith(name))
        assert len(line.split(None, 1)[1]) > 10


def test_mesh_writes_msh_and_png(tmp_path, capsys):
    out = tmp_path / "m"
    assert main(["mesh", "short-mass", "--out", str(out), "--resolution", "coarse"]) == 0
    assert (out / "short-mass.msh").stat().st_size > 0
    assert (out / "short-mass.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "cells" in capsys.readouterr().out


def test_run_writes_the_contracted_results(tmp_path, capsys):
    out = tmp_path / "col"
    assert main(["run", "sheared-column", "--out", str(out), *FAST]) == 0
    assert str(out) in capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    for key in ("runtime_s", "cells", "steps", "fines_conservation_error", "omega_min", "omega_max"):
        assert key in summary
    assert summary["fines_conservation_error"] < 1e-8
    with open(out / "profiles.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["t", "z", "omega"]
    times = sorted({float(r["t"]) for r in rows})
    assert len(times) >= 20
    assert times[-1] > summary["segregation_time_exact_s"]  # spans beyond complete segregation
    assert (out / "fields" / "fields.pvd").exists() and (out / "figures" / "profiles.png").exists()
    assert not any(p.name.endswith(".partial") for p in tmp_path.iterdir())

    # the resolved scene.toml re-runs to the same result
    again = tmp_path / "again"
    assert main(["run", str(out / "scene.toml"), "--out", str(again), "--no-progress"]) == 0
    summary2 = json.loads((again / "summary.json").read_text())
    assert summary2["steps"] == summary["steps"] and summary2["cells"] == summary["cells"]
    assert np.isclose(summary2["omega_max"], summary["omega_max"], rtol=1e-12)


def test_existing_output_is_not_overwritten_without_flag(tmp_path, capsys):
    out = tmp_path / "keep"
    assert main(["run", "sheared-column", "--out", str(out), *FAST, "--set", "time.t_end=0.05"]) == 0
    earlier = (out / "summary.json").read_text()
    msg = _one_line_error(capsys, ["run", "sheared-column", "--out", str(out), *FAST])
    assert "--overwrite" in msg
    assert (out / "summary.json").read_text() == earlier
    assert main(["run", "sheared-column", "--out", str(out), *FAST, "--set", "time.t_end=0.02", "--overwrite"]) == 0
    assert json.loads((out / "summary.json").read_text())["t_end_s"] == 0.02


@pytest.mark.parametrize(
    ("extra", "field"),
    [
        (["--set", "mixture.omega0=1.5"], "mixture.omega0"),
        (["--set", "mixture.omega0=0"], "mixture.omega0"),
        (["--set", "mixture.d_fine=3e-3"], "mixture.d_fine"),
        (["--set", "mixture.d_coarse=-1"], "mixture.d_coarse"),
        (["--set", "mixture.colour=1"], "mixture.colour"),
        (["--set", "geometry.height=-0.1"], "geometry.height"),
        (["--set", "geometry.cells_high=2.5"], "geometry.cells_high"),
        (["--set", "flow.shear_rate=fast"], "flow.shear_rate"),
        (["--set", "segregation.percolation=magic"], "segregation.percolation"),
        (["--set", "time.adaptive=3"], "time.adaptive"),
        (["--set", "nonsense"], "--set"),
        (["--set", "bogus.key=1"], "bogus"),
    ],
)
def test_bad_values_give_one_line_naming_the_field(tmp_path, capsys, extra, field):
    out = tmp_path / "never"
    msg = _one_line_error(capsys, ["run", "sheared-column", "--out", str(out), *extra])
    assert f" {field}" in msg
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_bad_scene_files(tmp_path, capsys):
    missing = tmp_path / "missing.toml"
    assert "does not exist" in _one_line_error(capsys, ["run", str(missing), "--out", str(tmp_path / "o")])
    broken = tmp_path / "broken.toml"
    broken.write_text("[mixture\nomega0 = ")
    assert "not valid TOML" in _one_line_error(capsys, ["run", str(broken), "--out", str(tmp_path / "o")])
    unreadable = tmp_path / "dir.toml"
    unreadable.mkdir()
    assert "cannot read" in _one_line_error(capsys, ["run", str(unreadable), "--out", str(tmp_path / "o")])
    wrong = tmp_path / "wrong.toml"
    wrong.write_text('[geometry]\npreset = "sheared-column"\n[mixture]\nomega0 = "a lot"\n')
    assert "mixture.omega0" in _one_line_error(capsys, ["run", str(wrong), "--out", str(tmp_path / "o")])
    assert not (tmp_path / "o").exists()


def test_console_script_exit_code_and_no_traceback(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "fipyseg",
            "run",
            "sheared-column",
            "--out",
            str(tmp_path / "x"),
            "--set",
            "mixture.omega0=2",
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip() == "fipyseg: error: mixture.omega0: must be in (0, 1), got 2"
    assert proc.stdout == ""


@pytest.mark.parametrize(
    ("argv", "hint"),
    [
        (["compare-data", "a", "b", "--out", "c"], "(see fipyseg compare-data --help)"),
        (["run", "sheared-column", "--bogus"], "(see fipyseg run --help)"),
        (["frobnicate"], "(see fipyseg --help)"),
    ],
)
def test_usage_errors_point_to_the_help_of_the_command(capsys, argv, hint):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("fipyseg: error:") and lines[0].endswith(hint), lines


def _outlet_run(path, values):
    """A run folder holding only an outlet.csv of equal samples (what compare-data reads)."""
    path.mkdir()
    with open(path / "outlet.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["sample", "mass_discharged", "fines_fraction", "normalized_fines"])
        for k, v in enumerate(values, start=1):
            w.writerow([k, k / len(values), 0.2 * v, v])
    return path


def test_compare_data_prints_and_writes_the_nrmse(tmp_path, capsys):
    run = _outlet_run(tmp_path / "run", [1.2, 1.0, 0.8, 1.0])
    ref = tmp_path / "ref.csv"
    ref.write_text("mass_discharged_mid,normalized_fines\n0.125,1.0\n0.375,1.0\n0.625,1.0\n0.875,1.0\n")
    assert main(["compare-data", str(run), str(ref)]) == 0
    # midpoints 0.125 ... 0.875 meet the reference's abscissae: sqrt(mean(0.04, 0, 0.04, 0)) / 1 = 14.14 %
    assert "NRMSE = 14.1 % over 4 reference points" in capsys.readouterr().out
    result = json.loads((run / "comparison_ref.json").read_text())
    assert result["nrmse_percent"] == pytest.approx(100 * np.sqrt(0.02))
    assert result["reference_points"] == 4 and result["simulated_samples"] == 4
    assert main(["compare-data", str(run), str(ref)]) == 0  # the same comparison again: nothing to replace
    # another reference under the same name: refused, the earlier comparison kept, unless --force
    ref.write_text("mass_discharged,normalized_fines\n0.125,1.2\n0.5,1.1\n0.875,1.0\n")
    msg = _one_line_error(capsys, ["compare-data", str(run), str(ref)])
    assert "comparison_ref.json" in msg and "--force" in msg
    assert json.loads((run / "comparison_ref.json").read_text()) == result
    assert main(["compare-data", str(run), str(ref), "--force"]) == 0
    assert json.loads((run / "comparison_ref.json").read_text())["reference_points"] == 3


def test_compare_data_bad_input(tmp_path, capsys):
    run = _outlet_run(tmp_path / "run", [1.0, 1.0])
    ref = tmp_path / "ref.csv"
    ref.write_text("mass_discharged,normalized_fines\n0.25,1.0\n0.75,1.0\n")
    assert "holds no outlet.csv" in _one_line_error(capsys, ["compare-data", str(tmp_path), str(ref)])
    assert "does not exist" in _one_line_error(capsys, ["compare-data", str(run), str(tmp_path / "none.csv")])
    bad = tmp_path / "bad.csv"
    bad.write_text("x,y\n0.1,1\n0.2,1\n")
    assert "needs columns mass_discharged" in _one_line_error(capsys, ["compare-data", str(run), str(bad)])
    bad.write_text("mass_discharged,normalized_fines\n0.1,one\n0.2,1\n")
    assert "line 2" in _one_line_error(capsys, ["compare-data", str(run), str(bad)])
    assert sorted(p.name for p in run.iterdir()) == ["outlet.csv"]  # nothing written


def test_a_discharge_prints_its_outlet_curve_and_regime():
    from fipyseg.cli import discharge_line

    outlet = {"samples": 17, "min_normalized_fines": 0.339, "max_normalized_fines": 1.904}
    outlet |= {"max_abs_deviation": 0.904, "max_deviation_at": 0.944}
    summary = {"outlet": outlet, "stagnant_fraction_25": 0.214, "stagnant_fraction_25_bin": 0.199}
    summary["stop_reason"] = "95% of the solids discharged"
    assert discharge_line(summary).splitlines() == [
        "outlet: 17 samples, normalised fines 0.34 to 1.90, largest deviation from 1 0.90 at 94% discharged",
        "stagnant share at 25 % discharged 0.21 (0.20 against the bin's descent speed); "
        "stopped: 95% of the solids discharged",
    ]
    # stopped before 25 % discharged and before a first sample
    summary |= {"outlet": {"samples": 0}, "stagnant_fraction_25": None, "stagnant_fraction_25_bin": None}
    summary["stop_reason"] = "end time reached (time.t_end = 0.1 s)"
    assert discharge_line(summary) == "outlet: 0 samples\nstopped: end time reached (time.t_end = 0.1 s)"
