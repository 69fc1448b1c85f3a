"""Build a run from a validated scene, march it, and write its results.

Results are written to a sibling staging folder and moved into place only
when the run has finished, so a failed or interrupted run never leaves a
half-written result under the requested name.
"""

from __future__ import annotations

import hashlib
import math
import shlex
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .core.observers import CheckpointObserver, ConservationObserver, Observer, ProgressObserver
from .core.submodel import Submodel
from .core.sweep import DEFAULT_TARGET_SWEEPS, SweepManager, TimeControl, read_checkpoint
from .errors import RunInterruptedError, RunStoppedError, SceneError, TimeStepError, one_line
from .geometry import ColumnGeometry, HopperSectorGeometry, make_mesh
from .outdir import check_target, new_stage, publish, remove_stage, resolve_target, staging_dir
from .output import (
    ColumnProfileObserver,
    FieldWriter,
    SegregationIndexObserver,
    plot_cavity_centerlines,
    plot_cell_field,
    plot_column_profiles,
    write_json,
)
from .physics import ConservativeLevelSet, DiffusionModel, FinesTransport, KLaw, LidDrivenCavity, PercolationModel
from .physics.flow import cavity_centerlines, ghia_re100_rms
from .scene import SECTION_ROLES, Scene, dump_toml, is_discharge, load_scene
from .silo import discharge_observers, discharge_results, discharge_time_estimate
from .verification import gray_thornton_profile
from .verification.level_set_cases import PERIODIC_FLOW_KINDS, level_set_results

CHECKPOINT = "checkpoint.npz"
#: ``t_end = "auto"`` of a discharge, in steady discharge times (fill volume over the outlet rate):
#: the coarse funnel-flow silo needs 2.1, the default one more than 3 (its outlet draws air late on)
DISCHARGE_END_FACTOR = 5.0


def check_output_dir(out: Path, overwrite: bool) -> Path:
    """Check that a run may write to ``out`` (:func:`fipyseg.outdir.check_target`); return its resolved path."""
    return check_target(out, overwrite)


def build_segregation(scene: Scene) -> FinesTransport | None:
    """The fines transport submodel of a scene, or None if the scene has none."""
    seg = dict(scene.data["segregation"])
    if seg.get("model") == "none":
        return None
    mixture = scene.mixture
    k_law = None
    if "k_law" in seg:
        k_law = KLaw.lookup(seg.pop("k_law"))(omega0=mixture.omega0, **seg.pop("k_law_params"))
    seg.pop("k_law_params", None)
    percolation = PercolationModel.lookup(seg.pop("percolation"))(
        mixture=mixture, k_law=k_law, **seg.pop("percolation_params")
    )
    diffusion = DiffusionModel.lookup(seg.pop("diffusion"))(mixture=mixture, **seg.pop("diffusion_params"))
    model = SECTION_ROLES["segregation"].lookup(seg.pop("model"))
    return model(percolation=percolation, diffusion=diffusion, **seg)


def build_submodels(scene: Scene) -> list[Submodel]:
    """Only the submodels the scene lists."""
    out: list[Submodel] = []
    rheology = None
    for section in ("domain", "flow", "rheology", "energy"):
        sec = dict(scene.data[section])
        name = sec.pop("model")
        if name == "none":
            continue
        if section == "energy":  # linearised with the rheology's d(eta)/d(theta)
            sec["rheology"] = rheology
        sm = SECTION_ROLES[section].lookup(name)(**sec)
        if section == "rheology":
            rheology = sm
        out.append(sm)
    seg = build_segregation(scene)
    if seg is not None:
        out.append(seg)
    return out


def segregation_time(scene: Scene, species: FinesTransport) -> float:
    """H / q of the sheared column at omega0 (s): the exact time of complete segregation."""
    geo = scene.geometry
    gd = scene.data["flow"].get("shear_rate", 0.0)
    q = float(species.percolation.rate(np.array([scene.mixture.omega0]), np.array([gd]))[0])
    return geo.height / q if q > 0 else math.inf


