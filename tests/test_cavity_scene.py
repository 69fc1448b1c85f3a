"""The cavity scene contract: fipyseg run cavity --out DIR --set flow.reynolds=RE -> centerlines.csv."""

from __future__ import annotations

import csv
import json

import numpy as np

from fipyseg.cli import main


def _rows(path):
    with open(path) as fh:
        return list(csv.DictReader(fh))


def test_cavity_re100_centerlines_against_ghia(tmp_path):
    errors = {}
    for resolution in ("coarse", "default"):  # 32 x 32 and 64 x 64 cells
        out = tmp_path / resolution
        assert main(["run", "cavity", "--out", str(out), "--resolution", resolution, "--no-progress"]) == 0
        rows = _rows(out / "centerlines.csv")
        assert list(rows[0]) == ["line", "x", "y", "u", "v"]
        vertical = [r for r in rows if r["line"] == "vertical"]
        horizontal = [r for r in rows if r["line"] == "horizontal"]
        assert len(vertical) >= 50 and len(horizontal) >= 50
        assert all(float(r["x"]) == 0.5 for r in vertical) and all(float(r["y"]) == 0.5 for r in horizontal)
        assert float(vertical[-1]["u"]) == 1.0 and float(vertical[0]["u"]) == 0.0  # lid units
        summary = json.loads((out / "summary.json").read_text())
        errors[resolution] = summary["ghia_rms_u"]
        assert summary["flow_divergence_relative"] < 1e-12
    # the issue asks < 0.01 and a decrease under refinement
    assert errors["default"] < 0.01
    assert errors["default"] < errors["coarse"]


def test_cavity_reynolds_is_set_from_the_command_line(tmp_path):
    out = tmp_path / "re400"
    assert (
        main(
            [
                "run",
                "cavity",
                "--out",
                str(out),
                "--resolution",
                "coarse",
                "--set",
                "flow.reynolds=400",
                "--no-progress",
            ]
        )
        == 0
    )
    summary = json.loads((out / "summary.json").read_text())
    assert summary["reynolds"] == 400.0 and "ghia_rms_u" not in summary
    vertical = [r for r in _rows(out / "centerlines.csv") if r["line"] == "vertical"]
    u = np.array([float(r["u"]) for r in vertical])
    # stronger backflow below the centre than at Re = 100 (minimum -0.21, Ghia et al.)
    assert u.min() < -0.25
