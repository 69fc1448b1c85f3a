"""Scene files: TOML descriptions of a run, validated before anything is built.

A scene names its submodels by registry name and gives their parameters::

    [scene]
    name = "sheared-column"
    [geometry]
    preset = "sheared-column"          # or kind = "silo" | "column" | "hopper-sector" | "rectangle" | "disk"
    [mixture]
    d_fine = 0.521e-3                   # m
    d_coarse = 2.24e-3                  # m
    omega0 = 0.2
    [flow]
    model = "prescribed_flow"
    kind = "simple_shear"
    shear_rate = 10.0                   # 1/s
    [segregation]
    percolation = "combined"
    k_law = "constant"
    [segregation.k_law_params]
    value = -3.9                        # default: the paper's correlation at omega0
    [time]
    t_end = "auto"                      # or seconds

Every value is checked: unknown keys, wrong types and out-of-range values
raise :class:`~fipyseg.errors.SceneError` naming the dotted field.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import re
import tomllib
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import tomli_w

from . import plugins
from .build import SECTION_ROLES
from .cases.discharge import is_discharge
from .core.registry import Param
from .core.scene import Scene
from .errors import SceneError
from .geometry import ColumnGeometry, DiskGeometry, HopperSectorGeometry, RectangleGeometry, SiloGeometry
from .geometry.presets import RESOLUTIONS, preset_info
from .physics import DiffusionModel, KLaw, Mixture, PercolationModel
from .resources import DEFAULT_MAX_CELLS, check_cells, check_resources
from .silo import DISCHARGE_SCHEMA, MAP_FRACTIONS, check_map_fractions

GEOMETRY_KINDS: dict[str, type] = {
    "silo": SiloGeometry,
    "column": ColumnGeometry,
    "hopper-sector": HopperSectorGeometry,
    "rectangle": RectangleGeometry,
    "disk": DiskGeometry,
}

#: the shortest time step a scene may ask for (s)
SHORTEST_STEP = 1e-12

def _direct_solver_names() -> tuple[str, ...]:
    """``solver.direct``'s choices: ``"auto"`` and the registered backends (plugins add theirs)."""
    from .solvers import BACKENDS

    return ("auto", *BACKENDS)


