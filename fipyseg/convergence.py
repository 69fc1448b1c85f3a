"""``fipyseg convergence``: a refinement study of any scene, with observed orders and Roache's GCI.

The study runs the scene at three or more levels that refine one thing,

- ``mesh``: the cells grow by ``--ratio`` (default 2, at least 1.5) from
  level to level: a silo's (or any triangulated domain's) ``geometry.cell_size``
  is divided by ``sqrt(ratio)`` (its outlet and wall refinements are
  fractions of it and follow), the sheared column's ``geometry.cells_high``
  is multiplied by ``ratio`` (a 2D column, the cavity, has both
  ``cells_high`` and ``cells_wide`` multiplied by ``sqrt(ratio)``); the
  step follows its CFL rule;
- ``time``: the step halves at a fixed mesh. An adaptive run keeps its
  rules with every limit halved: ``time.cfl``, the first step ``time.dt``,
  the largest ``time.dt_max`` (given, or the end time over
  ``output.times``) and a flow schedule in simulated time
  ``time.flow_interval``. A flow updated every ``time.flow_every`` steps is
  then updated twice as often in time: the frozen flow's lag is part of the
  time discretisation. A fixed-step run halves ``time.dt``. The step set by
  the sweep count is not halved: the analysis uses the measured ratio of
  the step counts, and notes where it is not 2;
- ``coupling``: the flow updates of a staged scene are iterated further at
  a fixed mesh and step: ``time.flow_sweeps`` grows geometrically from the
  scene's up to ``time.max_sweeps``, where an update stops at its tolerance
  (the finest level is iterated to convergence wherever ``max_sweeps``
  suffices: ``unconverged_flow_updates`` of its level says so).

``--resolution`` names the coarsest level, which is the scene exactly as
``fipyseg run SCENE --resolution R --set ...`` runs it (VTK fields off).
Each level is a run folder ``DIR/levels/level_K/`` (:mod:`fipyseg.study`),
reused when the study is run again; the analysis
(:mod:`fipyseg.analysis.convergence`) reads those folders only and writes
``convergence.csv``, ``convergence.json``, ``error_vs_time.png`` and, for a
discharge, ``outlet_uncertainty.png``.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import os
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .errors import SceneError
from .outdir import write_text_atomic
from .plugins import add_option as add_plugin_option
from .plugins import command_line_assignments
from .study import add_study_options

if TYPE_CHECKING:
    from .scene import Scene
    from .study import RunOutcome, RunSpec

VARY = ("mesh", "time", "coupling")
#: levels when --levels is not given
DEFAULT_LEVELS = {"mesh": 4, "time": 3, "coupling": 3}
MIN_LEVELS = 3
#: cells per level of a mesh study: default, and the least the issue's practice allows
DEFAULT_RATIO = 2.0
MIN_RATIO = 1.5
#: the order of the schemes at fronts (upwind fluxes, implicit Euler): the band of oscillatory quantities
FORMAL_ORDER = 1.0
#: written before the user's --set: the levels write no VTK fields
LEVEL_DEFAULTS = ("output.fields=false",)
LEVELS_GROUP = "levels"
FILES = ("convergence.csv", "convergence.json", "error_vs_time.png", "outlet_uncertainty.png")


@dataclass(frozen=True)
class Settings:
    """What defines a convergence study (stored in ``DIR/study.json``; a study of other settings is another study).

    Attributes
    ----------
    scene
        Preset name or FILE.toml.
    vary
        ``mesh``, ``time`` or ``coupling``.
    levels
        Number of levels (>= 3).
    resolution
        The coarsest level's resolution, or None (the scene's recorded one, else default).
    assignments
        The user's ``--set`` values.
    ratio
        Mesh studies: cells x ratio per level (-).
    """

    scene: str
    vary: str
    levels: int
    resolution: str | None
    assignments: tuple[str, ...] = ()
    ratio: float = DEFAULT_RATIO

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        d = asdict(self)
        d["assignments"] = list(self.assignments)
        return d


# -- the command line -----------------------------------------------------------------------
def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add ``fipyseg convergence`` to the command line's sub-commands."""
    p = subparsers.add_parser(
        "convergence",
        help="run a scene at 3 or more refined levels (mesh, time step or coupling): observed order, GCI",
        description="Runs SCENE at levels that refine the mesh (--vary mesh), halve the time step (time) or "
        "iterate the flow updates further (coupling), into DIR/levels/level_K/ (reused when the command is run "
        "again), then writes DIR/convergence.csv, convergence.json (observed orders, Richardson values, "
        "Roache's GCI, error against wall time), error_vs_time.png and outlet_uncertainty.png.",
    )
    p.add_argument("scene", metavar="SCENE", help="preset name or FILE.toml (see 'fipyseg scenes')")
    p.add_argument(
        "--out",
        required=True,
        type=Path,
        metavar="DIR",
        help="the study's folder (never the current folder); an earlier study of the same settings is continued",
    )
    p.add_argument("--vary", default="mesh", choices=VARY, help="what the levels refine (default mesh)")
    p.add_argument(
        "--levels",
        type=int,
        metavar="N",
        help=f"number of levels, at least {MIN_LEVELS} (default {DEFAULT_LEVELS['mesh']} for mesh, 3 otherwise)",
    )
    p.add_argument(
        "--ratio",
        type=float,
        metavar="R",
        help=f"mesh studies: cells x R per level, R >= {MIN_RATIO:g} (default {DEFAULT_RATIO:g})",
    )
    add_study_options(
        p,
        runs="levels",
        resolution="the coarsest level's resolution",
        every="at every level",
        overwrite="replace an earlier study of other settings in DIR",
    )
    add_plugin_option(p)
    return p


