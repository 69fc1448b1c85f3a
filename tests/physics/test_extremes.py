"""The stress suite (`fipyseg stress`) as tests: every case at the coarse resolution.

A case passes only when it completes with its guarantees (omega in [0, 1],
finite fields, fines and solids conserved to 1e-8, and its exact or
limiting check where it has one), or when it is declared to stop and stops
with the declared message, or is declared refused and is refused naming the
declared field. A stop where completion was expected fails.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from fipyseg.errors import SceneError
from fipyseg.stress import (
    CASES,
    COLUMN,
    CONSERVATION_TOLERANCE,
    StressCase,
    evaluate,
    guarantee_problems,
    run_stress,
    select,
    stress_cases,
)

RUNS = [c for c in CASES if c.expect != "refused"]
REFUSED = [c for c in CASES if c.expect == "refused"]


def _param(case: StressCase):
    # the silo discharges are slow in all (make test-fast keeps the column cases and the judging)
    marks = [pytest.mark.slow] if case.slow or case.source != COLUMN else []
    return pytest.param(case.name, id=case.name, marks=marks)


@pytest.mark.parametrize("name", [_param(c) for c in RUNS])
def test_stress_case_meets_its_expectation(tmp_path, name):
    (result,) = run_stress(tmp_path / "stress", only=[name], jobs=1)
    assert result.met, f"{name}: {result.outcome}: {result.why or result.message}"
    assert result.outcome == result.case.expect
    if result.outcome == "completed":  # the guarantees once more, from the summary the run wrote
        s = result.summary
        assert s["nonfinite_fields"] == []
        assert s["fines_conservation_error"] <= CONSERVATION_TOLERANCE
        assert -1e-9 <= s["omega_min_all"] and s["omega_max_all"] <= 1 + 1e-9
    assert (tmp_path / "stress" / "stress.csv").is_file() and (tmp_path / "stress" / "stress.md").is_file()


@pytest.mark.parametrize("case", REFUSED, ids=[c.name for c in REFUSED])
def test_nonsense_input_is_refused_naming_the_field(case):
    from fipyseg.stress import refusal

    result = refusal(case)
    assert result.outcome == "refused" and result.met, result.why
    assert result.message.startswith(case.message + ":")


@pytest.mark.parametrize("case", REFUSED[:4] + REFUSED[-2:], ids=[c.name for c in REFUSED[:4] + REFUSED[-2:]])
def test_fipyseg_run_refuses_nonsense_input_with_exit_2_and_one_line(tmp_path, case):
    out = tmp_path / "run"
    sets = [a for x in case.assignments for a in ("--set", x)]
    proc = subprocess.run(
        [sys.executable, "-m", "fipyseg", "run", case.source, "--resolution", "coarse", "--out", str(out), *sets],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"fipyseg: error: {case.message}:")
    assert not out.exists()  # refused before anything is written


def test_every_registered_percolation_model_and_k_law_is_a_case():
    from fipyseg.physics.klaws import KLaw
    from fipyseg.physics.percolation import PercolationModel

    names = {c.name for c in CASES}
    for model, cls in PercolationModel.registered().items():
        if cls.uses_k_law:
            assert {f"model_{model}_{law}" for law in KLaw.registered()} <= names
        else:
            assert f"model_{model}" in names


def test_the_suite_at_the_default_resolution_doubles_the_column():
    coarse = {c.name: c for c in stress_cases("coarse")}
    default = {c.name: c for c in stress_cases("default")}
    assert coarse.keys() == default.keys()
    assert "geometry.cells_high=50" in coarse["cfl_10_fixed_column"].assignments
    assert "geometry.cells_high=100" in default["cfl_10_fixed_column"].assignments
    with pytest.raises(SceneError, match="--resolution"):
        stress_cases("fine")


def test_select_refuses_an_unknown_case():
    assert [c.name for c in select(CASES, ["static_bed"])] == ["static_bed"]
    with pytest.raises(SceneError, match="--only: no case 'nope'"):
        select(CASES, ["nope"])


# -- the judging itself, on made-up summaries ---------------------------------------------------
_SCENE = {"segregation": {"bounds_tolerance": 1e-9}, "domain": {"model": "conservative_level_set"}}
_GOOD = {
    "nonfinite_fields": [],
    "omega_min_all": 0.0,
    "omega_max_all": 1.0,
    "fines_conservation_error": 1e-15,
    "solids_conservation_error": 1e-15,
}


def _judge(expect="completed", status="done", stop_line="", summary=None, **kw):
    case = StressCase("made_up", "made up", "short-funnel-r1.9-w0.20", expect=expect, **kw)
    return evaluate(case, status, stop_line, summary, _SCENE, Path("."))


def test_a_stop_where_completion_was_expected_fails():
    result = _judge(status="failed", stop_line="step 3 failed: 'fines_transport' did not converge in 40 sweeps")
    assert result.outcome == "stopped" and not result.met


def test_a_declared_stop_passes_only_with_its_message_and_what_it_computed():
    kept = {**_GOOD, "status": "stopped"}
    line = "phi left [0, 1]; raise domain.advection_substeps"
    assert _judge("stopped", "failed", line, summary=kept, message="substeps").met
    assert not _judge("stopped", "failed", line, summary=None, message="substeps").met  # nothing kept
    assert not _judge("stopped", "failed", "did not converge", summary=kept, message="substeps").met
    assert not _judge("stopped", "done", summary=_GOOD, message="substeps").met  # it was to stop


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("nonfinite_fields", ["velocity"]),
        ("omega_min_all", -1e-6),
        ("omega_max_all", 1 + 1e-6),
        ("fines_conservation_error", 1e-7),
        ("solids_conservation_error", 1e-7),
        ("fines_conservation_error", float("nan")),
    ],
)
def test_a_broken_guarantee_fails_a_completed_case(key, value):
    assert guarantee_problems(_GOOD, _SCENE) == []
    assert _judge(summary=_GOOD).met
    bad = {**_GOOD, key: value}
    assert guarantee_problems(bad, _SCENE)
    assert not _judge(summary=bad).met


def test_a_fixed_step_case_fails_when_its_courant_number_is_not_reached():
    assert _judge(summary={**_GOOD, "max_cfl": 9.9}, cfl=10.0).met
    assert not _judge(summary={**_GOOD, "max_cfl": 5.0}, cfl=10.0).met  # e.g. the step was cut to dt_max