#: Fixed sections: key -> Param. Dynamic parts (submodel parameters) are
#: validated by the registered class they belong to.
SCHEMA: dict[str, dict[str, Param]] = {
    "scene": {
        "name": Param("custom", str, doc="scene name"),
        "description": Param("", str, doc="one-line description"),
        "gravity": Param(
            9.81,
            float,
            0.0,
            1e3,
            unit="m/s^2",
            doc=r":math:`|\mathbf g|` (:math:`\mathbf g` along :math:`-y`): the flow's body force, the rheology's "
            r":math:`\theta^*` and the void percolation, unless ``flow.gravity`` or ``rheology.gravity`` gives its own",
        ),
        "resolution": Param(
            None,
            str,
            choices=tuple(RESOLUTIONS),
            doc="the resolution the geometry values are at (see ``[geometry]``); default: none, the values are at "
            "``default`` and ``--resolution`` scales them. Every run records it in ``scene.toml``: a "
            "``geometry.kind`` table is then meshed as written, a ``geometry.preset`` taken at this resolution, and "
            "``--resolution`` must agree",
        ),
    },
    "mixture": {
        "d_fine": Param(0.521e-3, float, 0.0, 1.0, open_low=True, unit="m", doc=":math:`d_f`, the fine diameter"),
        "d_coarse": Param(2.24e-3, float, 0.0, 1.0, open_low=True, unit="m", doc=":math:`d_c`, the coarse diameter"),
        "omega0": Param(
            0.2,
            float,
            0.0,
            1.0,
            open_low=True,
            open_high=True,
            doc=r":math:`\omega_0`, the initial fines mass fraction",
        ),
        "rho_bulk": Param(
            1450.0,
            float,
            0.0,
            1e5,
            open_low=True,
            unit="kg/m^3",
            doc="bulk density of the mixture (the Artoni rheology's granular density, Beverloo's bulk density)",
        ),
    },
    "time": {
        "t_end": Param(
            "auto", str, doc='end time, or ``"auto"``: estimated from the kind of scene (see the text of ``[time]``)'
        ),
        # steps below SHORTEST_STEP (s) are refused: 1/dt would overflow the transient terms' arithmetic
        "dt": Param(
            None,
            float,
            SHORTEST_STEP,
            None,
            unit="s",
            doc="first time step, or the fixed one when ``adaptive = false``; default: ``dt_max``",
        ),
        "cfl": Param(0.5, float, 0.0, 1e3, open_low=True, doc="target CFL number"),
        "adaptive": Param(True, bool, doc="adapt dt to CFL and sweep count"),
        "max_sweeps": Param(40, int, 1, 1000, doc="sweeps per step before a step fails"),
        "target_sweeps": Param(
            None,
            int,
            1,
            1000,
            doc="sweeps per step above which dt shrinks (at most half of it: dt grows); default: 8, 12 with a "
            "limited ``segregation.advection``",
        ),
        "dt_min": Param(1e-9, float, SHORTEST_STEP, None, unit="s", doc="smallest adaptive step"),
        "dt_max": Param(
            None, float, SHORTEST_STEP, None, unit="s", doc="largest adaptive step; default: ``t_end / output.times``"
        ),
        "coupling": Param(
            "monolithic",
            str,
            choices=("monolithic", "staged"),
            doc="``monolithic``: every sweep visits all submodels; ``staged``: the stages one after the other "
            "(flow first)",
        ),
        "flow_every": Param(
            1, int, 1, 100000, doc="``staged``: sweep the flow stage every this many steps, frozen in between"
        ),
        "flow_sweeps": Param(
            None,
            int,
            1,
            1000,
            doc="``staged``: at most this many sweeps per flow update; an unconverged update is accepted and "
            "continued (default: none, the stage must converge)",
        ),
        "flow_interval": Param(
            None,
            float,
            0.0,
            None,
            open_low=True,
            unit="s",
            doc="``staged``, optional: sweep the flow at the first step and then once this much simulated time has "
            "passed since its last sweep, instead of every ``flow_every`` steps (default: none, by ``flow_every``)",
        ),
    },
    "output": {
        "times": Param(24, int, 1, 100000, doc="number of evenly spaced output times"),
        "fields": Param(True, bool, doc="write VTK fields at output times"),
        "figures": Param(True, bool, doc="write PNG figures"),
        "checkpoint_seconds": Param(
            60.0,
            float,
            0.0,
            None,
            unit="s",
            doc="longest wall time between checkpoints (0: none by wall time); the first comes after 5 s (or this, "
            "if shorter), each next one after 50 times the last one's writing time (at most 2 % of the run), "
            "at least 5 s and at most this",
        ),
        "checkpoint_steps": Param(0, int, 0, None, doc="steps between checkpoints (0: by wall time only)"),
    },
    # the linear-solver service of fipyseg.solvers; checked in validate_scene (the backend must be usable here)
    "solver": {
        "direct": Param(
            "auto",
            str,
            choices=_direct_solver_names,
            doc="the direct sparse solver of the flow and of the transport equations' fallback: ``auto`` "
            "(``FIPY_SOLVERS``, else the fastest installed: ``pardiso``, then ``superlu``), oneMKL PARDISO "
            "(``pypardiso``, x86-64), SciPy's SuperLU (always there), PETSc's LU (``petsc4py``, with MUMPS where "
            "PETSc has it), or a plugin's backend",
        ),
        "petsc_options": Param(
            "",
            str,
            doc='PETSc options for the ``petsc`` backend (``"-name value ..."``), e.g. ``"-mat_mumps_icntl_14 50"``',
        ),
    },
    # checked before meshing against the estimate of fipyseg.resources.check_resources
    "limits": {
        "max_cells": Param(DEFAULT_MAX_CELLS, int, 1, None, doc="refuse a mesh expected to have more cells"),
        "max_memory_gib": Param(
            None,
            float,
            0.0,
            None,
            open_low=True,
            unit="GiB",
            doc="refuse a run expected to need more memory; default: what the machine has available when the scene "
            "is validated (``MemAvailable`` of ``/proc/meminfo``, or a smaller container limit; no memory check where "
            "neither can be read). Not written to ``scene.toml`` unless given, so a re-run is checked against the "
            "memory free then.",
        ),
    },
}