def main(args: argparse.Namespace) -> int:
    """Run ``fipyseg convergence`` (parsed ``args``); return the exit code (0, or 1 if a level failed)."""
    from .study import progress_mode, scheduler_executor

    settings = settings_from(args)
    jobs = args.jobs if args.jobs is not None else min(settings.levels, os.cpu_count() or 1)
    if jobs < 1:
        raise SceneError("--jobs", f"must be at least 1, got {jobs}")
    mode = progress_mode(not args.no_progress)
    try:
        with scheduler_executor(args.scheduler) as (executor, events):
            result = convergence_study(
                settings, args.out, jobs=jobs, overwrite=args.overwrite, progress=mode, executor=executor, events=events
            )
    except KeyboardInterrupt:
        levels = Path(args.out) / LEVELS_GROUP
        if not levels.is_dir():
            raise
        sys.stderr.write(
            f"fipyseg: interrupted; the finished levels are kept in {levels}: the same command finishes the study\n"
        )
        return 130
    print("\n".join(summary_lines(result)))
    failed = [lv for lv in result["levels"] if lv["status"] == "failed"]
    if failed:
        first, n = failed[0], len(result["levels"])
        rest = "the others are analysed" if len(failed) < n else "nothing to analyse"
        sys.stderr.write(
            f"fipyseg: failed: {len(failed)} of {n} levels failed (level {first['level']}: {first['message']}); "
            f"{rest} in {result['out']}\n"
        )
        return 1
    return 0


def settings_from(args: argparse.Namespace) -> Settings:
    """The study's settings from the parsed command line; :class:`SceneError` naming the option."""
    vary = args.vary
    if vary not in VARY:
        raise SceneError("--vary", f"must be one of {', '.join(VARY)}, got {vary!r}")
    levels = args.levels if args.levels is not None else DEFAULT_LEVELS[vary]
    if levels < MIN_LEVELS:
        raise SceneError("--levels", f"an observed order needs at least {MIN_LEVELS} levels, got {levels}")
    ratio = args.ratio
    if ratio is not None and vary != "mesh":
        raise SceneError("--ratio", f"applies to --vary mesh only (--vary {vary})")
    ratio = DEFAULT_RATIO if ratio is None else ratio
    if not (math.isfinite(ratio) and ratio >= MIN_RATIO):
        raise SceneError("--ratio", f"the cells must grow by at least {MIN_RATIO:g} per level, got {ratio:g}")
    assignments = (*command_line_assignments(args.plugins), *args.assignments)
    return Settings(_source(args.scene), vary, levels, args.resolution, assignments, float(ratio))


def _source(scene: str) -> str:
    """A preset name as given, a scene file as its absolute path (the same study from any folder)."""
    from .scene import SCENE_PRESETS

    if scene in SCENE_PRESETS or not Path(scene).is_file():
        return scene
    return str(Path(scene).resolve())


