"""``fipyseg convergence`` and the analysis it rests on (observed order, Richardson, GCI)."""

import csv
import json
import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fipyseg import cli
from fipyseg.analysis.convergence import (
    FS_THREE_LEVELS,
    FS_TWO_LEVELS,
    column_l1_error,
    error_vs_wall,
    gci,
    observed_order,
    read_level,
    richardson,
    uncertainty,
)
from fipyseg.outdir import write_marker
from fipyseg.verification import gray_thornton_fronts

FIPYSEG = str(Path(sys.executable).parent / "fipyseg")


# -- the formulas, on sequences with a known answer ----------------------------------------
@pytest.mark.parametrize("p", [0.5, 1.0, 2.0, 3.3])
@pytest.mark.parametrize("c", [0.7, -2.0])
def test_power_law_gives_its_order_limit_and_band(p, c):
    """f(h) = f0 + C h^p: the order is p, Richardson gives f0, the band is Fs times the finest error."""
    f0, h = 1.25, np.array([0.2, 0.1, 0.05, 0.025])
    f = f0 + c * h**p
    est = observed_order(f[-3], f[-2], f[-1], r21=2.0)
    assert est.value == pytest.approx(p, rel=1e-9) and est.reason == ""
    assert 0 < est.convergence_ratio < 1
    assert richardson(f[-1], f[-2], 2.0, p) == pytest.approx(f0, rel=1e-12)
    # (f2 - f1) / (r^p - 1) is exactly f1 - f0 for a power law
    assert gci(f[-1], f[-2], 2.0, p, relative=False) == pytest.approx(FS_THREE_LEVELS * abs(c) * h[-1] ** p)
    assert gci(f[-1], f[-2], 2.0, p) == pytest.approx(FS_THREE_LEVELS * abs(c) * h[-1] ** p / abs(f[-1]))
    out = uncertainty(list(f), [2.0, 2.0, 2.0])
    assert out["orders_by_triple"] == pytest.approx([p, p])
    assert out["richardson"] == pytest.approx(f0, rel=1e-12)
    assert out["gci_band"] == pytest.approx(FS_THREE_LEVELS * abs(c) * h[-1] ** p)
    # each level's error against the extrapolated value is C h^p
    levels = [_Level({"q": v}, wall) for v, wall in zip(f, [1.0, 3.0, 9.0, 27.0], strict=True)]
    rows = error_vs_wall(levels, ["q"], {"q": out["richardson"]})
    assert [r["error"] for r in rows] == pytest.approx(list(abs(c) * h**p), rel=1e-9)
    assert [r["wall_s"] for r in rows] == [1.0, 3.0, 9.0, 27.0]


def test_unequal_refinement_ratios_are_solved_for():
    """Celik's fixed point recovers p when r21 != r32 (an unstructured mesh that did not grow evenly)."""
    h = np.array([0.3, 0.17, 0.1])
    for p in (0.8, 1.0, 1.9):
        f = 4.0 - 1.5 * h**p
        est = observed_order(f[0], f[1], f[2], r21=h[1] / h[2], r32=h[0] / h[1])
        assert est.value == pytest.approx(p, rel=1e-8)
        assert richardson(f[2], f[1], h[1] / h[2], est.value) == pytest.approx(4.0, rel=1e-10)


@pytest.mark.parametrize(
    "values, words",
    [
        ((1.0, 0.9, 0.95), "oscillatory"),
        ((1.0, 1.1, 1.3), "divergent"),
        ((1.0, 1.0, 1.5), "divergent"),
        ((2.0, 2.0, 2.0), "agree"),
        ((1.0, None, 0.9), "not measured"),
        ((1.0, float("nan"), 0.9), "not measured"),
    ],
)
def test_sequences_without_an_order(values, words):
    est = observed_order(*values, r21=2.0)
    assert est.value is None and words in est.reason


def test_differences_within_the_file_precision_are_not_an_order():
    # outlet.csv holds 6 decimals: a change of 1e-7 is not resolved
    assert observed_order(1.2, 1.1, 1.1 - 1e-7, 2.0, atol=1e-6).value is None
    assert observed_order(1.2, 1.1, 1.1 - 1e-7, 2.0).value == pytest.approx(math.log2(0.1 / 1e-7), rel=1e-6)


