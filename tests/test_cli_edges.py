"""The command line's edges: --version, help, a scene's values, meshes of scenes, progress lines, closing lines."""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tomllib
from importlib.metadata import version

import pytest
from cli_errors import one_line_error as _one_line_error

from fipyseg import cli
from fipyseg.cli import discharge_line, main
from fipyseg.geometry.presets import preset_info
from fipyseg.scene import dump_toml, load_scene, validate_scene

DISCHARGE = "short-funnel-r4.3-w0.20"
COLUMN = ["sheared-column", "--resolution", "coarse", "--set", "geometry.cells_high=40"]


def test_version_prints_the_package_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out == f"fipyseg {version('fipyseg')}\n"


def _help(capsys, argv) -> str:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 0
    return " ".join(capsys.readouterr().out.split())  # argparse wraps lines


def test_run_help_describes_out_and_the_default_resolution(capsys):
    text = _help(capsys, ["run", "--help"])
    assert "--out DIR a new folder for the results (never the current folder)" in text
    assert "--resolution {coarse,default,fine} cell size x2, x1 or x0.5" in text and "(default 'default'" in text
    assert "fipyseg scenes SCENE" in text
    assert "(default 'coarse'" in _help(capsys, ["calibrate", "--help"])


def test_every_option_of_every_command_has_help_text():
    parser = cli._parser()
    for name, command in [("fipyseg", parser), *parser.commands.items()]:
        for action in command._actions:
            if isinstance(action, argparse._SubParsersAction):
                continue
            if action.option_strings or name in ("run", "mesh", "scenes"):  # options, and these commands' SCENE
                assert action.help, f"{name} {action.option_strings or action.dest} has no help text"


