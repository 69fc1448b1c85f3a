"""Benchmark: how right a silo discharge is, from mesh studies (Roache's GCI per outlet sample).

For each studied scene a ``fipyseg convergence SCENE --vary mesh`` study of
three levels (cells x 2 per level) is run whose *finest* level is the named
resolution under test (``--target``): ``default`` starts the study at
``coarse`` (cell size 2h, sqrt(2)h, h), ``fine`` at ``default``. Reported,
from the study's own ``convergence.json`` (nothing is computed twice):

- per outlet sample of the finest level up to 90 % discharged: the
  normalised fines, the observed order, Roache's GCI (relative, Fs = 1.25
  with an observed order; Fs = 3 and the formal order 1 for an oscillatory
  sample; none for a divergent one) and its band;
- per study: the largest GCI up to 90 % discharged (the issue's goal:
  <= 0.05 on every sample, with no sample lacking one), the overall order,
  the finest level's wall time (goal: <= 15 min for one discharge) and how
  every level ended;
- the cost against cells at fixed physical time: each level's wall time per
  simulated second against its cells, fitted as ``cost = a N^p`` by
  least squares in log-log (:func:`scipy.stats.linregress`; goal p <= 1.3).

The scenes are ``short-funnel-r4.3-w0.20`` (the default scene) and
``short-mass-r4.3-w0.20`` at ``--target``; with ``--target fine`` the
default scene is also studied at ``default`` (the default resolution's GCI).

It writes, into ``--out`` (default ``docs/generated/``; ``bench/run_all.py``
passes it), files that the documentation includes, so no number is typed
into the docs:

- ``convergence_gci.csv``: one row per (study, outlet sample);
- ``convergence_studies.csv``: one row per study;
- ``convergence_cost.csv``: one row per level (cells, wall time, simulated time);
- ``convergence_bench.inc``: the same as Markdown, with the command and the machine
  (included by ``docs/performance.md``; ``.inc`` so that Sphinx does not build it as a page).

The levels are kept in ``--work`` (default ``bench/results/convergence/``)
and reused when the benchmark is run again (:mod:`fipyseg.study`), so an
interrupted benchmark finishes with the levels it lacks. The full benchmark
(``--target fine``, whole discharges) is hours of work on the 2-core machine;
the cheapest configuration that exercises everything::

    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_convergence.py --target default \\
        --scenes short-funnel-r4.3-w0.20 --stop-fraction 0.5
"""

from __future__ import annotations

import argparse
import csv
import datetime as _dt
import io
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_species import _load_average, command_line, machine_info, machine_lines  # noqa: E402

from fipyseg.analysis.convergence import OVERALL_UP_TO  # noqa: E402
from fipyseg.convergence import Settings, convergence_study  # noqa: E402

SCENES = ("short-funnel-r4.3-w0.20", "short-mass-r4.3-w0.20")
DEFAULT_SCENE = "short-funnel-r4.3-w0.20"
#: the coarsest level of a 3-level, cells x 2 study whose finest level is the key's resolution
COARSEST_FOR = {"default": "coarse", "fine": "default"}
LEVELS = 3
RATIO = 2.0
#: the issue's goals
GCI_GOAL = 0.05
WALL_GOAL_S = 15 * 60.0
COST_EXPONENT_GOAL = 1.3


def study_plan(target: str, scenes: Sequence[str]) -> list[tuple[str, str]]:
    """The (scene, target resolution) pairs to study: ``scenes`` at ``target``, and the default scene at
    ``default`` when the target is finer."""
    plan = [(s, target) for s in scenes]
    if target != "default" and DEFAULT_SCENE in scenes:
        plan.append((DEFAULT_SCENE, "default"))
    return plan


def run_one(scene: str, target: str, assignments: Sequence[str], work: Path, jobs: int) -> dict[str, Any]:
    """Run (or continue) one mesh study; return its ``convergence.json`` content.

    The study's folder is ``work/SCENE_TARGET``; one holding a study of other
    settings (another ``--stop-fraction`` or ``--set``) is refused, not replaced.
    """
    settings = Settings(scene, "mesh", LEVELS, COARSEST_FOR[target], tuple(assignments), RATIO)
    out = work / f"{scene}_{target}"
    return convergence_study(settings, out, jobs=jobs, progress="lines")


