"""Checkpoints: an interrupted run, resumed, gives the same result as an uninterrupted one."""

from __future__ import annotations

import json
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from fipyseg.cli import main
from fipyseg.core.observers import Observer
from fipyseg.core.submodel import Submodel
from fipyseg.core.sweep import SweepManager, TimeControl
from fipyseg.errors import SceneError, TimeStepError
from fipyseg.observers import (
    CHECKPOINT_SHARE,
    FIRST_CHECKPOINT_S,
    CheckpointObserver,
    ConservationObserver,
    checkpoint_interval,
)
from fipyseg.outdir import MARKER
from fipyseg.runner import CHECKPOINT, RunInterruptedError, build_run, resume_scene, run_scene, staging_dir
from fipyseg.scene import load_scene

SETS = ["geometry.cells_high=40", "output.checkpoint_steps=10", "output.checkpoint_seconds=0"]
#: a coarse funnel-flow discharge to 30 %, a checkpoint every 40 steps
DISCHARGE = "short-funnel-r4.3-w0.20"
DISCHARGE_SETS = [
    "discharge.stop_fraction=0.3",
    "output.checkpoint_steps=40",
    "output.checkpoint_seconds=0",
    "output.fields=false",
    "output.figures=false",
]
#: summary values that measure wall-clock time, the only ones a resumed run may change
WALL_TIMINGS = {"runtime_s", "time_per_step_s", "timings"}


def _scene():
    return load_scene("sheared-column", SETS, "coarse")


def _discharge():
    return load_scene(DISCHARGE, DISCHARGE_SETS, "coarse")


def _stop_at(monkeypatch, steps, error=KeyboardInterrupt):
    """Raise ``error`` once before each of ``steps`` (in order), wherever the run was started or resumed."""
    pending = list(steps)
    original = SweepManager.advance_one

    def advance_one(self, dt):
        if pending and self.step == pending[0]:
            pending.pop(0)
            if error is TimeStepError:
                raise TimeStepError("stopped by the test")
            raise error
        return original(self, dt)

    monkeypatch.setattr(SweepManager, "advance_one", advance_one)
    return pending


def _interrupted_run(make_scene, out, monkeypatch, steps):
    """Run into ``out``, stopped before each of ``steps``, resumed after each stop, to the end."""
    _stop_at(monkeypatch, steps)
    with pytest.raises(RunInterruptedError, match="continue with: fipyseg run --resume"):
        run_scene(make_scene(), out, progress=True)  # resumed without: a progress report keeps no record
    for _ in steps[1:]:
        with pytest.raises(RunInterruptedError, match="continue with: fipyseg run --resume"):
            resume_scene(out)
    resume_scene(out)
    monkeypatch.undo()
    assert not staging_dir(out).exists() and not (out / CHECKPOINT).exists()


def _files(folder: Path) -> dict[str, Path]:
    return {str(p.relative_to(folder)): p for p in sorted(folder.rglob("*")) if p.is_file() and p.name != MARKER}


def _assert_same_results(reference: Path, out: Path) -> None:
    """Every file byte for byte (every CSV row, fields, figures), every summary value but the wall timings."""
    a, b = _files(reference), _files(out)
    assert sorted(a) == sorted(b)
    for name, path in a.items():
        if name != "summary.json":
            assert path.read_bytes() == b[name].read_bytes(), name
    ref = json.loads(a["summary.json"].read_text())
    got = json.loads(b["summary.json"].read_text())
    assert sorted(ref) == sorted(got)
    for key in ref:
        if key not in WALL_TIMINGS:
            assert got[key] == ref[key], key


@pytest.fixture(scope="module")
def discharge_reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("discharge") / "reference"
    run_scene(_discharge(), out)
    return out