SUBMODEL_SECTIONS = {
    "domain": "fixed_domain",
    "flow": "prescribed_flow",
    "rheology": "none",
    "energy": "none",
    "segregation": "fines_transport",
}
SEGREGATION_KEYS = {
    "model",
    "percolation",
    "k_law",
    "diffusion",
    "percolation_params",
    "k_law_params",
    "diffusion_params",
}


# -- reading ------------------------------------------------------------------------------
def read_scene_file(path: str | Path) -> dict[str, Any]:
    """Parse a TOML scene file into nested dicts; :class:`SceneError` on failure."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")  # a leading byte-order mark is not TOML
    except FileNotFoundError:
        raise SceneError("scene", f"file {str(p)!r} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SceneError("scene", f"cannot read {str(p)!r}: {getattr(exc, 'strerror', None) or exc}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError("scene", f"{str(p)!r} is not valid TOML: {exc}") from None


def _checked_plugin_list(value: Any) -> list[str]:
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise SceneError(".".join(plugins.SCENE_KEY), f"must be a list of files and module names, got {value!r}")
    return list(value)


def _plugin_list(data: dict[str, Any]) -> list[str]:
    """The plugins a scene's ``[plugins]`` table lists (checked), or []."""
    table = data.get("plugins")
    if table is None:
        return []
    if not isinstance(table, dict):
        raise SceneError("plugins", f"must be a table with the key 'load', got {table!r}")
    unknown = sorted(set(table) - {"load"})
    if unknown:
        raise SceneError(f"plugins.{unknown[0]}", "unknown key (allowed: load)")
    return _checked_plugin_list(table.get("load", []))


def _plugin_paths_from(data: dict[str, Any], base: Path) -> dict[str, Any]:
    """``data`` with the plugin files of its ``[plugins]`` table made absolute, relative to ``base``."""
    listed = _plugin_list(data)
    if listed:
        data = {**data, "plugins": {"load": [plugins.absolute_spec(spec, base) for spec in listed]}}
    return data


def parse_assignment(text: str) -> tuple[list[str], Any]:
    """Split ``"a.b.c=value"`` into a key path and a TOML value (bare words are strings)."""
    if "=" not in text:
        raise SceneError("--set", f"expected key=value, got {text!r}")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise SceneError("--set", f"expected a dotted key such as mixture.omega0, got {key!r}")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key.split("."), value


