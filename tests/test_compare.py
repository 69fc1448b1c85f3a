"""``fipyseg compare``: bad input refused before anything runs; a small grid on a DEM preset, scored and reused."""

from __future__ import annotations

import csv
import json

import pytest
from cli_errors import one_line_error

from fipyseg.analysis.curves import compare_curves, read_curve, read_outlet
from fipyseg.cli import main
from fipyseg.dem import reference_curve

SCENE = "dem-slab-funnel"
GRID = ["--grid", "segregation.percolation=combined,fan", "--grid", "segregation.k_law=constant,linear"]
QUICK = ["--resolution", "coarse", "--set", "discharge.stop_fraction=0.2", "--no-progress"]


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        (["--grid", "segregation.k_law"], ("--grid", "KEY=V1,V2")),
        (["--grid", "segregation.k_law=linear,"], ("--grid", "no empty value")),
        (["--grid", "segregation.k_law=linear", "--grid", "segregation.k_law=constant"], ("--grid", "twice")),
        (["--grid", "segregation.percolation=sideways"], ("segregation.percolation", "sideways", "hajra")),
        (["--reference", "cavity=x.csv"], ("--reference", "not one of the scenes")),
        (["--reference", f"{SCENE}=/nonexistent/ref.csv"], ("--reference", "ref.csv")),
        (["--jobs", "0"], ("--jobs",)),
    ],
)
def test_bad_input_is_one_line_and_writes_nothing(capsys, tmp_path, extra, words):
    out = tmp_path / "cmp"
    one_line_error(capsys, ["compare", SCENE, "--out", str(out), *QUICK, *extra], *words)
    assert not out.exists()


def test_a_grid_is_run_scored_ranked_and_reused(tmp_path, capsys):
    out = tmp_path / "cmp"
    assert main(["compare", SCENE, "--out", str(out), *QUICK, *GRID, "--jobs", "2"]) == 0
    rows = list(csv.DictReader((out / "comparison.csv").open()))
    assert [r["status"] for r in rows] == ["done", "done", "done", "skipped"]
    # fan has no K law: its second combination is the first one's scene
    assert "k_law does not apply" in rows[3]["message"] and rows[2]["k_law"] == ""
    assert rows[2]["message"] == "segregation.k_law does not apply"
    reference = read_curve(reference_curve(SCENE))
    for row in rows[:3]:
        outlet = read_outlet(out / row["folder"] / "outlet.csv")
        expected = compare_curves(outlet, *reference)["nrmse_percent"]
        assert float(row["nrmse"]) == pytest.approx(expected, rel=1e-5)
        assert float(row["max_abs_deviation"]) == pytest.approx(max(abs(r[3] - 1.0) for r in outlet), rel=1e-5)
        assert float(row["fines_conservation_error"]) < 1e-10 and float(row["solids_conservation_error"]) < 1e-10
    ranked = sorted(rows[:3], key=lambda r: float(r["nrmse"]))
    table = (out / "comparison.md").read_text()
    assert table.index(ranked[0]["parameters"]) < table.index(ranked[-1]["parameters"])
    assert (out / f"overlay_{SCENE}.png").stat().st_size > 10_000
    assert json.loads((out / "study.json").read_text())["settings"]["grid"][0][0] == "segregation.percolation"
    first = (out / "comparison.csv").read_text()
    # the same command again: every run reused, the same table
    capsys.readouterr()
    assert main(["compare", SCENE, "--out", str(out), *QUICK, *GRID]) == 0
    again = list(csv.DictReader((out / "comparison.csv").open()))
    assert [r["status"] for r in again] == ["reused", "reused", "reused", "skipped"]
    assert [r["nrmse"] for r in again] == [r["nrmse"] for r in rows]
    assert first.replace("done", "reused") == (out / "comparison.csv").read_text()
    # another reference: another comparison (refused without --overwrite), the runs' own scores differ
    seed = str(reference_curve(SCENE, seed=1))
    one_line_error(
        capsys,
        ["compare", SCENE, "--out", str(out), *QUICK, *GRID, "--reference", f"{SCENE}={seed}"],
        "--out",
        "--overwrite",
    )


def test_two_scene_files_of_one_name_get_folders_of_their_own(tmp_path):
    from fipyseg.compare import scene_slugs

    a, b = str(tmp_path / "a" / "silo.toml"), str(tmp_path / "b" / "silo.toml")
    assert scene_slugs((a, b, "dem-slab-funnel")) == {a: "silo", b: "silo-2", "dem-slab-funnel": "dem-slab-funnel"}
