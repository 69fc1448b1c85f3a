"""``fipyseg compare``: every combination of submodel choices on every scene, scored against reference curves.

``--grid KEY=V1,V2,...`` (repeatable) spans the combinations, e.g.
``segregation.percolation=combined,fan,hajra`` and
``segregation.k_law=constant,linear``; every combination runs on every
scene (in parallel up to ``--jobs``), each a run folder
``DIR/runs/<scene>/<combination>/`` of :mod:`fipyseg.study`, reused when
the command is run again. A combination whose resolved scene is that of an
earlier one (a K law given to a percolation model that has no K, say) is
not run again: it is listed as skipped, with the keys that do not apply.

Each scene's outlet curve is scored against its reference:
``--reference SCENE=FILE.csv`` (columns ``mass_discharged,
normalized_fines``), else the DEM mean curve a DEM preset ships. The
analysis reads the run folders only and writes ``DIR/comparison.csv`` (one
row per combination and scene), ``DIR/comparison.md`` (ranked by NRMSE per
scene) and one overlay plot per scene, ``DIR/overlay_<scene>.png``.
"""

from __future__ import annotations

import argparse
import csv
import io
import itertools
import json
import math
import os
import re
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

#: every run of a comparison writes no VTK fields and no figures of its own (the overlays are the study's)
RUN_DEFAULTS = ("output.fields=false", "output.figures=false")
RUNS_GROUP = "runs"
COLUMNS = (
    "scene",
    "percolation",
    "k_law",
    "diffusion",
    "parameters",
    "nrmse",
    "max_abs_deviation",
    "first_normalized_fines",
    "last_normalized_fines",
    "fines_conservation_error",
    "solids_conservation_error",
    "wall_s",
    "steps",
    "status",
    "message",
    "reference",
    "folder",
)


@dataclass(frozen=True)
class Settings:
    """What a comparison runs: scenes, the grid of values, references, and the values every run shares."""

    scenes: tuple[str, ...]
    grid: tuple[tuple[str, tuple[str, ...]], ...]
    references: tuple[tuple[str, str], ...]
    resolution: str | None
    assignments: tuple[str, ...]

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready (lists, not tuples: what a re-run compares with the recorded settings)."""
        return json.loads(json.dumps(asdict(self)))

    def reference_of(self, scene: str) -> str | None:
        return dict(self.references).get(scene)


@dataclass(frozen=True)
class Combination:
    """One combination of grid values on one scene; ``skipped`` names the earlier one it equals."""

    scene: str
    values: tuple[tuple[str, str], ...]
    spec: RunSpec
    skipped: str = ""
    #: grid keys the resolved scene does not hold (they do not apply to it)
    dropped: tuple[str, ...] = ()

    @property
    def label(self) -> str:
        """The values, keys by their last part (``percolation=fan, k_law=linear``)."""
        return ", ".join(f"{k.rsplit('.', 1)[-1]}={v}" for k, v in self.values) or "(as the scene is)"


# -- the command line -----------------------------------------------------------------------
def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add ``fipyseg compare`` to the command line's sub-commands."""
    p = subparsers.add_parser(
        "compare",
        help="run every combination of submodel choices on every scene and rank them against reference curves",
        description="Runs every combination of the --grid values on every SCENE into DIR/runs/<scene>/<combination>/ "
        "(reused when the command is run again; combinations whose scene equals an earlier one's are skipped and "
        "listed), scores each outlet curve against the scene's reference (--reference, else the DEM mean of a DEM "
        "preset), and writes DIR/comparison.csv, comparison.md (ranked by NRMSE) and overlay_<scene>.png.",
    )
    p.add_argument("scenes", nargs="+", metavar="SCENE", help="preset names or FILE.toml (see 'fipyseg scenes')")
    p.add_argument(
        "--out",
        required=True,
        type=Path,
        metavar="DIR",
        help="the comparison's folder (never the current folder); an earlier comparison of the same settings is "
        "continued",
    )
    p.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=V1,V2,...",
        help="a scene key and the values to try (repeatable: every combination runs), "
        "e.g. segregation.percolation=combined,fan",
    )
    p.add_argument(
        "--reference",
        action="append",
        default=[],
        metavar="SCENE=FILE.csv",
        help="the reference outlet curve of SCENE (columns mass_discharged,normalized_fines); "
        "default: the DEM mean of a DEM preset",
    )
    add_study_options(
        p,
        runs="runs",
        resolution="the resolution of every run",
        every="in every run",
        overwrite="replace an earlier comparison of other settings in DIR",
    )
    add_plugin_option(p)
    return p


