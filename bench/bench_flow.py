"""Benchmark: wall time of one sweep of the flow solver (``navier_stokes``), its LU share, and its scaling.

The scene is a silo at rest-to-discharge: Stokes flow (no inertia) of the two-phase
pseudo-fluid on the triangular Gmsh meshes of the ``short-funnel`` and ``short-mass``
presets (planar), with a plug outlet (0.01 m/s), Navier-slip walls (2 mm, free slip in air)
and a strongly varying viscosity: 1e-2 Pa s above the fill level, 10^U(2, 5) Pa s
(independent per cell, seeded) below it, blended over one cell by a tanh ``phi`` that also
sets the density (1.2 to 1450 kg/m^3). Meshes: the two presets at their default resolution,
and ``short-funnel`` at about 5k, 10k, 20k and 80k cells (``--sizes``, via ``cell_size_for_cells``).

For each mesh the solver is set up once (timed apart), then

- *fresh* sweeps (``lu_reuse`` off): assembly + a new sparse LU factorisation + solve; the
  first also computes the nested-dissection ordering and is not timed;
- *reused* sweeps (``lu_reuse`` on, the default): before every sweep the viscosity is
  multiplied by ``exp(0.01 s(x, y))`` with a new smooth random field ``s`` (a rheology update
  of about 1 %), so that the matrix changes as in a coupled run; the last LU factors
  precondition GMRES and are refactorised only when it needs too many iterations;
- an LU probe on one matrix: factorisation time and fill (nonzeros of L + U / nonzeros of the
  matrix) with the nested-dissection ordering, MMD_AT_PLUS_A (symmetric mode) and COLAMD
  (SuperLU's default pivoting, the only ordering before this benchmark existed; skipped
  above ``--colamd-max`` cells, where it takes minutes).

Reported: medians over the timed sweeps, the LU share of a fresh sweep, and the exponents b
of time ~ cells^b fitted on log-log over the ``short-funnel`` sizes. Before/after: the
numbers of the solver as it was before this benchmark (COLAMD, per-sweep least-squares
operators, two-point viscous flux) were measured once by hand on this machine and are quoted
from :data:`BEFORE`.

Run it through ``make bench`` (``bench/run_all.py``), or directly::

    OMP_NUM_THREADS=1 PATH=$PWD/.venv/bin:$PATH .venv/bin/python bench/bench_flow.py
    .venv/bin/python bench/bench_flow.py --sizes 2000 5000 --presets --out /tmp/perf.md --json /tmp/flow.json

It prints a table, writes the raw timings as JSON and replaces its own section of
``docs/flow_formulations.md``, the page of the flow solver's numerics (other sections are left
as they are; ``bench/run_all.py`` passes that page as ``--out``).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as _dt
import gc
import json
import math
import statistics
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import fipy as fp
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_species import _load_average, command_line, fit_exponent, machine_info, replace_section  # noqa: E402

from fipyseg.core.fields import FieldRegistry  # noqa: E402
from fipyseg.core.submodel import Submodel  # noqa: E402
from fipyseg.geometry import cell_size_for_cells, make_mesh, preset_info  # noqa: E402
from fipyseg.physics.flow import NavierStokes  # noqa: E402

SECTION_HEADING = "## Flow solver sweep (bench/bench_flow.py)"
DEFAULT_PRESETS = ("short-funnel", "short-mass")
DEFAULT_SIZES = (5000, 10000, 20000, 80000)
SCALING_PRESET = "short-funnel"
SOLVER_PARAMS: dict[str, Any] = {"outlet_velocity": 0.01, "slip_length": 0.002, "linear_solver": "superlu"}
#: the solver before this benchmark (commit 6873782: COLAMD with partial pivoting, no reuse of
#: the factors, least-squares operators rebuilt per sweep, no corrections on triangles), same scene
#: and meshes, measured by hand on the machine below on 2026-12-12 (median of 2 sweeps; a 2-core VM
#: shared with other jobs, load average about 1.7)
BEFORE: dict[str, dict[str, float]] = {
    "short-funnel 3853": {"cells": 3853, "sweep_s": 0.373, "lu_s": 0.309, "assembly_s": 0.0485},
    "short-mass 5782": {"cells": 5782, "sweep_s": 0.517, "lu_s": 0.437, "assembly_s": 0.0572},
    "short-funnel 5161": {"cells": 5161, "sweep_s": 0.5, "lu_s": 0.426, "assembly_s": 0.0492},
    "short-funnel 10249": {"cells": 10249, "sweep_s": 1.46, "lu_s": 1.31, "assembly_s": 0.0904},
    "short-funnel 20343": {"cells": 20343, "sweep_s": 3.97, "lu_s": 3.65, "assembly_s": 0.197},
}


class _Fields(Submodel):
    """Fixed density, viscosity and phi fields (unregistered: a benchmark helper)."""

    provides = ("density", "viscosity", "phi")

    def __init__(self, rho: np.ndarray, eta: np.ndarray, phi: np.ndarray) -> None:
        super().__init__()
        self.values = {"density": rho, "viscosity": eta, "phi": phi}

    def setup(self, mesh: Any, fields: Any, context: dict[str, Any]) -> None:
        super().setup(mesh, fields, context)
        for name, value in self.values.items():
            fields.provide(name, fp.CellVariable(mesh=mesh.mesh, value=value), "bench")


def scene_fields(silo: Any, fill_height: float, seed: int = 0) -> dict[str, np.ndarray]:
    """Density (kg/m^3), viscosity (Pa s) and phi of the benchmark scene on ``silo``."""
    y = np.asarray(silo.mesh.cellCenters.value[1])
    h = float(np.sqrt(np.asarray(silo.planar_cell_areas)).mean())
    phi = 0.5 * (1.0 - np.tanh((y - fill_height) / h))
    eta_granular = 10.0 ** np.random.default_rng(seed).uniform(2.0, 5.0, y.size)
    return {"rho": 1.2 + 1448.8 * phi, "eta": 1e-2 + (eta_granular - 1e-2) * phi, "phi": phi}


def build(name: str, cells: int | None, workdir: Path) -> tuple[NavierStokes, dict[str, Any]]:
    """Mesh preset ``name`` (at about ``cells`` cells, or its default resolution) and set the solver up."""
    info = preset_info(name)
    geometry = info.geometry
    if cells:
        geometry = geometry.with_cell_size(cell_size_for_cells(geometry, cells))
    start = time.perf_counter()
    silo = make_mesh(geometry, workdir / f"{name}-{cells or 'default'}")
    mesh_s = time.perf_counter() - start
    values = scene_fields(silo, float(info.fill_height))
    fields = FieldRegistry(silo)
    _Fields(values["rho"], values["eta"], values["phi"]).setup(silo, fields, {})
    start = time.perf_counter()
    ns = NavierStokes(**SOLVER_PARAMS)
    ns.setup(silo, fields, {})
    ns.link()
    setup_s = time.perf_counter() - start
    report = silo.report()
    meta = {
        "mesh": name,
        "target_cells": cells,
        "cells": report.cells,
        "unknowns": 3 * report.cells,
        "max_nonorthogonality_deg": report.max_nonorthogonality_deg,
        "mesh_s": mesh_s,
        "setup_s": setup_s,
        "transpose_form": "tangential" if ns.tangential else "gradient",
        "force_reconstruction": "gauss_green" if ns.gauss_green else "least_squares",
    }
    return ns, meta


def smooth_field(x: np.ndarray, y: np.ndarray, rng: np.random.Generator, size: float) -> np.ndarray:
    """A smooth random field of unit amplitude: a few sine modes over the length ``size`` (m)."""
    out = np.zeros_like(x)
    for _ in range(4):
        kx, ky = rng.uniform(1.0, 4.0, 2) * 2.0 * math.pi / size
        out += np.sin(kx * x + ky * y + rng.uniform(0.0, 2.0 * math.pi))
    return out / 4.0


def timed_sweep(ns: NavierStokes) -> dict[str, float]:
    """One steady Stokes sweep of ``ns`` with its wall time and the solver's own timings."""
    gc.collect()
    factorisations = ns.factorisations
    start = time.perf_counter()
    cpu0 = time.process_time()
    change = ns.sweep(math.inf)
    wall = time.perf_counter() - start
    return {
        "wall_s": wall,
        "cpu_s": time.process_time() - cpu0,
        "assembly_s": ns.last_assembly_time,
        "lu_s": ns.last_lu_time,
        "factorised": ns.factorisations - factorisations,
        "gmres_iterations": ns.last_linear_iterations,
        "change": change,
    }


