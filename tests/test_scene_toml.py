"""Re-runnable scenes: scene.toml is TOML whatever the strings, and records the resolution it was made at."""

from __future__ import annotations

import json
import math
import tomllib

import pytest
from cli_errors import one_line_error as _one_line_error
from hypothesis import given, settings
from hypothesis import strategies as st

from fipyseg.cli import main
from fipyseg.errors import SceneError
from fipyseg.scene import dump_toml, load_scene, recorded_resolution, scene_resolution, validate_scene

CHEAP = ["--resolution", "coarse", "--set", "geometry.cells_high=40", "--no-progress"]
#: a name with a newline, quotes, a backslash and non-ASCII letters (a TOML basic string for --set)
ODD_NAME = 'col\n"umn" \\ ω₀ é'
ODD_NAME_TOML = '"col\\n\\"umn\\" \\\\ ω₀ é"'


def test_a_run_s_scene_toml_reruns_to_the_same_mesh_and_results_whatever_the_name(tmp_path, capsys):
    first = tmp_path / "first"
    argv = ["run", "sheared-column", "--out", str(first), *CHEAP, "--set", f"scene.name={ODD_NAME_TOML}"]
    assert main(argv) == 0
    text = (first / "scene.toml").read_text(encoding="utf-8")
    assert text.startswith("# fully resolved scene, re-runnable with:")
    data = tomllib.loads(text)
    assert data["scene"]["name"] == ODD_NAME and data["scene"]["resolution"] == "coarse"
    assert data["geometry"]["cells_high"] == 40
    summary = json.loads((first / "summary.json").read_text())
    assert summary["resolution"] == "coarse" and summary["scene"] == ODD_NAME
    # the closing lines stay lines: the name's newline is printed escaped
    closing = capsys.readouterr().out.splitlines()
    assert closing[0].startswith(ODD_NAME.replace("\n", "\\n") + ": ") and len(closing) == 2

    # as written: without --resolution, and with the recorded one given again (not coarsened a second time)
    for name, extra in (("again", []), ("coarse", ["--resolution", "coarse"])):
        out = tmp_path / name
        assert main(["run", str(first / "scene.toml"), "--out", str(out), "--no-progress", *extra]) == 0
        again = json.loads((out / "summary.json").read_text())
        assert again["cells"] == summary["cells"] == 80 and again["steps"] == summary["steps"]
        assert again["omega_max"] == summary["omega_max"] and again["omega_min"] == summary["omega_min"]
        assert again["resolution"] == "coarse" and again["scene"] == ODD_NAME
        assert tomllib.loads((out / "scene.toml").read_text(encoding="utf-8")) == data

    # another resolution is a conflict: one line, nothing written
    for other in ("default", "fine"):
        out = tmp_path / f"refused-{other}"
        msg = _one_line_error(capsys, ["run", str(first / "scene.toml"), "--out", str(out), "--resolution", other])
        assert "--resolution" in msg and "'coarse'" in msg and repr(other) in msg
        assert not out.exists()


def test_the_recorded_resolution_is_validated_and_authoritative():
    data = {"scene": {"resolution": "coarse"}, "geometry": {"preset": "sheared-column"}}
    scene = validate_scene(data)
    assert scene.resolution == "coarse" and scene.geometry.cells_high == 100  # the preset at its recorded resolution
    assert validate_scene(data, "coarse").geometry == scene.geometry
    with pytest.raises(SceneError, match="--resolution"):
        validate_scene(data, "fine")
    with pytest.raises(SceneError, match="scene.resolution"):
        validate_scene({**data, "scene": {"resolution": "medium"}})
    with pytest.raises(SceneError, match="scene.resolution"):
        validate_scene({**data, "scene": {"resolution": 2}})
    # a geometry.kind table is meshed as written; without a record the factor applies, as before
    disk = {"kind": "disk", "radius": 0.5, "center_x": 0.5, "center_y": 0.5, "cell_size": 0.02}
    level_set = {"domain": {"model": "conservative_level_set"}, "segregation": {"model": "none"}}
    assert validate_scene({"geometry": disk, **level_set}, "coarse").geometry.cell_size == 0.04
    recorded = {"scene": {"resolution": "coarse"}, "geometry": disk, **level_set}
    assert validate_scene(recorded).geometry.cell_size == 0.02
    # a scene without a record: the resolution asked for, else default; it is recorded in the resolved scene
    assert load_scene("sheared-column").data["scene"]["resolution"] == "default"
    assert load_scene("sheared-column", [], "fine").data["scene"]["resolution"] == "fine"
    assert scene_resolution(None, None) == "default" and scene_resolution("fine", None) == "fine"


