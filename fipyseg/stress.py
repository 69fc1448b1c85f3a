"""``fipyseg stress``: stiff and extreme inputs in whole discharges and in the sheared column.

Each case (:data:`CASES`, or :func:`stress_cases` at a resolution) is a
scene with ``--set`` assignments, what makes it extreme, and an
expectation:

- ``completed``: the run finishes with the guarantees of
  :func:`guarantee_problems` (omega in [0, 1] within the scene's
  ``segregation.bounds_tolerance``, every field finite, fines and solids
  conserved to :data:`CONSERVATION_TOLERANCE`, relative) and, where an exact
  or limiting answer exists, the case's check (:data:`CHECKS`: a flat outlet
  for a near-monodisperse mixture, a static bed at rest, the Gray-Thornton
  final state of the column, the diffusion-dominated logistic profile, the
  Courant number a fixed step reaches);
- ``stopped``: the run stops (a :class:`~fipyseg.errors.TimeStepError`
  reported by the study layer as one line) with a message that holds the
  declared fragment, and keeps what it computed up to the stop
  (``summary.json`` with ``status = "stopped"``);
- ``refused``: the scene is refused before anything runs, with a
  :class:`~fipyseg.errors.SceneError` naming the declared field (what
  ``fipyseg run`` reports with exit code 2).

The runs go through the study layer (:mod:`fipyseg.study`) into
``DIR/cases/<name>/`` (a finished run of the same scene is reused); the
command writes ``DIR/stress.csv``, ``DIR/stress.md`` and the table for the
documentation ``DIR/stress_table.rst``, and exits 0 only when every case
met its expectation. ``omega`` itself is never clipped by the solver (the
bounds are a property of the scheme, checked every step); the table counts
the cells where omega lies outside [0, 1] at all (``clipped``), which is
what a reader that clips it (the two-way rheology's mean diameter) would
change.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .errors import SceneError
from .plugins import add_option as add_plugin_option
from .study import add_scheduler_option

if TYPE_CHECKING:
    from .study import RunOutcome

#: a summary.json or a resolved scene
Data = dict[str, Any]
#: the whole-silo discharge every discharge case starts from
DISCHARGE = "short-funnel-r1.9-w0.20"
#: the 1D sheared column (Gray & Thornton)
COLUMN = "sheared-column"
RESOLUTIONS = ("coarse", "default")
EXPECTATIONS = ("completed", "stopped", "refused")
#: fines and solids: |in domain + discharged - initial| / initial at most this (-)
CONSERVATION_TOLERANCE = 1e-8
CASES_GROUP = "cases"
FILES = ("stress.csv", "stress.md", "stress_table.rst")

#: written before every case's own assignments: no VTK fields, no figures
QUIET = ("output.fields=false", "output.figures=false")
#: a discharge case stops once 10 % has left (the extremes show early); one map, at the start
SHORT = ("discharge.stop_fraction=0.1", "discharge.map_fractions=[0.0]")
#: the paper's correlation gives K > 0 (clipped to 0: no percolation) for omega0 > 0.7; a fixed K keeps
#: every discharge case segregating
K_FIXED = "segregation.k_law_params.value=-3.92"
#: cells of the column at each resolution
COLUMN_CELLS = {"coarse": 50, "default": 100}
#: the paper's K at omega0 = 0.2 (-3.92) times 20
K_TIMES_20 = (*SHORT, "segregation.k_law_params.value=-78.4")
#: the column's percolation speed q = -K d_c (1 - d_f/d_c) |gamma_dot| (m/s) at K = -3.9, 10 1/s
COLUMN_Q = 3.9 * 2.24e-3 * (1.0 - 0.521 / 2.24) * 10.0
COLUMN_HEIGHT = 0.05  # m
#: the fixed step of the discharge at which its largest Courant number is 1 (s), per resolution:
#: a fixed step on the coarse mesh (cell size 6 mm) over the largest Courant number a run at it
#: gave; the step scales with the cell size
DISCHARGE_DT_CFL1 = {"coarse": 0.0225 / 3.65, "default": 0.5 * 0.0225 / 3.65}
#: round-off of a bed at rest: its largest speed (m/s; 1e-12 is some 1e4 machine epsilons of
#: sqrt(g H) ~ 1 m/s) and its largest change of omega (-)
REST_SPEED = 1e-12
REST_OMEGA = 1e-12
#: a fixed-step case's largest Courant number must be within this factor of its nominal one
CFL_BAND = (0.7, 1.5)


#: inputs that make no physical sense: (case, what, the assignment); the refusal must name its field
REFUSED = (
    ("refused_equal_sizes", "d_f = d_c", "mixture.d_fine=0.00224"),
    ("refused_fines_larger", "d_f > d_c", "mixture.d_fine=0.003"),
    ("refused_negative_size", "d_f < 0", "mixture.d_fine=-1e-3"),
    ("refused_zero_size", "d_c = 0", "mixture.d_coarse=0"),
    ("refused_outlet_wider_than_bin", "outlet 200 mm in a 152 mm bin", "geometry.outlet_width=0.2"),
    ("refused_zero_angle", "hopper half-angle 0 deg", "geometry.hopper_half_angle=0"),
    ("refused_angle_above_90", "hopper half-angle 95 deg", "geometry.hopper_half_angle=95"),
    ("refused_fill_below_outlet", "fill height -10 mm", "domain.fill_height=-0.01"),
    ("refused_zero_cell_size", "cell size 0", "geometry.cell_size=0"),
)


@dataclass(frozen=True)
class StressCase:
    """One case of the suite.

    Attributes
    ----------
    name
        Its folder name and its row in the table.
    extreme
        What is extreme about it (one line).
    source
        The scene (preset name or FILE.toml).
    assignments
        ``--set`` values (after :data:`QUIET`).
    expect
        ``completed``, ``stopped`` or ``refused``.
    message
        ``stopped``: a fragment the stop message must hold; ``refused``: the field the refusal must name.
    check
        A key of :data:`CHECKS` (an exact or limiting answer), or None.
    cfl
        A fixed-step case's nominal Courant number (checked against the run's largest), or None.
    slow
        True for a case the test suite marks slow (about 10 s or more on one core).
    """

    name: str
    extreme: str
    source: str
    assignments: tuple[str, ...] = ()
    expect: str = "completed"
    message: str = ""
    check: str | None = None
    cfl: float | None = None
    slow: bool = False


@dataclass
class CaseResult:
    """What became of one case: the outcome, the numbers of its table row, and whether it met its expectation."""

    case: StressCase
    outcome: str
    met: bool
    why: str = ""
    message: str = ""
    check: str = ""
    wall_s: float = 0.0
    summary: dict[str, Any] | None = field(default=None, repr=False)

    def row(self) -> dict[str, Any]:
        """The table row (CSV columns :data:`COLUMNS`)."""
        s = self.summary or {}
        return {
            "case": self.case.name,
            "extreme": self.case.extreme,
            "expected": self.case.expect + (f" ({self.case.message})" if self.case.expect != "completed" else ""),
            "outcome": self.outcome,
            "met": "yes" if self.met else "no",
            "message": self.message,
            "steps": s.get("steps"),
            "rejected_steps": s.get("rejected_steps"),
            "dt_min_s": s.get("dt_min_s"),
            "dt_max_s": s.get("dt_max_s"),
            "max_cfl": s.get("max_cfl"),
            "omega_min": s.get("omega_min_all", s.get("omega_min")),
            "omega_max": s.get("omega_max_all", s.get("omega_max")),
            "fines_error": s.get("fines_conservation_error"),
            "solids_error": s.get("solids_conservation_error"),
            "clipped": s.get("omega_outside_unit_cells"),
            "wall_s": self.wall_s if self.outcome != "refused" else None,
            "check": self.check,
            "why_not_met": self.why,
        }


COLUMNS = (
    "case",
    "extreme",
    "expected",
    "outcome",
    "met",
    "message",
    "steps",
    "rejected_steps",
    "dt_min_s",
    "dt_max_s",
    "max_cfl",
    "omega_min",
    "omega_max",
    "fines_error",
    "solids_error",
    "clipped",
    "wall_s",
    "check",
    "why_not_met",
)


# -- the cases ------------------------------------------------------------------------------
def _registered_pairs() -> list[tuple[str, str | None]]:
    """(percolation model, K law) of every registered model, with every registered K law where the model uses one."""
    from .physics.klaws import KLaw
    from .physics.percolation import PercolationModel

    pairs: list[tuple[str, str | None]] = []
    for name, cls in sorted(PercolationModel.registered().items()):
        if cls.uses_k_law:
            pairs.extend((name, law) for law in sorted(KLaw.registered()))
        else:
            pairs.append((name, None))
    return pairs


def stress_cases(resolution: str = "coarse") -> list[StressCase]:
    """The cases at ``resolution`` (``coarse`` or ``default``): the column's cells and the fixed steps follow it."""
    if resolution not in RESOLUTIONS:
        raise SceneError("--resolution", f"must be one of {', '.join(RESOLUTIONS)}, got {resolution!r}")
    n = COLUMN_CELLS[resolution]
    t_seg = COLUMN_HEIGHT / COLUMN_Q  # s, exact time of complete segregation
    # output at t_seg, 2 t_seg, ... 6 t_seg: whole multiples of the fixed steps below; the fronts of
    # a step at Courant 10 are smeared over many cells and meet well after t_seg
    col = (
        f"geometry.cells_high={n}",
        "segregation.k_law_params.value=-3.9",
        f"time.t_end={6.0 * t_seg!r}",
        "output.times=6",
    )
    # omega0 N = 10.5 (coarse), 20.5 (default): one half-full cell, reached fastest (see the check)
    col_partial = (*col, f"mixture.omega0={(int(0.2 * n) + 0.5) / n!r}")
    col_dt1 = (COLUMN_HEIGHT / n) / COLUMN_Q  # s: Courant number 1 of the percolation front
    dis = (*SHORT, K_FIXED)
    dt1 = DISCHARGE_DT_CFL1[resolution]
    d_coarse = 2.24e-3
    diffusion = COLUMN_Q * COLUMN_HEIGHT / 0.5  # m^2/s: Peclet number q H / D = 0.5
    cases = [
        # -- sizes
        StressCase(
            "size_ratio_1.01",
            "d_c/d_f = 1.01: near-monodisperse, percolation ~1 % of the paper's",
            DISCHARGE,
            (
                *SHORT,
                K_FIXED,
                f"mixture.d_fine={d_coarse / 1.01!r}",
                f"mixture.d_coarse={d_coarse!r}",
                "discharge.stop_fraction=0.3",
            ),
            check="flat_outlet",
            slow=True,
        ),
        StressCase(
            "size_ratio_30",
            "d_c/d_f = 30: percolation speed ~2x the paper's largest ratio",
            DISCHARGE,
            (*dis, f"mixture.d_fine={d_coarse / 30!r}", f"mixture.d_coarse={d_coarse!r}"),
        ),
        # -- fines fraction
        StressCase("omega0_0.01_discharge", "omega0 = 0.01 in a discharge", DISCHARGE, (*dis, "mixture.omega0=0.01")),
        StressCase("omega0_0.95_discharge", "omega0 = 0.95 in a discharge", DISCHARGE, (*dis, "mixture.omega0=0.95")),
        StressCase(
            "omega0_1e-3_column",
            "omega0 = 1e-3 in the column: all fines end in the bottom cell",
            COLUMN,
            (*col, "mixture.omega0=1e-3"),
            check="gray_thornton",
        ),
        StressCase(
            "omega0_0.999_column",
            "omega0 = 0.999 in the column: the coarse end in the top cell",
            COLUMN,
            (*col, "mixture.omega0=0.999"),
            check="gray_thornton",
        ),
        # -- the percolation coefficient
        StressCase("k_times_20", "K x 20 (K = -78.4) in a discharge", DISCHARGE, K_TIMES_20),
        StressCase(
            "inverse_law_omega_to_0",
            "K = a + b/omega at omega0 = 0.01: K grows like 1/omega as omega -> 0 (floor 1e-3)",
            DISCHARGE,
            (*SHORT, "mixture.omega0=0.01", "segregation.k_law=inverse"),
        ),
        StressCase(
            "inverse_square_law_omega_to_0",
            "K = a + b/omega^2 at omega0 = 0.01: K grows like 1/omega^2 as omega -> 0 (floor 1e-3)",
            DISCHARGE,
            (*SHORT, "mixture.omega0=0.01", "segregation.k_law=inverse_square"),
            slow=True,
        ),
        # -- rheology
        StressCase(
            "viscosity_ratio_5.6e10",
            "eta_max / eta_air = 1e6 / 1.8e-5 = 5.6e10 (real air viscosity)",
            DISCHARGE,
            (*dis, "rheology.eta_max=1e6", "rheology.air_viscosity=1.8e-5"),
        ),
        StressCase(
            "static_bed",
            "outlet closed for 0.5 s: theta -> theta_min, exp(theta*/theta) at the cap eta_max everywhere",
            DISCHARGE,
            (
                K_FIXED,
                "discharge.map_fractions=[0.0]",
                "flow.outlet_mode=closed",
                "time.t_end=0.5",
                # eps in metres: a density that is a function of height (with eps per cell it is not, and the
                # diffuse model's bed then moves: docs/verification.rst)
                "domain.interface_width=0.003",
            ),
            check="static_bed",
        ),
        # -- large fixed steps
        *(
            StressCase(
                f"cfl_{cfl}_fixed_discharge",
                f"fixed steps at Courant {cfl} in a discharge, the level set in sub-steps",
                DISCHARGE,
                (*dis, "time.adaptive=false", f"time.dt={cfl * dt1!r}", f"domain.advection_substeps={substeps}"),
                cfl=float(cfl),
            )
            for cfl, substeps in ((5, 16), (10, 32))
        ),
        StressCase(
            "cfl_5_fixed_discharge_no_substeps",
            "fixed steps at Courant 5 in a discharge, the explicit level set in one step",
            DISCHARGE,
            (*dis, "time.adaptive=false", f"time.dt={5 * dt1!r}"),
            expect="stopped",
            message="raise domain.advection_substeps or lower the step",
        ),
        StressCase(
            "cfl_5_fixed_column",
            "fixed steps at Courant 5 in the column",
            COLUMN,
            (*col_partial, "time.adaptive=false", f"time.dt={5 * col_dt1!r}"),
            check="gray_thornton",
            cfl=5.0,
        ),
        StressCase(
            "cfl_10_fixed_column",
            "fixed steps at Courant 10 in the column",
            COLUMN,
            (*col_partial, "time.adaptive=false", f"time.dt={10 * col_dt1!r}"),
            check="gray_thornton",
            cfl=10.0,
        ),
        # -- meshes and shapes
        StressCase(
            "very_coarse_mesh",
            "cell size 14 mm: under 300 cells in the whole silo",
            DISCHARGE,
            (*dis, "geometry.cell_size=0.014", "geometry.outlet_refinement=0.5"),
            check="few_cells",
        ),
        StressCase(
            "outlet_2_cells",
            "outlet 2 cells wide (outlet refinement 1: 6 mm cells across a 12.5 mm outlet)",
            DISCHARGE,
            (*dis, "geometry.outlet_refinement=1.0"),
        ),
        StressCase(
            "outlet_wider_than_half_bin",
            "outlet 90 mm in a 152 mm bin",
            DISCHARGE,
            (*dis, "geometry.outlet_width=0.09", "domain.fill_height=0.07"),
            slow=True,
        ),
        StressCase(
            "flat_bottom",
            "flat-bottomed silo (hopper half-angle 90 deg): a stagnant bed at the corners",
            DISCHARGE,
            (*dis, "geometry.hopper_half_angle=90", "geometry.cylinder_height=0.1", "domain.fill_height=0.06"),
        ),
        StressCase(
            "nearly_flat_bottom",
            "hopper half-angle 85 deg",
            DISCHARGE,
            (*dis, "geometry.hopper_half_angle=85", "geometry.cylinder_height=0.1", "domain.fill_height=0.06"),
        ),
        StressCase(
            "almost_empty",
            "fill 2 mm above the top of the hopper",
            DISCHARGE,
            (*dis, "domain.fill_height=0.0423"),
        ),
        # -- diffusion
        StressCase(
            "diffusion_dominated_column",
            "Peclet q H / D = 0.5: diffusion-dominated, steady logistic profile",
            COLUMN,
            (
                f"geometry.cells_high={n}",
                "segregation.k_law_params.value=-3.9",
                "segregation.diffusion=constant",
                f"segregation.diffusion_params.value={diffusion!r}",
                # steady after several diffusion times H^2 / D
                f"time.t_end={10.0 * COLUMN_HEIGHT**2 / diffusion!r}",
                "output.times=5",
            ),
            check="logistic",
        ),
    ]
    for model, law in _registered_pairs():
        sets = [*SHORT, "discharge.stop_fraction=0.05", f"segregation.percolation={model}"]
        if law is not None:
            sets.append(f"segregation.k_law={law}")
        label = f"{model} x {law}" if law is not None else f"{model} (no K law)"
        cases.append(
            StressCase(
                f"model_{model}" + (f"_{law}" if law is not None else ""),
                f"percolation model {label}, 5 % discharged",
                DISCHARGE,
                tuple(sets),
            )
        )
    cases += [
        StressCase(name, extreme, DISCHARGE, (assignment,), "refused", assignment.split("=")[0])
        for name, extreme, assignment in REFUSED
    ]
    return cases


