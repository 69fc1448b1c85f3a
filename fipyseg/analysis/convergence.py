"""Convergence of a refinement study, read from the result folders of its levels.

A study refines one thing (the mesh, the time step, the flow coupling) over
three or more levels, each a finished run folder. This module reads those
folders (``summary.json``, ``scene.toml``, ``outlet.csv``,
``outlet_history.csv``, ``profiles.csv``) and nothing else, and gives

- the table of the levels (:func:`level_row`): cells, cell size or step,
  steps, wall time, and the quantities of the scene (a discharge: fraction
  discharged, stagnant share at 25 %, discharge time, each outlet sample's
  normalised fines ``sK``; the sheared column: the segregation time and the
  L1 error against the exact Gray-Thornton solution);
- the observed order of each quantity from three successive levels
  (:func:`observed_order`), Richardson's extrapolation (:func:`richardson`)
  and Roache's grid convergence index (:func:`gci`), in the notation of
  Roache (1998) and Celik et al. (2008, J. Fluids Eng. 130, 078001): level 1
  is the finest of a triple, 3 the coarsest; ``eps21 = f2 - f1``,
  ``eps32 = f3 - f2``, ``r21 = h2 / h1`` and
  ``p = ln(eps32 / eps21) / ln r21`` for a constant ratio (Celik's fixed
  point for unequal ratios); ``R = eps21 / eps32`` tells monotone
  convergence (0 < R < 1) from oscillatory (R < 0) and divergent (R >= 1)
  ones, for which there is no order;
- each level's error against the extrapolated answer (the exact one where
  the scene has it), with its wall time (:func:`error_vs_wall`).

The refinement ratio is measured, not assumed: for the mesh
``r = (N_fine / N_coarse)^(1/dim)`` from the cell counts (dim 1 for the
sheared column, 2 otherwise), for the time step the ratio of the step
counts (2 when every step halved), so an unstructured mesh whose cell
count grew by 1.9 instead of 2 is analysed with the ratio it has.
"""

from __future__ import annotations

import csv
import json
import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import brentq

__all__ = [
    "FS_THREE_LEVELS",
    "FS_TWO_LEVELS",
    "LevelResult",
    "OrderEstimate",
    "analyse",
    "column_l1_error",
    "error_vs_wall",
    "gci",
    "level_columns",
    "level_row",
    "mesh_dimension",
    "observed_order",
    "order_from_differences",
    "plot_error_vs_wall",
    "plot_outlet_uncertainty",
    "read_level",
    "refinement_ratio",
    "richardson",
    "scene_dimension",
    "uncertainty",
]

#: Roache's factor of safety with three or more levels (an observed order)
FS_THREE_LEVELS = 1.25
#: Roache's factor of safety when the order is assumed (the formal one), not observed
FS_TWO_LEVELS = 3.0
#: largest order the fixed point for unequal refinement ratios searches
MAX_ORDER = 20.0
#: outlet.csv holds the normalised fines to 6 decimals: differences up to this are not resolved
OUTLET_ATOL = 1e-6
#: differences below this share of the values are round-off
RELATIVE_ROUNDOFF = 1e-12
#: the overall order of an outlet curve is taken over the samples up to this share discharged
OVERALL_UP_TO = 0.9
#: a sample narrower than this share of the full ones is the run's last, cut at its stop
PARTIAL_SAMPLE = 0.99

BASE_COLUMNS = ("level", "cells", "h", "steps", "flow_updates", "wall_s", "stop_reason")
DISCHARGE_SCALARS = ("fraction_discharged", "stagnant_fraction_25", "discharge_time_s")
COLUMN_SCALARS = ("segregation_time_s", "l1_error")
#: result keys of summary.json studied for the other scenes (cavity, level-set tests)
OTHER_SCALARS = ("ghia_rms_u", "area_error", "shape_error_l1")


# -- orders, extrapolation, GCI ---------------------------------------------------------------
@dataclass(frozen=True)
class OrderEstimate:
    """The observed order of one quantity from three levels.

    Attributes
    ----------
    value
        The order p (-), None when there is none (see ``reason``).
    reason
        Why there is no order, or "".
    convergence_ratio
        ``R = eps21 / eps32`` (-): in (0, 1) for monotone convergence, negative
        when the differences change sign, >= 1 when they grow; None if not defined.
    """

    value: float | None
    reason: str = ""
    convergence_ratio: float | None = None

    def as_dict(self) -> dict[str, Any]:
        """``{"value", "reason", "convergence_ratio"}``."""
        return {"value": self.value, "reason": self.reason or None, "convergence_ratio": self.convergence_ratio}


