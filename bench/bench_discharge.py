"""Benchmark: the coupled flow + granular-energy update of a silo discharge, and error against run time.

Part 1 (cost). The short funnel-flow silo (planar) with the discharge's
flow stage: ``navier_stokes`` (Stokes, plug outlet), ``granular_energy`` and
``artoni``, with the calibrated closure of ``fipyseg.silo.FLOW_CLOSURE``, plus
the level set (the free surface moves between updates). After a warm-up of
40 steps (the start-up, where every update hits its sweep cap), ``--repeat``
flow updates are timed one by one (``flow_every = 1``, at most ``flow_sweeps``
= 6 sweeps per update as in a discharge). Reported per mesh: the median wall
time of an update, its sweeps, the median time of one sweep of each of the
three submodels, and the cost per physical step of a discharge: update /
``flow_every`` + one level-set step, with ``flow_every`` = 10 for the 6-sweep
updates (the earlier schedule) and 5 for the one-sweep updates (the silo
scenes' ``fipyseg.silo.DISCHARGE_TIME``). Meshes: the two short presets at default resolution and the funnel
silo meshed to about 5k, 10k, 20k and 80k cells; ``time ~ cells^b`` fitted.

Part 1 also times the one-sweep update (``flow_sweeps = 1``: flow, energy and
viscosity swept once, the viscosity lagged) on the 10k-cell mesh.

Part 2 (error against run time). The coarse ``short-funnel-r4.3-w0.20`` scene
(all submodels, fines included) discharged to 26 % with the flow re-solved
every ``flow_every`` steps with at most ``flow_sweeps`` sweeps, at a CFL
number (``--variants EVERYxSWEEPS[@CFL]``); against the first variant (every
2 steps, 6 sweeps): the change of the stagnant share at 25 % and the largest
change of a sample's normalised fines fraction, with each run's wall time.

Run it through ``make bench`` (``bench/run_all.py``), or directly::

    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_discharge.py --sizes 5000 10000 20000 80000

It writes its section of ``docs/performance.md`` and the raw numbers as JSON.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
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

from bench_species import (  # noqa: E402
    _load_average,
    command_line,
    fit_exponent,
    machine_info,
    machine_lines,
    publish,
)

from fipyseg.core.sweep import SweepManager, TimeControl  # noqa: E402
from fipyseg.geometry import make_mesh, preset_info  # noqa: E402
from fipyseg.geometry.builder import cell_size_for_cells  # noqa: E402
from fipyseg.physics import ArtoniRheology, ConservativeLevelSet, GranularEnergy, Mixture, NavierStokes  # noqa: E402
from fipyseg.silo import DISCHARGE_TIME, FLOW_CLOSURE, GLASS_BEADS, SHORT_FLOW_RATES  # noqa: E402

SECTION_HEADING = "## Silo discharge: flow + energy update (bench/bench_discharge.py)"
MIXTURE = Mixture(*GLASS_BEADS["4.3"], omega0=0.2, rho_bulk=1450.0)


def _command(args: Sequence[str]) -> str:
    """The command line of this run."""
    return command_line(args, __file__)


def _params(section: str) -> dict[str, Any]:
    return {k: v for k, v in FLOW_CLOSURE[section].items() if k != "model"}


def build(preset: str, workdir: Path, cells: int | None, flow_sweeps: int = 6) -> tuple[SweepManager, dict[str, Any]]:
    """The flow stage of a discharge (and the free surface) on ``preset``, optionally re-meshed to ``cells``.

    ``flow_sweeps`` caps the sweeps of one update (6 in a discharge, 1 for the one-sweep step).
    """
    info = preset_info(preset, "default")
    geo = info.geometry
    if cells is not None:
        geo = geo.with_cell_size(cell_size_for_cells(geo, cells))
    silo = make_mesh(geo, workdir)
    regime = preset.split("-")[1]
    flow = NavierStokes(outlet_mode="flow_rate", outlet_flow_rate=SHORT_FLOW_RATES[regime], **_params("flow"))
    rheology = ArtoniRheology(**_params("rheology"))
    energy = GranularEnergy(rheology=rheology, **_params("energy"))
    surface = ConservativeLevelSet(fill_height=info.fill_height, granular_density=MIXTURE.rho_bulk, air_density=1.2)
    tc = TimeControl(
        dt=1e-3, dt_max=DISCHARGE_TIME["dt_max"], cfl=0.5, coupling="staged", flow_every=1, flow_sweeps=flow_sweeps
    )
    run = SweepManager(silo, [flow, energy, rheology, surface], tc, context={"mixture": MIXTURE})
    return run, {"flow": flow, "energy": energy, "rheology": rheology, "surface": surface}


def measure(preset: str, cells: int | None, repeat: int, warmup: int, flow_sweeps: int = 6) -> dict[str, Any]:
    """Median cost of a flow + energy update on one mesh (at most ``flow_sweeps`` sweeps an update)."""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run, parts = build(preset, Path(tmp), cells, flow_sweeps)
        setup_s = time.perf_counter() - t0
        totals = {name: 0.0 for name in ("flow", "energy", "rheology", "surface")}
        counts = dict.fromkeys(totals, 0)
        for name, sm in parts.items():
            original = sm.sweep

            def timed(dt, _orig=original, _name=name):
                start = time.perf_counter()
                try:
                    return _orig(dt)
                finally:
                    totals[_name] += time.perf_counter() - start
                    counts[_name] += 1

            sm.sweep = timed
        for _ in range(warmup):
            run.advance_one(run.dt)
        steps = []
        for _ in range(repeat):
            before_t = dict(totals)
            before_n = dict(counts)
            start = time.perf_counter()
            run.advance_one(run.dt)
            wall = time.perf_counter() - start
            steps.append(
                {
                    "wall_s": wall,
                    "flow_sweeps": counts["flow"] - before_n["flow"],
                    **{f"{k}_s": totals[k] - before_t[k] for k in totals},
                }
            )
        n = run.mesh.mesh.numberOfCells
    med = {k: statistics.median(s[k] for s in steps) for k in steps[0]}
    update = med["flow_s"] + med["energy_s"] + med["rheology_s"]
    sweeps = med["flow_sweeps"]
    return {
        "preset": preset,
        "cells": int(n),
        "flow_sweeps_cap": flow_sweeps,
        "setup_s": setup_s,
        "repeat": repeat,
        "steps": steps,
        "update_s": update,
        "sweeps_per_update": sweeps,
        "flow_sweep_s": med["flow_s"] / max(sweeps, 1),
        "energy_sweep_s": med["energy_s"] / max(sweeps, 1),
        "rheology_sweep_s": med["rheology_s"] / max(sweeps, 1),
        "surface_step_s": med["surface_s"],
        "per_physical_step_s": update / _schedule(flow_sweeps) + med["surface_s"],
    }


def _schedule(flow_sweeps: int) -> int:
    """Steps between flow updates of a discharge whose updates make at most ``flow_sweeps`` sweeps."""
    return DISCHARGE_TIME["flow_every"] if flow_sweeps == DISCHARGE_TIME["flow_sweeps"] else 10


def parse_variant(text: str) -> tuple[int, int, float]:
    """``"EVERYxSWEEPS"`` or ``"EVERYxSWEEPS@CFL"`` -> (flow_every, flow_sweeps, cfl); CFL 0.5 if omitted."""
    head, _, cfl = text.partition("@")
    every, _, sweeps = head.partition("x")
    return int(every), int(sweeps or 6), float(cfl or DISCHARGE_TIME["cfl"])


def error_vs_runtime(variants: Sequence[tuple[int, int, float]], stop: float) -> list[dict[str, Any]]:
    """Coarse funnel discharges, per ``(k, s, cfl)``: the flow re-solved every ``k`` steps with at most ``s``
    sweeps, the step set by the CFL number ``cfl``.

    The first variant is the reference of the changes reported.
    """
    from fipyseg.runner import run_scene
    from fipyseg.scene import load_scene

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for k, n_sweeps, cfl in variants:
            sets = [
                f"time.flow_every={k}",
                f"time.flow_sweeps={n_sweeps}",
                f"time.cfl={cfl}",
                f"discharge.stop_fraction={stop}",
                "output.fields=false",
                "output.figures=false",
                "output.checkpoint_seconds=0",
            ]
            scene = load_scene("short-funnel-r4.3-w0.20", sets, "coarse")
            out = Path(tmp) / f"every{k}-sweeps{n_sweeps}-cfl{cfl}"
            start = time.perf_counter()
            summary = run_scene(scene, out)
            wall = time.perf_counter() - start
            samples = [float(line.split(",")[3]) for line in (out / "outlet.csv").read_text().splitlines()[1:]]
            rows.append(
                {
                    "flow_every": k,
                    "flow_sweeps": n_sweeps,
                    "cfl": cfl,
                    "wall_s": wall,
                    "steps": summary["steps"],
                    "stagnant_fraction_25": summary["stagnant_fraction_25"],
                    "normalized_fines": samples,
                    "unconverged_flow_updates": summary["unconverged_flow_updates"],
                }
            )
    ref = rows[0]
    for r in rows:
        n = min(len(r["normalized_fines"]), len(ref["normalized_fines"]))
        diff = np.abs(np.array(r["normalized_fines"][:n]) - np.array(ref["normalized_fines"][:n]))
        r["max_sample_change"] = float(diff.max()) if n else math.nan
        r["stagnant_change"] = abs(r["stagnant_fraction_25"] - ref["stagnant_fraction_25"])
    return rows


def render(results: dict[str, Any]) -> str:
    lines = [SECTION_HEADING, ""]
    lines.append(
        f"Measured {results['date']} with `{results['command']}` (median over the timed updates, after "
        f"{results['warmup']} warm-up steps). An update is one re-solution of the quasi-steady flow stage "
        "(Stokes flow, granular energy, Artoni viscosity) with at most 6 sweeps, or with one sweep (the "
        f"silo scenes: one every {DISCHARGE_TIME['flow_every']} steps); the cost per physical step of a "
        "discharge is update / (steps between updates: 10 for 6 sweeps, "
        f"{DISCHARGE_TIME['flow_every']} for one) plus one step of the level set."
    )
    lines += ["", "Machine:", "", *machine_lines(results["machine"]), ""]
    lines += [
        "| mesh | cells | update (s) | sweeps | flow sweep (s) | energy sweep (s) | rheology sweep (s) "
        "| level-set step (s) | per physical step (s) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in results["sizes"]:
        label = r["preset"] + (" (default)" if r.get("default") else "")
        if r.get("flow_sweeps_cap", 6) != 6:
            label += f", at most {r['flow_sweeps_cap']} sweep(s)"
        lines.append(
            f"| {label} | {r['cells']} | {r['update_s']:.3f} | {r['sweeps_per_update']:.0f} | "
            f"{r['flow_sweep_s']:.3f} | {r['energy_sweep_s']:.4f} | {r['rheology_sweep_s']:.4f} | "
            f"{r['surface_step_s']:.4f} | {r['per_physical_step_s']:.3f} |"
        )
    fit = results.get("fit")
    if fit:
        lines += ["", f"Scaling of the update with the cells of the funnel meshes: time ~ cells^{fit:.2f}."]
    ten = [r for r in results["sizes"] if not r.get("default") and 8000 <= r["cells"] <= 12500]
    if ten:
        r = ten[0]
        verdict = "meets" if r["update_s"] < 0.5 else "misses"
        lines += [
            "",
            f"Target (issue: flow solver): a coupled flow + energy step on a 10k-cell mesh in under 0.5 s. "
            f"At {r['cells']} cells one update with at most 6 sweeps takes {r['update_s']:.2f} s ({verdict} the "
            f"target; {r['flow_sweep_s']:.2f} s per flow sweep), and {r['per_physical_step_s']:.3f} s per "
            "physical step of a discharge that re-solves the flow so every 10 steps.",
        ]
        for one in (x for x in ten[1:] if x.get("flow_sweeps_cap") == 1):
            verdict = "meets" if one["update_s"] < 0.5 else "misses"
            lines.append(
                f"A one-sweep step, the update of the silo scenes (flow, energy and viscosity each swept once, "
                f"the viscosity lagged), takes {one['update_s']:.3f} s at {one['cells']} cells ({verdict} the "
                f"target), {one['per_physical_step_s']:.3f} s per physical step."
            )
    ev = results.get("error_vs_runtime")
    if ev:
        lines += [
            "",
            "Error against run time: coarse `short-funnel-r4.3-w0.20` to "
            f"{results['error_stop']:.0%} discharged, the flow re-solved every `flow_every` steps with at most "
            "`flow_sweeps` sweeps, the step set by the CFL number; changes against the first row "
            f"(flow_every = {ev[0]['flow_every']}, flow_sweeps = {ev[0]['flow_sweeps']}, CFL {ev[0]['cfl']}):",
            "",
            "| flow_every | flow_sweeps | CFL | wall (s) | steps | stagnant share at 25 % | change "
            "| max change of a sample (normalised fines) | unconverged updates |",
            "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for r in ev:
            lines.append(
                f"| {r['flow_every']} | {r['flow_sweeps']} | {r['cfl']} | {r['wall_s']:.0f} | {r['steps']} | "
                f"{r['stagnant_fraction_25']:.3f} | "
                f"{r['stagnant_change']:.3f} | {r['max_sample_change']:.3f} | {r['unconverged_flow_updates']} |"
            )
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="*", default=[5000, 10000, 20000, 80000])
    p.add_argument("--one-sweep-sizes", type=int, nargs="*", default=[10000], help="meshes timed at 1 sweep/update")
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--warmup", type=int, default=40)
    p.add_argument(
        "--variants",
        nargs="*",
        default=["2x6", "5x6", "10x6", "20x6", "10x3", "10x1", "2x1", "10x6@0.9"],
        help="discharge variants EVERYxSWEEPS[@CFL] for the error against run time; the first is the reference",
    )
    p.add_argument("--error-stop", type=float, default=0.26)
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "performance.md")
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--from-json", type=Path, help="render the results of an earlier --json run, measure nothing")
    args = p.parse_args(argv)
    if args.from_json:
        results = json.loads(args.from_json.read_text())
        for r in results["sizes"]:  # the per-step cost under the current schedule
            cap = r.get("flow_sweeps_cap", 6)
            r["per_physical_step_s"] = r["update_s"] / _schedule(cap) + r["surface_step_s"]
        section = render(results)
        print(section)
        publish(args.out, SECTION_HEADING, section)
        return 0
    results: dict[str, Any] = {
        "date": _dt.date.today().isoformat(),
        "command": _command(sys.argv[1:] if argv is None else list(argv)),
        "warmup": args.warmup,
        "machine": {**machine_info(), "load_average_start": _load_average()},
        "sizes": [],
    }
    for preset in ("short-funnel", "short-mass"):
        r = measure(preset, None, args.repeat, args.warmup)
        r["default"] = True
        results["sizes"].append(r)
        print(f"{preset} default: {r['cells']} cells, update {r['update_s']:.3f} s", flush=True)
    for n in args.sizes:
        r = measure("short-funnel", n, max(2, args.repeat if n <= 20000 else 2), args.warmup)
        results["sizes"].append(r)
        print(f"funnel {r['cells']} cells: update {r['update_s']:.3f} s ({r['sweeps_per_update']} sweeps)", flush=True)
    for n in args.one_sweep_sizes:
        r = measure("short-funnel", n, max(2, args.repeat), args.warmup, flow_sweeps=1)
        results["sizes"].append(r)
        print(f"funnel {r['cells']} cells, 1 sweep: update {r['update_s']:.3f} s", flush=True)
    scaled = [r for r in results["sizes"] if not r.get("default") and r["flow_sweeps_cap"] == 6]
    if len(scaled) >= 2:
        results["fit"] = fit_exponent([r["cells"] for r in scaled], [r["update_s"] for r in scaled])
    if args.variants:
        results["error_stop"] = args.error_stop
        results["error_vs_runtime"] = error_vs_runtime([parse_variant(v) for v in args.variants], args.error_stop)
    results["machine"]["load_average_end"] = _load_average()
    section = render(results)
    print(section)
    publish(args.out, SECTION_HEADING, section, args.json, results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
