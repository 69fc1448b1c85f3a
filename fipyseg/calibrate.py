"""Calibration of the percolation coefficient K against reference outlet curves (MODEL.md §5-§6).

Two steps, as in the paper (its Fig. 7):

1. per case (a discharge scene and a reference curve), the constant K that
   minimises the NRMSE of the outlet curve against the reference
   (:func:`calibrate_case`): every evaluation is a whole run of the scene with
   ``segregation.k_law_params.value = K``, written to its own folder, scored with
   :func:`fipyseg.discharge.nrmse`; a bounded scalar minimisation
   (:func:`scipy.optimize.minimize_scalar`, ``method="bounded"``) in ln|K|,
   because K spans decades;
2. across cases, the line ``K(omega0) = a + b omega0`` through the optimal
   constants (:func:`fit_correlation`).

Sign of K: the paper's convention (y up), K < 0 moves the fines down, so the
search runs over the magnitude ``|K|`` between two positive bounds and every run
uses ``K = -|K|``; reported values of K are signed, ready for
``--set segregation.k_law_params.value=K``.

The minimiser sees NRMSE² (same minimiser as the NRMSE, but smooth at a zero
minimum, which suits the parabolic steps of Brent's method); what is recorded
and reported is the NRMSE in %.

:func:`calibrate` runs the cases of a calibration in parallel processes and
writes ``calibration.csv``, ``evaluations.csv``, ``settings.json``,
``correlation.json`` and the figures; ``fipyseg calibrate`` is its command line.
"""

from __future__ import annotations

import csv
import math
import multiprocessing
import os
import queue
import re
import shutil
import sys
import time
import tomllib
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Executor, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .errors import FipysegError, SceneError
from .outdir import check_target, write_marker
from .study import single_threaded_children

if TYPE_CHECKING:  # numpy and the run machinery load when a calibration starts, not with the command line
    import numpy as np

#: the scene key that holds the constant K
K_KEY = "segregation.k_law_params.value"
#: default search range of ``|K|`` (-): the paper's optimal constants lie between 1.55 and 5.1
DEFAULT_BOUNDS = (0.1, 30.0)
#: largest ``|K|`` a scene accepts
K_LIMIT = 1e3
#: default relative tolerance on K (-)
DEFAULT_XTOL = 0.01
#: default cap on the runs per case
DEFAULT_MAX_EVALUATIONS = 20
#: NRMSE (%) given to the minimiser for a run that failed (it is recorded as failed, not as this value)
FAILED_RUN_NRMSE = 1e4
#: written before the user's --set: evaluation runs skip the VTK fields, the per-run figures and checkpoints
EVALUATION_DEFAULTS = ("output.fields=false", "output.figures=false", "output.checkpoint_seconds=0")

CALIBRATION_COLUMNS = (
    "case",
    "scene",
    "reference",
    "omega0",
    "size_ratio",
    "K_best",
    "nrmse_best",
    "evaluations",
    "converged",
    "message",
    "coverage",
    "warning",
)
EVALUATION_COLUMNS = ("case", "K", "nrmse", "run_dir", "wall_s", "error")
CASE_FILE_KEYS = ("name", "scene", "reference", "set")


# -- data ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class CalibrationCase:
    """One case: a discharge scene and the reference outlet curve it is fitted to.

    Attributes
    ----------
    name
        Case name: the folder ``runs/<name>/`` and the ``case`` column.
    scene
        Preset name or path of a TOML scene file.
    reference
        CSV with columns ``mass_discharged`` (or ``mass_discharged_mid``) and
        ``normalized_fines`` (fraction discharged, -, and fines fraction / omega0, -).
    assignments
        ``key=value`` overrides applied to the scene of every run (as ``--set``).
    resolution
        ``coarse``, ``default`` or ``fine``.
    """

    name: str
    scene: str
    reference: Path
    assignments: tuple[str, ...] = ()
    resolution: str = "coarse"


@dataclass(frozen=True)
class Evaluation:
    """One run of a case at one K.

    Attributes
    ----------
    case
        Case name.
    K
        The (signed) K of the run (-).
    nrmse
        NRMSE of its outlet curve against the reference (%), None if the run failed.
    run_dir
        Folder of the run.
    wall_s
        Wall time of the run (s).
    error
        Why the run failed, or "".
    """

    case: str
    K: float
    nrmse: float | None
    run_dir: Path
    wall_s: float
    error: str = ""