def refinement_ratio(n_fine: float, n_coarse: float, dim: int = 1) -> float:
    """``(n_fine / n_coarse)^(1/dim)`` (-): the ratio of the sizes (cell or step) of two levels from their counts."""
    if not (n_fine > 0 and n_coarse > 0) or dim < 1:
        raise ValueError(f"counts must be positive and dim >= 1, got {n_fine!r}, {n_coarse!r}, dim {dim!r}")
    return float((n_fine / n_coarse) ** (1.0 / dim))


def _finite(*values: Any) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in values)


def observed_order(
    coarse: float | None,
    medium: float | None,
    fine: float | None,
    r21: float,
    r32: float | None = None,
    atol: float = 0.0,
) -> OrderEstimate:
    """The observed order of convergence from three levels.

    Parameters
    ----------
    coarse, medium, fine
        The quantity on the coarsest (3), middle (2) and finest (1) level (any unit).
    r21
        Refinement ratio h2 / h1 > 1 between the middle and the finest level (-).
    r32
        Ratio h3 / h2 (-); default ``r21``. For unequal ratios the order solves
        Celik et al.'s ``p ln r21 = ln(eps32/eps21) + ln((r21^p - 1)/(r32^p - 1))``
        (:func:`scipy.optimize.brentq`).
    atol
        Differences up to this (the quantity's unit) are not resolved (e.g. the
        precision of the file the values come from).

    Returns
    -------
    OrderEstimate
        ``p = ln(eps32 / eps21) / ln r21`` for monotone convergence; None with
        the reason for oscillatory or divergent sequences, unresolved
        differences, or a missing value.
    """
    r32 = r21 if r32 is None else r32
    if not _finite(coarse, medium, fine):
        return OrderEstimate(None, "not measured on every level")
    small = atol + RELATIVE_ROUNDOFF * max(abs(coarse), abs(medium), abs(fine))
    return order_from_differences(medium - fine, coarse - medium, r21, r32, small)


def order_from_differences(e21: float, e32: float, r21: float, r32: float, small: float = 0.0) -> OrderEstimate:
    """The observed order from the differences ``e21 = f2 - f1`` and ``e32 = f3 - f2`` (see :func:`observed_order`).

    ``small``: differences up to this are taken as zero (unresolved).
    """
    if not (r21 > 1.0 and r32 > 1.0):
        return OrderEstimate(None, f"the levels are not refinements (ratios {r32:.4g}, {r21:.4g})")
    if abs(e21) <= small and abs(e32) <= small:
        return OrderEstimate(None, "the three levels agree to within the values' precision: no order to measure")
    if abs(e32) <= small:
        return OrderEstimate(None, "divergent: the two coarser levels agree, the finest differs")
    ratio = e21 / e32
    if abs(e21) <= small:
        return OrderEstimate(None, "the two finest levels agree to within the values' precision", 0.0)
    if ratio < 0:
        return OrderEstimate(None, f"oscillatory: the differences change sign (R = {ratio:.3g})", ratio)
    if ratio >= 1:
        return OrderEstimate(None, f"divergent: the finer pair differs more (R = {ratio:.3g})", ratio)
    target = math.log(1.0 / ratio)
    if math.isclose(r21, r32, rel_tol=1e-9):
        return OrderEstimate(target / math.log(r21), "", ratio)

    def g(p: float) -> float:
        return p * math.log(r21) - target - math.log((r21**p - 1.0) / (r32**p - 1.0))

    lo, hi = 1e-6, MAX_ORDER
    if g(lo) * g(hi) > 0:
        return OrderEstimate(None, f"no order in (0, {MAX_ORDER:g}] fits the three levels (R = {ratio:.3g})", ratio)
    return OrderEstimate(float(brentq(g, lo, hi, xtol=1e-12)), "", ratio)


def richardson(fine: float, medium: float, r21: float, p: float) -> float:
    """Richardson's extrapolation ``f1 + (f1 - f2) / (r21^p - 1)`` (the unit of the quantity)."""
    return fine + (fine - medium) / (r21**p - 1.0)