def default_repeat(cells: int) -> tuple[int, int]:
    """(fresh, reused) timed sweeps for a mesh: (5, 10) up to 25k cells, (2, 4) above."""
    return (5, 10) if cells <= 25000 else (2, 4)


def measure_mesh(name: str, cells: int | None, workdir: Path, repeat: int | None, colamd_max: int) -> dict[str, Any]:
    """Set up one mesh, time fresh and reused sweeps and probe the LU orderings."""
    ns, meta = build(name, cells, workdir)
    n_fresh, n_reused = default_repeat(meta["cells"])
    if repeat:
        n_fresh = n_reused = repeat
    ns.p["lu_reuse"] = False
    start = time.perf_counter()
    ns.sweep(math.inf)  # computes the ordering and the solution the later sweeps start from
    meta["first_sweep_s"] = time.perf_counter() - start
    fresh = [timed_sweep(ns) for _ in range(n_fresh)]
    blocks, rhs, _ = ns._assemble_blocks(math.inf, *ns.properties())
    meta["nnz"] = int(sum(b.nnz for row in blocks for b in row))
    ns.p["lu_reuse"] = True
    ns.sweep(math.inf)  # factors to reuse
    rng = np.random.default_rng(1)
    x, y = ns.xc
    size = float(np.ptp(ns.xc, axis=1).max())
    eta = ns.viscosity_field
    reused = []
    for _ in range(n_reused):
        eta.setValue(np.asarray(eta.value) * np.exp(0.01 * smooth_field(x, y, rng, size)))
        reused.append(timed_sweep(ns))
    meta["probe"] = lu_probe(ns, blocks, rhs, meta["cells"] <= colamd_max)
    meta["fresh"], meta["reused"] = fresh, reused
    meta["summary"] = summarize(fresh, reused)
    return meta