def main(args: argparse.Namespace) -> int:
    """Run ``fipyseg compare`` (parsed ``args``); the exit code (0, or 1 if a run failed)."""
    from .study import progress_mode, scheduler_executor

    settings = settings_from(args)
    combos, scenes = combinations(settings)
    runs = sum(1 for c in combos if not c.skipped)
    jobs = args.jobs if args.jobs is not None else min(runs, os.cpu_count() or 1)
    if jobs < 1:
        raise SceneError("--jobs", f"must be at least 1, got {jobs}")
    try:
        with scheduler_executor(args.scheduler) as (executor, events):
            result = compare_study(
                settings,
                args.out,
                jobs=jobs,
                overwrite=args.overwrite,
                progress=progress_mode(not args.no_progress),
                executor=executor,
                events=events,
                prepared=(combos, scenes),
            )
    except KeyboardInterrupt:
        runs_dir = Path(args.out) / RUNS_GROUP
        if not runs_dir.is_dir():
            raise
        sys.stderr.write(
            f"fipyseg: interrupted; the finished runs are kept in {runs_dir}: "
            "the same command finishes the comparison\n"
        )
        return 130
    print("\n".join(summary_lines(result)))
    failed = [r for r in result["rows"] if r["status"] == "failed"]
    if failed:
        sys.stderr.write(
            f"fipyseg: failed: {len(failed)} of {runs} runs failed ({failed[0]['scene']}, {failed[0]['parameters']}: "
            f"{failed[0]['message']}); the others are in {result['out']}\n"
        )
        return 1
    return 0


def parse_grid(items: list[str]) -> tuple[tuple[str, tuple[str, ...]], ...]:
    """``["KEY=V1,V2", ...]`` as ``((KEY, (V1, V2)), ...)``; :class:`SceneError` naming ``--grid``."""
    grid: list[tuple[str, tuple[str, ...]]] = []
    for item in items:
        key, sep, values = item.partition("=")
        key = key.strip()
        parts = tuple(v.strip() for v in values.split(","))
        if not sep or not key or not all(parts):
            raise SceneError("--grid", f"expected KEY=V1,V2,... with no empty value, got {item!r}")
        if any(key == k for k, _ in grid):
            raise SceneError("--grid", f"{key!r} is given twice")
        if len(set(parts)) != len(parts):
            raise SceneError("--grid", f"{key!r} lists a value twice: {values!r}")
        grid.append((key, parts))
    return tuple(grid)


def settings_from(args: argparse.Namespace) -> Settings:
    """The comparison's settings from the parsed command line; :class:`SceneError` naming the option."""
    from .convergence import _source

    scenes = tuple(_source(s) for s in args.scenes)
    if len(set(scenes)) != len(scenes):
        raise SceneError("SCENE", "a scene is named twice")
    references: list[tuple[str, str]] = []
    for item in args.reference:
        scene, sep, path = item.partition("=")
        scene = _source(scene.strip()) if sep else ""
        if not sep or not path:
            raise SceneError("--reference", f"expected SCENE=FILE.csv, got {item!r}")
        if scene not in scenes:
            raise SceneError("--reference", f"{item.partition('=')[0]!r} is not one of the scenes compared")
        if any(scene == s for s, _ in references):
            raise SceneError("--reference", f"{scene!r} has two references")
        references.append((scene, str(Path(path).resolve())))
    for _, path in references:
        _read_reference(path)
    assignments = (*command_line_assignments(args.plugins), *args.assignments)
    return Settings(scenes, parse_grid(args.grid), tuple(references), args.resolution, tuple(assignments))