def gci(
    fine: float, medium: float, r21: float, p: float, fs: float = FS_THREE_LEVELS, relative: bool = True
) -> float | None:
    """Roache's grid convergence index of the finest level: ``Fs |eps| / (r21^p - 1)``.

    ``relative``: ``eps = (f2 - f1) / f1`` (-; None for ``f1 = 0``), the
    share of the finest value that the answer lies within at the confidence
    Roache attributes to ``Fs``; else ``eps = f2 - f1`` in the unit of the
    quantity (the half-width of the uncertainty band).
    """
    if relative:
        if fine == 0:
            return None
        eps = (medium - fine) / fine
    else:
        eps = medium - fine
    return fs * abs(eps) / (r21**p - 1.0)


def uncertainty(
    values: Sequence[float | None],
    ratios: Sequence[float],
    atol: float = 0.0,
    formal_order: float | None = None,
) -> dict[str, Any]:
    """Order, Richardson value and GCI of the finest level of ``values`` (coarse to fine, at least 3).

    ``ratios[k]`` is the refinement ratio between ``values[k]`` and
    ``values[k + 1]``. The order comes from the finest triple (``orders``
    lists every successive triple's). Where it has no order, a
    ``formal_order`` gives the band with Roache's ``Fs = 3`` for oscillatory
    convergence; divergent or unmeasured quantities have none.
    """
    if len(values) < 3 or len(ratios) != len(values) - 1:
        raise ValueError(f"needs at least 3 values and one ratio fewer, got {len(values)} and {len(ratios)}")
    orders = [
        observed_order(values[k], values[k + 1], values[k + 2], ratios[k + 1], ratios[k], atol)
        for k in range(len(values) - 2)
    ]
    est = orders[-1]
    f2, f1, r21 = values[-2], values[-1], ratios[-1]
    out: dict[str, Any] = {
        "observed_order": est.as_dict(),
        "orders_by_triple": [o.value for o in orders],
        "richardson": None,
        "gci": None,
        "gci_band": None,
        "gci_basis": None,
    }
    if est.value is not None:
        p, fs, basis = est.value, FS_THREE_LEVELS, f"observed order, Fs = {FS_THREE_LEVELS:g}"
        out["richardson"] = richardson(f1, f2, r21, p)
    elif est.convergence_ratio == 0.0:
        out.update(richardson=f1, gci=0.0, gci_band=0.0, gci_basis="the two finest levels agree")
        return out
    elif formal_order is not None and est.convergence_ratio is not None and est.convergence_ratio < 0:
        p, fs = formal_order, FS_TWO_LEVELS
        basis = f"formal order {formal_order:g}, Fs = {FS_TWO_LEVELS:g} (oscillatory: no observed order)"
    else:
        return out
    out["gci"] = gci(f1, f2, r21, p, fs)
    out["gci_band"] = gci(f1, f2, r21, p, fs, relative=False)
    out["gci_basis"] = basis
    return out


# -- reading a level ------------------------------------------------------------------------
@dataclass
class LevelResult:
    """What a level's folder holds, as numbers.

    Attributes
    ----------
    folder
        The run folder.
    summary
        Its ``summary.json``.
    scene
        Its ``scene.toml`` (the resolved scene).
    kind
        ``"discharge"`` (an ``outlet.csv``), ``"column"`` (a ``profiles.csv``) or ``"other"``.
    quantities
        The studied numbers by name (None where not measured); ``sK`` is
        outlet sample K's normalised fines (-).
    samples
        Discharges: (mass discharged at the sample midpoint, normalised fines) of the full samples (-, -).
    end_time_s
        The simulated time the run reached (s).
    """

    folder: Path
    summary: dict[str, Any]
    scene: dict[str, Any]
    kind: str
    quantities: dict[str, float | None] = field(default_factory=dict)
    samples: list[tuple[float, float]] = field(default_factory=list)
    end_time_s: float = 0.0

    @property
    def cells(self) -> int:
        """Cells of the mesh."""
        return int(self.summary["cells"])

    @property
    def steps(self) -> int:
        """Time steps taken."""
        return int(self.summary["steps"])


def _number(value: Any) -> float | None:
    return float(value) if _finite(value) else None


