"""Benchmark: error against run time of the default scene, over its three mesh resolutions.

``short-funnel-r4.3-w0.20`` (planar) run whole, as ``make run`` runs it, at
the ``coarse``, ``default`` and ``fine`` resolutions (``--resolutions``), one
run each. Reported per resolution: cells, steps, wall time, the stagnant
share at 25 % discharged, how the run ended, and the difference of its outlet
samples (normalised fines) from those of the finest resolution: the largest
over the first ``--head`` samples (12 of 18: to 67 % discharged, before the
tail) and the largest and mean over all the samples both runs hold. The
finest run is the reference, not an exact solution: the differences measure
how far a mesh is from the next finer one, which is what a user trading
accuracy for time needs.

Run it through ``make bench`` (``bench/run_all.py --only mesh_study``), or
directly::

    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_mesh_study.py

The fine run takes about half an hour on this machine. It writes its section
of ``docs/performance.md`` and the raw numbers as JSON.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_default_scene import SCENE, finish, measure_once  # noqa: E402
from bench_species import _load_average, command_line, machine_info, machine_lines  # noqa: E402

from fipyseg.discharge import read_outlet, sample_differences  # noqa: E402

SECTION_HEADING = "## Error against run time: the default scene's mesh study (bench/bench_mesh_study.py)"
RESOLUTIONS = ("coarse", "default", "fine")


def measure(resolution: str) -> dict[str, Any]:
    """One whole discharge at ``resolution``: the benchmark numbers, its stagnant share and its samples."""
    with tempfile.TemporaryDirectory() as tmp:
        keep = Path(tmp) / "run"
        r = measure_once(resolution, keep)
        summary = json.loads((keep / "summary.json").read_text())
        samples = [row[3] for row in read_outlet(keep / "outlet.csv")]
    keys = ("cells", "steps", "wall_s", "fraction_discharged", "stop_reason", "discharge_time_s")
    return {
        "resolution": resolution,
        **{k: r[k] for k in (*keys, "species_solver", "flow_solver")},
        "stagnant_fraction_25": summary.get("stagnant_fraction_25"),
        "samples": samples,
    }


def render(results: dict[str, Any]) -> str:
    """The markdown section."""
    runs = results["runs"]
    ref = runs[-1]
    head = results["head"]
    lines = [
        SECTION_HEADING,
        "",
        f"Measured {results['date']} with `{results['command']}`: `{SCENE}` run whole at each resolution, "
        f"one run each, as `make run` runs it. The differences are those of the outlet samples (normalised "
        f"fines) from the `{ref['resolution']}` run's: the largest over the first {head} samples, and the "
        "largest and the mean over all the samples both runs hold.",
        "",
        "Machine:",
        "",
        *machine_lines(results["machine"]),
        "",
        f"| resolution | cells | steps | wall (s) | stagnant share at 25 % | end | largest difference, samples "
        f"1-{head} | largest difference, all | mean difference, all |",
        "|---|---:|---:|---:|---:|---|---:|---:|---:|",
    ]
    for r in runs:
        d = r["difference"]
        if r is ref:
            diff_cells = "reference | reference | reference"
        else:
            diff_cells = f"{d['max_head']:.3f} | {d['max']:.3f} | {d['mean']:.3f}"
        stagnant = "-" if r["stagnant_fraction_25"] is None else f"{r['stagnant_fraction_25']:.3f}"
        end = r["stop_reason"]
        if r["discharge_time_s"] is not None:
            end = f"{end} at {r['discharge_time_s']:.2f} s"
        row = f"| {r['resolution']} | {r['cells']} | {r['steps']} | {r['wall_s']:.0f} | {stagnant} | {end} |"
        lines.append(f"{row} {diff_cells} |")
    lines += ["", "The samples:", ""]
    for r in runs:
        lines.append(f"- {r['resolution']}: " + ", ".join(f"{y:.2f}" for y in r["samples"]))
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the scene at each resolution and write the section."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--resolutions", nargs="+", default=list(RESOLUTIONS), choices=RESOLUTIONS)
    p.add_argument("--head", type=int, default=12, help="samples before the tail (default 12: to 67 %%)")
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "performance.md")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    if args.head < 1:
        p.error(f"--head: must be at least 1, got {args.head}")
    order = [r for r in RESOLUTIONS if r in args.resolutions]  # coarse to fine: the last is the reference
    results: dict[str, Any] = {
        "date": _dt.date.today().isoformat(),
        "command": command_line(sys.argv[1:] if argv is None else list(argv), __file__),
        "head": args.head,
        "machine": {**machine_info(), "load_average_start": _load_average()},
        "runs": [],
    }
    for resolution in order:
        r = measure(resolution)
        results["runs"].append(r)
        print(f"{resolution}: {r['cells']} cells, {r['steps']} steps, {r['wall_s']:.0f} s", flush=True)
    reference = results["runs"][-1]["samples"]
    for r in results["runs"]:
        r["difference"] = sample_differences(r["samples"], reference, args.head)
    return finish(results, render, args.out, SECTION_HEADING, args.json)


if __name__ == "__main__":
    raise SystemExit(main())
