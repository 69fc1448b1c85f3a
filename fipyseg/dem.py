"""DEM reference discharges as scenes: the LAMMPS hopper runs of ``fipyseg/data/dem``.

Three planar scenes, each built from the seed records (``*.json``) that
ship with the reference curves (see ``fipyseg/data/dem/README.md``):

``dem-slab-funnel``
    Quasi-2D slab of 3D spheres (periodic in depth): 42 mm bin, 60 deg
    hopper, 10 mm outlet, coarse 2 mm / fines 0.667 mm, settled bed top
    33.2 mm above the outlet; starts from the DEM's settled fines in five
    height bands (``segregation.initial_profile = "bands"``).
``dem-planar-funnel``, ``dem-planar-mass``
    Strictly 2D disks, coarse 2 mm / fines 1 mm: 100 mm / 60 deg / 12 mm and
    60 mm / 15 deg / 12 mm; start uniform at the DEM's omega0.

And one scene with no curve to compare with, :func:`slab_mass_scene`:

``dem-slab-mass``
    The slab's spheres in the DEM study's second slab hopper, the mass-flow
    one (28 mm bin, 15 deg, the same 10 mm slot and the same grain mass:
    :data:`SLAB_MASS_HOPPER`), whose discharge is not shared. Everything but
    the hopper comes from the slab funnel's records; the bed starts uniform
    (its settled bands are not shared either) and the outlet takes the
    funnel's measured rate (the same slot; not measured in this hopper).

Every number of the three DEM cases is a mean over the DEM seeds of the
json files (none is typed in here; ``dem-slab-mass`` types in its hopper
only): bin width, hopper half-angle (from the vertical, the convention of
:class:`~fipyseg.geometry.SiloGeometry` and of the DEM scripts: their
``hopper_top_height_m = (W - D0) / 2 / tan(alpha)`` is checked against the
geometry), outlet width, fill height, diameters, omega0 (the actual settled
fines mass fraction, which the DEM normalises by), bulk density and
discharge rate.

Outlet: the DEM's measured mass rate per metre of depth ``W'`` (least-squares
slope of the discharged mass between 20 % and 80 %), imposed as the plug
speed ``u = W' / (rho_b B0)`` (``flow.outlet_mode = "velocity"``): the
planar model then discharges exactly the DEM's rate. Beverloo's
correlation is not used because the code's ``"beverloo"`` mode is that of a
circular orifice (``(D0 - k d)^{5/2}``, speed of the real cylindrical
outlet), not of a slot, and because the measured rate is part of the
independent data: for the slab it gives 0.168 m/s against 0.11 m/s from the
circular Beverloo mode.

Everything else (flow closure, rheology, energy, percolation law with the
paper's K correlation at omega0, time control, outputs) is the template of
the paper's short-silo presets, :func:`fipyseg.silo.discharge_scene`: the
continuum K is *not* calibrated to the DEM material.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from .geometry import SiloGeometry
from .silo import discharge_scene

#: where the DEM records and curves are (package data)
DEM_DATA = Path(__file__).resolve().parent / "data" / "dem"


@dataclass(frozen=True)
class DemCase:
    """One DEM case and how its scene is meshed.

    Attributes
    ----------
    preset
        Scene preset name.
    folder
        Sub-folder of :data:`DEM_DATA` (``"slab"`` or ``"planar"``).
    seeds
        Stems of the per-seed ``.json`` records and ``.csv`` curves.
    mean_curve
        File name of the seed-mean curve.
    regime
        ``"funnel"`` or ``"mass"``: the short-silo preset used as template.
    cell_size
        Cell size at the default resolution (m); coarse x2, fine x0.5.
    cylinder_height
        Height of the vertical bin section of the domain (m): the bed plus an
        air gap above it.
    banded
        Start from the DEM's settled bands (else uniform omega0).
    summary
        One-line description of the DEM set.
    """

    preset: str
    folder: str
    seeds: tuple[str, ...]
    mean_curve: str
    regime: str
    cell_size: float
    cylinder_height: float
    banded: bool
    summary: str


DEM_CASES: dict[str, DemCase] = {
    "dem-slab-funnel": DemCase(
        "dem-slab-funnel",
        "slab",
        tuple(f"FUNNEL_s{k}" for k in (1, 2, 3, 4)),
        "FUNNEL_mean.csv",
        "funnel",
        1.5e-3,
        0.036,
        True,
        "DEM slab of spheres (LAMMPS, 4 seeds), funnel flow, 42 mm bin, 60 deg, 10 mm outlet, d_c/d_f = 3",
    ),
    "dem-planar-funnel": DemCase(
        "dem-planar-funnel",
        "planar",
        tuple(f"FUNNEL_R2_w0.2_s{k}" for k in (1, 2, 3)),
        "FUNNEL_R2_w0.2_seedmean.csv",
        "funnel",
        3.0e-3,
        0.080,
        False,
        "DEM 2D disks (LAMMPS, 3 seeds), funnel flow, 100 mm bin, 60 deg, 12 mm outlet, d_c/d_f = 2",
    ),
    "dem-planar-mass": DemCase(
        "dem-planar-mass",
        "planar",
        tuple(f"MASS_R2_w0.2_s{k}" for k in (1, 2, 3)),
        "MASS_R2_w0.2_seedmean.csv",
        "mass",
        3.0e-3,
        0.095,
        False,
        "DEM 2D disks (LAMMPS, 3 seeds), mass flow, 60 mm bin, 15 deg, 12 mm outlet, d_c/d_f = 2",
    ),
}


#: The DEM study's mass-flow slab hopper, whose discharge is not shared (from the table of slab cases in
#: the shared data's README): bin width (m) and hopper half-angle from the vertical (degrees); the slot
#: (10 mm) and the grain mass are the funnel's. ``cylinder_height`` (m) is the scene's choice: the bed
#: (55.4 mm) plus an air gap.
SLAB_MASS_HOPPER = {"bin_width": 0.028, "hopper_half_angle": 15.0, "cylinder_height": 0.060}


@dataclass(frozen=True)
class DemNumbers:
    """The DEM numbers a scene takes, seed means (SI units).

    Attributes
    ----------
    bin_width, outlet_width
        Full widths of the bin and of the slot outlet (m).
    hopper_half_angle
        Hopper half-angle from the vertical (degrees).
    hopper_height
        The DEM's hopper height (m), ``(W - D0) / 2 / tan(alpha)``.
    fill_height
        Settled bed top above the outlet (m).
    d_fine, d_coarse
        Particle diameters (m).
    particle_density
        Density of the grains (kg/m^3).
    rho_bulk
        Settled bulk density (kg/m^3): solid fraction x particle density
        (slab), or grain mass per metre over the bed area (2D disks).
    omega0
        Actual settled fines mass fraction (-), the DEM's normaliser.
    mass_rate
        Discharge rate per metre of depth (kg/s/m).
    bands
        Settled fines mass fraction in equal-height bands from the outlet up
        to the bed top (slab), or None.
    seeds
        Number of DEM seeds averaged.
    """

    bin_width: float
    outlet_width: float
    hopper_half_angle: float
    hopper_height: float
    fill_height: float
    d_fine: float
    d_coarse: float
    particle_density: float
    rho_bulk: float
    omega0: float
    mass_rate: float
    bands: tuple[float, ...] | None
    seeds: int

    @property
    def outlet_velocity(self) -> float:
        """Plug speed that discharges ``mass_rate`` through the slot (m/s): ``W' / (rho_b B0)``."""
        return self.mass_rate / (self.rho_bulk * self.outlet_width)