def _full_samples(path: Path) -> list[tuple[float, float]]:
    """The outlet samples of ``outlet.csv`` without the last one if the run's stop cut it short."""
    from .curves import read_outlet, sample_midpoints

    rows = read_outlet(path)
    if not rows:
        return []
    x, y = sample_midpoints(rows)
    ends = np.array([r[1] for r in rows])
    widths = np.diff(np.r_[0.0, ends])
    if len(rows) > 1 and widths[-1] < PARTIAL_SAMPLE * float(np.median(widths[:-1])):
        x, y = x[:-1], y[:-1]
    return [(float(a), float(b)) for a, b in zip(x, y, strict=True)]


def column_l1_error(profiles: Path, scene: dict[str, Any], summary: dict[str, Any]) -> float | None:
    """The sheared column's L1 error against the exact Gray-Thornton solution (-), None where it does not apply.

    ``(1/H) sum |omega_i - omega_exact,i| dz_i``, averaged over the output
    times t > 0 of ``profiles.csv``, with the exact solution averaged over
    each cell (its shocks fall inside cells). The exact solution holds for
    a constant K and no diffusion (``q = H / t_seg`` with the exact
    segregation time of ``summary.json``).
    """
    from ..verification.gray_thornton import gray_thornton_fronts

    seg = scene.get("segregation", {})
    t_seg = _number(summary.get("segregation_time_exact_s"))
    if seg.get("diffusion", "none") != "none" or seg.get("k_law") != "constant" or not t_seg:
        return None
    geo, omega0 = scene["geometry"], float(scene["mixture"]["omega0"])
    height = float(geo["height"])
    q = height / t_seg
    data = np.loadtxt(profiles, delimiter=",", skiprows=1, ndmin=2)
    errors = []
    for t in np.unique(data[:, 0]):
        if t <= 0:
            continue
        rows = data[data[:, 0] == t]
        rows = rows[np.argsort(rows[:, 1])]
        z = rows[:, 1]
        faces = np.r_[0.0, 0.5 * (z[1:] + z[:-1]), height]
        lower, upper = gray_thornton_fronts(float(t), height, q, omega0)
        # integral of the exact profile from 0 to each face: 1 below the lower front, omega0 between
        inventory = np.minimum(faces, lower) + omega0 * np.clip(faces - lower, 0.0, max(upper - lower, 0.0))
        exact = np.diff(inventory) / np.diff(faces)
        errors.append(float(np.sum(np.abs(rows[:, 2] - exact) * np.diff(faces)) / height))
    return float(np.mean(errors)) if errors else None


def _end_time(folder: Path, summary: dict[str, Any]) -> float:
    history = folder / "outlet_history.csv"
    if history.is_file():
        with open(history, newline="") as fh:
            rows = list(csv.reader(fh))
        if len(rows) > 1:
            return float(rows[-1][0])
    return float(summary.get("t_end_s") or 0.0)