def apply_assignments(data: dict[str, Any], assignments: list[str]) -> dict[str, Any]:
    """Return a copy of ``data`` with each ``key=value`` of ``assignments`` set.

    ``plugins.load`` adds to the scene's list of plugins instead of replacing it.
    """
    out = copy.deepcopy(data)
    for text in assignments:
        path, value = parse_assignment(text)
        if tuple(path) == plugins.SCENE_KEY:
            value = _plugin_list(out) + [v for v in _checked_plugin_list(value) if v not in _plugin_list(out)]
        node = out
        for part in path[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise SceneError(".".join(path), f"{part!r} is a value, not a section")
            node = child
        node[path[-1]] = value
    return out


# -- validation ---------------------------------------------------------------------------
def _section(data: dict[str, Any], name: str) -> dict[str, Any]:
    sec = data.get(name, {})
    if not isinstance(sec, dict):
        raise SceneError(name, "must be a table (section)")
    return sec


def _check_fixed(data: dict[str, Any], name: str) -> dict[str, Any]:
    sec = _section(data, name)
    spec = SCHEMA[name]
    unknown = sorted(set(sec) - set(spec))
    if unknown:
        raise SceneError(f"{name}.{unknown[0]}", f"unknown key (allowed: {', '.join(spec)})")
    out = {}
    for key, par in spec.items():
        if key in sec:
            if name == "time" and key == "t_end":
                out[key] = _check_t_end(sec[key])
            else:
                out[key] = par.check(f"{name}.{key}", sec[key])
        else:
            out[key] = par.default
    return out


def _check_t_end(value: Any) -> float | str:
    if value == "auto":
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (value > 0 and math.isfinite(value)):
        raise SceneError("time.t_end", f"must be a positive number of seconds or 'auto', got {value!r}")
    return float(value)


def scene_resolution(recorded: str | None, requested: str | None) -> str:
    """The resolution a scene is built at: ``recorded`` (``scene.resolution``) if given, else ``requested``.

    ``None`` for ``requested`` means not given (then ``recorded``, else
    ``"default"``). A ``requested`` resolution other than the recorded one
    is a conflict: :class:`SceneError`.
    """
    if requested is not None and requested not in RESOLUTIONS:
        raise SceneError("--resolution", f"must be one of {', '.join(RESOLUTIONS)}, got {requested!r}")
    if recorded is None:
        return requested or "default"
    if requested is not None and requested != recorded:
        raise SceneError(
            "--resolution",
            f"the scene records scene.resolution = {recorded!r} and is meshed as written; "
            f"leave --resolution out (or give {recorded}), got {requested!r}",
        )
    return recorded


def recorded_resolution(source: str, assignments: list[str] | None = None) -> str | None:
    """The ``scene.resolution`` a preset or scene file records (after ``assignments``), else None.

    A file that cannot be read or holds no valid resolution gives None: its
    validation reports the problem.
    """
    if source in SCENE_PRESETS:
        data: Any = SCENE_PRESETS[source]
    else:
        try:
            data = read_scene_file(source)
        except SceneError:
            return None
    try:
        data = apply_assignments(data, assignments or [])
    except SceneError:
        return None
    sec = data.get("scene")
    value = sec.get("resolution") if isinstance(sec, dict) else None
    return value if isinstance(value, str) and value in RESOLUTIONS else None


def _geometry(data: dict[str, Any], resolution: str, as_written: bool = False) -> Any:
    """The geometry of a scene at ``resolution``; ``as_written``: a ``kind`` table without the resolution factor."""
    sec = dict(_section(data, "geometry"))
    if resolution not in RESOLUTIONS:
        raise SceneError("--resolution", f"must be one of {', '.join(RESOLUTIONS)}, got {resolution!r}")
    preset = sec.pop("preset", None)
    kind = sec.pop("kind", None)
    if preset is not None and kind is not None:
        raise SceneError("geometry.kind", "give either geometry.preset or geometry.kind, not both")
    if preset is not None:
        try:
            base = preset_info(str(preset), resolution, sec.get("axisymmetric")).geometry
        except (KeyError, ValueError) as exc:
            raise SceneError("geometry.preset", str(exc).strip("'\"")) from None
        cls = type(base)
    else:
        if kind not in GEOMETRY_KINDS:
            raise SceneError("geometry.kind", f"must be one of {', '.join(GEOMETRY_KINDS)} (or give geometry.preset)")
        cls = GEOMETRY_KINDS[kind]
        base = None
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(sec) - set(fields))
    if unknown:
        raise SceneError(f"geometry.{unknown[0]}", f"unknown key for a {cls.__name__} (allowed: {', '.join(fields)})")
    for key, value in sec.items():
        want = fields[key].type
        is_bool = "bool" in str(want)
        is_int = str(want).startswith("int")
        number = isinstance(value, (int, float)) and not isinstance(value, bool)
        if is_bool:
            ok = isinstance(value, bool)
        elif is_int:
            ok = number and float(value).is_integer()
            value = int(value) if ok else value
        else:
            ok = number
        if not ok:
            what = "true or false" if is_bool else ("an integer" if is_int else "a number")
            raise SceneError(f"geometry.{key}", f"must be {what}, got {value!r}")
        sec[key] = value
    try:
        if base is None:
            missing = [n for n, f in fields.items() if f.default is dataclasses.MISSING and n not in sec]
            if missing:
                raise SceneError(f"geometry.{missing[0]}", "is required")
            geo = cls(**sec)
            factor = 1.0 if as_written else RESOLUTIONS[resolution]
            if factor != 1.0:
                geo = geo.with_cell_size(geo.cell_size * factor)
        else:
            geo = dataclasses.replace(base, **sec) if sec else base
    except ValueError as exc:
        word, _, rest = str(exc).partition(" ")
        if word in fields:
            raise SceneError(f"geometry.{word}", rest) from None
        raise SceneError("geometry", str(exc)) from None
    return geo