#: the cases at the coarse resolution
CASES: tuple[StressCase, ...] = tuple(stress_cases("coarse"))


def select(cases: Sequence[StressCase], only: Sequence[str] | None) -> list[StressCase]:
    """The cases named in ``only`` (all without it), in the suite's order; :class:`SceneError` for an unknown name."""
    if not only:
        return list(cases)
    names = {c.name for c in cases}
    unknown = [n for n in only if n not in names]
    if unknown:
        raise SceneError("--only", f"no case {unknown[0]!r} (cases: {', '.join(sorted(names))})")
    wanted = set(only)
    return [c for c in cases if c.name in wanted]


# -- guarantees and checks ------------------------------------------------------------------
def guarantee_problems(summary: dict[str, Any], scene: dict[str, Any]) -> list[str]:
    """What a completed run breaks of the guarantees (empty: none).

    omega in [0, 1] over every cell within the scene's
    ``segregation.bounds_tolerance`` (what the solver enforces every step),
    every field finite, fines and (with a free surface) solids conserved to
    :data:`CONSERVATION_TOLERANCE` relative.
    """
    problems = []
    bad = summary.get("nonfinite_fields")
    if bad is None:
        problems.append("the summary does not say whether the fields are finite")
    elif bad:
        problems.append(f"not finite: {', '.join(bad)}")
    seg = scene.get("segregation", {})
    if "omega_min_all" in summary or seg:
        tol = float(seg.get("bounds_tolerance", 0.0))
        lo, hi = summary.get("omega_min_all"), summary.get("omega_max_all")
        if lo is None or hi is None or not (math.isfinite(lo) and math.isfinite(hi)):
            problems.append("no finite omega range")
        elif lo < -tol or hi > 1.0 + tol:
            problems.append(f"omega in [{lo:.3g}, {hi:.3g}], outside [0, 1] by more than {tol:g}")
        fines = summary.get("fines_conservation_error")
        if fines is None or not fines <= CONSERVATION_TOLERANCE:
            problems.append(f"fines conservation error {fines} > {CONSERVATION_TOLERANCE:g}")
    if scene.get("domain", {}).get("model") == "conservative_level_set":
        solids = summary.get("solids_conservation_error")
        if solids is None or not solids <= CONSERVATION_TOLERANCE:
            problems.append(f"solids conservation error {solids} > {CONSERVATION_TOLERANCE:g}")
    return problems