def test_scenes_scene_prints_the_resolved_scene_as_toml_that_validates(capsys):
    argv = ["scenes", DISCHARGE, "--resolution", "coarse", "--set", "mixture.omega0=0.3"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert text.startswith(f"# the scene {DISCHARGE} with every default resolved (resolution coarse)")
    data = tomllib.loads(text)
    expected = load_scene(DISCHARGE, ["mixture.omega0=0.3"], "coarse")
    assert data == tomllib.loads(dump_toml(expected.data))
    assert data["mixture"]["omega0"] == 0.3 and data["scene"]["resolution"] == "coarse"
    assert data["geometry"]["cell_size"] == preset_info("short-funnel", "coarse").geometry.cell_size
    assert data["segregation"]["k_law_params"]["value"] < 0  # a derived value, resolved
    again = validate_scene(data)
    assert again.geometry == expected.geometry and again.data["mixture"] == expected.data["mixture"]
    # the default resolution, and bad input as for run
    assert main(["scenes", "sheared-column"]) == 0
    assert tomllib.loads(capsys.readouterr().out)["geometry"]["cells_high"] == 200
    assert "mixture.omega0" in _one_line_error(capsys, ["scenes", DISCHARGE, "--set", "mixture.omega0=2"])
    assert "need a SCENE" in _one_line_error(capsys, ["scenes", "--resolution", "fine"])


def _cells(report: str) -> int:
    return int(re.search(r"mesh: (\d+) cells", report).group(1))


def test_mesh_of_a_discharge_scene_with_set_previews_the_custom_geometry(tmp_path, capsys):
    assert main(["mesh", "short-funnel", "--out", str(tmp_path / "preset"), "--resolution", "coarse"]) == 0
    preset_cells = _cells(capsys.readouterr().out)
    out = tmp_path / "custom"
    argv = ["mesh", DISCHARGE, "--out", str(out), "--resolution", "coarse", "--set", "geometry.cell_size=0.012"]
    assert main(argv) == 0
    report = capsys.readouterr().out
    assert (out / f"{DISCHARGE}.msh").stat().st_size > 0
    assert (out / f"{DISCHARGE}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert _cells(report) < preset_cells / 2  # twice the coarse cell size: about a quarter of the cells
    # a geometry preset takes geometry values; a scene file is meshed at its recorded resolution
    argv = ["mesh", "short-funnel", "--out", str(tmp_path / "g"), "--set", "geometry.cell_size=0.012"]
    assert main(argv) == 0 and _cells(capsys.readouterr().out) == _cells(report)
    argv = ["mesh", "short-funnel", "--out", str(tmp_path / "x"), "--set", "mixture.omega0=0.3"]
    assert "geometry.* values only" in _one_line_error(capsys, argv)
    assert "unknown geometry or scene" in _one_line_error(capsys, ["mesh", "nothing", "--out", str(tmp_path / "x")])
    assert not (tmp_path / "x").exists()


def test_mesh_of_a_scene_file_keeps_its_recorded_resolution(tmp_path, capsys):
    path = tmp_path / "column.toml"
    path.write_text(dump_toml(load_scene("sheared-column", ["geometry.cells_high=40"], "coarse").data))
    assert main(["mesh", str(path), "--out", str(tmp_path / "m")]) == 0
    assert _cells(capsys.readouterr().out) == 80 and (tmp_path / "m" / "column.msh").exists()
    argv = ["mesh", str(path), "--out", str(tmp_path / "n"), "--resolution", "fine"]
    assert "scene.resolution = 'coarse'" in _one_line_error(capsys, argv)
    assert not (tmp_path / "n").exists()


def test_calibrate_keeps_a_scene_file_s_recorded_resolution(tmp_path, capsys, monkeypatch):
    path = tmp_path / "silo.toml"
    path.write_text(dump_toml(load_scene(DISCHARGE).data))  # made at the default resolution
    ref = tmp_path / "ref.csv"
    ref.write_text("mass_discharged,normalized_fines\n0.25,1.0\n0.75,1.0\n")
    seen = {}

    def fake_calibrate(cases, out, **kwargs):
        seen.update({c.name: c.resolution for c in cases})
        raise SystemExit(0)

    import fipyseg.calibrate

    monkeypatch.setattr(fipyseg.calibrate, "calibrate", fake_calibrate)
    argv = ["calibrate", "--case", f"{path}={ref}", "--case", f"{DISCHARGE}={ref}", "--out", str(tmp_path / "c")]
    with pytest.raises(SystemExit):
        main(argv)
    assert seen == {"silo": "default", DISCHARGE: "coarse"}  # the file's own; calibrate's default for a preset
    monkeypatch.undo()
    argv = ["calibrate", "--case", f"{path}={ref}", "--out", str(tmp_path / "d"), "--resolution", "coarse"]
    msg = _one_line_error(capsys, argv)
    assert "--resolution" in msg and "'default'" in msg
    assert not (tmp_path / "d").exists()


_LINE = re.compile(r"^sheared-column: t = \S+ / \S+ s; step \d+, dt \S+ s; elapsed \d+:\d\d:\d\d, (ETA \S+|finished)$")


def test_progress_off_a_terminal_is_plain_lines_on_standard_error(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "fipyseg", "run", *COLUMN, "--out", str(tmp_path / "col")],
        capture_output=True,  # standard error to a pipe, not a terminal
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.splitlines()
    assert lines and all(_LINE.match(line) for line in lines), proc.stderr
    steps = json.loads((tmp_path / "col" / "summary.json").read_text())["steps"]
    assert lines[-1].endswith("finished") and f"step {steps}," in lines[-1]
    assert "Traceback" not in proc.stderr and "\x1b[" not in proc.stderr  # no bar, no terminal codes


def test_no_progress_silences_the_lines(tmp_path, capsys):
    assert main(["run", *COLUMN, "--out", str(tmp_path / "quiet"), "--no-progress"]) == 0
    assert capsys.readouterr().err == ""
    assert main(["run", *COLUMN, "--out", str(tmp_path / "loud")]) == 0
    assert _LINE.match(capsys.readouterr().err.splitlines()[-1])


def _discharge_summary(**flow) -> dict:
    outlet = {"samples": 17, "min_normalized_fines": 0.339, "max_normalized_fines": 1.904}
    outlet |= {"max_abs_deviation": 0.904, "max_deviation_at": 0.944}
    summary = {"outlet": outlet, "stagnant_fraction_25": 0.214, "stagnant_fraction_25_bin": None}
    summary |= {"stop_reason": "95% of the solids discharged", "flow_updates": 570}
    summary |= {"unconverged_flow_updates": 0, "worst_flow_residual_ratio": 0.0, "worst_flow_residual_submodel": ""}
    return summary | flow


def test_the_closing_lines_say_when_flow_updates_were_left_unconverged():
    unconverged = _discharge_summary(
        unconverged_flow_updates=412, worst_flow_residual_ratio=50.0, worst_flow_residual_submodel="granular_energy"
    )
    lines = discharge_line(unconverged).splitlines()
    assert len(lines) == 3
    assert lines[2] == "flow updates: 412 of 570 left unconverged (worst residual 50x its tolerance, granular_energy)"
    large = _discharge_summary(flow_updates=257, unconverged_flow_updates=257, worst_flow_residual_ratio=1042.7)
    text = discharge_line(large).splitlines()[2]
    assert text == "flow updates: 257 of 257 left unconverged (worst residual 1043x its tolerance)"
    # only the first update (from rest), which the worst residual leaves out
    first = discharge_line(_discharge_summary(unconverged_flow_updates=1)).splitlines()
    assert first[2] == "flow updates: 1 of 570 left unconverged (the first, which starts the flow from rest)"
    # all converged, or a summary from before the counts: nothing
    assert len(discharge_line(_discharge_summary()).splitlines()) == 2
    old = {k: v for k, v in _discharge_summary().items() if "flow" not in k}
    assert len(discharge_line(old).splitlines()) == 2


def test_a_discharge_run_ends_with_the_unconverged_line(tmp_path, capsys, monkeypatch):
    import fipyseg.runner

    summary = _discharge_summary(
        unconverged_flow_updates=3, worst_flow_residual_ratio=2.5, worst_flow_residual_submodel="navier_stokes"
    )
    summary |= {"scene": DISCHARGE, "steps": 100, "cells": 992, "runtime_s": 1.0}
    monkeypatch.setattr(fipyseg.runner, "run_scene", lambda *args, **kwargs: summary)
    assert main(["run", DISCHARGE, "--out", str(tmp_path / "d"), "--resolution", "coarse", "--no-progress"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[-2] == "flow updates: 3 of 570 left unconverged (worst residual 2.5x its tolerance, navier_stokes)"


@pytest.mark.parametrize(
    ("scene", "assignment", "words"),
    [
        ("short-funnel-r4.3-w0.20", "geometry.bin_width=1e300", ("geometry.bin_width", "(0, 1000] m")),
        ("short-funnel-r4.3-w0.20", "geometry.cell_size=2000", ("geometry.cell_size", "(0, 1000] m")),
        ("vortex", "geometry.x0=1e300", ("geometry.x0", "[-1000, 1000] m")),
        ("zalesak", "geometry.center_y=-5e3", ("geometry.center_y", "[-1000, 1000] m")),
    ],
)
def test_lengths_beyond_a_kilometre_are_refused_by_name(capsys, scene, assignment, words):
    # beyond it a silo's outline loses its digits (an outlet of 12.5 mm in a bin of 1e300 m has the bin's corners)
    _one_line_error(capsys, ["scenes", scene, "--set", assignment], *words)


@pytest.mark.parametrize("key", ["time.dt", "time.dt_min", "time.dt_max"])
def test_steps_below_a_picosecond_are_refused_by_name(capsys, key):
    # a step of 1e-300 s overflowed the transient terms' arithmetic (1/dt) in the first sweep
    _one_line_error(capsys, ["scenes", "sheared-column", "--set", f"{key}=1e-300"], key, "[1e-12, inf) s")
