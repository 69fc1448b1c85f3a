"""The transport solver: Jacobi-BiCGSTAB agrees with the direct solver, and falls back to it when it must."""

import fipy as fp
import numpy as np
import pytest

from fipyseg.solvers import default_service
from fipyseg.solvers.krylov import DirectTransportSolver, JacobiBicgstabSolver, jacobi_bicgstab


def make_transport_solver(method):
    return default_service().transport_solver(method)


def _transport(solver, velocity=(1.0, 0.3), dt=0.02, diffusion=1e-3, source=0.0):
    """One implicit step of upwind advection-diffusion on a 30 x 20 grid from a Gaussian bump."""
    mesh = fp.Grid2D(nx=30, ny=20, dx=1.0 / 30, dy=1.0 / 20)
    x, y = mesh.cellCenters
    v = fp.CellVariable(mesh=mesh, value=np.exp(-((x - 0.3) ** 2 + (y - 0.5) ** 2) / 0.01), hasOld=True)
    u = fp.FaceVariable(mesh=mesh, rank=1, value=velocity)
    eq = fp.TransientTerm() + fp.UpwindConvectionTerm(coeff=u) == fp.DiffusionTerm(coeff=diffusion) + source
    v.updateOld()
    eq.solve(var=v, dt=dt, solver=solver)
    return np.array(v.value), float(np.sum(v.value * mesh.cellVolumes))


@pytest.mark.parametrize("dt", [1e-3, 0.02])  # Courant numbers 0.03 and 0.6
def test_bicgstab_agrees_with_lu_and_conserves(dt):
    solver = JacobiBicgstabSolver()
    got, mass = _transport(solver, dt=dt)
    ref, ref_mass = _transport(make_transport_solver("lu"), dt=dt)
    assert np.abs(got - ref).max() < 1e-12
    assert mass == pytest.approx(ref_mass, rel=1e-13)
    assert solver.solves == 1 and solver.fallbacks == 0


def test_bicgstab_falls_back_to_lu():
    # a non-positive diagonal (a steady pure-diffusion system has a negative one in FiPy's sign)
    mesh = fp.Grid1D(nx=20, dx=0.05)
    v = fp.CellVariable(mesh=mesh, value=0.0)
    v.constrain(1.0, mesh.facesLeft)
    v.constrain(0.0, mesh.facesRight)
    solver = JacobiBicgstabSolver()
    fp.DiffusionTerm(coeff=1.0).solve(var=v, solver=solver)
    assert solver.fallbacks == 1
    assert np.abs(v.value - (1.0 - mesh.cellCenters[0].value)).max() < 1e-12
    # too few iterations for the tolerance; at Courant number 15 BiCGSTAB breaks down (scipy's info -10)
    for dt, iterations in ((0.02, 1), (0.5, 100)):
        capped = JacobiBicgstabSolver(iterations=iterations)
        got, _ = _transport(capped, dt=dt)
        ref, _ = _transport(make_transport_solver("lu"), dt=dt)
        assert capped.fallbacks == 1
        assert np.abs(got - ref).max() < 1e-13


def test_jacobi_bicgstab_is_scipys_iteration():
    """The direct BiCGSTAB takes SciPy's steps: the same iterate after k steps and solution; None on a breakdown."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    rng = np.random.default_rng(4)
    n = 400
    a = sp.random(n, n, density=0.01, random_state=5, format="csr")
    a = (a + sp.diags(np.asarray(abs(a).sum(axis=1)).ravel() * rng.uniform(0.6, 1.5, n) + 0.1)).tocsr()
    b = rng.normal(size=n)
    inverse = 1.0 / a.diagonal()
    precond = spla.LinearOperator(a.shape, matvec=lambda v: inverse * v, dtype=float)
    for steps in (1, 3, 6):
        ours = np.zeros(n)
        assert jacobi_bicgstab(a, b, ours, inverse, 1e-15, steps) is None  # not at round-off yet
        theirs, info = spla.bicgstab(a, b, x0=np.zeros(n), rtol=1e-15, atol=0.0, maxiter=steps, M=precond)
        assert info == steps
        assert np.abs(ours - theirs).max() < 1e-12 * np.abs(theirs).max()
    x = jacobi_bicgstab(a, b, np.zeros(n), inverse, 1e-15, 200)
    ref, info = spla.bicgstab(a, b, x0=np.zeros(n), rtol=1e-15, atol=0.0, maxiter=200, M=precond)
    assert info == 0 and x is not None
    assert np.abs(a @ x - b).max() < 1e-13 * np.abs(b).max()
    assert np.abs(x - ref).max() < 1e-13 * np.abs(ref).max()
    # r_hat . A p = 0 at the first step: a breakdown
    swap = sp.csr_matrix(np.array([[0.0, 1.0], [1.0, 0.0]]))
    assert jacobi_bicgstab(swap, np.array([1.0, 0.0]), np.zeros(2), np.ones(2), 1e-15, 10) is None


def test_the_solver_is_chosen_by_name():
    import fipy as fp
    from fipy.solvers import solver_suite

    if solver_suite != "scipy":  # FiPy's matrices are another suite's: its own LU for both names
        for method in ("bicgstab", "lu"):
            assert not isinstance(make_transport_solver(method), DirectTransportSolver)
        return
    assert isinstance(make_transport_solver("bicgstab"), JacobiBicgstabSolver)
    lu = make_transport_solver("lu")
    assert isinstance(lu, DirectTransportSolver) and not isinstance(lu, JacobiBicgstabSolver)
    assert isinstance(lu, fp.LinearLUSolver)  # a FiPy solver of the SciPy suite
    assert lu.direct.name == default_service().direct_name