def cost_fit(levels: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """``wall / simulated time = a N^p`` fitted over finished levels: p, its standard error, a (s/s)."""
    from scipy.stats import linregress

    pts = [
        (lv["cells"], lv["wall_s"] / lv["discharge_time_s"])
        for lv in levels
        if lv.get("status") != "failed" and lv.get("discharge_time_s") and lv.get("wall_s")
    ]
    if len({n for n, _ in pts}) < 2:
        return {"p": None, "p_stderr": None, "a": None, "points": pts}
    fit = linregress([math.log(n) for n, _ in pts], [math.log(c) for _, c in pts])
    return {"p": float(fit.slope), "p_stderr": float(fit.stderr), "a": float(math.exp(fit.intercept)), "points": pts}


def study_rows(scene: str, target: str, result: dict[str, Any]) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """One study's summary row and its per-sample rows (finest level, up to 90 % discharged)."""
    from fipyseg.analysis.convergence import read_level

    out = Path(result["out"])
    finest = result["levels"][-1]
    samples: list[dict[str, Any]] = []
    if finest["status"] != "failed":
        level = read_level(out / finest["folder"])
        for k, (x, y) in enumerate(level.samples):
            if x > OVERALL_UP_TO:
                break
            name = f"s{k + 1}"
            q = result["quantities"].get(name, {})
            samples.append(
                {
                    "scene": scene,
                    "resolution": target,
                    "sample": k + 1,
                    "mass_discharged": x,
                    "normalised_fines": y,
                    "observed_order": q.get("observed_order", {}).get("value"),
                    "gci": result["gci"].get(name),
                    "gci_band": result["gci_band"].get(name),
                    "basis": q.get("gci_basis") or q.get("observed_order", {}).get("reason"),
                }
            )
    gcis = [s["gci"] for s in samples]
    worst = max((g for g in gcis if g is not None), default=None)
    missing = sum(g is None for g in gcis)
    fit = cost_fit(result["levels"])
    overall = result["observed_order"].get("overall", {})
    row = {
        "scene": scene,
        "resolution": target,
        "cells": " / ".join(str(lv.get("cells", "-")) for lv in result["levels"]),
        "wall_s": " / ".join(f"{lv['wall_s']:.0f}" if lv.get("wall_s") else "-" for lv in result["levels"]),
        "finest_wall_s": finest.get("wall_s"),
        "fraction_discharged": finest.get("fraction_discharged"),
        "samples": len(samples),
        "samples_without_gci": missing,
        "max_gci": worst,
        "gci_goal_met": bool(samples) and missing == 0 and worst is not None and worst <= GCI_GOAL,
        "wall_goal_met": finest.get("wall_s") is not None and finest["wall_s"] <= WALL_GOAL_S,
        "overall_order": overall.get("value"),
        "overall_reason": overall.get("reason"),
        "cost_exponent": fit["p"],
        "cost_exponent_stderr": fit["p_stderr"],
        "unconverged_flow_updates": " / ".join(str(lv.get("unconverged_flow_updates")) for lv in result["levels"]),
        "stop": finest.get("stop_reason"),
    }
    return row, samples


def _csv_text(rows: Sequence[dict[str, Any]]) -> str:
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow({k: _fmt(v) for k, v in r.items()})
    return buf.getvalue()


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.4g}"
    return str(v)


