"""docs/scene_reference.rst against the code: every documented table lists exactly the keys the code declares.

Each ``list-table`` of the page belongs to the section or the registered class
named by the line that introduces it (``[mixture]``, ``model = "artoni"``,
``k_law = "linear"``, ...). For each, the keys must be those of the
declarations (``fipyseg.scene.SCHEMA``, ``DISCHARGE_SCHEMA`` and each class's
``all_params()``), and every key's type, default and allowed range those of
its :class:`~fipyseg.core.registry.Param`. The meaning column is prose and is
not compared; the geometry tables (dataclasses, not Params) are not checked here.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest

from fipyseg.core.registry import Param
from fipyseg.core.submodel import Submodel
from fipyseg.physics import DiffusionModel, KLaw, PercolationModel
from fipyseg.scene import SCHEMA
from fipyseg.silo import DISCHARGE_SCHEMA

PAGE = Path(__file__).resolve().parents[1] / "docs" / "scene_reference.rst"
TYPES = {float: "float", int: "integer", str: "string", bool: "boolean"}
#: a section heading (the next line underlines it) or a paragraph that introduces a registered class
SECTION = re.compile(r"^``\[(?P<section>[a-z_.]+)\]``$")
CLASS = re.compile(r'^``(?P<role>model|percolation|k_law|diffusion) = "(?P<name>\w+)"``')
#: keys a table documents that are not Params (validated by their own code), per table
NOT_PARAMS = {"[discharge]": {"map_fractions"}}
#: the page's type word where a Param's kind alone does not say it
TYPE_WORDS = {("[time]", "t_end"): "float or string", ("[segregation]", "initial_bands"): "list of floats"}
#: ... and its allowed values (validated by the scene's own check)
RANGE_WORDS = {
    ("[time]", "t_end"): 'a number > 0, or ``"auto"``',
    ("[segregation]", "initial_bands"): 'at least two values in [0, 1]; required with ``"bands"``',
}


def tables() -> list[tuple[str, list[dict[str, str]]]]:
    """(what introduces it, its rows as dicts of the header's columns) for every list-table of the page."""
    lines = PAGE.read_text(encoding="utf-8").splitlines()
    out: list[tuple[str, list[dict[str, str]]]] = []
    context = ""
    i = 0
    while i < len(lines):
        line = lines[i]
        heading = i + 1 < len(lines) and re.fullmatch(r"[-~]{3,}", lines[i + 1] or "x")
        if heading and SECTION.match(line):
            context = line.strip("`")
        elif (i == 0 or not lines[i - 1].strip()) and CLASS.match(line):
            context = CLASS.match(line).group(0).strip("`")
        if line.startswith(".. list-table::"):
            rows: list[list[str]] = []
            i += 1
            while i < len(lines) and (not lines[i].strip() or lines[i].startswith("   ")):
                text = lines[i]
                if text.startswith("   * - "):
                    rows.append([text[7:].strip()])
                elif text.startswith("     - "):
                    rows[-1].append(text[7:].strip())
                elif text.startswith("       ") and rows:  # a continued cell
                    rows[-1][-1] += " " + text.strip()
                i += 1
            header, body = rows[0], rows[1:]
            out.append((context, [dict(zip(header, r, strict=True)) for r in body]))
            continue
        i += 1
    return out


def documented_base(cls: type) -> type | None:
    """The nearest base of ``cls`` whose keys the page documents in a table of their own (inherited, unless changed)."""
    from fipyseg.physics import Rheology

    for base in cls.__mro__[1:]:
        if base is Rheology or (isinstance(base, type) and getattr(base, "name", "") and base.name != cls.name):
            return base
    return None


def declared(context: str, rows: list[dict[str, str]]) -> dict[str, Param] | None:
    """The Params the table introduced by ``context`` must list, or None for a table not declared by Params."""
    from fipyseg.physics import Rheology

    if "key" not in (rows[0] if rows else {}):
        return None
    keys = {k for r in rows for k in row_keys(r)}
    if context.startswith("["):
        section = context.strip("[]")
        if section in SCHEMA:
            return SCHEMA[section]
        default_model = {"flow": "prescribed_flow", "energy": "granular_energy"}
        if section == "discharge":
            return DISCHARGE_SCHEMA
        if section in default_model:  # the section's table documents its default model
            return Submodel.lookup(default_model[section]).all_params()
        if section == "rheology":  # the keys every rheology shares
            return Rheology.all_params()
        if section == "segregation" and "model" not in keys:
            return Submodel.lookup("fines_transport").all_params()
        return None
    role, name = re.match(r'(\w+) = "(\w+)"', context).groups()
    base = {"model": Submodel, "percolation": PercolationModel, "k_law": KLaw, "diffusion": DiffusionModel}[role]
    cls = base.lookup(name)
    own = cls.all_params()
    parent = documented_base(cls) if role == "model" else None
    if parent is None:
        return own
    inherited = parent.all_params()
    return {k: p for k, p in own.items() if k not in inherited or inherited[k] != p}


def row_keys(row: dict[str, str]) -> list[str]:
    """The keys of a row: one, or several (``a``, ``b``) that share it."""
    return re.findall(r"``([^`]+)``", row["key"])


def written_default(par: Param) -> str | None:
    """How the page writes ``par``'s default, or None for a derived one (free text)."""
    value = par.default
    if value is None:
        return None
    if isinstance(value, bool):
        return "``true``" if value else "``false``"
    if isinstance(value, str):
        return f'``"{value}"``'
    return f"``{value:g}``" if isinstance(value, float) else f"``{value}``"


def written_range(par: Param) -> Any:
    """What the page's allowed column must say for ``par`` (a set of choices, or the interval text)."""
    if par.allowed() is not None:
        return set(par.allowed())
    return par.describe_range()


def documented_range(text: str, par: Param) -> Any:
    if par.allowed() is not None:
        return set(re.findall(r'``"([^"]*)"``', text))
    return normal(text.replace("∞", "inf").replace("any string", "a str"))


def normal(text: str) -> str:
    return text.replace(" ", "").lower()


def same_default(documented: str, declared_text: str) -> bool:
    """The page's default equals the declared one, numbers compared as numbers (``60.0`` is ``60``)."""
    if documented == declared_text:
        return True
    first = re.match(r"``[^`]+``", documented)  # a note may follow the value: ``1.0`` (silo scenes: ``0``)
    documented = first.group(0) if first else documented
    try:
        return float(documented.strip("`")) == float(declared_text.strip("`"))
    except ValueError:
        return False


def _number(text: str) -> bool:
    try:
        float(text.strip("`"))
    except ValueError:
        return False
    return True


def cell_of(row: dict[str, str], key: str) -> dict[str, str]:
    """The row as it applies to ``key``: a row of several keys gives each its own default where it lists several."""
    keys = row_keys(row)
    defaults = re.findall(r"``[^`]+``", row["default"])
    if len(keys) > 1 and len(defaults) == len(keys):
        return {**row, "default": defaults[keys.index(key)]}
    return row


CHECKED = [(c, rows) for c, rows in tables() if declared(c, rows) is not None]


def test_the_page_has_the_tables_of_every_section_and_registered_class():
    contexts = {c for c, _ in CHECKED}
    for section in (*SCHEMA, "discharge"):
        assert f"[{section}]" in contexts, section
    for role, base in (("percolation", PercolationModel), ("k_law", KLaw), ("diffusion", DiffusionModel)):
        for name, cls in base.registered().items():
            if cls.all_params():
                assert f'{role} = "{name}"' in contexts, (role, name)
    documented_as_default = {
        "prescribed_flow": "[flow]",
        "granular_energy": "[energy]",
        "fines_transport": "[segregation]",
    }
    for name in Submodel.registered():
        if name.startswith("test_"):
            continue
        assert f'model = "{name}"' in contexts or documented_as_default.get(name) in contexts, name


@pytest.mark.parametrize(("context", "rows"), CHECKED, ids=[c for c, _ in CHECKED])
def test_a_table_lists_the_declared_keys_with_their_type_default_and_range(context, rows):
    params = declared(context, rows)
    documented = [(k, r) for r in rows for k in row_keys(r)]
    keys = sorted(k for k, _ in documented if k not in NOT_PARAMS.get(context, set()))
    assert keys == sorted(params), f"{context}: documented {keys}, declared {sorted(params)}"
    for key, row in documented:
        if key not in params:
            continue
        par = params[key]
        row = cell_of(row, key)
        assert row["type"] == TYPE_WORDS.get((context, key), TYPES[par.kind]), f"{context} {key}: type {row['type']!r}"
        default = written_default(par)
        if default is not None:
            assert same_default(row["default"], default), (
                f"{context} {key}: default {row['default']!r}, declared {default}"
            )
        else:  # derived: described, or named after the key it is taken from, never a number
            assert not same_default(row["default"], "nan") and not _number(row["default"]), (
                f"{context} {key}: a derived default is not a number"
            )
        if (context, key) in RANGE_WORDS:
            assert row["allowed"] == RANGE_WORDS[context, key]
            continue
        want = written_range(par)
        got = documented_range(row["allowed"], par)
        assert got == (normal(want) if isinstance(want, str) else want), (
            f"{context} {key}: allowed {row['allowed']!r}, declared {par.describe_range()!r}"
        )
