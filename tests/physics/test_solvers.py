"""The linear-solver service (fipyseg.solvers): every backend against SciPy, the choice of backend, the flow.

PARDISO comes with fipyseg on x86-64 Linux: in CI (``CI=true``) its tests fail rather than skip
when it is missing there. PETSc's tests run where petsc4py is importable (``make petsc``).
"""

from __future__ import annotations

import math
import os
import platform

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from fipyseg.errors import SceneError
from fipyseg.geometry import make_mesh, preset_geometry
from fipyseg.physics.flow import SystemPattern, coupling_graph
from fipyseg.solvers import BACKENDS, DirectSolver, SolverService, register_backend, resolve_direct
from fipyseg.solvers.petsc import _parse_options
from fipyseg.solvers.superlu import SuperLU

from .test_flow import build, relative_divergence

PARDISO_EXPECTED = os.environ.get("CI") == "true" and platform.machine() == "x86_64"


def _usable(name: str) -> bool:
    if name == "pardiso" and PARDISO_EXPECTED:
        return True  # must be there: its tests fail otherwise
    return BACKENDS[name].is_available()


BACKEND_NAMES = [
    pytest.param(name, marks=pytest.mark.skipif(not _usable(name), reason=BACKENDS[name].unavailable_reason() or ""))
    for name in ("superlu", "pardiso", "petsc")
]


def _convection_diffusion(n: int, seed: int = 0) -> sp.csc_matrix:
    """An unsymmetric, diagonally weighted 2D five-point matrix (n^2 unknowns) with random coefficients."""
    rng = np.random.default_rng(seed)
    lap = sp.diags([-1.0, 2.0, -1.0], [-1, 0, 1], shape=(n, n))
    eye = sp.identity(n)
    conv = sp.diags([-0.4, 0.4], [-1, 1], shape=(n, n))
    a = sp.kron(lap, eye) + sp.kron(eye, lap) + sp.kron(conv, eye)
    return sp.csc_matrix(sp.diags(rng.uniform(0.5, 2.0, n * n)) @ a + 1e-3 * sp.identity(n * n))


@pytest.mark.parametrize("name", BACKEND_NAMES)
def test_each_backend_solves_like_scipy_and_keeps_its_analysis(name):
    solver = BACKENDS[name]()
    a = _convection_diffusion(30)
    b = np.random.default_rng(1).normal(size=a.shape[0])
    x = solver.factor(a).solve(b)
    reference = spla.spsolve(a, b)
    assert np.abs(a @ x - b).max() < 1e-13 * np.abs(b).max()
    assert np.abs(x - reference).max() < 1e-11 * np.abs(reference).max()
    # new values in the same pattern (another array object): analysed once, factorised twice
    twice = sp.csc_matrix((2.0 * a.data, a.indices.copy(), a.indptr.copy()), shape=a.shape)
    assert np.abs(solver.factor(twice).solve(b) - 0.5 * x).max() < 1e-11 * np.abs(x).max()
    assert solver.factorisations == 2 and solver.analyses == 1
    # another pattern is analysed anew
    solver.factor(_convection_diffusion(12))
    assert solver.analyses == 2
    assert solver.version()
    solver.close()


@pytest.mark.parametrize("name", [p for p in BACKEND_NAMES if p.values[0] != "superlu"])
def test_factors_replaced_by_a_later_factorisation_are_refused(name):
    solver = BACKENDS[name]()
    a = _convection_diffusion(8)
    first = solver.factor(a)
    solver.factor(2.0 * a)
    with pytest.raises(RuntimeError, match="replaced"):
        first.solve(np.ones(a.shape[0]))


@pytest.mark.parametrize("name", [p for p in BACKEND_NAMES if p.values[0] != "superlu"])
def test_the_analysis_does_not_depend_on_the_first_matrix(name):
    """What a resumed run relies on: factors of A2 are the same whichever matrix of the pattern came first."""
    a1 = _convection_diffusion(20, seed=3)
    a2 = a1.copy()
    a2.data *= 1.0 + 0.3 * np.random.default_rng(4).uniform(-1.0, 1.0, a2.nnz)
    b = np.random.default_rng(5).normal(size=a1.shape[0])
    after_a1 = BACKENDS[name]()
    after_a1.factor(a1)
    fresh = BACKENDS[name]()
    assert np.array_equal(after_a1.factor(a2).solve(b), fresh.factor(a2).solve(b))


@pytest.mark.parametrize("name", [p for p in BACKEND_NAMES if p.values[0] == "pardiso"])
def test_pardiso_gives_the_same_bits_in_every_process(name):
    """One MKL thread unless MKL_NUM_THREADS asks for more: its threaded factorisation varies in the last bits."""
    import subprocess
    import sys

    script = (
        "import hashlib, numpy as np, scipy.sparse as sp\n"
        "from fipyseg.solvers.pardiso import Pardiso\n"
        "n = 100; lap = sp.diags([-1.0, 2.0, -1.0], [-1, 0, 1], shape=(n, n)); eye = sp.identity(n)\n"
        "a = sp.csc_matrix(sp.kron(lap, eye) + sp.kron(eye, lap) + 1e-3 * sp.identity(n * n))\n"
        "a.data *= np.random.default_rng(0).uniform(0.5, 2.0, a.nnz)\n"
        "x = Pardiso().factor(a).solve(np.random.default_rng(1).standard_normal(n * n))\n"
        "print(hashlib.sha1(x.tobytes()).hexdigest())\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("MKL_NUM_THREADS", "OMP_NUM_THREADS")}
    runs = {
        subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True).stdout
        for _ in range(3)
    }
    assert len(runs) == 1


