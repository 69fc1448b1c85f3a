"""Benchmark: the flow solver written as FiPy terms joined with ``&`` vs the assembled operators.

Design question (``docs/flow_formulations.md``): could :class:`fipyseg.physics.flow.NavierStokes`
be "written as FiPy equations"? This script builds the best FiPy-terms formulation found
in the time box (:class:`FiPyTermsStokes`) and runs it and the existing solver on the same
structured-quad meshes (``ColumnGeometry`` + ``make_mesh``, the Gmsh2D meshes the tests use):

1. lid-driven cavity, Re = 100 (Picard inertia for the FiPy terms, Newton for the existing
   solver) and Re -> 0 (Stokes), RMS of u on the vertical centreline vs Ghia et al. (1982);
2. two-phase column at rest (1450 / 1.2 kg/m^3, 1e3 / 1.8e-5 Pa s, sharp step at y = h),
   10 steps of 0.1 s: max|u| and the pressure error vs rho g (h - y);
3. two-layer Poiseuille, viscosity ratio 1e6, 16 and 32 cells across: max error / u_max;
4. viscosity ratio 1e8 (a stiff block in the Stokes cavity): does the LU solve, residual, time.

FiPy-terms formulation, per velocity component ``u_i`` and pressure ``p`` (CellVariables)::

    TransientTerm(rho, var=u_i) [+ CentralDifferenceConvectionTerm(rho_f u*_f, var=u_i)]
        == DiffusionTerm(eta_f, var=u_i) - CentralDifferenceConvectionTerm(e_i, var=p) + rho g_i
           [+ explicit transpose term div(eta grad u*^T)]
    CentralDifferenceConvectionTerm(e_x, var=u) + CentralDifferenceConvectionTerm(e_y, var=v)
        - DiffusionTerm(tau_f, var=p) [+ div(tau_f rho_f g)] == 0          (Brezzi-Pitkaranta)

with ``tau = c h^2 / eta`` (``c`` = ``tau_scale``), ``u*`` the last sweep. Boundary conditions
through constraints: ``u.constrain`` on walls and lid; ``p.faceGrad.constrain(0)`` on walls
(``wall_pressure="extrapolate"``: the wall-face pressure is the cell value; without it FiPy's
default no-flux convection BC drops the wall face from the pressure gradient, i.e. p_wall = 0);
open faces ``p.constrain(p0)`` and ``u.faceGrad.constrain(0)``. ``balanced=True`` adds the
body force to the stabilisation flux (an explicit FiPy face divergence). A reference cell pins
the pressure level when no face fixes it (``ImplicitSourceTerm`` with a penalty in one cell).

Run::

    OMP_NUM_THREADS=1 PATH=$PWD/.venv/bin:$PATH .venv/bin/python bench/bench_flow_formulations.py
    .venv/bin/python bench/bench_flow_formulations.py --quick --out /tmp/flow.md --json /tmp/flow.json

It prints the tables, writes the raw results as JSON and replaces its own section of
``docs/flow_formulations.md`` (``--out``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import fipy as fp
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_species import machine_info, replace_section  # noqa: E402

from fipyseg.cases.cavity import ghia_re100_rms  # noqa: E402
from fipyseg.core.fields import FieldRegistry  # noqa: E402
from fipyseg.core.submodel import Submodel  # noqa: E402
from fipyseg.geometry import ColumnGeometry, SiloMesh, make_mesh  # noqa: E402
from fipyseg.physics.flow import NavierStokes, PressureBC, VelocityBC  # noqa: E402
from fipyseg.verification import two_layer_poiseuille  # noqa: E402

SECTION_HEADING = "## Measurements (bench/bench_flow_formulations.py)"
DOC_TITLE = "# Flow solver formulations: FiPy terms vs assembled operators"
G = 9.81


# -- meshes and the existing solver ------------------------------------------------------------
def rectangle(tmp: Path, height: float, width: float, ny: int, nx: int) -> SiloMesh:
    return make_mesh(ColumnGeometry(height, width, ny, nx), tmp / f"rect_{ny}x{nx}_{height}_{width}")


class _Properties(Submodel):
    """Fixed density and viscosity fields for the existing solver."""

    provides = ("density", "viscosity")

    def __init__(self, rho: Callable, eta: Callable) -> None:
        super().__init__()
        self.rho, self.eta = rho, eta

    def setup(self, mesh: Any, fields: Any, context: dict) -> None:
        super().setup(mesh, fields, context)
        x, y = mesh.mesh.cellCenters.value
        fields.provide("density", fp.CellVariable(mesh=mesh.mesh, value=self.rho(x, y)), "bench")
        fields.provide("viscosity", fp.CellVariable(mesh=mesh.mesh, value=self.eta(x, y)), "bench")


def existing(silo: SiloMesh, rho: Callable | None = None, eta: Callable | None = None, **kwargs: Any) -> NavierStokes:
    fields = FieldRegistry(silo)
    if rho is not None:
        _Properties(rho, eta).setup(silo, fields, {})
    ns = NavierStokes(**kwargs)
    ns.setup(silo, fields, {})
    ns.link()
    return ns


def existing_steady(ns: NavierStokes, tol: float = 1e-10, max_sweeps: int = 30) -> tuple[int, float]:
    """Sweeps to ``tol`` and the mean wall time of one sweep (assembly + LU)."""
    times: list[float] = []
    while len(times) < max_sweeps:
        start = time.perf_counter()
        change = ns.sweep(math.inf)
        times.append(time.perf_counter() - start)
        if change < tol:
            break
    return len(times), float(np.mean(times))


# -- the FiPy-terms formulation ----------------------------------------------------------------
class FiPyTermsStokes:
    """Coupled (u, v, p) written as FiPy terms joined with ``&``, solved by FiPy's scipy LU.

    ``walls``: list of (face mask, (u, v)) velocity constraints; ``open_faces``: list of
    (face mask, p) pressure constraints with zero normal velocity gradient.
    """

    def __init__(
        self,
        mesh: Any,
        rho: np.ndarray,
        eta: np.ndarray,
        *,
        walls: list,
        open_faces: list = (),
        gravity: float = 0.0,
        body_force: tuple[float, float] = (0.0, 0.0),
        tau_scale: float = 0.25,
        wall_pressure: str = "extrapolate",
        balanced: bool = False,
        inertia: bool = False,
        transpose: bool = False,
        nonconservative: bool = True,
        transient: bool = False,
        face_viscosity: str = "harmonic",
        solver: str = "fipy",
    ) -> None:
        self.mesh, self.solver_kind = mesh, solver
        self.inertia, self.transpose = inertia, transpose
        nc = mesh.numberOfCells
        self.u = fp.CellVariable(mesh=mesh, name="u", value=0.0, hasOld=transient)
        self.v = fp.CellVariable(mesh=mesh, name="v", value=0.0, hasOld=transient)
        self.p = fp.CellVariable(mesh=mesh, name="p", value=0.0, hasOld=transient)
        self.rho = fp.CellVariable(mesh=mesh, value=rho)
        self.eta = fp.CellVariable(mesh=mesh, value=eta)
        if face_viscosity == "harmonic":
            self.eta_f = self.eta.harmonicFaceValue
        else:
            self.eta_f = self.eta.arithmeticFaceValue
        rho_f = self.rho.arithmeticFaceValue
        h2 = fp.FaceVariable(mesh=mesh, value=np.asarray(mesh._cellDistances) ** 2)
        # tau from the face viscosity and the cell distance (2x for the half distance at a boundary)
        ext = np.asarray(mesh.exteriorFaces)
        h2.setValue(np.where(ext, 4.0, 1.0) * np.asarray(h2.value))
        self.tau_f = tau_scale * h2 / self.eta_f
        constrained = np.zeros(mesh.numberOfFaces, dtype=bool)
        for mask, (uw, vw) in walls:
            self.u.constrain(uw, where=mask)
            self.v.constrain(vw, where=mask)
            constrained |= mask
            if wall_pressure == "extrapolate":
                self.p.faceGrad.constrain([[0.0], [0.0]], where=mask)
        pinned = False
        for mask, p0 in open_faces:
            self.p.constrain(p0, where=mask)
            self.u.faceGrad.constrain([[0.0], [0.0]], where=mask)
            self.v.faceGrad.constrain([[0.0], [0.0]], where=mask)
            pinned = True
        ex, ey = (1.0, 0.0), (0.0, 1.0)
        gx, gy = body_force[0], body_force[1] - gravity
        self.uf = fp.FaceVariable(mesh=mesh, rank=1, value=0.0)  # lagged face velocity
        self.src_u = fp.CellVariable(mesh=mesh, value=0.0)  # lagged explicit sources
        self.src_v = fp.CellVariable(mesh=mesh, value=0.0)
        cdc = fp.CentralDifferenceConvectionTerm
        mom = []
        for var, e, g, src in ((self.u, ex, gx, self.src_u), (self.v, ey, gy, self.src_v)):
            lhs = fp.TransientTerm(coeff=self.rho, var=var) if transient else 0
            if inertia:
                lhs = lhs + cdc(coeff=rho_f * self.uf, var=var)
                if nonconservative:  # rho u.grad u = div(rho u u) - u div(rho u): the flux u*_f is not solenoidal
                    lhs = lhs - fp.ImplicitSourceTerm(coeff=(rho_f * self.uf).divergence, var=var)
            rhs = fp.DiffusionTerm(coeff=self.eta_f, var=var) - cdc(coeff=[[e[0]], [e[1]]], var=self.p)
            rhs = rhs + self.rho * g + src
            mom.append(rhs == lhs if transient or inertia else rhs == 0)
        cont = (
            cdc(coeff=[[1.0], [0.0]], var=self.u)
            + cdc(coeff=[[0.0], [1.0]], var=self.v)
            - fp.DiffusionTerm(coeff=self.tau_f, var=self.p)
        )
        if balanced and (gx or gy):
            gvec = fp.FaceVariable(mesh=mesh, rank=1, value=np.array([[gx], [gy]]) * np.ones(mesh.numberOfFaces))
            # the stabilisation flux tau (grad p - rho g): rho g part explicit (it is known)
            cont = (
                cont
                + (self.tau_f * rho_f * gvec * (~mesh.exteriorFaces | constrained_open(mesh, open_faces))).divergence
            )
        if not pinned:
            ref = np.zeros(nc)
            ref[int(np.argmin(np.asarray(mesh.cellCenters.value[0]) + np.asarray(mesh.cellCenters.value[1])))] = 1.0
            scale = float(np.max(np.asarray(self.tau_f.value)))
            cont = cont + fp.ImplicitSourceTerm(coeff=fp.CellVariable(mesh=mesh, value=ref * scale), var=self.p)
        self.equation = mom[0] & mom[1] & (cont == 0)
        self.solve_times: list[float] = []

    def _update_lagged(self) -> None:
        if self.inertia:
            self.uf.setValue(np.array([self.u.faceValue.value, self.v.faceValue.value]))
        if self.transpose:
            gu, gv = np.asarray(self.u.faceGrad.value), np.asarray(self.v.faceGrad.value)
            eta_f = np.asarray(self.eta_f.value)
            fx = fp.FaceVariable(mesh=self.mesh, rank=1, value=eta_f * np.array([gu[0], gv[0]]))
            fy = fp.FaceVariable(mesh=self.mesh, rank=1, value=eta_f * np.array([gu[1], gv[1]]))
            self.src_u.setValue(fx.divergence.value)
            self.src_v.setValue(fy.divergence.value)

    def sweep(self, dt: float | None = None) -> float:
        """One linear solve about the last sweep; max|du| / max(max|u|, 1e-30)."""
        self._update_lagged()
        before = np.array([self.u.value, self.v.value])
        start = time.perf_counter()
        if self.solver_kind == "fipy":
            self.equation.sweep(dt=dt, solver=fp.LinearLUSolver(tolerance=1e-14, iterations=10))
        else:  # FiPy's matrix, solved like the existing solver (row equilibration + SuperLU)
            self.equation.cacheMatrix()
            self.equation.cacheRHSvector()
            self.equation.sweep(dt=dt, solver=fp.LinearLUSolver(tolerance=1e300, iterations=1))
            x = row_scaled_lu(self.matrix(), self.rhs())
            n = self.mesh.numberOfCells
            self.u.setValue(x[:n])
            self.v.setValue(x[n : 2 * n])
            self.p.setValue(x[2 * n :])
        self.solve_times.append(time.perf_counter() - start)
        after = np.array([self.u.value, self.v.value])
        return float(np.abs(after - before).max() / max(np.abs(after).max(), 1e-30))

    def matrix(self) -> sp.csr_matrix:
        return self.equation.matrix.matrix.tocsr()

    def rhs(self) -> np.ndarray:
        return np.asarray(self.equation.RHSvector)

    def relative_residual(self, dt: float | None = None) -> float:
        """||A x - b|| / ||b|| of the linear system of the current state (re-assembled)."""
        self.equation.cacheMatrix()
        self.equation.cacheRHSvector()
        vec = self.equation.justResidualVector(dt=dt)
        b = self.rhs()
        return float(np.linalg.norm(vec) / max(np.linalg.norm(b), 1e-300))

    def advance(self) -> None:
        for var in (self.u, self.v, self.p):
            var.updateOld()


def constrained_open(mesh: Any, open_faces: list) -> np.ndarray:
    mask = np.zeros(mesh.numberOfFaces, dtype=bool)
    for m, _ in open_faces:
        mask |= m
    return mask


def row_scaled_lu(matrix: sp.csr_matrix, rhs: np.ndarray) -> np.ndarray:
    scale = 1.0 / np.maximum(abs(matrix).max(axis=1).toarray().ravel(), 1e-300)
    return spla.splu((sp.diags(scale) @ matrix).tocsc(), permc_spec="COLAMD").solve(scale * rhs)


def fipy_steady(model: FiPyTermsStokes, tol: float = 1e-10, max_sweeps: int = 200) -> int:
    for sweeps in range(1, max_sweeps + 1):
        if model.sweep() < tol:
            return sweeps
    return max_sweeps


# -- case 1: cavity ----------------------------------------------------------------------------
def centreline_rms(silo: SiloMesh, u: np.ndarray) -> float:
    """RMS of u on x = 0.5 against Ghia et al. (Re = 100), as the cavity scene reports it."""
    return ghia_re100_rms(silo, np.vstack([u, np.zeros_like(u)]))


def centreline_diff(mesh: Any, u1: np.ndarray, u2: np.ndarray, n: int) -> float:
    x = np.asarray(mesh.cellCenters.value[0])
    column = np.abs(x - 0.5) < 0.6 / n
    return float(np.sqrt(np.mean((u1[column] - u2[column]) ** 2)))


def cavity_walls(silo: SiloMesh) -> list:
    return [(np.asarray(silo.boundaries["wall"]), (0.0, 0.0)), (np.asarray(silo.boundaries["top"]), (1.0, 0.0))]


def case_cavity(tmp: Path, sizes: list[int], tau_scales: list[float]) -> list[dict]:
    rows = []
    for n in sizes:
        silo = rectangle(tmp, 1.0, 1.0, n, n)
        for re, inertia in ((100, True), (0, False)):
            ns = existing(silo, bcs=[VelocityBC("top", 1.0, 0.0)], inertia=inertia, viscosity=0.01, gravity=0.0)
            start = time.perf_counter()
            sweeps, per = existing_steady(ns)
            rows.append(
                dict(
                    case="cavity",
                    n=n,
                    Re=re,
                    formulation="assembled (Rhie-Chow)",
                    tau_scale=None,
                    rms=centreline_rms(silo, np.asarray(ns.velocity.value[0])),
                    sweeps=sweeps,
                    s_per_sweep=per,
                    total_s=time.perf_counter() - start,
                )
            )
            print(rows[-1], flush=True)
            for c in tau_scales:
                nc = silo.mesh.numberOfCells
                model = FiPyTermsStokes(
                    silo.mesh, np.ones(nc), np.full(nc, 0.01), walls=cavity_walls(silo), tau_scale=c, inertia=inertia
                )
                start = time.perf_counter()
                sweeps = fipy_steady(model) if inertia else (model.sweep(), 1)[1]
                rows.append(
                    dict(
                        case="cavity",
                        n=n,
                        Re=re,
                        formulation="FiPy terms (BP)",
                        tau_scale=c,
                        rms=centreline_rms(silo, np.asarray(model.u.value)),
                        sweeps=sweeps,
                        rms_vs_assembled=centreline_diff(
                            silo.mesh, np.asarray(model.u.value), np.asarray(ns.velocity.value[0]), n
                        ),
                        s_per_sweep=float(np.mean(model.solve_times)),
                        total_s=time.perf_counter() - start,
                        residual=model.relative_residual(),
                    )
                )
                print(rows[-1], flush=True)
    return rows


# -- case 2: two-phase column at rest ----------------------------------------------------------
COLUMN = dict(height=0.1, width=0.02, fill=0.06, ny=40, nx=8, dt=0.1, steps=10, rho=(1450.0, 1.2), eta=(1e3, 1.8e-5))


def column_props(silo: SiloMesh) -> tuple[Callable, Callable]:
    fill, (r1, r2), (e1, e2) = COLUMN["fill"], COLUMN["rho"], COLUMN["eta"]
    return (lambda x, y: np.where(y < fill, r1, r2)), (lambda x, y: np.where(y < fill, e1, e2))


def column_errors(silo: SiloMesh, u: np.ndarray, p: np.ndarray) -> dict:
    fill, r1 = COLUMN["fill"], COLUMN["rho"][0]
    y = np.asarray(silo.mesh.cellCenters.value[1])
    below = y < fill - 0.01
    return dict(
        max_u=float(np.abs(u).max()), p_error=float(np.abs(p - r1 * G * (fill - y))[below].max() / (r1 * G * fill))
    )


def case_column(tmp: Path, variants: list[dict]) -> list[dict]:
    from fipyseg.core.sweep import SweepManager, TimeControl

    c = COLUMN
    silo = rectangle(tmp, c["height"], c["width"], c["ny"], c["nx"])
    rho, eta = column_props(silo)
    rows = []
    ns = NavierStokes(gravity=G)
    manager = SweepManager(silo, [_Properties(rho, eta), ns], TimeControl(dt=c["dt"], adaptive=False))
    start = time.perf_counter()
    manager.run(c["dt"] * c["steps"])
    wall = time.perf_counter() - start
    rows.append(
        dict(
            case="column",
            formulation="assembled (Rhie-Chow)",
            t=manager.t,
            total_s=wall,
            s_per_solve=getattr(ns, "last_solve_time", float("nan")),
            **column_errors(silo, np.asarray(ns.velocity.value), np.asarray(ns.pressure.value)),
        )
    )
    print(rows[-1], flush=True)
    x, y = silo.mesh.cellCenters.value
    walls = [(np.asarray(silo.boundaries["wall"]), (0.0, 0.0))]
    top = [(np.asarray(silo.boundaries["top"]), 0.0)]
    for opts in variants:
        kw = {k: v for k, v in opts.items() if k not in ("air_eta", "smooth")}
        r_c, e_c = rho(x, y), eta(x, y)
        if opts.get("smooth") or opts.get("air_eta"):
            phi = 0.5 * (1 - np.tanh((y - c["fill"]) / 0.004)) if opts.get("smooth") else (y < c["fill"]) * 1.0
            air = opts.get("air_eta", c["eta"][1])
            r_c = c["rho"][1] + (c["rho"][0] - c["rho"][1]) * phi
            e_c = air + (c["eta"][0] - air) * phi
        model = FiPyTermsStokes(silo.mesh, r_c, e_c, walls=walls, open_faces=top, gravity=G, transient=True, **kw)
        start = time.perf_counter()
        ok = True
        try:
            for _ in range(c["steps"]):
                model.advance()
                model.sweep(dt=c["dt"])
        except Exception as err:  # a failed factorisation is a result here
            ok = repr(err)
        u = np.array([model.u.value, model.v.value])
        rows.append(
            dict(
                case="column",
                formulation="FiPy terms (BP)",
                **opts,
                ok=ok,
                total_s=time.perf_counter() - start,
                s_per_solve=float(np.mean(model.solve_times or [0])),
                **column_errors(silo, u, np.asarray(model.p.value)),
            )
        )
        print(rows[-1], flush=True)
    return rows


# -- case 3: two-layer Poiseuille, gravity driven down a vertical channel ------------------------
RATIO = 1e6


def poiseuille_exact(x: np.ndarray, width: float, ratio: float, force: float = 1.0) -> np.ndarray:
    """|v|(x) for eta = ratio (x < width/2), 1 above, no slip at 0 and width, body force ``force``."""
    return two_layer_poiseuille(x, width, width / 2, ratio, 1.0, force)


def case_poiseuille(tmp: Path, sizes: list[int], variants: list[dict], ratio: float = RATIO) -> list[dict]:
    rows = []
    width, length = 1.0, 0.5
    for n in sizes:
        silo = rectangle(tmp, length, width, 4, n)
        x, y = silo.mesh.cellCenters.value
        exact = -poiseuille_exact(np.asarray(x), width, ratio)
        bottom = lambda xx, yy: yy < 1e-9 * length  # noqa: E731
        ns = existing(
            silo,
            rho=lambda xx, yy: np.ones_like(xx),
            eta=lambda xx, yy: np.where(xx < width / 2, ratio, 1.0),
            bcs=[PressureBC("top", 0.0), PressureBC(bottom, 0.0)],
            gravity=1.0,
        )
        start = time.perf_counter()
        sweeps, per = existing_steady(ns)
        v = np.asarray(ns.velocity.value)
        rows.append(
            dict(
                case="poiseuille",
                n=n,
                ratio=ratio,
                formulation="assembled (Rhie-Chow)",
                sweeps=sweeps,
                s_per_sweep=per,
                total_s=time.perf_counter() - start,
                error=float(np.abs(v[1] - exact).max() / np.abs(exact).max()),
                cross=float(np.abs(v[0]).max() / np.abs(exact).max()),
            )
        )
        print(rows[-1], flush=True)
        xf, yf = silo.mesh.faceCenters.value
        ext = np.asarray(silo.mesh.exteriorFaces)
        ends = ext & ((yf < 1e-9 * length) | (yf > length * (1 - 1e-9)))
        walls = [(ext & ~ends, (0.0, 0.0))]
        nc = silo.mesh.numberOfCells
        for opts in variants:
            model = FiPyTermsStokes(
                silo.mesh,
                np.ones(nc),
                np.where(np.asarray(x) < width / 2, ratio, 1.0),
                walls=walls,
                open_faces=[(ends, 0.0)],
                gravity=1.0,
                **opts,
            )
            start = time.perf_counter()
            sweeps = fipy_steady(model, max_sweeps=30) if opts.get("transpose") else (model.sweep(), 1)[1]
            v = np.array([model.u.value, model.v.value])
            rows.append(
                dict(
                    case="poiseuille",
                    n=n,
                    ratio=ratio,
                    formulation="FiPy terms (BP)",
                    **opts,
                    sweeps=sweeps,
                    s_per_sweep=float(np.mean(model.solve_times)),
                    total_s=time.perf_counter() - start,
                    residual=model.relative_residual(),
                    error=float(np.abs(v[1] - exact).max() / np.abs(exact).max()),
                    cross=float(np.abs(v[0]).max() / np.abs(exact).max()),
                )
            )
            print(rows[-1], flush=True)
    return rows


# -- case 4: a block 1e8 times more viscous in the Stokes cavity ---------------------------------
def strain_rate(mesh: Any, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    gu = np.asarray(fp.CellVariable(mesh=mesh, value=u).grad.value)
    gv = np.asarray(fp.CellVariable(mesh=mesh, value=v).grad.value)
    return np.sqrt(2 * gu[0] ** 2 + 2 * gv[1] ** 2 + (gu[1] + gv[0]) ** 2)


def case_stiff_block(tmp: Path, n: int, ratio: float, variants: list[dict]) -> list[dict]:
    silo = rectangle(tmp, 1.0, 1.0, n, n)
    x, y = (np.asarray(a) for a in silo.mesh.cellCenters.value)
    block = (x > 0.25) & (x < 0.75) & (y > 0.25) & (y < 0.5)
    core = (x > 0.3) & (x < 0.7) & (y > 0.3) & (y < 0.45)
    eta = np.where(block, 0.01 * ratio, 0.01)
    rows = []
    ns = existing(
        silo,
        rho=lambda xx, yy: np.ones_like(xx),
        eta=lambda xx, yy: np.where((xx > 0.25) & (xx < 0.75) & (yy > 0.25) & (yy < 0.5), 0.01 * ratio, 0.01),
        bcs=[VelocityBC("top", 1.0, 0.0)],
        gravity=0.0,
    )
    start = time.perf_counter()
    sweeps, per = existing_steady(ns, tol=1e-9, max_sweeps=10)
    s = np.asarray(ns.shear_rate.value)
    vel = np.asarray(ns.velocity.value)
    res = ns.residual(vel, np.asarray(ns.pressure.value))
    rows.append(
        dict(
            case="stiff block",
            n=n,
            ratio=ratio,
            formulation="assembled (Rhie-Chow)",
            sweeps=sweeps,
            s_per_sweep=per,
            total_s=time.perf_counter() - start,
            strain_core_over_outside=float(np.median(s[core]) / np.median(s[~block])),
            residual_max_abs=float(np.abs(res).max()),
        )
    )
    print(rows[-1], flush=True)
    for opts in variants:
        model = FiPyTermsStokes(silo.mesh, np.ones_like(x), eta, walls=cavity_walls(silo), **opts)
        start = time.perf_counter()
        ok: Any = True
        try:
            sweeps = fipy_steady(model, tol=1e-9, max_sweeps=10) if opts.get("transpose") else (model.sweep(), 1)[1]
        except Exception as err:
            ok, sweeps = repr(err), 0
        u, v = np.asarray(model.u.value), np.asarray(model.v.value)
        s = strain_rate(silo.mesh, u, v)
        rows.append(
            dict(
                case="stiff block",
                n=n,
                ratio=ratio,
                formulation="FiPy terms (BP)",
                **opts,
                ok=ok,
                sweeps=sweeps,
                s_per_sweep=float(np.mean(model.solve_times or [0])),
                total_s=time.perf_counter() - start,
                finite=bool(np.all(np.isfinite(u))),
                residual=model.relative_residual(),
                strain_core_over_outside=float(np.median(s[core]) / np.median(s[~block])),
            )
        )
        print(rows[-1], flush=True)
    return rows


# -- output ------------------------------------------------------------------------------------
def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return "-" if math.isnan(value) else f"{value:.3g}"
    return "-" if value is None else str(value)


def table(rows: list[dict], columns: list[tuple[str, str]]) -> list[str]:
    out = ["| " + " | ".join(title for _, title in columns) + " |", "|" + "---|" * len(columns)]
    for row in rows:
        out.append("| " + " | ".join(_fmt(row.get(key)) for key, _ in columns) + " |")
    return out


def options(row: dict) -> str:
    keys = ("tau_scale", "wall_pressure", "balanced", "transpose", "solver", "air_eta", "smooth")
    return ", ".join(f"{k}={row[k]}" for k in keys if k in row and row[k] is not None) or "-"


def render(results: dict) -> str:
    m = results["machine"]
    lines = [
        SECTION_HEADING,
        "",
        f"Machine: {m['cpu']}, nproc {m['nproc']}, {m['memory_gib']} GiB; Python {m['python']}, NumPy "
        f"{m['numpy']}, SciPy {m['scipy']}, FiPy {m['fipy']} ({m['fipy_solver_suite']}), "
        f"OMP_NUM_THREADS={m['omp_num_threads']}; fipyseg {m['fipyseg']}. Wall times, one core.",
        "Meshes: `ColumnGeometry` + `make_mesh` (Gmsh2D structured quads) for both formulations.",
        "",
    ]
    for row in sum((results.get(k, []) for k in ("cavity", "column", "poiseuille", "stiff")), []):
        row["options"] = options(row)
    if "cavity" in results:
        lines += [
            "### 1. Lid-driven cavity (RMS of u on x = 0.5 vs Ghia Re = 100)",
            "",
            "Re = 100: Newton inertia (assembled), Picard inertia with the conservative central",
            "convection term minus u div(rho u*) (FiPy terms), steady sweeps to max|du|/max|u| < 1e-10.",
            "Re = 0: Stokes, one solve; its RMS vs Ghia only compares the two formulations with each",
            "other (Ghia is Re = 100); `rms_vs_assembled` is the RMS difference of the two centrelines.",
            "",
        ]
        lines += table(
            results["cavity"],
            [
                ("n", "cells/side"),
                ("Re", "Re"),
                ("formulation", "formulation"),
                ("options", "options"),
                ("rms", "RMS vs Ghia"),
                ("rms_vs_assembled", "RMS vs assembled"),
                ("sweeps", "sweeps"),
                ("s_per_sweep", "s/sweep"),
                ("total_s", "total s"),
                ("residual", "lin. residual"),
            ],
        ) + [""]
    if "column" in results:
        c = COLUMN
        lines += [
            "### 2. Two-phase column at rest",
            "",
            f"{c['nx']} x {c['ny']} cells, {c['width']} x {c['height']} m, rho {c['rho']} kg/m^3 and eta "
            f"{c['eta']} Pa s with a sharp step at y = {c['fill']} m (unless `air_eta`/`smooth`: air "
            "viscosity raised / tanh profile over 4 mm), g = 9.81, no-slip walls, p = 0 on top, "
            f"{c['steps']} implicit steps of {c['dt']} s. p error: max |p - rho g (h - y)| / (rho g h) "
            "below y = h - 1 cm.",
            "",
        ]
        lines += table(
            results["column"],
            [
                ("formulation", "formulation"),
                ("options", "options"),
                ("max_u", "max abs u after 1 s (m/s)"),
                ("p_error", "p error"),
                ("s_per_solve", "s/solve"),
                ("total_s", "total s (10 steps)"),
            ],
        ) + [""]
    if "poiseuille" in results:
        lines += [
            "### 3. Two-layer Poiseuille, viscosity ratio 1e6",
            "",
            "Vertical channel 1 m wide (n cells across, 4 along), eta = 1e6 for x < 0.5, 1 above,",
            "rho = 1, g = 1 m/s^2 drives the flow, no-slip side walls, open ends p = 0 (du/dn = 0).",
            "`cross`: max|u_x| / max|v|. FiPy `transpose=True`: the lagged explicit transpose source,",
            "Picard sweeps (at most 30).",
            "",
        ]
        lines += table(
            results["poiseuille"],
            [
                ("n", "cells across"),
                ("formulation", "formulation"),
                ("options", "options"),
                ("error", "max err / u_max"),
                ("cross", "cross"),
                ("sweeps", "sweeps"),
                ("s_per_sweep", "s/sweep"),
                ("residual", "lin. residual"),
            ],
        ) + [""]
    if "stiff" in results:
        lines += [
            "### 4. Viscosity ratio 1e8: stiff block in the Stokes cavity",
            "",
            "32^2 Stokes cavity (eta 0.01), block 0.25 < x < 0.75, 0.25 < y < 0.5 with eta 1e6.",
            "`strain ratio`: median strain rate in the block core / outside (rigid block: ~1/ratio).",
            "Residual: assembled = max abs of its nonlinear residual; FiPy = ||Ax - b|| / ||b||.",
            "",
        ]
        rows = results["stiff"]
        for row in rows:
            row["resid"] = row.get("residual", row.get("residual_max_abs"))
        lines += table(
            rows,
            [
                ("formulation", "formulation"),
                ("options", "options"),
                ("ok", "solved"),
                ("resid", "residual"),
                ("strain_core_over_outside", "strain ratio"),
                ("sweeps", "sweeps"),
                ("s_per_sweep", "s/sweep"),
            ],
        ) + [""]
    return "\n".join(lines)


def write_markdown(path: Path, section: str) -> None:
    old = path.read_text() if path.exists() else ""
    if not old.strip():
        old = DOC_TITLE + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(replace_section(old, SECTION_HEADING, section))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "flow_formulations.md")
    p.add_argument("--json", type=Path, default=ROOT / "bench" / "results" / "flow_formulations.json")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--render-only", action="store_true")
    p.add_argument("--cases", nargs="*", default=["cavity", "column", "poiseuille", "stiff"])
    args = p.parse_args()
    if args.render_only:
        results = json.loads(args.json.read_text())
        write_markdown(args.out, render(results))
        return 0
    tmp = Path(tempfile.mkdtemp(prefix="flowbench"))
    results: dict[str, Any] = {"machine": machine_info()}
    if "cavity" in args.cases:
        results["cavity"] = case_cavity(tmp, [16] if args.quick else [32, 64], [0.25, 0.05, 0.01])
    if "column" in args.cases:
        variants = [
            dict(wall_pressure=w, balanced=b_, tau_scale=t)
            for w in ("omit", "extrapolate")
            for b_ in (False, True)
            for t in (0.25, 0.01)
        ]
        variants += [
            dict(wall_pressure="extrapolate", balanced=False, tau_scale=0.01, air_eta=1e-2),
            dict(wall_pressure="extrapolate", balanced=False, tau_scale=0.01, air_eta=1e-2, smooth=True),
            dict(wall_pressure="extrapolate", balanced=False, tau_scale=0.001, air_eta=1e-2, smooth=True),
        ]
        results["column"] = case_column(tmp, variants)
    if "poiseuille" in args.cases:
        variants = [dict(tau_scale=t) for t in (0.25, 0.01)] + [dict(tau_scale=0.01, transpose=True)]
        results["poiseuille"] = case_poiseuille(tmp, [16, 32], variants)
    if "stiff" in args.cases:
        variants = [dict(tau_scale=0.01, solver=s_) for s_ in ("fipy", "row-scaled")]
        variants += [dict(tau_scale=0.01, solver="fipy", transpose=True)]
        results["stiff"] = case_stiff_block(tmp, 32, 1e8, variants)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(results, indent=1, default=str))
    section = render(results)
    print(section)
    write_markdown(args.out, section)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
