"""Tests of mesh generation, FiPy loading, boundary masks, reports and plots."""

import dataclasses
import hashlib
import math
import pickle

import fipy as fp
import gmsh
import numpy as np
import pytest

from fipyseg.geometry import (
    BOUNDARY_NAMES,
    AxisymmetricGmsh2D,
    ColumnGeometry,
    HopperSectorGeometry,
    SiloGeometry,
    build_mesh,
    cell_size_for_cells,
    list_geometry_presets,
    load_mesh,
    make_mesh,
    plot_mesh,
    preset_geometry,
)

# (preset name, axisymmetric) at coarse resolution.
CASES = [(name, False) for name in list_geometry_presets()] + [
    ("short-funnel", True),
    ("short-mass", True),
    ("hopper-sector", True),
]
SILO_CASES = [c for c in CASES if c[0] not in ("sheared-column", "hopper-sector", "cavity")]


@pytest.fixture(scope="module")
def meshes(tmp_path_factory):
    root = tmp_path_factory.mktemp("meshes")
    out = {}
    for name, axisymmetric in CASES:
        geometry = preset_geometry(name, "coarse", axisymmetric=True if axisymmetric else None)
        out[name, axisymmetric] = make_mesh(geometry, root / f"{name}-{axisymmetric}")
    return out


def case_id(case):
    return f"{case[0]}-{'axi' if case[1] else 'planar'}"


@pytest.mark.parametrize("case", CASES, ids=case_id)
def test_every_exterior_face_classified_once(meshes, case):
    sm = meshes[case]
    exterior = np.asarray(sm.mesh.exteriorFaces.value, dtype=bool)
    assert set(sm.boundaries) == set(BOUNDARY_NAMES)
    counts = sum(mask.astype(int) for mask in sm.boundaries.values())
    assert np.array_equal(counts, exterior.astype(int))
    expected = {s.name for s in sm.geometry.segments()}
    assert {n for n, m in sm.boundaries.items() if m.any()} == expected


@pytest.mark.parametrize("case", SILO_CASES, ids=case_id)
def test_outlet_and_top_lengths(meshes, case):
    sm = meshes[case]
    g = sm.geometry
    areas = np.asarray(sm.mesh._faceAreas)
    if g.axisymmetric:
        r0, rb = g.outlet_radius, g.bin_half_width
        assert sm.boundary_length("outlet") == pytest.approx(r0, rel=1e-12)
        assert sm.boundary_length("top") == pytest.approx(rb, rel=1e-12)
        assert sm.boundary_length("axis") == pytest.approx(g.top_height, rel=1e-12)
        # The r-scaled face areas integrate r dr exactly on straight faces.
        assert areas[sm.boundaries["outlet"]].sum() == pytest.approx(r0**2 / 2, rel=1e-12)
        assert areas[sm.boundaries["top"]].sum() == pytest.approx(rb**2 / 2, rel=1e-12)
        assert areas[sm.boundaries["axis"]].sum() == pytest.approx(0.0, abs=1e-15)
    else:
        assert sm.boundary_length("outlet") == pytest.approx(g.outlet_width, rel=1e-12)
        assert sm.boundary_length("top") == pytest.approx(g.bin_width, rel=1e-12)
        assert areas[sm.boundaries["top"]].sum() == pytest.approx(g.bin_width, rel=1e-12)


@pytest.mark.parametrize("case", [c for c in CASES if c[0] != "hopper-sector"], ids=case_id)
def test_planar_area_is_exact(meshes, case):
    sm = meshes[case]
    assert sm.planar_cell_areas.sum() == pytest.approx(sm.geometry.planar_area(), rel=1e-10)


@pytest.mark.parametrize("case", [c for c in SILO_CASES if c[1]], ids=case_id)
def test_axisymmetric_volume_is_exact(meshes, case):
    # Pappus: for straight-walled cells the first moment is exact.
    sm = meshes[case]
    volume = 2 * math.pi * np.sum(sm.mesh.cellVolumes)
    assert volume == pytest.approx(sm.geometry.interior_volume(), rel=1e-10)
    assert np.all(sm.mesh.cellVolumes > 0)


