"""The MUMPS interface (fipyseg.physics.mumps) and the flow system's fixed sparsity pattern.

Without the compiled library these tests are skipped, except in CI (``CI=true``), where
``make test`` builds it first: there a missing library fails them.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from fipyseg.errors import SceneError
from fipyseg.geometry import make_mesh, preset_geometry
from fipyseg.physics import mumps
from fipyseg.physics.flow import NavierStokes, SystemPattern, coupling_graph

from .test_flow import build, relative_divergence

needs_mumps = pytest.mark.skipif(
    not mumps.available() and os.environ.get("CI") != "true",
    reason=f"MUMPS library not built ({mumps.unavailable_reason()})",
)


def _convection_diffusion(n: int, seed: int = 0) -> sp.csc_matrix:
    """An unsymmetric, diagonally weighted 2D five-point matrix (n^2 unknowns) with random coefficients."""
    rng = np.random.default_rng(seed)
    lap = sp.diags([-1.0, 2.0, -1.0], [-1, 0, 1], shape=(n, n))
    eye = sp.identity(n)
    conv = sp.diags([-0.4, 0.4], [-1, 1], shape=(n, n))
    a = sp.kron(lap, eye) + sp.kron(eye, lap) + sp.kron(conv, eye)
    return sp.csc_matrix(sp.diags(rng.uniform(0.5, 2.0, n * n)) @ a + 1e-3 * sp.identity(n * n))


@needs_mumps
@pytest.mark.parametrize("ordered", [True, False])
def test_mumps_solves_like_a_direct_solve(ordered):
    a = _convection_diffusion(30).tocoo()
    b = np.random.default_rng(1).normal(size=a.shape[0])
    order = np.random.default_rng(2).permutation(a.shape[0]) if ordered else None
    lu = mumps.MumpsLU(a.shape[0], a.row, a.col, order).factor(a.data)
    x = lu.solve(b)
    reference = spla.spsolve(a.tocsc(), b)
    assert np.abs(a @ x - b).max() < 1e-13 * np.abs(b).max()
    assert np.abs(x - reference).max() < 1e-11 * np.abs(reference).max()
    # new values in the same pattern: the analysis holds, the factors follow the values
    lu.factor(2.0 * a.data)
    assert np.abs(lu.solve(b) - 0.5 * x).max() < 1e-11 * np.abs(x).max()
    assert mumps.version().count(".") == 2


@needs_mumps
def test_mumps_reports_errors():
    a = _convection_diffusion(10).tocoo()
    lu = mumps.MumpsLU(a.shape[0], a.row, a.col)
    with pytest.raises(RuntimeError, match="singular"):
        lu.factor(np.where(a.row == 3, 0.0, a.data))  # an empty row
    with pytest.raises(ValueError, match="values"):
        lu.factor(a.data[:-1])
    lu.factor(a.data)
    with pytest.raises(ValueError, match="rhs"):
        lu.solve(np.ones(3))
    lu.close()


def test_a_missing_or_broken_library_says_why(monkeypatch, tmp_path):
    broken = tmp_path / "libbroken.so"
    broken.write_text("not a shared library")
    for path, reason in ((tmp_path / "none.so", "does not exist"), (broken, "could not be loaded")):
        monkeypatch.setenv(mumps.LIBRARY_ENV, str(path))
        monkeypatch.setattr(mumps, "_library", None)
        monkeypatch.setattr(mumps, "_load_error", None)
        assert mumps.library_path() == path
        assert not mumps.available() and mumps.version() is None
        assert reason in mumps.unavailable_reason() and str(path) in mumps.unavailable_reason()
        with pytest.raises(RuntimeError, match="MUMPS is not available"):
            mumps.MumpsLU(2, np.array([0, 1]), np.array([0, 1]))


def test_mumps_required_but_missing_is_a_scene_error(monkeypatch):
    monkeypatch.setattr(mumps, "_library", None)
    monkeypatch.setattr(mumps, "_load_error", "no library here")
    with pytest.raises(SceneError, match=r"flow\.linear_solver.*no library here.*auto, mumps, superlu"):
        NavierStokes(linear_solver="mumps")
    assert not NavierStokes(linear_solver="auto").use_mumps


def _funnel(tmp_path):
    silo = make_mesh(preset_geometry("short-funnel", "coarse"), tmp_path / "funnel")
    y = silo.mesh.cellCenters.value[1]
    eta0 = np.where(y < np.quantile(y, 0.7), 10 ** np.random.default_rng(0).uniform(2, 5, y.size), 1e-2)
    props = {"rho": lambda x, y: np.where(y < np.quantile(y, 0.7), 1450.0, 1.2), "eta": lambda x, y: eta0}
    return silo, props, eta0


@needs_mumps
@pytest.mark.parametrize("ordering", ["nested_dissection", "COLAMD"])
def test_mumps_and_superlu_give_the_same_flow(tmp_path, ordering):
    silo, props, eta0 = _funnel(tmp_path)
    solutions = {}
    for solver in ("superlu", "mumps"):
        ns = build(silo, **props, outlet_velocity=0.01, slip_length=0.002, lu_ordering=ordering, linear_solver=solver)
        assert ns.use_mumps == (solver == "mumps")
        ns.sweep(math.inf)
        assert relative_divergence(ns) < 1e-12
        solutions[solver] = np.r_[ns.velocity.value.ravel(), ns.pressure.value]
    scale = np.abs(solutions["superlu"]).max()
    assert np.abs(solutions["mumps"] - solutions["superlu"]).max() < 1e-10 * scale  # measured 1.7e-13, 3.2e-12
    # reused MUMPS factors after a 1 % change of the viscosity: GMRES within its 12 iterations
    y = silo.mesh.cellCenters.value[1]
    ns.viscosity_field.setValue(eta0 * (1 + 0.01 * np.sin(y * 300)))
    ns.sweep(math.inf)
    assert ns.factorisations == 1 and 1 < ns.last_linear_iterations <= 12  # measured 6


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
    # the flow's own blocks stay inside the pattern (here and over the silo discharges)
    ns.sweep(math.inf)
    ns.sweep(math.inf)
    assert ns._pattern.growths == 0 and ns._pattern.size == 9 * graph.nnz