def _check_flat_outlet(case: StressCase, summary: Data, scene: Data, folder: Path) -> tuple[bool, str]:
    """Near-monodisperse: every outlet sample's normalised fines fraction within 0.01 of 1 (at least 2 samples)."""
    o = summary.get("outlet") or {}
    n, dev = o.get("samples", 0), o.get("max_abs_deviation")
    ok = n >= 2 and dev is not None and dev <= 0.01
    dev_text = "--" if dev is None else f"{dev:.2g}"
    return ok, f"outlet flat: largest |fines/omega0 - 1| {dev_text} over {n} samples (<= 0.01)"


def _check_static_bed(case: StressCase, summary: Data, scene: Data, folder: Path) -> tuple[bool, str]:
    """Outlet closed: at rest and unsegregated to round-off.

    The largest speed in the granular region must stay below
    :data:`REST_SPEED` (m/s), omega within :data:`REST_OMEGA` of omega0
    everywhere, and nothing may leave through the outlet.
    """
    speed = summary.get("speed_max_m_s")
    omega0 = float(scene["mixture"]["omega0"])
    lo, hi = summary.get("omega_min_all"), summary.get("omega_max_all")
    change = max(abs(lo - omega0), abs(hi - omega0)) if lo is not None and hi is not None else math.inf
    samples = (summary.get("outlet") or {}).get("samples", 0)
    ok = speed is not None and speed <= REST_SPEED and change <= REST_OMEGA and samples == 0
    speed_text = "--" if speed is None else f"{speed:.2g}"
    text = (
        f"at rest: speed {speed_text} m/s (<= {REST_SPEED:g}); |omega - omega0| {change:.2g} "
        f"(<= {REST_OMEGA:g}); {samples} outlet samples"
    )
    return ok, text


