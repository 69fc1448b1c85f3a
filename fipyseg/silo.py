"""The paper's silo discharges as scenes (MODEL.md §4-§6).

12 short-silo cases (Ketterhagen et al. 2007: funnel/mass flow x size ratio
1.9 and 4.3 x omega0 = 0.05, 0.2, 0.5, glass beads) and 2 tall-silo cases
(Arteaga & Tuzun 1990: funnel/mass flow, omega0 = 0.2, acrylic granules and
radish seeds, ratio about 4), named ``{short|tall}-{funnel|mass}-r{ratio}-w{omega0}``,
for example ``short-funnel-r4.3-w0.20`` and ``tall-mass-r4-w0.20``.

Materials: the paper's Table 1. Outlets: the paper's feeder rates for the
short silos (2.2e-5 m^3/s funnel, 1.5e-4 m^3/s mass flow); the tall silos
discharge at Beverloo's rate (the paper gives no rate for them).

The flow closure parameters below are the project's one calibrated set
(MODEL.md §2: "one parameter set gives funnel flow in the funnel-flow silo and
mass flow in the mass-flow silo"); how they were chosen is in
``docs/theory.rst`` (section "Silo flow regimes").
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np

from .core.registry import Param
from .errors import SceneError
from .geometry.presets import preset_info
from .geometry.shapes import SiloGeometry

#: Table 1 of the paper: (d_fine, d_coarse) in m and the bulk density (kg/m^3)
GLASS_BEADS = {"1.9": (1.16e-3, 2.24e-3), "4.3": (0.521e-3, 2.24e-3)}
GLASS_BULK_DENSITY = 1450.0
ACRYLIC_RADISH = {"4": (0.605e-3, 2.41e-3)}
ACRYLIC_RADISH_BULK_DENSITY = 600.0

AIR_DENSITY = 1.2  # kg/m^3 (MODEL.md §1)

#: the paper's feeder withdrawal rates of the short silos (m^3/s)
SHORT_FLOW_RATES = {"funnel": 2.2e-5, "mass": 1.5e-4}

SHORT_OMEGA0 = (0.05, 0.2, 0.5)

#: the calibrated flow closure (see the module docstring)
FLOW_CLOSURE: dict[str, dict[str, Any]] = {
    "flow": {"slip_length": 2.0e-3, "air_wall": "free_slip", "tolerance": 1e-3},
    "rheology": {
        "model": "artoni",
        "air_viscosity": 1e-2,
        "eta_max": 1e5,
        "friction_limit": 0.5,
        "cohesion": 10.0,
        "relaxation": 0.7,
        "tolerance": 1e-2,
    },
    "energy": {"model": "granular_energy", "kappa0": 10.0, "zeta0": 1.0, "tolerance": 1e-3},
}

#: time control of a discharge: the flow is quasi-steady and advanced by one sweep every few
#: steps (measured against 6 sweeps every 10 and every 2 steps in bench/bench_discharge.py)
DISCHARGE_TIME: dict[str, Any] = {
    "t_end": "auto",
    "dt": 1e-3,
    "cfl": 0.9,
    "coupling": "staged",
    "flow_every": 5,
    "flow_sweeps": 1,
    "dt_max": 0.05,
}


#: Newton tolerance of the fines (the largest change of omega in the last sweep): the error left is of
#: the order of its square, so two sweeps a step (measured in bench/bench_discharge.py)
SPECIES_TOLERANCE = 1e-4


def case_name(size: str, regime: str, ratio: str, omega0: float) -> str:
    """``{size}-{regime}-r{ratio}-w{omega0:.2f}``."""
    return f"{size}-{regime}-r{ratio}-w{omega0:.2f}"


def discharge_scene(size: str, regime: str, ratio: str, omega0: float) -> dict[str, Any]:
    """Scene data (nested dicts, as in a TOML scene file) of one of the paper's cases."""
    silo = f"{size}-{regime}"
    info = preset_info(silo, "default")
    if size == "short":
        d_fine, d_coarse = GLASS_BEADS[ratio]
        rho = GLASS_BULK_DENSITY
        outlet = {"outlet_mode": "flow_rate", "outlet_flow_rate": SHORT_FLOW_RATES[regime]}
        source = "Ketterhagen et al. (2007) glass beads"
    else:
        d_fine, d_coarse = ACRYLIC_RADISH[ratio]
        rho = ACRYLIC_RADISH_BULK_DENSITY
        outlet = {"outlet_mode": "beverloo"}
        source = "Arteaga & Tuzun (1990) acrylic granules and radish seeds"
    closure = copy.deepcopy(FLOW_CLOSURE)
    return {
        "scene": {
            "name": case_name(size, regime, ratio, omega0),
            "description": f"{size} {regime}-flow silo discharge, d_c/d_f = {ratio}, omega0 = {omega0:g} ({source})",
        },
        "geometry": {"preset": silo},
        "mixture": {"d_fine": d_fine, "d_coarse": d_coarse, "omega0": omega0, "rho_bulk": rho},
        "domain": {
            "model": "conservative_level_set",
            "fill_height": info.fill_height,
            "granular_density": rho,
            "air_density": AIR_DENSITY,
        },
        "flow": {"model": "navier_stokes", **outlet, **closure["flow"]},
        "rheology": closure["rheology"],
        "energy": closure["energy"],
        # the step follows the bulk flow and the free surface; the percolation is implicit, bounded
        # and conservative at any step, and its speed K d gamma_dot is unbounded where thin layers
        # shear fast at the end of a discharge (measured: rates of 1e5 1/s), so it does not set dt
        "segregation": {
            "percolation": "combined",
            "k_law": "constant",
            "percolation_cfl_weight": 0.0,
            "tolerance": SPECIES_TOLERANCE,
        },
        "time": dict(DISCHARGE_TIME),
        "discharge": {},
        "output": {"times": 20},
    }