@pytest.mark.slow
@pytest.mark.parametrize(
    "steps",
    [(130,), (95, 210)],  # checkpoints at 120; at 80 and at 200
    ids=["once", "twice"],
)
def test_an_interrupted_discharge_resumes_to_the_same_files(discharge_reference, tmp_path, monkeypatch, steps):
    out = tmp_path / "interrupted"
    _interrupted_run(_discharge, out, monkeypatch, list(steps))
    rows = (discharge_reference / "outlet_history.csv").read_text().splitlines()
    assert len(rows) == json.loads((discharge_reference / "summary.json").read_text())["steps"] + 2  # header, t=0
    _assert_same_results(discharge_reference, out)


@pytest.mark.slow
@pytest.mark.parametrize("steps", [(33,), (15, 44)], ids=["once", "twice"])
def test_an_interrupted_column_resumes_to_the_same_files(tmp_path, monkeypatch, steps):
    reference = tmp_path / "reference"
    run_scene(_scene(), reference)
    out = tmp_path / "interrupted"
    _interrupted_run(_scene, out, monkeypatch, list(steps))
    assert (reference / "fields" / "fields.pvd").is_file() and (reference / "profiles.csv").is_file()
    _assert_same_results(reference, out)


@pytest.mark.slow
def test_interrupted_run_resumes_to_the_same_result(tmp_path, monkeypatch, capsys):
    reference = tmp_path / "reference"
    run_scene(_scene(), reference)

    out = tmp_path / "interrupted"
    _stop_at(monkeypatch, [33])
    with pytest.raises(RunInterruptedError, match="continue with: fipyseg run --resume"):
        run_scene(_scene(), out)
    monkeypatch.undo()
    assert not out.exists() and (staging_dir(out) / "checkpoint.npz").exists()

    # starting again over it is refused without --overwrite
    code = main(["run", "sheared-column", "--out", str(out), "--no-progress", "--resolution", "coarse"])
    assert code == 2 and "--resume" in capsys.readouterr().err

    assert main(["run", "--resume", str(out), "--no-progress"]) == 0
    assert not staging_dir(out).exists() and not (out / "checkpoint.npz").exists()
    assert (out / "profiles.csv").read_text() == (reference / "profiles.csv").read_text()


def test_resume_without_a_checkpoint_is_a_clear_error(tmp_path, capsys):
    assert main(["run", "--resume", str(tmp_path / "nothing")]) == 2
    assert "no interrupted run" in capsys.readouterr().err


# -- refused checkpoints: one line, exit 2, the checkpoint kept ---------------------------------
def _column_args(out: Path, *extra: str) -> list[str]:
    sets = [a for s in SETS for a in ("--set", s)]
    return ["run", "sheared-column", "--out", str(out), "--resolution", "coarse", "--no-progress", *sets, *extra]


@pytest.fixture(scope="module")
def stopped_column(tmp_path_factory):
    """The staging folder of a column run stopped at step 15 (its checkpoint is that of step 10)."""
    out = tmp_path_factory.mktemp("stopped") / "column"
    with pytest.MonkeyPatch.context() as mp:
        _stop_at(mp, [15])
        with pytest.raises(RunInterruptedError):
            run_scene(_scene(), out)
    return staging_dir(out)


def _damage_scene(path: Path) -> None:
    text = path.read_text()
    edited, n = re.subn(r"(?m)^omega0 = .*$", "omega0 = 0.4", text)
    assert n == 1
    path.write_text(edited)


def _npz_with(path: Path, change) -> None:
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    change(arrays)
    np.savez(path.with_name("other.npz"), **arrays)
    path.with_name("other.npz").replace(path)


def _short_omega(arrays):
    arrays["fines_transport/omega"] = arrays["fines_transport/omega"][:-3]