def _column_final(folder: Path) -> tuple[float, list[float], list[float]]:
    """The last output time (s) of ``profiles.csv``, its heights (m) and omega."""
    with open(folder / "profiles.csv", encoding="utf-8") as fh:
        rows = [(float(r["t"]), float(r["z"]), float(r["omega"])) for r in csv.DictReader(fh)]
    t_last = max(r[0] for r in rows)
    last = [r for r in rows if r[0] == t_last]
    return t_last, [r[1] for r in last], [r[2] for r in last]


def _check_gray_thornton(case: StressCase, summary: Data, scene: Data, folder: Path) -> tuple[bool, str]:
    """After complete segregation (t >= 2 H/q): omega per cell against the cell averages of the exact profile.

    The exact profile (:func:`~fipyseg.verification.gray_thornton_profile`)
    is a step at omega0 H; its cell averages (one partial cell) are also the
    discrete steady state of the two-point flux q a (1 - b), which vanishes
    only where the upper cell holds no fines or the lower one nothing else.
    With a partial cell (omega0 N not a whole number) the cells about it
    decay to it exponentially, at a rate of at least
    q min(omega_p, 1 - omega_p) / h (omega_p its value), i.e.
    N min(omega_p, 1 - omega_p) per H/q, so well after the fronts meet (the cases run to 6 H/q) it is reached far
    below the tolerance, 1e-6 (implicit Euler: a factor 1 / (1 + c min(...)) per step
    of Courant number c). Without a partial cell the last two cells approach 1 and 0 only
    algebraically (~ h / (q t)), and the case must not be set up so.
    """
    import numpy as np

    from .verification import gray_thornton_profile

    height = float(scene["geometry"]["height"])
    omega0 = float(scene["mixture"]["omega0"])
    t_seg = float(summary.get("segregation_time_exact_s") or math.inf)
    t, z, w = _column_final(folder)
    if not t >= 2.0 * t_seg:
        return False, f"the last profile (t = {t:.3g} s) is before 2 H/q = {2 * t_seg:.3g} s"
    z = np.asarray(z)
    h = height / z.size
    exact = np.empty_like(z)
    q = height / t_seg
    for i, zc in enumerate(z):
        lo, hi = zc - 0.5 * h, zc + 0.5 * h
        cut = min(max(omega0 * height, lo), hi)  # the profile is constant on each side of the step
        pieces = [(a, b) for a, b in ((lo, cut), (cut, hi)) if b > a]
        exact[i] = (
            sum(
                (b - a) * float(gray_thornton_profile(np.array([0.5 * (a + b)]), t, height, q, omega0)[0])
                for a, b in pieces
            )
            / h
        )
    err = float(np.max(np.abs(np.asarray(w) - exact)))
    ok = err <= 1e-6
    return ok, f"Gray-Thornton at t = {t / t_seg:.2g} H/q: max |omega - exact cell average| {err:.2g} (<= 1e-6)"


