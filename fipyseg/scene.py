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
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .core.registry import Param
from .core.submodel import Submodel
from .dem import dem_presets
from .errors import SceneError
from .geometry import ColumnGeometry, DiskGeometry, HopperSectorGeometry, RectangleGeometry, SiloGeometry
from .geometry.presets import RESOLUTIONS, preset_info
from .physics import DiffusionModel, KLaw, Mixture, PercolationModel
from .silo import DISCHARGE_SCHEMA, MAP_FRACTIONS, check_map_fractions, discharge_presets

GEOMETRY_KINDS: dict[str, type] = {
    "silo": SiloGeometry,
    "column": ColumnGeometry,
    "hopper-sector": HopperSectorGeometry,
    "rectangle": RectangleGeometry,
    "disk": DiskGeometry,
}

#: Fixed sections: key -> Param. Dynamic parts (submodel parameters) are
#: validated by the registered class they belong to.
SCHEMA: dict[str, dict[str, Param]] = {
    "scene": {
        "name": Param("custom", str, doc="scene name"),
        "description": Param("", str, doc="one-line description"),
    },
    "mixture": {
        "d_fine": Param(0.521e-3, float, 0.0, 1.0, open_low=True, unit="m", doc="fine diameter"),
        "d_coarse": Param(2.24e-3, float, 0.0, 1.0, open_low=True, unit="m", doc="coarse diameter"),
        "omega0": Param(0.2, float, 0.0, 1.0, open_low=True, open_high=True, doc="initial fines mass fraction"),
        "rho_bulk": Param(1450.0, float, 0.0, 1e5, open_low=True, unit="kg/m^3", doc="bulk density"),
    },
    "time": {
        "t_end": Param("auto", str, doc="end time (s), or 'auto'"),
        "dt": Param(None, float, 0.0, None, open_low=True, unit="s", doc="first/fixed time step"),
        "cfl": Param(0.5, float, 0.0, 1e3, open_low=True, doc="target CFL number"),
        "adaptive": Param(True, bool, doc="adapt dt to CFL and sweep count"),
        "max_sweeps": Param(40, int, 1, 1000, doc="sweeps per step before a step fails"),
        "target_sweeps": Param(
            None,
            int,
            1,
            1000,
            doc="sweeps per step above which dt shrinks (default 8; 12 with a limited advection of the fines)",
        ),
        "dt_min": Param(1e-9, float, 0.0, None, open_low=True, unit="s", doc="smallest adaptive step"),
        "dt_max": Param(None, float, 0.0, None, open_low=True, unit="s", doc="largest adaptive step"),
        "coupling": Param(
            "monolithic", str, choices=("monolithic", "staged"), doc="sweep all submodels together, or stage by stage"
        ),
        "flow_every": Param(1, int, 1, 100000, doc="staged: sweep the flow every this many steps"),
        "flow_sweeps": Param(None, int, 1, 1000, doc="staged: at most this many sweeps per flow update"),
        "flow_interval": Param(
            None,
            float,
            0.0,
            None,
            open_low=True,
            unit="s",
            doc="staged: sweep the flow once this much simulated time has passed (instead of flow_every)",
        ),
    },
    "output": {
        "times": Param(24, int, 1, 100000, doc="number of evenly spaced output times"),
        "fields": Param(True, bool, doc="write VTK fields at output times"),
        "figures": Param(True, bool, doc="write PNG figures"),
        "checkpoint_seconds": Param(60.0, float, 0.0, None, unit="s", doc="wall time between checkpoints (0: none)"),
        "checkpoint_steps": Param(0, int, 0, None, doc="steps between checkpoints (0: by wall time only)"),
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


@dataclass
class Scene:
    """A validated scene: plain data, ready for :func:`fipyseg.runner.build_run`.

    Attributes
    ----------
    data
        The resolved scene as nested dicts (what ``scene.toml`` holds).
    geometry
        The geometry at the requested resolution.
    mixture
        The binary mixture.
    """

    data: dict[str, Any]
    geometry: Any
    mixture: Mixture
    resolution: str = "default"

    @property
    def name(self) -> str:
        """Scene name."""
        return self.data["scene"]["name"]


# -- reading ------------------------------------------------------------------------------
def read_scene_file(path: str | Path) -> dict[str, Any]:
    """Parse a TOML scene file into nested dicts; :class:`SceneError` on failure."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SceneError("scene", f"file {str(p)!r} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SceneError("scene", f"cannot read {str(p)!r}: {getattr(exc, 'strerror', None) or exc}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError("scene", f"{str(p)!r} is not valid TOML: {exc}") from None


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
    """Return a copy of ``data`` with each ``key=value`` of ``assignments`` set."""
    out = copy.deepcopy(data)
    for text in assignments:
        path, value = parse_assignment(text)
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


def _geometry(data: dict[str, Any], resolution: str) -> Any:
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
            factor = RESOLUTIONS[resolution]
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
    submodel = Submodel.lookup(sec.get("model", "fines_transport"), "segregation.model")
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
    cls = Submodel.lookup(model, f"{name}.model")
    return {"model": cls.name, **cls.resolve_params(sec, name)}


def validate_scene(data: dict[str, Any], resolution: str = "default") -> Scene:
    """Check a scene (nested dicts) and resolve every default.

    Raises
    ------
    SceneError
        On the first problem found, naming the dotted field.
    """
    if not isinstance(data, dict):
        raise SceneError("scene", "must be a TOML table")
    known = set(SCHEMA) | set(SUBMODEL_SECTIONS) | {"geometry", "discharge"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise SceneError(unknown[0], f"unknown section (allowed: {', '.join(sorted(known))})")
    resolved: dict[str, Any] = {name: _check_fixed(data, name) for name in SCHEMA}
    mx = resolved["mixture"]
    if mx["d_fine"] >= mx["d_coarse"]:
        raise SceneError(
            "mixture.d_fine", f"must be smaller than mixture.d_coarse ({mx['d_coarse']:g} m), got {mx['d_fine']:g} m"
        )
    mixture = Mixture(mx["d_fine"], mx["d_coarse"], mx["omega0"], mx["rho_bulk"])
    geometry = _geometry(data, resolution)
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
    return Scene(data=resolved, geometry=geometry, mixture=mixture, resolution=resolution)


def is_discharge(resolved: dict[str, Any], geometry: Any) -> bool:
    """True for a silo whose flow is solved (a discharge scene)."""
    return isinstance(geometry, SiloGeometry) and resolved["flow"]["model"] == "navier_stokes"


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
SCENE_PRESETS: dict[str, dict[str, Any]] = {
    "sheared-column": {
        "scene": {
            "name": "sheared-column",
            "description": "Gray-Thornton sheared column: segregation under uniform shear, exact shock solution",
        },
        "geometry": {"preset": "sheared-column"},
        "mixture": {"d_fine": 0.521e-3, "d_coarse": 2.24e-3, "omega0": 0.2, "rho_bulk": 1450.0},
        "flow": {"model": "prescribed_flow", "kind": "simple_shear", "shear_rate": 10.0},
        "segregation": {"percolation": "combined", "k_law": "constant"},
        "time": {"t_end": "auto", "cfl": 0.5},
        "output": {"times": 30},
    },
    "hopper-sector": {
        "scene": {
            "name": "hopper-sector",
            "description": "steady converging flow of a 30 deg wedge hopper (speed ~ 1/r), fed at omega0 from the top",
        },
        "geometry": {"preset": "hopper-sector"},
        "mixture": {"d_fine": 0.521e-3, "d_coarse": 2.24e-3, "omega0": 0.2, "rho_bulk": 1450.0},
        "flow": {"model": "prescribed_flow", "kind": "radial_hopper", "flow_rate": 2e-4},
        "segregation": {"percolation": "combined", "k_law": "constant"},
        "time": {"t_end": "auto", "cfl": 1.0},
        "output": {"times": 20},
    },
}

SCENE_PRESETS["cavity"] = {
    "scene": {
        "name": "cavity",
        "description": "lid-driven square cavity (Re = 100 by default), centre lines against Ghia et al. 1982",
    },
    "geometry": {"preset": "cavity"},
    "domain": {"model": "none"},
    "flow": {"model": "lid_driven_cavity", "reynolds": 100.0},
    "segregation": {"model": "none"},
    # two implicit steps of 1000 lid times: the transient term is negligible, each step a steady solve
    "time": {"t_end": 2000.0, "dt": 1000.0, "adaptive": False, "max_sweeps": 40},
    "output": {"times": 2},
}

# level-set verification (fipyseg.verification.level_set_cases): one period of an
# analytic flow on unstructured triangles, cell size 0.04 / 0.02 / 0.01 m
# (coarse / default / fine); the exact final phi is the initial one
_LEVEL_SET_TIME = {"t_end": "auto", "cfl": 0.8}
SCENE_PRESETS["zalesak"] = {
    "scene": {
        "name": "zalesak",
        "description": "level set: Zalesak's slotted disk, one solid-body revolution (area and L1 shape errors)",
    },
    # the disk about the centre of rotation: the flow is tangential to the boundary
    "geometry": {"kind": "disk", "radius": 0.5, "center_x": 0.5, "center_y": 0.5, "cell_size": 0.02},
    "domain": {"model": "conservative_level_set", "initial_shape": "slotted_disk"},
    "flow": {"model": "prescribed_flow", "kind": "rotation", "period": 1.0, "center_x": 0.5, "center_y": 0.5},
    "segregation": {"model": "none"},
    "time": dict(_LEVEL_SET_TIME),
    "output": {"times": 4},
}
SCENE_PRESETS["vortex"] = {
    "scene": {
        "name": "vortex",
        "description": "level set: Rider-Kothe single vortex reversed at T/2 = 1 s (area and L1 shape errors)",
    },
    "geometry": {"kind": "rectangle", "width": 1.0, "height": 1.0, "cell_size": 0.02},
    "domain": {"model": "conservative_level_set", "initial_shape": "disk"},
    "flow": {"model": "prescribed_flow", "kind": "single_vortex", "period": 2.0},
    "segregation": {"model": "none"},
    "time": dict(_LEVEL_SET_TIME),
    "output": {"times": 4},
}

# the paper's 14 silo discharges (fipyseg.silo)
SCENE_PRESETS.update(discharge_presets())
# the DEM reference discharges (fipyseg.dem)
SCENE_PRESETS.update(dem_presets())

#: geometry presets: 'fipyseg mesh NAME'; their discharges are the scenes NAME-r{ratio}-w{omega0}
MESH_ONLY_PRESETS = ("short-funnel", "short-mass", "tall-funnel", "tall-mass")


def load_scene(source: str, assignments: list[str] | None = None, resolution: str = "default") -> Scene:
    """A scene from a preset name or a TOML file, with ``--set`` assignments applied."""
    if source in SCENE_PRESETS:
        data = copy.deepcopy(SCENE_PRESETS[source])
    elif source in MESH_ONLY_PRESETS:
        cases = [n for n in SCENE_PRESETS if n.startswith(source + "-")]
        raise SceneError(
            "scene",
            f"{source!r} is a silo geometry (use 'fipyseg mesh {source}'); its discharges are: {', '.join(cases)}",
        )
    elif source.endswith(".toml") or Path(source).exists():
        data = read_scene_file(source)
    else:
        raise SceneError("scene", f"unknown preset {source!r} and no such file (presets: {', '.join(SCENE_PRESETS)})")
    data = apply_assignments(data, assignments or [])
    return validate_scene(data, resolution)


# -- writing ------------------------------------------------------------------------------
def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value) if not (isinstance(value, float) and math.isinf(value)) else ("inf" if value > 0 else "-inf")
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} to TOML")


def dump_toml(data: dict[str, Any]) -> str:
    """Nested dicts of scalars as TOML text (``None`` values are left out: they mean 'derived')."""
    lines: list[str] = []

    def table(prefix: str, node: dict[str, Any]) -> None:
        scalars = {k: v for k, v in node.items() if not isinstance(v, dict) and v is not None}
        subs = {k: v for k, v in node.items() if isinstance(v, dict)}
        if prefix:
            lines.append(f"[{prefix}]")
        lines.extend(f"{k} = {_toml_value(v)}" for k, v in scalars.items())
        if prefix:
            lines.append("")
        for k, v in subs.items():
            table(f"{prefix}.{k}" if prefix else k, v)

    table("", data)
    return "\n".join(lines).rstrip() + "\n"