def dem_case(preset: str) -> DemCase:
    """The :class:`DemCase` of a preset name; ``KeyError`` naming the known ones."""
    try:
        return DEM_CASES[preset]
    except KeyError:
        raise KeyError(f"unknown DEM case {preset!r}; known: {', '.join(DEM_CASES)}") from None


def seed_records(preset: str) -> list[dict[str, Any]]:
    """The per-seed DEM records (json) of a case, seed order."""
    case = dem_case(preset)
    return [json.loads((DEM_DATA / case.folder / f"{stem}.json").read_text()) for stem in case.seeds]


def reference_curve(preset: str, seed: int | None = None) -> Path:
    """Path of the DEM outlet curve (csv) of a case: the seed mean, or seed ``seed`` (1-based)."""
    case = dem_case(preset)
    if seed is None:
        return DEM_DATA / case.folder / case.mean_curve
    if not 1 <= seed <= len(case.seeds):
        raise ValueError(f"{preset} has seeds 1..{len(case.seeds)}, got {seed!r}")
    return DEM_DATA / case.folder / f"{case.seeds[seed - 1]}.csv"


def _same(records: list[dict[str, Any]], *keys: str) -> float:
    """A value every seed shares (geometry, sizes); ValueError if the seeds disagree."""
    values = [float(_lookup(r, keys)) for r in records]
    if max(values) - min(values) > 1e-9 * max(abs(v) for v in values):
        raise ValueError(f"DEM seeds disagree on {keys[0]}: {values}")
    return values[0]


def _lookup(record: dict[str, Any], keys: tuple[str, ...]) -> Any:
    """The first of ``keys`` the record holds (the slab and 2D-disk records name some fields differently)."""
    for key in keys:
        if key in record:
            return record[key]
    raise KeyError(f"DEM record {record.get('name', record.get('case'))!r} has none of {keys}")


def _mean(records: list[dict[str, Any]], key: str) -> float:
    return float(np.mean([float(r[key]) for r in records]))


