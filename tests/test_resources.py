"""Resources and degenerate scenes: the cell and memory estimates, the [limits] refusals, Ctrl-C during
meshing, and scenes that make no sense (one line, exit code 2, nothing written) or are odd (a warning)."""

from __future__ import annotations

import copy
import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import fipyseg.runner  # noqa: F401 - imported here, so the timed refusals below do not pay for the imports
from fipyseg import resources
from fipyseg.cli import main
from fipyseg.errors import SceneError
from fipyseg.geometry import (
    DiskGeometry,
    RectangleGeometry,
    estimate_cells,
    make_mesh,
    preset_geometry,
)
from fipyseg.scene import SCENE_PRESETS, load_scene, validate_scene

DISCHARGE = "short-funnel-r4.3-w0.20"

#: the estimate is within this factor of gmsh's cell count (a margin over its error on these cases)
CELL_FACTOR = 1.10


def _mesh_cases() -> list[tuple[str, object]]:
    cases = []
    for name in ("short-funnel", "short-mass", "tall-funnel", "tall-mass", "hopper-sector"):
        for resolution in ("coarse", "default"):
            cases.append((f"{name}-{resolution}", preset_geometry(name, resolution)))
        cases.append((f"{name}-coarse-axi", preset_geometry(name, "coarse", axisymmetric=True)))
    for name in ("sheared-column", "cavity"):
        cases.append((f"{name}-coarse", preset_geometry(name, "coarse")))
    funnel = preset_geometry("short-funnel", "coarse")
    mass_axi = preset_geometry("short-mass", "coarse", axisymmetric=True)
    cases += [
        ("funnel-wall-refined", dataclasses.replace(funnel, wall_refinement=0.3)),
        ("funnel-outlet-refined", dataclasses.replace(funnel, outlet_refinement=0.1)),
        ("funnel-flat-bottom", dataclasses.replace(funnel, hopper_half_angle=90.0)),
        ("mass-axi-wall-refined", dataclasses.replace(mass_axi, wall_refinement=0.5)),
        ("rectangle", RectangleGeometry(cell_size=0.04)),
        ("disk", DiskGeometry(cell_size=0.04)),
    ]
    return cases


MESH_CASES = _mesh_cases()


@pytest.mark.parametrize("name,geometry", MESH_CASES, ids=[c[0] for c in MESH_CASES])
def test_cell_estimate_matches_the_real_mesh(tmp_path, name, geometry):
    cells = make_mesh(geometry, tmp_path).mesh.numberOfCells
    estimate = estimate_cells(geometry)
    assert 1 / CELL_FACTOR <= estimate / cells <= CELL_FACTOR, (name, estimate, cells)


def test_cell_estimate_of_quads(tmp_path):
    geometry = preset_geometry("short-funnel", "coarse")
    cells = make_mesh(geometry, tmp_path, element="quad").mesh.numberOfCells
    assert 1 / CELL_FACTOR <= estimate_cells(geometry, "quad") / cells <= CELL_FACTOR