@pytest.mark.parametrize("name", BACKEND_NAMES)
def test_a_singular_matrix_is_an_error_not_a_result(name):
    a = _convection_diffusion(6).tolil()
    a[3, :] = 0.0
    with pytest.raises(RuntimeError):
        BACKENDS[name]().factor(sp.csc_matrix(a)).solve(np.ones(36))


def test_auto_takes_fipy_solvers_then_the_fastest_installed():
    first = next(n for n, cls in BACKENDS.items() if cls.is_available())
    assert resolve_direct("auto", {}) == first
    assert resolve_direct("auto", {"FIPY_SOLVERS": "scipy"}) == "superlu"
    assert resolve_direct("superlu", {"FIPY_SOLVERS": "petsc"}) == "superlu"  # a named backend wins
    if not BACKENDS["petsc"].is_available():
        with pytest.raises(SceneError, match=r"^FIPY_SOLVERS=petsc: .*petsc4py"):
            resolve_direct("auto", {"FIPY_SOLVERS": "petsc"})
    with pytest.raises(SceneError, match=r"^solver\.direct: unknown direct solver 'umfpack' \(allowed: auto, "):
        resolve_direct("umfpack", {})
    if PARDISO_EXPECTED:
        assert first == "pardiso"


def test_a_plugin_backend_is_picked_by_name():
    class Dense(DirectSolver):
        name = "dense_test"
        defaults = {"ordering": None}

        @classmethod
        def is_available(cls):
            return True

        @classmethod
        def version(cls):
            return "NumPy dense LU"

        def _factor(self, a, new_pattern):
            dense = a.toarray()

            class _F:
                shape = dense.shape

                def solve(self, b):
                    return np.linalg.solve(dense, b)

            return _F()

    saved = dict(BACKENDS)
    try:
        register_backend(Dense)
        assert list(BACKENDS)[-1] == "dense_test"  # last in the "auto" order
        service = SolverService("dense_test")
        solver = service.direct_solver(ordering="natural", diagonal_pivoting=True)  # options it lacks are dropped
        assert isinstance(solver, Dense) and solver.options == {"ordering": "natural"}
        a = _convection_diffusion(5)
        assert np.allclose(a @ solver.solve(a, np.ones(25)), 1.0)
        assert service.describe() == {"direct": "dense_test", "version": "NumPy dense LU"}
    finally:
        BACKENDS.clear()
        BACKENDS.update(saved)


def test_petsc_options_strings():
    assert _parse_options("-a 1 -b -c x -d -1e-3") == [("a", "1"), ("b", ""), ("c", "x"), ("d", "-1e-3")]
    assert _parse_options("") == []
    with pytest.raises(ValueError, match="'x' is not an option"):
        _parse_options("x 1")


def test_unknown_backend_options_are_refused():
    allowed = r"\(allowed: diagonal_pivoting, ordering\)"
    with pytest.raises(ValueError, match=r"superlu: unknown option\(s\) colour " + allowed):
        SuperLU(colour="blue")


def _funnel(tmp_path):
    silo = make_mesh(preset_geometry("short-funnel", "coarse"), tmp_path / "funnel")
    y = silo.mesh.cellCenters.value[1]
    eta0 = np.where(y < np.quantile(y, 0.7), 10 ** np.random.default_rng(0).uniform(2, 5, y.size), 1e-2)
    props = {"rho": lambda x, y: np.where(y < np.quantile(y, 0.7), 1450.0, 1.2), "eta": lambda x, y: eta0}
    return silo, props, eta0


@pytest.mark.parametrize("name", [p for p in BACKEND_NAMES if p.values[0] != "superlu"])
@pytest.mark.parametrize("ordering", ["nested_dissection", "COLAMD"])
def test_every_backend_gives_the_flow_of_superlu(tmp_path, name, ordering):
    silo, props, eta0 = _funnel(tmp_path)
    solutions = {}
    for solver in ("superlu", name):
        ns = build(silo, **props, outlet_velocity=0.01, slip_length=0.002, lu_ordering=ordering, linear_solver=solver)
        assert ns.backend == solver
        ns.sweep(math.inf)
        assert relative_divergence(ns) < 1e-12
        solutions[solver] = np.r_[ns.velocity.value.ravel(), ns.pressure.value]
    scale = np.abs(solutions["superlu"]).max()
    assert np.abs(solutions[name] - solutions["superlu"]).max() < 1e-10 * scale
    # reused factors after a 1 % change of the viscosity: GMRES within its 12 iterations
    y = silo.mesh.cellCenters.value[1]
    ns.viscosity_field.setValue(eta0 * (1 + 0.01 * np.sin(y * 300)))
    ns.sweep(math.inf)
    assert ns.factorisations == 1 and 1 < ns.last_linear_iterations <= 12


