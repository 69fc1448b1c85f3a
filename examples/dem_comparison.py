"""The continuum model against the DEM reference discharges (``fipyseg.dem``).

Runs ``dem-slab-funnel``, ``dem-planar-funnel`` and ``dem-planar-mass`` (and
the slab again from a uniform omega0, to show what the DEM's settled bands
are worth), compares each outlet curve with the DEM's seed-mean curve by the
``fipyseg compare-data`` code, and the DEM seeds with their own mean (the
seed-to-seed noise floor), then writes into ``--out``:

- ``dem_comparison_{resolution}.md``: the table (case, resolution, cells,
  wall time, NRMSE against the seed mean, DEM seed-vs-mean NRMSE);
- ``dem_comparison_{resolution}.json``: the same numbers and the curves;
- ``dem_comparison_{resolution}.png``: the model curves over the DEM curves;
- ``runs/``: the run folders (``--reuse`` takes finished ones from there).

A run stops at ``discharge.stop_fraction`` (0.95) or where its outflow
stalls; NRMSE is then given on the reference points the model's full
samples cover, and by ``compare-data`` over all 18 points (which holds the
model's last sample value beyond its range)::

    .venv/bin/python examples/dem_comparison.py --resolution coarse --out dem_results

The wall time of each coarse run (one core) is in docs/dem.rst, *Results*.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fipyseg.cli import main as cli_main
from fipyseg.dem import DEM_CASES, reference_curve
from fipyseg.discharge import nrmse, read_curve, read_outlet, sample_midpoints
from fipyseg.runner import run_scene
from fipyseg.scene import load_scene

#: settings of every run: no VTK fields, maps or checkpoints (the curves are what is compared)
QUICK = ["output.fields=false", "output.figures=false", "output.checkpoint_seconds=0"]

#: (run name, table label, preset, extra --set assignments)
RUNS: tuple[tuple[str, str, str, tuple[str, ...]], ...] = (
    ("dem-slab-funnel", "dem-slab-funnel (DEM bands)", "dem-slab-funnel", ()),
    (
        "dem-slab-funnel-uniform",
        "dem-slab-funnel (uniform omega0)",
        "dem-slab-funnel",
        ("segregation.initial_profile=uniform",),
    ),
    ("dem-planar-funnel", "dem-planar-funnel", "dem-planar-funnel", ()),
    ("dem-planar-mass", "dem-planar-mass", "dem-planar-mass", ()),
)


def model_curve(run_dir: Path) -> tuple[np.ndarray, np.ndarray, float]:
    """Sample midpoints, normalised fines and the upper end of the last sample (fraction discharged)."""
    rows = read_outlet(run_dir / "outlet.csv")
    x, y = sample_midpoints(rows)
    return x, y, rows[-1][1] if rows else 0.0


def compare_data(run_dir: Path, reference: Path) -> float:
    """NRMSE (%) of ``fipyseg compare-data RUN_DIR REFERENCE`` (its json, written into the run folder)."""
    with contextlib.redirect_stdout(io.StringIO()):
        if cli_main(["compare-data", str(run_dir), str(reference)]) != 0:
            raise RuntimeError(f"compare-data failed for {run_dir}")
    return float(json.loads((run_dir / f"comparison_{reference.stem}.json").read_text())["nrmse_percent"])


def compare(label: str, preset: str, run_dir: Path, resolution: str) -> dict[str, Any]:
    """The row of one run: NRMSE against the seed mean, seeds against their mean, on the covered range.

    The wall time is the run's own ``runtime_s`` (mesh, set-up and time marching, s).
    """
    summary = json.loads((run_dir / "summary.json").read_text())
    ref = reference_curve(preset)
    rx, ry = read_curve(ref)
    sx, sy, end = model_curve(run_dir)
    covered = rx <= end + 1e-9
    seeds = [read_curve(reference_curve(preset, k)) for k in range(1, len(DEM_CASES[preset].seeds) + 1)]
    seed_all = [nrmse(x, y, rx, ry) for x, y in seeds]
    seed_cov = [nrmse(x, y, rx[covered], ry[covered]) for x, y in seeds]
    # each seed against the mean of the *other* seeds (its own curve is part of the mean above)
    n = len(seeds)
    others = [(n * ry - np.interp(rx, x, y)) / (n - 1) for x, y in seeds]
    seed_loo = [nrmse(x, y, rx[covered], o[covered]) for (x, y), o in zip(seeds, others, strict=True)]
    return {
        "case": label,
        "preset": preset,
        "resolution": resolution,
        "cells": summary["cells"],
        "steps": summary["steps"],
        "wall_time_s": summary["runtime_s"],
        "fraction_discharged": summary["fraction_discharged"],
        "stop_reason": summary["stop_reason"],
        "fines_conservation_error": summary["fines_conservation_error"],
        "samples": int(sx.size),
        "reference_points_covered": int(covered.sum()),
        "nrmse_covered_percent": nrmse(sx, sy, rx[covered], ry[covered]),
        "nrmse_compare_data_percent": compare_data(run_dir, ref),
        "flat_nrmse_covered_percent": nrmse([0.0, 1.0], [1.0, 1.0], rx[covered], ry[covered]),
        "seed_nrmse_covered_percent": seed_cov,
        "seed_nrmse_all_percent": seed_all,
        "seed_vs_others_nrmse_covered_percent": seed_loo,
        "model_x": sx.tolist(),
        "model_y": sy.tolist(),
    }


def table(rows: list[dict[str, Any]]) -> str:
    """The markdown table of the rows."""
    head = (
        "| case | resolution | cells | wall time (s) | discharged | NRMSE vs DEM seed mean (%) "
        "| compare-data, all 18 points (%) | DEM seed vs seed mean (%) | DEM seed vs mean of the others (%) "
        "| flat 1.0 vs seed mean (%) |\n"
        "|---|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for r in rows:
        cov, loo = r["seed_nrmse_covered_percent"], r["seed_vs_others_nrmse_covered_percent"]
        lines.append(
            f"| {r['case']} | {r['resolution']} | {r['cells']} | {r['wall_time_s']:.0f} "
            f"| {r['fraction_discharged']:.1%} | {r['nrmse_covered_percent']:.1f} "
            f"(first {r['reference_points_covered']} points) | {r['nrmse_compare_data_percent']:.1f} "
            f"| {min(cov):.1f}-{max(cov):.1f} (mean {np.mean(cov):.1f}) "
            f"| {min(loo):.1f}-{max(loo):.1f} (mean {np.mean(loo):.1f}) | {r['flat_nrmse_covered_percent']:.1f} |"
        )
    return head + "\n".join(lines) + "\n"


def figure(rows: list[dict[str, Any]], path: Path, resolution: str) -> Path:
    """Model curves over the DEM seeds and seed mean, one panel per DEM case."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    presets = list(dict.fromkeys(r["preset"] for r in rows))
    width = max(4.2 * len(presets), 6.0)
    fig, axes = plt.subplots(1, len(presets), figsize=(width, 3.6), sharey=True, squeeze=False)
    for ax, preset in zip(axes[0], presets, strict=True):
        n_seeds = len(DEM_CASES[preset].seeds)
        for k in range(1, n_seeds + 1):
            x, y = read_curve(reference_curve(preset, k))
            ax.plot(x, y, color="0.7", lw=0.8, label="DEM seeds" if k == 1 else None)
        x, y = read_curve(reference_curve(preset))
        ax.plot(x, y, "k-o", ms=3, lw=1.5, label=f"DEM mean of {n_seeds}")
        for r, style in zip((r for r in rows if r["preset"] == preset), ("r-s", "b--^"), strict=False):
            start = "model, uniform start" if "uniform" in r["case"] else "model"
            start += ", DEM-band start" if "bands" in r["case"] else ""
            ax.plot(
                r["model_x"], r["model_y"], style, ms=3, lw=1.2, label=f"{start} ({r['nrmse_covered_percent']:.0f} %)"
            )
        ax.axhline(1.0, color="0.5", lw=0.5, ls=":")
        ax.set_title(preset, fontsize=10)
        ax.set_xlabel("mass discharged (-)")
        ax.set_xlim(0.0, 1.0)
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("fines fraction / omega0 (-)")
    fig.suptitle(f"outlet composition: continuum ({resolution}) against LAMMPS DEM", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """Run (or reuse) every case, write the table, the json and the figure; return the rows."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--resolution", default="coarse", choices=("coarse", "default", "fine"))
    p.add_argument("--out", type=Path, default=Path("dem_comparison"))
    p.add_argument("--cases", nargs="*", default=None, choices=[r[0] for r in RUNS], help="runs (default: all)")
    p.add_argument("--reuse", action="store_true", help="take finished runs from OUT/runs instead of running again")
    p.add_argument("--set", dest="assignments", action="append", default=[], help="extra key=value for every run")
    args = p.parse_args(argv)
    runs_dir = args.out / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    for name, label, preset, sets in RUNS:
        if args.cases and name not in args.cases:
            continue
        run_dir = runs_dir / f"{name}-{args.resolution}"
        if not (args.reuse and (run_dir / "summary.json").is_file()):
            scene = load_scene(preset, [*QUICK, *sets, *args.assignments], args.resolution)
            run_scene(scene, run_dir, overwrite=True)
        row = compare(label, preset, run_dir, args.resolution)
        rows.append(row)
        print(
            f"{label}: NRMSE {row['nrmse_covered_percent']:.1f} % over {row['reference_points_covered']} points "
            f"({row['fraction_discharged']:.1%} discharged; {row['cells']} cells, {row['wall_time_s']:.0f} s); "
            f"DEM seeds vs mean {min(row['seed_nrmse_covered_percent']):.1f}-"
            f"{max(row['seed_nrmse_covered_percent']):.1f} %"
        )
    stem = f"dem_comparison_{args.resolution}"
    (args.out / f"{stem}.md").write_text(table(rows))
    (args.out / f"{stem}.json").write_text(json.dumps(rows, indent=1) + "\n")
    figure(rows, args.out / f"{stem}.png", args.resolution)
    return rows


if __name__ == "__main__":
    main()