def resolve_t_end(scene: Scene, species: FinesTransport | None) -> float:
    """End time (s): given, or 'auto' (column: 1.5 H/q; hopper sector: 2 residence times; rotation/vortex: a period;
    discharge: ``DISCHARGE_END_FACTOR`` steady discharge times)."""
    t_end = scene.data["time"]["t_end"]
    if t_end != "auto":
        return float(t_end)
    if is_discharge(scene.data, scene.geometry):
        return DISCHARGE_END_FACTOR * discharge_time_estimate(scene)
    geo = scene.geometry
    flow = scene.data["flow"]
    if flow.get("model") == "prescribed_flow" and flow.get("kind") in PERIODIC_FLOW_KINDS:
        return float(flow["period"])
    if isinstance(geo, ColumnGeometry) and species is not None:
        t = 1.5 * segregation_time(scene, species)
        if not math.isfinite(t):
            raise SceneError(
                "time.t_end",
                "cannot be 'auto': the percolation speed at omega0 is zero "
                "(no shear, or K clipped to 0); give the end time in seconds",
            )
        return t
    if isinstance(geo, HopperSectorGeometry) and scene.data["flow"].get("kind") == "radial_hopper":
        return 2.0 * geo.interior_volume() / scene.data["flow"]["flow_rate"]
    raise SceneError("time.t_end", "cannot be 'auto' for this scene: give the end time in seconds")


def resolve_target_sweeps(given: int | None, submodels: list[Submodel]) -> int:
    """``time.target_sweeps``: as given, else the largest a submodel asks for, at least 8."""
    if given is not None:
        return given
    return max([DEFAULT_TARGET_SWEEPS] + [n for sm in submodels if (n := sm.target_sweeps()) is not None])


@dataclass
class Run:
    """A built run: mesh, manager and the observers that produce results."""

    scene: Scene
    manager: SweepManager
    t_end: float
    output_times: list[float]
    species: FinesTransport | None
    observers: dict[str, Observer] = field(default_factory=dict)


def build_run(
    scene: Scene, workdir: Path, *, progress: bool = False, extra_observers: list[Observer] | None = None
) -> Run:
    """Mesh the scene's geometry in ``workdir`` and wire its submodels."""
    workdir = Path(workdir)
    submodels = build_submodels(scene)
    species = next((s for s in submodels if isinstance(s, FinesTransport)), None)
    t_end = resolve_t_end(scene, species)  # before meshing: a bad scene fails fast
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
        if isinstance(scene.geometry, ColumnGeometry):
            observers["profiles"] = ColumnProfileObserver()
            observers["segregation_index"] = SegregationIndexObserver(scene.mixture.omega0)
    if scene.data["output"]["fields"]:
        observers["fields"] = FieldWriter(
            workdir / "fields", ["omega", "phi", "density", "viscosity", "theta", "shear_rate", "velocity", "pressure"]
        )
    out = scene.data["output"]
    if out["checkpoint_seconds"] > 0 or out["checkpoint_steps"] > 0:
        observers["checkpoint"] = CheckpointObserver(
            workdir / CHECKPOINT, every_steps=out["checkpoint_steps"], every_seconds=out["checkpoint_seconds"]
        )
    discharge = is_discharge(scene.data, scene.geometry)
    if progress:
        measure = None
        if discharge:

            def measure(run: SweepManager) -> tuple[float, float, str]:
                done = observers["outlet"].fraction_discharged
                return done, scene.data["discharge"]["stop_fraction"], f"{done:.1%} discharged, t = {run.t:.3g} s"

        observers["progress"] = ProgressObserver(t_end, label=one_line(scene.name), measure=measure)
    if discharge:
        observers.update(discharge_observers(scene, submodels, scene.mixture.omega0))
    manager = SweepManager(
        silo,
        submodels,
        time_control,
        observers=list(observers.values()) + list(extra_observers or []),
        context={"mixture": scene.mixture},
    )
    return Run(scene, manager, t_end, output_times, species, observers)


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
    if "segregation_index" in run.observers:
        seg = run.observers["segregation_index"]
        exact = segregation_time(run.scene, run.species)
        summary["segregation_time_s"] = seg.segregation_time
        summary["segregation_time_exact_s"] = exact
        # meaningful for a constant K (exact H/q); for other laws H/q is taken at omega0
        summary["segregation_time_relative_error"] = (
            None if seg.segregation_time is None else seg.segregation_time / exact - 1.0
        )
        summary["segregation_index_crossings_s"] = {f"{k:g}": v for k, v in seg.crossing_times.items()}
        summary["segregation_index_final"] = seg.history[-1][1]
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