def _read_reference(path: str) -> tuple[Any, Any]:
    from .analysis.curves import read_curve

    try:
        return read_curve(path)
    except (OSError, ValueError) as exc:
        raise SceneError("--reference", str(exc).splitlines()[0]) from None


# -- the runs -------------------------------------------------------------------------------
def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9.]+", "-", text).strip("-")[:80] or "scene"


def scene_slugs(scenes: tuple[str, ...]) -> dict[str, str]:
    """A folder name per scene: its preset name or file stem, made unique with ``-2``, ``-3``, ..."""
    out: dict[str, str] = {}
    for scene in scenes:
        base = _slug(Path(scene).stem if scene.endswith(".toml") else scene)
        name, k = base, 1
        while name in out.values():
            k += 1
            name = f"{base}-{k}"
        out[scene] = name
    return out


def _holds(data: dict[str, Any], key: str) -> bool:
    node: Any = data
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return False
        node = node[part]
    return True


def combinations(settings: Settings) -> tuple[list[Combination], dict[RunSpec, Scene]]:
    """Every combination of the grid on every scene, and the validated scene of each one that runs.

    Raises
    ------
    SceneError
        For a bad scene or value: one line naming the scene and the combination.
    """
    from .study import RunSpec, resolved_scene, validate_specs

    keys = [k for k, _ in settings.grid]
    products = list(itertools.product(*(values for _, values in settings.grid)))
    combos: list[Combination] = []
    scenes: dict[RunSpec, Scene] = {}
    slugs = scene_slugs(settings.scenes)
    for source in settings.scenes:
        seen: dict[str, str] = {}  # resolved scene (JSON) -> the label of the combination that runs it
        group = f"{RUNS_GROUP}/{slugs[source]}"
        for k, values in enumerate(products):
            pairs = tuple(zip(keys, values, strict=True))
            name = f"{k:02d}-" + _slug("_".join(f"{key.rsplit('.', 1)[-1]}-{v}" for key, v in pairs) or "scene")
            spec = RunSpec(
                name,
                source,
                (*RUN_DEFAULTS, *settings.assignments, *(f"{key}={v}" for key, v in pairs)),
                settings.resolution,
                group,
            )
            combo = Combination(source, pairs, spec)
            try:
                (scene,) = validate_specs([spec])
            except SceneError as exc:
                raise SceneError(exc.field, f"{exc.message} (scene {source}, {combo.label})") from None
            data = resolved_scene(scene)
            dropped = [key for key in keys if not _holds(data, key)]
            fingerprint = json.dumps(data, sort_keys=True, default=str)
            if fingerprint in seen:
                why = f"the same scene as {seen[fingerprint]}"
                if dropped:
                    why += f" ({', '.join(dropped)} does not apply)"
                combos.append(Combination(source, pairs, spec, skipped=why, dropped=tuple(dropped)))
                continue
            seen[fingerprint] = combo.label
            combos.append(Combination(source, pairs, spec, dropped=tuple(dropped)))
            scenes[spec] = scene
    return combos, scenes


def check_study_folder(out: str | Path, settings: Settings, overwrite: bool) -> tuple[Path, bool]:
    """The resolved folder and whether it holds this comparison already (:func:`fipyseg.study.check_study_folder`)."""
    from . import study

    return study.check_study_folder(out, "compare", settings.as_dict(), overwrite)