def read_level(folder: str | Path) -> LevelResult:
    """The numbers of a finished run folder; ``ValueError`` (one line) for a folder without a result."""
    folder = Path(folder)
    try:
        summary = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
        scene = tomllib.loads((folder / "scene.toml").read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ValueError(f"{folder}: no finished result ({exc})") from None
    quantities: dict[str, float | None] = {}
    samples: list[tuple[float, float]] = []
    if (folder / "outlet.csv").is_file():
        kind = "discharge"
        quantities = {k: _number(summary.get(k)) for k in DISCHARGE_SCALARS}
        samples = _full_samples(folder / "outlet.csv")
        quantities.update({f"s{k + 1}": y for k, (_, y) in enumerate(samples)})
    elif (folder / "profiles.csv").is_file():
        kind = "column"
        quantities = {
            "segregation_time_s": _number(summary.get("segregation_time_s")),
            "l1_error": column_l1_error(folder / "profiles.csv", scene, summary),
        }
    else:
        kind = "other"
        quantities = {k: _number(summary[k]) for k in OTHER_SCALARS if k in summary}
    return LevelResult(folder, summary, scene, kind, quantities, samples, _end_time(folder, summary))


# -- the table ------------------------------------------------------------------------------
def scene_dimension(scene: dict[str, Any]) -> int:
    """The dimension a mesh refinement of the resolved ``scene`` counts (-): 1 for the sheared column
    (a column under simple shear: omega varies with height only), else 2."""
    flow = scene.get("flow", {})
    geo = scene.get("geometry", {})
    return 1 if geo.get("kind") == "column" and flow.get("kind") == "simple_shear" else 2


def mesh_dimension(level: LevelResult) -> int:
    """:func:`scene_dimension` of a level's scene."""
    return scene_dimension(level.scene)


def level_size(level: LevelResult, vary: str) -> float:
    """The level's ``h``: cell size (m) for ``mesh``, mean time step (s) for ``time``,
    1 / (flow sweeps per update) for ``coupling``."""
    if vary == "time":
        return level.end_time_s / level.steps if level.steps else math.nan
    if vary == "coupling":
        tc = level.scene.get("time", {})
        return 1.0 / float(tc.get("flow_sweeps") or tc.get("max_sweeps") or 1)
    if mesh_dimension(level) == 1:
        return float(level.scene["geometry"]["height"]) / float(level.scene["geometry"]["cells_high"])
    return math.sqrt(float(level.summary["mesh"]["planar_area"]) / level.cells)


def level_ratio(coarse: LevelResult, fine: LevelResult, vary: str) -> float:
    """The refinement ratio between two levels (-): from the cell counts (mesh), step counts (time),
    flow sweeps per update (coupling)."""
    if vary == "time":
        return refinement_ratio(fine.steps, coarse.steps, 1)
    if vary == "coupling":
        return level_size(coarse, vary) / level_size(fine, vary)
    return refinement_ratio(fine.cells, coarse.cells, mesh_dimension(fine))


def level_columns(levels: Sequence[LevelResult | None]) -> list[str]:
    """The columns of ``convergence.csv`` for these levels."""
    got = [lv for lv in levels if lv is not None]
    kind = got[0].kind if got else "other"
    if kind == "discharge":
        n = max((len(lv.samples) for lv in got), default=0)
        return [*BASE_COLUMNS, *DISCHARGE_SCALARS, *(f"s{k + 1}" for k in range(n))]
    if kind == "column":
        return [*BASE_COLUMNS, *COLUMN_SCALARS]
    names = [k for k in OTHER_SCALARS if any(k in lv.quantities for lv in got)]
    return [*BASE_COLUMNS, *names]


def level_row(index: int, level: LevelResult | None, vary: str, message: str = "") -> dict[str, Any]:
    """One row of ``convergence.csv``; a failed level (None) has its ``stop_reason`` only."""
    if level is None:
        return {"level": index, "stop_reason": f"failed: {message}" if message else "failed"}
    s = level.summary
    stop = s.get("stop_reason") or f"end time reached (t_end = {float(s.get('t_end_s', 0.0)):.4g} s)"
    row: dict[str, Any] = {
        "level": index,
        "cells": level.cells,
        "h": level_size(level, vary),
        "steps": level.steps,
        "flow_updates": s.get("flow_updates", 0),
        "wall_s": float(s.get("runtime_s", 0.0)),
        "stop_reason": stop,
    }
    row.update(level.quantities)
    return row


# -- the analysis ---------------------------------------------------------------------------
def _rms(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(values))))


def _curve_names(levels: Sequence[LevelResult], up_to: float = OVERALL_UP_TO) -> list[str]:
    """The outlet samples every level has, up to ``up_to`` discharged on the finest level."""
    n = min(len(lv.samples) for lv in levels)
    return [f"s{k + 1}" for k in range(n) if levels[-1].samples[k][0] <= up_to]


def _overall(levels: Sequence[LevelResult], ratios: Sequence[float], names: Sequence[str]) -> dict[str, Any]:
    """The order of the RMS difference of successive levels over the quantities ``names`` (a curve)."""
    if not names:
        return {"value": None, "reason": "no outlet sample on every level", "over": []}
    v = np.array([[lv.quantities[n] for n in names] for lv in levels[-3:]], dtype=float)
    e32, e21 = _rms(v[1] - v[0]), _rms(v[2] - v[1])
    # norms are positive: the RMS differences tell convergence from divergence, not from oscillation
    est = order_from_differences(e21, e32, ratios[-1], ratios[-2], OUTLET_ATOL)
    return {**est.as_dict(), "over": list(names), "norm": "RMS over the samples of successive differences"}