def _check_logistic(case: StressCase, summary: Data, scene: Data, folder: Path) -> tuple[bool, str]:
    """Diffusion-dominated steady state against the logistic profile: relative L1 error <= Pe / (2 N).

    The upwind scheme adds at most the numerical diffusion q h / 2 to the
    physical D, a relative change of (q h / 2) / D = Pe / (2 N) (Pe = q H / D);
    at Pe <= 1 the logistic profile changes by no more than that relative
    amount when D does, so the L1 error of the steady state is bounded by it
    (first order in h).
    """
    import numpy as np

    from .verification import logistic_profile, logistic_z0

    height = float(scene["geometry"]["height"])
    omega0 = float(scene["mixture"]["omega0"])
    d = float(scene["segregation"]["diffusion_params"]["value"])
    t_seg = float(summary.get("segregation_time_exact_s") or math.inf)
    q = height / t_seg
    _, z, w = _column_final(folder)
    z, w = np.asarray(z), np.asarray(w)
    exact = logistic_profile(z, q, d, logistic_z0(height, q, d, omega0))
    err = float(np.sum(np.abs(w - exact)) / np.sum(exact))
    peclet = q * height / d
    tol = peclet / (2 * z.size)
    return err <= tol, f"logistic (Peclet {peclet:.2g}): L1 error {err:.2g} (<= Pe/(2N) = {tol:.2g})"