def test_the_flow_refuses_a_backend_that_is_not_installed(tmp_path, monkeypatch):
    silo, props, _ = _funnel(tmp_path)
    monkeypatch.setattr(BACKENDS["petsc"], "is_available", classmethod(lambda cls: False))
    with pytest.raises(SceneError, match=r"^flow\.linear_solver: the 'petsc' solver cannot be used here"):
        build(silo, **props, outlet_velocity=0.01, linear_solver="mumps")


def test_system_pattern_holds_the_blocks_and_grows_when_it_must(tmp_path):
    silo, props, _ = _funnel(tmp_path)
    ns = build(silo, **props, outlet_velocity=0.01, slip_length=0.002)
    nc = ns.n_cells
    graph = coupling_graph(silo.mesh)
    assert (graph != graph.T).nnz == 0 and np.all(graph.diagonal() == 1)
    rng = np.random.default_rng(3)
    # blocks on a subset of the pattern: one block with a few entries of the graph
    g = graph.tocoo()
    pick = rng.choice(g.nnz, 200, replace=False)
    blocks = {
        (0, 0): sp.csr_matrix(sp.diags(rng.uniform(1, 2, nc))),
        (2, 1): sp.csr_matrix((rng.normal(size=200), (g.row[pick], g.col[pick])), shape=(nc, nc)),
    }
    perm = rng.permutation(3 * nc)
    scale = rng.uniform(0.5, 2.0, 3 * nc)
    pattern = SystemPattern(graph, nc, perm)
    size = pattern.size
    assert size == 9 * graph.nnz

    def direct(blocks):
        full = sp.bmat([[blocks.get((i, j), sp.csr_matrix((nc, nc))) for j in range(3)] for i in range(3)])
        return (sp.diags(scale) @ full).tocsr()[perm][:, perm]

    assert abs(pattern.matrix(blocks, scale) - direct(blocks)).max() == 0.0
    # the same blocks with fewer entries (a zero dropped): the pattern holds
    blocks[(2, 1)] = sp.csr_matrix((rng.normal(size=150), (g.row[pick[:150]], g.col[pick[:150]])), shape=(nc, nc))
    assert abs(pattern.matrix(blocks, scale) - direct(blocks)).max() == 0.0
    assert pattern.growths == 0 and pattern.size == size
    # an entry between cells that do not couple: the pattern grows, the matrix stays exact
    far = int(np.argmax(np.hypot(*(ns.xc - ns.xc[:, :1]))))
    assert graph[0, far] == 0
    blocks[(1, 2)] = sp.csr_matrix(([5.0], ([0], [far])), shape=(nc, nc))
    assert abs(pattern.matrix(blocks, scale) - direct(blocks)).max() == 0.0
    assert pattern.growths == 1 and pattern.size == size + 18  # the pair of cells, both ways, 3 x 3 each
    # the flow's own blocks stay inside the pattern, and its solver analyses the pattern once
    ns.p["lu_reuse"] = False
    ns.sweep(math.inf)
    ns.sweep(math.inf)
    assert ns._pattern.growths == 0 and ns._pattern.size == 9 * graph.nnz
    assert ns.solver.direct.analyses == 1 and ns.solver.direct.factorisations == 2


def test_the_command_line_refuses_an_unusable_solver_and_a_run_records_its_own(capsys, tmp_path, monkeypatch):
    import json

    from cli_errors import one_line_error

    from fipyseg.cli import main

    monkeypatch.setattr(BACKENDS["petsc"], "is_available", classmethod(lambda cls: False))
    monkeypatch.setattr(BACKENDS["petsc"], "unavailable_reason", classmethod(lambda cls: "petsc4py is not importable"))
    out = tmp_path / "run"
    base = ["run", "sheared-column", "--out", str(out), "--no-progress", "--set", "time.t_end=0.01"]
    one_line_error(capsys, [*base, "--set", "solver.direct=petsc"], "solver.direct", "petsc4py")
    one_line_error(capsys, [*base, "--set", "solver.direct=umfpack"], "solver.direct", "'superlu'")
    one_line_error(capsys, [*base, "--set", "solver.petsc_options=x"], "solver.petsc_options")
    assert not out.exists()
    assert main([*base, "--set", "solver.direct=superlu", "--set", "output.figures=false"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["linear_solver"]["direct"] == "superlu"
    assert summary["linear_solver"]["version"].startswith("SciPy ")


def test_mumps_for_the_flow_needs_a_petsc_with_mumps(monkeypatch):
    from fipyseg.scene import load_scene
    from fipyseg.solvers.petsc import Petsc

    monkeypatch.setattr(Petsc, "is_available", classmethod(lambda cls: True))
    monkeypatch.setattr(Petsc, "has_package", classmethod(lambda cls, name: False))
    with pytest.raises(SceneError, match=r"^flow\.linear_solver: 'mumps' needs a PETSc built with MUMPS"):
        load_scene("short-funnel-r4.3-w0.20", ["flow.linear_solver=mumps"], "coarse")
