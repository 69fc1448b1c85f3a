"""Benchmark: the coupled (u, v, p) block solve of ``navier_stokes`` against segregated SIMPLE, SIMPLEC and PISO.

Both solvers work on the same discrete equations, the blocks of
:meth:`fipyseg.physics.flow.NavierStokes._assemble_blocks`: momentum ``A`` (blocks[i][j],
i, j in 0..1), pressure gradient ``G`` (blocks[i][2]) and the continuity row ``[D, C]``
(blocks[2]; ``C`` the Rhie-Chow pressure stabilisation). Both therefore converge to the same
discrete solution, and every residual below is the residual of that one coupled system ``K x = b``.

Coupled: :meth:`NavierStokes.sweep`, the row-equilibrated SuperLU solve of the 3n x 3n system in
nested-dissection order. A linear case (Stokes, frozen viscosity) is one sweep, timed as the
median of 3 fresh sweeps (``lu_reuse`` off; the ordering is computed once per mesh, untimed);
with inertia, Newton sweeps (the package default, reused factors) until the residual below is
under the tolerance; the column reuses its factors from step to step (the default).

Segregated, one outer iteration, with ``x = (u, p)``, ``a = diag(A)``, ``alpha_u``, ``alpha_p``::

    (A + (1/alpha_u - 1) diag(a)) u* = b_m - G p + (1/alpha_u - 1) a u        momentum predictor
    (C - D diag(d) G) p' = -(D u* + C p - b_c)                                pressure correction
    u = u* - d G p',   p <- p + alpha_p p'

``d = alpha_u / a`` (SIMPLE: the inverse relaxed diagonal) or ``d = 1 / rowsum`` of the relaxed
own-component block (SIMPLEC; a row sum below 1e-3 of the relaxed diagonal is raised to it, and
those rows are counted). PISO: ``alpha_u = alpha_p = 1`` and a second corrector per outer
iteration, ``u~ = u + d (b_m - A u - G p)`` (PISO's neighbour correction ``d H(u')``) followed by a
second pressure correction of ``u~``. The momentum predictor solves the (u, v) block at once (the
cross blocks of the transpose term implicit). Both linear solves are sparse direct: SuperLU on
the row-equilibrated matrix with diagonal pivoting (threshold 0.01, symmetric mode), in the
fill-reducing order with the smaller fill of two tried once per mesh (untimed): the package's
:func:`nested_dissection` on the cells (u and v of a cell together) and MMD_AT_PLUS_A. The
factors are kept while the matrix does not change: all outer iterations of a linear case, all
steps of the column. With inertia every outer iteration re-assembles about the last iterate
(Picard linearisation, its face fluxes) and refactorises both matrices.

Convergence: ``||S (K x - b)||_2 / ||S b||_2 < 1e-8``, the residual of the full coupled system
with every row divided by its largest absolute entry (S, the coupled solver's equilibration),
relative to the right-hand side; at most 2000 outer iterations. A run whose residual grows
above 1e3 times its start or turns non-finite is stopped as diverged. Error:
``max|u - u_coupled| / max|u_coupled|`` over both velocity components.

Cases (structured quads from ``ColumnGeometry`` + ``make_mesh``, set up as in
``bench/bench_flow_formulations.py``; the silo as in ``bench/bench_flow.py``):

1. lid-driven cavity, Stokes (32^2 and 64^2) and Re = 100 (32^2; 64^2 with SIMPLEC 0.95 only);
2. two-layer Poiseuille (vertical channel, gravity driven, 32 cells across), viscosity ratio 1e6 and 1e8;
3. a block 1e8 times more viscous in the Stokes cavity (32^2), and the same block over the
   ratios 1 ... 1e8 with SIMPLEC 0.9/1 run past the tolerance to 4000 outer iterations;
4. the two-phase column at rest: 8 x 40 cells, rho 1450 / 1.2 kg/m^3, eta 1.8e3 / 1.8e-5 Pa s
   (ratio 1e8), 10 steps of 0.1 s from rest with p = 0;
5. the ``short-funnel`` silo (Gmsh triangles), steady Stokes with the frozen viscosity field of
   ``bench/bench_flow.py``: 1e-2 Pa s air, 10^U(2, 5) Pa s per cell in the granular part, a tanh
   phi over one cell, 0.01 m/s plug outlet, 2 mm slip walls (free slip in air).

Timings: CPU time (``time.process_time``, one thread) is the measure compared, because the two
cores are shared with other jobs; wall times are reported alongside. A segregated run is timed
whole (assembly, factorisations, outer iterations, residual checks) and repeated up to 3 times
while a run takes under 2 s (median); CPU per outer iteration is the median over its iterations.

Run::

    OMP_NUM_THREADS=1 PATH=$PWD/.venv/bin:$PATH .venv/bin/python bench/bench_segregated.py --out /tmp/seg.md
    .venv/bin/python bench/bench_segregated.py --quick --json /tmp/seg.json

The markdown fragment goes to ``--out`` (default: stdout); progress goes to stderr.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_flow import build as build_silo  # noqa: E402
from bench_flow_formulations import COLUMN, G, existing, poiseuille_exact, rectangle  # noqa: E402
from bench_species import _load_average, command_line, machine_info, machine_lines, replace_section  # noqa: E402

from fipyseg.physics.flow import NavierStokes, PressureBC, VelocityBC, nested_dissection  # noqa: E402

SECTION_HEADING = "## Measurements: coupled vs segregated (bench/bench_segregated.py)"
TOL = 1e-8  # relative residual of the coupled system, see the module docstring
MAX_OUTER = 2000  # outer iterations per steady solve or time step
DIVERGED = 1e3  # residual growth (over the first) that stops a run
REPEAT_BELOW_S = 2.0  # CPU s: repeat a run (up to 3 times) while it is shorter
COLUMN_ETA = (1.8e3, 1.8e-5)  # Pa s, granular / air: ratio 1e8
CHECKPOINTS = (0, 1, 10, 100, 300, 1000, 2000, 4000)


def now() -> tuple[float, float]:
    """(wall, CPU) clock readings (s)."""
    return time.perf_counter(), time.process_time()


def since(start: tuple[float, float]) -> tuple[float, float]:
    """(wall, CPU) seconds since ``start``."""
    wall, cpu = now()
    return wall - start[0], cpu - start[1]


# -- the coupled system ---------------------------------------------------------------------------
def row_scale(matrix: sp.spmatrix) -> np.ndarray:
    """1 / (largest absolute entry of every row): the row equilibration of the coupled solver."""
    return 1.0 / np.maximum(abs(sp.csr_matrix(matrix)).max(axis=1).toarray().ravel(), 1e-300)


@dataclass
class Coupled:
    """The assembled system ``K x = b`` of one sweep (x = (u, v, p)) and its face-flux operators."""

    blocks: list
    rhs: np.ndarray
    flux: tuple
    n: int
    full: sp.csr_matrix = field(init=False)
    scale: np.ndarray = field(init=False)
    b_norm: float = field(init=False)

    def __post_init__(self) -> None:
        self.full = sp.bmat(self.blocks, format="csr")
        self.scale = row_scale(self.full)
        self.b_norm = max(float(np.linalg.norm(self.scale * self.rhs)), 1e-300)

    def residual(self, x: np.ndarray) -> float:
        """``||S (K x - b)||_2 / ||S b||_2`` (-)."""
        return float(np.linalg.norm(self.scale * (self.full @ x - self.rhs)) / self.b_norm)

    def face_flux(self, x: np.ndarray) -> np.ndarray:
        """Face fluxes ``F = Fu u + Fv v + Fp p + F0`` (m^2/s planar)."""
        n = self.n
        fu, fv, fp_, f0 = self.flux
        return fu @ x[:n] + fv @ x[n : 2 * n] + fp_ @ x[2 * n :] + f0


def assemble(ns: NavierStokes, dt: float) -> Coupled:
    """The coupled system about the current state of ``ns`` for the step ``dt`` (s; inf: steady)."""
    blocks, rhs, parts = ns._assemble_blocks(dt, *ns.properties())
    return Coupled([[sp.csr_matrix(b) for b in row] for row in blocks], rhs, parts["flux"], ns.n_cells)


def state(ns: NavierStokes) -> np.ndarray:
    """The current (u, v, p) of ``ns`` (m/s, Pa) as one vector."""
    return np.r_[np.asarray(ns.velocity.value, dtype=float).ravel(), np.asarray(ns.pressure.value, dtype=float)]


def set_state(ns: NavierStokes, x: np.ndarray, system: Coupled) -> None:
    """Store ``x`` and its face fluxes in ``ns``, as :meth:`NavierStokes.sweep` does after a solve."""
    n = ns.n_cells
    ns._set(np.array([x[:n], x[n : 2 * n]]), x[2 * n :], system.face_flux(x))


def velocity_error(x: np.ndarray, ref: np.ndarray, n: int) -> float:
    """``max|u - u_ref| / max|u_ref|`` over both velocity components (-)."""
    if not np.all(np.isfinite(x)):
        return math.nan
    return float(np.abs(x[: 2 * n] - ref[: 2 * n]).max() / max(np.abs(ref[: 2 * n]).max(), 1e-300))


# -- sparse direct solves -------------------------------------------------------------------------
def _splu(matrix: sp.csr_matrix, order: np.ndarray | None) -> Any:
    """SuperLU of the row-equilibrated ``matrix``: in the order ``order`` (None: MMD_AT_PLUS_A)."""
    opts = {"diag_pivot_thresh": 0.01, "options": {"SymmetricMode": True}}
    if order is None:
        return spla.splu(sp.csc_matrix(matrix), permc_spec="MMD_AT_PLUS_A", **opts)
    return spla.splu(sp.csc_matrix(matrix[order][:, order]), permc_spec="NATURAL", **opts)


def best_order(matrix: sp.spmatrix, cells: np.ndarray, n: int) -> tuple[np.ndarray | None, dict]:
    """Nested dissection (``cells``, the components of a cell together) or MMD_AT_PLUS_A: the smaller fill."""
    m = sp.csr_matrix(matrix)
    m = sp.csr_matrix(m.multiply(row_scale(m)[:, None]))
    blocks = m.shape[0] // n
    nd = (cells[:, None] + n * np.arange(blocks)[None, :]).ravel()
    fill = {}
    for name, order in (("nested_dissection", nd), ("MMD_AT_PLUS_A", None)):
        lu = _splu(m, order)
        fill[name] = (lu.L.nnz + lu.U.nnz) / m.nnz
    choice = min(fill, key=fill.get)
    return (nd if choice == "nested_dissection" else None), {"choice": choice, "fill": fill}


class DirectSolver:
    """Row-equilibrated SuperLU in a fixed unknown order; refactorises only when the matrix changes."""

    def __init__(self, order: np.ndarray | None) -> None:
        self.order = order
        self.key: tuple | None = None
        self.factorisations = 0
        self._lu: Any = None
        self._scale = np.ones(0)

    def factor(self, matrix: sp.spmatrix) -> None:
        """Factorise ``matrix`` unless it equals the last one."""
        m = sp.csr_matrix(matrix)
        m.sum_duplicates()
        m.sort_indices()
        if self.key is not None and all(
            np.array_equal(a, b) for a, b in zip(self.key, (m.indptr, m.indices, m.data), strict=True)
        ):
            return
        self.key = (m.indptr.copy(), m.indices.copy(), m.data.copy())
        self._scale = row_scale(m)
        self._lu = _splu(sp.csr_matrix(m.multiply(self._scale[:, None])), self.order)
        self.factorisations += 1

    def solve(self, b: np.ndarray) -> np.ndarray:
        """``matrix^-1 b``."""
        rhs = self._scale * b
        if self.order is None:
            return self._lu.solve(rhs)
        out = np.empty_like(rhs)
        out[self.order] = self._lu.solve(rhs[self.order])
        return out


# -- the segregated solver ------------------------------------------------------------------------
@dataclass(frozen=True)
class Scheme:
    """A segregated variant: ``method`` (SIMPLE, SIMPLEC, PISO), relaxation factors (-), correctors."""

    method: str
    alpha_u: float
    alpha_p: float
    correctors: int = 1

    @property
    def label(self) -> str:
        return f"{self.method} {self.alpha_u:g}/{self.alpha_p:g}"


SIMPLE_SCAN = [Scheme("SIMPLE", a, round(1.0 - a, 3)) for a in (0.3, 0.5, 0.7, 0.9)]
SIMPLEC_SCAN = [Scheme("SIMPLEC", a, 1.0) for a in (0.5, 0.7, 0.9, 0.95)]
PISO = Scheme("PISO", 1.0, 1.0, 2)


@dataclass
class Orders:
    """The fill-reducing orders of the momentum and pressure-correction matrices of one mesh."""

    momentum: np.ndarray | None
    pressure: np.ndarray | None
    info: dict


def orderings(ns: NavierStokes, system: Coupled) -> Orders:
    """Choose the orders once per mesh (untimed), on the SIMPLE 0.7 matrices of ``system``."""
    seg = Segregated(ns, Scheme("SIMPLE", 0.7, 0.3), Orders(None, None, {}))
    seg.build(system)
    n = ns.n_cells
    adjacency = abs(system.full)
    graph = sum(abs(adjacency[i * n : (i + 1) * n, j * n : (j + 1) * n]) for i in range(3) for j in range(3))
    cells = nested_dissection(sp.csr_matrix(graph + graph.T), ns.xc)
    mom, mom_info = best_order(seg.a_mat + sp.diags(seg.extra), cells, n)
    prs, prs_info = best_order(seg.p_mat, cells, n)
    return Orders(mom, prs, {"momentum": mom_info, "pressure": prs_info})


class Segregated:
    """Segregated pressure-correction iterations on the blocks of the coupled system of ``ns``."""

    def __init__(self, ns: NavierStokes, scheme: Scheme, orders: Orders) -> None:
        self.ns, self.scheme = ns, scheme
        self.momentum = DirectSolver(orders.momentum)
        self.pressure = DirectSolver(orders.pressure)
        self.clipped = 0

    def build(self, system: Coupled) -> None:
        """Relaxed momentum matrix, correction factors d and the pressure-correction matrix of ``system``."""
        b, n, s = system.blocks, system.n, self.scheme
        self.a_mat = sp.bmat([[b[0][0], b[0][1]], [b[1][0], b[1][1]]], format="csr")
        self.grad = sp.vstack([b[0][2], b[1][2]], format="csr")
        self.div = sp.hstack([b[2][0], b[2][1]], format="csr")
        self.stab = b[2][2]
        self.b_m, self.b_c = system.rhs[: 2 * n], system.rhs[2 * n :]
        diag = self.a_mat.diagonal()
        self.extra = diag * (1.0 / s.alpha_u - 1.0)
        relaxed = diag + self.extra
        if s.method == "SIMPLEC":
            own = np.r_[np.asarray(b[0][0].sum(axis=1)).ravel(), np.asarray(b[1][1].sum(axis=1)).ravel()]
            rowsum, floor = own + self.extra, 1e-3 * relaxed
            self.clipped = int(np.count_nonzero(rowsum < floor))
            self.d = 1.0 / np.maximum(rowsum, floor)
        else:
            self.d = 1.0 / relaxed
        self.p_mat = sp.csr_matrix(self.stab - self.div @ sp.diags(self.d) @ self.grad)

    def prepare(self, system: Coupled) -> None:
        """:meth:`build` and factorise both matrices (if they changed)."""
        self.build(system)
        self.momentum.factor(self.a_mat + sp.diags(self.extra))
        self.pressure.factor(self.p_mat)

    def _correct(self, us: np.ndarray, p: np.ndarray, alpha_p: float) -> tuple[np.ndarray, np.ndarray]:
        pp = self.pressure.solve(-(self.div @ us + self.stab @ p - self.b_c))
        return us - self.d * (self.grad @ pp), p + alpha_p * pp

    def iterate(self, x: np.ndarray) -> np.ndarray:
        """One outer iteration from ``x`` = (u, v, p)."""
        n2 = self.b_m.size
        u, p = x[:n2], x[n2:]
        us = self.momentum.solve(self.b_m - self.grad @ p + self.extra * u)
        u, p = self._correct(us, p, self.scheme.alpha_p)
        for _ in range(self.scheme.correctors - 1):
            u = u + self.d * (self.b_m - self.a_mat @ u - self.grad @ p)
            u, p = self._correct(u, p, 1.0)
        return np.r_[u, p]


@dataclass
class Run:
    """Outcome of one segregated solve: a steady state or one time step. Times in s."""

    iterations: int = 0
    converged: bool = False
    diverged: bool = False
    residual: float = math.nan
    history: list[float] = field(default_factory=list)
    errors: list[float] = field(default_factory=list)
    iteration_cpu: list[float] = field(default_factory=list)
    assembly_cpu: list[float] = field(default_factory=list)
    factor_cpu: list[float] = field(default_factory=list)
    wall_s: float = 0.0
    cpu_s: float = 0.0
    clipped: int = 0
    first_below_tol: int | None = None


def segregated_solve(
    ns: NavierStokes,
    scheme: Scheme,
    orders: Orders,
    dt: float,
    nonlinear: bool,
    solver: Segregated | None = None,
    tol: float = TOL,
    max_outer: int = MAX_OUTER,
    ref: np.ndarray | None = None,
) -> tuple[Run, Segregated]:
    """Outer iterations from the current state of ``ns`` until the coupled residual is below ``tol``.

    ``dt`` (s): the time step (inf: steady). ``nonlinear``: re-assemble about every iterate.
    ``solver``: one whose factors may still hold (the steps of the column). ``ref``: the coupled
    solution, for the error history (its evaluation is not timed). Leaves the last iterate in ``ns``.
    """
    run = Run()
    start = now()
    untimed = [0.0, 0.0]
    solver = solver or Segregated(ns, scheme, orders)
    x = state(ns)
    system = assemble(ns, dt)
    solver.prepare(system)
    n = ns.n_cells
    for k in range(max_outer + 1):
        if nonlinear and k > 0:
            t0 = now()
            set_state(ns, x, system)
            system = assemble(ns, dt)
            t1 = now()
            solver.prepare(system)
            run.assembly_cpu.append(t1[1] - t0[1])
            run.factor_cpu.append(since(t1)[1])
        r = system.residual(x)
        run.history.append(r)
        if ref is not None:
            t0 = now()
            run.errors.append(velocity_error(x, ref, n))
            untimed = [a + b for a, b in zip(untimed, since(t0), strict=True)]
        if r < TOL and run.first_below_tol is None:
            run.first_below_tol = k
        if not math.isfinite(r) or r > DIVERGED * max(run.history[0], TOL):
            run.diverged = True
            break
        if r < tol:
            run.converged = True
            break
        if k == max_outer:
            break
        t0 = now()
        x = solver.iterate(x)
        run.iteration_cpu.append(since(t0)[1])
        run.iterations = k + 1
    if nonlinear:  # an outer iteration is the assembly, the factorisations and the solves
        run.iteration_cpu = [
            a + f + s for a, f, s in zip(run.assembly_cpu, run.factor_cpu, run.iteration_cpu, strict=False)
        ]
    if np.all(np.isfinite(x)):
        set_state(ns, x, system)
    wall, cpu = since(start)
    run.wall_s, run.cpu_s = wall - untimed[0], cpu - untimed[1]
    run.residual = run.history[-1]
    run.clipped = solver.clipped
    return run, solver


# -- cases ----------------------------------------------------------------------------------------
Maker = Callable[..., NavierStokes]


@dataclass
class Case:
    """A steady benchmark case: ``make(**params)`` builds a fresh solver at rest."""

    name: str
    make: Maker
    nonlinear: bool = False
    schemes: list[Scheme] = field(default_factory=lambda: SIMPLE_SCAN + SIMPLEC_SCAN)
    exact: Callable[[NavierStokes], np.ndarray] | None = None
    note: str = ""


def cavity(tmp: Path, n: int, inertia: bool, ratio: float = 1.0) -> Maker:
    """Lid-driven unit cavity (lid 1 m/s, eta 0.01 Pa s, rho 1), optionally a block ``ratio`` times stiffer."""
    silo = rectangle(tmp, 1.0, 1.0, n, n)

    def block(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return (x > 0.25) & (x < 0.75) & (y > 0.25) & (y < 0.5)

    def make(**params: Any) -> NavierStokes:
        return existing(
            silo,
            rho=lambda x, y: np.ones_like(x),
            eta=lambda x, y: np.where(block(x, y), 0.01 * ratio, 0.01),
            bcs=[VelocityBC("top", 1.0, 0.0)],
            inertia=inertia,
            gravity=0.0,
            **params,
        )

    return make


def channel(tmp: Path, n: int, ratio: float) -> tuple[Maker, Callable[[NavierStokes], np.ndarray]]:
    """Vertical channel 1 m wide, 0.5 m long (4 cells), eta = ratio for x < 0.5 and 1 above, g = 1 m/s^2."""
    width, length = 1.0, 0.5
    silo = rectangle(tmp, length, width, 4, n)

    def make(**params: Any) -> NavierStokes:
        return existing(
            silo,
            rho=lambda x, y: np.ones_like(x),
            eta=lambda x, y: np.where(x < width / 2, ratio, 1.0),
            bcs=[PressureBC("top", 0.0), PressureBC(lambda x, y: y < 1e-9 * length, 0.0)],
            gravity=1.0,
            **params,
        )

    return make, lambda ns: -poiseuille_exact(np.asarray(ns.xc[0]), width, ratio)


def column(tmp: Path) -> Maker:
    """The two-phase column of ``bench_flow_formulations.COLUMN`` with the viscosities :data:`COLUMN_ETA`."""
    c = COLUMN
    silo = rectangle(tmp, c["height"], c["width"], c["ny"], c["nx"])
    fill, (r1, r2), (e1, e2) = c["fill"], c["rho"], COLUMN_ETA
    return lambda **params: existing(
        silo,
        rho=lambda x, y: np.where(y < fill, r1, r2),
        eta=lambda x, y: np.where(y < fill, e1, e2),
        gravity=G,
        **params,
    )


def silo(tmp: Path, cells: int | None) -> tuple[Maker, dict]:
    """The ``short-funnel`` scene of ``bench/bench_flow.py``, built once and reset to rest for every run."""
    ns, meta = build_silo("short-funnel", cells, tmp)
    defaults = dict(ns.p)

    def make(**params: Any) -> NavierStokes:
        ns.p.clear()
        ns.p.update(defaults, **params)
        nc, nf = ns.n_cells, ns.n_faces
        ns.load_state({"velocity": np.zeros((2, nc)), "pressure": np.zeros(nc), "flux": np.zeros(nf)})
        ns._old = ns.state()
        ns._lu, ns._last_x = None, None
        return ns

    return make, meta


# -- measurements ---------------------------------------------------------------------------------
def coupled_steady(case: Case, log: Callable[[str], None]) -> tuple[dict, np.ndarray, int]:
    """The coupled reference of a steady case: its row, its solution and the number of cells."""
    if not case.nonlinear:
        ns = case.make(lu_reuse=False)
        ns.sweep(math.inf)  # warm-up: the nested-dissection ordering
        walls, cpus = [], []
        for _ in range(3):  # the Stokes system does not depend on the state: every sweep is the same solve
            start = now()
            ns.sweep(math.inf)
            wall, cpu = since(start)
            walls.append(wall)
            cpus.append(cpu)
        x = state(ns)
        row = dict(
            label="coupled LU",
            sweeps=1,
            cpu_per_sweep=statistics.median(cpus),
            cpu_s=statistics.median(cpus),
            wall_s=statistics.median(walls),
            residual=assemble(ns, math.inf).residual(x),
            converged=True,
            unknowns=3 * ns.n_cells,
            nnz=int(assemble(ns, math.inf).full.nnz),
        )
        log(f"{case.name}: coupled {fmt_row(row)}")
        return row, x, ns.n_cells
    order = None
    rows = []
    for lin in ("newton", "picard"):
        runs = []
        for _ in range(3):
            ns = case.make(linearization=lin)
            if order is not None:
                ns._ordering = order
            else:  # the ordering once per mesh, untimed
                ns.sweep(math.inf)
                order = ns._ordering
                ns = case.make(linearization=lin)
                ns._ordering = order
            cpus, walls, history = [], [], []
            for _ in range(60):
                start = now()
                ns.sweep(math.inf)
                wall, cpu = since(start)
                cpus.append(cpu)
                walls.append(wall)
                history.append(assemble(ns, math.inf).residual(state(ns)))  # the check, untimed
                if history[-1] < TOL:
                    break
            runs.append((cpus, walls, history, state(ns)))
        cpus, walls, history, x = runs[-1]
        rows.append(
            dict(
                label=f"coupled LU, {lin}",
                sweeps=len(cpus),
                cpu_per_sweep=statistics.median(cpus),
                cpu_s=statistics.median(sum(r[0]) for r in runs),
                wall_s=statistics.median(sum(r[1]) for r in runs),
                residual=history[-1],
                converged=history[-1] < TOL,
                history=history,
                x=x,
                unknowns=3 * ns.n_cells,
            )
        )
        log(f"{case.name}: {fmt_row(rows[-1])}")
    ref = rows[0].pop("x")
    extra = rows[1]
    extra["error"] = velocity_error(extra.pop("x"), ref, len(ref) // 3)
    rows[0]["others"] = [extra]
    return rows[0], ref, len(ref) // 3


def measure_steady(case: Case, log: Callable[[str], None]) -> dict:
    """The coupled reference and every segregated scheme of a steady case."""
    coupled, ref, n = coupled_steady(case, log)
    out: dict[str, Any] = {"case": case.name, "cells": n, "note": case.note, "coupled": coupled, "segregated": []}
    exact_profile = None
    if case.exact is not None:
        ns = case.make()
        exact_profile = case.exact(ns)
        coupled["error_vs_exact"] = float(np.abs(ref[n : 2 * n] - exact_profile).max() / np.abs(exact_profile).max())
    ns = case.make()
    orders = orderings(ns, assemble(ns, math.inf))
    out["orders"] = orders.info
    for scheme in case.schemes:
        runs = []
        for _ in range(3):
            ns = case.make(linearization="picard") if case.nonlinear else case.make()
            run, _ = segregated_solve(ns, scheme, orders, math.inf, case.nonlinear, ref=ref)
            runs.append((run, state(ns)))
            if run.cpu_s > REPEAT_BELOW_S or run.diverged:
                break
        run, x = runs[-1]
        row = dict(
            scheme=scheme.label,
            method=scheme.method,
            alpha_u=scheme.alpha_u,
            alpha_p=scheme.alpha_p,
            iterations=run.iterations,
            converged=run.converged,
            diverged=run.diverged,
            residual=run.residual,
            cpu_per_iteration=statistics.median(run.iteration_cpu) if run.iteration_cpu else math.nan,
            cpu_s=statistics.median(r.cpu_s for r, _ in runs),
            wall_s=statistics.median(r.wall_s for r, _ in runs),
            repeats=len(runs),
            error=velocity_error(x, ref, n),
            history=checkpoints(run),
            clipped=run.clipped,
        )
        if run.assembly_cpu:
            row["pieces_cpu"] = {
                "assembly": statistics.median(run.assembly_cpu),
                "factorisations": statistics.median(run.factor_cpu),
            }
        if exact_profile is not None and np.all(np.isfinite(x)):
            row["error_vs_exact"] = float(np.abs(x[n : 2 * n] - exact_profile).max() / np.abs(exact_profile).max())
        out["segregated"].append(row)
        log(f"{case.name}: {fmt_row(row)}")
    return out


def checkpoints(run: Run) -> dict[int, tuple[float, float]]:
    """(residual, error) after the outer iterations of :data:`CHECKPOINTS` and at the end."""
    last = len(run.history) - 1
    errors = run.errors or [math.nan] * len(run.history)
    return {k: (run.history[k], errors[k]) for k in (*[c for c in CHECKPOINTS if c < last], last)}


def measure_ratio_scan(tmp: Path, n: int, ratios: list[float], scheme: Scheme, max_outer: int, log: Callable) -> dict:
    """The stiff block over viscosity ratios: ``scheme`` run to ``max_outer`` iterations past the tolerance."""
    rows = []
    for ratio in ratios:
        make = cavity(tmp, n, False, ratio)
        ns = make()
        ns.sweep(math.inf)
        ref = state(ns)
        ns = make()
        orders = orderings(ns, assemble(ns, math.inf))
        ns = make()
        run, _ = segregated_solve(ns, scheme, orders, math.inf, False, tol=0.0, max_outer=max_outer, ref=ref)
        k = run.first_below_tol
        rows.append(
            dict(
                ratio=ratio,
                scheme=scheme.label,
                iterations_to_tol=k,
                error_at_tol=run.errors[k] if k is not None else math.nan,
                iterations=run.iterations,
                residual=run.residual,
                min_residual=min(run.history),
                error=run.errors[-1],
                cpu_s=run.cpu_s,
                diverged=run.diverged,
                history=checkpoints(run),
            )
        )
        log(f"ratio scan: {fmt_row(rows[-1])}")
    return {"cells": n * n, "scheme": scheme.label, "max_outer": max_outer, "rows": rows}


def measure_column(make: Maker, steps: int, schemes: list[Scheme], log: Callable[[str], None]) -> dict:
    """The column at rest: coupled (reused factors) and segregated, ``steps`` steps of ``COLUMN['dt']``."""
    dt = COLUMN["dt"]
    out: dict[str, Any] = {"case": "column", "steps": steps, "segregated": []}
    ns = make()
    ns.begin_step(0.0, dt)
    ns.sweep(dt)  # warm-up: the ordering
    order = ns._ordering
    ns = make()
    ns._ordering = order
    cpus, walls, residuals = [], [], []
    for k in range(steps):
        ns.begin_step(k * dt, dt)
        start = now()
        ns.sweep(dt)
        wall, cpu = since(start)
        cpus.append(cpu)
        walls.append(wall)
        residuals.append(assemble(ns, dt).residual(state(ns)))
    out["cells"] = ns.n_cells
    out["coupled"] = dict(
        sweeps_per_step=1,
        cpu_first_step=cpus[0],
        cpu_per_step=statistics.median(cpus[1:] or cpus),
        cpu_s=sum(cpus),
        wall_s=sum(walls),
        residual=max(residuals),
        max_u=float(np.abs(ns.velocity.value).max()),
        factorisations=ns.factorisations,
    )
    log(f"column: coupled {fmt_row(out['coupled'])}")
    ns = make()
    orders = orderings(ns, assemble(ns, dt))
    for scheme in schemes:
        ns = make()
        solver = None
        runs: list[Run] = []
        for k in range(steps):
            ns.begin_step(k * dt, dt)
            run, solver = segregated_solve(ns, scheme, orders, dt, False, solver)
            runs.append(run)
            if run.diverged:
                break
        per_it = [s for r in runs for s in r.iteration_cpu]
        u = np.asarray(ns.velocity.value)
        row = dict(
            scheme=scheme.label,
            method=scheme.method,
            alpha_u=scheme.alpha_u,
            alpha_p=scheme.alpha_p,
            steps_done=len(runs),
            converged_steps=sum(r.converged for r in runs),
            diverged=any(r.diverged for r in runs),
            iterations_first_step=runs[0].iterations,
            iterations_total=sum(r.iterations for r in runs),
            cpu_per_iteration=statistics.median(per_it) if per_it else math.nan,
            cpu_first_step=runs[0].cpu_s,
            cpu_s=sum(r.cpu_s for r in runs),
            wall_s=sum(r.wall_s for r in runs),
            residual=max(r.residual for r in runs),
            max_u=float(np.abs(u).max()) if np.all(np.isfinite(u)) else math.inf,
            history_first_step=checkpoints(runs[0]),
            factorisations=solver.momentum.factorisations + solver.pressure.factorisations if solver else 0,
            converged=len(runs) == steps and all(r.converged for r in runs),
        )
        out["segregated"].append(row)
        log(f"column: {fmt_row(row)}")
    return out


# -- output ---------------------------------------------------------------------------------------
def _fmt(value: Any) -> str:
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return "-" if math.isnan(value) else f"{value:.3g}"
    return "-" if value is None else str(value)


def _e(value: float) -> str:
    return "-" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.1e}"


def fmt_row(row: dict) -> str:
    skip = ("history", "history_first_step", "others", "pieces_cpu", "x")
    return ", ".join(f"{k}={_fmt(v)}" for k, v in row.items() if k not in skip)


def ranked(rows: list[dict]) -> list[dict]:
    """Converged runs by CPU time, then the others by final residual."""
    return sorted(rows, key=lambda r: (not r["converged"], r["cpu_s"] if r["converged"] else r["residual"]))


def status(row: dict) -> str:
    return "diverged" if row.get("diverged") else _fmt(bool(row["converged"]))


def steady_table(result: dict) -> list[str]:
    """One steady case: the coupled solve(s), then the segregated schemes (converged first, by CPU time)."""
    c = result["coupled"]
    lines = [
        "| formulation | relaxation u/p | outer its | CPU s / it | CPU s total | wall s total | final residual "
        "| max err vs coupled | converged |",
        "|---|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for row in [c, *c.get("others", [])]:
        lines.append(
            f"| {row['label']} | - | {row['sweeps']} | {_fmt(row['cpu_per_sweep'])} | {_fmt(row['cpu_s'])} "
            f"| {_fmt(row['wall_s'])} | {_e(row['residual'])} | {_e(row['error']) if 'error' in row else 'reference'} "
            f"| {status(row)} |"
        )
    for row in ranked(result["segregated"]):
        lines.append(
            f"| {row['method']} | {row['alpha_u']:g}/{row['alpha_p']:g} | {row['iterations']} "
            f"| {_fmt(row['cpu_per_iteration'])} | {_fmt(row['cpu_s'])} | {_fmt(row['wall_s'])} "
            f"| {_e(row['residual'])} | {_e(row['error'])} | {status(row)} |"
        )
    return lines


def column_table(result: dict) -> list[str]:
    c, steps = result["coupled"], result["steps"]
    lines = [
        "| formulation | relaxation u/p | outer its, step 1 | outer its, all steps | CPU s / it | CPU s, step 1 "
        f"| CPU s, {steps} steps | wall s, {steps} steps | max final residual | max abs u at the end (m/s) "
        "| converged steps |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|",
        f"| coupled LU (factors reused) | - | 1 | {steps} | {_fmt(c['cpu_per_step'])} | {_fmt(c['cpu_first_step'])} "
        f"| {_fmt(c['cpu_s'])} | {_fmt(c['wall_s'])} | {_e(c['residual'])} | {_e(c['max_u'])} "
        f"| {steps} of {steps} |",
    ]
    for row in sorted(result["segregated"], key=lambda r: (not r["converged"], r["cpu_s"])):
        done = f"{row['converged_steps']} of {steps}" + (
            f" (diverged in step {row['steps_done']})" if row["diverged"] else ""
        )
        lines.append(
            f"| {row['method']} | {row['alpha_u']:g}/{row['alpha_p']:g} | {row['iterations_first_step']} "
            f"| {row['iterations_total']} | {_fmt(row['cpu_per_iteration'])} | {_fmt(row['cpu_first_step'])} "
            f"| {_fmt(row['cpu_s'])} | {_fmt(row['wall_s'])} | {_e(row['residual'])} | {_e(row['max_u'])} | {done} |"
        )
    return lines


def ratio_table(scan: dict) -> list[str]:
    lines = [
        f"| viscosity ratio | outer its to {TOL:g} | err vs coupled there | residual after {scan['max_outer']} "
        f"| err vs coupled after {scan['max_outer']} | CPU s ({scan['max_outer']} its) |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for r in scan["rows"]:
        lines.append(
            f"| {r['ratio']:.0e} | {_fmt(r['iterations_to_tol'])} | {_e(r['error_at_tol'])} | {_e(r['residual'])} "
            f"| {_e(r['error'])} | {_fmt(r['cpu_s'])} |"
        )
    return lines


def summary_table(results: dict) -> list[str]:
    """One row per case: the coupled solve against the best segregated scheme (converged first, by CPU time)."""
    lines = [
        "### Summary",
        "",
        "| case | coupled: sweeps, CPU s | best segregated | outer its | CPU s | CPU ratio seg / coupled "
        "| max err vs coupled | schemes reaching the tolerance |",
        "|---|---:|---|---:|---:|---:|---:|---:|",
    ]
    for result in results["steady"]:
        c, rows = result["coupled"], result["segregated"]
        best = ranked(rows)[0]
        done = sum(r["converged"] for r in rows)
        lines.append(
            f"| {result['case']} | {c['sweeps']}, {_fmt(c['cpu_s'])} | {best['scheme']}"
            f"{'' if best['converged'] else ' (not converged)'} | {best['iterations']} | {_fmt(best['cpu_s'])} "
            f"| {best['cpu_s'] / c['cpu_s']:.3g} | {_e(best['error'])} | {done} of {len(rows)} |"
        )
    if "column" in results:
        col = results["column"]
        c, rows = col["coupled"], col["segregated"]
        best = sorted(rows, key=lambda r: (not r["converged"], r["cpu_s"]))[0]
        done = sum(r["converged"] for r in rows)
        lines.append(
            f"| column at rest, {col['steps']} steps (max abs u {_e(c['max_u'])} coupled, {_e(best['max_u'])} "
            f"segregated, m/s) | {col['steps']}, {_fmt(c['cpu_s'])} | {best['scheme']} | {best['iterations_total']} "
            f"| {_fmt(best['cpu_s'])} | {best['cpu_s'] / c['cpu_s']:.3g} | - | {done} of {len(rows)} |"
        )
    return lines


def _history(points: dict) -> str:
    items = sorted((int(k), v) for k, v in points.items())
    return ", ".join(f"{k}: {r:.1e}" + ("" if math.isnan(e) else f" ({e:.1e})") for k, (r, e) in items)


def _orders(info: dict) -> str:
    return ", ".join(f"{k} {v['choice']}" for k, v in info.items())


def render(results: dict) -> str:
    """The markdown fragment: machine, method, one table per case, residual histories."""
    lines = [
        SECTION_HEADING,
        "",
        f"Generated by `bench/bench_segregated.py` on {results['date']} (wall time {results['wall_s']:.0f} s):",
        "",
        "```sh",
        results["command"],
        "```",
        "",
        *machine_lines(results["machine"]),
        "",
        f"Tolerance: `||S (K x - b)||_2 / ||S b||_2 < {TOL:g}` on the full coupled system K (S: every row divided "
        f"by its largest entry), at most {MAX_OUTER} outer iterations. Relaxation a/b: alpha_u = a, alpha_p = b "
        "(SIMPLEC: alpha_p = 1; PISO: two correctors, no relaxation). Segregated linear solves: sparse LU "
        "(SuperLU, the fill-reducing order with the smaller fill of nested dissection and MMD_AT_PLUS_A), "
        "factors kept while the matrix is unchanged, so an outer iteration of a linear case is two triangular "
        "solves and a few products; with inertia it is an assembly, two factorisations and the solves. "
        "CPU s / it: median over the outer iterations (the residual check excluded; it is in the total); total: "
        "median of up to 3 runs (one run above 2 CPU s). "
        "Coupled (linear): median of 3 fresh sweeps (assembly + LU + fluxes); with inertia, Newton (and Picard) "
        "sweeps to the same tolerance. Error: max |u - u_coupled| / max |u_coupled|.",
        "",
    ]
    lines += summary_table(results) + [""]
    for result in results["steady"]:
        c = result["coupled"]
        lines += [
            f"### {result['case']} ({result['cells']} cells, {c['unknowns']} coupled unknowns)",
            "",
        ]
        if result.get("note"):
            lines += [result["note"], ""]
        if "error_vs_exact" in c:
            best = ranked(result["segregated"])[0]
            lines += [
                f"Error vs the exact two-layer profile: coupled {c['error_vs_exact']:.2e}, best segregated "
                f"({best['scheme']}) {best.get('error_vs_exact', math.nan):.2e}.",
                "",
            ]
        lines += steady_table(result) + [""]
        pieces = [r for r in result["segregated"] if "pieces_cpu" in r]
        if pieces:
            a = statistics.median(r["pieces_cpu"]["assembly"] for r in pieces)
            f = statistics.median(r["pieces_cpu"]["factorisations"] for r in pieces)
            lines += [
                f"Per outer iteration (median over the schemes): assembly {a:.3g} CPU s, two factorisations "
                f"{f:.3g} CPU s, the rest the solves and the flux update.",
                "",
            ]
        clipped = [f"{r['scheme']} {r['clipped']}" for r in result["segregated"] if r["clipped"]]
        if clipped:
            lines += [f"SIMPLEC rows whose row sum was raised to 1e-3 of the diagonal: {', '.join(clipped)}.", ""]
    if "ratio_scan" in results:
        scan = results["ratio_scan"]
        lines += [
            f"### Stiff block over the viscosity ratio ({scan['cells']} cells, {scan['scheme']}, "
            f"{scan['max_outer']} outer iterations)",
            "",
            "The Stokes cavity with the block 0.25 < x < 0.75, 0.25 < y < 0.5 `ratio` times more viscous "
            f"(ratio 1: the plain cavity); the outer iterations continue past {TOL:g}.",
            "",
            *ratio_table(scan),
            "",
        ]
    if "column" in results:
        col, cfg = results["column"], COLUMN
        lines += [
            f"### Two-phase column at rest ({col['cells']} cells, {col['steps']} steps of {cfg['dt']} s)",
            "",
            f"{cfg['nx']} x {cfg['ny']} cells, {cfg['width']} x {cfg['height']} m, rho {cfg['rho']} kg/m^3, eta "
            f"{COLUMN_ETA} Pa s (ratio {COLUMN_ETA[0] / COLUMN_ETA[1]:.0e}), a sharp step at y = {cfg['fill']} m, "
            "no-slip walls, p = 0 on top, from rest with p = 0. The matrix is the same every step: the coupled "
            "solve factorises once and then reuses the factors (GMRES), the segregated solvers factorise once.",
            "",
            *column_table(col),
            "",
        ]
    lines += [
        "### Residual histories",
        "",
        "Outer iteration: residual (max err vs coupled).",
        "",
        "| case | scheme | history |",
        "|---|---|---|",
    ]
    for result in results["steady"]:
        for row in ranked(result["segregated"]):
            lines.append(f"| {result['case']} | {row['scheme']} | {_history(row['history'])} |")
    if "ratio_scan" in results:
        for row in results["ratio_scan"]["rows"]:
            lines.append(f"| stiff block {row['ratio']:.0e} | {row['scheme']} | {_history(row['history'])} |")
    if "column" in results:
        for row in results["column"]["segregated"]:
            lines.append(f"| column, step 1 | {row['scheme']} | {_history(row['history_first_step'])} |")
    lines += [
        "",
        "Orders chosen for the segregated solves: "
        + "; ".join(f"{r['case']}: {_orders(r['orders'])}" for r in results["steady"])
        + ".",
    ]
    return "\n".join(lines) + "\n"


def build_cases(tmp: Path, names: list[str], quick: bool) -> tuple[list[Case], dict]:
    """The steady cases selected by ``names`` and the silo's mesh description."""
    cases: list[Case] = []
    meta: dict = {}
    few = [Scheme("SIMPLE", 0.7, 0.3), Scheme("SIMPLE", 0.9, 0.1), Scheme("SIMPLEC", 0.9, 1.0)]
    few.append(Scheme("SIMPLEC", 0.95, 1.0))
    if "cavity" in names:
        for n in (16,) if quick else (32, 64):
            cases.append(Case(f"cavity Stokes {n}^2", cavity(tmp, n, False)))
        cases.append(Case(f"cavity Re 100 {16 if quick else 32}^2", cavity(tmp, 16 if quick else 32, True), True, few))
        if not quick:
            cases.append(Case("cavity Re 100 64^2", cavity(tmp, 64, True), True, [Scheme("SIMPLEC", 0.95, 1.0)]))
    if "channel" in names:
        for ratio in (1e6, 1e8):
            make, exact = channel(tmp, 16 if quick else 32, ratio)
            cases.append(Case(f"two-layer channel, ratio {ratio:.0e}", make, exact=exact))
    if "block" in names:
        cases.append(Case("stiff block 1e8, Stokes cavity", cavity(tmp, 16 if quick else 32, False, 1e8)))
    if "silo" in names:
        make, meta = silo(tmp, 1500 if quick else None)
        note = (
            f"`short-funnel` preset, {meta['cells']} Gmsh triangles, max non-orthogonality "
            f"{meta['max_nonorthogonality_deg']:.0f} deg, frozen viscosity 1e-2 ... 1e5 Pa s."
        )
        cases.append(Case("short-funnel silo, frozen eta", make, note=note))
    return cases, meta