def _check_few_cells(case: StressCase, summary: Data, scene: Data, folder: Path) -> tuple[bool, str]:
    """The mesh has fewer than 300 cells (the case is as coarse as it says)."""
    cells = int(summary.get("cells", 0))
    return cells < 300, f"{cells} cells (< 300)"


#: the exact or limiting answers a case can check: ``check(case, summary, scene, folder) -> (ok, text)``
CHECKS: dict[str, Callable[[StressCase, dict[str, Any], dict[str, Any], Path], tuple[bool, str]]] = {
    "flat_outlet": _check_flat_outlet,
    "static_bed": _check_static_bed,
    "gray_thornton": _check_gray_thornton,
    "logistic": _check_logistic,
    "few_cells": _check_few_cells,
}


def _check_cfl(case: StressCase, summary: dict[str, Any]) -> tuple[bool, str]:
    got = summary.get("max_cfl")
    lo, hi = CFL_BAND[0] * case.cfl, CFL_BAND[1] * case.cfl
    ok = got is not None and lo <= got <= hi
    return ok, f"largest Courant number {got if got is None else f'{got:.3g}'} (nominal {case.cfl:g})"


def evaluate(
    case: StressCase, status: str, message: str, summary: dict[str, Any] | None, scene: dict[str, Any], folder: Path
) -> CaseResult:
    """Judge one run: ``status`` is the study layer's (``done``/``reused``/``failed``), ``message`` its stop line."""
    if status not in ("done", "reused"):
        outcome = "stopped"
        if case.expect == "stopped":
            kept = summary is not None and summary.get("status") == "stopped"
            met = case.message in message and kept
            why = (
                ""
                if met
                else (f"the stop message does not hold {case.message!r}" if kept else "what it computed was not kept")
            )
        else:
            met, why = False, f"expected {case.expect}, stopped"
        return CaseResult(case, outcome, met, why, message)
    summary = summary or {}
    texts, why = [], []
    problems = guarantee_problems(summary, scene)
    why += problems
    if case.cfl is not None:
        ok, text = _check_cfl(case, summary)
        texts.append(text)
        if not ok:
            why.append(text)
    if case.check is not None:
        try:
            ok, text = CHECKS[case.check](case, summary, scene, folder)
        except (OSError, ValueError, KeyError) as exc:
            ok, text = False, f"{case.check}: cannot be checked ({exc})"
        texts.append(text)
        if not ok:
            why.append(text)
    if case.expect != "completed":
        why.insert(0, f"expected {case.expect}, completed")
    return CaseResult(case, "completed", not why, "; ".join(why), "", "; ".join(texts), summary=summary)