def compare_study(
    settings: Settings,
    out: str | Path,
    *,
    jobs: int = 1,
    overwrite: bool = False,
    progress: str = "none",
    executor: Any = None,
    events: Any = None,
    prepared: tuple[list[Combination], dict[RunSpec, Scene]] | None = None,
) -> dict[str, Any]:
    """Run (or continue) the comparison of ``settings`` in ``out`` and write its files; what it found.

    Every input is checked before anything is written (:class:`SceneError`).
    ``jobs``, ``progress``, ``executor`` and ``events`` as for :func:`fipyseg.study.run_study`.
    """
    from . import study

    combos, scenes = prepared if prepared is not None else combinations(settings)
    target, continuing = check_study_folder(out, settings, overwrite)
    study.start_study_folder(target, "compare", settings.as_dict(), continuing, [RUNS_GROUP])
    to_run = [c.spec for c in combos if not c.skipped]
    outcomes = study.run_study(
        to_run,
        target,
        jobs=jobs,
        progress=progress,
        executor=executor,
        events=events,
        scenes=[scenes[s] for s in to_run],
    )
    return write_results(target, settings, combos, {o.spec: o for o in outcomes})


# -- the analysis (result files only) -------------------------------------------------------
def _reference_path(settings: Settings, scene: str) -> str | None:
    given = settings.reference_of(scene)
    if given is not None:
        return given
    from .dem import reference_curve

    try:
        path = reference_curve(scene)
    except (KeyError, ValueError, FileNotFoundError):
        return None
    return str(path) if path.is_file() else None


def score_run(folder: Path, reference: str | None) -> dict[str, Any]:
    """What a run folder's ``summary.json`` and ``outlet.csv`` say, scored against ``reference`` (or not)."""
    from .analysis.curves import compare_curves, read_curve, read_outlet

    summary = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
    out: dict[str, Any] = {
        "fines_conservation_error": summary.get("fines_conservation_error"),
        "solids_conservation_error": summary.get("solids_conservation_error"),
        "wall_s": summary.get("runtime_s"),
        "steps": summary.get("steps"),
        "curve": None,
    }
    outlet = folder / "outlet.csv"
    rows = read_outlet(outlet) if outlet.is_file() else []
    if rows:
        fines = [r[3] for r in rows]
        out.update(
            max_abs_deviation=max(abs(f - 1.0) for f in fines),
            first_normalized_fines=fines[0],
            last_normalized_fines=fines[-1],
            curve=rows,
        )
        if reference is not None:
            out["nrmse"] = compare_curves(rows, *read_curve(reference))["nrmse_percent"]
    return out


def write_results(
    target: Path, settings: Settings, combos: list[Combination], outcomes: dict[RunSpec, RunOutcome]
) -> dict[str, Any]:
    """Score every run folder of the comparison and write ``comparison.csv``, ``comparison.md`` and the overlays."""
    rows: list[dict[str, Any]] = []
    curves: dict[str, list[tuple[str, Any]]] = {}
    for combo in combos:
        reference = _reference_path(settings, combo.scene)
        row: dict[str, Any] = {c: "" for c in COLUMNS}
        row.update(scene=combo.scene, parameters="; ".join(f"{k}={v}" for k, v in combo.values))
        row["reference"] = Path(reference).name if reference else ""
        if combo.skipped:
            row.update(status="skipped", message=combo.skipped)
            rows.append(row)
            continue
        outcome = outcomes[combo.spec]
        message = outcome.message or (f"{', '.join(combo.dropped)} does not apply" if combo.dropped else "")
        row.update(status=outcome.status, message=message, folder=str(outcome.folder.relative_to(target)))
        scene_toml = outcome.folder / "scene.toml"
        if outcome.status != "failed" and (outcome.folder / "summary.json").is_file():
            import tomllib

            seg = tomllib.loads(scene_toml.read_text(encoding="utf-8")).get("segregation", {})
            row.update(percolation=seg.get("percolation", ""), k_law=seg.get("k_law", ""))
            row["diffusion"] = seg.get("diffusion", "")
            scored = score_run(outcome.folder, reference)
            curve = scored.pop("curve")
            row.update({k: v for k, v in scored.items() if k in row})
            if curve:
                curves.setdefault(combo.scene, []).append((combo.label, curve))
        rows.append(row)
    write_text_atomic(target / "comparison.csv", _csv(rows))
    write_text_atomic(target / "comparison.md", _markdown(settings, rows))
    plots = []
    slugs = scene_slugs(settings.scenes)
    for scene, lines in curves.items():
        plots.append(str(_overlay(target, slugs[scene], scene, lines, _reference_path(settings, scene))))
    return {"out": str(target), "rows": rows, "plots": plots}


