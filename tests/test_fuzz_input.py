"""Property-based input fuzzing: random scene values and file contents, thrown at the command line.

Whatever comes in, ``fipyseg`` answers with exit code 2 and one line naming
the problem, or makes a valid run (capped at a few steps here), or fails
during the run with one line and exit code 1. It never prints a traceback
and never writes a file outside the folder it was asked to write.
"""

from __future__ import annotations

import math
import shutil
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from fipyseg.cli import main
from fipyseg.core.sweep import SweepManager
from fipyseg.scene import load_scene

#: the march is stopped after this many steps: what is fuzzed is the input, not the physics
STEP_CAP = 3
CHEAP = ["--resolution", "coarse", "--no-progress", "--set", "output.fields=false", "--set", "output.figures=false"]
SCENES = ("sheared-column", "short-funnel-r4.3-w0.20")


def _keys_and_values(name: str) -> list[tuple[str, object]]:
    """Every (dotted key, resolved value) of a preset at the coarse resolution."""
    out = []

    def walk(node: dict, prefix: str) -> None:
        for k, v in node.items():
            if isinstance(v, dict):
                walk(v, f"{prefix}{k}.")
            else:
                out.append((prefix + k, v))

    walk(load_scene(name, [], "coarse").data, "")
    return out


def _keys(name: str) -> list[str]:
    return [k for k, _ in _keys_and_values(name)]


KEYS = {name: _keys(name) for name in SCENES}
DEFAULTS = {name: dict(_keys_and_values(name)) for name in SCENES}


def _toml_number(x: float) -> str:
    if math.isnan(x):
        return "nan"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return repr(x)


values = st.one_of(
    st.integers(-(10**15), 10**15).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(_toml_number),
    st.sampled_from(["0", "-0.0", "1e-300", "1e300", "-1", "1", "true", "false", "[]", "[1, 2]", '""', "{}"]),
    st.text(max_size=12),
)


@pytest.fixture
def capped_march(monkeypatch):
    """Every run stops after :data:`STEP_CAP` steps, as a discharge stops at its stop fraction."""
    original = SweepManager.advance_one

    def advance_one(self, dt):
        used = original(self, dt)
        if self.step >= STEP_CAP:
            self.request_stop(f"step cap of {STEP_CAP}")
        return used

    monkeypatch.setattr(SweepManager, "advance_one", advance_one)


def _call(argv: list[str], root: Path, target: Path, capsys) -> None:
    """Run the CLI; check the exit code, the one-line message and that nothing lands outside ``target``."""
    before = {p for p in root.rglob("*")}
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse: usage errors
        code = exc.code
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("fipyseg: warning:")]
    event(f"exit code {code}")  # pytest --hypothesis-show-statistics shows how often each came
    if code == 0:
        assert (target / "summary.json").is_file()
    elif code == 2:
        assert len(lines) == 1 and lines[0].startswith("fipyseg: error:"), err
        assert not target.exists(), "a refused run wrote its folder"
    else:
        assert code == 1 and len(lines) == 1 and lines[0].startswith("fipyseg: failed:"), (code, err)
    new = {p for p in root.rglob("*")} - before
    stage = target.parent / f".{target.name}.partial"
    outside = [p for p in new if not (p.is_relative_to(target) or p.is_relative_to(stage))]
    assert not outside, outside
    if code != 1:
        assert not stage.exists(), "a staging folder was left behind"


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    scene=st.sampled_from(SCENES),
    data=st.data(),
)
def test_random_scene_values(scene, data, capped_march, capsys):
    n = data.draw(st.integers(1, 3))
    sets = []
    for _ in range(n):
        known = data.draw(st.integers(0, 9)) > 0  # mostly the scene's own keys, sometimes any text
        key = data.draw(st.sampled_from(KEYS[scene]) if known else st.text(min_size=1, max_size=10))
        default = DEFAULTS[scene].get(key)
        if isinstance(default, (int, float)) and not isinstance(default, bool) and data.draw(st.integers(0, 3)) > 0:
            # near the accepted range as often as far outside it: the default scaled by a random factor
            factor = data.draw(st.sampled_from([0.0, -1.0, 1e-6, 0.1, 0.5, 0.9, 0.99, 1.01, 1.1, 2.0, 10.0, 1e3, 1e9]))
            scaled = default * factor
            value = str(int(scaled)) if isinstance(default, int) else _toml_number(scaled)
        else:
            value = data.draw(values)
        sets += ["--set", f"{key}={value}"]
    with tempfile.TemporaryDirectory() as scratch:
        root = Path(scratch)
        target = root / "out"
        _call(["run", scene, "--out", str(target), *CHEAP, *sets], root, target, capsys)


SCENE_TEXT = """[scene]
name = "fuzz"
[geometry]
preset = "sheared-column"
[mixture]
omega0 = 0.2
[time]
t_end = 0.05
"""


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    content=st.one_of(
        st.binary(max_size=200),
        st.text(max_size=200).map(str.encode),
        st.integers(0, len(SCENE_TEXT)).map(lambda n: SCENE_TEXT[:n].encode()),
        st.tuples(st.integers(0, len(SCENE_TEXT)), st.text(max_size=8)).map(
            lambda t: (SCENE_TEXT[: t[0]] + t[1] + SCENE_TEXT[t[0] :]).encode()
        ),
        st.just(b"\xef\xbb\xbf" + SCENE_TEXT.encode()),
    )
)
def test_random_scene_files(content, capped_march, capsys):
    with tempfile.TemporaryDirectory() as scratch:
        root = Path(scratch)
        scene = root / "scene.toml"
        scene.write_bytes(content)
        target = root / "out"
        _call(["run", str(scene), "--out", str(target), *CHEAP], root, target, capsys)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    content=st.one_of(
        st.binary(max_size=200),
        st.lists(
            st.tuples(values, values).map(lambda r: f"{r[0]},{r[1]}"),
            max_size=8,
        ).map(lambda rows: ("mass_discharged,normalized_fines\n" + "\n".join(rows)).encode()),
    )
)
def test_random_reference_curves(content, finished_run, capsys):
    with tempfile.TemporaryDirectory() as scratch:
        root = Path(scratch)
        ref = root / "ref.csv"
        ref.write_bytes(content)
        run = root / "run"
        shutil.copytree(finished_run, run)
        before = {p for p in root.rglob("*")}
        code = main(["compare-data", str(run), str(ref)])
        err = capsys.readouterr().err
        assert "Traceback" not in err
        assert code in (0, 2), (code, err)
        if code == 2:
            lines = err.strip().splitlines()
            assert len(lines) == 1 and lines[0].startswith("fipyseg: error:"), err
            assert {p for p in root.rglob("*")} == before
        new = {p for p in root.rglob("*")} - before
        assert all(p.parent == run and p.name.startswith("comparison_") for p in new), new


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """A short, finished discharge (10 % discharged, coarse) whose outlet curve the references are scored against."""
    out = tmp_path_factory.mktemp("fuzz") / "run"
    argv = ["run", "short-funnel-r4.3-w0.20", "--out", str(out), *CHEAP]
    assert main([*argv, "--set", "discharge.stop_fraction=0.1", "--set", "discharge.samples=20"]) == 0
    return out