@dataclass
class CaseResult:
    """The calibration of one case.

    Attributes
    ----------
    case
        The case.
    omega0
        Initial fines mass fraction of the scene (-).
    size_ratio
        d_coarse / d_fine (-).
    K_best
        The K of the best run (-, signed), NaN if every run failed.
    nrmse_best
        Its NRMSE (%), NaN if every run failed.
    evaluations
        Every run, in the order made.
    converged
        The minimiser met its tolerance inside the bounds.
    message
        Why not converged, or what to note.
    coverage
        Share of the reference's span of mass discharged that the best run's
        samples cover (0..1, :func:`fipyseg.discharge.compare_curves`); None
        if every run failed.
    warning
        Set when the best run covers less of the reference than it spans (the
        points beyond its last sample are scored against that sample), or "".
    """

    case: CalibrationCase
    omega0: float
    size_ratio: float
    K_best: float
    nrmse_best: float
    evaluations: list[Evaluation] = field(default_factory=list)
    converged: bool = False
    message: str = ""
    coverage: float | None = None
    warning: str = ""

    @property
    def best_run(self) -> Path | None:
        """Folder of the best run, or None."""
        ok = [e for e in self.evaluations if e.nrmse is not None]
        return min(ok, key=lambda e: e.nrmse).run_dir if ok else None


@dataclass(frozen=True)
class Correlation:
    """The least-squares line ``K = a + b omega0``.

    Attributes
    ----------
    a
        Intercept (-).
    b
        Slope (-, K per unit omega0).
    r2
        Coefficient of determination (-); 1 for points on the line.
    omega0
        The omega0 values fitted (-).
    K
        The K values fitted (-).
    """

    a: float
    b: float
    r2: float
    omega0: tuple[float, ...]
    K: tuple[float, ...]

    def __call__(self, omega0: float | np.ndarray) -> float | np.ndarray:
        """K (-) at ``omega0`` (-)."""
        import numpy as np

        return self.a + self.b * np.asarray(omega0, dtype=float)


@dataclass
class CalibrationResult:
    """What :func:`calibrate` produced.

    Attributes
    ----------
    out
        The calibration folder.
    cases
        One result per case, in the order given.
    correlation
        The K(omega0) line, or None (fewer than two distinct omega0 among the fitted cases).
    correlation_note
        Why there is no correlation, or "".
    wall_s
        Wall time of the whole calibration (s).
    """

    out: Path
    cases: list[CaseResult]
    correlation: Correlation | None
    correlation_note: str
    wall_s: float


# -- the correlation -----------------------------------------------------------------------
def fit_correlation(omega0: Sequence[float], K: Sequence[float]) -> Correlation:
    """Least-squares line ``K = a + b omega0`` through the optimal constants of several cases.

    Parameters
    ----------
    omega0
        Initial fines fractions of the cases (-).
    K
        Their optimal constant K (-).

    Raises
    ------
    ValueError
        If the lengths differ, a value is not finite, or there are fewer than two
        distinct omega0 (a line needs two abscissae).
    """
    import numpy as np
    from scipy.stats import linregress

    x = np.asarray(omega0, dtype=float)
    y = np.asarray(K, dtype=float)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(f"omega0 and K must be 1-D sequences of one length, got {x.shape} and {y.shape}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError("omega0 and K must be finite numbers")
    distinct = np.unique(x)
    if distinct.size < 2:
        raise ValueError(
            f"a K(omega0) line needs at least 2 distinct omega0, got {distinct.size} ({', '.join(map(str, distinct))})"
        )
    fit = linregress(x, y)
    # every K equal: the horizontal line fits exactly (linregress reports r = 0 there)
    r2 = float(fit.rvalue) ** 2 if np.ptp(y) > 0 else 1.0
    return Correlation(
        a=float(fit.intercept), b=float(fit.slope), r2=r2, omega0=tuple(map(float, x)), K=tuple(map(float, y))
    )


# -- checks --------------------------------------------------------------------------------
def check_bounds(bounds: Sequence[float]) -> tuple[float, float]:
    """``(KMIN, KMAX)``, magnitudes of K with ``0 < KMIN < KMAX <= 1000``; :class:`SceneError` otherwise."""
    lo, hi = (float(v) for v in bounds)
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi <= K_LIMIT):
        raise SceneError(
            "--bounds",
            f"must be magnitudes of K with 0 < KMIN < KMAX <= {K_LIMIT:g} (runs use K = -|K|), got {lo:g} {hi:g}",
        )
    return lo, hi


def check_settings(xtol: float, max_evaluations: int, jobs: int | None) -> None:
    """Check the minimiser's tolerance (0 < xtol <= 0.5), the cap (2..1000 runs) and jobs (>= 1)."""
    if not (math.isfinite(xtol) and 1e-6 <= xtol <= 0.5):
        raise SceneError("--xtol", f"must be a relative tolerance on K in [1e-6, 0.5], got {xtol:g}")
    if not 2 <= max_evaluations <= 1000:
        raise SceneError("--max-evaluations", f"must be in [2, 1000] runs per case, got {max_evaluations}")
    if jobs is not None and jobs < 1:
        raise SceneError("--jobs", f"must be at least 1, got {jobs}")


def _safe_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("._") or "case"