# -- levels ---------------------------------------------------------------------------------
def _load(settings: Settings, extra: list[str]) -> Scene:
    from .scene import load_scene

    return load_scene(settings.scene, [*LEVEL_DEFAULTS, *settings.assignments, *extra], settings.resolution)


def _is_time_dependent(scene: Scene) -> bool:
    """A scene that transports something (fines, a free surface); the others are steady solves."""
    return scene.data["segregation"]["model"] != "none" or scene.data["domain"]["model"] == "conservative_level_set"


def _fitted(settings: Settings, key: str, target: float, integer: bool) -> str:
    """The ``geometry.KEY=value`` that gives the resolved geometry ``target`` for KEY.

    A ``geometry.kind`` table without a recorded resolution has the
    resolution's factor applied to the value given: the value is corrected
    by what the first attempt resolved to.
    """
    value: float = round(target) if integer else target
    for _ in range(2):
        text = f"geometry.{key}={int(value) if integer else repr(float(value))}"
        got = float(getattr(_load(settings, [text]).geometry, key))
        if (got == round(target)) if integer else math.isclose(got, target, rel_tol=1e-9):
            return text
        value = max(1, round(value * target / got)) if integer else value * target / got
    raise SceneError("--vary", f"could not set geometry.{key} to {target:g} for a level of {settings.scene!r}")


def _mesh_levels(settings: Settings, base: Scene) -> tuple[list[list[str]], list[float | None]]:
    out: list[list[str]] = [[]]
    for k in range(1, settings.levels):
        try:
            out.append(_mesh_level(settings, base, settings.ratio**k))
        except SceneError as exc:
            if exc.field.startswith("--"):
                raise
            raise SceneError(
                "--levels",
                f"level {k} (cells x {settings.ratio**k:.3g}) is refused: {exc}; use fewer levels or a coarser "
                "--resolution",
            ) from None
    return out, [None] * len(out)  # ordered by their cells


def _mesh_level(settings: Settings, base: Scene, factor: float) -> list[str]:
    """The geometry assignments of the level with ``factor`` times the cells of the coarsest."""
    from .analysis.convergence import scene_dimension
    from .geometry import ColumnGeometry

    geo = base.geometry
    if isinstance(geo, ColumnGeometry):
        if scene_dimension(base.data) == 1:
            return [_fitted(settings, "cells_high", geo.cells_high * factor, True)]
        side = math.sqrt(factor)
        return [
            _fitted(settings, "cells_high", geo.cells_high * side, True),
            _fitted(settings, "cells_wide", geo.cells_wide * side, True),
        ]
    if hasattr(geo, "cell_size"):
        return [_fitted(settings, "cell_size", geo.cell_size / math.sqrt(factor), False)]
    raise SceneError("--vary", f"mesh: the geometry of {settings.scene!r} has no cell size to refine")


def _time_levels(settings: Settings, base: Scene) -> tuple[list[list[str]], list[float | None]]:
    from .build import build_segregation
    from .runner import resolve_t_end

    if not _is_time_dependent(base):
        raise SceneError(
            "--vary",
            f"time: {settings.scene!r} is a steady solve (it transports neither fines nor a free surface), "
            "its steps are not a time discretisation; use --vary mesh",
        )
    tc = base.data["time"]
    t_end = resolve_t_end(base, build_segregation(base))
    dt_max = tc["dt_max"] if tc["dt_max"] is not None else t_end / base.data["output"]["times"]
    dt = tc["dt"] if tc["dt"] is not None else dt_max
    out: list[list[str]] = [[]]
    for k in range(1, settings.levels):
        f = 0.5**k
        if tc["adaptive"]:
            level = [f"time.cfl={tc['cfl'] * f!r}", f"time.dt={dt * f!r}", f"time.dt_max={dt_max * f!r}"]
            if tc["flow_interval"] is not None:
                level.append(f"time.flow_interval={tc['flow_interval'] * f!r}")
        else:
            level = [f"time.dt={dt * f!r}"]
        out.append(level)
    return out, [2.0**k for k in range(settings.levels)]  # the steps double


