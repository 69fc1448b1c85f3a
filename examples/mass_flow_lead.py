"""Mass-flow outlet curves against the ideal radial-flow lead of the fines.

Give finished mass-flow runs (``fipyseg run short-mass-... --out DIR``), each
optionally as ``DIR=LABEL``, cut into the same samples. The ideal curve of
:mod:`fipyseg.verification.radial_lead` (free-slip walls, Jenike's radial
field, the first run's percolation at omega0) is computed for the first run's
scene and samples. For example, the wall slip at the default resolution::

    .venv/bin/fipyseg run short-mass-r4.3-w0.20 --out runs/slip2
    .venv/bin/fipyseg run short-mass-r4.3-w0.20 --set flow.slip_length=0.01 --out runs/slip10
    .venv/bin/fipyseg run short-mass-r4.3-w0.20 --set flow.slip_length=1.0 --out runs/free
    .venv/bin/python examples/mass_flow_lead.py runs/free="free slip" runs/slip10="10 mm" \\
        runs/slip2="2 mm" --out mass_flow_lead.png

It prints every run's samples, the largest difference from the ideal curve
over the samples whose fines come from the hopper's radial field and over
all samples, and the largest deviation from omega0 after the first sample.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fipyseg.discharge import read_outlet, sample_midpoints
from fipyseg.errors import SceneError
from fipyseg.output import OutletCurve, plot_outlet_curves
from fipyseg.scene import load_scene
from fipyseg.verification import RadialLeadCurve, radial_lead_for_scene


def _parse(spec: str) -> tuple[Path, str]:
    path, _, label = spec.partition("=")
    return Path(path), label or Path(path).name


def compare(runs: Sequence[tuple[Path, str]]) -> tuple[RadialLeadCurve, list[dict[str, Any]]]:
    """The ideal curve for the first run, and one row per run with its differences from it."""
    ideal: RadialLeadCurve | None = None
    rows = []
    for path, label in runs:
        if not (path / "outlet.csv").is_file():
            raise SystemExit(f"{path}: no outlet.csv (not a finished discharge run)")
        samples = read_outlet(path / "outlet.csv")
        if ideal is None:
            try:
                scene = load_scene(str(path / "scene.toml"))
                ideal = radial_lead_for_scene(scene, np.array([r[1] for r in samples]))
            except (SceneError, ValueError) as exc:
                raise SystemExit(f"{path}: {exc}") from None
        x, y = sample_midpoints(samples)
        n, m = ideal.radial_samples, min(len(y), ideal.normalized_fines.size)
        rows.append(
            {
                "label": label,
                "x": x,
                "y": y,
                "radial_difference": float(np.max(np.abs(y[:n] - ideal.normalized_fines[:n]))),
                "difference": float(np.max(np.abs(y[:m] - ideal.normalized_fines[:m]))),
                "deviation_after_first": float(np.max(np.abs(y[1:] - 1.0))) if y.size > 1 else float("nan"),
            }
        )
    assert ideal is not None
    return ideal, rows


def main(argv: Sequence[str] | None = None) -> tuple[RadialLeadCurve, list[dict[str, Any]]]:
    """Print the table, write the plot; return the ideal curve and the rows of :func:`compare`."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", help="mass-flow run folders, each DIR or DIR=LABEL")
    p.add_argument("--out", type=Path, default=Path("mass_flow_lead.png"))
    p.add_argument("--title", default="mass flow: the outlet and the ideal radial-flow lead")
    args = p.parse_args(argv)
    ideal, rows = compare([_parse(s) for s in args.runs])
    n = ideal.radial_samples
    print(
        f"ideal radial flow: tail {ideal.tail_fraction:.3f} of the fill without fines, "
        f"hopper {ideal.hopper_fraction:.3f}, {n} samples from the radial field"
    )
    print("  " + " ".join(f"{v:.2f}" for v in ideal.normalized_fines))
    print(f"{'run':<14} {'max |diff| radial':>18} {'all':>6} {'max |y - 1| after 1st':>22}")
    for r in rows:
        diffs = f"{r['radial_difference']:>18.3f} {r['difference']:>6.3f} {r['deviation_after_first']:>22.3f}"
        print(f"{r['label']:<14} {diffs}")
        print("  " + " ".join(f"{v:.2f}" for v in r["y"]))
    ends = ideal.mass_discharged
    mid = 0.5 * (np.r_[0.0, ends[:-1]] + ends)
    curves = [OutletCurve(r["label"], r["x"], r["y"], "o-", 4.0) for r in rows]
    curves.append(OutletCurve("ideal radial flow (free slip)", mid, ideal.normalized_fines, "k--", None))
    print(f"plot: {plot_outlet_curves(curves, args.out, args.title)}")
    return ideal, rows


if __name__ == "__main__":
    main()
