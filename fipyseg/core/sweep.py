"""The SweepManager: the one place that knows the coupling order and owns time."""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
import zipfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import SceneError, TimeStepError
from .fields import FieldRegistry
from .serial_values import fast_set_values
from .submodel import Submodel

if TYPE_CHECKING:
    from .observers import Observer


def dependency_order(submodels: Sequence[Submodel], staged: bool = False) -> list[Submodel]:
    """Order ``submodels`` so that every provider comes before its consumers.

    Requirements listed in a submodel's ``lagged`` do not constrain the
    order (they are read from the previous sweep). Ties keep the given order.
    With ``staged``, submodels are sorted by their :attr:`~Submodel.stage`
    first, and a requirement provided by a later stage does not constrain
    the order either (it is read from the previous step).

    Raises
    ------
    SceneError
        A required field that no submodel provides, or a dependency cycle.
    """
    provider: dict[str, Submodel] = {}
    for sm in submodels:
        for name in sm.provides:
            if name in provider:
                raise SceneError(
                    "submodels", f"field {name!r} is provided by both {provider[name].name!r} and {sm.name!r}"
                )
            provider[name] = sm
    for sm in submodels:
        for name in sm.requires:
            if name not in provider:
                raise SceneError(
                    "submodels", f"{sm.name!r} needs the field {name!r}, which no listed submodel provides"
                )
    ordered: list[Submodel] = []
    remaining = sorted(submodels, key=lambda sm: sm.stage) if staged else list(submodels)
    while remaining:
        for sm in remaining:
            needs = {provider[n] for n in sm.requires if n not in sm.lagged} - {sm}
            if staged:
                needs = {dep for dep in needs if dep.stage <= sm.stage}
            if all(dep in ordered for dep in needs):
                ordered.append(sm)
                remaining.remove(sm)
                break
        else:
            names = ", ".join(repr(sm.name) for sm in remaining)
            raise SceneError("submodels", f"dependency cycle among {names}; declare one requirement as lagged")
    return ordered


#: version of the checkpoint layout written by :meth:`SweepManager.checkpoint`
CHECKPOINT_FORMAT = 2
#: prefix of the :meth:`Submodel.solver_state` arrays in a checkpoint (``solver:NAME/KEY``)
SOLVER_PREFIX = "solver:"
#: entries of a checkpoint's ``meta`` record
CHECKPOINT_META_KEYS = (
    "format",
    "t",
    "dt",
    "step",
    "since_flow",
    "stats",
    "observers",
    "submodels",
    "mesh",
    "identity",
)


def mesh_fingerprint(mesh: Any) -> dict[str, Any]:
    """``{"cells": n, "sha256": hex}``: the cell count and a hash of the cell centres (m) of ``mesh``.

    ``mesh`` is a :class:`fipyseg.geometry.SiloMesh` (or anything with the
    FiPy mesh as ``.mesh``); without one the count is 0 and the hash empty.
    """
    fipy_mesh = getattr(mesh, "mesh", None)
    if fipy_mesh is None:
        return {"cells": 0, "sha256": ""}
    centres = np.ascontiguousarray(np.asarray(fipy_mesh.cellCenters.value, dtype=np.float64))
    return {"cells": int(fipy_mesh.numberOfCells), "sha256": hashlib.sha256(centres.tobytes()).hexdigest()}


def _unreadable(path: Path, why: str) -> SceneError:
    return SceneError("--resume", f"{str(path)!r} is not a readable checkpoint ({why}); it is kept as it is")