def lu_probe(ns: NavierStokes, blocks: list, rhs: np.ndarray, with_colamd: bool) -> dict[str, Any]:
    """Factorisation time (one, after the fresh sweeps) and fill of one matrix, per ordering."""
    out: dict[str, Any] = {}
    nnz = sum(b.nnz for row in blocks for b in row)
    orderings = ["nested_dissection", "MMD_AT_PLUS_A"] + (["COLAMD"] if with_colamd else [])
    saved = dict(ns.p)
    ns.p["lu_reuse"] = False
    try:
        for ordering in orderings:
            ns.p["lu_ordering"] = ordering
            gc.collect()
            ns._solve(blocks, rhs)
            lu = ns._lu.lu  # SuperLU's factors (SOLVER_PARAMS asks for it)
            out[ordering] = {"factorisation_s": ns.last_lu_time, "fill": (lu.L.nnz + lu.U.nnz) / nnz}
    finally:
        ns.p.update(saved)
        ns._lu = None
    return out


def summarize(fresh: list[dict[str, float]], reused: list[dict[str, float]]) -> dict[str, float]:
    """Medians and shares of the timed sweeps."""
    med = statistics.median
    fresh_wall = med(s["wall_s"] for s in fresh)
    return {
        "fresh_sweep_s": fresh_wall,
        "fresh_min_s": min(s["wall_s"] for s in fresh),
        "fresh_max_s": max(s["wall_s"] for s in fresh),
        "fresh_lu_s": med(s["lu_s"] for s in fresh),
        "fresh_assembly_s": med(s["assembly_s"] for s in fresh),
        "fresh_lu_share": sum(s["lu_s"] for s in fresh) / sum(s["wall_s"] for s in fresh),
        "fresh_cpu_per_wall": med(s["cpu_s"] / s["wall_s"] for s in fresh),
        "reused_sweep_s": med(s["wall_s"] for s in reused),
        "reused_max_s": max(s["wall_s"] for s in reused),
        "reused_assembly_s": med(s["assembly_s"] for s in reused),
        "reused_iterations": med(s["gmres_iterations"] for s in reused),
        "reused_factorisations": sum(s["factorised"] for s in reused),
        "reused_lu_share": sum(s["lu_s"] for s in reused) / sum(s["wall_s"] for s in reused),
    }