def write_section(path: Path, text: str) -> None:
    """Replace this benchmark's level-2 section of ``path`` (appended if absent) with ``text``."""
    old = path.read_text() if path.exists() else ""
    path.write_text(replace_section(old, SECTION_HEADING, text))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="16^2 cavities, 16-cell channels, a 1500-cell silo, 3 steps")
    p.add_argument(
        "--out", type=Path, help="replace this benchmark's section of this markdown file (default: print it)"
    )
    p.add_argument("--json", type=Path, help="write the raw results here")
    p.add_argument("--cases", nargs="*", default=["cavity", "channel", "block", "ratios", "column", "silo"])
    p.add_argument("--from-json", type=Path, help="render the results of an earlier --json run instead of measuring")
    args = p.parse_args(argv)
    if args.from_json:
        text = render(json.loads(args.from_json.read_text()))
        if args.out:
            write_section(args.out, text)
        else:
            print(text)
        return 0
    start = time.perf_counter()
    tmp = Path(tempfile.mkdtemp(prefix="segbench"))
    results: dict[str, Any] = {"machine": machine_info(), "steady": []}

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    cases, meta = build_cases(tmp, args.cases, args.quick)
    results["silo_mesh"] = meta
    for case in cases:
        results["steady"].append(measure_steady(case, log))
    if "ratios" in args.cases:
        n = 16 if args.quick else 32
        ratios = [1.0, 1e2, 1e4, 1e6, 1e8]
        results["ratio_scan"] = measure_ratio_scan(
            tmp, n, ratios, Scheme("SIMPLEC", 0.9, 1.0), 1000 if args.quick else 4000, log
        )
    if "column" in args.cases:
        schemes = SIMPLE_SCAN + SIMPLEC_SCAN + [PISO]
        results["column"] = measure_column(column(tmp), 3 if args.quick else 10, schemes, log)
    results["machine"]["load_average_end"] = _load_average()
    results["wall_s"] = time.perf_counter() - start
    results["date"] = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    results["command"] = command_line(sys.argv[1:] if argv is None else argv, __file__)
    text = render(results)
    if args.json:
        args.json.write_text(json.dumps(results, indent=1, default=str))
    if args.out:
        write_section(args.out, text)
    else:
        print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
