"""Output folders: a run, a mesh or a calibration never deletes or replaces what fipyseg did not write.

Each test puts a user's file beside the target and, where the target
exists, inside it; both must survive every refusal.
"""

from __future__ import annotations

import errno
import json
import os
from pathlib import Path

import pytest
from cli_errors import one_line_error as _refused

from fipyseg import outdir
from fipyseg.cli import main
from fipyseg.errors import FipysegError
from fipyseg.outdir import MARKER, is_fipyseg_folder, publish, staging_dir

FAST = ["--set", "geometry.cells_high=40", "--set", "time.t_end=0.05", "--resolution", "coarse", "--no-progress"]
MESH = ["--resolution", "coarse"]


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture
def user_tree(tmp_path, monkeypatch):
    """A working folder holding a user's files, made the current folder; HOME points at its parent."""
    work = tmp_path / "home" / "work"
    work.mkdir(parents=True)
    (work / "thesis.tex").write_text("four years")
    (work / "data").mkdir()
    (work / "data" / "measurements.csv").write_text("1,2,3\n")
    monkeypatch.chdir(work)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    return work


COMMANDS = {
    "run": lambda out, *flags: ["run", "sheared-column", "--out", out, *FAST, *flags],
    "mesh": lambda out, *flags: ["mesh", "short-mass", "--out", out, *MESH, *flags],
    "calibrate": lambda out, *flags: [
        "calibrate",
        "--case",
        "short-funnel-r4.3-w0.20=../ref.csv",
        "--out",
        out,
        "--no-progress",
        *(["--force"] if flags else []),
    ],
}


@pytest.fixture
def reference(user_tree):
    ref = user_tree.parent / "ref.csv"
    ref.write_text("mass_discharged,normalized_fines\n0.1,1.0\n0.5,1.1\n0.9,0.9\n")
    return ref


@pytest.mark.parametrize("command", list(COMMANDS))
@pytest.mark.parametrize("target", [".", "", "..", "./", "data/..", "~", "/"])
def test_the_current_folder_its_ancestors_home_and_root_are_refused(
    capsys, user_tree, reference, command, target
):
    # (FiPy's import runs `gmsh --version`, which writes its preferences into the home folder: not ours)
    before = _snapshot(user_tree)
    for flags in ((), ("--overwrite",)):
        if command == "calibrate" and flags:
            flags = ("--force",)
        _refused(capsys, COMMANDS[command](target, *flags), "--out")
    assert _snapshot(user_tree) == before
    assert not [p for p in user_tree.parent.parent.rglob("*partial*")]


@pytest.mark.parametrize("command", list(COMMANDS))
def test_overwrite_refuses_a_folder_fipyseg_did_not_write(capsys, user_tree, reference, command):
    before = _snapshot(user_tree)
    flag = "--force" if command == "calibrate" else "--overwrite"
    _refused(capsys, COMMANDS[command]("data", flag), "not written by fipyseg", flag)
    _refused(capsys, COMMANDS[command]("data"), flag)
    assert _snapshot(user_tree) == before


def test_overwrite_replaces_an_earlier_run_and_nothing_beside_it(capsys, user_tree):
    assert main(COMMANDS["run"]("first")) == 0
    first = user_tree / "first"
    assert is_fipyseg_folder(first) and (first / "summary.json").is_file()
    assert json.loads((first / MARKER).read_text())["kind"] == "run"
    before = _snapshot(user_tree)
    assert main(COMMANDS["run"]("first", "--set", "time.t_end=0.02", "--overwrite")) == 0
    after = _snapshot(user_tree)
    assert "t_end = 0.02" in (first / "scene.toml").read_text()
    untouched = {k: v for k, v in before.items() if not k.startswith("first")}
    assert {k: v for k, v in after.items() if not k.startswith("first")} == untouched
    assert sorted(p.name for p in user_tree.iterdir()) == ["data", "first", "thesis.tex"]  # no staging left


def test_a_mesh_folder_is_marked_and_can_be_replaced(capsys, user_tree):
    assert main(COMMANDS["mesh"]("m")) == 0
    assert is_fipyseg_folder(user_tree / "m") and (user_tree / "m" / "short-mass.msh").is_file()
    assert main(COMMANDS["mesh"]("m", "--overwrite")) == 0
    assert sorted(p.name for p in user_tree.iterdir()) == ["data", "m", "thesis.tex"]