# -- report ---------------------------------------------------------------------------------------
def _s(x: float) -> str:
    """Seconds with three significant digits."""
    return f"{x:.3g}"


def _pct(x: float) -> str:
    return f"{100 * x:.0f} %"


def size_table(meshes: list[dict[str, Any]]) -> list[str]:
    rows = [
        "| mesh | cells | unknowns | nonzeros | setup s | fresh sweep s (min-max) | LU s (share) | assembly s "
        "| reused sweep s (max) | GMRES its | refactorised |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for m in meshes:
        s = m["summary"]
        rows.append(
            f"| {m['mesh']} | {m['cells']} | {m['unknowns']} | {m['nnz']} | {_s(m['setup_s'])} "
            f"| {_s(s['fresh_sweep_s'])} ({_s(s['fresh_min_s'])}-{_s(s['fresh_max_s'])}) "
            f"| {_s(s['fresh_lu_s'])} ({_pct(s['fresh_lu_share'])}) | {_s(s['fresh_assembly_s'])} "
            f"| {_s(s['reused_sweep_s'])} ({_s(s['reused_max_s'])}) | {s['reused_iterations']:g} "
            f"| {s['reused_factorisations']} of {len(m['reused'])} |"
        )
    return rows


def before_table(meshes: list[dict[str, Any]]) -> list[str]:
    """Markdown rows comparing the quoted :data:`BEFORE` timings with this run's."""
    rows = [
        "| mesh | cells | before: s/sweep (LU) | now, fresh: s/sweep (LU) | now, reused: s/sweep | speed-up fresh "
        "| speed-up reused |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for m in meshes:
        before = BEFORE.get(f"{m['mesh']} {m['cells']}")
        if before is None:
            continue
        s = m["summary"]
        rows.append(
            f"| {m['mesh']} | {m['cells']} | {_s(before['sweep_s'])} ({_s(before['lu_s'])}) "
            f"| {_s(s['fresh_sweep_s'])} ({_s(s['fresh_lu_s'])}) | {_s(s['reused_sweep_s'])} "
            f"| {before['sweep_s'] / s['fresh_sweep_s']:.1f}x | {before['sweep_s'] / s['reused_sweep_s']:.1f}x |"
        )
    return rows


def probe_table(meshes: list[dict[str, Any]]) -> list[str]:
    rows = [
        "| mesh | cells | nested dissection s (fill) | MMD_AT_PLUS_A s (fill) | COLAMD s (fill) |",
        "|---|---:|---:|---:|---:|",
    ]
    for m in meshes:
        p = m["probe"]

        def cell(key: str, probe: dict[str, Any] = p) -> str:
            return f"{_s(probe[key]['factorisation_s'])} ({probe[key]['fill']:.1f}x)" if key in probe else "-"

        rows.append(
            f"| {m['mesh']} | {m['cells']} | {cell('nested_dissection')} | {cell('MMD_AT_PLUS_A')} | {cell('COLAMD')} |"
        )
    return rows


def machine_lines(m: dict[str, Any]) -> list[str]:
    lines = [
        f"- CPU: {m['cpu']}, {m['nproc']} CPUs available (`nproc`), {m['memory_gib']:.1f} GiB memory",
        f"- {m['python']}, NumPy {m['numpy']}, SciPy {m['scipy']} (SuperLU), FiPy {m['fipy']}, gmsh {m['gmsh']}",
        f"- fipyseg {m['fipyseg']}",
        f"- BLAS: SciPy uses {m['scipy_blas']}; `OMP_NUM_THREADS={m['omp_num_threads']}`",
    ]
    start, end = m.get("load_average_start"), m.get("load_average_end")
    if start and end:
        lines.append(
            f"- load average (1, 5, 15 min) at the start {', '.join(f'{x:g}' for x in start)}, "
            f"at the end {', '.join(f'{x:g}' for x in end)}"
        )
    return lines


def reading(results: dict[str, Any]) -> list[str]:
    """A short reading of the numbers; every figure comes from ``results`` (or :data:`BEFORE`)."""
    meshes = results["meshes"]
    fit = results["fit"]
    out: list[str] = []
    scaling = [m for m in meshes if m["mesh"] == SCALING_PRESET and m["target_cells"]]
    if scaling:
        small, large = scaling[0], scaling[-1]
        out.append(
            f"- **Where the time goes.** A fresh sweep is mostly the LU factorisation: "
            f"{_pct(small['summary']['fresh_lu_share'])} at {small['cells']} cells, "
            f"{_pct(large['summary']['fresh_lu_share'])} at {large['cells']}; the assembly takes "
            f"{_s(small['summary']['fresh_assembly_s'])} s and {_s(large['summary']['fresh_assembly_s'])} s."
        )
    if len(scaling) >= 2:
        out.append(
            f"- **Scaling** over {len(scaling)} sizes ({scaling[0]['cells']}-{scaling[-1]['cells']} cells): fresh "
            f"sweep cells^{fit['fresh_sweep']:.2f}, LU factorisation cells^{fit['fresh_lu']:.2f}, assembly "
            f"cells^{fit['fresh_assembly']:.2f}, reused sweep cells^{fit['reused_sweep']:.2f}. The factorisation "
            "of a 2D mesh's matrix grows faster than linearly whatever the ordering; reusing the factors is "
            "what keeps the typical sweep close to linear."
        )
    ten = min(meshes, key=lambda m: abs(m["cells"] - 10000))
    s = ten["summary"]
    before = BEFORE.get(f"{ten['mesh']} {ten['cells']}")
    if before is not None:
        out.append(
            f"- **Before/after** ({ten['cells']} cells, see the table above): one sweep took {_s(before['sweep_s'])} s "
            f"before ({_s(before['lu_s'])} s of it the COLAMD LU); now {_s(s['fresh_sweep_s'])} s with a fresh "
            f"factorisation ({_s(s['fresh_lu_s'])} s LU, {_s(s['fresh_assembly_s'])} s assembly) and "
            f"{_s(s['reused_sweep_s'])} s with reused factors (median {s['reused_iterations']:g} GMRES iterations)."
        )
    probe = ten["probe"]
    if "COLAMD" in probe:
        nd, colamd = probe["nested_dissection"], probe["COLAMD"]
        mmd = probe["MMD_AT_PLUS_A"]
        out.append(
            f"- **Orderings** ({ten['cells']} cells): nested dissection {_s(nd['factorisation_s'])} s "
            f"({nd['fill']:.1f}x fill), MMD_AT_PLUS_A {_s(mmd['factorisation_s'])} s ({mmd['fill']:.1f}x), COLAMD "
            f"{_s(colamd['factorisation_s'])} s ({colamd['fill']:.1f}x). COLAMD with SuperLU's default partial "
            "pivoting moves rows off the diagonal; the symmetric orderings keep diagonal pivots "
            "(threshold 0.01), which the row-equilibrated system allows."
        )
    share = min(min(s["cpu_s"] / s["wall_s"] for s in m["fresh"]) for m in meshes)
    if share < 0.9:
        out.append(
            f"- **Other load.** In its worst fresh sweep the benchmark got {_pct(share)} of a CPU: other processes "
            "shared the two cores, so the wall times are inflated and noisy."
        )
    fits = int(0.5 // s["reused_sweep_s"])
    out.append(
        f"- **Target.** A flow + granular-energy step under 0.5 s at 10k cells (the granular-energy submodel is "
        f"not part of this benchmark): at {ten['cells']} cells {fits} reused sweep(s) of {_s(s['reused_sweep_s'])} s "
        f"fit, leaving {0.5 - fits * s['reused_sweep_s']:.2f} s for the rest of the step, while a fresh sweep alone "
        f"takes {_s(s['fresh_sweep_s'])} s ({_pct(s['fresh_sweep_s'] / 0.5)} of the budget). The target holds for "
        "steps that reuse the factors, not for steps that factorise."
    )
    return out


def render_section(results: dict[str, Any]) -> str:
    """The Markdown section of docs/flow_formulations.md for ``results``."""
    fit = results["fit"]
    lines = [
        SECTION_HEADING,
        "",
        f"Generated by `bench/bench_flow.py` on {results['date']} (wall time of the benchmark "
        f"{results['wall_time_s']:.0f} s); re-run it (or `make bench`) to regenerate this section.",
        "",
        "```sh",
        results["command"],
        "```",
        "",
        "Steady Stokes sweeps of `navier_stokes` (coupled u, v, p; Rhie-Chow fluxes; sparse LU) on the triangular "
        "Gmsh meshes of the planar silo presets, with a viscosity of 1e-2 Pa s above the fill level and "
        "10^U(2, 5) Pa s per cell below it, a tanh phi over one cell, a 0.01 m/s plug outlet and 2 mm slip walls "
        "(free slip in air). *Fresh*: a new factorisation every sweep. *Reused*: the viscosity changes by about "
        "1 % (a smooth random factor) before every sweep, and the last LU factors precondition GMRES (the "
        "default, `lu_reuse`). Medians over the timed sweeps.",
        "",
        "### Machine",
        "",
        *machine_lines(results["machine"]),
        "",
        "### Time per sweep",
        "",
        *size_table(results["meshes"]),
        "",
        "Setup: mesh-only operators and the vertex structures (the mesh generation not included). LU: the "
        "factorisation inside a fresh sweep; share: of the fresh sweeps' total time. Refactorised: reused "
        "sweeps that factorised afresh (GMRES did not converge within 30 iterations, or the last one needed "
        "more than 8).",
        "",
    ]
    if not math.isnan(fit.get("fresh_sweep", math.nan)):
        lines += [
            f"Scaling exponents b of time ~ cells^b on `{SCALING_PRESET}`: "
            f"**fresh sweep b = {fit['fresh_sweep']:.2f}**, LU {fit['fresh_lu']:.2f}, "
            f"assembly {fit['fresh_assembly']:.2f}, **reused sweep b = {fit['reused_sweep']:.2f}**.",
            "",
        ]
    comparison = before_table(results["meshes"])
    if len(comparison) > 2:
        lines += [
            "Before/after: the solver before this benchmark (commit 6873782: COLAMD with SuperLU's partial "
            "pivoting, no reuse of the factors, least-squares operators rebuilt every sweep, no non-orthogonal "
            "corrections) on the same scene and meshes, measured once by hand on this machine (quoted from "
            "`BEFORE` in the script, not re-measured).",
            "",
            *comparison,
            "",
        ]
    lines += [
        "LU probe: one matrix per mesh, factorised once per ordering (fill = nonzeros of L + U / nonzeros of the "
        "matrix).",
        "",
        *probe_table(results["meshes"]),
        "",
        "### Reading",
        "",
        *reading(results),
        "",
    ]
    return "\n".join(lines)


def write_markdown(path: Path, section: str) -> None:
    """Replace this benchmark's section of ``path`` (creating the file if needed)."""
    old = path.read_text() if path.exists() else ""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(replace_section(old, SECTION_HEADING, section))


def print_table(results: dict[str, Any]) -> None:
    print()
    print("\n".join(size_table(results["meshes"])))
    print()
    print("\n".join(probe_table(results["meshes"])))
    fit = results["fit"]
    if not math.isnan(fit.get("fresh_sweep", math.nan)):
        print(
            f"\nexponent b (time ~ cells^b): fresh sweep {fit['fresh_sweep']:.2f} (LU {fit['fresh_lu']:.2f}, "
            f"assembly {fit['fresh_assembly']:.2f}), reused sweep {fit['reused_sweep']:.2f}"
        )


# -- main -----------------------------------------------------------------------------------------
def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", type=int, nargs="*", default=list(DEFAULT_SIZES), help="short-funnel target cell counts")
    p.add_argument(
        "--presets", nargs="*", default=list(DEFAULT_PRESETS), help="presets timed at their default resolution"
    )
    p.add_argument("--repeat", type=int, default=None, help="timed sweeps of each kind (default: by size)")
    p.add_argument("--colamd-max", type=int, default=25000, help="largest mesh (cells) whose LU probe includes COLAMD")
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "flow_formulations.md", help="Markdown file to update")
    p.add_argument("--json", type=Path, default=ROOT / "bench" / "results" / "flow.json", help="raw results")
    p.add_argument("--render-only", action="store_true", help="rewrite the Markdown from the --json file")
    args = p.parse_args(argv)
    if any(n < 1 for n in args.sizes) or (args.repeat is not None and args.repeat < 1):
        p.error("sizes and --repeat must be positive")
    return args


def measure(args: argparse.Namespace, argv: Sequence[str], workdir: Path) -> dict[str, Any]:
    start = time.perf_counter()
    machine = machine_info()
    meshes = []
    jobs = [(name, None) for name in args.presets] + [(SCALING_PRESET, n) for n in sorted(args.sizes)]
    for name, cells in jobs:
        label = f"~{cells} cells" if cells else "default resolution"
        print(f"[flow] {name}, {label}: setting up, timing fresh and reused sweeps", flush=True)
        m = measure_mesh(name, cells, workdir, args.repeat, args.colamd_max)
        s = m["summary"]
        print(
            f"[flow]   {m['cells']} cells: fresh {_s(s['fresh_sweep_s'])} s/sweep (LU {_s(s['fresh_lu_s'])} s), "
            f"reused {_s(s['reused_sweep_s'])} s/sweep ({s['reused_iterations']:g} GMRES its)",
            flush=True,
        )
        meshes.append(m)
        gc.collect()
    scaling = [m for m in meshes if m["mesh"] == SCALING_PRESET and m["target_cells"]]
    cells = [m["cells"] for m in scaling]
    fit = {
        key: fit_exponent(cells, [m["summary"][f"{key}_s"] for m in scaling])
        for key in ("fresh_sweep", "fresh_lu", "fresh_assembly", "reused_sweep")
    }
    machine["load_average_end"] = _load_average()
    return {
        "benchmark": "flow",
        "date": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "command": command_line(argv, __file__),
        "machine": machine,
        "settings": {"sizes": sorted(args.sizes), "presets": args.presets, "repeat": args.repeat},
        "solver_params": SOLVER_PARAMS,
        "meshes": meshes,
        "fit": fit,
        "before": BEFORE,
        "wall_time_s": time.perf_counter() - start,
    }


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(argv)
    if args.render_only:
        results = json.loads(args.json.read_text())
    else:
        with contextlib.ExitStack() as stack:
            workdir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="fipyseg-bench-flow-")))
            results = measure(args, argv, workdir)
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=1) + "\n")
    print_table(results)
    write_markdown(args.out, render_section(results))
    print(f"\n[flow] wrote the section {SECTION_HEADING[3:]!r} of {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
