"""Studies: many runs of scenes, executed in parallel, reused when already done.

A study is a list of named runs (:class:`RunSpec`: a scene source, ``--set``
assignments and a resolution). :func:`run_study` executes them into
``ROOT/<group>/<name>/`` with :func:`fipyseg.runner.run_scene` and returns
one :class:`RunOutcome` per run; what is done with the result folders
(a calibration, a convergence analysis) reads their files only.

- **Reuse.** A run whose folder already holds a finished result
  (``summary.json``) of the same resolved scene is not run again, so a study
  that was interrupted finishes with the runs that are missing. A run that
  was interrupted after writing a checkpoint (the staging folder beside its
  folder) is continued from it (:func:`fipyseg.runner.resume_scene`). The
  resolved scene is the scene with every default filled in (what
  ``scene.toml`` holds), ``time.t_end = "auto"`` standing for the end time it
  resolves to.
- **Failures** of one run are recorded (``status = "failed"`` and a one-line
  message) and do not stop the others.
- **Execution.** ``jobs = 1`` runs in this process; more runs in a local pool
  of worker processes (``spawn``), each single-threaded (``OMP_NUM_THREADS=1``
  and its BLAS cousins), the longest runs (most cells) first. Any
  :class:`concurrent.futures.Executor` can be given instead (``executor``):
  a Dask cluster's ``distributed.Client.get_executor()`` is one
  (:func:`scheduler_executor`, ``--scheduler ADDRESS`` on the study
  commands), with :class:`NoEvents` as the progress channel.
- **Progress.** One line per run (cells, steps done, share done, ETA): a rich
  display on a terminal, plain lines every few seconds otherwise, or none.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import os
import queue
import sys
import time
import tomllib
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Executor, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .errors import FipysegError, RunInterruptedError, RunStoppedError, SceneError

if TYPE_CHECKING:  # the run machinery loads when a study starts
    from .scene import Scene

__all__ = [
    "PROGRESS_MODES",
    "NoEvents",
    "add_study_options",
    "RunOutcome",
    "RunSpec",
    "check_names",
    "execute_run",
    "finished_result",
    "progress_mode",
    "resolved_scene",
    "run_folder",
    "run_labels",
    "run_study",
    "scheduler_executor",
    "validate_specs",
]

#: what the ``progress`` argument of :func:`run_study` accepts
PROGRESS_MODES = ("auto", "rich", "lines", "none")
#: wall time between two progress lines (mode ``"lines"``, s)
LINE_SECONDS = 5.0
_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


# -- data ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class RunSpec:
    """One run of a study.

    Attributes
    ----------
    name
        The run's folder name (``ROOT/<group>/<name>/``) and its label in the progress display.
    source
        Preset name or path of a TOML scene file.
    assignments
        ``key=value`` overrides, as ``--set``.
    resolution
        ``coarse``, ``default``, ``fine``, or None (the scene's recorded one, else default).
    group
        Sub-folder of the study's root that holds the run's folder (may contain ``/``).
    cost
        Relative cost, for the order in which a pool starts the runs (the
        costliest first); default: the cells expected of its mesh.
    """

    name: str
    source: str
    assignments: tuple[str, ...] = ()
    resolution: str | None = None
    group: str = "runs"
    cost: float | None = None


@dataclass
class RunOutcome:
    """What became of one run.

    Attributes
    ----------
    spec
        The run.
    folder
        Its result folder.
    status
        ``"done"`` (run now), ``"reused"`` (an earlier result of the same scene) or ``"failed"``.
    message
        One line: why it failed, or "".
    wall_s
        Wall time of the run that made the result (s): the earlier run's for a reused result
        (``summary.json``'s ``runtime_s``), the time spent for a failed one.
    summary
        The run's ``summary.json``; None if it failed, except for a run that stopped on a time step
        (its results up to the stop, ``status = "stopped"``).
    """

    spec: RunSpec
    folder: Path
    status: str
    message: str = ""
    wall_s: float = 0.0
    summary: dict[str, Any] | None = field(default=None, repr=False)

    @property
    def ok(self) -> bool:
        """True for a run with a result (done or reused)."""
        return self.status in ("done", "reused")


def run_folder(root: Path, spec: RunSpec) -> Path:
    """``root/<group>/<name>``: the result folder of ``spec``."""
    return Path(root) / spec.group / spec.name


def resolved_scene(scene: Scene) -> dict[str, Any]:
    """The resolved scene as ``scene.toml`` holds it (nested dicts, None values left out)."""
    from .scene import dump_toml

    return tomllib.loads(dump_toml(scene.data))


def _same_scene(expected: dict[str, Any], path: Path) -> bool:
    """True if the ``scene.toml`` at ``path`` is the resolved scene ``expected``."""
    try:
        stored = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return False
    time_table = expected.get("time", {})
    if time_table.get("t_end") == "auto" and isinstance(stored.get("time"), dict):
        stored["time"]["t_end"] = "auto"  # the run wrote the end time 'auto' resolved to
    return stored == expected


def finished_result(folder: Path, expected: dict[str, Any]) -> dict[str, Any] | None:
    """The summary of a finished run of the resolved scene ``expected`` in ``folder``, else None."""
    import json

    folder = Path(folder)
    if not (folder / "summary.json").is_file() or not _same_scene(expected, folder / "scene.toml"):
        return None
    try:
        summary = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    return summary if isinstance(summary, dict) else None


#: a study folder's record of the settings it was made with
STUDY_FILE = "study.json"


def check_study_folder(out: str | Path, kind: str, settings: dict[str, Any], overwrite: bool) -> tuple[Path, bool]:
    """The resolved folder of a study of ``kind`` and whether it holds this study already (to be continued).

    An empty or missing folder starts the study; a study of the same kind
    and ``settings`` is continued (its finished runs reused); anything else
    of fipyseg's is replaced only with ``overwrite``; a folder fipyseg did
    not write is refused (:func:`fipyseg.outdir.check_target`). Nothing is
    written.
    """
    import json

    from .outdir import check_target, is_fipyseg_folder, marker_kind, resolve_target

    target = resolve_target(out)
    if target.exists() and not target.is_dir():
        raise SceneError("--out", f"{str(out)!r} exists and is not a folder")
    if not target.is_dir() or not any(target.iterdir()):
        return target, False
    if not is_fipyseg_folder(target):
        check_target(target, True)  # raises: not written by fipyseg
    stored = None
    if marker_kind(target) == kind:
        try:
            stored = json.loads((target / STUDY_FILE).read_text(encoding="utf-8")).get("settings")
        except (OSError, ValueError, AttributeError):
            stored = None
    if stored == settings and not overwrite:
        return target, True
    if overwrite:
        return target, False
    if stored is None:
        what = f"another fipyseg result ({marker_kind(target) or 'unknown kind'})"
    else:
        diff = [f"{k} {stored.get(k)!r}" for k, v in settings.items() if stored.get(k) != v]
        what = f"a {kind} study of other settings (" + ", ".join(diff) + ")"
    raise SceneError("--out", f"{str(out)!r} holds {what}: use --overwrite to replace it, or another folder")


def start_study_folder(
    target: Path, kind: str, settings: dict[str, Any], continuing: bool, groups: Sequence[str]
) -> None:
    """Create (or keep, when ``continuing``) a study folder checked by :func:`check_study_folder`.

    A folder that is not continued is emptied first (it was checked to be
    empty, or fipyseg's own result given ``--overwrite``), then marked as
    ``kind`` with ``settings`` recorded in :data:`STUDY_FILE`; ``groups``
    are the subfolders of its runs.
    """
    import json
    import shutil

    from .outdir import write_marker, write_text_atomic

    try:
        if not continuing and target.exists():
            shutil.rmtree(target)
        for group in groups:
            (target / group).mkdir(parents=True, exist_ok=True)
        if not continuing:
            write_marker(target, kind)
            write_text_atomic(target / STUDY_FILE, json.dumps({"settings": settings}, indent=2) + "\n")
    except OSError as exc:
        raise SceneError("--out", f"cannot create {str(target)!r}: {exc.strerror or exc}") from None


def earlier_outcome(spec: RunSpec, folder: Path, expected: dict[str, Any]) -> RunOutcome | None:
    """The outcome of an earlier run of ``expected`` in ``folder`` (reused, or failed where it stopped), else None."""
    summary = finished_result(folder, expected)
    if summary is None:
        return None
    wall = float(summary.get("runtime_s", 0.0))
    if summary.get("status") == "stopped":  # the same scene would stop at the same step again
        message = str(summary.get("stop_message") or "stopped").splitlines()[0]
        return RunOutcome(spec, folder, "failed", message, wall, summary)
    return RunOutcome(spec, folder, "reused", wall_s=wall, summary=summary)


def validate_specs(specs: Sequence[RunSpec]) -> list[Scene]:
    """Load (validate) the scene of every run before anything is written; names must be distinct per group.

    Raises
    ------
    SceneError
        From the scene's validation, naming the field, or for two runs of one folder.
    """
    from .scene import load_scene

    check_names(specs)
    return [load_scene(spec.source, list(spec.assignments), spec.resolution) for spec in specs]


def check_names(specs: Sequence[RunSpec]) -> None:
    """Every run has a folder of its own inside the study: :class:`SceneError` otherwise."""
    seen: set[tuple[str, str]] = set()
    for spec in specs:
        if not spec.name or spec.name in (".", "..") or "/" in spec.name or "\\" in spec.name:
            raise SceneError("study", f"a run name must be a plain folder name, got {spec.name!r}")
        group = Path(spec.group)
        if group.is_absolute() or ".." in group.parts:
            raise SceneError("study", f"a run's group must be a folder inside the study, got {spec.group!r}")
        key = (group.as_posix(), spec.name)
        if key in seen:
            raise SceneError("study", f"two runs are named {spec.group}/{spec.name}")
        seen.add(key)


# -- progress ------------------------------------------------------------------------------
def run_labels(specs: Sequence[RunSpec]) -> dict[RunSpec, str]:
    """The runs' names in the progress display: the name, or ``group/name`` if two groups share a name."""
    names = [s.name for s in specs]
    unique = len(set(names)) == len(names)
    return {s: s.name if unique else f"{s.group}/{s.name}" for s in specs}


def progress_mode(progress: bool, stream: Any = None) -> str:
    """``"rich"`` on a terminal, ``"lines"`` otherwise, ``"none"`` without ``progress``."""
    if not progress:
        return "none"
    stream = stream if stream is not None else sys.stderr
    return "rich" if bool(getattr(stream, "isatty", lambda: False)()) else "lines"


def _hms(seconds: float) -> str:
    if not math.isfinite(seconds) or seconds < 0:
        return "--"
    s = round(seconds)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


@dataclass
class _RunState:
    status: str = "waiting"
    cells: int | None = None
    step: int = 0
    done: float = 0.0
    started: float | None = None
    done_at_start: float = 0.0
    wall_s: float = 0.0

    def eta(self, now: float) -> str:
        if self.started is None:
            return "--"
        gained = self.done - self.done_at_start
        elapsed = now - self.started
        return _hms(elapsed * (1.0 - self.done) / gained) if gained > 0 and elapsed > 0 else "--"


class _Display:
    """One line per run: rich on a terminal, plain lines on standard error every few seconds, or nothing."""

    def __init__(self, specs: Sequence[RunSpec], mode: str, stream: Any = None) -> None:
        self.mode = mode
        self.stream = stream if stream is not None else sys.stderr
        self.labels = run_labels(specs)
        self.states = {self.labels[s]: _RunState() for s in specs}
        self._order = [self.labels[s] for s in specs]
        self._progress: Any = None
        self._tasks: dict[str, Any] = {}
        self._last_lines = time.monotonic()

    def __enter__(self) -> _Display:
        if self.mode == "rich":
            from rich.console import Console
            from rich.progress import BarColumn, Progress, TextColumn

            self._progress = Progress(
                TextColumn("{task.fields[name]}"),
                BarColumn(),
                TextColumn("{task.fields[info]}"),
                console=Console(file=self.stream),
            )
            self._progress.start()
            for name in self._order:
                self._tasks[name] = self._progress.add_task(name, total=1.0, name=name, info="waiting")
        return self

    def _info(self, name: str, now: float) -> str:
        st = self.states[name]
        cells = f"{st.cells} cells" if st.cells is not None else "cells: --"
        if st.status == "running":
            return f"{cells}, step {st.step}, {st.done:.0%} done, ETA {st.eta(now)}"
        if st.status in ("done", "reused"):
            return f"{cells}, {st.step} steps, {st.status} ({st.wall_s:.1f} s)"
        return st.status

    def _show(self, name: str) -> None:
        if self._progress is not None:
            st = self.states[name]
            self._progress.update(self._tasks[name], completed=st.done, info=self._info(name, time.monotonic()))

    def _line(self, text: str) -> None:
        self.stream.write(text + "\n")
        self.stream.flush()

    def event(self, name: str, kind: str, data: dict[str, Any]) -> None:
        """A report of a running run (:class:`~fipyseg.observers.progress.StudyProgressObserver`)."""
        st = self.states.get(name)
        if st is None:
            return
        now = time.monotonic()
        if kind == "start":
            st.status, st.cells, st.started = "running", data.get("cells"), now
            st.done_at_start = st.done = float(data.get("done", 0.0))
        st.step = int(data.get("step", st.step))
        st.done = float(data.get("done", st.done))
        self._show(name)
        self.tick()

    def finished(self, outcome: RunOutcome) -> None:
        """A run has ended (done, reused or failed)."""
        name = self.labels[outcome.spec]
        st = self.states[name]
        st.status = outcome.status if outcome.ok else f"failed: {outcome.message}"
        st.wall_s = outcome.wall_s
        if outcome.summary is not None:
            st.cells = outcome.summary.get("cells", st.cells)
            st.step = outcome.summary.get("steps", st.step)
            st.done = 1.0
        self._show(name)
        if self.mode == "lines":
            self._line(f"{name}: {self._info(name, time.monotonic())}")

    def tick(self) -> None:
        """Plain lines: one per running run every :data:`LINE_SECONDS`."""
        if self.mode != "lines":
            return
        now = time.monotonic()
        if now - self._last_lines < LINE_SECONDS:
            return
        self._last_lines = now
        for name in self._order:
            if self.states[name].status == "running":
                self._line(f"{name}: {self._info(name, now)}")

    def __exit__(self, *exc: object) -> None:
        if self._progress is not None:
            self._progress.stop()


class _DirectEvents:
    """The events channel of runs made in this process: straight to the display."""

    def __init__(self, display: _Display) -> None:
        self.display = display

    def put(self, item: tuple[str, str, dict[str, Any]]) -> None:
        self.display.event(*item)


# -- one run -------------------------------------------------------------------------------
def _one_line(exc: BaseException) -> str:
    text = str(exc).strip()
    first = text.splitlines()[0] if text else ""
    if isinstance(exc, FipysegError | ArithmeticError):
        return first or type(exc).__name__
    return f"{type(exc).__name__}: {first}" if first else type(exc).__name__


def execute_run(
    spec: RunSpec, folder: Path, expected: dict[str, Any], events: Any = None, label: str | None = None
) -> RunOutcome:
    """Make the result of ``spec`` in ``folder`` (reuse, continue or run it); never raises for a failed run.

    ``expected`` is its resolved scene (:func:`resolved_scene`); ``events``
    a queue for :class:`~fipyseg.observers.progress.StudyProgressObserver`'s reports (under ``label``,
    default the run's name), or None. A keyboard interrupt is passed on
    (after the run has kept its checkpoint).
    """
    from .build import build_segregation
    from .observers import StudyProgressObserver
    from .outdir import staging_dir
    from .runner import CHECKPOINT, resolve_t_end, resume_scene, run_scene
    from .scene import load_scene

    start = time.perf_counter()
    folder = Path(folder)
    earlier = earlier_outcome(spec, folder, expected)
    if earlier is not None:
        return earlier
    try:
        scene = load_scene(spec.source, list(spec.assignments), spec.resolution)
        stop = scene.data.get("discharge", {}).get("stop_fraction")
        t_end = resolve_t_end(scene, build_segregation(scene))
        observer = StudyProgressObserver(label or spec.name, events, t_end, stop)
        folder.parent.mkdir(parents=True, exist_ok=True)
        stage = staging_dir(folder)
        if (stage / CHECKPOINT).is_file() and _same_scene(expected, stage / "scene.toml"):
            summary = resume_scene(folder, observers=[observer])
        else:  # an earlier result of another scene, or a checkpoint of one, is replaced
            summary = run_scene(scene, folder, overwrite=True, observers=[observer])
    except RunInterruptedError as exc:
        if exc.exit_code == 130:  # Ctrl-C: the checkpoint is kept, and the whole study stops
            raise KeyboardInterrupt(str(exc)) from exc
        return RunOutcome(spec, folder, "failed", _one_line(exc), time.perf_counter() - start)
    except RunStoppedError as exc:  # its results up to the stop are in the folder, marked stopped
        stopped = finished_result(folder, expected)
        return RunOutcome(spec, folder, "failed", _one_line(exc), time.perf_counter() - start, stopped)
    except Exception as exc:  # one run's failure is recorded, the study goes on
        return RunOutcome(spec, folder, "failed", _one_line(exc), time.perf_counter() - start)
    return RunOutcome(spec, folder, "done", wall_s=float(summary.get("runtime_s", 0.0)), summary=summary)


def _init_worker() -> None:
    for name in _THREAD_VARIABLES:
        os.environ[name] = "1"
    os.environ.setdefault("MPLBACKEND", "Agg")


@contextlib.contextmanager
def single_threaded_children() -> Iterator[None]:
    """OMP_NUM_THREADS=1 (and its BLAS cousins) in the environment that worker processes start with."""
    saved = {n: os.environ.get(n) for n in _THREAD_VARIABLES}
    os.environ.update({n: "1" for n in _THREAD_VARIABLES})
    try:
        yield
    finally:
        for n, v in saved.items():
            if v is None:
                os.environ.pop(n, None)
            else:
                os.environ[n] = v


# -- where the runs run ---------------------------------------------------------------------
class NoEvents:
    """A progress channel that drops every report, for workers that cannot reach this process's queues.

    On a Dask cluster the display then follows the runs as they finish
    (cells, status and wall time), not step by step.
    """

    def put(self, item: Any) -> None:
        """Drop ``item``."""

    def get(self, timeout: float | None = None) -> Any:
        raise queue.Empty

    def get_nowait(self) -> Any:
        raise queue.Empty


def add_study_options(parser: Any, *, runs: str, resolution: str, every: str, overwrite: str) -> None:
    """Add the options every study command shares: --resolution, --set, --jobs, --scheduler, --no-progress, --overwrite.

    ``runs`` names what runs at once ("levels", "runs"), ``resolution`` and
    ``every`` complete the help of --resolution and --set, ``overwrite`` is
    the help of --overwrite.
    """
    parser.add_argument(
        "--resolution",
        default=None,
        choices=("coarse", "default", "fine"),
        help=f"{resolution} (default 'default', or the scene.resolution a scene file records)",
    )
    parser.add_argument(
        "--set",
        dest="assignments",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help=f"override a scene value {every}, e.g. discharge.stop_fraction=0.5",
    )
    parser.add_argument(
        "--jobs", type=int, metavar="N", help=f"how many {runs} run at once (default: min({runs}, CPU count))"
    )
    add_scheduler_option(parser)
    parser.add_argument("--no-progress", action="store_true", help="no progress display")
    parser.add_argument("--overwrite", action="store_true", help=overwrite)


def add_scheduler_option(parser: Any) -> None:
    """Add ``--scheduler ADDRESS`` to a study command's parser."""
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run the runs on the Dask scheduler at ADDRESS (e.g. tcp://host:8786) instead of a local pool; "
        "its workers must import fipyseg and see DIR",
    )


@contextlib.contextmanager
def scheduler_executor(address: str | None) -> Iterator[tuple[Executor | None, Any]]:
    """``(executor, events)`` for :func:`run_study`: a Dask client's executor at ``address``, or ``(None, None)``.

    Raises :class:`SceneError` naming ``--scheduler`` when ``dask.distributed``
    is not installed or the scheduler cannot be reached.
    """
    if not address:
        yield None, None
        return
    try:
        from distributed import Client
    except ImportError:
        raise SceneError("--scheduler", "needs dask.distributed: pip install 'fipyseg[dask]'") from None
    try:
        client = Client(address, timeout="5s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise SceneError("--scheduler", f"cannot reach {address!r}: {_one_line(exc)}") from None
    try:
        yield client.get_executor(), NoEvents()
    finally:
        client.close()


# -- a study -------------------------------------------------------------------------------
def run_study(
    specs: Sequence[RunSpec],
    root: str | Path,
    *,
    jobs: int = 1,
    progress: str = "none",
    executor: Executor | None = None,
    events: Any = None,
    scenes: Sequence[Scene] | None = None,
    stream: Any = None,
    on_outcome: Callable[[RunOutcome], None] | None = None,
) -> list[RunOutcome]:
    """Execute the runs of a study into ``root/<group>/<name>/``; one outcome per run, in the order of ``specs``.

    Parameters
    ----------
    specs
        The runs.
    root
        The study's folder (checked and created by the caller).
    jobs
        Worker processes of the local pool; 1 runs in this process. Ignored with ``executor``.
    progress
        ``"auto"`` (rich on a terminal, else lines), ``"rich"``, ``"lines"`` or ``"none"``.
    executor
        Where to run instead of a local pool: any :class:`concurrent.futures.Executor`
        whose workers can import fipyseg and reach ``root``.
    events
        With ``executor``: a queue (``put``, ``get(timeout=...)``) its workers can
        reach, for the progress reports; default a :class:`multiprocessing.Manager` queue.
    scenes
        The validated scenes of ``specs`` (:func:`validate_specs`), if already loaded.
    stream
        Where progress goes (default standard error).
    on_outcome
        Called with each outcome as it arrives.

    Raises
    ------
    SceneError
        For an invalid scene or setting, before anything runs.
    """
    if progress not in PROGRESS_MODES:
        raise SceneError("progress", f"must be one of {', '.join(PROGRESS_MODES)}, got {progress!r}")
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise SceneError("--jobs", f"must be a positive integer, got {jobs!r}")
    mode = progress_mode(True, stream) if progress == "auto" else progress
    root = Path(root)
    check_names(specs)
    scenes = list(scenes) if scenes is not None else validate_specs(specs)
    if len(scenes) != len(specs):
        raise SceneError("study", f"{len(specs)} runs but {len(scenes)} scenes")
    expected = [resolved_scene(s) for s in scenes]
    outcomes: dict[str, RunOutcome] = {}
    with _Display(specs, mode, stream) as display:

        def record(outcome: RunOutcome) -> None:
            outcomes[f"{outcome.spec.group}/{outcome.spec.name}"] = outcome
            display.finished(outcome)
            if on_outcome is not None:
                on_outcome(outcome)

        todo, sizes = [], {}
        for spec, scene, scene_data in zip(specs, scenes, expected, strict=True):
            folder = run_folder(root, spec)
            earlier = earlier_outcome(spec, folder, scene_data)
            if earlier is not None:  # no process for what is done
                record(earlier)
            else:
                todo.append((spec, folder, scene_data))
                sizes[spec] = spec.cost if spec.cost is not None else _size(scene)
        # the costliest first: in a pool, the longest runs start first
        todo.sort(key=lambda item: -sizes[item[0]])
        if todo and executor is None and jobs == 1:
            channel = _DirectEvents(display)
            for spec, folder, scene_data in todo:
                record(execute_run(spec, folder, scene_data, channel, display.labels[spec]))
        elif todo:
            _run_pool(todo, jobs, executor, events, display, record)
    return [outcomes[f"{s.group}/{s.name}"] for s in specs]


def _size(scene: Scene) -> float:
    """A rough measure of a run's cost for ordering the runs: its expected cells."""
    from .geometry.builder import estimate_cells

    try:
        return float(estimate_cells(scene.geometry))
    except Exception:  # ordering only: a geometry the estimate does not know keeps its place
        return 0.0


def _run_pool(
    todo: list[tuple[RunSpec, Path, dict[str, Any]]],
    jobs: int,
    executor: Executor | None,
    events: Any,
    display: _Display,
    record: Callable[[RunOutcome], None],
) -> None:
    ctx = multiprocessing.get_context("spawn")
    with contextlib.ExitStack() as stack:
        if events is None:
            events = stack.enter_context(ctx.Manager()).Queue()
        if executor is None:
            stack.enter_context(single_threaded_children())
            executor = stack.enter_context(
                ProcessPoolExecutor(min(jobs, len(todo)), mp_context=ctx, initializer=_init_worker)
            )

        def drain(timeout: float) -> None:
            try:
                display.event(*events.get(timeout=timeout))
                while True:
                    display.event(*events.get_nowait())
            except (queue.Empty, EOFError, OSError):
                pass
            display.tick()

        pending: dict[Future, tuple[RunSpec, Path]] = {
            executor.submit(execute_run, spec, folder, data, events, display.labels[spec]): (spec, folder)
            for spec, folder, data in todo
        }
        try:
            while pending:
                done, _ = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                drain(0.0 if done else 0.05)
                for future in done:
                    spec, folder = pending.pop(future)
                    try:
                        outcome = future.result()
                    except BrokenProcessPool:
                        outcome = RunOutcome(spec, folder, "failed", "its worker process died (out of memory?)")
                    except Exception as exc:  # the executor could not run it
                        outcome = RunOutcome(spec, folder, "failed", _one_line(exc))
                    drain(0.0)
                    record(outcome)
        except BaseException:
            try:
                executor.shutdown(wait=False, cancel_futures=True)
            except TypeError:  # an executor without cancel_futures (Dask's)
                for future in pending:
                    future.cancel()
                executor.shutdown(wait=False)
            raise
        drain(0.1)
