"""Build a run from a validated scene, march it, and write its results.

Results are written to a sibling staging folder and moved into place only
when the run has finished, so a failed or interrupted run never leaves a
half-written result under the requested name.
"""

from __future__ import annotations

import hashlib
import shlex
import time
from pathlib import Path
from typing import Any

import numpy as np

from .build import build_submodels
from .cases import Case, Run, cases_for
from .core.observers import Observer
from .core.submodel import Submodel
from .core.sweep import DEFAULT_TARGET_SWEEPS, SweepManager, TimeControl, read_checkpoint
from .errors import RunInterruptedError, RunStoppedError, SceneError, TimeStepError, one_line
from .geometry import make_mesh
from .observers import CheckpointObserver, ConservationObserver, FieldWriter, ProgressObserver
from .outdir import check_target, new_stage, publish, remove_stage, resolve_target, staging_dir
from .output import plot_cell_field, write_json
from .physics import FinesTransport
from .scene import Scene, dump_toml, load_scene
from .solvers import SolverService

CHECKPOINT = "checkpoint.npz"


def check_output_dir(out: Path, overwrite: bool) -> Path:
    """Check that a run may write to ``out`` (:func:`fipyseg.outdir.check_target`); return its resolved path."""
    return check_target(out, overwrite)


def resolve_t_end(scene: Scene, species: FinesTransport | None, cases: list[Case] | None = None) -> float:
    """End time (s): given, or for ``"auto"`` the rule of the first of the scene's ``cases`` that has one.

    ``cases``: :func:`~fipyseg.cases.cases_for` of the scene (built here when not given).
    """
    t_end = scene.data["time"]["t_end"]
    if t_end != "auto":
        return float(t_end)
    for case in cases if cases is not None else cases_for(scene):
        t = case.end_time(species)
        if t is not None:
            return t
    raise SceneError("time.t_end", "cannot be 'auto' for this scene: give the end time in seconds")


def resolve_target_sweeps(given: int | None, submodels: list[Submodel]) -> int:
    """``time.target_sweeps``: as given, else the largest a submodel asks for, at least 8."""
    if given is not None:
        return given
    return max([DEFAULT_TARGET_SWEEPS] + [n for sm in submodels if (n := sm.target_sweeps()) is not None])


def build_run(
    scene: Scene, workdir: Path, *, progress: bool = False, extra_observers: list[Observer] | None = None
) -> Run:
    """Mesh the scene's geometry in ``workdir`` and wire its submodels."""
    workdir = Path(workdir)
    submodels = build_submodels(scene)
    species = next((s for s in submodels if isinstance(s, FinesTransport)), None)
    cases = cases_for(scene)
    t_end = resolve_t_end(scene, species, cases)  # before meshing: a bad scene fails fast
    workdir.mkdir(parents=True, exist_ok=True)
    silo = make_mesh(scene.geometry, workdir, max_cells=scene.data.get("limits", {}).get("max_cells"))
    tc = scene.data["time"]
    n_out = scene.data["output"]["times"]
    output_times = [t_end * (i + 1) / n_out for i in range(n_out)]
    dt_max = tc["dt_max"] if tc["dt_max"] is not None else t_end / n_out
    time_control = TimeControl(
        dt=tc["dt"] if tc["dt"] is not None else dt_max,
        dt_min=tc["dt_min"],
        dt_max=dt_max,
        cfl=tc["cfl"],
        adaptive=tc["adaptive"],
        max_sweeps=tc["max_sweeps"],
        target_sweeps=resolve_target_sweeps(tc["target_sweeps"], submodels),
        coupling=tc["coupling"],
        flow_every=tc["flow_every"],
        flow_sweeps=tc["flow_sweeps"],
        flow_interval=tc["flow_interval"],
    )
    observers: dict[str, Observer] = {}
    if species is not None:
        observers["fines"] = ConservationObserver("fines", species.fines_balance)
    for case in cases:
        observers.update(case.observers(submodels, species))
    if scene.data["output"]["fields"]:
        observers["fields"] = FieldWriter(
            workdir / "fields", ["omega", "phi", "density", "viscosity", "theta", "shear_rate", "velocity", "pressure"]
        )
    out = scene.data["output"]
    if out["checkpoint_seconds"] > 0 or out["checkpoint_steps"] > 0:
        observers["checkpoint"] = CheckpointObserver(
            workdir / CHECKPOINT, every_steps=out["checkpoint_steps"], every_seconds=out["checkpoint_seconds"]
        )
    if progress:
        measure = next((m for case in cases if (m := case.progress(observers)) is not None), None)
        observers["progress"] = ProgressObserver(t_end, label=one_line(scene.name), measure=measure)
    manager = SweepManager(
        silo,
        submodels,
        time_control,
        observers=list(observers.values()) + list(extra_observers or []),
        context={
            "mixture": scene.mixture,
            "gravity": scene.gravity,
            "solvers": SolverService.from_section(scene.data["solver"]),
        },
    )
    return Run(scene, manager, t_end, output_times, species, observers, cases)


