"""The outlet-law and linear-solver examples of docs/extending.rst run as printed."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

PAGE = Path(__file__).resolve().parents[1] / "docs" / "extending.rst"


def code_block(heading: str) -> str:
    """The first ``code-block:: python`` after ``heading`` on the page, dedented."""
    text = PAGE.read_text(encoding="utf-8")
    after = text[text.index(f"\n{heading}\n") :]
    block = re.search(r"\.\. code-block:: python\n\n((?:(?:   .*)?\n)+)", after)
    assert block is not None, heading
    return "\n".join(line[3:] for line in block.group(1).splitlines())


def test_the_outlet_law_example_sets_the_discharge_time():
    from fipyseg.physics.flow import OutletLaw
    from fipyseg.scene import load_scene
    from fipyseg.silo import discharge_time_estimate

    exec(compile(code_block("A new outlet law"), "extending.rst", "exec"), {})
    try:
        scene = load_scene("short-funnel-r4.3-w0.20", ["flow.outlet_mode=beverloo_coarse"], "coarse")
        mean = load_scene("short-funnel-r4.3-w0.20", ["flow.outlet_mode=beverloo"], "coarse")
        # the coarse diameter, larger than the mean, leaves a smaller effective outlet: a longer discharge
        assert discharge_time_estimate(scene) > discharge_time_estimate(mean)
    finally:
        OutletLaw._registry.pop("beverloo_coarse")


def test_the_linear_solver_example_is_picked_by_name():
    from fipyseg.solvers import BACKENDS, SolverService

    saved = dict(BACKENDS)
    try:
        exec(compile(code_block("A new linear solver"), "extending.rst", "exec"), {})
        solver = SolverService("dense").direct_solver(ordering="natural")
        a = sp.csc_matrix(np.array([[4.0, 1.0], [2.0, 3.0]]))
        assert solver.solve(a, np.array([1.0, 2.0])) == pytest.approx(np.linalg.solve(a.toarray(), [1.0, 2.0]))
    finally:
        BACKENDS.clear()
        BACKENDS.update(saved)
