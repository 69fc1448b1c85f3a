"""Plugins: a user's classes from a file, a scene's [plugins] table or an entry point, picked by name.

Each command runs in its own interpreter (a plugin's classes register for the
life of the process), with the roles' names kept apart.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from fipyseg.cli import main

PLUGIN = textwrap.dedent(
    '''
    import numpy as np
    from fipyseg import KLaw, Param, Rheology


    class HalfKLaw(KLaw, name="{name}"):
        """Half the paper's K at omega0 = 0.2 (a test plugin)."""

        params = {{"k0": Param(-1.96, float, -1e3, 0.0, doc="K (-)")}}

        def raw(self, omega):
            return np.full_like(omega, self.k0)


    class StiffRheology(Rheology, name="{name}_rheology"):
        """A constant granular viscosity (a test plugin)."""

        params = {{"value": Param(1e5, float, 0.0, None, open_low=True, unit="Pa s")}}

        def granular_viscosity(self, theta=None):
            return np.full(self.n_cells, self.p["value"]), np.zeros(self.n_cells)
    '''
)
#: a short sheared column
SHORT = ["--set", "geometry.cells_high=20", "--set", "time.t_end=0.2", "--set", "output.figures=false"]


def fipyseg(*args: str, cwd: Path, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    """``fipyseg ARGS`` in a fresh interpreter."""
    full_env = {**os.environ, "OMP_NUM_THREADS": "1", **(env or {})}
    return subprocess.run(
        [sys.executable, "-m", "fipyseg", *args], cwd=cwd, env=full_env, capture_output=True, text=True, timeout=300
    )


def write_plugin(folder: Path, name: str) -> Path:
    path = folder / f"{name}.py"
    path.write_text(PLUGIN.format(name=name), encoding="utf-8")
    return path


def test_a_plugin_file_is_picked_by_name_and_recorded_in_the_scene(tmp_path):
    plugin = write_plugin(tmp_path, "half_k")
    out = tmp_path / "run"
    done = fipyseg(
        "run",
        "sheared-column",
        "--plugin",
        "half_k.py",
        "--set",
        "segregation.k_law=half_k",
        *SHORT,
        "--out",
        str(out),
        "--no-progress",
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stderr
    scene = (out / "scene.toml").read_text(encoding="utf-8")
    assert str(plugin.resolve()) in scene and 'k_law = "half_k"' in scene
    # its scene.toml re-runs from anywhere: the plugin is loaded from the recorded path
    again = fipyseg("run", str(out / "scene.toml"), "--out", str(tmp_path / "again"), "--no-progress", cwd=Path("/"))
    assert again.returncode == 0, again.stderr
    assert (out / "profiles.csv").read_bytes() == (tmp_path / "again" / "profiles.csv").read_bytes()


def test_without_the_plugin_its_name_is_refused(tmp_path):
    refused = fipyseg("run", "sheared-column", "--set", "segregation.k_law=half_k", "--out", "run", cwd=tmp_path)
    assert refused.returncode == 2
    assert refused.stderr.strip().splitlines() == [
        "fipyseg: error: segregation.k_law: unknown K law 'half_k' (allowed: constant, inverse, inverse_square, linear)"
    ]
    assert not (tmp_path / "run").exists()


def test_a_scene_files_plugins_table_is_relative_to_the_file(tmp_path):
    (tmp_path / "models").mkdir()
    write_plugin(tmp_path / "models", "table_k")
    scene = tmp_path / "models" / "scene.toml"
    scene.write_text(
        '[plugins]\nload = ["table_k.py"]\n'
        '[geometry]\nkind = "column"\nheight = 0.05\nwidth = 0.0025\ncells_high = 20\ncells_wide = 2\n'
        '[segregation]\nk_law = "table_k"\n[rheology]\nmodel = "table_k_rheology"\n',
        encoding="utf-8",
    )
    shown = fipyseg("scenes", str(scene), cwd=tmp_path)
    assert shown.returncode == 0, shown.stderr
    assert str((tmp_path / "models" / "table_k.py").resolve()) in shown.stdout
    assert 'model = "table_k_rheology"' in shown.stdout
    # the same file named again on the command line is loaded once
    twice = fipyseg("scenes", str(scene), "--plugin", "models/table_k.py", cwd=tmp_path)
    assert twice.returncode == 0, twice.stderr


def test_an_installed_entry_point_is_loaded(tmp_path):
    site = tmp_path / "site"
    (site / "entry_k_pkg").mkdir(parents=True)
    (site / "entry_k_pkg" / "__init__.py").write_text(PLUGIN.format(name="entry_k"), encoding="utf-8")
    info = site / "entry_k_pkg-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: entry-k-pkg\nVersion: 0.1\n", encoding="utf-8")
    (info / "entry_points.txt").write_text("[fipyseg.plugins]\nentry_k = entry_k_pkg\n", encoding="utf-8")
    env = {"PYTHONPATH": os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")])}
    shown = fipyseg("scenes", "sheared-column", "--set", "segregation.k_law=entry_k", cwd=tmp_path, env=env)
    assert shown.returncode == 0, shown.stderr
    assert 'k_law = "entry_k"' in shown.stdout


def test_a_broken_plugin_is_one_line_and_exit_2(tmp_path):
    (tmp_path / "broken.py").write_text("raise RuntimeError('the plugin\\nis broken')\n", encoding="utf-8")
    done = fipyseg("run", "sheared-column", "--plugin", "broken.py", "--out", "run", cwd=tmp_path)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        "fipyseg: error: --plugin: cannot load plugin 'broken.py': RuntimeError: the plugin is broken"
    ]
    assert not (tmp_path / "run").exists()
    missing = fipyseg("scenes", "sheared-column", "--plugin", "nowhere.py", cwd=tmp_path)
    assert missing.returncode == 2 and "does not exist" in missing.stderr


@pytest.mark.parametrize(
    ("assignment", "message"),
    [
        ("rheology.model=navier_stokes", "rheology.model: unknown rheology 'navier_stokes' (allowed: artoni, "),
        ("flow.model=artoni", "flow.model: unknown flow model 'artoni' (allowed: lid_driven_cavity, navier_stokes, "),
        ("domain.model=granular_energy", "domain.model: unknown domain model 'granular_energy' (allowed: "),
        ("segregation.model=fixed_domain", "segregation.model: unknown transport model 'fixed_domain' (allowed: "),
    ],
)
def test_a_scene_slot_takes_only_its_roles_names(tmp_path, capsys, assignment, message):
    assert main(["scenes", "short-funnel-r4.3-w0.20", "--set", assignment]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"fipyseg: error: {message}")
    allowed = err.split("(allowed: ")[1]
    section = assignment.split(".")[0]
    others = {"rheology": "navier_stokes", "flow": "artoni", "domain": "granular_energy", "segregation": "fixed_domain"}
    assert others[section] not in allowed


def test_the_extension_api_is_importable_from_the_top_package():
    import importlib

    import fipyseg

    homes = {
        "KLaw": "fipyseg.physics",
        "PercolationModel": "fipyseg.physics",
        "DiffusionModel": "fipyseg.physics",
        "Rheology": "fipyseg.physics",
        "Submodel": "fipyseg.core.submodel",
        "FlowModel": "fipyseg.core.submodel",
        "Param": "fipyseg.core.registry",
        "Observer": "fipyseg.core.observers",
    }
    for name, module in homes.items():
        assert getattr(fipyseg, name) is getattr(importlib.import_module(module), name)
        assert name in fipyseg.__all__
    with pytest.raises(AttributeError, match="no attribute 'Nothing'"):
        fipyseg.Nothing  # noqa: B018


def test_the_example_plugin_gives_a_k_law_and_a_percolation_model(tmp_path):
    example = Path(__file__).resolve().parents[1] / "examples" / "plugins" / "my_models.py"
    for assignment in ("segregation.k_law=saturating_k", "segregation.percolation=fan_squared"):
        shown = fipyseg("scenes", "sheared-column", "--plugin", str(example), "--set", assignment, cwd=tmp_path)
        assert shown.returncode == 0, shown.stderr
        assert assignment.split("=")[1] in shown.stdout


CASE_PLUGIN = textwrap.dedent(
    '''
    import copy

    from fipyseg import Case, Observer


    class StepCount(Observer):
        def on_start(self, run):
            self.steps = 0

        def on_step(self, run):
            self.steps += 1


    class CountedColumn(Case, name="counted_column"):
        """The sheared column under another name, counting its steps into steps.txt (a test plugin)."""

        @classmethod
        def applies(cls, scene):
            return scene.name == "counted-column"

        @classmethod
        def presets(cls):
            from fipyseg.cases.column import ShearedColumn

            data = copy.deepcopy(ShearedColumn.presets()["sheared-column"])
            data["scene"] = {"name": "counted-column", "description": "the sheared column, its steps counted"}
            data["geometry"] = {"kind": "column", "height": 0.05, "width": 0.0025, "cells_high": 20, "cells_wide": 2}
            return {"counted-column": data}

        def observers(self, submodels, species):
            return {"count": StepCount()}

        def results(self, run, stage, figures):
            (stage / "steps.txt").write_text(str(run.observers["count"].steps))
            return {"counted_steps": run.observers["count"].steps}
    '''
)


def test_a_plugin_case_adds_a_preset_its_observers_and_its_results(tmp_path):
    (tmp_path / "counted.py").write_text(CASE_PLUGIN, encoding="utf-8")
    out = tmp_path / "run"
    done = fipyseg(
        "run",
        "counted-column",
        "--plugin",
        "counted.py",
        "--set",
        "output.figures=false",
        "--out",
        str(out),
        "--no-progress",
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stderr
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["counted_steps"] == summary["steps"] == int((out / "steps.txt").read_text())
    assert "segregation_time_exact_s" in summary  # and it is still a sheared column
    listed = fipyseg("scenes", cwd=tmp_path)
    assert "counted-column" not in listed.stdout  # without the plugin, no such preset
    refused = fipyseg("run", "counted-column", "--out", "again", cwd=tmp_path)
    assert refused.returncode == 2 and "unknown preset 'counted-column'" in refused.stderr