def test_band_of_oscillatory_and_divergent_quantities():
    osc = uncertainty([1.0, 0.9, 0.95], [2.0, 2.0], formal_order=1.0)
    assert osc["observed_order"]["value"] is None and osc["richardson"] is None
    # Roache's Fs = 3 with the formal order: 3 |f2 - f1| / (2 - 1)
    assert osc["gci_band"] == pytest.approx(FS_TWO_LEVELS * 0.05) and "formal order" in osc["gci_basis"]
    div = uncertainty([1.0, 1.1, 1.3], [2.0, 2.0], formal_order=1.0)
    assert div["gci"] is None and div["gci_band"] is None


class _Level:
    """Just what error_vs_wall reads of a level."""

    def __init__(self, quantities, wall):
        self.quantities, self.summary, self.cells = quantities, {"runtime_s": wall}, 1


# -- reading result files ------------------------------------------------------------------
def _column_files(tmp_path, offset):
    """A column's result files whose profiles are the exact cell averages plus ``offset``."""
    height, omega0, t_seg, n = 0.05, 0.2, 0.8, 50
    q = height / t_seg
    faces = np.linspace(0.0, height, n + 1)
    z = 0.5 * (faces[1:] + faces[:-1])
    lines = ["t,z,omega"]
    for t in (0.0, 0.2, 0.5, 1.0):
        lo, up = gray_thornton_fronts(t, height, q, omega0)
        inventory = np.minimum(faces, lo) + omega0 * np.clip(faces - lo, 0.0, up - lo)
        exact = np.diff(inventory) / np.diff(faces) + (offset if t > 0 else 0.0)
        lines += [f"{t},{float(zi)!r},{float(wi)!r}" for zi, wi in zip(z, exact, strict=True)]
    (tmp_path / "profiles.csv").write_text("\n".join(lines) + "\n")
    scene = {
        "geometry": {"kind": "column", "height": height, "cells_high": n, "cells_wide": 2},
        "mixture": {"omega0": omega0},
        "segregation": {"k_law": "constant", "diffusion": "none"},
    }
    return scene, {"segregation_time_exact_s": t_seg}


def test_column_l1_error_against_the_exact_solution(tmp_path):
    scene, summary = _column_files(tmp_path, 0.0)
    assert column_l1_error(tmp_path / "profiles.csv", scene, summary) == pytest.approx(0.0, abs=1e-12)
    scene, summary = _column_files(tmp_path, 0.01)
    assert column_l1_error(tmp_path / "profiles.csv", scene, summary) == pytest.approx(0.01, rel=1e-9)
    scene["segregation"]["diffusion"] = "constant"  # no exact shock solution with diffusion
    assert column_l1_error(tmp_path / "profiles.csv", scene, summary) is None


def test_a_partial_last_outlet_sample_is_left_out(tmp_path):
    (tmp_path / "summary.json").write_text(json.dumps({"cells": 10, "steps": 5, "fraction_discharged": 0.21}))
    (tmp_path / "scene.toml").write_text('[geometry]\nkind = "silo"\n')
    (tmp_path / "outlet.csv").write_text(
        "sample,mass_discharged,fines_fraction,normalized_fines\n1,0.1,0.3,1.5\n2,0.2,0.24,1.2\n3,0.21,0.2,1.0\n"
    )
    level = read_level(tmp_path)
    assert level.kind == "discharge" and [k for k in level.quantities if k[1:].isdigit()] == ["s1", "s2"]
    assert level.samples == [(0.05, 1.5), (pytest.approx(0.15), 1.2)]