def test_cell_estimate_follows_the_refinement():
    funnel = preset_geometry("short-funnel", "coarse")
    unrefined = dataclasses.replace(funnel, outlet_refinement=1.0)
    base = estimate_cells(unrefined)
    # finer outlet and wall cells add cells; the ramps are what the estimate integrates
    assert estimate_cells(funnel) > base
    assert estimate_cells(dataclasses.replace(funnel, outlet_refinement=1e-3)) > 10 * estimate_cells(funnel)
    assert estimate_cells(dataclasses.replace(funnel, wall_refinement=1e-3)) > 10 * base
    # a quarter of the cell size is 16 times the cells, to within the boundary's share
    assert estimate_cells(unrefined.with_cell_size(funnel.cell_size / 4)) == pytest.approx(16 * base, rel=0.1)


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/status").is_file(), reason="reads the peak memory from /proc (Linux)")
def test_memory_estimate_bounds_a_real_run(tmp_path):
    """The peak resident memory of a short coarse discharge lies under the estimate, and not far under."""
    # VmHWM, the peak of this process's own memory map: getrusage's ru_maxrss would also carry the peak of
    # the forked test process across exec (Linux keeps the larger of the two), hundreds of MB late in a suite
    code = (
        "import sys; from fipyseg.cli import main; code = main(sys.argv[1:]); "
        "hwm = next(ln for ln in open('/proc/self/status') if ln.startswith('VmHWM:')).split()[1]; "
        "print('maxrss_kib', hwm); raise SystemExit(code)"
    )
    out = tmp_path / "run"
    argv = [DISCHARGE, "--out", str(out), "--resolution", "coarse", "--no-progress"]
    argv += ["--set", "discharge.stop_fraction=0.05"]
    done = subprocess.run([sys.executable, "-c", code, "run", *argv], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    measured = 1024 * int(next(ln for ln in done.stdout.splitlines() if ln.startswith("maxrss_kib")).split()[1])
    cells = json.loads((out / "summary.json").read_text())["cells"]
    estimate = resources.estimate_memory(cells)
    assert measured <= estimate <= 1.5 * measured, (measured, estimate, cells)


# -- the limits -------------------------------------------------------------------------------------------
def _refused(capsys, argv: list[str], field: str) -> str:
    start = time.perf_counter()
    code = main(argv)
    elapsed = time.perf_counter() - start
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith(f"fipyseg: error: {field}:"), err
    assert "Traceback" not in err
    assert elapsed < 2.0, elapsed
    return lines[0]


@pytest.mark.parametrize(
    "scene,assignment",
    [("sheared-column", "geometry.cells_high=100000000"), (DISCHARGE, "geometry.cell_size=1e-5")],
)
def test_huge_mesh_is_refused_at_once(tmp_path, capsys, scene, assignment):
    out = tmp_path / "out"
    line = _refused(capsys, ["run", scene, "--out", str(out), "--set", assignment], "limits.max_cells")
    raised = [assignment, "limits.max_cells=1000000000000", "limits.max_memory_gib=1e9"]
    estimate = estimate_cells(load_scene(scene, raised).geometry)
    assert f"{estimate:.2e} cells" in line and "--set limits.max_cells=" in line
    assert list(tmp_path.iterdir()) == []


def test_huge_mesh_preview_is_refused_at_once(tmp_path, capsys):
    argv = ["mesh", "short-funnel", "--out", str(tmp_path / "m"), "--set", "geometry.cell_size=1e-5"]
    _refused(capsys, argv, "limits.max_cells")
    assert list(tmp_path.iterdir()) == []


def test_make_mesh_refuses_before_making_anything(tmp_path):
    geometry = preset_geometry("short-funnel").with_cell_size(1e-5)
    with pytest.raises(SceneError, match="limits.max_cells"):
        make_mesh(geometry, tmp_path / "m")
    with pytest.raises(SceneError, match="limits.max_cells"):
        make_mesh(preset_geometry("short-funnel", "coarse"), tmp_path / "m", max_cells=100)
    assert list(tmp_path.iterdir()) == []


def test_memory_limit_refuses_with_the_estimate(tmp_path, capsys):
    argv = ["run", DISCHARGE, "--out", str(tmp_path / "out"), "--resolution", "coarse"]
    line = _refused(capsys, [*argv, "--set", "limits.max_memory_gib=0.1"], "limits.max_memory_gib")
    cells = estimate_cells(preset_geometry("short-funnel", "coarse"))
    need = resources.estimate_memory(cells) / 1024**2
    assert f"{need:.3g} MiB" in line and "--set limits.max_memory_gib=" in line
    assert list(tmp_path.iterdir()) == []


def test_default_memory_limit_is_what_is_available(monkeypatch):
    scene = copy.deepcopy(SCENE_PRESETS[DISCHARGE])
    scene["geometry"]["cell_size"] = 3e-4  # about 380,000 cells, 10 GiB by the estimate
    need = resources.estimate_memory(estimate_cells(validate_scene(_with_limits(scene, 1000.0)).geometry))
    monkeypatch.setattr(resources, "available_memory", lambda: int(0.5 * need))
    with pytest.raises(SceneError, match="limits.max_memory_gib: .* available now"):
        validate_scene(scene)
    monkeypatch.setattr(resources, "available_memory", lambda: int(2 * need))
    validate_scene(scene)
    monkeypatch.setattr(resources, "available_memory", lambda: None)  # cannot be told: no memory check
    validate_scene(scene)


def _with_limits(scene: dict, memory_gib: float) -> dict:
    return {**scene, "limits": {"max_memory_gib": memory_gib}}


def test_raising_the_limits_as_suggested_lets_the_scene_through():
    big = ["geometry.cell_size=1e-4"]  # about 3.4 million cells, some 90 GiB by the estimate
    with pytest.raises(SceneError, match="limits.max_cells"):
        load_scene(DISCHARGE, big)
    with pytest.raises(SceneError, match="limits.max_memory_gib"):
        load_scene(DISCHARGE, [*big, "limits.max_cells=10000000", "limits.max_memory_gib=10"])
    scene = load_scene(DISCHARGE, [*big, "limits.max_cells=10000000", "limits.max_memory_gib=1000"])
    assert scene.data["limits"] == {"max_cells": 10000000, "max_memory_gib": 1000.0}


@pytest.mark.parametrize("value", ["0", "-5", "1.5", "true", "'many'"])
def test_bad_limits_are_refused(tmp_path, capsys, value):
    argv = ["run", "sheared-column", "--out", str(tmp_path / "o"), "--set", f"limits.max_cells={value}"]
    _refused(capsys, argv, "limits.max_cells")


def test_available_memory_reads_meminfo_sysconf_and_cgroups(tmp_path, monkeypatch):
    meminfo = tmp_path / "meminfo"
    meminfo.write_text("MemTotal:       24683716 kB\nMemFree:  1000 kB\nMemAvailable:   2048 kB\n")
    monkeypatch.setattr(resources, "_MEMINFO", meminfo)
    monkeypatch.setattr(resources, "_CGROUP_FILES", ())
    assert resources.available_memory() == 2048 * 1024
    # a container's limit that leaves less wins; "max" means none
    limit, usage = tmp_path / "memory.max", tmp_path / "memory.current"
    limit.write_text("3000000\n")
    usage.write_text("1000000\n")
    monkeypatch.setattr(resources, "_CGROUP_FILES", ((limit, usage),))
    assert resources.available_memory() == 2000000
    limit.write_text("max\n")
    assert resources.available_memory() == 2048 * 1024
    # no /proc/meminfo: the free pages of sysconf
    monkeypatch.setattr(resources, "_MEMINFO", tmp_path / "missing")
    if hasattr(os, "sysconf") and "SC_AVPHYS_PAGES" in os.sysconf_names:
        assert resources.available_memory() == os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


# -- Ctrl-C while gmsh meshes -----------------------------------------------------------------------------
def _children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(entry.name))
    return out


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads the process table from /proc")
def test_ctrl_c_stops_a_long_meshing_at_once(tmp_path):
    """A silo meshed at 20 micrometres (tens of millions of cells, minutes of gmsh) with the limits raised:
    SIGINT while gmsh runs ends the run within seconds, exit code 130, one line, nothing left behind."""
    # as from a terminal: Python's own SIGINT handler, even if this test runs with SIGINT ignored
    code = (
        "import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
        "from fipyseg.cli import main; raise SystemExit(main(sys.argv[1:]))"
    )
    work = tmp_path / "work"
    work.mkdir()
    argv = ["run", DISCHARGE, "--out", str(work / "out"), "--no-progress", "--set", "geometry.cell_size=2e-5"]
    argv += ["--set", "limits.max_cells=1000000000", "--set", "limits.max_memory_gib=100000"]
    proc = subprocess.Popen([sys.executable, "-c", code, *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    mesher = None
    try:
        deadline = time.monotonic() + 120
        while not any(work.iterdir()) and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)  # the run has started: its staging folder is there
        started = time.monotonic()
        # two seconds into the run, and if gmsh works in a child process, past the child's imports
        while time.monotonic() < deadline and proc.poll() is None:
            if mesher is None:
                kids = _children(proc.pid)
                mesher = next((k for k in kids if "_child_main" in Path(f"/proc/{k}/cmdline").read_text()), None)
            if time.monotonic() - started > 2.0 and (mesher is None or _cpu_seconds(mesher) > 1.5):
                break
            time.sleep(0.05)
        assert proc.poll() is None, proc.communicate()
        sent = time.monotonic()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=10)
        elapsed = time.monotonic() - sent
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    err = err.decode()
    assert proc.returncode == 130, err
    assert elapsed < 3.0, elapsed
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert list(work.iterdir()) == []
    if mesher is not None:
        assert not Path(f"/proc/{mesher}").exists()  # killed and reaped