def _segregation(data: dict[str, Any], mixture: Mixture) -> dict[str, Any] | None:
    sec = _section(data, "segregation")
    if sec.get("model", "fines_transport") == "none":
        return None
    submodel = SECTION_ROLES["segregation"].lookup(sec.get("model", "fines_transport"), "segregation.model")
    own = submodel.all_params()
    unknown = sorted(set(sec) - SEGREGATION_KEYS - set(own))
    if unknown:
        allowed = ", ".join(sorted(SEGREGATION_KEYS | set(own)))
        raise SceneError(f"segregation.{unknown[0]}", f"unknown key (allowed: {allowed})")
    out: dict[str, Any] = {"model": submodel.name}
    for key in ("percolation", "k_law", "diffusion"):
        if key in sec and not isinstance(sec[key], str):
            raise SceneError(f"segregation.{key}", f"must be a name (string), got {sec[key]!r}")
    perc = PercolationModel.lookup(sec.get("percolation", "combined"), "segregation.percolation")
    out["percolation"] = perc.name
    out["percolation_params"] = perc.resolve_params(
        _section(sec, "percolation_params"), "segregation.percolation_params"
    )
    if perc.uses_k_law:
        klaw = KLaw.lookup(sec.get("k_law", "constant"), "segregation.k_law")
        out["k_law"] = klaw.name
        kp = klaw.resolve_params(_section(sec, "k_law_params"), "segregation.k_law_params")
        if klaw.name == "constant" and kp.get("value") is None:
            kp["value"] = klaw(omega0=mixture.omega0, **kp).value  # resolved: the paper's correlation
        out["k_law_params"] = kp
    elif sec.get("k_law_params"):
        raise SceneError("segregation.k_law_params", f"percolation model {perc.name!r} does not use a K law")
    # a k_law name alone is allowed (and dropped) for models without a K law, so
    # that switching the model with --set does not require removing it
    diff = DiffusionModel.lookup(sec.get("diffusion", "none"), "segregation.diffusion")
    out["diffusion"] = diff.name
    out["diffusion_params"] = diff.resolve_params(_section(sec, "diffusion_params"), "segregation.diffusion_params")
    out.update(submodel.resolve_params({k: v for k, v in sec.items() if k in own}, "segregation"))
    return out


def _submodel_section(data: dict[str, Any], name: str) -> dict[str, Any] | None:
    sec = dict(_section(data, name))
    model = sec.pop("model", SUBMODEL_SECTIONS[name])
    if model == "none":
        return None
    cls = SECTION_ROLES[name].lookup(model, f"{name}.model")
    return {"model": cls.name, **cls.resolve_params(sec, name)}