@pytest.mark.parametrize("axisymmetric", [False, True])
def test_sector_area_and_volume(meshes, axisymmetric):
    # The arcs are polygonised: each chord of angle theta cuts off a
    # relative area of about theta^2/6 of its sector, ~1e-3 at this size.
    sm = meshes["hopper-sector", axisymmetric]
    g = sm.geometry
    assert sm.planar_cell_areas.sum() == pytest.approx(g.planar_area(), rel=3e-3)
    assert sm.planar_cell_areas.sum() < g.planar_area()
    scale = 2 * math.pi if axisymmetric else 1.0
    assert scale * np.sum(sm.mesh.cellVolumes) == pytest.approx(g.interior_volume(), rel=3e-3)
    assert sm.boundary_length("outlet") == pytest.approx(sm.geometry.segments()[0].length, rel=1e-2)


@pytest.mark.parametrize("case", SILO_CASES, ids=case_id)
def test_outlet_refinement(meshes, case):
    sm = meshes[case]
    x, y = np.asarray(sm.mesh.cellCenters.value)
    h = np.sqrt(sm.planar_cell_areas)
    near = np.hypot(x, y) < sm.geometry.outlet_width
    far = y > 0.5 * sm.geometry.top_height
    assert near.sum() > 3
    assert h[near].mean() < 0.7 * h[far].mean()


def test_wall_refinement(tmp_path):
    base = preset_geometry("short-funnel", "coarse")
    refined = dataclasses.replace(base, wall_refinement=0.4)
    sizes = []
    for geometry in (base, refined):
        sm = make_mesh(geometry, tmp_path / str(geometry.wall_refinement))
        x, y = np.asarray(sm.mesh.cellCenters.value)
        at_wall = (abs(abs(x) - geometry.bin_half_width) < geometry.cell_size) & (y > geometry.hopper_height + 0.01)
        sizes.append(np.sqrt(sm.planar_cell_areas[at_wall]).mean())
    assert sizes[1] < 0.75 * sizes[0]


@pytest.mark.parametrize("case", CASES, ids=case_id)
def test_report(meshes, case):
    sm = meshes[case]
    report = sm.report()
    assert report.cells == sm.mesh.numberOfCells > 0
    assert report.faces == sm.mesh.numberOfFaces
    assert 0 < report.h_min <= report.h_mean <= report.h_max
    assert report.axisymmetric == case[1]
    if case[0] == "sheared-column":
        assert report.max_nonorthogonality_deg < 1e-6
        assert report.cells == 100 * 2
        assert report.h_min == pytest.approx(report.h_max)
    else:
        assert report.max_nonorthogonality_deg < 60.0
    assert 0 <= report.mean_nonorthogonality_deg <= report.max_nonorthogonality_deg
    as_dict = report.as_dict()
    assert as_dict["cells"] == report.cells
    text = str(report)
    assert str(report.cells) in text and len(text.splitlines()) >= 3


def test_plot_mesh(meshes, tmp_path):
    for case in [("short-funnel", True), ("hopper-sector", False)]:
        path = plot_mesh(meshes[case], tmp_path / f"{case_id(case)}.png", title="mesh")
        data = path.read_bytes()
        assert data.startswith(b"\x89PNG") and len(data) > 1000


def test_generation_is_deterministic(tmp_path):
    g = preset_geometry("short-mass", "coarse", axisymmetric=True)
    first = build_mesh(g, tmp_path / "a" / "mesh.msh")
    second = build_mesh(g, tmp_path / "b" / "mesh.msh")
    digest = [hashlib.sha256(p.read_bytes()).hexdigest() for p in (first, second)]
    assert digest[0] == digest[1]
    a, b = load_mesh(g, first), load_mesh(g, second)
    assert a.mesh.numberOfCells == b.mesh.numberOfCells
    assert np.array_equal(a.mesh.cellCenters.value, b.mesh.cellCenters.value)


def test_cell_count_from_cell_size(tmp_path):
    g = preset_geometry("tall-funnel", axisymmetric=True)
    h = cell_size_for_cells(g, 5000)
    sm = make_mesh(g.with_cell_size(h), tmp_path)
    assert sm.mesh.numberOfCells == pytest.approx(5000, rel=0.3)