def test_a_mesh_from_the_child_process_is_the_same(tmp_path, monkeypatch):
    from fipyseg.geometry import builder

    geometry = preset_geometry("short-funnel", "coarse")
    here = builder.build_mesh(geometry, tmp_path / "here.msh").read_bytes()
    monkeypatch.setattr(builder, "IN_PROCESS_CELLS", 0)
    child = builder.build_mesh(geometry, tmp_path / "child.msh").read_bytes()
    assert child == here
    assert sorted(p.name for p in tmp_path.iterdir()) == ["child.msh", "here.msh"]


def test_a_failing_child_process_is_one_error(tmp_path, monkeypatch):
    from fipyseg.geometry import builder

    monkeypatch.setattr(builder, "IN_PROCESS_CELLS", 0)
    monkeypatch.setattr(builder, "_CHILD", "raise SystemExit('gmsh: no licence')")
    with pytest.raises(RuntimeError, match="gmsh failed in its child process .*no licence"):
        builder.build_mesh(preset_geometry("short-funnel", "coarse"), tmp_path / "m.msh")
    assert list(tmp_path.iterdir()) == []


# -- degenerate scenes ------------------------------------------------------------------------------------
FUNNEL = preset_geometry("short-funnel", "coarse")  # the coarse short-funnel discharges below