def _coupling_levels(settings: Settings, base: Scene) -> tuple[list[list[str]], list[float | None]]:
    tc = base.data["time"]
    if tc["coupling"] != "staged" or tc["flow_sweeps"] is None:
        why = (
            f"time.coupling = {tc['coupling']!r}"
            if tc["coupling"] != "staged"
            else "its flow updates are iterated to their tolerance already (time.flow_sweeps is not set)"
        )
        raise SceneError(
            "--vary",
            f"coupling tightens capped flow updates (time.coupling = 'staged' with time.flow_sweeps); "
            f"{settings.scene!r} has {why}",
        )
    first, last = int(tc["flow_sweeps"]), int(tc["max_sweeps"])
    n = settings.levels
    sweeps = [round(first * (last / first) ** (k / (n - 1))) for k in range(n)] if last > first else []
    if len(set(sweeps)) < n:
        raise SceneError(
            "--levels",
            f"{n} coupling levels do not fit between time.flow_sweeps = {first} and time.max_sweeps = {last} "
            "(raise time.max_sweeps with --set, or use fewer levels)",
        )
    return [[]] + [[f"time.flow_sweeps={s}"] for s in sweeps[1:]], [float(s) for s in sweeps]


def level_specs(settings: Settings) -> tuple[list[RunSpec], list[Scene]]:
    """The runs of the study's levels (coarsest first) and their validated scenes.

    Raises
    ------
    SceneError
        For a bad scene, a scene the study cannot vary, or a level its
        validation refuses (e.g. too fine for the memory): one line naming the option.
    """
    from .study import RunSpec, validate_specs

    base = _load(settings, [])
    build = {"mesh": _mesh_levels, "time": _time_levels, "coupling": _coupling_levels}[settings.vary]
    try:
        extra, costs = build(settings, base)
    except SceneError as exc:
        if exc.field.startswith("--"):
            raise
        raise SceneError("--levels", f"a level of the {settings.vary} study is refused: {exc}") from None
    specs = [
        RunSpec(
            f"level_{k}",
            settings.scene,
            (*LEVEL_DEFAULTS, *settings.assignments, *more),
            settings.resolution,
            LEVELS_GROUP,
            cost,
        )
        for k, (more, cost) in enumerate(zip(extra, costs, strict=True))
    ]
    scenes = []
    for k, spec in enumerate(specs):
        try:
            scenes.extend(validate_specs([spec]))
        except SceneError as exc:
            what = ", ".join(extra[k]) or "the scene as given"
            raise SceneError(
                "--levels", f"level {k} ({what}) is refused: {exc}; use fewer levels or a coarser --resolution"
            ) from None
    return specs, scenes


# -- the output folder ----------------------------------------------------------------------
def check_study_folder(out: str | Path, settings: Settings, overwrite: bool) -> tuple[Path, bool]:
    """The resolved study folder and whether it holds this study already (:func:`fipyseg.study.check_study_folder`)."""
    from . import study

    return study.check_study_folder(out, "convergence", settings.as_dict(), overwrite)


# -- the study ------------------------------------------------------------------------------
def convergence_study(
    settings: Settings,
    out: str | Path,
    *,
    jobs: int = 1,
    overwrite: bool = False,
    progress: str = "none",
    executor: Any = None,
    events: Any = None,
) -> dict[str, Any]:
    """Run (or continue) the study of ``settings`` in ``out``, write its files; return what ``convergence.json`` holds.

    Every input is checked before anything is written (:class:`SceneError`).
    ``jobs``, ``progress``, ``executor`` and ``events`` as for :func:`fipyseg.study.run_study`.
    """
    from .study import run_study

    specs, scenes = level_specs(settings)
    from . import study

    target, continuing = check_study_folder(out, settings, overwrite)
    study.start_study_folder(target, "convergence", settings.as_dict(), continuing, [LEVELS_GROUP])
    outcomes = run_study(
        specs, target, jobs=jobs, progress=progress, executor=executor, events=events, scenes=scenes
    )
    return write_results(target, settings, outcomes)


