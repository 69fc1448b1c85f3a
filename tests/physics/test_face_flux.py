"""FaceFluxTerm, CellCoefficientTerm and TwoPointTerm against FiPy's own terms (the same matrices, assembled directly).

The fines transport solves its bulk advection and percolation as one
:class:`~fipyseg.physics.face_flux.FaceFluxTerm` of upwind fluxes; the
reference is the formulation with three FiPy ``UpwindConvectionTerm``
(``FinesTransport.build_equation("upwind_terms")``). Both must give the same
omega to round-off, on a triangle mesh with fluxes of both signs and in a
whole hopper run with bulk flow, Newton percolation and outflow, upwind and
with the limited advection (its deferred correction a source in both).
"""

from __future__ import annotations

import fipy as fp
import numpy as np
import pytest

from fipyseg.geometry.mesh import face_cells
from fipyseg.physics import FinesTransport
from fipyseg.physics.face_flux import CellCoefficientTerm, FaceFluxTerm, TwoPointTerm

from .conftest import make_run


def _solve(mesh, transport, source):
    w = fp.CellVariable(mesh=mesh, value=np.linspace(0.1, 0.9, mesh.numberOfCells), hasOld=True)
    w.updateOld()
    eq = fp.TransientTerm(coeff=2.0) + transport + fp.ImplicitSourceTerm(coeff=0.5) == source
    with np.errstate(invalid="ignore", divide="ignore"):  # FiPy's 0/0 Peclet on faces without flux
        eq.sweep(var=w, dt=0.05, solver=fp.LinearLUSolver(tolerance=1e-15))
    return np.array(w.value)


def test_face_flux_term_is_the_upwind_convection_matrix():
    mesh = fp.Tri2D(nx=6, ny=5, dx=0.1, dy=0.1)
    rng = np.random.default_rng(1)
    fc = face_cells(mesh)
    coeffs = [rng.normal(size=(2, mesh.numberOfFaces)) * fc.interior for _ in range(2)]
    source = fp.CellVariable(mesh=mesh, value=rng.normal(size=mesh.numberOfCells))
    reference = _solve(
        mesh,
        sum(
            (fp.UpwindConvectionTerm(coeff=fp.FaceVariable(mesh=mesh, rank=1, value=c)) for c in coeffs[1:]),
            fp.UpwindConvectionTerm(coeff=fp.FaceVariable(mesh=mesh, rank=1, value=coeffs[0])),
        ),
        source,
    )
    term = FaceFluxTerm(mesh.numberOfFaces)
    for c in coeffs:
        term.add_upwind((c * fc.normals).sum(axis=0) * fc.area)
    np.testing.assert_allclose(_solve(mesh, term, source), reference, rtol=0, atol=1e-13)
    # the term conserves: the fluxes cancel in the sum over the cells (volume-weighted)
    w = fp.CellVariable(mesh=mesh, value=rng.random(mesh.numberOfCells))
    w_old = np.array(w.value)
    (fp.TransientTerm() + term == 0).solve(var=w, dt=0.1)
    assert abs(np.sum((np.asarray(w.value) - w_old) * mesh.cellVolumes)) < 1e-15
    # negation and scaling, as FiPy terms allow
    assert np.array_equal((-term).c1, -term.c1) and np.array_equal((2.0 * term).c2, 2.0 * term.c2)
    with pytest.raises(ValueError, match="faces"):
        (fp.TransientTerm() + FaceFluxTerm(3) == 0).solve(var=w, dt=0.1)


def test_cell_coefficient_term_and_diffusion_are_fipys_terms():
    """a v/dt + c v - s with a_old, and add_diffusion, against TransientTerm, ImplicitSourceTerm, DiffusionTerm."""
    mesh = fp.Tri2D(nx=5, ny=4, dx=0.1, dy=0.2)
    rng = np.random.default_rng(2)
    fc = face_cells(mesh)
    n = mesh.numberOfCells
    a, a_old, c, s = 1.0 + rng.random(n), 1.0 + rng.random(n), rng.random(n), rng.normal(size=n)
    d = rng.random(mesh.numberOfFaces) * fc.interior
    dt = 0.03

    def solve(eq):
        w = fp.CellVariable(mesh=mesh, value=np.linspace(0.2, 0.8, n), hasOld=True)
        w.updateOld()
        eq(w).solve(var=w, dt=dt, solver=fp.LinearLUSolver(tolerance=1e-15))
        return np.array(w.value)

    def fipy_terms(w):
        # FiPy's transient term weights old and new by one coefficient: the difference of
        # a_old and a enters as a source on the old value
        old = np.asarray(w.old.value)
        src = fp.CellVariable(mesh=mesh, value=s - old * (a - a_old) / dt)
        transient = fp.TransientTerm(coeff=fp.CellVariable(mesh=mesh, value=a))
        sink = fp.ImplicitSourceTerm(coeff=fp.CellVariable(mesh=mesh, value=c))
        return transient + sink == fp.DiffusionTerm(coeff=fp.FaceVariable(mesh=mesh, value=d)) + src

    term = CellCoefficientTerm(n)
    term.transient[:], term.transient_old[:], term.implicit[:], term.source[:] = a, a_old, c, s
    faces = FaceFluxTerm(mesh.numberOfFaces)
    faces.add_diffusion(d * fc.area / np.asarray(mesh._cellDistances))
    reference = solve(fipy_terms)
    assert np.ptp(reference - np.linspace(0.2, 0.8, n)) > 0.01  # the step changed v
    np.testing.assert_allclose(solve(lambda w: term + faces == 0.0), reference, rtol=0, atol=1e-13)
    # scaling and negation scale every coefficient; a transient term needs a step
    assert np.array_equal((-term).source, -s) and np.array_equal((2.0 * term).transient, 2.0 * a)
    w = fp.CellVariable(mesh=mesh, value=1.0)
    with pytest.raises(TypeError, match="dt"):
        (term == 0.0).solve(var=w)
    with pytest.raises(ValueError, match="cells"):
        (CellCoefficientTerm(3) == 0.0).solve(var=w, dt=0.1)


