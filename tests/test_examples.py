"""The examples run and give the answers their docstrings promise."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_sheared_column_example_converges(tmp_path):
    ex = _load("sheared_column")
    results = ex.main(["--sizes", "50", "100", "--out", str(tmp_path)])
    assert (tmp_path / "sheared_column.png").exists()
    assert results[1]["l1_half"] < results[0]["l1_half"]  # refinement helps
    assert abs(results[1]["t_complete"] / results[1]["t_exact"] - 1) < 0.15  # smeared fronts at 100 cells


def test_custom_k_law_example_registers_and_runs():
    ex = _load("custom_k_law")
    try:
        times = ex.main()
    finally:
        ex.KLaw._registry.pop("power", None)
    # (1 - omega)^2 < 1 weakens percolation: segregation takes longer
    assert times["power"] > times["constant"] > 0
    # exact: S = q t / H reaches 0.95 at 0.95 H / q; on 40 cells the smeared fronts
    # arrive late (less so on finer meshes)
    assert times["constant"] == pytest.approx(0.95 * 0.05 / (3.9 * 2.24e-3 * (1 - 0.521 / 2.24) * 10), rel=0.2)


def test_outlet_curves_example_compares_runs_sample_by_sample(tmp_path, capsys):
    import json

    ex = _load("outlet_curves")
    # b stopped after three samples, c after one (before 25 %: no stagnant share)
    curves = {"a": [1.4, 1.1, 0.8, 1.2], "b": [1.3, 1.2, 0.5], "c": [1.0]}
    for name, ys in curves.items():
        run = tmp_path / name
        run.mkdir()
        lines = ["sample,mass_discharged,fines_fraction,normalized_fines"]
        lines += [f"{i + 1},{(i + 1) / 4},{0.2 * y},{y}" for i, y in enumerate(ys)]
        (run / "outlet.csv").write_text("\n".join(lines) + "\n")
        stagnant = 0.5 if len(ys) > 1 else None  # None: a run that stopped before 25 % discharged
        summary = {"cells": 10, "fraction_discharged": len(ys) / 4, "stop_reason": "x"}
        summary["stagnant_fraction_25"] = stagnant
        (run / "summary.json").write_text(json.dumps(summary))
    out = tmp_path / "curves.png"
    rows = ex.main([f"{tmp_path / 'a'}=ref", str(tmp_path / "b"), str(tmp_path / "c"), "--out", str(out)])
    assert out.stat().st_size > 1000
    assert rows[0]["max_difference"] is None and rows[0]["label"] == "ref"
    assert rows[1]["label"] == "b" and rows[1]["compared_samples"] == 3
    assert rows[1]["max_difference"] == pytest.approx(0.3)
    np.testing.assert_allclose(rows[1]["x"], [0.125, 0.375, 0.625])  # sample midpoints
    assert rows[2]["compared_samples"] == 1 and rows[2]["max_difference"] == pytest.approx(0.4)
    assert "0.300" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="no outlet.csv"):
        ex.main([str(tmp_path), "--out", str(out)])


def test_mass_flow_lead_example_compares_runs_with_the_ideal_radial_flow(tmp_path, capsys):
    from fipyseg.scene import dump_toml, load_scene
    from fipyseg.verification import radial_lead_outlet_curve

    ex = _load("mass_flow_lead")
    silo = {"bin_width": 0.102, "hopper_half_angle": 15.0, "outlet_width": 0.025}
    scene = dump_toml(load_scene("short-mass-r4.3-w0.20", resolution="coarse").data)  # a run's scene.toml
    ends = np.arange(1, 18) / 18
    k = 3.92 * 2.24e-3 * 0.8 * (1 - 0.521 / 2.24)  # -K d_c (1 - omega0)(1 - d_f/d_c), m
    exact = radial_lead_outlet_curve(k_length=k, fill_height=0.06, **silo).normalized_fines
    for name, ys in {"ideal": exact, "flat": np.ones(17)}.items():
        run = tmp_path / name
        run.mkdir()
        (run / "scene.toml").write_text(scene)
        lines = ["sample,mass_discharged,fines_fraction,normalized_fines"]
        lines += [f"{i + 1},{e},{0.2 * y},{y}" for i, (e, y) in enumerate(zip(ends, ys, strict=True))]
        (run / "outlet.csv").write_text("\n".join(lines) + "\n")
    out = tmp_path / "lead.png"
    ideal, rows = ex.main([f"{tmp_path / 'ideal'}=a", str(tmp_path / "flat"), "--out", str(out)])
    assert out.stat().st_size > 1000
    assert ideal.radial_samples == 10
    assert rows[0]["radial_difference"] < 1e-6  # the csv holds the model's own samples
    assert rows[1]["radial_difference"] == pytest.approx(ideal.normalized_fines[0] - 1.0, rel=1e-5)
    assert rows[1]["deviation_after_first"] == 0.0
    assert "10 samples from the radial field" in capsys.readouterr().out
