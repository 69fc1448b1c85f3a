"""Benchmark: the default scene of ``make run``, a whole discharge at the default resolution.

``short-funnel-r4.3-w0.20`` (planar, default resolution) run exactly as
``make run`` runs it — all submodels, outlet samples, maps, fields and
checkpoints — from the filled silo until the discharge stops (95 %
discharged, or the outflow stalls). Reported per run: cells, steps, wall
time, time per step, how far the silo emptied and why it stopped, the number
of flow updates and how the wall time splits between the submodels (their
sweeps, timed around each submodel's ``sweep``). The issue's target is a
finished run in under 10 minutes on this 2-core machine.

Run it through ``make bench`` (``bench/run_all.py``), or directly::

    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_default_scene.py --repeat 1

A run takes minutes; ``--repeat N`` reports the median of N runs. It writes its
section of ``docs/performance.md`` and the raw numbers as JSON.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import shutil
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_species import _load_average, command_line, machine_info, machine_lines, publish  # noqa: E402

from fipyseg.physics.flow import NavierStokes  # noqa: E402
from fipyseg.runner import build_run, run_scene  # noqa: E402
from fipyseg.scene import load_scene  # noqa: E402

SECTION_HEADING = "## The default scene: a whole discharge (bench/bench_default_scene.py)"
SCENE = "short-funnel-r4.3-w0.20"
TARGET_S = 600.0


def _timed_build(timings: dict[str, float], info: dict[str, str]) -> Any:
    """``build_run`` with every submodel's ``sweep`` timed into ``timings`` (s, by submodel name).

    ``info["species_solver"]``: the class of the fines' linear solver.
    """

    def wrapped(*args: Any, **kwargs: Any) -> Any:
        run = build_run(*args, **kwargs)
        for sm in run.manager.submodels:
            original = sm.sweep

            def timed(dt: float, _orig: Any = original, _name: str = sm.name) -> float:
                start = time.perf_counter()
                try:
                    return _orig(dt)
                finally:
                    timings[_name] = timings.get(_name, 0.0) + time.perf_counter() - start

            sm.sweep = timed
        solver = run.manager.submodel("fines_transport").solver
        info["species_solver"] = f"{type(solver).__module__}.{type(solver).__name__}"
        info["flow_solver"] = flow_solver(run)
        return run

    return wrapped


def flow_solver(run: Any) -> str:
    """Which direct solver factorises the run's flow system, and its library."""
    from fipyseg.solvers import BACKENDS

    ns = next(sm for sm in run.manager.submodels if isinstance(sm, NavierStokes))
    return BACKENDS[ns.backend].version()


def measure_once(
    resolution: str, keep: Path | None = None, scene_name: str = SCENE, sets: Sequence[str] = ()
) -> dict[str, Any]:
    """One whole discharge of the default scene; its summary numbers and the split of the wall time.

    ``keep``: a new folder to copy the run's results into (outlet.csv, figures, fields).
    ``scene_name``, ``sets``: another discharge preset, and ``--set`` assignments.
    """
    import fipyseg.runner as runner

    timings: dict[str, float] = {}
    info: dict[str, str] = {}
    original = runner.build_run
    runner.build_run = _timed_build(timings, info)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            scene = load_scene(scene_name, list(sets), resolution)
            start = time.perf_counter()
            summary = run_scene(scene, Path(tmp) / "run")
            wall = time.perf_counter() - start
            if keep is not None:
                shutil.copytree(Path(tmp) / "run", keep)
    finally:
        runner.build_run = original
    return {
        "species_solver": info.get("species_solver", "?"),
        "flow_solver": info.get("flow_solver", "?"),
        "wall_s": wall,
        "cells": summary["cells"],
        "steps": summary["steps"],
        "time_per_step_s": wall / summary["steps"],
        "fraction_discharged": summary.get("fraction_discharged"),
        "stop_reason": summary.get("stop_reason"),
        "discharge_time_s": summary.get("discharge_time_s"),
        "flow_updates": summary.get("flow_updates"),
        "unconverged_flow_updates": summary.get("unconverged_flow_updates"),
        "sweep_s": timings,
    }