@cache
def dem_numbers(preset: str) -> DemNumbers:
    """Seed means of the DEM numbers of a case (see :class:`DemNumbers`)."""
    case = dem_case(preset)
    recs = seed_records(preset)
    bin_width = _same(recs, "bin_width_m")
    outlet = _same(recs, "outlet_width_m")
    angle = _same(recs, "half_angle_deg", "hopper_half_angle_deg")
    rho_p = _same(recs, "rho", "density_kg_m3")
    if case.folder == "slab":
        hopper = _same(recs, "hopper_top_height_m")
        fill = _mean(recs, "settled_top_height_m")
        rho_b = _mean(recs, "settled_solid_fraction") * rho_p
        omega0 = _mean(recs, "w0_actual_settled")
        bands = tuple(float(v) for v in np.mean([[b["fines_fraction"] for b in r["settled_bands"]] for r in recs], 0))
    else:
        hopper = _same(recs, "hopper_height_m")
        fill = float(np.mean([r["fill_height_m"]["median"] for r in recs]))
        # 2D disks: grain mass per metre of depth over the bed area of the same silo
        bed = SiloGeometry(bin_width, 1.0, angle, outlet).volume_below(fill)
        rho_b = _mean(recs, "total_grain_mass_kg_per_m") / bed
        omega0 = _mean(recs, "w0_actual")
        bands = None
    return DemNumbers(
        bin_width=bin_width,
        outlet_width=outlet,
        hopper_half_angle=angle,
        hopper_height=hopper,
        fill_height=fill,
        d_fine=_same(recs, "d_fines_m"),
        d_coarse=_same(recs, "d_coarse_m"),
        particle_density=rho_p,
        rho_bulk=rho_b,
        omega0=omega0,
        mass_rate=_mean(recs, "discharge_rate_kg_per_s_per_m"),
        bands=bands,
        seeds=len(recs),
    )


def dem_scene(preset: str) -> dict[str, Any]:
    """Scene data (nested dicts, as in a TOML scene file) of a DEM case."""
    case = dem_case(preset)
    n = dem_numbers(preset)
    geometry = SiloGeometry(n.bin_width, case.cylinder_height, n.hopper_half_angle, n.outlet_width)
    if not math.isclose(geometry.hopper_height, n.hopper_height, rel_tol=1e-6):  # the half-angle convention
        raise ValueError(f"{preset}: hopper height {geometry.hopper_height} m, the DEM's {n.hopper_height} m")
    data = discharge_scene("short", case.regime, "1.9", n.omega0)  # the template: closure, time, outputs
    data["scene"] = {"name": preset, "description": case.summary}
    data["geometry"] = {
        "kind": "silo",
        "bin_width": n.bin_width,
        "cylinder_height": case.cylinder_height,
        "hopper_half_angle": n.hopper_half_angle,
        "outlet_width": n.outlet_width,
        "cell_size": case.cell_size,
    }
    data["mixture"] = {"d_fine": n.d_fine, "d_coarse": n.d_coarse, "omega0": n.omega0, "rho_bulk": n.rho_bulk}
    data["domain"].update(fill_height=n.fill_height, granular_density=n.rho_bulk)
    flow = data["flow"]
    flow.pop("outlet_flow_rate", None)
    flow.update(outlet_mode="velocity", outlet_velocity=n.outlet_velocity)
    if case.banded and n.bands is not None:
        data["segregation"].update(initial_profile="bands", initial_bands=list(n.bands))
    return data


def slab_mass_scene() -> dict[str, Any]:
    """Scene data of ``dem-slab-mass``: the slab funnel's scene in the :data:`SLAB_MASS_HOPPER`.

    The bed holds the funnel's grain mass (the same area per metre of depth
    below its fill height, so the same mass at the same bulk density); it
    starts at the funnel's omega0, uniform; the outlet speed is the funnel's.
    """
    data = dem_scene("dem-slab-funnel")
    n = dem_numbers("dem-slab-funnel")
    funnel = SiloGeometry(
        n.bin_width, DEM_CASES["dem-slab-funnel"].cylinder_height, n.hopper_half_angle, n.outlet_width
    )
    hopper = SLAB_MASS_HOPPER
    mass = SiloGeometry(hopper["bin_width"], hopper["cylinder_height"], hopper["hopper_half_angle"], n.outlet_width)
    fill = mass.height_for_volume(funnel.volume_below(n.fill_height))
    data["scene"] = {
        "name": "dem-slab-mass",
        "description": "DEM slab's spheres in the study's mass-flow hopper (its curve not shared), 28 mm bin, "
        "15 deg, 10 mm outlet, d_c/d_f = 3",
    }
    data["geometry"].update(hopper)
    data["domain"]["fill_height"] = fill
    for key in ("initial_profile", "initial_bands"):
        data["segregation"].pop(key, None)
    return data


def dem_presets() -> dict[str, dict[str, Any]]:
    """The DEM cases by preset name, and ``dem-slab-mass``."""
    return {**{name: dem_scene(name) for name in DEM_CASES}, "dem-slab-mass": slab_mass_scene()}