def error_vs_wall(
    levels: Sequence[LevelResult],
    names: Sequence[str],
    reference: dict[str, float | None],
    exact: str | None = None,
    indices: Sequence[int] | None = None,
) -> list[dict[str, Any]]:
    """Each level's wall time (s) and its error: the RMS over ``names`` of ``f - reference`` (the quantities' unit).

    ``reference`` maps a name to its extrapolated value, or None (then the
    finest level's value stands in). ``exact``: the name of a quantity that
    is itself the error against an exact solution, used as the error instead.
    ``indices``: the levels' numbers (default 0, 1, ...).
    """
    out = []
    finest = levels[-1].quantities
    indices = list(indices) if indices is not None else list(range(len(levels)))
    for k, lv in zip(indices, levels, strict=True):
        if exact is not None:
            err = lv.quantities.get(exact)
            basis = f"{exact} (against the exact solution)"
        else:
            diffs, used = [], set()
            for n in names:
                ref = reference.get(n)
                used.add("extrapolated" if ref is not None else "finest")
                value = lv.quantities.get(n)
                ref = ref if ref is not None else finest.get(n)
                if value is not None and ref is not None:
                    diffs.append(value - ref)
            err = _rms(np.array(diffs)) if diffs else None
            basis = "RMS against the " + " and ".join(sorted(used)) + " values" if used else ""
        out.append(
            {
                "level": k,
                "cells": lv.cells,
                "wall_s": float(lv.summary.get("runtime_s", 0.0)),
                "error": err,
                "reference": basis,
            }
        )
    return out


def analyse(levels: Sequence[LevelResult | None], vary: str, formal_order: float | None = 1.0) -> dict[str, Any]:
    """The convergence of a study: orders, Richardson values, GCI and error against wall time.

    Parameters
    ----------
    levels
        The levels from the coarsest to the finest (None for a level that failed).
    vary
        ``"mesh"``, ``"time"`` or ``"coupling"``. Coupling levels differ in
        iterations, not in a step size, so they get differences against the
        tightest level and no order.
    formal_order
        The scheme's order, for the band of oscillatory quantities (Roache's ``Fs = 3``).

    Returns
    -------
    dict
        ``refinement_ratios``, ``observed_order`` (per quantity and ``overall``),
        ``richardson``, ``gci``, ``gci_band``, ``quantities`` (details),
        ``error_vs_wall`` and ``notes``; what ``convergence.json`` holds besides the levels.
    """
    index = [k for k, lv in enumerate(levels) if lv is not None]
    got = [levels[k] for k in index]
    notes: list[str] = []
    out: dict[str, Any] = {
        "levels_used": index,
        "refinement_ratios": [],
        "observed_order": {},
        "richardson": {},
        "gci": {},
        "gci_band": {},
        "quantities": {},
        "error_vs_wall": [],
        "notes": notes,
    }
    if len(got) < 3:
        out["observed_order"]["overall"] = {"value": None, "reason": f"{len(got)} finished levels: 3 are needed"}
        notes.append("fewer than 3 levels finished: no order, extrapolation or GCI")
        for k, lv in zip(index, got, strict=True):
            out["error_vs_wall"].append(
                {"level": k, "cells": lv.cells, "wall_s": lv.summary.get("runtime_s"), "error": None, "reference": ""}
            )
        return out
    ratios = [level_ratio(a, b, vary) for a, b in zip(got[:-1], got[1:], strict=True)]
    out["refinement_ratios"] = ratios
    if vary == "time":
        off = [f"{r:.3g}" for r in ratios if abs(r - 2.0) > 0.2 * 2.0]
        if off:
            notes.append(
                f"the step count did not double from level to level (ratios {', '.join(off)}): part of the time "
                "the step was set by the sweep count or an output time, not by the halved CFL number; the "
                "orders use the measured ratios"
            )
    names = list(dict.fromkeys(n for lv in got for n in lv.quantities))
    kind = got[-1].kind
    curve = _curve_names(got) if kind == "discharge" else []
    for name in names:
        values = [lv.quantities.get(name) for lv in got]
        atol = OUTLET_ATOL if name.startswith("s") and name[1:].isdigit() else 0.0
        if vary == "coupling":
            tight = values[-1]
            detail = {
                "values": values,
                "observed_order": {
                    "value": None,
                    "reason": "coupling levels differ in iterations, not in a step "
                    "size: no order; see the differences from the tightest level",
                },
                "difference_from_tightest": [None if v is None or tight is None else v - tight for v in values],
            }
        else:
            detail = {"values": values, **uncertainty(values, ratios, atol, formal_order)}
        out["quantities"][name] = detail
        out["observed_order"][name] = detail["observed_order"]
        out["richardson"][name] = detail.get("richardson")
        out["gci"][name] = detail.get("gci")
        out["gci_band"][name] = detail.get("gci_band")
    exact = None
    if kind == "discharge":
        if vary == "coupling":
            out["observed_order"]["overall"] = {"value": None, "reason": "coupling levels: no order"}
        else:
            out["observed_order"]["overall"] = _overall(got, ratios, curve)
        measure = curve
    elif kind == "column" and "l1_error" in names:
        order = out["observed_order"]["l1_error"]
        out["observed_order"]["overall"] = {**order, "over": ["l1_error"]}
        if vary == "mesh":
            exact = "l1_error"
            out["order_against_exact"] = [
                None
                if not _finite(a.quantities.get("l1_error"), b.quantities.get("l1_error"))
                or r <= 1
                or not (a.quantities["l1_error"] > 0 and b.quantities["l1_error"] > 0)
                else math.log(a.quantities["l1_error"] / b.quantities["l1_error"]) / math.log(r)
                for a, b, r in zip(got[:-1], got[1:], ratios, strict=True)
            ]
        measure = ["l1_error"]
    else:
        first = names[:1]
        out["observed_order"]["overall"] = (
            {**out["observed_order"][first[0]], "over": first} if first else {"value": None, "reason": "no quantity"}
        )
        measure = first
    reference = {n: (None if vary == "coupling" else out["richardson"].get(n)) for n in measure}
    out["error_vs_wall"] = error_vs_wall(got, measure, reference, exact, index)
    out["error_measure"] = list(measure)
    return out