DEGENERATE = [
    (DISCHARGE, "domain.fill_height=0", "domain.fill_height"),
    (DISCHARGE, "domain.fill_height=-0.01", "domain.fill_height"),
    (DISCHARGE, f"domain.fill_height={FUNNEL.top_height + 0.01}", "domain.fill_height"),
    (DISCHARGE, "domain.fill_height=0.001", "domain.fill_height"),  # less than two outlet cells
    (DISCHARGE, "discharge.sample_volume=0.02", "discharge.sample_volume"),  # the fill holds 0.0094 m^2
    (DISCHARGE, "geometry.outlet_width=0.2", "geometry.outlet_width"),
    (DISCHARGE, "geometry.outlet_width=0.152", "geometry.outlet_width"),
    (DISCHARGE, "geometry.hopper_half_angle=0", "geometry.hopper_half_angle"),
    (DISCHARGE, "geometry.hopper_half_angle=90.5", "geometry.hopper_half_angle"),
    (DISCHARGE, "geometry.hopper_half_angle=-30", "geometry.hopper_half_angle"),
    (DISCHARGE, "geometry.bin_width=0", "geometry.bin_width"),
    (DISCHARGE, "geometry.cylinder_height=-0.1", "geometry.cylinder_height"),
    (DISCHARGE, "geometry.cell_size=0", "geometry.cell_size"),
    (DISCHARGE, "geometry.outlet_width=nan", "geometry.outlet_width"),
    (DISCHARGE, "mixture.d_fine=0", "mixture.d_fine"),
    ("sheared-column", "domain.fill_height=0", "domain.fill_height"),
    ("sheared-column", "domain.fill_height=0.06", "domain.fill_height"),  # the column is 0.05 m high
    ("sheared-column", "geometry.height=0", "geometry.height"),
    ("hopper-sector", "geometry.half_angle=90", "geometry.half_angle"),
]


@pytest.mark.parametrize("scene,assignment,field", DEGENERATE, ids=[f"{s}:{a}" for s, a, _ in DEGENERATE])
def test_degenerate_scene_is_refused(tmp_path, capsys, scene, assignment, field):
    argv = ["run", scene, "--out", str(tmp_path / "out"), "--resolution", "coarse", "--set", assignment]
    _refused(capsys, argv, field)
    assert list(tmp_path.iterdir()) == []


def test_a_discharge_needs_a_fill():
    data = copy.deepcopy(SCENE_PRESETS[DISCHARGE])
    del data["domain"]["fill_height"]
    with pytest.raises(SceneError, match="domain.fill_height: is required for a silo discharge"):
        validate_scene(data, "coarse")


def test_a_fill_just_above_the_hopper_is_an_ordinary_scene():
    fill = FUNNEL.hopper_height + 2 * FUNNEL.cell_size
    scene = load_scene(DISCHARGE, [f"domain.fill_height={fill}"], "coarse")
    assert scene.warnings == []


def test_odd_scenes_warn():
    scene = load_scene(DISCHARGE, ["domain.fill_height=0.03"], "coarse")  # the hopper's top is at 0.0403 m
    assert len(scene.warnings) == 1 and "inside the hopper" in scene.warnings[0]
    scene = load_scene(DISCHARGE, ["discharge.sample_volume=0.005", "discharge.stop_fraction=0.5"], "coarse")
    assert len(scene.warnings) == 1 and "discharge.sample_volume" in scene.warnings[0]


@pytest.mark.parametrize("resolution", ["coarse", "default", "fine"])
def test_every_preset_passes_without_warnings(monkeypatch, resolution):
    monkeypatch.setattr(resources, "available_memory", lambda: None)  # the fills are checked here, not the memory
    for name in SCENE_PRESETS:
        assert load_scene(name, [], resolution).warnings == [], name


def test_a_warning_is_printed_and_kept_in_the_summary(tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["run", DISCHARGE, "--out", str(out), "--resolution", "coarse", "--no-progress"]
    argv += ["--set", "domain.fill_height=0.03", "--set", "discharge.stop_fraction=0.1", "--set", "output.fields=false"]
    assert main(argv) == 0
    err = capsys.readouterr().err
    warning = next(ln for ln in err.splitlines() if ln.startswith("fipyseg: warning:"))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["warnings"] == [warning.removeprefix("fipyseg: warning: ")]
    assert "inside the hopper" in warning