def discharge_presets() -> dict[str, dict[str, Any]]:
    """The 14 cases by name."""
    out: dict[str, dict[str, Any]] = {}
    for regime in ("funnel", "mass"):
        for ratio in ("1.9", "4.3"):
            for w in SHORT_OMEGA0:
                out[case_name("short", regime, ratio, w)] = discharge_scene("short", regime, ratio, w)
    for regime in ("funnel", "mass"):
        out[case_name("tall", regime, "4", 0.2)] = discharge_scene("tall", regime, "4", 0.2)
    return out


# -- the discharge run: observers and results ----------------------------------------------
#: the [discharge] section of a silo discharge scene
DISCHARGE_SCHEMA: dict[str, Param] = {
    "samples": Param(
        18,
        int,
        1,
        10000,
        doc="number of outlet samples of equal volume (the initial amount over this); used when ``sample_volume`` "
        "is not given",
    ),
    "sample_volume": Param(
        None,
        float,
        0.0,
        None,
        open_low=True,
        unit="m^3",
        doc="volume of one outlet sample, e.g. 55e-6 for the Ketterhagen samples in axisymmetric runs (a planar run "
        "takes it in m² per metre of depth); default: none, ``samples`` equal samples",
    ),
    "stop_fraction": Param(
        0.95, float, 0.0, 1.0, open_low=True, doc="stop once this fraction of the initial solids has left"
    ),
    "regime_fraction": Param(
        0.25,
        float,
        0.0,
        1.0,
        open_low=True,
        doc="fraction discharged at which the flow regime, the stagnant share, is measured (``stagnant_fraction_25``)",
    ),
}
#: fractions discharged at which the omega, shear-rate and speed maps are drawn by default
MAP_FRACTIONS = (0.0, 0.25, 0.5, 0.75)
#: the meaning of ``discharge.map_fractions`` (a list, checked by :func:`check_map_fractions`, not a Param)
MAP_FRACTIONS_DOC = (
    r"fractions discharged at which the maps of :math:`\omega`, :math:`|\dot\gamma|` and the speed are drawn "
    "(``figures/omega_25.png``, ``shear_rate_12.5.png``, …: the percentage, two digits when whole); the default "
    "keeps those up to ``stop_fraction``; ``wall_fines_ratio_25`` and ``hopper_wall_fines_ratio_25`` are measured "
    "at 25 % whichever maps are drawn"
)
#: at most this many map fractions (each one is 3 figures and a snapshot in the checkpoints)
MAX_MAP_FRACTIONS = 20
#: the snapshot behind ``wall_fines_ratio_25``, taken whatever maps are drawn
WALL_RATIO_FRACTION = 0.25


def map_label(fraction: float) -> str:
    """The percentage in a map's file name: ``25`` for 0.25, ``12.5`` for 0.125, ``00`` for 0."""
    percent = round(100.0 * fraction, 6)
    return f"{int(percent):02d}" if percent == int(percent) else f"{percent:g}"


def check_map_fractions(field: str, value: Any, stop_fraction: float) -> list[float]:
    """``discharge.map_fractions``: distinct fractions in [0, stop_fraction], sorted; SceneError otherwise."""
    ok = isinstance(value, (list, tuple)) and 0 < len(value) <= MAX_MAP_FRACTIONS
    ok = ok and all(isinstance(v, (int, float)) and not isinstance(v, bool) and 0.0 <= v <= 1.0 for v in value)
    if not ok:
        raise SceneError(
            field,
            f"must be a list of 1 to {MAX_MAP_FRACTIONS} fractions discharged in [0, 1], got {value!r}",
        )
    fractions = sorted(float(v) for v in value)
    if fractions[-1] > stop_fraction:
        raise SceneError(
            field,
            f"{fractions[-1]:g} is never reached: the run stops at discharge.stop_fraction = {stop_fraction:g}",
        )
    from .observers import FractionSnapshots

    # distinct file names and distinct snapshot keys
    n = len(fractions)
    if len({map_label(f) for f in fractions}) < n or len({FractionSnapshots.key(f) for f in fractions}) < n:
        raise SceneError(field, f"must be distinct fractions, got {value!r}")
    return fractions