def render(results: dict[str, Any]) -> str:
    """The Markdown that docs/performance.md includes."""
    lines = [
        f"Measured {results['date']} with `{results['command']}`"
        + (f" (every level with `--set {' --set '.join(results['assignments'])}`)" if results["assignments"] else "")
        + ": three-level mesh studies (cells x 2 per level) whose finest level is the resolution named. "
        "Wall times are those of the runs that made the levels (a level reused from an earlier run of the "
        "benchmark keeps its own); the machine below is the one of this run.",
        "",
        "Machine:",
        "",
        *machine_lines(results["machine"]),
        "",
        "| scene | resolution | cells | wall (s) | largest GCI to 90 % | samples without a GCI | overall order "
        "| cost exponent p | unconverged flow updates | GCI <= 0.05 | finest <= 15 min |",
        "|---|---|---|---|---:|---:|---:|---:|---|---|---|",
    ]
    for r in results["studies"]:
        order = f"{r['overall_order']:.2f}" if r["overall_order"] is not None else f"none ({r['overall_reason']})"
        p = "-" if r["cost_exponent"] is None else f"{r['cost_exponent']:.2f} ± {r['cost_exponent_stderr']:.2f}"
        worst = "-" if r["max_gci"] is None else f"{r['max_gci']:.3f}"
        lines.append(
            f"| `{r['scene']}` | {r['resolution']} | {r['cells']} | {r['wall_s']} | {worst} | "
            f"{r['samples_without_gci']} of {r['samples']} | {order} | {p} | {r['unconverged_flow_updates']} | "
            f"{_fmt(r['gci_goal_met'])} | {_fmt(r['wall_goal_met'])} |"
        )
    lines += ["", "Per outlet sample (finest level):", ""]
    lines += ["| scene | resolution | sample | mass discharged | normalised fines | order | GCI | band |"]
    lines += ["|---|---|---:|---:|---:|---:|---:|---:|"]
    for s in results["samples"]:
        lines.append(
            f"| `{s['scene']}` | {s['resolution']} | {s['sample']} | {s['mass_discharged']:.3f} | "
            f"{s['normalised_fines']:.3f} | {_fmt(s['observed_order'])} | {_fmt(s['gci'])} | {_fmt(s['gci_band'])} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the studies and write the generated files."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--target", default="fine", choices=tuple(COARSEST_FOR), help="the resolution whose GCI is sought")
    p.add_argument("--scenes", nargs="+", default=list(SCENES), help="presets to study")
    p.add_argument("--stop-fraction", type=float, default=None, help="stop every level at this share discharged")
    p.add_argument("--set", dest="assignments", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--jobs", type=int, default=1, help="levels run at once")
    p.add_argument("--work", type=Path, default=ROOT / "bench" / "results" / "convergence")
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "generated", help="folder of the generated files")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    out = args.out.parent / "generated" if args.out.suffix == ".md" else args.out  # run_all.py passes a page
    assignments = ["output.figures=false", *args.assignments]
    if args.stop_fraction is not None:
        if not 0.0 < args.stop_fraction <= 1.0:
            p.error(f"--stop-fraction: must be in (0, 1], got {args.stop_fraction}")
        assignments.append(f"discharge.stop_fraction={args.stop_fraction!r}")
    results: dict[str, Any] = {
        "date": _dt.date.today().isoformat(),
        "command": command_line(sys.argv[1:] if argv is None else list(argv), __file__),
        "assignments": assignments,
        "machine": {**machine_info(), "load_average_start": _load_average()},
        "studies": [],
        "samples": [],
        "cost": [],
    }
    for scene, target in study_plan(args.target, args.scenes):
        result = run_one(scene, target, assignments, args.work, args.jobs)
        row, samples = study_rows(scene, target, result)
        results["studies"].append(row)
        results["samples"].extend(samples)
        for lv in result["levels"]:
            if lv.get("status") != "failed":
                results["cost"].append(
                    {
                        "scene": scene,
                        "resolution": target,
                        "level": lv["level"],
                        "cells": lv["cells"],
                        "wall_s": lv["wall_s"],
                        "simulated_s": lv.get("discharge_time_s"),
                        "steps": lv["steps"],
                    }
                )
        print(f"{scene} at {target}: largest GCI {_fmt(row['max_gci'])}, cost exponent {_fmt(row['cost_exponent'])}")
    results["machine"]["load_average_end"] = _load_average()
    out.mkdir(parents=True, exist_ok=True)
    (out / "convergence_gci.csv").write_text(_csv_text(results["samples"]), encoding="utf-8")
    (out / "convergence_studies.csv").write_text(_csv_text(results["studies"]), encoding="utf-8")
    (out / "convergence_cost.csv").write_text(_csv_text(results["cost"]), encoding="utf-8")
    (out / "convergence_bench.inc").write_text(render(results), encoding="utf-8")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2, default=str) + "\n", encoding="utf-8")
    print(f"written: {', '.join(str(out / f) for f in ('convergence_gci.csv', 'convergence_studies.csv'))}, ...")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