def test_quad_elements(tmp_path):
    g = preset_geometry("short-funnel", "coarse")
    sm = make_mesh(g, tmp_path, element="quad")
    faces_per_cell = (~np.ma.getmaskarray(sm.mesh.cellFaceIDs)).sum(axis=0)
    assert (faces_per_cell == 4).mean() > 0.8
    assert sm.planar_cell_areas.sum() == pytest.approx(g.planar_area(), rel=1e-10)
    with pytest.raises(ValueError, match="element"):
        build_mesh(g, tmp_path / "x.msh", element="hexagon")


def test_unmatched_faces_raise(tmp_path):
    path = build_mesh(preset_geometry("short-funnel", "coarse"), tmp_path / "m.msh")
    with pytest.raises(RuntimeError, match="no boundary segment"):
        load_mesh(preset_geometry("short-mass", "coarse"), path)


def test_existing_gmsh_session_is_kept(tmp_path):
    gmsh.initialize(readConfigFiles=False, interruptible=False)
    try:
        gmsh.model.add("caller")
        models = gmsh.model.list()
        build_mesh(preset_geometry("hopper-sector", "coarse"), tmp_path / "m.msh")
        assert gmsh.isInitialized()
        assert gmsh.model.list() == models
        assert gmsh.model.getCurrent() == "caller"
    finally:
        gmsh.finalize()
    assert load_mesh(preset_geometry("hopper-sector", "coarse"), tmp_path / "m.msh")


# -- the axisymmetric mesh class ---------------------------------------------