# -- the command: bad input ----------------------------------------------------------------
@pytest.mark.parametrize(
    "argv, option",
    [
        (["sheared-column", "--levels", "2"], "--levels"),
        (["cavity", "--vary", "time"], "--vary"),
        (["sheared-column", "--vary", "coupling"], "--vary"),
        (["sheared-column", "--ratio", "1.2"], "--ratio"),
        (["sheared-column", "--vary", "time", "--ratio", "2"], "--ratio"),
        (["sheared-column", "--jobs", "0"], "--jobs"),
        # the finest of 3 levels has 800 cells
        (["sheared-column", "--resolution", "coarse", "--levels", "3", "--set", "limits.max_cells=500"], "--levels"),
        (["sheared-column", "--set", "mixture.omega0=2"], "mixture.omega0"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_no_folder(tmp_path, capsys, argv, option):
    out = tmp_path / "study"
    assert cli.main(["convergence", *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and option in err
    assert not out.exists()


def test_bad_vary_value(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["convergence", "sheared-column", "--vary", "space", "--out", str(tmp_path / "s")])
    assert exc.value.code == 2 and "--vary" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


def test_output_folders_that_are_refused(tmp_path, capsys, monkeypatch):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    for extra in ([], ["--overwrite"]):
        assert cli.main(["convergence", "sheared-column", "--out", str(mine), *extra]) == 2
        assert "not written by fipyseg" in capsys.readouterr().err or not extra
    assert (mine / "notes.txt").read_text() == "keep me"
    other = tmp_path / "other"
    other.mkdir()
    write_marker(other, "convergence")
    settings = {"scene": "sheared-column", "vary": "time", "levels": 3, "resolution": None}
    (other / "study.json").write_text(json.dumps({"settings": {**settings, "assignments": [], "ratio": 2.0}}))
    assert cli.main(["convergence", "sheared-column", "--out", str(other)]) == 2
    err = capsys.readouterr().err
    assert "other settings" in err and "vary 'time'" in err and "--overwrite" in err
    monkeypatch.chdir(tmp_path)
    assert cli.main(["convergence", "sheared-column", "--out", "."]) == 2
    assert "current folder" in capsys.readouterr().err


@pytest.mark.slow
def test_failed_levels_are_recorded_and_other_settings_need_overwrite(tmp_path, capsys):
    """Levels whose first step cannot converge: rows that say so, exit 1; then the folder's settings rule."""
    out = tmp_path / "study"
    broken = ["--set", "geometry.cells_high=20", "--set", "time.adaptive=false", "--set", "time.max_sweeps=1"]
    argv = ["convergence", "sheared-column", "--out", str(out), "--vary", "time", "--jobs", "1", "--no-progress"]
    assert cli.main([*argv, *broken]) == 1
    captured = capsys.readouterr()
    assert "3 of 3 levels failed" in captured.err and "did not converge" in captured.err
    rows = _rows(out / "convergence.csv")
    assert [r["level"] for r in rows] == ["0", "1", "2"]
    assert all(r["stop_reason"].startswith("failed: ") and r["cells"] == "" for r in rows)
    result = json.loads((out / "convergence.json").read_text())
    assert [lv["status"] for lv in result["levels"]] == ["failed"] * 3
    assert result["observed_order"]["overall"]["value"] is None
    assert not (out / "error_vs_time.png").exists() and "error_vs_time.png" in result["figures_not_written"]
    assert "error_vs_time.png" not in captured.out
    # other settings: refused without --overwrite, the study left as it was
    assert cli.main([*argv, *broken, "--levels", "4"]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert json.loads((out / "study.json").read_text())["settings"]["levels"] == 3
    assert cli.main([*argv, *broken, "--levels", "4", "--overwrite"]) == 1
    assert json.loads((out / "study.json").read_text())["settings"]["levels"] == 4
    assert len(_rows(out / "convergence.csv")) == 4


# -- the command on cases ------------------------------------------------------------------
def _run(args, cwd):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    start = time.perf_counter()
    proc = subprocess.run([FIPYSEG, "convergence", *args], cwd=cwd, env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return time.perf_counter() - start, proc


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.slow
def test_sheared_column_mesh_study_has_first_order(tmp_path):
    """Three column meshes (100, 200, 400 cells high): the L1 error against the exact solution is first order.

    A conservative monotone scheme smears a compressive (Lax) shock over a
    bounded number of cells, and the time step follows the cell size (CFL
    0.5), so the L1 error is proportional to h: order 1 in the limit. The
    two-level orders against the exact solution must lie in [0.8, 1.2]: wide
    enough for coarse meshes not yet in the asymptotic range, narrow enough
    to exclude the order 1/2 of a smeared contact discontinuity (a linear
    front, whose numerical width grows like sqrt(h t)) and the order 2 of a
    smooth solution. The three-level order of the error itself differences
    two such estimates and gets a wider range, [0.6, 1.4].
    """
    args = ["sheared-column", "--out", "study", "--resolution", "coarse", "--levels", "3", "--jobs", "2"]
    first_s, proc = _run([*args, "--no-progress"], tmp_path)
    out = tmp_path / "study"
    for name in ("convergence.csv", "convergence.json", "error_vs_time.png", "study.json", ".fipyseg"):
        assert (out / name).is_file(), name
    assert not (out / "outlet_uncertainty.png").exists()
    rows = _rows(out / "convergence.csv")
    assert list(rows[0]) == [
        "level", "cells", "h", "steps", "flow_updates", "wall_s", "stop_reason", "segregation_time_s", "l1_error"
    ]  # fmt: skip
    assert [int(r["cells"]) for r in rows] == [200, 400, 800]
    assert [float(r["h"]) for r in rows] == pytest.approx([5e-4, 2.5e-4, 1.25e-4])
    result = json.loads((out / "convergence.json").read_text())
    assert [lv["status"] for lv in result["levels"]] == ["done"] * 3
    assert result["refinement_ratios"] == pytest.approx([2.0, 2.0])
    against_exact = result["order_against_exact"]
    assert len(against_exact) == 2 and all(0.8 <= p <= 1.2 for p in against_exact), against_exact
    overall = result["observed_order"]["overall"]["value"]
    assert 0.6 <= overall <= 1.4
    errors = [r["error"] for r in result["error_vs_wall"]]
    assert errors == [float(r["l1_error"]) for r in result["levels"]] and errors == sorted(errors, reverse=True)
    assert "figures_not_written" in result and "outlet_uncertainty.png" in result["figures_not_written"]
    assert "observed order (l1_error)" in proc.stdout

    # the same command again: every level reused, the same rows
    again_s, proc = _run([*args, "--no-progress"], tmp_path)
    assert proc.stdout.count("(reused)") == 3
    assert again_s < 0.5 * first_s, (again_s, first_s)
    assert _rows(out / "convergence.csv") == rows

    # a study that lost a level (as if interrupted) runs that level only, to the same numbers
    shutil.rmtree(out / "levels" / "level_0")
    _, proc = _run(args, tmp_path)  # with the progress lines of a pipe
    assert proc.stdout.count("(reused)") == 2 and "level 0:" in proc.stdout
    assert "level_0: 200 cells" in proc.stderr
    redone = _rows(out / "convergence.csv")
    assert [{k: v for k, v in r.items() if k != "wall_s"} for r in redone] == [
        {k: v for k, v in r.items() if k != "wall_s"} for r in rows
    ]


@pytest.mark.slow
def test_discharge_time_study_writes_its_files(tmp_path):
    """A coarse funnel discharge to 20 % discharged at three time steps: the files and their sanity only."""
    args = [
        "short-funnel-r4.3-w0.20", "--out", "study", "--resolution", "coarse", "--vary", "time", "--levels", "3",
        "--set", "discharge.stop_fraction=0.2", "--set", "output.figures=false", "--jobs", "2", "--no-progress",
    ]  # fmt: skip
    _run(args, tmp_path)
    out = tmp_path / "study"
    for name in ("convergence.csv", "convergence.json", "error_vs_time.png", "outlet_uncertainty.png"):
        assert (out / name).is_file(), name
    rows = _rows(out / "convergence.csv")
    assert list(rows[0])[:10] == [
        "level", "cells", "h", "steps", "flow_updates", "wall_s", "stop_reason", "fraction_discharged",
        "stagnant_fraction_25", "discharge_time_s",
    ]  # fmt: skip
    samples = [c for c in rows[0] if c.startswith("s") and c[1:].isdigit()]
    assert samples[:3] == ["s1", "s2", "s3"]
    assert len({r["cells"] for r in rows}) == 1  # a fixed mesh
    steps = [int(r["steps"]) for r in rows]
    # every limit of the adaptive step halved: the step count about doubles
    assert all(1.5 <= b / a <= 2.5 for a, b in zip(steps, steps[1:], strict=False)), steps
    for r in rows:
        assert float(r["fraction_discharged"]) >= 0.2 and "20%" in r["stop_reason"]
        assert all(0.0 < float(r[s]) < 5.0 for s in samples if r[s])
    result = json.loads((out / "convergence.json").read_text())
    assert [lv["status"] for lv in result["levels"]] == ["done"] * 3
    assert result["levels"][1]["assignments"][0].startswith("time.cfl=")
    for s in samples:
        order = result["observed_order"][s]
        assert (order["value"] is None) == bool(order["reason"])
    assert len(result["error_vs_wall"]) == 3
