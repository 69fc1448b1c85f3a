"""The direct solvers of fipyseg.solvers on the flow's coupled systems: factorisation times, in one run.

For each mesh size of the short funnel-flow silo, the benchmark scene of
``bench_flow.py`` (a filled silo, viscosities spanning three decades) is set
up and swept once; the next sweep's coupled (u, v, p) matrix, row-equilibrated
and in the nested-dissection order the flow uses, is captured. Every backend
installed then factorises it and solves one right-hand side, ``--repeat``
times, the backends taking turns (round robin) so that a change in the
machine's speed touches all alike. Reported: the median wall time of a
numerical factorisation plus solve (the analysis of the pattern, done once per
mesh, apart), its ratio to SuperLU's in the same run, and the max-norm
residual relative to the right-hand side.

    OMP_NUM_THREADS=1 PATH=$PWD/.venv/bin:$PATH .venv/bin/python bench/bench_solvers.py
"""

from __future__ import annotations

import argparse
import csv
import math
import statistics
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_flow import build  # noqa: E402
from bench_species import command_line, machine_info, machine_lines, publish  # noqa: E402

from fipyseg.physics.flow import solver as flow_solver  # noqa: E402
from fipyseg.solvers import BACKENDS  # noqa: E402

SECTION_HEADING = "## Direct solvers of the flow (bench/bench_solvers.py)"
DEFAULT_SIZES = (1000, 4000, 12000, 30000)
CSV_PATH = ROOT / "docs" / "generated" / "solvers.csv"


def flow_matrix(cells: int, workdir: Path) -> Any:
    """The coupled system's matrix of the benchmark scene on about ``cells`` cells (CSC, as factorised)."""
    ns, meta = build("short-funnel", cells, workdir)
    ns.p["lu_reuse"] = False
    ns.sweep(math.inf)
    captured: dict[str, Any] = {}
    original = flow_solver.CoupledSolver.factorise

    def capture(self: Any, a: Any, ordering: str) -> Any:
        captured["a"] = a.copy()
        return original(self, a, ordering)

    flow_solver.CoupledSolver.factorise = capture
    try:
        ns.sweep(math.inf)
    finally:
        flow_solver.CoupledSolver.factorise = original
    ns.solver.close()
    return captured["a"], meta["cells"]


def measure(cells: int, repeat: int, workdir: Path) -> dict[str, Any]:
    """Median factorisation + solve time of every installed backend on one matrix."""
    a, n_cells = flow_matrix(cells, workdir)
    b = np.random.default_rng(0).standard_normal(a.shape[0])
    names = [name for name, cls in BACKENDS.items() if cls.is_available()]
    solvers = {}
    row: dict[str, Any] = {"cells": n_cells, "unknowns": a.shape[0], "entries": int(a.nnz)}
    for name in names:
        options = {"ordering": "natural", "diagonal_pivoting": True} if name == "superlu" else {}
        solvers[name] = BACKENDS[name](**options)
        start = time.perf_counter()
        solvers[name].factor(a)  # the analysis, once per pattern
        row[f"{name}_first_s"] = time.perf_counter() - start
    times: dict[str, list[float]] = {name: [] for name in names}
    for _ in range(repeat):
        for name in names:
            start = time.perf_counter()
            x = solvers[name].factor(a).solve(b)
            times[name].append(time.perf_counter() - start)
            row[f"{name}_residual"] = float(np.abs(a @ x - b).max() / np.abs(b).max())
    for name in names:
        row[f"{name}_s"] = statistics.median(times[name])
        row[f"{name}_vs_superlu"] = row[f"{name}_s"] / statistics.median(times["superlu"])
        solvers[name].close()
    return row


def render(rows: list[dict[str, Any]], machine: dict[str, Any], argv: Sequence[str], repeat: int) -> str:
    names = [n for n in BACKENDS if f"{n}_s" in rows[0]]
    head = ["cells", "unknowns"] + [f"{n} (s)" for n in names] + [f"{n} / superlu" for n in names if n != "superlu"]
    head += [f"{n} residual" for n in names]
    lines = [
        SECTION_HEADING,
        "",
        f"Command: `{command_line(argv, __file__)}`. Median of {repeat} numerical factorisations and solves "
        "of the same matrix per backend, the backends in turn; the pattern's analysis (done once per mesh) "
        f"apart. Backends installed: {', '.join(BACKENDS[n].version() for n in names)}. The table is also "
        f"`{CSV_PATH.relative_to(ROOT)}`.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for r in rows:
        cells = [str(r["cells"]), str(r["unknowns"])]
        cells += [f"{r[f'{n}_s']:.4f}" for n in names]
        cells += [f"{r[f'{n}_vs_superlu']:.2f}" for n in names if n != "superlu"]
        cells += [f"{r[f'{n}_residual']:.1e}" for n in names]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Machine:", "", *machine_lines(machine), ""]
    return "\n".join(lines)


def write_csv(rows: list[dict[str, Any]], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    keys = list(rows[0])
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", type=int, nargs="*", default=list(DEFAULT_SIZES), help="target cell counts")
    p.add_argument("--repeat", type=int, default=7, help="timed factorisations per backend and size")
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "performance.md", help="Markdown file to update")
    p.add_argument("--csv", type=Path, default=CSV_PATH, help="the table as CSV")
    p.add_argument("--json", type=Path, default=ROOT / "bench" / "results" / "solvers.json", help="raw results")
    args = p.parse_args(argv)
    machine = machine_info()
    with tempfile.TemporaryDirectory() as tmp:
        rows = []
        for cells in args.sizes:
            rows.append(measure(cells, args.repeat, Path(tmp)))
            print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in rows[-1].items()}, flush=True)
    write_csv(rows, args.csv)
    publish(args.out, SECTION_HEADING, render(rows, machine, argv, args.repeat), args.json, {"rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
