"""Whole-discharge convergence: a mesh study and a time-step study of a cheap silo scene.

``dem-slab-mass`` (planar, 28 mm bin, 15 deg hopper) from the coarse
resolution, three levels each, to 50 % discharged: the mesh study refines
the cells x 2 per level (the step following its CFL rule), the time study
halves every limit of the adaptive step at the coarse mesh. Both run
through :func:`fipyseg.convergence.convergence_study` and are read back
from ``convergence.json``; what is measured and why is in
docs/verification.rst, *Convergence of whole discharges*.

"Contraction" is what the issue asks for: each refinement changes the outlet
samples less than the last, measured as the RMS and the largest change over
the samples every level holds (the full ones, to 50 % discharged).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fipyseg.convergence import Settings, convergence_study

SCENE = "dem-slab-mass"
#: every level: stopped at half discharged, no figures (output.fields is off in every study level)
ASSIGNMENTS = ("discharge.stop_fraction=0.5", "output.figures=false")


def _study(root: Path, vary: str) -> dict[str, Any]:
    settings = Settings(SCENE, vary, 3, "coarse", ASSIGNMENTS)
    result = convergence_study(settings, root / vary, jobs=2)
    assert [lv["status"] for lv in result["levels"]] == ["done"] * 3, result["levels"]
    return json.loads((root / vary / "convergence.json").read_text())


def _samples(result: dict[str, Any]) -> np.ndarray:
    """The outlet samples every level holds (levels x samples, normalised fines)."""
    names = [n for n in result["observed_order"]["overall"]["over"]]
    return np.array([[lv[n] for n in names] for lv in result["levels"]], dtype=float)


def _changes(values: np.ndarray) -> tuple[list[float], list[float]]:
    """RMS and largest |change| of the samples from each level to the next (normalised fines)."""
    d = np.diff(values, axis=0)
    return [float(np.sqrt(np.mean(x**2))) for x in d], [float(np.max(np.abs(x))) for x in d]


@pytest.fixture(scope="module")
def studies(tmp_path_factory) -> dict[str, dict[str, Any]]:
    root = tmp_path_factory.mktemp("discharge_convergence")
    return {vary: _study(root, vary) for vary in ("time", "mesh")}


@pytest.mark.slow
def test_time_study_contracts_at_first_order_or_below(studies):
    """Halving the step changes the outlet curve less each time, at an order in [0.4, 1.6].

    The changes and the overall order (that of the RMS of successive
    differences) are in docs/verification.rst, *Convergence of whole
    discharges*. The schemes are first order in time (implicit Euler for the
    fines, the flow frozen between updates every 5 steps: a lag of order
    dt), so the asymptotic order is 1; the lower bound 0.4 admits the
    pre-asymptotic levels of this study and still fails a sequence that does
    not converge (order 0, R >= 1), the upper bound 1.6 fails a sequence that
    would claim second order. The finest level's GCI per sample is too large
    for a bound read off these values to mean more than the order.
    """
    result = studies["time"]
    assert len({lv["cells"] for lv in result["levels"]}) == 1  # one mesh
    steps = [lv["steps"] for lv in result["levels"]]
    assert all(1.8 <= b / a <= 2.2 for a, b in zip(steps, steps[1:], strict=False)), steps
    rms, worst = _changes(_samples(result))
    assert rms[1] < rms[0] and worst[1] < worst[0], (rms, worst)
    order = result["observed_order"]["overall"]["value"]
    assert order is not None and 0.4 <= order <= 1.6, result["observed_order"]["overall"]
    # the time error is small against the samples' spread from omega0 (the first sample's lead)
    assert rms[0] < 0.02


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    raises=AssertionError,
    reason="measured: the mesh levels (838, 1658, 3264 cells) change the samples by RMS 0.0154 then 0.0256 "
    "(largest 0.0198 then 0.0344), R = 1.66, and a fourth level (6548 cells) by 0.0284 (R = 1.11): the fines "
    "pile up in a wall layer thinner than the cells (omega_max 0.56, 0.69, 0.83, 0.96) while the flow converges; "
    "docs/verification.rst, Convergence of whole discharges",
)
def test_mesh_study_contracts(studies):
    """Refining the mesh (cells x 2 per level) changes the outlet curve less each time, at an order in [0.4, 2.5].

    The order range: first-order upwind fluxes for the fines and the level
    set's FCT (second order where smooth) bound the asymptotic order between
    1 and 2; 0.4 admits pre-asymptotic levels and fails a non-converging
    sequence, 2.5 fails an order no scheme here has.
    """
    result = studies["mesh"]
    cells = [lv["cells"] for lv in result["levels"]]
    assert all(1.5 <= b / a <= 2.5 for a, b in zip(cells, cells[1:], strict=False)), cells
    rms, worst = _changes(_samples(result))
    assert rms[1] < rms[0] and worst[1] < worst[0], (rms, worst)
    order = result["observed_order"]["overall"]["value"]
    assert order is not None and 0.4 <= order <= 2.5, result["observed_order"]["overall"]


@pytest.mark.slow
def test_mesh_study_flow_converges_while_the_fines_do_not(studies):
    """What the mesh study shows apart from the samples: the discharge's timing is mesh-converged.

    The flow is imposed at the outlet (a plug of fixed speed), so the time to
    50 % discharged is set by it: the levels agree within 0.1 %, which a
    broken flow or level set on a finer mesh would not. The samples all lie
    above omega0 (mass flow: the fines gathered at the walls lead) on every
    level.
    """
    result = studies["mesh"]
    times = [lv["discharge_time_s"] for lv in result["levels"]]
    assert max(times) - min(times) < 1e-3 * max(times), times
    values = _samples(result)
    assert values.shape[1] >= 8 and np.all(values > 1.0) and np.all(np.isfinite(values))
    assert all(math.isclose(lv["fraction_discharged"], 0.5, abs_tol=0.01) for lv in result["levels"])
