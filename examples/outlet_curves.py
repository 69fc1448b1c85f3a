"""Outlet curves of several discharge runs in one plot, with how far they differ sample by sample.

Give finished run folders (``fipyseg run ... --out DIR``), each optionally as
``DIR=LABEL``; the first one is the reference of the differences. For
example, a mesh study of the default scene::

    .venv/bin/fipyseg run short-funnel-r4.3-w0.20 --resolution coarse --out runs/coarse
    .venv/bin/fipyseg run short-funnel-r4.3-w0.20 --out runs/default
    .venv/bin/fipyseg run short-funnel-r4.3-w0.20 --resolution fine --out runs/fine
    .venv/bin/python examples/outlet_curves.py runs/default=default runs/coarse=coarse \\
        runs/fine=fine --out outlet_curves.png

It prints, for every run, its cells, how far it discharged and why it
stopped, the stagnant share at 25 % discharged and the largest difference
of its normalised fines from the reference's over the samples both runs
hold (the same sample count and volumes: both planar with the same number of
samples, or both with the same sample volume).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fipyseg.discharge import read_outlet, sample_differences, sample_midpoints
from fipyseg.output import OutletCurve, plot_outlet_curves


def _parse(spec: str) -> tuple[Path, str]:
    path, _, label = spec.partition("=")
    return Path(path), label or Path(path).name


def compare_runs(runs: Sequence[tuple[Path, str]]) -> list[dict[str, Any]]:
    """One row per run: summary entries, the samples and the largest difference from the first run."""
    rows: list[dict[str, Any]] = []
    ref: np.ndarray | None = None
    for path, label in runs:
        if not (path / "outlet.csv").is_file():
            raise SystemExit(f"{path}: no outlet.csv (not a finished discharge run)")
        summary = json.loads((path / "summary.json").read_text())
        x, y = sample_midpoints(read_outlet(path / "outlet.csv"))
        row = {
            "label": label,
            "cells": summary.get("cells"),
            "fraction_discharged": summary.get("fraction_discharged"),
            "stop_reason": summary.get("stop_reason"),
            "stagnant_fraction_25": summary.get("stagnant_fraction_25"),
            "x": x,
            "y": y,
            "max_difference": None,
            "compared_samples": 0,
        }
        if ref is None:
            ref = y
        else:
            d = sample_differences(y, ref)
            row["compared_samples"], row["max_difference"] = d["compared"], d["max"]
        rows.append(row)
    return rows


def plot(rows: Sequence[dict[str, Any]], out: Path, title: str) -> Path:
    """The curves of ``rows`` (normalised fines against mass discharged at the sample midpoints) as PNG."""
    curves = [OutletCurve(f"{r['label']} ({r['cells']} cells)", r["x"], r["y"], "o-", 4.0) for r in rows]
    return plot_outlet_curves(curves, out, title)


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """Print the table, write the plot; return the rows of :func:`compare_runs`."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", help="run folders, each DIR or DIR=LABEL; the first is the reference")
    p.add_argument("--out", type=Path, default=Path("outlet_curves.png"))
    p.add_argument("--title", default="fines at the outlet")
    args = p.parse_args(argv)
    rows = compare_runs([_parse(s) for s in args.runs])
    print(f"{'run':<12} {'cells':>7} {'discharged':>10} {'stagnant':>8} {'max |diff|':>10}  stop")
    for r in rows:
        diff = "reference" if r["max_difference"] is None else f"{r['max_difference']:.3f}"
        stagnant = "-" if r["stagnant_fraction_25"] is None else f"{r['stagnant_fraction_25']:.3f}"  # before 25 %
        print(
            f"{r['label']:<12} {r['cells']:>7} {r['fraction_discharged']:>10.3f} "
            f"{stagnant:>8} {diff:>10}  {r['stop_reason']}"
        )
        print("  " + " ".join(f"{v:.2f}" for v in r["y"]))
    print(f"plot: {plot(rows, args.out, args.title)}")
    return rows


if __name__ == "__main__":
    main()