def refusal(case: StressCase) -> CaseResult:
    """Load a ``refused`` case's scene (nothing runs): met when the refusal names the declared field."""
    from .scene import load_scene

    try:
        load_scene(case.source, [*QUIET, *case.assignments], "coarse")
    except SceneError as exc:
        met = exc.field == case.message
        return CaseResult(case, "refused", met, "" if met else f"refused naming {exc.field!r}", str(exc))
    return CaseResult(case, "completed", False, "the scene was accepted", "")


# -- the command line -----------------------------------------------------------------------
def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add ``fipyseg stress`` to the command line's sub-commands."""
    p = subparsers.add_parser(
        "stress",
        help="run the stiff and extreme cases (whole discharges and the column); exit 0 when all meet expectations",
        description="Runs the named stress cases into DIR/cases/<name>/ (reused when the command is run again), "
        "then writes DIR/stress.csv, DIR/stress.md and DIR/stress_table.rst: per case what is extreme, the outcome "
        "(completed, stopped or refused), steps, dt and omega ranges, conservation errors and whether it met its "
        "expectation. Exit code 0 only if every case did.",
    )
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="the suite's folder (never the current one)")
    p.add_argument("--resolution", default="coarse", choices=RESOLUTIONS, help="mesh of every case (default coarse)")
    p.add_argument("--only", metavar="NAME,...", help="run only these cases (comma-separated; see stress.md)")
    p.add_argument("--jobs", type=int, metavar="N", help="cases run at once (default: the CPU count)")
    add_scheduler_option(p)
    p.add_argument("--no-progress", action="store_true", help="no progress display")
    p.add_argument("--overwrite", action="store_true", help="replace an earlier result of other settings in DIR")
    add_plugin_option(p)
    return p


def main(args: argparse.Namespace) -> int:
    """Run ``fipyseg stress`` (parsed ``args``); return the exit code (0: every case met its expectation, else 1)."""
    from .study import progress_mode, scheduler_executor

    only = [n.strip() for n in args.only.split(",") if n.strip()] if args.only else None
    if args.only is not None and not only:
        raise SceneError("--only", "names no case")
    jobs = args.jobs if args.jobs is not None else (os.cpu_count() or 1)
    if jobs < 1:
        raise SceneError("--jobs", f"must be at least 1, got {jobs}")
    try:
        with scheduler_executor(args.scheduler) as (executor, events):
            results = run_stress(
                args.out,
                resolution=args.resolution,
                only=only,
                jobs=jobs,
                overwrite=args.overwrite,
                progress=progress_mode(not args.no_progress),
                plugins=args.plugins,
                executor=executor,
                events=events,
            )
    except KeyboardInterrupt:
        if not (Path(args.out) / CASES_GROUP).is_dir():
            raise
        sys.stderr.write(f"fipyseg: interrupted; finished cases are kept in {Path(args.out) / CASES_GROUP}\n")
        return 130
    failed = [r for r in results if not r.met]
    for r in results:
        print(f"{r.case.name}: {r.outcome}{'' if r.met else ' -- NOT MET: ' + r.why}")
    print(
        f"{len(results) - len(failed)} of {len(results)} cases met their expectation; results in "
        f"{Path(args.out) / FILES[0]}, {FILES[1]}, {FILES[2]}"
    )
    return 1 if failed else 0


def _start_folder(out: str | Path, settings: dict[str, Any], overwrite: bool) -> Path:
    """Check and prepare the suite's folder: an earlier suite of the same settings is continued (its runs reused)."""
    from .study import check_study_folder, start_study_folder

    target, continuing = check_study_folder(out, "stress", settings, overwrite)
    start_study_folder(target, "stress", settings, continuing, [CASES_GROUP])
    return target


