"""The study layer: runs executed into their folders, reused, continued, failures recorded."""

import io
import json
import os
import time
from types import SimpleNamespace

import pytest

from fipyseg import runner
from fipyseg.core.observers import Observer
from fipyseg.errors import RunInterruptedError, SceneError
from fipyseg.observers import StudyProgressObserver
from fipyseg.outdir import staging_dir
from fipyseg.scene import load_scene
from fipyseg.study import RunSpec, run_folder, run_study, validate_specs

#: a sheared column of 20 x 2 cells: a cheap whole run
TINY = ("geometry.cells_high=20", "output.figures=false", "output.fields=false")
#: a fixed step that one sweep cannot converge: the first step fails
BROKEN = (*TINY, "time.adaptive=false", "time.max_sweeps=1")


def tiny(name: str, *more: str) -> RunSpec:
    return RunSpec(name, "sheared-column", (*TINY, *more), "coarse", group="runs")


def test_runs_failures_and_reuse(tmp_path):
    stream = io.StringIO()
    specs = [tiny("a"), RunSpec("broken", "sheared-column", BROKEN, "coarse", group="runs")]
    first = run_study(specs, tmp_path, progress="lines", stream=stream)
    assert [o.status for o in first] == ["done", "failed"]
    a, broken = first
    assert a.folder == tmp_path / "runs" / "a" and (a.folder / "summary.json").is_file()
    assert a.summary["cells"] == 40 and a.wall_s == a.summary["runtime_s"]
    # the failure is one line naming what failed; what the run computed before it is kept, marked stopped
    assert "did not converge" in broken.message and "\n" not in broken.message
    assert broken.summary["status"] == "stopped" and broken.summary["steps"] == 0
    assert (broken.folder / "summary.json").is_file()
    text = stream.getvalue()
    assert "a: 40 cells" in text and "done" in text and "broken: failed:" in text

    start = time.perf_counter()
    again = run_study(specs, tmp_path)
    assert [o.status for o in again] == ["reused", "failed"]
    assert again[0].summary == a.summary and again[0].wall_s == a.wall_s
    # reusing is reading two files; the broken run's stop is read back, not run again
    assert again[1].message == broken.message.split("; what the run computed")[0]
    assert time.perf_counter() - start < a.wall_s + 5.0

    # another scene under the same name is run again, not reused
    changed = run_study([tiny("a", "mixture.omega0=0.3")], tmp_path)
    assert changed[0].status == "done"
    assert changed[0].summary["fines_initial"] != pytest.approx(a.summary["fines_initial"])


def test_an_interrupted_run_is_continued_from_its_checkpoint(tmp_path, monkeypatch):
    spec = tiny("r", "output.checkpoint_steps=5")
    scene = load_scene(spec.source, list(spec.assignments), spec.resolution)

    class StopAt(Observer):
        def on_step(self, run):
            if run.step == 23:
                raise KeyboardInterrupt

    folder = run_folder(tmp_path, spec)
    folder.parent.mkdir(parents=True)
    with pytest.raises(RunInterruptedError):
        runner.run_scene(scene, folder, observers=[StopAt()])
    assert (staging_dir(folder) / runner.CHECKPOINT).is_file()

    resumed = []
    original = runner.resume_scene

    def spy(out, **kwargs):
        resumed.append(out)
        return original(out, **kwargs)

    monkeypatch.setattr(runner, "resume_scene", spy)
    (outcome,) = run_study([spec], tmp_path)
    assert outcome.status == "done" and resumed == [folder]
    # the continued run is the uninterrupted one
    whole = run_study([RunSpec("whole", spec.source, spec.assignments, spec.resolution)], tmp_path)[0]
    for key in ("steps", "segregation_time_s", "segregation_index_final"):
        assert outcome.summary[key] == whole.summary[key]


def test_a_pool_of_two_processes(tmp_path):
    before = os.environ.get("OMP_NUM_THREADS")
    outcomes = run_study([tiny("p1"), tiny("p2", "mixture.omega0=0.3")], tmp_path, jobs=2)
    assert [o.status for o in outcomes] == ["done", "done"]
    assert outcomes[0].summary["fines_initial"] != pytest.approx(outcomes[1].summary["fines_initial"])
    assert os.environ.get("OMP_NUM_THREADS") == before  # the children's setting does not leak into this process
    assert json.loads((outcomes[1].folder / "summary.json").read_text()) == outcomes[1].summary


def test_bad_studies_are_refused_before_anything_is_written(tmp_path):
    with pytest.raises(SceneError, match="two runs"):
        validate_specs([tiny("x"), tiny("x")])
    with pytest.raises(SceneError, match="mixture.omega0"):
        run_study([tiny("x", "mixture.omega0=1.5")], tmp_path / "study")
    with pytest.raises(SceneError, match="--jobs"):
        run_study([tiny("x")], tmp_path / "study", jobs=0)
    assert not (tmp_path / "study").exists()


def test_progress_observer_reports_share_done():
    events = []
    box = SimpleNamespace(put=events.append)
    ob = StudyProgressObserver("lvl", box, t_end=2.0, stop_fraction=0.4)
    outlet = SimpleNamespace(fraction_discharged=0.1)
    run = SimpleNamespace(
        t=0.5, step=3, observers=[outlet], mesh=SimpleNamespace(mesh=SimpleNamespace(numberOfCells=7))
    )
    ob.on_start(run)
    # 0.1 of 0.4 discharged is further than 0.5 s of 2 s
    assert events == [("lvl", "start", {"cells": 7, "step": 3, "done": 0.25})]
    outlet.fraction_discharged = 0.3
    ob._last = -1e9  # the next step is due for a report
    run.step = 4
    ob.on_step(run)
    assert events[-1] == ("lvl", "step", {"step": 4, "done": pytest.approx(0.75)})
    run.t, outlet.fraction_discharged = 1.8, 0.05
    ob._last = -1e9
    ob.on_step(run)
    assert events[-1][2]["done"] == pytest.approx(0.9)


def test_ctrl_c_stops_the_whole_study(tmp_path, monkeypatch):
    """A run stopped by Ctrl-C (its checkpoint kept) stops the study: the next run does not start."""
    started = []

    def interrupted(scene, out, **kwargs):
        started.append(out.name)
        raise RunInterruptedError("interrupted; the resumable state is kept", exit_code=130)

    monkeypatch.setattr(runner, "run_scene", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_study([tiny("first"), tiny("second")], tmp_path)
    assert started == ["first"]


def test_run_names_and_groups_stay_inside_the_study(tmp_path):
    for bad in (RunSpec("../x", "sheared-column"), RunSpec("x", "sheared-column", group="../up")):
        with pytest.raises(SceneError, match="study"):
            run_study([bad], tmp_path / "study")
    assert not (tmp_path / "study").exists()