# -- figures --------------------------------------------------------------------------------
def plot_error_vs_wall(result: dict[str, Any], path: Path, title: str = "") -> Path | None:
    """``error_vs_time.png``: log-log error against wall time, one point per level; None if no error is positive."""
    pts = [(r["wall_s"], r["error"], r["level"]) for r in result["error_vs_wall"] if _finite(r["error"], r["wall_s"])]
    pts = [p for p in pts if p[0] > 0 and p[1] > 0]
    if not pts:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    x, y, k = zip(*pts, strict=True)
    ax.loglog(x, y, "o-", color="C0")
    for xi, yi, ki in zip(x, y, k, strict=True):
        ax.annotate(f"level {ki}", (xi, yi), textcoords="offset points", xytext=(5, 4), fontsize=8)
    ax.set_xlabel("wall time (s)")
    basis = next((r["reference"] for r in result["error_vs_wall"] if r["reference"]), "")
    ax.set_ylabel(f"error ({basis})" if basis else "error", fontsize=8)
    dropped = len(result["error_vs_wall"]) - len(pts)
    ax.set_title(title + (f"\n{dropped} level(s) with zero or no error not shown" if dropped else ""), fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def plot_outlet_uncertainty(
    levels: Sequence[LevelResult], result: dict[str, Any], path: Path, title: str = ""
) -> Path | None:
    """``outlet_uncertainty.png``: the finest outlet curve with its GCI band, the coarser levels thin; None without
    an outlet curve."""
    if not levels or not levels[-1].samples:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 4.2))
    for k, lv in enumerate(levels[:-1]):
        if lv.samples:
            x, y = zip(*lv.samples, strict=True)
            ax.plot(x, y, "-", lw=0.8, color="0.6", alpha=0.5 + 0.5 * k / max(len(levels) - 1, 1))
    x, y = (np.array(v) for v in zip(*levels[-1].samples, strict=True))
    band = np.array([result["gci_band"].get(f"s{k + 1}") for k in range(len(x))], dtype=object)
    has = np.array([b is not None for b in band])
    width = np.array([b if b is not None else 0.0 for b in band], dtype=float)
    ax.fill_between(x, y - width, y + width, where=has, color="C0", alpha=0.25, lw=0, label="GCI band (finest)")
    ax.plot(x, y, "o-", color="C0", ms=3, label="finest level")
    if (~has).any():
        ax.plot(x[~has], y[~has], "x", color="C3", label="no band (not converging)")
    ax.plot([], [], "-", color="0.6", lw=0.8, label="coarser levels")
    ax.axhline(1.0, color="0.3", lw=0.6, ls=":")
    ax.set_xlabel("mass discharged (-)")
    ax.set_ylabel("normalised fines (-)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)
