"""The level-set scenes: fipyseg run zalesak|vortex --out DIR -> summary.json, phi fields and figures."""

from __future__ import annotations

import json

import meshio
import numpy as np
import pytest

from fipyseg.cli import main
from fipyseg.core.fields import FieldRegistry
from fipyseg.geometry import DiskGeometry, make_mesh
from fipyseg.observers import FieldWriter
from fipyseg.output import draw_interface, plot_cell_field
from fipyseg.physics import ConservativeLevelSet

PNG = b"\x89PNG\r\n\x1a\n"


def test_scenes_lists_the_level_set_presets(capsys):
    assert main(["scenes"]) == 0
    out = capsys.readouterr().out
    for name in ("zalesak", "vortex"):
        line = next(ln for ln in out.splitlines() if ln.strip().startswith(name))
        assert "level set" in line


#: the coarse resolution (cell size 0.04 m): the meshes' cell counts and the L1 bounds of
#: tests/physics/test_level_set.py (docs/verification.rst, Conservative level set)
COARSE = {"zalesak": {"cells": 1180, "l1": 0.0123}, "vortex": {"cells": 1476, "l1": 0.0142}}


@pytest.mark.parametrize("name", ["zalesak", "vortex"])
def test_level_set_scene_writes_summary_fields_and_figures(name, tmp_path, capsys):
    out = tmp_path / name
    assert main(["run", name, "--out", str(out), "--resolution", "coarse", "--no-progress"]) == 0
    assert "L1 shape error" in capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    for key in ("area_error", "shape_error_l1", "cells", "runtime_s", "area_error_contour", "phi_conservation_error"):
        assert key in summary, key
    assert summary["cells"] == COARSE[name]["cells"]
    assert summary["submodels"] == ["prescribed_flow", "conservative_level_set"]
    assert summary["t_end_s"] == (1.0 if name == "zalesak" else 2.0)  # one period
    assert 0.0 <= summary["area_error"] < 5e-3
    assert 0.0 < summary["shape_error_l1"] < COARSE[name]["l1"]
    assert summary["runtime_s"] > 0.0
    # fields for ParaView: phi at t = 0, the four output times, in [0, 1]
    pvd = (out / "fields" / "fields.pvd").read_text()
    assert pvd.count("<DataSet") == 5
    first = meshio.read(out / "fields" / "fields_0000.vtu")
    last = meshio.read(out / "fields" / "fields_0004.vtu")
    phi0 = np.concatenate(first.cell_data["phi"])
    phi = np.concatenate(last.cell_data["phi"])
    assert phi.size == summary["cells"] and 0.0 <= phi.min() and phi.max() <= 1.0
    assert sum(len(block.data) for block in last.cells) == summary["cells"]
    assert np.abs(phi - phi0).max() > 0.1  # the final field differs from the initial one, but not much:
    assert np.abs(phi - phi0).mean() < 0.05
    assert (out / "figures" / "interface.png").read_bytes()[:8] == PNG
    assert (out / "scene.toml").exists()


@pytest.mark.parametrize(
    ("sets", "field"),
    [
        (["domain.reinit_every=0"], "domain.reinit_every"),
        (["domain.epsilon_factor=-1"], "domain.epsilon_factor"),
        (["domain.granular_density=1450"], "domain.air_density"),
        (["domain.initial_shape=square"], "domain.initial_shape"),
        (["flow.period=0"], "flow.period"),
        (["geometry.radius=-1"], "geometry.radius"),
    ],
)
def test_bad_level_set_input_is_one_line_exit_2(sets, field, tmp_path, capsys):
    out = tmp_path / "bad"
    args = ["run", "zalesak", "--out", str(out), "--resolution", "coarse", "--no-progress"]
    for s in sets:
        args += ["--set", s]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"fipyseg: error: {field}:"), err
    assert not out.exists() and not any(tmp_path.iterdir())


# -- the interface on maps and in the fields ------------------------------------------------------------
def _disk_level_set(tmp_path):
    silo = make_mesh(DiskGeometry(cell_size=0.04), tmp_path)
    fields = FieldRegistry(silo)
    fields.provide("face_velocity", None, "test")
    ls = ConservativeLevelSet(initial_shape="disk", shape_center_x=0.5, shape_center_y=0.5, shape_radius=0.3)
    ls.setup(silo, fields, {})
    return silo, fields, ls


def test_interface_contour_lies_on_the_circle(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    silo, _, ls = _disk_level_set(tmp_path)
    fig, ax = plt.subplots()
    cs = draw_interface(ax, silo.mesh, ls.phi.value, scale=1.0)
    pts = np.vstack([p.vertices for p in cs.get_paths()])
    plt.close(fig)
    r = np.hypot(pts[:, 0] - 0.5, pts[:, 1] - 0.5)
    # within a tenth of a cell of the circle of radius 0.3 m, all the way round
    assert np.abs(r - 0.3).max() < 0.004
    angles = np.arctan2(pts[:, 1] - 0.5, pts[:, 0] - 0.5)
    assert np.histogram(angles, bins=12, range=(-np.pi, np.pi))[0].min() > 0
    # no interface where phi does not cross 0.5
    assert draw_interface(plt.gca(), silo.mesh, np.ones(silo.mesh.numberOfCells)) is None
    png = plot_cell_field(
        silo, ls.phi.value, tmp_path / "map.png", "phi", interface=ls.phi.value, reference_interface=ls.phi_initial
    )
    assert png.read_bytes()[:8] == PNG


def test_field_writer_always_writes_phi(tmp_path):
    silo, fields, ls = _disk_level_set(tmp_path)

    class _Run:
        mesh = silo
        t = 0.0

    _Run.fields = fields
    writer = FieldWriter(tmp_path / "fields", ["omega"])  # phi not listed
    writer.on_start(_Run)
    writer.on_output(_Run)
    data = meshio.read(tmp_path / "fields" / "fields_0000.vtu").cell_data
    assert set(data) == {"phi"}
    assert np.array_equal(np.concatenate(data["phi"]), ls.phi.value)  # all triangles: the cells' own order


def test_interrupted_vortex_resumes_to_the_same_result(tmp_path, monkeypatch):
    """The level-set state (phi, ledger, extremes) and the time-dependent flow survive a checkpoint."""
    from fipyseg.core.sweep import SweepManager
    from fipyseg.runner import RunInterruptedError, run_scene
    from fipyseg.scene import load_scene

    sets = ["output.checkpoint_steps=10", "output.checkpoint_seconds=0", "output.figures=false", "time.t_end=1.2"]
    reference = run_scene(load_scene("vortex", sets, "coarse"), tmp_path / "reference")
    original = SweepManager.advance_one

    def stop_at_step_47(self, dt):
        if self.step == 47:  # seven steps after the checkpoint of step 40
            raise KeyboardInterrupt
        return original(self, dt)

    monkeypatch.setattr(SweepManager, "advance_one", stop_at_step_47)
    out = tmp_path / "interrupted"
    with pytest.raises(RunInterruptedError):
        run_scene(load_scene("vortex", sets, "coarse"), out)
    monkeypatch.undo()
    assert main(["run", "--resume", str(out), "--no-progress"]) == 0
    resumed = json.loads((out / "summary.json").read_text())
    for key in ("steps", "shape_error_l1", "area_error", "phi_volume", "phi_min_run", "phi_max_run", "periods"):
        assert resumed[key] == reference[key], key