def test_the_resolved_scene_is_a_fixed_point_of_validation():
    for name in ("sheared-column", "zalesak", "short-funnel-r4.3-w0.20"):
        scene = load_scene(name, [], "coarse")
        again = validate_scene(tomllib.loads(dump_toml(scene.data)))
        assert again.geometry == scene.geometry and again.resolution == "coarse"
        assert dump_toml(again.data) == dump_toml(scene.data)


def test_recorded_resolution_of_presets_and_files(tmp_path):
    assert recorded_resolution("sheared-column") is None
    assert recorded_resolution("sheared-column", ["scene.resolution=fine"]) == "fine"
    path = tmp_path / "s.toml"
    path.write_text(dump_toml(load_scene("sheared-column", [], "coarse").data), encoding="utf-8")
    assert recorded_resolution(str(path)) == "coarse"
    assert recorded_resolution(str(tmp_path / "missing.toml")) is None  # reported by validation instead


def test_dump_toml_leaves_out_none_and_opens_with_the_header():
    text = dump_toml({"a": {"b": None, "c": 1, "d": {"e": None}}, "f": None}, header="two\nlines")
    assert text.startswith("# two\n# lines\n")
    assert tomllib.loads(text) == {"a": {"c": 1, "d": {}}}
    with pytest.raises(TypeError):
        dump_toml({"a": object()})


_SCALARS = st.text() | st.integers(min_value=-(2**63), max_value=2**63 - 1) | st.floats(allow_nan=False) | st.booleans()
_VALUES = st.recursive(
    _SCALARS, lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(), inner, max_size=4), max_leaves=20
)


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(st.text(), _VALUES, max_size=6), st.text())
def test_dump_toml_round_trips_any_nested_data(data, header):
    text = dump_toml(data, header=header)
    assert tomllib.loads(text) == data
    for line in text.splitlines()[: len(header.splitlines())]:
        assert line.startswith("#")


def test_infinite_floats_round_trip():
    data = {"a": math.inf, "b": [-math.inf, 0.1, 1e-300]}
    assert tomllib.loads(dump_toml(data)) == data


def test_the_scenes_gravity_reaches_the_flow_the_rheology_and_the_percolation(tmp_path):
    from fipyseg.build import build_segregation
    from fipyseg.physics import ArtoniRheology, NavierStokes
    from fipyseg.runner import build_run

    base = ["segregation.percolation=christakis", "output.fields=false", "output.figures=false"]
    scene = load_scene("short-funnel-r4.3-w0.20", [*base, "scene.gravity=4.0"], "coarse")
    run = build_run(scene, tmp_path / "g4")
    flow = next(sm for sm in run.manager.submodels if isinstance(sm, NavierStokes))
    rheology = next(sm for sm in run.manager.submodels if isinstance(sm, ArtoniRheology))
    assert flow.p["gravity"] == rheology.p["gravity"] == 4.0
    assert build_segregation(scene).percolation.gravity == 4.0
    # a section's own value wins for that section only
    own = load_scene("short-funnel-r4.3-w0.20", [*base, "scene.gravity=4.0", "flow.gravity=3.0"], "coarse")
    run = build_run(own, tmp_path / "g3")
    flow = next(sm for sm in run.manager.submodels if isinstance(sm, NavierStokes))
    rheology = next(sm for sm in run.manager.submodels if isinstance(sm, ArtoniRheology))
    assert (flow.p["gravity"], rheology.p["gravity"]) == (3.0, 4.0)
    # the default scene says 9.81 once, in [scene]
    text = dump_toml(load_scene("short-funnel-r4.3-w0.20").data)
    assert text.count("gravity = ") == 1 and "gravity = 9.81" in text
