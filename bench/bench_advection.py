"""Benchmark: what the limited advection of the fines costs and changes in whole discharges.

The short-silo presets ``short-mass-r4.3-w0.20`` and
``short-funnel-r4.3-w0.20`` (planar, ``--resolution``, coarse by default)
run whole with ``segregation.advection`` upwind (the default) and van Leer
(``--schemes``), the schemes alternating within each of ``--repeat`` rounds
so that both see the same machine load. Reported per scene and scheme: the
median wall time, its ratio to upwind's (median of the per-round ratios),
steps, sweeps per step of the whole run, the most faces the limited scheme
turned first order in a step, and the first outlet samples (normalised
fines), with the largest difference of all the samples from upwind's.

Run it through ``make bench`` (``bench/run_all.py --only advection``), or
directly::

    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_advection.py --repeat 3

About 5 minutes at the coarse resolution on this machine. It writes its
section of ``docs/performance.md`` and the raw numbers as JSON.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import statistics
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_default_scene import finish, measure_once  # noqa: E402
from bench_species import _load_average, command_line, machine_info, machine_lines  # noqa: E402

from fipyseg.discharge import read_outlet, sample_differences  # noqa: E402
from fipyseg.physics.species import ADVECTION_SCHEMES  # noqa: E402

SECTION_HEADING = "## Limited advection of the fines in whole discharges (bench/bench_advection.py)"
SCENES = ("short-mass-r4.3-w0.20", "short-funnel-r4.3-w0.20")
SHOWN_SAMPLES = 4


def measure(scene: str, scheme: str, resolution: str) -> dict[str, Any]:
    """One whole discharge of ``scene`` with ``scheme``: wall time, steps, sweeps and samples."""
    with tempfile.TemporaryDirectory() as tmp:
        keep = Path(tmp) / "run"
        r = measure_once(resolution, keep, scene, [f"segregation.advection={scheme}", "output.fields=false"])
        summary = json.loads((keep / "summary.json").read_text())
        samples = [row[3] for row in read_outlet(keep / "outlet.csv")]
    return {
        **{k: r[k] for k in ("cells", "steps", "wall_s", "species_solver", "flow_solver")},
        "mean_sweeps_per_step": summary["mean_sweeps_per_step"],
        "first_order_faces_max": summary.get("limited_first_order_faces_max", 0),
        "samples": samples,
    }


def render(results: dict[str, Any]) -> str:
    """The markdown section."""
    lines = [
        SECTION_HEADING,
        "",
        f"Measured {results['date']} with `{results['command']}`: each scene run whole at the "
        f"`{results['resolution']}` resolution, {results['repeat']} rounds, the schemes alternating within "
        "a round. Wall time: the median over the rounds; ratio: the median of the rounds' ratios to upwind. "
        "Difference: the largest of the outlet samples (normalised fines) from upwind's.",
        "",
        "Machine:",
        "",
        *machine_lines(results["machine"]),
        "",
        "| scene | scheme | cells | steps | sweeps per step | wall (s) | ratio to upwind | faces made first "
        f"order (most in a step) | first {SHOWN_SAMPLES} samples | difference from upwind |",
        "|---|---|---:|---:|---:|---:|---:|---:|---|---:|",
    ]
    for row in results["table"]:
        samples = ", ".join(f"{y:.3f}" for y in row["samples"][:SHOWN_SAMPLES])
        diff = "-" if row["difference"] is None else f"{row['difference']:.3f}"
        lines.append(
            f"| `{row['scene']}` | {row['scheme']} | {row['cells']} | {row['steps']} | "
            f"{row['mean_sweeps_per_step']:.2f} | {row['wall_s']:.1f} | {row['ratio']:.2f} | "
            f"{row['first_order_faces_max']} | {samples} | {diff} |"
        )
    return "\n".join(lines) + "\n"


def tabulate(runs: list[dict[str, Any]], schemes: Sequence[str]) -> list[dict[str, Any]]:
    """One row per scene and scheme: medians over the rounds, ratios to upwind within each round."""
    table = []
    for scene in dict.fromkeys(r["scene"] for r in runs):
        mine = [r for r in runs if r["scene"] == scene]
        rounds = sorted({r["round"] for r in mine})
        base = {r["round"]: r for r in mine if r["scheme"] == schemes[0]}
        for scheme in schemes:
            rows = [r for r in mine if r["scheme"] == scheme]
            first = rows[0]
            ref = base[rounds[0]]["samples"]
            table.append(
                {
                    "scene": scene,
                    "scheme": scheme,
                    **{k: first[k] for k in ("cells", "steps", "mean_sweeps_per_step", "samples")},
                    "first_order_faces_max": max(r["first_order_faces_max"] for r in rows),
                    "wall_s": statistics.median(r["wall_s"] for r in rows),
                    "ratio": statistics.median(r["wall_s"] / base[r["round"]]["wall_s"] for r in rows),
                    "difference": None if scheme == schemes[0] else sample_differences(first["samples"], ref)["max"],
                }
            )
    return table


def main(argv: Sequence[str] | None = None) -> int:
    """Run the scenes with each scheme and write the section."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--resolution", default="coarse", choices=("coarse", "default", "fine"))
    p.add_argument("--schemes", nargs="+", default=["upwind", "van_leer"], choices=ADVECTION_SCHEMES)
    p.add_argument("--scenes", nargs="+", default=list(SCENES))
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "performance.md")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    if args.repeat < 1:
        p.error(f"--repeat: must be at least 1, got {args.repeat}")
    schemes = ["upwind", *(s for s in args.schemes if s != "upwind")]  # upwind first: the ratios' base
    results: dict[str, Any] = {
        "date": _dt.date.today().isoformat(),
        "command": command_line(sys.argv[1:] if argv is None else list(argv), __file__),
        "resolution": args.resolution,
        "repeat": args.repeat,
        "machine": {**machine_info(), "load_average_start": _load_average()},
        "runs": [],
    }
    for k in range(args.repeat):
        for scene in args.scenes:
            for scheme in schemes:
                r = {"scene": scene, "scheme": scheme, "round": k, **measure(scene, scheme, args.resolution)}
                results["runs"].append(r)
                print(f"round {k + 1}: {scene} {scheme}: {r['steps']} steps, {r['wall_s']:.1f} s", flush=True)
    results["table"] = tabulate(results["runs"], schemes)
    return finish(results, render, args.out, SECTION_HEADING, args.json)


if __name__ == "__main__":
    raise SystemExit(main())