def summarize(run: Run, runtime_s: float) -> dict[str, Any]:
    """The summary.json content of a finished run."""
    m = run.manager
    report = m.mesh.report()
    st = m.stats
    summary: dict[str, Any] = {
        "scene": run.scene.name,
        "resolution": run.scene.resolution,
        "runtime_s": runtime_s,
        "cells": report.cells,
        "steps": st.steps,
        "rejected_steps": st.rejected_steps,
        "sweeps": st.sweeps,
        "mean_sweeps_per_step": st.sweeps / st.steps if st.steps else 0.0,
        "max_sweeps_in_step": st.max_sweeps_in_step,
        "dt_min_s": st.dt_min_used,
        "dt_max_s": st.dt_max_used,
        "max_cfl": st.max_cfl,
        "time_per_step_s": runtime_s / st.steps if st.steps else 0.0,
        "t_end_s": run.t_end,
        "t_reached_s": m.t,
        "mesh": report.as_dict(),
        "submodels": [sm.name for sm in m.submodels],
        "linear_solver": m.context["solvers"].describe() if "solvers" in m.context else None,
        "warnings": list(run.scene.warnings),
        "status": "completed" if m.failure is None else "stopped",
        # why the run stopped before its end (the limit hit and the scene value to change), or None
        "stop_message": None if m.failure is None else str(m.failure),
    }
    summary.update(field_checks(run))
    if run.species is not None:
        diag = run.species.diagnostics()
        summary.update(diag)
        summary["fines_conservation_error"] = max(diag["fines_conservation_error"], run.observers["fines"].max_error)
    return summary


def field_checks(run: Run) -> dict[str, Any]:
    """What the stress suite checks of the final fields (summary.json entries).

    - ``nonfinite_fields``: the names of the fields holding a NaN or an
      infinite value (empty: every field is finite);
    - ``speed_max_m_s``: the largest speed ``|u|`` (m/s) in the granular region
      (phi >= 1/2, everywhere without phi), None without a velocity field;
    - ``omega_min_all`` / ``omega_max_all``: omega over every cell, air included
      (``omega_min``/``omega_max`` are over the granular region);
    - ``omega_outside_unit_cells``: cells whose omega lies outside [0, 1] at all
      (by any amount). omega itself is never clipped; this counts the cells
      where a reader that clips it (the two-way rheology's mean diameter)
      would change the value.
    """
    fields = run.manager.fields
    bad = [n for n in fields.names() if not np.all(np.isfinite(np.asarray(fields[n].value, dtype=float)))]
    out: dict[str, Any] = {"nonfinite_fields": bad, "speed_max_m_s": None}
    granular = np.asarray(fields["phi"].value, dtype=float) >= 0.5 if "phi" in fields else None
    if "velocity" in fields:
        speed = np.sqrt((np.asarray(fields["velocity"].value, dtype=float) ** 2).sum(axis=0))
        if granular is not None:
            speed = speed[granular] if granular.any() else speed[:0]
        out["speed_max_m_s"] = float(speed.max()) if speed.size else 0.0
    if "omega" in fields:
        w = np.asarray(fields["omega"].value, dtype=float)
        out["omega_min_all"], out["omega_max_all"] = float(np.min(w)), float(np.max(w))
        out["omega_outside_unit_cells"] = int(np.count_nonzero((w < 0.0) | (w > 1.0)))
    return out


def run_scene(
    scene: Scene,
    out: Path,
    *,
    overwrite: bool = False,
    progress: bool = False,
    observers: list[Observer] | None = None,
) -> dict[str, Any]:
    """Run ``scene`` and write its results to ``out``; return the summary.

    ``observers`` are added to the run's own (e.g. a study's progress report).

    Work happens in :func:`staging_dir`; on success it replaces ``out`` (an
    existing ``out`` only with ``overwrite``). If the run stops after a
    checkpoint was written, the staging folder is kept for
    :func:`resume_scene` and :class:`RunInterruptedError` is raised.
    """
    out = check_output_dir(out, overwrite)
    stage = staging_dir(out)
    if (stage / CHECKPOINT).exists() and not overwrite:
        raise SceneError(
            "--out",
            f"an interrupted run of {str(out)!r} can be continued with --resume "
            f"{str(out)!r} (or start again with --overwrite)",
        )
    stage = new_stage(out, "run")
    return _execute(scene, out, stage, progress, resume=False, overwrite=overwrite, observers=observers)