def discharge_observers(scene: Any, submodels: list[Any], omega0: float) -> dict[str, Any]:
    """Outlet sampler, flow regime, map snapshots and the stop of a silo discharge.

    ``submodels`` must hold a ``conservative_level_set`` (the solids ledger),
    a ``navier_stokes`` flow (the outlet speed) and a ``fines_transport``.
    """
    from .discharge import bin_descent_speed
    from .observers import DischargeStop, FlowRegimeObserver, FractionSnapshots, OutletSampler, SurfaceObserver
    from .physics import ConservativeLevelSet, FinesTransport, NavierStokes

    level_set = next(sm for sm in submodels if isinstance(sm, ConservativeLevelSet))
    flow = next(sm for sm in submodels if isinstance(sm, NavierStokes))
    species = next((sm for sm in submodels if isinstance(sm, FinesTransport)), None)
    cfg = scene.data["discharge"]
    sample_volume = cfg["sample_volume"]
    if sample_volume is not None and scene.geometry.axisymmetric:
        sample_volume = sample_volume / (2.0 * math.pi)  # the mesh measures volumes per radian
    sampler = OutletSampler(
        solids_out=lambda: level_set.outflow,
        fines_out=(lambda: species.discharged) if species is not None else (lambda: omega0 * level_set.outflow),
        initial_solids=lambda: level_set.initial_volume,
        omega0=omega0,
        n_samples=cfg["samples"],
        sample_volume=sample_volume,
    )

    def regime_state() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        speed = np.sqrt((np.asarray(flow.velocity.value) ** 2).sum(axis=0))
        return speed, np.clip(np.asarray(level_set.phi.value), 0.0, 1.0), np.asarray(flow.volume)

    def grab() -> dict[str, np.ndarray]:
        out = {
            "phi": np.asarray(level_set.phi.value),
            "shear_rate": np.asarray(flow.shear_rate.value),
            "speed": regime_state()[0],
        }
        if species is not None:
            out["omega"] = np.asarray(species.omega.value)
        return out

    geo = scene.geometry

    def outlet_speed() -> float:
        return flow.outlet_discharge().velocity

    def bin_speed() -> float:
        return bin_descent_speed(outlet_speed(), geo.outlet_width, geo.bin_width, geo.axisymmetric)

    regime = FlowRegimeObserver(sampler, regime_state, outlet_speed, cfg["regime_fraction"], bin_speed)
    h = geo.cell_size
    centre = 0.0  # the axis, or the middle of a planar silo (symmetric about x = 0)
    surface = SurfaceObserver(
        sampler,
        lambda: (*np.asarray(flow.xc), np.asarray(level_set.phi.value)),
        centre,
        geo.bin_half_width - h,
        h,
    )
    return {
        "outlet": sampler,
        "regime": regime,
        "surface": surface,
        "snapshots": FractionSnapshots(sampler, grab, sorted({*cfg["map_fractions"], WALL_RATIO_FRACTION})),
        "stop": DischargeStop(sampler, cfg["stop_fraction"]),
    }


def discharge_time_estimate(scene: Any) -> float:
    """Fill volume over the outlet's volumetric rate (s): the duration of a steady discharge.

    The rate is the outlet law's (``flow.outlet_mode``,
    :class:`~fipyseg.physics.flow.OutletLaw`), as the flow solver imposes it.
    Raises :class:`~fipyseg.errors.SceneError` when the outlet is closed.
    """
    from .physics.flow import OutletLaw

    flow, geo = scene.data["flow"], scene.geometry
    width = geo.outlet_width
    area = math.pi * (width / 2.0) ** 2
    law = OutletLaw.lookup(flow["outlet_mode"], "flow.outlet_mode")()
    if not law.discharges:
        raise SceneError("time.t_end", "cannot be 'auto' with a closed outlet: give the end time in seconds")
    params = {**flow, "gravity": scene.gravity if flow.get("gravity") is None else flow["gravity"]}
    rate = law.flow_rate(width, area, params, scene.mixture)
    if rate <= 0:
        raise SceneError("flow.outlet_flow_rate", "must be positive for a discharge")
    volume = geo.volume_below(scene.data["domain"]["fill_height"])
    if geo.axisymmetric:
        return volume / rate
    # planar: the real outlet's plug speed over the planar outlet width (MODEL.md §4)
    return volume / (rate / area * width)