def finish(
    results: dict[str, Any], render_fn: Callable[[dict[str, Any]], str], out: Path, heading: str, json_path: Path | None
) -> int:
    """Record the end load and the runs' solvers in ``results["machine"]``, print and publish the section.

    ``render_fn(results) -> str``: the section's markdown, made after the machine record is complete.
    """
    machine = results["machine"]
    machine["load_average_end"] = _load_average()
    machine["species_solver"] = results["runs"][0]["species_solver"]
    machine["flow_solver"] = results["runs"][0]["flow_solver"]
    section = render_fn(results)
    print(section)
    publish(out, heading, section, json_path, results)
    return 0


def render(results: dict[str, Any]) -> str:
    """The markdown section."""
    runs = results["runs"]
    wall = statistics.median(r["wall_s"] for r in runs)
    first = runs[0]
    verdict = "meets" if wall < TARGET_S else "misses"
    lines = [
        SECTION_HEADING,
        "",
        f"Measured {results['date']} with `{results['command']}`: `{SCENE}` at the "
        f"{results['resolution']} resolution, run as `make run` runs it (outlet samples, maps, fields, "
        "checkpoints), from the filled silo until the discharge stops.",
        "",
        "Machine:",
        "",
        *machine_lines(results["machine"]),
        "",
        "| run | cells | steps | wall (s) | per step (s) | discharged | stop | flow updates (unconverged) |",
        "|---:|---:|---:|---:|---:|---:|---|---:|",
    ]
    for i, r in enumerate(runs, 1):
        lines.append(
            f"| {i} | {r['cells']} | {r['steps']} | {r['wall_s']:.0f} | {r['time_per_step_s']:.3f} | "
            f"{r['fraction_discharged']:.1%} | {r['stop_reason']} | {r['flow_updates']} "
            f"({r['unconverged_flow_updates']}) |"
        )
    total = sum(first["sweep_s"].values())
    lines += [
        "",
        "Where the wall time of run 1 goes (the submodels' sweeps; the rest is observers, output and set-up):",
        "",
        "| submodel | s | share of the wall time |",
        "|---|---:|---:|",
    ]
    for name, s in sorted(first["sweep_s"].items(), key=lambda kv: -kv[1]):
        lines.append(f"| {name} | {s:.0f} | {s / first['wall_s']:.0%} |")
    lines.append(f"| other | {first['wall_s'] - total:.0f} | {(first['wall_s'] - total) / first['wall_s']:.0%} |")
    lines += [
        "",
        f"Target (issue: whole discharges): the default scene finishes in under {TARGET_S / 60:.0f} minutes. "
        f"Median wall time {wall:.0f} s over {len(runs)} run(s): this {verdict} the target.",
    ]
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the default scene ``--repeat`` times and write the section."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=1)
    p.add_argument("--resolution", default="default", choices=("coarse", "default", "fine"))
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "performance.md")
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--keep", type=Path, default=None, help="copy the results of the runs into KEEP/run_N")
    args = p.parse_args(argv)
    if args.keep is not None and args.keep.exists():
        p.error(f"--keep: {args.keep} exists; give a new folder")
    results: dict[str, Any] = {
        "date": _dt.date.today().isoformat(),
        "command": command_line(sys.argv[1:] if argv is None else list(argv), __file__),
        "resolution": args.resolution,
        "machine": {**machine_info(), "load_average_start": _load_average()},
        "runs": [],
    }
    for i in range(args.repeat):
        r = measure_once(args.resolution, None if args.keep is None else args.keep / f"run_{i + 1}")
        results["runs"].append(r)
        print(f"run {i + 1}: {r['cells']} cells, {r['steps']} steps, {r['wall_s']:.0f} s", flush=True)
    return finish(results, render, args.out, SECTION_HEADING, args.json)


if __name__ == "__main__":
    raise SystemExit(main())
