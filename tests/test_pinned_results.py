"""Pinned results: a refactoring must leave a few presets' outcomes as they are, to round-off.

``tests/data/pinned_results.json`` holds, for each case below, the outlet
curve (normalised fines per sample) of a short coarse discharge, or the final
fines fraction of every cell of the sheared column, and a few summary values. A change of
the physics or of its discretisation that is meant to change them rewrites the
file (``python tests/test_pinned_results.py --write``) in the same commit,
which says why; anything else that moves them is a bug.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

import pytest

PINS = Path(__file__).parent / "data" / "pinned_results.json"
#: name -> (scene, assignments); every case at the coarse resolution, without fields or figures
CASES: dict[str, tuple[str, tuple[str, ...]]] = {
    "short_funnel_30": ("short-funnel-r4.3-w0.20", ("discharge.stop_fraction=0.3",)),
    "short_mass_axisymmetric_30": (
        "short-mass-r4.3-w0.20",
        ("discharge.stop_fraction=0.3", "geometry.axisymmetric=true"),
    ),
    "dem_slab_mass_30": ("dem-slab-mass", ("discharge.stop_fraction=0.3",)),
    "sheared_column": ("sheared-column", ("time.t_end=2.0",)),
}
QUIET = ("output.fields=false", "output.figures=false")
#: summary values pinned with the curves
SUMMARY_KEYS = ("steps", "cells", "fraction_discharged", "discharge_time_s", "fines_conservation_error")
#: round-off: the largest difference allowed in a normalised fines value or a fraction (-)
ROUND_OFF = 1e-9


def measure(name: str, folder: Path) -> dict[str, object]:
    """Run case ``name`` into ``folder``; its pinned values (at full precision, not as the CSV files round them)."""
    from fipyseg.core.observers import Observer
    from fipyseg.observers import OutletSampler
    from fipyseg.runner import run_scene
    from fipyseg.scene import load_scene

    class Capture(Observer):
        def on_finish(self, run) -> None:
            sampler = next((o for o in run.observers if isinstance(o, OutletSampler)), None)
            if sampler is not None:  # normalised fines per outlet sample
                self.curve = [float(row[3]) for row in sampler.samples()]
            else:  # omega in every cell
                self.curve = [float(w) for w in run.fields["omega"].value]

    source, assignments = CASES[name]
    scene = load_scene(source, [*QUIET, *assignments], "coarse")
    capture = Capture()
    summary = run_scene(scene, folder / name, observers=[capture])
    out: dict[str, object] = {k: summary[k] for k in SUMMARY_KEYS if k in summary}
    out["curve"] = capture.curve
    return out


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(CASES))
def test_result_is_the_pinned_one(tmp_path, name):
    pinned = json.loads(PINS.read_text(encoding="utf-8"))[name]
    got = measure(name, tmp_path)
    assert got["steps"] == pinned["steps"] and got["cells"] == pinned["cells"]
    assert len(got["curve"]) == len(pinned["curve"])
    worst = max(abs(a - b) for a, b in zip(got["curve"], pinned["curve"], strict=True))
    assert worst <= ROUND_OFF, f"{name}: the curve moved by up to {worst:.3g}"
    for key in ("fraction_discharged", "discharge_time_s"):
        if key in pinned:
            assert got[key] == pytest.approx(pinned[key], abs=ROUND_OFF, rel=ROUND_OFF), key
    if "fines_conservation_error" in pinned:
        assert got["fines_conservation_error"] < 1e-10


def write() -> None:
    """Run every case and rewrite the pinned values."""
    with tempfile.TemporaryDirectory() as tmp:
        pins = {name: measure(name, Path(tmp)) for name in sorted(CASES)}
    header = {
        "provenance": "written by 'python tests/test_pinned_results.py --write' (tests/test_pinned_results.py runs the "
        "cases, coarse, without fields or figures); rewritten only by a change meant to move the results"
    }
    PINS.write_text(json.dumps({**header, **pins}, indent=1) + "\n", encoding="utf-8")
    print(f"wrote {PINS}")


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        raise SystemExit("usage: python tests/test_pinned_results.py --write")
    write()