def resume_scene(out: Path, *, progress: bool = False, observers: list[Observer] | None = None) -> dict[str, Any]:
    """Continue an interrupted run into ``out`` from its last checkpoint; return the summary.

    The result is the same as that of the uninterrupted run. A staged
    ``scene.toml`` that is not the one the checkpoint was written for
    (:func:`scene_fingerprint`), a checkpoint of another mesh and a damaged
    checkpoint are refused with :class:`SceneError` (``--resume``); the
    checkpoint is kept. Ctrl-C raises :class:`RunInterruptedError` (exit code
    130) as long as a checkpoint is kept.
    """
    out = resolve_target(out, "--resume")
    stage = staging_dir(out)
    if not (stage / CHECKPOINT).exists() or not (stage / "scene.toml").exists():
        raise SceneError(
            "--resume", f"no interrupted run of {str(out)!r} to continue (no checkpoint in {str(stage)!r})"
        )
    check_target(out, False, "--resume")
    try:
        meta, _ = read_checkpoint(stage / CHECKPOINT, arrays=False)
        identity = meta["identity"] if isinstance(meta["identity"], dict) else {}
        if identity.get("scene") != scene_fingerprint(stage / "scene.toml"):
            raise SceneError(
                "--resume",
                f"{str(stage / 'scene.toml')!r} is not the scene the checkpoint was written for (changed since?): "
                "a run continues only with the scene it started with; the checkpoint is kept "
                "(undo the change, or start again with --overwrite)",
            )
        scene = load_scene(str(stage / "scene.toml"))
    except KeyboardInterrupt as exc:
        raise _stopped(out, stage) from exc
    return _execute(scene, out, stage, progress, resume=True, overwrite=False, observers=observers)


def scene_fingerprint(path: Path) -> str:
    """SHA-256 (hex) of a staged ``scene.toml``, as written: the scene a checkpoint belongs to."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _stopped(out: Path, stage: Path) -> RunInterruptedError:
    """The one-line report of a run interrupted with a checkpoint kept (exit code 130)."""
    try:
        meta, _ = read_checkpoint(stage / CHECKPOINT, arrays=False)
        at = f" (t = {float(meta['t']):.6g} s, step {int(meta['step'])})"
    except (SceneError, TypeError, ValueError):
        at = ""
    return RunInterruptedError(
        f"interrupted; the resumable state{at} is kept in {str(stage)!r}; "
        f"continue with: fipyseg run --resume {shlex.quote(str(out))}",
        exit_code=130,
    )


def _execute(
    scene: Scene,
    out: Path,
    stage: Path,
    progress: bool,
    resume: bool,
    overwrite: bool,
    observers: list[Observer] | None = None,
) -> dict[str, Any]:
    try:
        summary = _run_in(scene, stage, progress, resume, observers)
    except BaseException as exc:
        if not (stage / CHECKPOINT).exists():
            remove_stage(stage)
            raise
        if isinstance(exc, KeyboardInterrupt):
            raise _stopped(out, stage) from exc
        raise  # e.g. a refused checkpoint: kept, with the staging folder
    (stage / CHECKPOINT).unlink(missing_ok=True)
    publish(stage, out, overwrite)
    if summary["status"] == "stopped":
        raise RunStoppedError(
            f"{summary['stop_message']}; what the run computed up to t = {summary['t_reached_s']:.6g} s is in "
            f"{str(out)!r} (summary.json: status 'stopped')"
        )
    return summary


def _run_in(
    scene: Scene, stage: Path, progress: bool, resume: bool, observers: list[Observer] | None = None
) -> dict[str, Any]:
    start = time.perf_counter()
    run = build_run(scene, stage, progress=progress, extra_observers=observers)
    if resume:
        run.manager.identity["scene"] = scene_fingerprint(stage / "scene.toml")
        run.manager.restore(stage / CHECKPOINT)
    else:
        scene.data["time"]["t_end"] = run.t_end
        (stage / "scene.toml").write_text(
            dump_toml(scene.data, header="fully resolved scene, re-runnable with: fipyseg run scene.toml --out DIR"),
            encoding="utf-8",
        )
        run.manager.identity["scene"] = scene_fingerprint(stage / "scene.toml")  # as staged, whatever wrote it
    build_s = time.perf_counter() - start
    try:
        run.manager.run(run.t_end, run.output_times)
    except TimeStepError:  # written like a finished run up to the last accepted step, and marked stopped
        pass
    runtime = build_s + run.manager.stats.wall_time_s
    summary = summarize(run, runtime)
    figures = scene.data["output"]["figures"]
    if figures:
        (stage / "figures").mkdir(exist_ok=True)
        if run.species is not None:
            plot_cell_field(
                run.manager.mesh,
                run.species.omega.value,
                stage / "figures" / "omega_final.png",
                "omega (-)",
                title=f"{scene.name}: fines fraction at t = {run.manager.t:.3g} s",
                vmin=0.0,
                vmax=1.0,
                interface=_phi_values(run),
            )
    for case in run.cases:
        summary.update(case.results(run, stage, figures))
    write_json(stage / "summary.json", summary)
    return summary


def _phi_values(run: Run) -> np.ndarray | None:
    """phi (cell values) for the interface on the maps, None without a phi field (no line where it is uniform)."""
    fields = run.manager.fields
    return np.asarray(fields["phi"].value) if "phi" in fields else None
