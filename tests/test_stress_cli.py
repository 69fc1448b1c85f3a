"""``fipyseg stress``: the command line, its files and its exit codes."""

from __future__ import annotations

import csv
import dataclasses

from fipyseg import stress
from fipyseg.cli import main


def test_stress_runs_the_named_cases_writes_its_tables_and_exits_0(tmp_path, capsys):
    out = tmp_path / "stress"
    names = ["static_bed", "refused_zero_angle"]
    assert main(["stress", "--out", str(out), "--only", ",".join(names), "--jobs", "1", "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "2 of 2 cases met their expectation" in printed
    rows = list(csv.DictReader((out / "stress.csv").open()))
    assert [r["case"] for r in rows] == names
    assert rows[0]["outcome"] == "completed" and rows[0]["met"] == "yes" and int(rows[0]["steps"]) > 0
    assert rows[1]["outcome"] == "refused" and rows[1]["message"].startswith("geometry.hopper_half_angle:")
    md = (out / "stress.md").read_text()
    assert "| static_bed |" in md and "2 of 2 cases met" in md
    assert ".. csv-table::" in (out / "stress_table.rst").read_text()
    assert (out / "cases" / "static_bed" / "summary.json").is_file()
    # run again: the finished case is reused, the folder continued without --overwrite
    assert main(["stress", "--out", str(out), "--only", "static_bed", "--jobs", "1", "--no-progress"]) == 0
    # another resolution is another suite: refused without --overwrite, in one line
    capsys.readouterr()
    assert main(["stress", "--out", str(out), "--resolution", "default", "--only", "refused_zero_angle"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("fipyseg: error: --out:")


def test_stress_exits_1_when_a_case_misses_its_expectation(tmp_path, capsys, monkeypatch):
    cases = stress.stress_cases("coarse")
    wrong = [dataclasses.replace(c, message="mixture.omega0") if c.name == "refused_zero_size" else c for c in cases]
    monkeypatch.setattr(stress, "stress_cases", lambda resolution="coarse": wrong)
    out = tmp_path / "stress"
    assert main(["stress", "--out", str(out), "--only", "refused_zero_size,refused_zero_angle", "--no-progress"]) == 1
    printed = capsys.readouterr().out
    assert "refused_zero_size: refused -- NOT MET: refused naming 'mixture.d_coarse'" in printed
    assert "1 of 2 cases met" in printed
    assert "Not met:" in (out / "stress.md").read_text()


def test_stress_refuses_an_unknown_case_with_exit_2_before_writing(tmp_path, capsys):
    out = tmp_path / "stress"
    assert main(["stress", "--out", str(out), "--only", "no_such_case"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("fipyseg: error: --only: no case 'no_such_case'")
    assert not out.exists()