def run_stress(
    out: str | Path,
    *,
    resolution: str = "coarse",
    only: Sequence[str] | None = None,
    jobs: int = 1,
    overwrite: bool = False,
    progress: str = "none",
    plugins: Sequence[str] = (),
    executor: Any = None,
    events: Any = None,
) -> list[CaseResult]:
    """Run the (selected) cases into ``out``, write the tables; return one result per case, in the suite's order.

    ``executor`` and ``events`` as for :func:`fipyseg.study.run_study` (a Dask client's executor).

    ``plugins`` (files or modules, :mod:`fipyseg.plugins`) are loaded first:
    their percolation models and K laws join the suite's model x law cases.
    Every input is checked before anything is written (:class:`SceneError`).
    """
    from .plugins import command_line_assignments
    from .study import RunSpec, resolved_scene, run_study, validate_specs

    loaded = command_line_assignments(plugins)
    cases = select(stress_cases(resolution), only)
    runs = [c for c in cases if c.expect != "refused"]
    specs = [RunSpec(c.name, c.source, (*loaded, *QUIET, *c.assignments), resolution, CASES_GROUP) for c in runs]
    scenes = []
    for spec in specs:
        try:
            scenes.extend(validate_specs([spec]))
        except SceneError as exc:  # a case of the suite that its scene refuses: a bug of the suite
            raise SceneError(exc.field, f"(case {spec.name}) {exc.message}") from None
    settings: dict[str, Any] = {"resolution": resolution}  # --only runs a part of the same suite: continued
    if loaded:
        settings["plugins"] = loaded
    target = _start_folder(out, settings, overwrite)
    outcomes: list[RunOutcome] = (
        run_study(specs, target, jobs=jobs, progress=progress, executor=executor, events=events, scenes=scenes)
        if specs
        else []
    )
    by_name = {
        o.spec.name: evaluate(c, o.status, o.message, o.summary, resolved_scene(s), o.folder)
        for c, o, s in zip(runs, outcomes, scenes, strict=True)
    }
    for c, o in zip(runs, outcomes, strict=True):
        by_name[c.name].wall_s = o.wall_s
    results = [by_name[c.name] if c.expect != "refused" else refusal(c) for c in cases]
    write_tables(target, results)
    return results


# -- the tables -----------------------------------------------------------------------------
def _cell(value: Any, column: str) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        if column == "wall_s":
            return f"{value:.1f}"
        if column in ("omega_min", "omega_max"):
            return f"{value:.6g}"
        return f"{value:.3g}"
    return str(value)


def _rst_text(text: str) -> str:
    """``text`` with reST's inline markup characters escaped (``|a|`` would be a substitution)."""
    for ch in ("\\", "|", "*", "`", "_"):
        text = text.replace(ch, "\\" + ch)
    return text


#: the columns of the Markdown and reST tables (the CSV holds them all)
TABLE_COLUMNS = (
    ("case", "case"),
    ("extreme", "what is extreme"),
    ("expected", "expected"),
    ("outcome", "outcome"),
    ("met", "met"),
    ("message", "message when stopped / refused"),
    ("steps", "steps"),
    ("rejected_steps", "rejected"),
    ("dt_min_s", "dt min (s)"),
    ("dt_max_s", "dt max (s)"),
    ("max_cfl", "max CFL"),
    ("omega_min", "omega min"),
    ("omega_max", "omega max"),
    ("fines_error", "fines error"),
    ("solids_error", "solids error"),
    ("clipped", "clipped"),
    ("wall_s", "wall (s)"),
    ("check", "exact / limiting check"),
)


def write_tables(target: Path, results: Sequence[CaseResult]) -> None:
    """``stress.csv`` (every column of :data:`COLUMNS`), ``stress.md`` and ``stress_table.rst``."""
    rows = [r.row() for r in results]
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(COLUMNS)
    writer.writerows([_cell(row[c], c) for c in COLUMNS] for row in rows)
    (target / FILES[0]).write_text(buf.getvalue(), encoding="utf-8")

    met = sum(r.met for r in results)
    head = [h for _, h in TABLE_COLUMNS]
    md = [
        "# fipyseg stress",
        "",
        f"{met} of {len(results)} cases met their expectation.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for row in rows:
        cells = [_cell(row[c], c).replace("|", "\\|") for c, _ in TABLE_COLUMNS]
        md.append("| " + " | ".join(cells) + " |")
    not_met = [r for r in results if not r.met]
    if not_met:
        md += ["", "Not met:", ""] + [f"- {r.case.name}: {r.why}" for r in not_met]
    (target / FILES[1]).write_text("\n".join(md) + "\n", encoding="utf-8")

    rst = [
        ".. generated by `fipyseg stress` (do not edit: `make stress-docs` writes it)",
        "",
        ".. csv-table:: " + f"{met} of {len(results)} cases met their expectation",
        "   :header-rows: 1",
        "   :widths: auto",
        "",
    ]
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n", quoting=csv.QUOTE_ALL)
    w.writerow(head)
    for row in rows:
        w.writerow([_rst_text(_cell(row[c], c)) for c, _ in TABLE_COLUMNS])
    rst += ["   " + line for line in out.getvalue().splitlines()]
    (target / FILES[2]).write_text("\n".join(rst) + "\n", encoding="utf-8")