def read_checkpoint(path: Path, arrays: bool = True) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The ``meta`` record and (with ``arrays``) the arrays of a checkpoint, read into memory.

    Raises
    ------
    SceneError
        (``--resume``) the file is missing, empty, truncated, not an ``.npz``
        archive, or holds no checkpoint record of this layout
        (:data:`CHECKPOINT_FORMAT`).
    """
    path = Path(path)
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, EOFError, ValueError, zipfile.BadZipFile) as exc:
        raise _unreadable(path, str(exc) or type(exc).__name__) from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise _unreadable(path, "not an .npz archive")
    try:
        with data:
            if "meta" not in data.files:
                raise _unreadable(path, "no checkpoint record")
            record = data["meta"]
            if record.dtype != np.uint8 or record.ndim != 1:
                raise _unreadable(path, f"a record of {record.dtype}, not of bytes")
            meta = json.loads(record.tobytes().decode("utf-8"))
            values = {k: np.array(data[k]) for k in data.files if k != "meta"} if arrays else {}
    except SceneError:
        raise
    except Exception as exc:  # a damaged archive fails in many ways (zlib, zipfile, json, npy headers)
        raise _unreadable(path, f"{type(exc).__name__}: {exc}") from None
    if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_FORMAT:
        raise _unreadable(path, f"not a checkpoint of layout {CHECKPOINT_FORMAT}")
    missing = [k for k in CHECKPOINT_META_KEYS if k not in meta]
    if missing:
        raise _unreadable(path, f"its record lacks {', '.join(missing)}")
    return meta, values


#: sweeps per step above which an adaptive dt shrinks (below half of it, dt grows)
DEFAULT_TARGET_SWEEPS = 8


@dataclass
class TimeControl:
    """How the SweepManager chooses time steps.

    Parameters
    ----------
    dt
        First (or, when not adaptive, every) time step (s).
    dt_min, dt_max
        Bounds of an adaptive step (s).
    cfl
        Target CFL number: dt <= cfl * cell size / max speed.
    adaptive
        Adapt dt to the CFL number and to the sweep count; otherwise every
        step is ``dt`` and a failing step stops the run.
    max_sweeps
        Sweeps allowed per step before the step counts as not converged.
    target_sweeps
        Sweep count above which dt shrinks (below half of it, dt grows).
    growth
        Largest factor by which dt may grow from one step to the next.
    coupling
        ``"monolithic"``: every sweep visits all submodels, until all have
        converged. ``"staged"``: the submodels of each :attr:`Submodel.stage`
        are swept to convergence in turn (the flow first, then what it
        carries); a later stage's fields reach an earlier one one step late.
        ``max_sweeps`` and ``target_sweeps`` then apply to each stage.
    flow_every
        Staged coupling only: sweep the first stage (the flow) every this
        many steps and keep it frozen in between (a quasi-steady flow that
        changes slowly compared with the transport; 1: every step). When it
        is swept, its step is the time since its last sweep.
    flow_interval
        Staged coupling only, optional (s): instead of every ``flow_every``
        steps, sweep the flow at the first step and then at every step that
        brings the time since its last sweep to at least ``flow_interval``
        (a schedule in simulated time, the same whatever sets the step).
    flow_sweeps
        Staged coupling only, optional: at most this many sweeps of the first
        stage per update, and an update that has not converged by then is
        accepted (counted in :attr:`RunStats.unconverged_flow_updates`, with
        the worst residual over tolerance after the first step, whose update
        starts the flow from rest): the quasi-steady flow then relaxes towards
        consistency over successive updates (pseudo-transient continuation)
        instead of failing the step. None: the first stage must converge.
    """

    dt: float
    dt_min: float = 1e-9
    dt_max: float = math.inf
    cfl: float = 0.5
    adaptive: bool = True
    max_sweeps: int = 40
    target_sweeps: int = DEFAULT_TARGET_SWEEPS
    growth: float = 1.5
    coupling: str = "monolithic"
    flow_every: int = 1
    flow_sweeps: int | None = None
    flow_interval: float | None = None

    def __post_init__(self) -> None:
        if self.coupling not in ("monolithic", "staged"):
            raise SceneError("time.coupling", f"must be 'monolithic' or 'staged', not {self.coupling!r}")


@dataclass
class RunStats:
    """Counters of a run."""

    steps: int = 0
    rejected_steps: int = 0
    sweeps: int = 0
    max_sweeps_in_step: int = 0
    dt_min_used: float = math.inf
    dt_max_used: float = 0.0
    flow_updates: int = 0
    unconverged_flow_updates: int = 0
    #: largest residual over tolerance among the unconverged flow updates after the first step (-)
    worst_flow_residual_ratio: float = 0.0
    worst_flow_residual_submodel: str = ""  #: the submodel of that residual
    max_cfl: float = 0.0
    wall_time_s: float = 0.0
    history: list[tuple[float, float, int]] = field(default_factory=list)  # (t, dt, sweeps)


class SweepManager:
    """Couple the given submodels, in dependency order, and march them in time.

    Parameters
    ----------
    mesh
        The :class:`fipyseg.geometry.SiloMesh` of the scene.
    submodels
        The submodels the scene lists, and only those.
    time_control
        Step-size policy, see :class:`TimeControl`.
    observers
        Output, progress and conservation checks; they never change physics.
    context
        Scene-wide data passed to :meth:`Submodel.setup`.
    """

    def __init__(
        self,
        mesh: Any,
        submodels: Sequence[Submodel],
        time_control: TimeControl,
        observers: Iterable[Observer] = (),
        context: dict[str, Any] | None = None,
    ) -> None:
        self.mesh = mesh
        self.submodels = dependency_order(submodels, staged=time_control.coupling == "staged")
        self.time = time_control
        self.observers = list(observers)
        self.fields = FieldRegistry(mesh)
        self.context = dict(context or {})
        for sm in self.submodels:
            sm.setup(mesh, self.fields, self.context)
        for sm in self.submodels:
            sm.link()
        self.t = 0.0
        self.dt = time_control.dt
        self.step = 0
        self.stats = RunStats()
        self.last_residuals: dict[str, float] = {}
        self._run_start: float | None = None
        #: why the run stopped before its end time (set by :meth:`request_stop`), else None
        self.stop_reason: str | None = None
        #: simulated time (s) since the flow stage was last swept (``flow_every`` > 1 or ``flow_interval``)
        self.since_flow = 0.0
        self._flow_swept = True
        #: what a checkpoint must match to be restored (e.g. ``{"scene": sha256 of scene.toml}``);
        #: the mesh's :func:`mesh_fingerprint` is always checked
        self.identity: dict[str, str] = {}
        #: the :class:`TimeStepError` that stopped :meth:`run` (after its observers closed their outputs)
        self.failure: TimeStepError | None = None

    def request_stop(self, reason: str) -> None:
        """Ask :meth:`run` to return after the current step (e.g. a silo has emptied)."""
        self.stop_reason = reason

    def submodel(self, name: str) -> Submodel:
        """The submodel registered as ``name`` in this run."""
        for sm in self.submodels:
            if sm.name == name:
                return sm
        raise KeyError(name)

    def cfl_rate(self) -> float:
        """max over submodels of max ``|speed|`` / cell size (1/s)."""
        return max((sm.max_speed_per_size() for sm in self.submodels), default=0.0)

    # -- one step ---------------------------------------------------------------------
    def stages(self) -> list[list[Submodel]]:
        """The groups swept to convergence together: one group, or one per stage when staged."""
        if self.time.coupling != "staged":
            return [list(self.submodels)]
        groups: dict[int, list[Submodel]] = {}
        for sm in self.submodels:
            groups.setdefault(sm.stage, []).append(sm)
        return [groups[k] for k in sorted(groups)]

    def _sweep_group(self, group: list[Submodel], dt: float, limit: int | None = None) -> tuple[bool, int, str]:
        converged = False
        sweeps = 0
        residuals: dict[str, float] = {}
        # a linear submodel fed only from outside the group (or by other such submodels) gives
        # the same answer at every sweep: it is swept once
        varying = {f for sm in group if sm.nonlinear for f in sm.provides}
        again: list[Submodel] = []
        while True:
            again = [sm for sm in group if sm.nonlinear or varying.intersection(sm.requires)]
            grown = varying.union(*(sm.provides for sm in again))
            if grown == varying:
                break
            varying = grown
        while sweeps < (limit or self.time.max_sweeps):
            sweeps += 1
            members = group if sweeps == 1 else again
            residuals.update({sm.name: sm.sweep(dt) for sm in members})
            if any(not np.isfinite(r) for r in residuals.values()):
                break
            if all(residuals[sm.name] <= sm.tolerance for sm in group if sm.nonlinear):
                converged = True
                break
        self.last_residuals.update(residuals)
        self.stats.sweeps += sweeps
        if limit is not None:
            self.stats.flow_updates += 1
        if converged:
            return True, sweeps, ""
        # the submodel furthest above its tolerance (or not finite) is the one to blame
        excess = {
            sm.name: residuals[sm.name] / sm.tolerance if np.isfinite(residuals[sm.name]) else math.inf
            for sm in group
            if sm.nonlinear or not np.isfinite(residuals[sm.name])
        }
        worst = max(excess, key=lambda k: excess[k])
        if limit is not None and math.isfinite(excess[worst]):
            # a flow update that may stay unconverged: continued at the next update
            self.stats.unconverged_flow_updates += 1
            st = self.stats
            # the first step's update starts the flow from rest: a change of 100 %
            if st.steps > 0 and excess[worst] > st.worst_flow_residual_ratio:
                st.worst_flow_residual_ratio, st.worst_flow_residual_submodel = excess[worst], worst
            return True, sweeps, ""
        return False, sweeps, f"{worst!r} did not converge in {sweeps} sweeps (residual {residuals[worst]:.3g})"

    def _try_step(self, dt: float) -> tuple[bool, int, str]:
        for sm in self.submodels:
            sm.begin_step(self.t, dt)
        self.last_residuals = {}
        most = 0
        groups = self.stages()
        if self.time.flow_interval is not None:
            due = self.step == 0 or self.since_flow + dt >= self.time.flow_interval * (1.0 - 1e-9)
        else:
            due = self.step % max(1, self.time.flow_every) == 0
        frozen = len(groups) > 1 and not due
        self._flow_swept = not frozen
        for k, group in enumerate(groups):
            if k == 0 and frozen:
                continue
            # a flow frozen since its last sweep catches up over the whole interval
            if k == 0 and len(groups) > 1:
                ok, sweeps, why = self._sweep_group(group, dt + self.since_flow, self.time.flow_sweeps)
                if self.time.flow_sweeps is None:  # a capped flow update does not steer dt
                    most = max(most, sweeps)
            else:
                ok, sweeps, why = self._sweep_group(group, dt)
                most = max(most, sweeps)
            if not ok:
                return False, most, why
        for sm in self.submodels:
            msg = sm.check()
            if msg:
                return False, most, f"{sm.name!r}: {msg}"
        return True, most, ""

    def advance_one(self, dt: float) -> float:
        """Take one accepted step of at most ``dt`` (s); return the dt used.

        A step that fails is rolled back and retried with half the step when
        adaptive; otherwise (or below ``dt_min``) :class:`TimeStepError` is raised.
        FiPy's ``setValue`` takes the serial fast path during the step
        (:mod:`fipyseg.core.serial_values`).
        """
        with fast_set_values():
            return self._advance_one(dt)

    def _advance_one(self, dt: float) -> float:
        while True:
            ok, sweeps, why = self._try_step(dt)
            if ok:
                break
            for sm in self.submodels:
                sm.rollback()
            self.stats.rejected_steps += 1
            if not self.time.adaptive:
                raise TimeStepError(
                    f"step {self.step + 1} at t = {self.t:.6g} s with fixed dt = {dt:.3g} s failed: {why} "
                    "(fixed steps: lower time.dt, or set time.adaptive = true)"
                )
            dt *= 0.5
            if dt < self.time.dt_min:
                raise TimeStepError(
                    f"time step fell below dt_min = {self.time.dt_min:.3g} s at t = {self.t:.6g} s: {why} "
                    "(lower time.dt_min, or raise time.max_sweeps)"
                )
        cfl = dt * self.cfl_rate()
        for sm in self.submodels:
            sm.advance(dt)
        self.since_flow = 0.0 if self._flow_swept else self.since_flow + dt
        self.t += dt
        self.step += 1
        st = self.stats
        st.steps += 1
        st.max_sweeps_in_step = max(st.max_sweeps_in_step, sweeps)
        st.dt_min_used = min(st.dt_min_used, dt)
        st.dt_max_used = max(st.dt_max_used, dt)
        st.max_cfl = max(st.max_cfl, cfl)
        st.history.append((self.t, dt, sweeps))
        self.dt = self._next_dt(dt, sweeps)
        return dt

    def _next_dt(self, dt: float, sweeps: int) -> float:
        tc = self.time
        if not tc.adaptive:
            return tc.dt
        new = dt
        if sweeps > tc.target_sweeps:
            new *= 0.7
        elif sweeps <= max(1, tc.target_sweeps // 2):
            new *= tc.growth
        rate = self.cfl_rate()
        if rate > 0:
            new = min(new, tc.cfl / rate)
        return float(min(max(new, tc.dt_min), tc.dt_max, dt * tc.growth))

    # -- checkpoints ----------------------------------------------------------------------
    def checkpoint(self, path: Path) -> Path:
        """Write the full state (time, step size, counters, submodels, observers) to ``path`` (.npz).

        The checkpoint also holds :attr:`identity` and the mesh's
        :func:`mesh_fingerprint`, which :meth:`restore` checks. Written to a
        temporary file and renamed, so a checkpoint is never half-written.
        """
        path = Path(path)
        arrays: dict[str, np.ndarray] = {}
        for sm in self.submodels:
            for key, value in sm.state().items():
                arrays[f"{sm.name}/{key}"] = np.asarray(value)
            for key, value in sm.solver_state().items():
                arrays[f"{SOLVER_PREFIX}{sm.name}/{key}"] = np.asarray(value)
        stats = dict(vars(self.stats))
        if self._run_start is not None:  # wall time so far, including this (unfinished) run
            stats["wall_time_s"] += time.perf_counter() - self._run_start
        meta = {
            "format": CHECKPOINT_FORMAT,
            "t": self.t,
            "dt": self.dt,
            "step": self.step,
            "since_flow": self.since_flow,
            "stats": stats,
            # the records of the observers that keep any (progress reports, say, may differ on resume)
            "observers": [{"kind": type(ob).__name__, "state": ob.state()} for ob in self.observers if ob.persist],
            "submodels": [sm.name for sm in self.submodels],
            "mesh": mesh_fingerprint(self.mesh),
            "identity": dict(self.identity),
        }
        arrays["meta"] = np.frombuffer(json.dumps(meta).encode("utf-8"), dtype=np.uint8)  # 1 byte a character
        tmp = path.with_name(path.name + ".tmp.npz")
        try:
            np.savez(tmp, **arrays)
            os.replace(tmp, path)
        except BaseException:  # e.g. Ctrl-C while writing: the last checkpoint stays, nothing else
            tmp.unlink(missing_ok=True)
            raise
        return path

    def restore(self, path: Path) -> None:
        """Continue from a checkpoint written by :meth:`checkpoint` for the same scene and mesh.

        Its layout is checked before anything is changed: a checkpoint that
        cannot be read, was written for another mesh (:func:`mesh_fingerprint`),
        another :attr:`identity`, other submodels or observers, or holds arrays
        of other names or shapes, raises :class:`SceneError` (``--resume``)
        naming why, and the run is left as built. Values that a submodel's
        solver or an observer cannot use raise it too, after the submodels'
        states have been loaded.
        """
        path = Path(path)
        meta, arrays = read_checkpoint(path)
        mine = mesh_fingerprint(self.mesh)
        if meta["mesh"] != mine:
            theirs = meta["mesh"].get("cells") if isinstance(meta["mesh"], dict) else None
            raise SceneError(
                "--resume",
                f"{str(path)!r} was written on another mesh ({theirs} cells; this run's mesh has {mine['cells']})",
            )
        identity = meta["identity"] if isinstance(meta["identity"], dict) else {}
        for key, value in self.identity.items():
            if identity.get(key) != value:
                raise SceneError("--resume", f"{str(path)!r} was written for another {key} than this run's")
        if meta["submodels"] != [sm.name for sm in self.submodels]:
            raise SceneError("--resume", f"{str(path)!r} was written by other submodels ({meta['submodels']})")
        states: list[dict[str, np.ndarray]] = []
        names = {sm.name for sm in self.submodels}
        foreign = [k for k in arrays if k.removeprefix(SOLVER_PREFIX).split("/", 1)[0] not in names]
        if foreign:
            raise SceneError("--resume", f"{str(path)!r} holds arrays of no submodel of this run ({foreign[0]!r})")
        for sm in self.submodels:
            prefix = f"{sm.name}/"
            given = {k[len(prefix) :]: v for k, v in arrays.items() if k.startswith(prefix)}
            expected = {k: np.shape(v) for k, v in sm.state().items()}
            if set(given) != set(expected):
                raise SceneError(
                    "--resume", f"{str(path)!r} holds {sorted(given)} for {sm.name!r}, not {sorted(expected)}"
                )
            for key, shape in expected.items():
                if given[key].shape != shape or given[key].dtype.kind not in "biuf":
                    raise SceneError(
                        "--resume",
                        f"{str(path)!r}: {sm.name}/{key} is {given[key].dtype} of shape {given[key].shape}, "
                        f"this run's is of shape {shape}",
                    )
            states.append(given)
        keeping = [ob for ob in self.observers if ob.persist]
        records = meta["observers"] if isinstance(meta["observers"], list) else []
        kinds = [r.get("kind") if isinstance(r, dict) else None for r in records]
        if kinds != [type(ob).__name__ for ob in keeping]:
            raise SceneError("--resume", f"{str(path)!r} holds the records of other observers ({kinds})")
        observers = [r.get("state") for r in records]
        for ob, state in zip(keeping, observers, strict=True):
            if not isinstance(state, dict) or set(state) != set(ob.persist):
                raise SceneError("--resume", f"{str(path)!r} holds other records of {type(ob).__name__}")
        try:
            stats = dict(meta["stats"])
            stats["history"] = [tuple(h) for h in stats["history"]]
            run_stats = RunStats(**stats)
            t, dt, step, since_flow = float(meta["t"]), float(meta["dt"]), int(meta["step"]), float(meta["since_flow"])
        except (KeyError, TypeError, ValueError) as exc:
            raise SceneError("--resume", f"{str(path)!r} holds unreadable counters ({exc})") from None
        for sm, state in zip(self.submodels, states, strict=True):
            sm.load_state(state)
        for sm in self.submodels:
            prefix = f"{SOLVER_PREFIX}{sm.name}/"
            try:
                sm.load_solver_state({k[len(prefix) :]: v for k, v in arrays.items() if k.startswith(prefix)})
            except (KeyError, ValueError, IndexError, TypeError) as exc:
                raise SceneError("--resume", f"{str(path)!r}: unusable solver state of {sm.name!r} ({exc})") from None
        self.t, self.dt, self.step, self.since_flow = t, dt, step, since_flow
        self.stats = run_stats
        for ob, state in zip(keeping, observers, strict=True):
            try:
                ob.load_state(state)
            except (AttributeError, KeyError, TypeError, ValueError) as exc:
                why = f"unusable records of {type(ob).__name__} ({exc})"
                raise SceneError("--resume", f"{str(path)!r}: {why}") from None

    # -- the run --------------------------------------------------------------------------
    def run(self, t_end: float, output_times: Sequence[float] = ()) -> RunStats:
        """March from the current time to ``t_end`` (s).

        Observers' :meth:`on_output` is called at ``t = 0`` (if starting
        there), at every time in ``output_times`` (hit exactly) and at
        ``t_end``; :meth:`on_step` after every step, after any output;
        :meth:`on_between_steps` after that, unless the run ends there. An
        observer may end the run early with :meth:`request_stop`; its last
        step is then an output time as well. A step that cannot be completed
        ends the run at the last accepted step, which is an output time too;
        after the observers have finished, its :class:`TimeStepError` is
        raised (and kept in :attr:`failure`). FiPy's ``setValue`` takes the
        serial fast path until the run returns or raises
        (:mod:`fipyseg.core.serial_values`).
        """
        with fast_set_values():
            return self._run(t_end, output_times)

    def _run(self, t_end: float, output_times: Sequence[float]) -> RunStats:
        start = self._run_start = time.perf_counter()
        pending = sorted(t for t in output_times if self.t < t < t_end) + [t_end]
        if self.time.adaptive and self.step == 0:  # a resumed run keeps the step it was interrupted with
            rate = self.cfl_rate()
            if rate > 0:
                self.dt = min(self.dt, self.time.cfl / rate)
        for ob in self.observers:
            ob.on_start(self)
        if self.step == 0:
            for ob in self.observers:
                ob.on_output(self)
        eps = 1e-12 * max(t_end, 1.0)
        while pending:
            target = pending[0]
            dt = min(self.dt, target - self.t)
            # avoid a sliver step just before an output time
            if target - self.t - dt < 0.05 * dt:
                dt = target - self.t
            proposed = self.dt
            rejected = self.stats.rejected_steps
            try:
                used = self.advance_one(dt)
            except TimeStepError as exc:  # the state is the last accepted step's: the outputs close there
                self.failure = exc
                for ob in self.observers:
                    ob.on_output(self)
                break
            if self.time.adaptive and used < proposed and self.stats.rejected_steps == rejected:
                # the step was only shortened to hit an output time: keep the old proposal
                self.dt = max(self.dt, proposed)
            output_now = self.t >= target - eps
            if output_now:
                self.t = target if abs(self.t - target) <= eps else self.t
                pending.pop(0)
                for ob in self.observers:
                    ob.on_output(self)
            for ob in self.observers:
                ob.on_step(self)
            if self.stop_reason is not None:
                if not output_now:  # the end of a stopped run is an output time too
                    for ob in self.observers:
                        ob.on_output(self)
                break
            if pending:  # after every observer's outputs and steps: a checkpoint taken here holds them all
                for ob in self.observers:
                    ob.on_between_steps(self)
        self.stats.wall_time_s += time.perf_counter() - start
        self._run_start = None
        for ob in self.observers:
            ob.on_finish(self)
        if self.failure is not None:
            raise self.failure
        return self.stats