def validate_scene(data: dict[str, Any], resolution: str | None = None) -> Scene:
    """Check a scene (nested dicts) and resolve every default.

    ``resolution`` is ``"coarse"``, ``"default"`` or ``"fine"``; None: the
    one the scene records (``scene.resolution``), else ``"default"``. A scene
    that records a resolution is meshed as written and refuses another one.
    The resolved scene records the resolution it was built at.

    Raises
    ------
    SceneError
        On the first problem found, naming the dotted field.
    """
    if not isinstance(data, dict):
        raise SceneError("scene", "must be a TOML table")
    known = set(SCHEMA) | set(SUBMODEL_SECTIONS) | {"geometry", "discharge", "plugins"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise SceneError(unknown[0], f"unknown section (allowed: {', '.join(sorted(known))})")
    # first: the plugins' classes are then known by name like the built-ins
    plugins.load_entry_points()
    loaded = plugins.load_plugins(_plugin_list(data), ".".join(plugins.SCENE_KEY))
    resolved: dict[str, Any] = {name: _check_fixed(data, name) for name in SCHEMA}
    if loaded:
        resolved["plugins"] = {"load": loaded}
    recorded = resolved["scene"]["resolution"]
    resolution = scene_resolution(recorded, resolution)
    resolved["scene"]["resolution"] = resolution
    mx = resolved["mixture"]
    if mx["d_fine"] >= mx["d_coarse"]:
        raise SceneError(
            "mixture.d_fine", f"must be smaller than mixture.d_coarse ({mx['d_coarse']:g} m), got {mx['d_fine']:g} m"
        )
    mixture = Mixture(mx["d_fine"], mx["d_coarse"], mx["omega0"], mx["rho_bulk"])
    geometry = _geometry(data, resolution, as_written=recorded is not None)
    resolved["geometry"] = _geometry_table(data, geometry)
    for name in ("domain", "flow", "rheology", "energy"):
        sec = _submodel_section(data, name)
        resolved[name] = sec if sec is not None else {"model": "none"}
    if resolved["energy"]["model"] != "none" and resolved["rheology"]["model"] == "none":
        raise SceneError("energy.model", "the granular energy balance needs a rheology (set rheology.model)")
    seg = _segregation(data, mixture)
    resolved["segregation"] = seg if seg is not None else {"model": "none"}
    if seg is not None and seg.get("initial_profile") == "bands" and seg.get("initial_height") is None:
        # the bands span the initial bed: from the outlet up to the fill level
        if resolved["domain"].get("fill_height") is None:
            raise SceneError("segregation.initial_height", "is required with bands and no domain.fill_height")
        seg["initial_height"] = resolved["domain"]["fill_height"]
    if is_discharge(resolved, geometry):
        if resolved["domain"]["model"] != "conservative_level_set":
            raise SceneError(
                "domain.model", "a silo discharge needs the free surface: 'conservative_level_set' (the solids ledger)"
            )
        resolved["discharge"] = _check_discharge(data)
    elif "discharge" in data:
        raise SceneError("discharge", "only a silo with a flow solver (flow.model = 'navier_stokes') discharges")
    warnings = _check_fill(resolved, geometry)
    _check_solver(resolved)
    check_resources(geometry, resolved["limits"])  # last: every value is known to be valid
    return Scene(data=resolved, geometry=geometry, mixture=mixture, resolution=resolution, warnings=warnings)


def _check_solver(resolved: dict[str, Any]) -> None:
    """Refuse a direct solver that is unknown or not installed here (``solver.direct``, ``flow.linear_solver``)."""
    from .solvers import SolverService
    from .solvers.petsc import _parse_options

    service = SolverService.from_section(resolved["solver"])
    try:
        _parse_options(resolved["solver"]["petsc_options"])
    except ValueError as exc:
        raise SceneError("solver.petsc_options", str(exc).split(": ", 1)[-1]) from None
    flow = resolved["flow"]
    if flow.get("model") == "navier_stokes" and flow.get("linear_solver") not in (None, "auto"):
        name = "petsc" if flow["linear_solver"] == "mumps" else flow["linear_solver"]
        service.backend_name(name, "flow.linear_solver")
        if flow["linear_solver"] == "mumps":
            from .solvers.petsc import Petsc

            if not Petsc.has_package("mumps"):
                raise SceneError(
                    "flow.linear_solver",
                    "'mumps' needs a PETSc built with MUMPS, and this one has none (allowed here: auto, pardiso, "
                    "superlu, petsc)",
                )


def _check_fill(resolved: dict[str, Any], geometry: Any) -> list[str]:
    """Refuse a fill that holds nothing or overflows the domain, and a sample larger than the fill; warnings.

    Checks ``domain.fill_height`` (m, above the outlet of a silo) of a flat
    fill and the ``discharge`` sampling against the fill's volume.
    """
    warnings: list[str] = []
    domain = resolved["domain"]
    flat = domain["model"] == "fixed_domain" or (
        domain["model"] == "conservative_level_set" and domain.get("initial_shape", "flat") == "flat"
    )
    fill = domain.get("fill_height") if flat else None
    discharge = is_discharge(resolved, geometry)
    if discharge and fill is None:
        raise SceneError(
            "domain.fill_height",
            f"is required for a silo discharge: the height of the fill above the outlet, at most the top of the "
            f"silo ({geometry.top_height:.4g} m)",
        )
    if fill is None:
        return warnings
    bottom, top = geometry.bounding_box()[1], geometry.top_height
    if not fill > bottom:
        where = "the outlet" if isinstance(geometry, SiloGeometry) else f"the bottom of the domain (y = {bottom:.4g} m)"
        raise SceneError("domain.fill_height", f"must be above {where}: a fill at {fill:g} m holds nothing")
    if fill > top:
        what = "silo" if isinstance(geometry, SiloGeometry) else "domain"
        raise SceneError("domain.fill_height", f"must be at most the top of the {what} ({top:.4g} m), got {fill:g} m")
    if not discharge:
        return warnings
    # the level set's interface is about two cells thick; a thinner bed is not there on the mesh
    outlet_cell = geometry.cell_size * geometry.outlet_refinement
    if fill < 2.0 * outlet_cell:
        raise SceneError(
            "domain.fill_height",
            f"{fill:g} m is less than two cells ({2.0 * outlet_cell:.3g} m at the outlet) above the outlet, "
            "too thin a bed for the mesh; fill higher or refine geometry.cell_size",
        )
    if fill <= geometry.hopper_height:
        warnings.append(
            f"domain.fill_height = {fill:g} m ends inside the hopper (its top is at {geometry.hopper_height:.4g} m): "
            "the bin is empty"
        )
    cfg = resolved["discharge"]
    volume = geometry.volume_below(fill)
    unit = "m^3" if geometry.axisymmetric else "m^2 per unit depth"
    sample = cfg["sample_volume"]
    if sample is not None and sample > volume:
        raise SceneError(
            "discharge.sample_volume",
            f"{sample:g} {unit} is more than the fill holds ({volume:.4g} {unit} below domain.fill_height = "
            f"{fill:g} m); give a smaller sample or fill higher",
        )
    if sample is not None and sample > cfg["stop_fraction"] * volume:
        warnings.append(
            f"discharge.sample_volume = {sample:g} {unit} is more than leaves before the run stops "
            f"({cfg['stop_fraction']:g} of {volume:.4g} {unit}): no whole sample is cut"
        )
    return warnings


def validate_geometry(data: dict[str, Any], resolution: str | None = None) -> tuple[Any, str]:
    """The geometry of a scene and the resolution it is at, checking only ``[geometry]`` and ``[scene]``.

    ``resolution`` as for :func:`validate_scene`. For previewing a mesh
    (``fipyseg mesh``) without a whole scene.
    """
    if not isinstance(data, dict):
        raise SceneError("scene", "must be a TOML table")
    recorded = _check_fixed(data, "scene")["resolution"]
    resolution = scene_resolution(recorded, resolution)
    geometry = _geometry(data, resolution, as_written=recorded is not None)
    check_cells(geometry, _check_fixed(data, "limits")["max_cells"])  # before any folder is made
    return geometry, resolution


def _check_discharge(data: dict[str, Any]) -> dict[str, Any]:
    sec = _section(data, "discharge")
    allowed = [*DISCHARGE_SCHEMA, "map_fractions"]
    unknown = sorted(set(sec) - set(allowed))
    if unknown:
        raise SceneError(f"discharge.{unknown[0]}", f"unknown key (allowed: {', '.join(allowed)})")
    out = {k: (p.check(f"discharge.{k}", sec[k]) if k in sec else p.default) for k, p in DISCHARGE_SCHEMA.items()}
    stop = out["stop_fraction"]
    if "map_fractions" in sec:
        out["map_fractions"] = check_map_fractions("discharge.map_fractions", sec["map_fractions"], stop)
    else:  # the default maps the run reaches
        out["map_fractions"] = [f for f in MAP_FRACTIONS if f <= stop]
    return out


def _geometry_table(data: dict[str, Any], geometry: Any) -> dict[str, Any]:
    kind = next(k for k, c in GEOMETRY_KINDS.items() if isinstance(geometry, c))
    table: dict[str, Any] = {"kind": kind}
    table.update(dataclasses.asdict(geometry))
    return table


# -- presets ------------------------------------------------------------------------------
class _Presets(Mapping[str, dict[str, Any]]):
    """The preset scenes of every registered case (:meth:`fipyseg.cases.Case.presets`), by name.

    Read from the cases when used, so that a plugin's cases add theirs; the
    table is rebuilt only when the registered cases change.
    """

    def __init__(self) -> None:
        self._key: tuple[str, ...] | None = None
        self._table: dict[str, dict[str, Any]] = {}

    def _current(self) -> dict[str, dict[str, Any]]:
        from .cases import Case, case_presets

        key = tuple(Case.registered())
        if key != self._key:
            self._table, self._key = case_presets(), key
        return self._table

    def __getitem__(self, name: str) -> dict[str, Any]:
        return self._current()[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._current())

    def __len__(self) -> int:
        return len(self._current())


#: every preset scene by name: the sheared column, the hopper sector, the cavity, the level-set tests,
#: the paper's 14 silo discharges and the DEM discharges (fipyseg.cases)
SCENE_PRESETS: Mapping[str, dict[str, Any]] = _Presets()

#: geometry presets: 'fipyseg mesh NAME'; their discharges are the scenes NAME-r{ratio}-w{omega0}
MESH_ONLY_PRESETS = ("short-funnel", "short-mass", "tall-funnel", "tall-mass")


def load_scene(source: str, assignments: list[str] | None = None, resolution: str | None = None) -> Scene:
    """A scene from a preset name or a TOML file, with ``--set`` assignments applied.

    ``resolution``: see :func:`validate_scene` (None: the one the scene records, else ``"default"``).
    """
    if source in SCENE_PRESETS:
        data = copy.deepcopy(SCENE_PRESETS[source])
    elif source in MESH_ONLY_PRESETS:
        cases = [n for n in SCENE_PRESETS if n.startswith(source + "-")]
        raise SceneError(
            "scene",
            f"{source!r} is a silo geometry (use 'fipyseg mesh {source}'); its discharges are: {', '.join(cases)}",
        )
    elif source.endswith(".toml") or Path(source).exists():
        data = _plugin_paths_from(read_scene_file(source), Path(source).expanduser().resolve().parent)
    else:
        raise SceneError("scene", f"unknown preset {source!r} and no such file (presets: {', '.join(SCENE_PRESETS)})")
    data = apply_assignments(data, assignments or [])
    return validate_scene(data, resolution)


# -- writing ------------------------------------------------------------------------------
def _without_none(value: Any) -> Any:
    """``value`` with every ``None`` left out of its tables, recursively (lists keep their length)."""
    if isinstance(value, dict):
        return {k: _without_none(v) for k, v in value.items() if v is not None}
    if isinstance(value, (list, tuple)):
        return [_without_none(v) for v in value]
    return value


def dump_toml(data: dict[str, Any], header: str = "") -> str:
    """Nested dicts of strings, numbers, booleans and lists as TOML text.

    ``None`` values are left out (they mean 'derived'). Any string, a name
    with a newline, quotes, backslashes or non-ASCII letters included, reads
    back unchanged with :mod:`tomllib`. ``header``, if given, opens the text
    as comment lines (``# ...``; control characters become spaces).

    Raises
    ------
    TypeError
        For a value TOML cannot hold.
    """
    text = tomli_w.dumps(_without_none(data))
    if header:
        # a comment may hold no control character but the tab
        lines = (re.sub(r"[\x00-\x08\x0a-\x1f\x7f]", " ", line) for line in header.splitlines())
        text = "".join(f"# {line}".rstrip() + "\n" for line in lines) + text
    return text