def _system(eq, var, dt):
    solver = fp.LinearLUSolver(tolerance=1e-15)
    eq._prepareLinearSystem(var=var, solver=solver, boundaryConditions=(), dt=dt)
    return solver.matrix.matrix.toarray(), np.array(solver.RHSvector)


def test_two_point_term_is_the_sum_of_its_terms():
    """One assembly of cells + faces: FiPy's sum's matrix and right-hand side, on the terms' current values."""
    import functools

    from fipy.matrices.scipyMatrix import _ScipyMeshMatrix

    mesh = fp.Tri2D(nx=6, ny=5, dx=0.1, dy=0.1)
    rng = np.random.default_rng(3)
    fc = face_cells(mesh)
    n = mesh.numberOfCells
    cells, faces = CellCoefficientTerm(n), FaceFluxTerm(mesh.numberOfFaces)
    w = fp.CellVariable(mesh=mesh, value=rng.random(n), hasOld=True)
    w.updateOld()
    combined = TwoPointTerm(cells, faces)
    for _ in range(2):  # new values written into the two terms are what the next assembly uses
        cells.transient[:], cells.transient_old[:] = 1.0 + rng.random(n), 1.0 + rng.random(n)
        cells.implicit[:], cells.source[:] = rng.random(n), rng.normal(size=n)
        faces.clear()
        faces.add_upwind(rng.normal(size=mesh.numberOfFaces) * fc.interior)
        faces.add_diffusion(rng.random(mesh.numberOfFaces) * fc.interior)
        for factor in (1.0, -1.0, 2.5):
            matrix, rhs = _system(factor * (cells + faces) == 0.0, w, 0.1)
            assert np.abs(matrix).max() > 1.0 and np.abs(rhs).max() > 0.01
            got, got_rhs = _system(
                combined if factor == 1.0 else (-combined if factor == -1.0 else factor * combined), w, 0.1
            )
            assert np.abs(got - matrix).max() <= 1e-14 * np.abs(matrix).max()
            assert np.abs(got_rhs - rhs).max() <= 1e-15 * np.abs(rhs).max()
    # the path for other matrix classes (other solver suites) assembles through the two terms
    generic = functools.partial(_ScipyMeshMatrix)
    for factor in (1.0, -2.0):
        _, matrix, rhs = (factor * combined)._buildMatrix(w, generic, dt=0.1)
        ref, ref_rhs = _system(factor * (cells + faces) == 0.0, w, 0.1)
        assert np.abs(matrix.matrix.toarray() - ref).max() <= 1e-14 * np.abs(ref).max()
        assert np.abs(rhs - ref_rhs).max() <= 1e-15 * np.abs(ref_rhs).max()
    with pytest.raises(ValueError, match="faces"):
        TwoPointTerm(cells, FaceFluxTerm(3)).solve(var=w, dt=0.1)


class UpwindTermsTransport(FinesTransport, name="test_upwind_terms_fines"):
    """The fines transport on FiPy's UpwindConvectionTerm (the reference formulation)."""

    def build_equation(self, convection: str = "upwind_terms"):
        return super().build_equation("upwind_terms")


@pytest.fixture(autouse=True, scope="module")
def _unregister():
    yield
    FinesTransport._registry.pop("test_upwind_terms_fines", None)


def _hopper_omega(tmp_path, model: str, advection: str) -> tuple[np.ndarray, float]:
    sets = [f"segregation.model={model}", f"segregation.advection={advection}", "time.t_end=0.3"]
    run = make_run(tmp_path / model, "hopper-sector", sets)
    run.manager.run(run.t_end, [])
    return np.array(run.species.omega.value), run.species.discharged


@pytest.mark.parametrize("advection", ["upwind", "van_leer"])
def test_fines_transport_matches_the_upwind_terms_formulation(tmp_path, advection):
    fast, out_fast = _hopper_omega(tmp_path, "fines_transport", advection)
    reference, out_ref = _hopper_omega(tmp_path, "test_upwind_terms_fines", advection)
    assert np.ptp(reference) > 0.05  # segregation happened: the comparison is not trivial
    np.testing.assert_allclose(fast, reference, rtol=0, atol=1e-12)
    assert out_ref > 0 and out_fast == pytest.approx(out_ref, rel=1e-12)
    with pytest.raises(ValueError, match="convection"):
        FinesTransport.build_equation(None, "other")
