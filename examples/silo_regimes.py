"""Funnel and mass flow with one closure: the maps of the paper's Figs. 5-6.

Runs ``short-funnel-r4.3-w0.20`` and ``short-mass-r4.3-w0.20`` (planar) until
a quarter of the solids has left, prints the stagnant share of the granular
region (speed below 1 % of the mean outlet speed; funnel flow > 0.15, mass
flow < 0.05) and copies the speed, shear-rate and fines maps at 25 %
discharged into ``--out`` (the documentation's figures come from here)::

    .venv/bin/python examples/silo_regimes.py --resolution default --out docs/figures

A whole run at the default resolution takes minutes; ``--resolution coarse``
is the quick look.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from collections.abc import Sequence
from pathlib import Path

from fipyseg.runner import run_scene
from fipyseg.scene import load_scene

CASES = ("short-funnel-r4.3-w0.20", "short-mass-r4.3-w0.20")
MAPS = ("speed_25.png", "shear_rate_25.png", "omega_25.png")


def main(argv: Sequence[str] | None = None) -> dict[str, dict]:
    """Run both silos to 26 % discharged; return their summaries (stagnant share, runtime, cells)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--resolution", default="coarse", choices=("coarse", "default", "fine"))
    p.add_argument("--out", type=Path, default=Path("silo_regimes"))
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in CASES:
            scene = load_scene(name, ["discharge.stop_fraction=0.26", "output.checkpoint_seconds=0"], args.resolution)
            run_dir = Path(tmp) / name
            summary = run_scene(scene, run_dir)
            regime = "funnel" if "funnel" in name else "mass"
            for m in MAPS:
                shutil.copy(run_dir / "figures" / m, args.out / f"{regime}_{args.resolution}_{m}")
            results[name] = {k: summary[k] for k in ("cells", "steps", "runtime_s", "stagnant_fraction_25", "outlet")}
            print(
                f"{name}: stagnant share at 25 % discharged {summary['stagnant_fraction_25']:.3f} "
                f"({summary['cells']} cells, {summary['steps']} steps, {summary['runtime_s']:.0f} s)"
            )
    (args.out / f"silo_regimes_{args.resolution}.json").write_text(json.dumps(results, indent=1))
    return results


if __name__ == "__main__":
    main()
