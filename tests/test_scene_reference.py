"""docs/scene_reference.rst's tables are generated from the declarations, and the page includes every one.

``python -m fipyseg.scene_reference docs/generated/scene_reference`` (``make
docs``) writes one ``.inc`` file per table from ``fipyseg.scene.SCHEMA``,
``fipyseg.silo.DISCHARGE_SCHEMA`` and each registered class's
``all_params()``; the meaning column is each Param's ``doc``. The committed
files must be what the generator gives now, and the page must include the
table of every section and registered class. The geometry tables (dataclasses,
not Params) are written by hand and not checked here.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from fipyseg.build import SECTION_ROLES
from fipyseg.core.submodel import Submodel
from fipyseg.physics import DiffusionModel, KLaw, PercolationModel
from fipyseg.scene import SCHEMA
from fipyseg.scene_reference import HEADER, WORDS, row, table_rst, tables, write_tables
from fipyseg.silo import DISCHARGE_SCHEMA, MAP_FRACTIONS_DOC
from fipyseg.solvers import BACKENDS

DOCS = Path(__file__).resolve().parents[1] / "docs"
PAGE = DOCS / "scene_reference.rst"
GENERATED = DOCS / "generated" / "scene_reference"
INCLUDE = re.compile(r"^\.\. include:: generated/scene_reference/(?P<slug>[\w.-]+)\.inc$", re.MULTILINE)
REGENERATE = "the declarations changed: run 'python -m fipyseg.scene_reference docs/generated/scene_reference'"
TABLES = {t.slug: t for t in tables()}


def included() -> list[str]:
    """The slugs of the tables the page includes, in its order."""
    return INCLUDE.findall(PAGE.read_text(encoding="utf-8"))


def builtin(cls: type) -> bool:
    return cls.__module__.split(".")[0] == "fipyseg"


def test_the_committed_tables_are_the_generated_ones():
    assert sorted(p.stem for p in GENERATED.glob("*.inc")) == sorted(TABLES), REGENERATE
    for slug, table in TABLES.items():
        assert (GENERATED / f"{slug}.inc").read_text(encoding="utf-8") == table_rst(table), f"{slug}: {REGENERATE}"


def test_the_writer_rewrites_only_what_changed_and_removes_stale_tables(tmp_path):
    assert len(write_tables(tmp_path)) == len(TABLES)
    assert write_tables(tmp_path) == []
    (tmp_path / "time.inc").write_text("edited by hand", encoding="utf-8")
    (tmp_path / "k_law-gone.inc").write_text(HEADER + "\n\na class that was removed\n", encoding="utf-8")
    (tmp_path / "mine.inc").write_text("a user's file, not the generator's", encoding="utf-8")
    assert sorted(p.name for p in write_tables(tmp_path)) == ["k_law-gone.inc", "time.inc"]
    assert sorted(p.stem for p in tmp_path.iterdir()) == sorted([*TABLES, "mine"])  # only its own files removed
    assert (tmp_path / "time.inc").read_text(encoding="utf-8") == table_rst(TABLES["time"])


def test_the_page_includes_every_table_once_in_the_generators_order():
    assert included() == list(TABLES)


def test_the_page_has_the_table_of_every_section_and_registered_class():
    slugs = set(included())
    for section in (*SCHEMA, "discharge", "rheology"):
        assert section in slugs, section
    for role, base in (("percolation", PercolationModel), ("k_law", KLaw), ("diffusion", DiffusionModel)):
        for name, cls in base.registered().items():
            if builtin(cls) and cls.all_params():
                assert f"{role}-{name}" in slugs, (role, name)
    for name, cls in Submodel.registered().items():
        if builtin(cls):
            section = next(s for s, role in SECTION_ROLES.items() if issubclass(cls, role))
            assert f"{section}-{name}" in slugs, (section, name)


def test_every_documented_key_has_a_meaning_and_a_derived_default_says_what_it_is():
    for slug, table in TABLES.items():
        for key, par in table.params.items():
            assert par.doc.strip() and "\n\n" not in par.doc, (slug, key)
            if par.default is None and "default" not in WORDS.get(f"{table.field}.{key}", {}):
                assert "default" in par.doc, f"{slug} {key}: a derived default is described in its meaning"


# -- the rendering ------------------------------------------------------------------------
def test_a_choices_param_lists_its_values():
    assert row("time", "coupling", SCHEMA["time"]["coupling"])[:5] == (
        "``coupling``",
        "string",
        '``"monolithic"``',
        "–",
        '``"monolithic"``, ``"staged"``',
    )


@pytest.mark.parametrize(
    ("section", "key", "unit", "allowed"),
    [
        ("mixture", "omega0", "–", "in (0, 1)"),
        ("mixture", "rho_bulk", "kg/m³", "in (0, 100000]"),
        ("output", "checkpoint_seconds", "s", "in [0, ∞)"),
        ("time", "max_sweeps", "–", "in [1, 1000]"),
    ],
)
def test_an_interval_is_written_as_the_page_writes_it(section, key, unit, allowed):
    cells = row(section, key, SCHEMA[section][key])
    assert cells[3:5] == (unit, allowed)


def test_defaults_are_written_as_a_scene_file_writes_them():
    assert row("time", "adaptive", SCHEMA["time"]["adaptive"])[2] == "``true``"
    assert row("time", "dt_min", SCHEMA["time"]["dt_min"])[2] == "``1e-09``"
    assert row("scene", "name", SCHEMA["scene"]["name"])[2] == '``"custom"``'
    assert row("time", "dt", SCHEMA["time"]["dt"])[2] == "derived"
    navier_stokes = Submodel.lookup("navier_stokes").all_params()
    assert row("flow", "linear_tolerance", navier_stokes["linear_tolerance"])[2] == "``1e-13``"


def test_a_key_that_a_param_alone_does_not_describe_keeps_its_words():
    cells = row("time", "t_end", SCHEMA["time"]["t_end"])
    assert cells[1:5] == ("float or string", '``"auto"``', "s", 'a number > 0, or ``"auto"``')
    discharge = table_rst(TABLES["discharge"])
    assert "``map_fractions``" in discharge and MAP_FRACTIONS_DOC.split()[0] in discharge
    assert list(TABLES["discharge"].params) == list(DISCHARGE_SCHEMA)


def test_function_valued_choices_are_read_when_the_table_is_written(monkeypatch):
    direct = SCHEMA["solver"]["direct"]
    assert callable(direct.choices)
    names = ", ".join(f'``"{n}"``' for n in ("auto", *BACKENDS))
    assert row("solver", "direct", direct)[4] == names
    assert f"     - {names}" in table_rst(TABLES["solver"])
    monkeypatch.setitem(BACKENDS, "plugin_lu", object)
    assert row("solver", "direct", direct)[4] == names + ', ``"plugin_lu"``'


def test_the_meaning_is_the_params_doc_wrapped_in_its_cell():
    par = SCHEMA["limits"]["max_memory_gib"]
    text = table_rst(TABLES["limits"])
    cell = text.split("   * - ``max_memory_gib``", 1)[1].split("     - ")[5]
    assert " ".join(cell.split()) == " ".join(par.doc.split())