def _column_exact(scene: Scene, run: Run) -> Any:
    """The exact Gray-Thornton profile for a column without diffusion, else None."""
    if run.species is None or scene.data["segregation"]["diffusion"] != "none":
        return None
    t_seg = segregation_time(scene, run.species)
    if not math.isfinite(t_seg) or scene.data["segregation"].get("k_law", "constant") != "constant":
        return None
    q = scene.geometry.height / t_seg
    return lambda z, t: gray_thornton_profile(z, t, scene.geometry.height, q, scene.mixture.omega0)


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
    if "profiles" in run.observers:
        prof = run.observers["profiles"]
        prof.write_csv(stage / "profiles.csv")
    if scene.data["output"]["figures"]:
        figs = stage / "figures"
        figs.mkdir(exist_ok=True)
        if "profiles" in run.observers:
            plot_column_profiles(
                run.observers["profiles"].rows,
                figs / "profiles.png",
                _column_exact(scene, run),
                title=f"{scene.name}: fines fraction over height",
            )
        if run.species is not None:
            plot_cell_field(
                run.manager.mesh,
                run.species.omega.value,
                figs / "omega_final.png",
                "omega (-)",
                title=f"{scene.name}: fines fraction at t = {run.manager.t:.3g} s",
                vmin=0.0,
                vmax=1.0,
                interface=_phi_values(run),
            )
    cavity = next((sm for sm in run.manager.submodels if isinstance(sm, LidDrivenCavity)), None)
    if cavity is not None:
        summary.update(_cavity_results(run, cavity, stage, scene.data["output"]["figures"]))
    level_set = next((sm for sm in run.manager.submodels if isinstance(sm, ConservativeLevelSet)), None)
    if level_set is not None:
        summary.update(_level_set_results(run, level_set, stage, scene.data["output"]["figures"]))
    if "outlet" in run.observers:
        summary.update(discharge_results(run, stage, scene.data["output"]["figures"]))
    write_json(stage / "summary.json", summary)
    return summary


def _phi_values(run: Run) -> np.ndarray | None:
    """phi (cell values) for the interface on the maps, None without a phi field (no line where it is uniform)."""
    fields = run.manager.fields
    return np.asarray(fields["phi"].value) if "phi" in fields else None


def _level_set_results(run: Run, level_set: ConservativeLevelSet, stage: Path, figures: bool) -> dict[str, Any]:
    """Level-set numbers (area and L1 shape errors for periodic flows) and figures/interface.png."""
    out = level_set_results(run, level_set)
    if figures:
        flow = run.scene.data["flow"]
        periodic = flow.get("kind") in PERIODIC_FLOW_KINDS
        plot_cell_field(
            run.manager.mesh,
            level_set.phi.value,
            stage / "figures" / "interface.png",
            "phi (-)",
            title=(
                f"{run.scene.name}: phi at t = {run.manager.t:.3g} s; white: phi = 0.5, dashed red: initial"
                + (f"\narea error {out['area_error']:.1e}, L1 {out['shape_error_l1']:.2e} m^2" if periodic else "")
            ),
            cmap="cividis",
            vmin=0.0,
            vmax=1.0,
            interface=level_set.phi.value,
            reference_interface=level_set.phi_initial,
        )
    return out


def _cavity_results(run: Run, cavity: LidDrivenCavity, stage: Path, figures: bool) -> dict[str, Any]:
    """centerlines.csv (line,x,y,u,v in lid units), and the RMS error against Ghia at Re = 100."""
    rows = cavity_centerlines(run.manager.mesh, cavity.velocity.value, cavity.p["lid_velocity"])
    with open(stage / "centerlines.csv", "w") as fh:
        fh.write("line,x,y,u,v\n")
        fh.writelines(f"{line},{x:.6g},{y:.6g},{u:.9g},{v:.9g}\n" for line, x, y, u, v in rows)
    out: dict[str, Any] = {"reynolds": cavity.p["reynolds"], "centerline_points_per_line": len(rows) // 2}
    if cavity.p["reynolds"] == 100.0:
        out["ghia_rms_u"] = ghia_re100_rms(run.manager.mesh, cavity.velocity.value, cavity.p["lid_velocity"])
    out.update(cavity.diagnostics())
    if figures:
        plot_cavity_centerlines(rows, stage / "figures" / "centerlines.png", cavity.p["reynolds"])
    return out