def test_the_staging_folder_sits_beside_the_target(capsys, user_tree, monkeypatch):
    import fipyseg.runner as runner

    seen = []
    original = runner._run_in

    def spy(scene, stage, *args, **kwargs):
        seen.append((Path(stage), (user_tree / "out").exists()))
        return original(scene, stage, *args, **kwargs)

    monkeypatch.setattr(runner, "_run_in", spy)
    assert main(COMMANDS["run"]("out")) == 0
    stage, target_existed = seen[0]
    assert stage == user_tree / ".out.partial" == staging_dir(user_tree / "out")
    assert not target_existed  # the target appears only when the run has finished
    assert not stage.exists()


def test_a_symlinked_target_is_resolved_before_the_run(capsys, user_tree):
    assert main(COMMANDS["run"]("real")) == 0
    (user_tree / "link").symlink_to(user_tree / "real", target_is_directory=True)
    assert main(COMMANDS["run"]("link", "--set", "time.t_end=0.02", "--overwrite")) == 0
    assert (user_tree / "link").is_symlink() and (user_tree / "link" / "summary.json").is_file()
    assert "t_end = 0.02" in (user_tree / "real" / "scene.toml").read_text()
    assert not [p for p in user_tree.iterdir() if p.name.startswith(".")]  # no hidden staging left
    # a link to a folder the user owns is refused like the folder itself
    (user_tree / "link2").symlink_to(user_tree / "data", target_is_directory=True)
    _refused(capsys, COMMANDS["run"]("link2", "--overwrite"), "not written by fipyseg")
    assert (user_tree / "data" / "measurements.csv").read_text() == "1,2,3\n"


@pytest.mark.parametrize("command", list(COMMANDS))
def test_a_target_under_a_file_is_one_line(capsys, user_tree, reference, command):
    _refused(capsys, COMMANDS[command]("thesis.tex/out"), "under the file")
    _refused(capsys, COMMANDS[command]("thesis.tex"), "not a folder")
    assert (user_tree / "thesis.tex").read_text() == "four years"


@pytest.mark.parametrize("command", list(COMMANDS))
def test_a_place_without_write_permission_is_one_line(capsys, user_tree, reference, command, monkeypatch):
    # the tests may run as root, for whom every folder is writable: the permission check is what is tested
    monkeypatch.setattr(outdir.os, "access", lambda path, mode: Path(path) != user_tree / "data")
    _refused(capsys, COMMANDS[command]("data/out"), "permission denied")
    assert not (user_tree / "data" / "out").exists()


def test_a_disk_that_fills_during_the_run_is_one_line_and_leaves_nothing(capsys, user_tree, monkeypatch):
    import fipyseg.runner as runner

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(user_tree / ".out.partial" / "summary.json"))

    monkeypatch.setattr(runner, "write_json", full)
    code = main(COMMANDS["run"]("out", "--set", "output.checkpoint_seconds=0"))
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1 and "No space left on device" in err[0], err
    assert sorted(p.name for p in user_tree.iterdir()) == ["data", "thesis.tex"]


def test_publish_keeps_the_results_when_the_target_filled_during_the_run(tmp_path):
    stage, target = tmp_path / ".t.partial", tmp_path / "t"
    stage.mkdir()
    outdir.write_marker(stage, "run")
    (stage / "summary.json").write_text("{}")
    target.mkdir()
    (target / "notes.txt").write_text("mine")
    with pytest.raises(FipysegError, match="results are kept in"):
        publish(stage, target, replace=True)
    assert (target / "notes.txt").read_text() == "mine" and (stage / "summary.json").is_file()


def test_a_foreign_folder_in_the_staging_place_is_not_removed(capsys, user_tree):
    (user_tree / ".out.partial").mkdir()
    (user_tree / ".out.partial" / "keep.txt").write_text("mine")
    _refused(capsys, COMMANDS["run"]("out"), "not written by fipyseg")
    assert (user_tree / ".out.partial" / "keep.txt").read_text() == "mine"