def _value(v: Any) -> str:
    if v is None or v == "":
        return ""
    if isinstance(v, float):
        return f"{v:.6g}" if math.isfinite(v) else ""
    return str(v)


def _csv(rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(COLUMNS), lineterminator="\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: _value(row[k]) for k in COLUMNS})
    return buf.getvalue()


def _rank_key(row: dict[str, Any]) -> tuple[int, float]:
    nrmse = row.get("nrmse")
    return (0, float(nrmse)) if isinstance(nrmse, float) and math.isfinite(nrmse) else (1, 0.0)


def _markdown(settings: Settings, rows: list[dict[str, Any]]) -> str:
    lines = ["# Comparison", "", "Written by `fipyseg compare`; ranked by NRMSE against each scene's reference.", ""]
    cols = ("rank", "parameters", "percolation", "k_law", "diffusion", "nrmse", "max_abs_deviation", "status")
    for scene in settings.scenes:
        mine = [r for r in rows if r["scene"] == scene]
        ref = next((r["reference"] for r in mine if r["reference"]), "")
        lines += [f"## {scene}", "", f"Reference: {ref or 'none (no NRMSE)'}.", ""]
        lines += ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
        ran = sorted((r for r in mine if r["status"] != "skipped"), key=_rank_key)
        for k, r in enumerate(ran, 1):
            cells = [str(k) if r["status"] != "failed" else "–"] + [_value(r[c]) or "–" for c in cols[1:]]
            lines.append("| " + " | ".join(cells) + " |")
        skipped = [r for r in mine if r["status"] == "skipped"]
        if skipped:
            lines += ["", "Skipped:", ""] + [f"- {r['parameters']}: {r['message']}" for r in skipped]
        lines.append("")
    return "\n".join(lines)


def _overlay(target: Path, slug: str, scene: str, lines: list[tuple[str, Any]], reference: str | None) -> Path:
    from .analysis.curves import read_curve, sample_midpoints
    from .output import OutletCurve, plot_outlet_curves

    curves = [OutletCurve(label, *sample_midpoints(rows), fmt="o-", markersize=3) for label, rows in lines]
    if reference is not None:
        x, y = read_curve(reference)
        curves.append(OutletCurve(f"reference ({Path(reference).name})", x, y, fmt="k-", markersize=None))
    return plot_outlet_curves(curves, target / f"overlay_{slug}.png", title=scene)


def summary_lines(result: dict[str, Any]) -> list[str]:
    """What the command prints: the best combination per scene and where the files are."""
    out = []
    for scene in dict.fromkeys(r["scene"] for r in result["rows"]):
        ran = sorted((r for r in result["rows"] if r["scene"] == scene and r["status"] != "skipped"), key=_rank_key)
        best = ran[0] if ran else None
        skipped = sum(1 for r in result["rows"] if r["scene"] == scene and r["status"] == "skipped")
        if best is not None and isinstance(best.get("nrmse"), float):
            out.append(
                f"{scene}: best {best['parameters'] or '(as the scene is)'} at NRMSE {best['nrmse']:.3g} % "
                f"({len(ran)} runs, {skipped} skipped)"
            )
        else:
            out.append(f"{scene}: {len(ran)} runs, {skipped} skipped, no reference to rank them")
    out.append(f"comparison.csv, comparison.md and the overlays are in {result['out']}")
    return out