def _rectangle_msh(path, r1, r2, height, n, structured):
    """Rectangle [r1, r2] x [0, height] written by gmsh as msh2."""
    gmsh.initialize(readConfigFiles=False, interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        geo = gmsh.model.geo
        corners = [(r1, 0.0), (r2, 0.0), (r2, height), (r1, height)]
        points = [geo.addPoint(x, y, 0.0) for x, y in corners]
        lines = [geo.addLine(points[i], points[(i + 1) % 4]) for i in range(4)]
        surface = geo.addPlaneSurface([geo.addCurveLoop(lines)])
        geo.synchronize()
        if structured:
            for line in lines:
                gmsh.model.mesh.setTransfiniteCurve(line, n + 1)
            gmsh.model.mesh.setTransfiniteSurface(surface)
            gmsh.model.mesh.setRecombine(2, surface)
        else:
            gmsh.option.setNumber("Mesh.MeshSizeMax", (r2 - r1) / n)
        gmsh.model.mesh.generate(2)
        gmsh.option.setNumber("Mesh.MshFileVersion", 2.2)
        gmsh.write(str(path))
    finally:
        gmsh.finalize()
    return str(path)


def test_axisymmetric_matches_fipy_cylindrical_grid(tmp_path):
    r1, r2, height, n = 0.01, 0.05, 0.04, 8
    mesh = AxisymmetricGmsh2D(_rectangle_msh(tmp_path / "r.msh", r1, r2, height, n, True))
    grid = fp.CylindricalGrid2D(dx=(r2 - r1) / n, dy=height / n, nx=n, ny=n) + (
        (r1,),
        (0.0,),
    )

    def by_position(m, values, centres):
        order = np.lexsort(np.round(np.asarray(centres) / 1e-9))
        return np.asarray(values)[..., order]

    for attribute in ("cellVolumes",):
        assert np.allclose(
            by_position(mesh, getattr(mesh, attribute), mesh.cellCenters.value),
            by_position(grid, getattr(grid, attribute), grid.cellCenters.value),
            rtol=1e-12,
        )
    for attribute in ("_faceAreas", "_faceAspectRatios"):
        assert np.allclose(
            by_position(mesh, getattr(mesh, attribute), mesh._faceCenters),
            by_position(grid, getattr(grid, attribute), grid._faceCenters),
            rtol=1e-12,
        )


def _solve_annulus(mesh, r1, r2):
    x = mesh.faceCenters[0].value
    exterior = mesh.exteriorFaces.value
    temp = fp.CellVariable(mesh=mesh, value=0.0)
    temp.constrain(1.0, where=exterior & (abs(x - r1) < 1e-9))
    temp.constrain(0.0, where=exterior & (abs(x - r2) < 1e-9))
    fp.DiffusionTerm(coeff=1.0).solve(var=temp)
    r = mesh.cellCenters[0].value
    return np.abs(temp.value - np.log(r / r2) / np.log(r1 / r2)).max()


@pytest.mark.parametrize(("structured", "tolerance"), [(True, 3e-3), (False, 5e-3)])
def test_cylindrical_annulus_diffusion(tmp_path, structured, tolerance):
    r1, r2 = 0.01, 0.05
    path = _rectangle_msh(tmp_path / "a.msh", r1, r2, 0.04, 40 if not structured else 20, structured)
    assert _solve_annulus(AxisymmetricGmsh2D(path), r1, r2) < tolerance


def test_spherical_sector_diffusion(tmp_path):
    # Steady diffusion between the two apex arcs of a cone: T ~ 1/rho.
    g = HopperSectorGeometry(30.0, 0.02, 0.1, axisymmetric=True, cell_size=0.002)
    sm = make_mesh(g, tmp_path)
    temp = fp.CellVariable(mesh=sm.mesh, value=0.0)
    temp.constrain(1.0, where=sm.face_mask("outlet"))
    temp.constrain(0.0, where=sm.face_mask("top"))
    fp.DiffusionTerm(coeff=1.0).solve(var=temp)
    rho = np.hypot(*sm.mesh.cellCenters.value)
    exact = (1 / rho - 1 / g.r_top) / (1 / g.r_outlet - 1 / g.r_top)
    error = temp.value - exact
    assert np.sqrt(np.mean(error**2)) < 2e-3
    assert np.abs(error).max() < 2e-2


def test_axisymmetric_mesh_pickles(meshes):
    mesh = meshes["short-funnel", True].mesh
    copy = pickle.loads(pickle.dumps(mesh))
    assert isinstance(copy, AxisymmetricGmsh2D)
    assert np.allclose(copy.cellVolumes, mesh.cellVolumes)
    assert np.allclose(copy._faceAreas, mesh._faceAreas)


def test_axisymmetric_mesh_rejects_negative_radii(meshes):
    path = meshes["short-funnel", False].msh_path
    with pytest.raises(ValueError, match="x >= 0"):
        AxisymmetricGmsh2D(str(path))


def test_face_mask_is_a_face_variable(meshes):
    sm = meshes["sheared-column", False]
    mask = sm.face_mask("top")
    assert isinstance(mask, fp.FaceVariable)
    assert mask.value.sum() == 2
    with pytest.raises(KeyError):
        sm.face_mask("inlet")
    assert not sm.boundaries["outlet"].any()


def test_types():
    assert isinstance(preset_geometry("sheared-column"), ColumnGeometry)
    assert isinstance(preset_geometry("tall-mass"), SiloGeometry)


@pytest.mark.parametrize("case", [("short-funnel", False), ("short-funnel", True)], ids=case_id)
def test_gradient_operators_are_fipys_gradients_in_the_plane(meshes, case):
    """The cell and face gradient operators give FiPy's ``grad`` and ``faceGrad`` of the planar mesh.

    On the axisymmetric mesh the reference is FiPy on the same file read as a planar mesh: FiPy's
    own gradients there add v / r to the radial part (FiPy issue #547), the operators do not.
    """
    from fipyseg.geometry.mesh import face_gradient_operator, gauss_gradient_operator

    sm = meshes[case]
    m = sm.mesh
    plane = fp.Gmsh2D(str(sm.msh_path)) if case[1] else m
    x, y = np.asarray(m.cellCenters.value)
    rng = np.random.default_rng(7)
    gx, gy = gauss_gradient_operator(m)
    fx, fy = face_gradient_operator(m)
    for values in (rng.random(m.numberOfCells), 3.0 * x - 2.0 * y + 1.0):
        v = fp.CellVariable(mesh=plane, value=values)
        for (ox, oy), ref in (((gx, gy), v.grad.value), ((fx, fy), v.faceGrad.value)):
            # round-off of a sum of face terms of size |v| A / V: bounded relative to their sum
            scale = max(abs(g).sum(axis=1).max() for g in (ox, oy)) * np.abs(values).max()
            assert np.abs(np.vstack([ox @ values, oy @ values]) - np.asarray(ref)).max() <= 1e-14 * scale
    one = np.ones(m.numberOfCells)
    for op in (gx, gy, fx, fy):
        assert np.abs(op @ one).max() <= 1e-14 * abs(op).sum(axis=1).max()
    if case[1]:
        assert np.abs(np.asarray(fp.CellVariable(mesh=m, value=one).grad.value)[0]).max() > 100.0  # FiPy's: 1/r