def parse_case(text: str, assignments: Sequence[str] = (), resolution: str = "coarse") -> CalibrationCase:
    """A case from ``SCENE=REFERENCE.csv`` (the ``--case`` option).

    The case is named after the preset, or the TOML file's stem.
    """
    scene, sep, ref = text.partition("=")
    scene, ref = scene.strip(), ref.strip()
    if not sep or not scene or not ref:
        raise SceneError("--case", f"expected SCENE=REFERENCE.csv (a preset or FILE.toml, then a CSV), got {text!r}")
    name = _safe_name(Path(scene).stem if scene.endswith(".toml") else scene)
    return CalibrationCase(name, scene, Path(ref), tuple(assignments), resolution)


def read_case_file(
    path: str | Path, assignments: Sequence[str] = (), resolution: str = "coarse"
) -> list[CalibrationCase]:
    """Cases from a TOML file of ``[[case]]`` tables.

    Each table has ``scene`` (preset or TOML path) and ``reference`` (CSV), and
    optionally ``name`` and ``set`` (a list of ``key=value``, applied after
    ``assignments``). Relative paths are relative to the file.
    """
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8-sig"))  # a leading byte-order mark is no TOML
    except FileNotFoundError:
        raise SceneError("--cases", f"file {str(p)!r} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SceneError("--cases", f"cannot read {str(p)!r}: {getattr(exc, 'strerror', None) or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise SceneError("--cases", f"{str(p)!r} is not valid TOML: {exc}") from None
    unknown = sorted(set(data) - {"case"})
    tables = data.get("case")
    if unknown or not isinstance(tables, list) or not tables:
        raise SceneError("--cases", f"{str(p)!r} must hold [[case]] tables only (keys: {', '.join(CASE_FILE_KEYS)})")
    base = p.parent
    out = []
    for k, t in enumerate(tables, start=1):
        where = f"--cases: case {k}"
        bad = sorted(set(t) - set(CASE_FILE_KEYS))
        if bad:
            raise SceneError(where, f"unknown key {bad[0]!r} (allowed: {', '.join(CASE_FILE_KEYS)})")
        for key in ("scene", "reference"):
            if not isinstance(t.get(key), str) or not t[key]:
                raise SceneError(where, f'needs {key} = "..." (a string)')
        extra = t.get("set", [])
        if not isinstance(extra, list) or not all(isinstance(s, str) for s in extra):
            raise SceneError(where, 'set must be a list of "key=value" strings')
        scene = t["scene"]
        if scene.endswith(".toml") and not Path(scene).is_absolute():
            scene = str(base / scene)
        ref = Path(t["reference"])
        ref = ref if ref.is_absolute() else base / ref
        name = t.get("name") or (Path(scene).stem if scene.endswith(".toml") else scene)
        if not isinstance(name, str):
            raise SceneError(where, "name must be a string")
        out.append(CalibrationCase(_safe_name(name), scene, ref, (*assignments, *extra), resolution))
    return out


@dataclass(frozen=True)
class _CaseInfo:
    omega0: float
    size_ratio: float
    stop_fraction: float
    ref_x: np.ndarray
    ref_y: np.ndarray


def _assignments(case: CalibrationCase, K: float) -> list[str]:
    return [*EVALUATION_DEFAULTS, *case.assignments, f"{K_KEY}={K!r}"]


def inspect_case(case: CalibrationCase) -> _CaseInfo:
    """Check a case before anything runs: the scene is a discharge with a constant K, the reference is readable.

    Raises :class:`SceneError` naming the field.
    """
    import numpy as np

    from .analysis.curves import read_curve
    from .scene import is_discharge, load_scene

    for text in case.assignments:
        if text.partition("=")[0].strip() == K_KEY:
            raise SceneError("--set", f"{K_KEY} is what calibrate fits; do not set it (case {case.name!r})")
    scene = load_scene(case.scene, _assignments(case, -1.0), case.resolution)
    if not is_discharge(scene.data, scene.geometry):
        raise SceneError(
            "--case", f"{case.scene!r} is not a silo discharge (it writes no outlet.csv); use a silo discharge scene"
        )
    seg = scene.data["segregation"]
    if seg.get("k_law") != "constant":
        got = seg.get("k_law") or f"none (percolation {seg.get('percolation', seg.get('model'))!r})"
        raise SceneError(
            "segregation.k_law",
            f"calibrate fits a constant K: needs percolation 'combined' with k_law 'constant', got {got} "
            f"(case {case.name!r})",
        )
    if not case.reference.is_file():
        raise SceneError("--case", f"reference file {str(case.reference)!r} of case {case.name!r} does not exist")
    try:
        ref_x, ref_y = read_curve(case.reference)
    except ValueError as exc:
        raise SceneError("--case", f"reference of case {case.name!r}: {exc}") from None
    if not np.mean(ref_y) > 0:
        raise SceneError("--case", f"reference of case {case.name!r}: normalized_fines must have a positive mean")
    mx = scene.mixture
    return _CaseInfo(mx.omega0, mx.d_coarse / mx.d_fine, float(scene.data["discharge"]["stop_fraction"]), ref_x, ref_y)


# -- one case ------------------------------------------------------------------------------
def k_label(K: float) -> str:
    """The folder name of the run at K: ``K_<K to 6 significant digits>``."""
    return f"K_{K:.6g}"


def outlet_curve(run_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """The outlet curve of a finished discharge run: sample midpoints (-) and normalised fines (-)."""
    from .analysis.curves import read_outlet, sample_midpoints

    try:
        rows = read_outlet(Path(run_dir) / "outlet.csv")
    except ValueError as exc:  # a damaged outlet.csv: the run counts as failed
        raise FipysegError(str(exc)) from None
    if not rows:
        raise FipysegError(f"{run_dir}/outlet.csv holds no samples (nothing was discharged)")
    return sample_midpoints(rows)


def evaluate(case: CalibrationCase, K: float, run_dir: Path, reference: tuple[np.ndarray, np.ndarray]) -> Evaluation:
    """Run ``case`` with the constant ``K`` (-, signed) into ``run_dir`` and score it against ``reference``.

    A run that fails (no convergence, nothing discharged) is returned with
    ``nrmse = None`` and the reason in ``error``.
    """
    from .analysis.curves import nrmse
    from .runner import run_scene
    from .scene import load_scene

    start = time.perf_counter()
    try:
        scene = load_scene(case.scene, _assignments(case, K), case.resolution)
        run_scene(scene, run_dir)
        x, y = outlet_curve(run_dir)
        value: float | None = nrmse(x, y, *reference)
        error = ""
    except (FipysegError, ArithmeticError) as exc:  # a step that cannot complete, a numerical failure
        value, error = None, str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return Evaluation(case.name, K, value, Path(run_dir), time.perf_counter() - start, error)


def calibrate_case(
    case: CalibrationCase,
    runs_dir: str | Path,
    *,
    bounds: Sequence[float] = DEFAULT_BOUNDS,
    xtol: float = DEFAULT_XTOL,
    max_evaluations: int = DEFAULT_MAX_EVALUATIONS,
    on_evaluation: Callable[[Evaluation], None] | None = None,
) -> CaseResult:
    """Fit a constant K to the case's reference curve.

    Bounded Brent minimisation (:func:`scipy.optimize.minimize_scalar`,
    ``method="bounded"``) of NRMSE² over ``ln|K|`` in ``ln(bounds)``; each
    evaluation is a run of the case into ``runs_dir/K_<K>/``, K rounded to 6
    significant digits. Evaluations are cached by that folder name, so a K
    the minimiser asks for twice runs once.

    Parameters
    ----------
    case
        The case.
    runs_dir
        Folder for the runs of this case (created).
    bounds
        ``(KMIN, KMAX)``: the search range of ``|K|`` (-), ``0 < KMIN < KMAX``.
    xtol
        Relative tolerance on K (-): the minimiser stops when K is known to about this.
    max_evaluations
        Cap on the number of runs.
    on_evaluation
        Called after every run (progress, logging).

    Returns
    -------
    The best K (signed, -) and NRMSE (%), every evaluation, and whether the
    minimiser converged inside the bounds (a minimum on a bound, a cap reached,
    or an NRMSE that does not change with K are reported as not converged),
    and how much of the reference the best run covers (``coverage``, ``warning``).
    """
    from scipy.optimize import minimize_scalar

    from .analysis.curves import compare_curves, read_outlet

    lo, hi = check_bounds(bounds)
    check_settings(xtol, max_evaluations, None)
    info = inspect_case(case)
    reference = (info.ref_x, info.ref_y)
    runs_dir = Path(runs_dir)
    runs_dir.mkdir(parents=True, exist_ok=True)
    cache: dict[str, Evaluation] = {}
    order: list[Evaluation] = []

    def objective(log_k: float) -> float:
        k_value = -float(f"{math.exp(log_k):.6g}")
        label = k_label(k_value)
        if label not in cache:
            ev = evaluate(case, k_value, runs_dir / label, reference)
            cache[label] = ev
            order.append(ev)
            if on_evaluation is not None:
                on_evaluation(ev)
        ev = cache[label]
        return (ev.nrmse if ev.nrmse is not None else FAILED_RUN_NRMSE) ** 2

    xatol = math.log1p(xtol)
    res = minimize_scalar(
        objective,
        bounds=(math.log(lo), math.log(hi)),
        method="bounded",
        options={"xatol": xatol, "maxiter": max_evaluations},
    )
    ok = [e for e in order if e.nrmse is not None]
    result = CaseResult(case, info.omega0, info.size_ratio, math.nan, math.nan, order)
    if not ok:
        result.message = f"every run failed: {order[-1].error}" if order else "no run made"
        return result
    best = min(ok, key=lambda e: e.nrmse)
    result.K_best, result.nrmse_best = best.K, float(best.nrmse)
    notes = []
    log_best = math.log(-best.K)
    if res.status != 0:
        notes.append(f"stopped at the cap of {max_evaluations} runs before the tolerance was met")
    if log_best - math.log(lo) < 2 * xatol:
        notes.append(f"best |K| at the lower bound {lo:g}: lower KMIN")
    elif math.log(hi) - log_best < 2 * xatol:
        notes.append(f"best |K| at the upper bound {hi:g}: raise KMAX")
    if len(ok) > 1 and max(e.nrmse for e in ok) - min(e.nrmse for e in ok) < 1e-9:
        notes.append("the NRMSE does not change with K (no percolation where the material flows?)")
    failed = len(order) - len(ok)
    result.converged = not notes
    if failed:
        notes.append(f"{failed} run(s) failed (see evaluations.csv)")
    scores = compare_curves(read_outlet(best.run_dir / "outlet.csv"), *reference)
    result.coverage = scores["coverage"]["fraction"]
    if scores["warning"]:
        result.warning = (
            f"best run: {scores['warning']} (the runs stop at {info.stop_fraction:g} discharged or where the "
            "outflow stalls)"
        )
        notes.append(result.warning)
    result.message = "; ".join(notes)
    return result


# -- many cases ----------------------------------------------------------------------------
_QUEUE: Any = None


def _init_worker(events: Any) -> None:
    global _QUEUE
    _QUEUE = events
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    os.environ.setdefault("MPLBACKEND", "Agg")


def _worker(case: CalibrationCase, runs_dir: Path, kwargs: dict[str, Any]) -> CaseResult:
    return calibrate_case(case, runs_dir, on_evaluation=_QUEUE.put, **kwargs)


class _Display:
    """Progress: a rich bar per case on a terminal, else one line per run (or nothing)."""

    def __init__(self, cases: Sequence[CalibrationCase], max_evaluations: int, mode: str) -> None:
        self.mode = mode  # "rich", "lines" or "none"
        self.max_evaluations = max_evaluations
        self.count = {c.name: 0 for c in cases}
        self.best: dict[str, Evaluation] = {}
        self._progress: Any = None
        self._tasks: dict[str, Any] = {}
        self._cases = cases

    def __enter__(self) -> _Display:
        if self.mode == "rich":
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self._progress = Progress(
                TextColumn("{task.fields[case]}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[best]}"),
                TimeElapsedColumn(),
                console=Console(stderr=True),
            )
            self._progress.start()
            for c in self._cases:
                self._tasks[c.name] = self._progress.add_task(
                    c.name, total=self.max_evaluations, case=c.name, best="waiting"
                )
        return self

    def evaluation(self, ev: Evaluation) -> None:
        self.count[ev.case] += 1
        if ev.nrmse is not None and (ev.case not in self.best or ev.nrmse < self.best[ev.case].nrmse):
            self.best[ev.case] = ev
        b = self.best.get(ev.case)
        best = f"best K = {b.K:.4g}, NRMSE {b.nrmse:.3g} %" if b else "no successful run yet"
        if self.mode == "rich":
            self._progress.update(self._tasks[ev.case], completed=self.count[ev.case], best=best)
        elif self.mode == "lines":
            got = f"NRMSE {ev.nrmse:.4g} %" if ev.nrmse is not None else f"failed: {ev.error}"
            print(
                f"{ev.case}: run {self.count[ev.case]}, K = {ev.K:.6g}: {got} ({ev.wall_s:.1f} s); {best}", flush=True
            )

    def done(self, result: CaseResult) -> None:
        if self.mode == "rich":
            self._progress.update(self._tasks[result.case.name], total=self.count[result.case.name])

    def __exit__(self, *exc: object) -> None:
        if self._progress is not None:
            self._progress.stop()


def _check_out(out: Path, force: bool) -> Path:
    """The resolved calibration folder; an existing one is replaced only with ``force`` and fipyseg's marker."""
    return check_target(out, force, flag="--force")


def calibrate(
    cases: Sequence[CalibrationCase],
    out: str | Path,
    *,
    bounds: Sequence[float] = DEFAULT_BOUNDS,
    xtol: float = DEFAULT_XTOL,
    max_evaluations: int = DEFAULT_MAX_EVALUATIONS,
    jobs: int | None = None,
    force: bool = False,
    fit_unconverged: bool = False,
    progress: str = "none",
    executor: Executor | None = None,
) -> CalibrationResult:
    """Calibrate K for every case (in parallel processes), then fit K(omega0), and write the results to ``out``.

    ``executor`` (e.g. a Dask client's, :func:`fipyseg.study.scheduler_executor`) runs the
    cases instead of the local pool; its workers must see ``out``. A case's
    evaluations are then recorded when the case has finished.

    Every input is checked before anything is written (:class:`SceneError`).

    Parameters
    ----------
    cases
        The cases; names must be distinct.
    out
        The calibration folder: ``runs/<case>/K_<K>/``, ``evaluations.csv``,
        ``calibration.csv``, ``settings.json``, ``correlation.json`` and ``figures/``.
    bounds, xtol, max_evaluations
        As for :func:`calibrate_case`.
    jobs
        Worker processes (default: min(number of cases, CPU count)); 1 runs the
        cases one after the other in this process.
    force
        Replace an existing calibration folder ``out``.
    fit_unconverged
        Fit the correlation through every case with a best K, not only the converged ones.
    progress
        ``"rich"`` (bars), ``"lines"`` (a line per run on standard output) or ``"none"``.
    """
    start = time.perf_counter()
    out = Path(out)
    if not cases:
        raise SceneError("--case", "give at least one case (--case SCENE=REFERENCE.csv or --cases FILE.toml)")
    names = [c.name for c in cases]
    dup = next((n for n in names if names.count(n) > 1), None)
    if dup is not None:
        raise SceneError("--case", f"two cases are named {dup!r}; name them in a --cases file to tell them apart")
    bounds = check_bounds(bounds)
    check_settings(xtol, max_evaluations, jobs)
    infos = [inspect_case(c) for c in cases]
    _warn_short_runs(cases, infos)
    out = _check_out(out, force)

    if out.is_dir() and any(out.iterdir()):  # checked: an earlier result of fipyseg's
        shutil.rmtree(out)
    try:
        (out / "runs").mkdir(parents=True, exist_ok=True)
        write_marker(out, "calibration")
    except OSError as exc:
        raise SceneError("--out", f"cannot create {str(out)!r}: {exc.strerror or exc}") from None
    settings = {
        "bounds_abs_K": list(bounds),
        "xtol": xtol,
        "max_evaluations": max_evaluations,
        "K_key": K_KEY,
        "evaluation_defaults": list(EVALUATION_DEFAULTS),
        "cases": [
            {**asdict(c), "reference": str(c.reference), "omega0": i.omega0, "size_ratio": i.size_ratio}
            for c, i in zip(cases, infos, strict=True)
        ],
        "command": sys.argv,
    }
    (out / "settings.json").write_text(_json_text(settings))
    kwargs = {"bounds": bounds, "xtol": xtol, "max_evaluations": max_evaluations}
    n_jobs = jobs if jobs is not None else min(len(cases), os.cpu_count() or 1)
    n_jobs = max(1, min(n_jobs, len(cases)))

    with open(out / "evaluations.csv", "w", newline="") as fh, _Display(cases, max_evaluations, progress) as show:
        writer = csv.writer(fh)
        writer.writerow(EVALUATION_COLUMNS)

        def record(ev: Evaluation) -> None:
            writer.writerow(
                (
                    ev.case,
                    f"{ev.K:.6g}",
                    "" if ev.nrmse is None else f"{ev.nrmse:.6g}",
                    ev.run_dir.relative_to(out).as_posix(),
                    f"{ev.wall_s:.2f}",
                    ev.error,
                )
            )
            fh.flush()
            show.evaluation(ev)

        results: dict[str, CaseResult] = {}
        if executor is not None:
            results = _run_remote(cases, out, kwargs, executor, record, show)
        elif n_jobs == 1:
            for c in cases:
                results[c.name] = calibrate_case(c, out / "runs" / c.name, on_evaluation=record, **kwargs)
                show.done(results[c.name])
        else:
            results = _run_parallel(cases, out, kwargs, n_jobs, record, show)

    ordered = [results[c.name] for c in cases]
    _write_calibration_csv(out / "calibration.csv", ordered, out)
    correlation, note = _correlation(ordered, fit_unconverged)
    if correlation is not None:
        used = [r for r in ordered if r.converged or (fit_unconverged and math.isfinite(r.K_best))]
        (out / "correlation.json").write_text(
            _json_text(
                {
                    "law": "K = a + b * omega0",
                    "a": correlation.a,
                    "b": correlation.b,
                    "r2": correlation.r2,
                    "cases": [
                        {
                            "case": r.case.name,
                            "omega0": r.omega0,
                            "K": r.K_best,
                            "converged": r.converged,
                            "coverage": r.coverage,
                            "warning": r.warning or None,
                        }
                        for r in used
                    ],
                    "paper": {"a": 2.4 - 7.9, "b": 7.9, "law": "K = 2.4 - 7.9 (1 - omega0)"},
                }
            )
        )
    (out / FITTED_FILE).write_text(fitted_toml(ordered, correlation), encoding="utf-8")
    _figures(out, ordered, correlation, fit_unconverged)
    return CalibrationResult(out, ordered, correlation, note, time.perf_counter() - start)


# -- the fitted values as a scene fragment ---------------------------------------------------
#: the calibration folder's scene fragment: the fitted values that ``fipyseg run --calibration`` applies
FITTED_FILE = "fitted.toml"


def fitted_toml(results: Sequence[CaseResult], correlation: Correlation | None) -> str:
    """The fitted values as TOML: per case its scene and ``set`` (key -> value), and the K(omega0) line."""
    import tomli_w

    data: dict[str, Any] = {
        "provenance": "written by fipyseg calibrate; fipyseg run SCENE --calibration DIR applies it",
        "cases": [
            {
                "case": r.case.name,
                "scene": r.case.scene,
                "omega0": r.omega0,
                "converged": r.converged,
                "set": {K_KEY: r.K_best},
            }
            for r in results
            if math.isfinite(r.K_best)
        ],
    }
    if correlation is not None:
        data["correlation"] = {"law": "K = a + b * omega0", "key": K_KEY, "a": correlation.a, "b": correlation.b}
    return tomli_w.dumps(data)


def calibration_assignments(folder: str | Path, scene: str, omega0: float) -> list[str]:
    """The ``key=value`` assignments a calibration folder gives ``scene`` (whose omega0 is ``omega0``).

    The fitted values of the case calibrated on ``scene`` (a preset name, or
    the same scene file), else K of the K(omega0) line at ``omega0``; a
    :class:`SceneError` naming ``--calibration`` when the folder has
    neither, or no readable ``fitted.toml``.
    """
    path = Path(folder) / FITTED_FILE
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SceneError(
            "--calibration", f"{str(folder)!r} holds no {FITTED_FILE} (a fipyseg calibrate folder)"
        ) from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise SceneError("--calibration", f"cannot read {str(path)!r}: {exc}") from None

    def same(other: str) -> bool:
        if other == scene:
            return True
        named = Path(other).suffix == ".toml" and Path(scene).is_file()
        return named and Path(other).resolve() == Path(scene).resolve()

    try:
        for case in data.get("cases", []):
            if same(str(case["scene"])):
                return [f"{key}={float(value)!r}" for key, value in case["set"].items()]
        line = data.get("correlation")
        if line is not None:
            return [f"{line['key']}={float(line['a']) + float(line['b']) * omega0!r}"]
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise SceneError("--calibration", f"{str(path)!r} is not a fitted.toml of fipyseg calibrate ({exc})") from None
    raise SceneError(
        "--calibration",
        f"{str(folder)!r} has no fit for {scene!r} and no K(omega0) line (calibrate two omega0 or more)",
    )


def _json_text(data: dict[str, Any]) -> str:
    """Valid JSON (no NaN or Infinity: non-finite numbers are written as null)."""
    from .output import json_text

    return json_text(data)


def _warn_short_runs(cases: Sequence[CalibrationCase], infos: Sequence[_CaseInfo]) -> None:
    """One line on standard error per case whose runs stop before the end of its reference curve."""
    for c, i in zip(cases, infos, strict=True):
        end = float(i.ref_x.max())
        if i.stop_fraction < end:
            sys.stderr.write(
                f"fipyseg: warning: case {c.name!r}: the runs stop at {i.stop_fraction:.1%} discharged "
                f"(discharge.stop_fraction), the reference goes to {end:.1%}; the points beyond the last sample "
                "are scored against its value (see the coverage and warning columns of calibration.csv)\n"
            )


def _run_parallel(
    cases: Sequence[CalibrationCase],
    out: Path,
    kwargs: dict[str, Any],
    n_jobs: int,
    record: Callable[[Evaluation], None],
    show: _Display,
) -> dict[str, CaseResult]:
    ctx = multiprocessing.get_context("spawn")
    events = ctx.Queue()
    results: dict[str, CaseResult] = {}

    def drain(timeout: float) -> None:
        try:
            record(events.get(timeout=timeout))
            while True:
                record(events.get_nowait())
        except queue.Empty:
            pass

    with (
        single_threaded_children(),
        ProcessPoolExecutor(n_jobs, mp_context=ctx, initializer=_init_worker, initargs=(events,)) as pool,
    ):
        pending: dict[Future, str] = {pool.submit(_worker, c, out / "runs" / c.name, kwargs): c.name for c in cases}
        try:
            while pending:
                done, _ = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                drain(0.0 if done else 0.05)
                for f in done:
                    name = pending.pop(f)
                    results[name] = f.result()
                    drain(0.0)
                    show.done(results[name])
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        drain(0.2)
    return results


def _run_remote(
    cases: Sequence[CalibrationCase],
    out: Path,
    kwargs: dict[str, Any],
    executor: Executor,
    record: Callable[[Evaluation], None],
    show: _Display,
) -> dict[str, CaseResult]:
    """The cases on ``executor``: each case's evaluations recorded once the case is back."""
    results: dict[str, CaseResult] = {}
    pending: dict[Future, str] = {
        executor.submit(calibrate_case, c, out / "runs" / c.name, **kwargs): c.name for c in cases
    }
    try:
        while pending:
            done, _ = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            for f in done:
                name = pending.pop(f)
                results[name] = f.result()
                for ev in results[name].evaluations:
                    record(ev)
                show.done(results[name])
    except BaseException:
        for f in pending:
            f.cancel()
        raise
    return results


def _write_calibration_csv(path: Path, results: Sequence[CaseResult], out: Path) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CALIBRATION_COLUMNS)
        for r in results:
            w.writerow(
                (
                    r.case.name,
                    r.case.scene,
                    str(r.case.reference),
                    f"{r.omega0:g}",
                    f"{r.size_ratio:.4g}",
                    f"{r.K_best:.6g}",
                    f"{r.nrmse_best:.6g}",
                    len(r.evaluations),
                    str(r.converged).lower(),
                    r.message,
                    "" if r.coverage is None else f"{r.coverage:.4g}",
                    r.warning,
                )
            )


def _correlation(results: Sequence[CaseResult], fit_unconverged: bool) -> tuple[Correlation | None, str]:
    used = [r for r in results if r.converged or (fit_unconverged and math.isfinite(r.K_best))]
    distinct = {r.omega0 for r in used}
    if len(distinct) < 2:
        which = "fitted" if fit_unconverged else "converged"
        return None, f"no K(omega0) line: {len(distinct)} distinct omega0 among the {which} cases (needs 2)"
    return fit_correlation([r.omega0 for r in used], [r.K_best for r in used]), ""


def _figures(out: Path, results: Sequence[CaseResult], corr: Correlation | None, fit_unconverged: bool) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from .analysis.curves import read_curve
    from .output import plot_outlet_curve

    figs = out / "figures"
    figs.mkdir(exist_ok=True)
    for r in results:
        best = r.best_run
        if best is None:
            continue
        x, y = outlet_curve(best)
        plot_outlet_curve(
            x,
            y,
            figs / f"{r.case.name}_fit.png",
            title=f"{r.case.name}: K = {r.K_best:.4g}, NRMSE {r.nrmse_best:.3g} %",
            references={r.case.reference.stem: read_curve(r.case.reference)},
        )
    found = [r for r in results if math.isfinite(r.K_best)]
    if not found:
        return
    fig, ax = plt.subplots(figsize=(6, 4))
    for conv, style, label in ((True, "o", "converged"), (False, "x", "not converged")):
        pts = [r for r in found if r.converged == conv]
        if pts:
            ax.plot([r.omega0 for r in pts], [r.K_best for r in pts], style, ms=7, label=label)
    w = np.linspace(0.0, max(0.6, max(r.omega0 for r in found) + 0.05), 50)
    if corr is not None:
        ax.plot(w, corr(w), "-", label=f"fit: K = {corr.a:.3g} + {corr.b:.3g} omega0 (r² = {corr.r2:.3f})")
    ax.plot(w, 2.4 - 7.9 * (1.0 - w), "--", color="0.5", label="paper: K = 2.4 - 7.9 (1 - omega0)")
    ax.set_xlabel("omega0 (-)")
    ax.set_ylabel("K (-)")
    ax.set_title("optimal constant K" + (" (all cases in the fit)" if fit_unconverged else ""))
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(figs / "K_vs_omega0.png", dpi=120)
    plt.close(fig)


def summary_lines(result: CalibrationResult) -> list[str]:
    """The printed summary of a calibration: a row per case, the line, where the results are."""
    lines = [f"{'case':<28} {'omega0':>6} {'K_best':>9} {'NRMSE %':>8} {'runs':>4}  converged"]
    for r in result.cases:
        lines.append(
            f"{r.case.name:<28} {r.omega0:>6g} {r.K_best:>9.4g} {r.nrmse_best:>8.3g} {len(r.evaluations):>4}  "
            f"{'yes' if r.converged else 'no'}" + (f"  ({r.message})" if r.message else "")
        )
    c = result.correlation
    if c is not None:
        lines.append(f"K(omega0) = {c.a:.4g} + {c.b:.4g} omega0, r^2 = {c.r2:.4f} ({len(c.K)} cases)")
    else:
        lines.append(result.correlation_note)
    o = result.out
    lines.append(f"{sum(len(r.evaluations) for r in result.cases)} runs in {result.wall_s:.1f} s")
    lines.append(
        f"results are in {o}: calibration.csv, evaluations.csv"
        + (", correlation.json" if c is not None else "")
        + ", figures/, runs/<case>/K_<K>/"
    )
    return lines