def discharge_results(run: Any, stage: Any, figures: bool) -> dict[str, Any]:
    """Write ``outlet.csv`` (and the per-step ``outlet_history.csv``), the figures; return summary entries."""
    from .analysis.curves import sample_midpoints, summary_of_samples
    from .discharge import wall_fines_ratio
    from .physics import ConservativeLevelSet

    obs = run.observers
    sampler, regime, snaps = obs["outlet"], obs["regime"], obs["snapshots"]
    sampler.write_csv(stage / "outlet.csv")
    sampler.write_history(stage / "outlet_history.csv")
    obs["surface"].write_csv(stage / "surface.csv")
    drops = obs["surface"].drops_at(run.scene.data["discharge"]["regime_fraction"])
    level_set = next(sm for sm in run.manager.submodels if isinstance(sm, ConservativeLevelSet))
    stop = run.scene.data["discharge"]["stop_fraction"]
    rows = sampler.samples()
    out: dict[str, Any] = {
        "solids_conservation_error": level_set.conservation_error(),
        "stagnant_fraction_25": regime.value,
        "stagnant_fraction_25_bin": regime.value_bin,
        "stagnant_fraction_measured_at_s": regime.time,
        "fraction_discharged": sampler.fraction_discharged,
        "surface_drop_center_25_m": drops[0] if drops else None,
        "surface_drop_wall_25_m": drops[1] if drops else None,
        "discharge_time_s": sampler.time_at_fraction(stop),
        "stop_reason": run.manager.stop_reason or f"end time reached (time.t_end = {run.t_end:.4g} s)",
        "flow_updates": run.manager.stats.flow_updates,
        "unconverged_flow_updates": run.manager.stats.unconverged_flow_updates,
        "worst_flow_residual_ratio": run.manager.stats.worst_flow_residual_ratio,
        "worst_flow_residual_submodel": run.manager.stats.worst_flow_residual_submodel,
        "outlet": summary_of_samples(rows),
        "wall_fines_ratio_25": None,
        "hopper_wall_fines_ratio_25": None,
    }
    snap = snaps.taken.get(snaps.key(WALL_RATIO_FRACTION))  # the snapshot at 25 % discharged
    if snap is not None and "omega" in snap:
        mesh = run.manager.mesh
        wall = np.zeros(mesh.mesh.numberOfCells, dtype=bool)
        wall[np.asarray(mesh.mesh.faceCellIDs[0])[mesh.boundaries["wall"]]] = True
        fields = (np.asarray(snap["omega"]), np.asarray(snap["phi"]), np.asarray(mesh.mesh.cellVolumes))
        out["wall_fines_ratio_25"] = wall_fines_ratio(*fields, wall)
        geo = run.scene.geometry
        if isinstance(geo, SiloGeometry):  # the inclined walls only: cell centres below the top of the hopper
            below = np.asarray(mesh.mesh.cellCenters.value[1]) < geo.hopper_height
            out["hopper_wall_fines_ratio_25"] = wall_fines_ratio(*fields, wall & below)
    if figures and rows:
        from .output import plot_cell_field, plot_outlet_curve

        figs = stage / "figures"
        figs.mkdir(exist_ok=True)
        x, y = sample_midpoints(rows)
        plot_outlet_curve(x, y, figs / "outlet.png", title=f"{run.scene.name}: fines at the outlet")
        drawn = {snaps.key(f) for f in run.scene.data["discharge"]["map_fractions"]}
        for key, snap in snaps.taken.items():
            if key not in drawn:
                continue
            label = f"{round(100.0 * float(key), 6):g}%"
            phi = np.asarray(snap["phi"])
            u_out = run.manager.submodel("navier_stokes").outlet_discharge().velocity
            speed = np.log10(np.maximum(np.asarray(snap["speed"]) / u_out, 1e-4))
            for name, unit, kwargs in (
                ("omega", "omega (-)", {"vmin": 0.0, "vmax": 1.0}),
                ("shear_rate", "|shear rate| (1/s)", {"cmap": "magma"}),
                ("speed", "log10(|u| / mean outlet speed) (-)", {"cmap": "viridis", "vmin": -4.0, "vmax": 0.5}),
            ):
                if name not in snap:
                    continue
                raw = speed if name == "speed" else np.asarray(snap[name])
                values = np.where(phi > 0.5, raw, np.nan)  # the granular region only
                plot_cell_field(
                    run.manager.mesh,
                    values,
                    figs / f"{name}_{map_label(float(key))}.png",
                    unit,
                    title=f"{run.scene.name}: {label} discharged (t = {snap['t']:.3g} s)",
                    interface=phi,
                    **kwargs,
                )
    return out