DAMAGES = {
    "edited scene.toml": (lambda stage: _damage_scene(stage / "scene.toml"), "not the scene the checkpoint"),
    "truncated": (
        lambda stage: (stage / CHECKPOINT).write_bytes((stage / CHECKPOINT).read_bytes()[:-1000]),
        "not a readable checkpoint",
    ),
    "empty": (lambda stage: (stage / CHECKPOINT).write_bytes(b""), "not a readable checkpoint"),
    "random bytes": (
        lambda stage: (stage / CHECKPOINT).write_bytes(np.random.default_rng(1).bytes(4096)),
        "not a readable checkpoint",
    ),
    "foreign npz": (lambda stage: np.savez(stage / CHECKPOINT, a=np.arange(3.0)), "no checkpoint record"),
    "a .npy file": (
        lambda stage: (np.save(stage / "x.npy", np.arange(3.0)), (stage / "x.npy").replace(stage / CHECKPOINT)),
        "not an .npz archive",
    ),
    "wrong array shape": (lambda stage: _npz_with(stage / CHECKPOINT, _short_omega), "fines_transport/omega"),
}


@pytest.mark.parametrize("damage", list(DAMAGES))
def test_a_changed_scene_or_a_damaged_checkpoint_is_refused_and_kept(stopped_column, tmp_path, capsys, damage):
    out = tmp_path / "column"
    stage = staging_dir(out)
    shutil.copytree(stopped_column, stage)
    harm, message = DAMAGES[damage]
    harm(stage)
    before = {name: path.read_bytes() for name, path in _files(stage).items()}
    capsys.readouterr()
    assert main(["run", "--resume", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("fipyseg: error: --resume: ") and err.count("\n") == 1 and message in err, err
    assert (stage / CHECKPOINT).read_bytes() == before[CHECKPOINT]
    assert (stage / "scene.toml").read_bytes() == before["scene.toml"]
    assert not out.exists()


def test_a_checkpoint_of_another_scene_is_refused_and_kept(stopped_column, tmp_path, capsys):
    other = tmp_path / "other"
    with pytest.MonkeyPatch.context() as mp:
        _stop_at(mp, [12])
        with pytest.raises(RunInterruptedError):
            run_scene(load_scene("sheared-column", [*SETS, "geometry.cells_high=30"], "coarse"), other)
    out = tmp_path / "column"
    stage = staging_dir(out)
    shutil.copytree(stopped_column, stage)
    shutil.copy(staging_dir(other) / CHECKPOINT, stage / CHECKPOINT)
    kept = (stage / CHECKPOINT).read_bytes()
    capsys.readouterr()
    assert main(["run", "--resume", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not the scene the checkpoint was written for" in err
    assert (stage / CHECKPOINT).read_bytes() == kept


def test_a_checkpoint_of_another_mesh_is_refused_before_anything_changes(stopped_column, tmp_path):
    run = build_run(load_scene("sheared-column", [*SETS, "geometry.cells_high=30"], "coarse"), tmp_path / "w")
    omega = np.array(run.species.omega.value)
    cells = run.manager.mesh.report().cells
    with pytest.raises(SceneError, match=rf"^--resume: .* on another mesh \({4 * cells // 3} cells; .* has {cells}\)"):
        run.manager.restore(stopped_column / CHECKPOINT)  # 40 cells high against 30
    assert run.manager.step == 0 and np.array_equal(run.species.omega.value, omega)


def test_a_checkpoint_of_another_scene_hash_is_refused_by_the_manager(stopped_column, tmp_path):
    run = build_run(_scene(), tmp_path / "w")
    run.manager.identity["scene"] = "0" * 64
    with pytest.raises(SceneError, match="written for another scene"):
        run.manager.restore(stopped_column / CHECKPOINT)
    assert run.manager.step == 0


# -- Ctrl-C and failed steps -----------------------------------------------------------------------
def test_ctrl_c_after_a_checkpoint_exits_130_and_says_how_to_resume(tmp_path, monkeypatch, capsys):
    out = tmp_path / "column"
    _stop_at(monkeypatch, [15])
    assert main(_column_args(out)) == 130
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("fipyseg: interrupted; the resumable state (t = ")
    assert "step 10)" in err and str(staging_dir(out)) in err
    assert err.rstrip().endswith(f"continue with: fipyseg run --resume {out}")
    assert (staging_dir(out) / CHECKPOINT).is_file() and not out.exists()
    _stop_at(monkeypatch, [25])  # interrupted again while resumed: the checkpoint of step 20
    assert main(["run", "--resume", str(out), "--no-progress"]) == 130
    assert "step 20)" in capsys.readouterr().err
    monkeypatch.undo()
    assert main(["run", "--resume", str(out), "--no-progress"]) == 0


def test_ctrl_c_before_the_first_checkpoint_exits_130_and_keeps_nothing(tmp_path, monkeypatch, capsys):
    out = tmp_path / "column"
    _stop_at(monkeypatch, [5])
    assert main(_column_args(out)) == 130
    err = capsys.readouterr().err
    assert err == "fipyseg: interrupted before the first checkpoint; nothing resumable was kept\n"
    assert not out.exists() and not staging_dir(out).exists()


@pytest.mark.parametrize("step", [5, 15])  # before and after the first checkpoint (every 10 steps)
def test_a_failed_step_keeps_what_the_run_computed(tmp_path, monkeypatch, capsys, step):
    out = tmp_path / "column"
    _stop_at(monkeypatch, [step], error=TimeStepError)
    assert main(_column_args(out)) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("fipyseg: failed: stopped by the test; what the run computed up to")
    assert repr(str(out)) in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "stopped" and summary["stop_message"] == "stopped by the test"
    assert summary["steps"] == step and summary["t_reached_s"] < summary["t_end_s"]
    rows = (out / "profiles.csv").read_text().splitlines()
    assert float(rows[-1].split(",")[0]) == pytest.approx(summary["t_reached_s"])  # the last output is the stop
    assert not staging_dir(out).exists() and not (out / CHECKPOINT).exists()


# -- what repeats on resume, and when checkpoints are written ------------------------------------------
def test_a_resumed_conservation_observer_does_not_record_its_start_again():
    balance = iter([(1.0, 1.0), (1.0 + 1e-9, 1.0)])
    ob = ConservationObserver("fines", lambda: next(balance))
    ob.on_start(SimpleNamespace(t=0.0))
    ob.on_step(SimpleNamespace(t=0.1))
    resumed = ConservationObserver("fines", lambda: pytest.fail("a resumed start records nothing"))
    resumed.load_state(json.loads(json.dumps(ob.state())))
    resumed.on_start(SimpleNamespace(t=0.1))
    assert resumed.history == [[0.0, 0.0], [0.1, pytest.approx(1e-9)]]


def test_the_checkpoint_interval_grows_with_the_cost_of_a_checkpoint_up_to_the_cap():
    assert checkpoint_interval(0.01, 60.0) == FIRST_CHECKPOINT_S  # cheap: every few seconds
    assert checkpoint_interval(0.5, 60.0) == pytest.approx(0.5 / CHECKPOINT_SHARE)  # 25 s: 2 % of the run
    assert checkpoint_interval(5.0, 60.0) == 60.0  # capped at output.checkpoint_seconds
    assert checkpoint_interval(0.01, 2.0) == 2.0  # a cap below the first interval


@pytest.mark.parametrize(
    ("write_s", "cap", "first", "gap"),
    [(0.02, 60.0, 5.0, 5.0), (0.4, 60.0, 5.0, 20.0), (2.0, 30.0, 5.0, 30.0), (0.02, 3.0, 3.0, 3.0)],
)
def test_checkpoints_by_wall_time_follow_the_rule(write_s, cap, first, gap):
    """A fake clock: 0.1 s a step, each checkpoint takes ``write_s``: the first after ``first``, then every ``gap``."""
    now = [100.0]
    written = []

    class Run:
        step = 0

        def checkpoint(self, path):
            now[0] += write_s
            written.append(now[0])

    ob = CheckpointObserver("unused.npz", every_seconds=cap)
    ob._clock = lambda: now[0]
    run = Run()
    ob.on_start(run)
    for _ in range(3000):  # 300 s of steps
        now[0] += 0.1
        run.step += 1
        ob.on_step(run)
        ob.on_between_steps(run)
    starts = np.array(written) - write_s
    assert starts[0] - 100.0 == pytest.approx(first, abs=0.11)
    assert np.diff(written) == pytest.approx(np.full(len(written) - 1, gap + write_s), abs=0.11)
    if gap < cap:  # the cost is at most the share of the wall time
        assert write_s * len(written) <= CHECKPOINT_SHARE * (now[0] - 100.0) + write_s


class _Decay(Submodel):
    """dx/dt = -x, implicit Euler; its speed 1/x grows, so the CFL limit of the step keeps falling."""

    nonlinear = False

    def __init__(self):
        super().__init__(tolerance=1e-12)
        self.name = "decay"
        self.x = self.x_old = 1.0

    def setup(self, mesh, fields, context):
        pass

    def begin_step(self, t, dt):
        self.x_old = self.x

    def sweep(self, dt):
        self.x = self.x_old / (1.0 + dt)
        return 0.0

    def rollback(self):
        self.x = self.x_old

    def max_speed_per_size(self):
        return 1.0 / self.x

    def state(self):
        return {"x": np.array([self.x])}

    def load_state(self, state):
        self.x = float(state["x"][0])


class _StopAt(Observer):
    def __init__(self, step):
        self.step = step

    def on_step(self, run):
        if run.step == self.step:
            raise KeyboardInterrupt


def test_a_resumed_manager_takes_the_steps_of_the_uninterrupted_one(tmp_path):
    """From every step's checkpoint, also after a step shortened to hit an output time (dt then kept above CFL)."""
    outputs = [0.137 * k for k in range(1, 14)]

    def manager(*observers):
        return SweepManager(SimpleNamespace(mesh=None), [_Decay()], TimeControl(dt=0.01, cfl=0.5), observers)

    reference = manager()
    reference.run(2.0, outputs)
    steps = reference.stats.history
    assert len(steps) > 20
    for k in range(1, len(steps) - 1):
        path = tmp_path / f"step{k}.npz"
        with pytest.raises(KeyboardInterrupt):
            manager(CheckpointObserver(path, every_steps=k, every_seconds=0), _StopAt(k + 1)).run(2.0, outputs)
        resumed = manager()
        resumed.restore(path)
        assert resumed.step == k
        resumed.run(2.0, outputs)
        assert resumed.stats.history == steps, k


def _terminated_run(tmp_path, after_s: float, checkpoint_seconds: float) -> tuple[subprocess.CompletedProcess, Path]:
    """``python -m fipyseg run`` of a coarse discharge, sent SIGTERM ``after_s`` seconds in."""
    out = tmp_path / "funnel"
    argv = [sys.executable, "-m", "fipyseg", "run", DISCHARGE, "--out", str(out), "--resolution", "coarse"]
    argv += ["--no-progress", "--set", "output.fields=false"]
    argv += ["--set", f"output.checkpoint_seconds={checkpoint_seconds}"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(after_s)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=30)
    return subprocess.CompletedProcess(argv, proc.returncode, stdout, stderr), out


def test_sigterm_before_the_first_checkpoint_leaves_nothing(tmp_path):
    done, out = _terminated_run(tmp_path, after_s=3.0, checkpoint_seconds=60.0)
    assert done.returncode == 130, done.stderr
    assert done.stderr.strip().splitlines()[-1] == (
        "fipyseg: interrupted before the first checkpoint; nothing resumable was kept"
    )
    assert "Traceback" not in done.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no result, no staging folder


@pytest.mark.slow
def test_sigterm_after_a_checkpoint_keeps_the_resumable_state(tmp_path):
    done, out = _terminated_run(tmp_path, after_s=6.0, checkpoint_seconds=0.5)
    assert done.returncode == 130, done.stderr
    assert "the resumable state" in done.stderr and "Traceback" not in done.stderr
    assert not out.exists() and (staging_dir(out) / CHECKPOINT).is_file()
