"""Gray-Thornton sheared column: numerical profiles against the exact shock solution.

Runs the ``sheared-column`` scene at several resolutions, compares the
fines fraction with the exact solution (MODEL.md §7), and plots the
profiles and the segregation index S(t) = q t / H. Run it as

    python examples/sheared_column.py [--out DIR] [--sizes 50 100 200]

It prints, per resolution, the L1 error of the profile at t = H/(2q), the
time of complete segregation t(S = 0.99) against H/q, and the run time.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from fipyseg.cases import segregation_time
from fipyseg.runner import build_run
from fipyseg.scene import load_scene
from fipyseg.verification import gray_thornton_profile


def run_column(cells_high: int, workdir: Path, cfl: float = 1.0) -> dict:
    """Run the column with ``cells_high`` cells; return errors, timings and the profiles."""
    scene = load_scene(
        "sheared-column",
        [
            f"geometry.cells_high={cells_high}",
            f"time.cfl={cfl}",
            "segregation.k_law_params.value=-3.9",
            "output.fields=false",
            "output.figures=false",
        ],
    )
    run = build_run(scene, workdir)
    height, omega0 = scene.geometry.height, scene.mixture.omega0
    t_seg = segregation_time(scene, run.species)
    q = height / t_seg
    y = np.asarray(run.manager.mesh.mesh.cellCenters.value[1])
    vol = np.asarray(run.manager.mesh.mesh.cellVolumes)
    start = time.perf_counter()
    run.manager.run(0.5 * t_seg)
    w_half = np.array(run.species.omega.value)
    exact_half = gray_thornton_profile(y, 0.5 * t_seg, height, q, omega0)
    run.manager.run(1.5 * t_seg)
    seg = run.observers["segregation_index"]
    return {
        "cells_high": cells_high,
        "l1_half": float(np.sum(np.abs(w_half - exact_half) * vol) / np.sum(exact_half * vol)),
        "t_complete": seg.segregation_time,
        "t_exact": t_seg,
        "runtime_s": time.perf_counter() - start,
        "steps": run.manager.stats.steps,
        "y": y,
        "omega_half": w_half,
        "history": np.array(seg.history),
        "q": q,
        "height": height,
        "omega0": omega0,
    }


def plot(results: list[dict], path: Path) -> Path:
    """Profiles at t = H/(2q) and S(t) for every resolution, with the exact solution."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4.5))
    r0 = results[-1]
    z = np.linspace(0, r0["height"], 2001)
    ax1.plot(
        gray_thornton_profile(z, 0.5 * r0["t_exact"], r0["height"], r0["q"], r0["omega0"]),
        z * 1e3,
        "k-",
        lw=2,
        label="exact",
    )
    for r in results:
        order = np.argsort(r["y"])
        ax1.plot(r["omega_half"][order], r["y"][order] * 1e3, label=f"{r['cells_high']} cells")
        ax2.plot(r["history"][:, 0] / r["t_exact"], r["history"][:, 1], label=f"{r['cells_high']} cells")
    t = np.linspace(0, 1.5, 100)
    ax2.plot(t, np.minimum(t, 1.0), "k--", label="exact S = q t / H")
    ax1.set(xlabel="fines fraction omega", ylabel="z (mm)", title="profile at t = H / (2q)")
    ax2.set(xlabel="t q / H", ylabel="segregation index S", title="segregation index")
    ax1.legend(fontsize=8)
    ax2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> list[dict]:
    """Command-line entry: run the study, print the table, write the figure."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[50, 100, 200])
    parser.add_argument("--out", type=Path, default=Path("results/examples"))
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.sizes:
            results.append(run_column(n, Path(tmp) / str(n)))
    print("cells  L1(t=H/2q)  t(S=0.99)/(H/q)  steps  runtime_s")
    for r in results:
        ratio = float("nan") if r["t_complete"] is None else r["t_complete"] / r["t_exact"]
        print(f"{r['cells_high']:5d}  {r['l1_half']:10.4f}  {ratio:15.4f}  {r['steps']:5d}  {r['runtime_s']:9.2f}")
    print(f"figure: {plot(results, args.out / 'sheared_column.png')}")
    return results


if __name__ == "__main__":
    main()