def write_results(target: Path, settings: Settings, outcomes: list[RunOutcome]) -> dict[str, Any]:
    """Analyse the level folders of ``outcomes`` and write the study's files into ``target``."""
    from .analysis.convergence import (
        FS_THREE_LEVELS,
        analyse,
        level_columns,
        level_row,
        plot_error_vs_wall,
        plot_outlet_uncertainty,
        read_level,
    )
    from .output import json_text

    levels, messages = [], []
    for o in outcomes:
        level, message = None, o.message
        if o.ok:
            try:
                level = read_level(o.folder)
            except ValueError as exc:
                message = str(exc)
        levels.append(level)
        messages.append(message)
    rows = [level_row(k, lv, settings.vary, m) for k, (lv, m) in enumerate(zip(levels, messages, strict=True))]
    columns = level_columns(levels)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    writer.writerows([_cell(row.get(c)) for c in columns] for row in rows)
    write_text_atomic(target / "convergence.csv", buf.getvalue())

    result = analyse(levels, settings.vary, FORMAL_ORDER)
    level_entries = []
    for k, (o, lv, row, m) in enumerate(zip(outcomes, levels, rows, messages, strict=True)):
        entry = {
            "level": k,
            "folder": o.folder.relative_to(target).as_posix(),
            "status": o.status if lv is not None else "failed",
            "message": m or None,
            "assignments": list(o.spec.assignments[len(LEVEL_DEFAULTS) + len(settings.assignments) :]),
            **{c: row.get(c) for c in columns if c != "level"},
        }
        if lv is not None:
            entry["unconverged_flow_updates"] = lv.summary.get("unconverged_flow_updates")
        level_entries.append(entry)
    got = [lv for lv in levels if lv is not None]
    figures: dict[str, str | None] = {}
    title = f"{settings.scene}: {settings.vary} study"
    err_png = plot_error_vs_wall(result, target / "error_vs_time.png", title)
    if err_png is None:
        (target / "error_vs_time.png").unlink(missing_ok=True)
    figures["error_vs_time.png"] = None if err_png else "not written: no level has a positive error"
    outlet_png = plot_outlet_uncertainty(got, result, target / "outlet_uncertainty.png", title) if got else None
    if outlet_png is None:
        (target / "outlet_uncertainty.png").unlink(missing_ok=True)
        kind = got[-1].kind if got else ""
        figures["outlet_uncertainty.png"] = (
            "not written: the sheared column has no outlet curve; its error against the exact solution is in "
            "error_vs_time.png"
            if kind == "column"
            else "not written: no outlet curve"
        )
    else:
        figures["outlet_uncertainty.png"] = None
    data = {
        "scene": settings.scene,
        "vary": settings.vary,
        "settings": settings.as_dict(),
        "out": str(target),
        "levels": level_entries,
        "fs": FS_THREE_LEVELS,
        "formal_order": FORMAL_ORDER,
        **result,
        "figures_not_written": {k: v for k, v in figures.items() if v},
    }
    write_text_atomic(target / "convergence.json", json_text(data))
    return data


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return "" if not math.isfinite(value) else f"{value:.10g}"
    return str(value)


def summary_lines(result: dict[str, Any]) -> list[str]:
    """What the command prints: a line per level, the orders, the GCI of the outlet curve, the files."""
    lines = []
    for lv in result["levels"]:
        if lv["status"] == "failed":
            lines.append(f"level {lv['level']}: failed: {lv['message']}")
            continue
        lines.append(
            f"level {lv['level']}: {lv['cells']} cells, h = {lv['h']:.4g}, {lv['steps']} steps, "
            f"{lv['wall_s']:.1f} s ({lv['status']})"
        )
    order = result["observed_order"].get("overall", {})
    over = order.get("over") or []
    what = f" (over {over[0]}..{over[-1]})" if len(over) > 1 else (f" ({over[0]})" if over else "")
    if order.get("value") is not None:
        lines.append(f"observed order{what}: {order['value']:.3g}")
    else:
        lines.append(f"observed order{what}: none ({order.get('reason')})")
    if result.get("order_against_exact"):
        text = ", ".join("--" if p is None else f"{p:.3g}" for p in result["order_against_exact"])
        lines.append(f"order against the exact solution, level by level: {text}")
    gcis = [(k, v) for k, v in result["gci"].items() if k.startswith("s") and k[1:].isdigit() and v is not None]
    if gcis:
        k, v = max(gcis, key=lambda kv: kv[1])
        lines.append(f"GCI of the finest outlet curve: at most {v:.3g} ({k}); {len(gcis)} samples with a GCI")
    written = [f for f in FILES[1:] if f not in result.get("figures_not_written", {})]
    lines.append(f"results: {Path(result['out']) / FILES[0]}, {', '.join(written)}")
    return lines
