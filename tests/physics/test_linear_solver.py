"""The transport solver: Jacobi-BiCGSTAB agrees with FiPy's LU, and falls back to it when it must."""

import fipy as fp
import numpy as np
import pytest

from fipyseg.physics.linear_solver import JacobiBicgstabSolver, make_transport_solver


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


def test_the_solver_is_chosen_by_name():
    import fipy as fp

    assert isinstance(make_transport_solver("bicgstab"), JacobiBicgstabSolver)
    lu = make_transport_solver("lu")
    assert isinstance(lu, fp.LinearLUSolver) and not isinstance(lu, JacobiBicgstabSolver)
