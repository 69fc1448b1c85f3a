"""Loading gmsh meshes into FiPy, boundary masks, mesh reports and pictures.

Lengths are in metres throughout; pictures are labelled in millimetres.
"""

from __future__ import annotations

import math
import os
import shutil
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

import fipy as fp
import numpy as np
import scipy.sparse as sp
from fipy.meshes.mesh import Mesh as _FiPyMesh
from fipy.tools.numerix import MA

from fipyseg.geometry.builder import build_mesh
from fipyseg.geometry.shapes import BOUNDARY_NAMES, Geometry

__all__ = [
    "AxisymmetricGmsh2D",
    "MeshReport",
    "SiloMesh",
    "classify_boundaries",
    "load_mesh",
    "make_mesh",
    "mesh_report",
    "planar_cell_areas",
    "planar_face_lengths",
    "plot_mesh",
]

#: Boundary classification tolerance, relative to the domain size.
BOUNDARY_TOLERANCE = 1e-6

_BOUNDARY_COLOURS = {
    "outlet": "tab:red",
    "wall": "tab:blue",
    "top": "tab:green",
    "axis": "tab:purple",
}


class AxisymmetricGmsh2D(fp.Gmsh2D):
    """Gmsh mesh of the (r, z) half plane of an axisymmetric domain.

    ``x`` is the radius ``r >= 0`` and ``y`` the axial coordinate ``z``.  As
    in FiPy's :class:`~fipy.meshes.CylindricalNonUniformGrid2D`, face areas
    are multiplied by the face-centre radius and cell volumes by the radius,
    so that FiPy's finite-volume sums become integrals over the body of
    revolution per radian: multiply ``cellVolumes`` by ``2*pi`` for the 3D
    volume (m^3) and face areas by ``2*pi`` for the 3D surface area (m^2).

    The cell volume is the exact first moment ``integral of r dA`` of the
    polygonal cell (the planar area times the radius of the area centroid).
    For triangles this equals the planar area times FiPy's cell-centre
    radius, which is what the cylindrical grid does; for other polygons it
    keeps the total volume exact (Pappus) where the vertex average would
    not.  Face areas ``r_face * length`` are exact for straight faces.

    FiPy's ``CellVariable.grad`` and ``faceGrad`` on this mesh sum the
    r-weighted areas over the r-weighted volumes and so add ``v / r`` to the
    radial part (FiPy issue #547); use :func:`gauss_gradient_operator` and
    :func:`face_gradient_operator`, which give the gradient in the (r, z)
    plane. FiPy's divergence-form terms (diffusion, convection) are right.

    Parameters
    ----------
    arg : str
        Path of an ``.msh`` file (or anything :class:`fipy.Gmsh2D` accepts).
    **kwargs
        Passed on to :class:`fipy.Gmsh2D`.

    Attributes
    ----------
    planar_face_lengths : numpy.ndarray
        Unscaled face lengths in the (r, z) plane (m).
    planar_cell_areas : numpy.ndarray
        Unscaled cell areas in the (r, z) plane (m^2).
    """

    def __init__(self, arg: str, **kwargs) -> None:
        super().__init__(arg, **kwargs)
        r = self.vertexCoords[0]
        extent = float(np.ptp(self.vertexCoords, axis=1).max())
        if r.min() < -1e-9 * extent:
            raise ValueError(f"AxisymmetricGmsh2D needs radii x >= 0, the mesh reaches x = {r.min():.6g} m")

    def _calcCellVolumes(self):
        # Divergence theorem with F = (r^2/2, 0): the cell's integral of
        # r dA is the sum over its straight faces of n_r * length * the face
        # mean of r^2/2, which is (r0^2 + r0 r1 + r1^2)/6.  Computed from
        # the vertices, so it does not matter whether _faceAreas has been
        # scaled by r yet.
        ends = np.take(self.vertexCoords, MA.filled(self.faceVertexIDs, 0), axis=1)
        r0, r1 = ends[0, 0], ends[0, 1]
        tangent = ends[:, 1] - ends[:, 0]
        length = np.sqrt((tangent**2).sum(axis=0))
        moment = self.faceNormals[0] * length * (r0 * r0 + r0 * r1 + r1 * r1) / 6.0
        per_cell = np.take(moment, self.cellFaceIDs) * self._cellToFaceOrientations
        return MA.filled(MA.sum(per_cell, 0))

    def _setGeometry(self, scaleLength=1.0):
        # Called from Mesh.__init__ both on construction and on unpickling,
        # so the r-weighting is applied in both cases.
        super()._setGeometry(scaleLength=scaleLength)
        self.planar_face_lengths = np.array(self._faceAreas, dtype=float)
        self.planar_cell_areas = np.array(_FiPyMesh._calcCellVolumes(self), dtype=float)
        radius = np.maximum(self._faceCenters[0], 0.0)
        self._faceAreas = self._faceAreas * radius
        # Everything FiPy derived from the planar face areas is rebuilt, in
        # the same order as Mesh._setGeometry/_setScaledValues do.
        self._scaledFaceAreas = self._scale["area"] * self._faceAreas
        self._areaProjections = self._calcAreaProjections()
        self._orientedAreaProjections = self._calcOrientedAreaProjections()
        self._faceAspectRatios = self._calcFaceAspectRatios()
        self._cellAreas = self._calcCellAreas()
        self._cellNormals = self._calcCellNormals()
        self._scaledCellVolumes = self._scale["volume"] * self._cellVolumes

    def _translate(self, vector):
        raise NotImplementedError("an axisymmetric mesh cannot be translated")

    def __mul__(self, factor):
        raise NotImplementedError("an axisymmetric mesh cannot be scaled")

    __rmul__ = __mul__


@dataclass(frozen=True)
class FaceCells:
    """The face-to-cell connectivity and measures of a FiPy mesh, as plain arrays.

    Attributes
    ----------
    interior : bool array over faces
    id0, id1 : int arrays over faces
        The cells on either side, ``faceCellIDs[0]`` and ``[1]``; a boundary
        face has its own cell on both sides.
    normals : (2, faces) array, from ``id0`` to ``id1`` (outward on the boundary)
    area : face areas (m, or m^2/rad axisymmetric)
    volume : cell volumes (m^2, or m^3/rad axisymmetric)
    """

    interior: np.ndarray
    id0: np.ndarray
    id1: np.ndarray
    normals: np.ndarray
    area: np.ndarray
    volume: np.ndarray


def face_cells(mesh) -> FaceCells:
    """:class:`FaceCells` of a FiPy mesh."""
    ids = np.asarray(mesh.faceCellIDs.filled(-1))
    interior = np.asarray(mesh.interiorFaces.value, dtype=bool)
    return FaceCells(
        interior=interior,
        id0=ids[0],
        id1=np.where(interior, ids[1], ids[0]),
        normals=np.asarray(mesh.faceNormals),
        area=np.asarray(mesh._faceAreas),
        volume=np.asarray(mesh.cellVolumes),
    )


def gauss_gradient_operator(mesh) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """The Gauss cell gradient (without constraints) as two sparse matrices (1/m).

    ``grad v = (Gx @ v, Gy @ v)``: the sum over the faces of a cell of the
    face value (FiPy's ``arithmeticFaceValue``, linear in the two cells; the
    cell's own value on the boundary) times the face's normal and length,
    over the cell's area. On a planar mesh this is FiPy's
    ``CellVariable.grad``. On an :class:`AxisymmetricGmsh2D` the lengths and
    areas are the planar ones, so the result is the gradient in the (r, z)
    plane: FiPy's own gradient sums the r-weighted areas over the r-weighted
    volumes, which adds ``v / r`` to the radial component (the gradient of a
    constant is not zero; FiPy issue #547). A product with these costs a few
    microseconds where FiPy's lazily evaluated gradient variable costs
    milliseconds.
    """
    fc = face_cells(mesh)
    n, faces = mesh.numberOfCells, np.arange(mesh.numberOfFaces)
    alpha = np.asarray(mesh._faceToCellDistanceRatio, dtype=float)
    interp = sp.csr_matrix(
        (np.r_[1.0 - alpha, alpha], (np.r_[faces, faces], np.r_[fc.id0, fc.id1])), shape=(faces.size, n)
    )
    inner = faces[fc.interior]
    rows = np.r_[fc.id0, fc.id1[inner]]
    cols = np.r_[faces, inner]
    if isinstance(mesh, AxisymmetricGmsh2D):
        projections, volume = fc.normals * mesh.planar_face_lengths, mesh.planar_cell_areas
    else:
        projections, volume = np.asarray(mesh._areaProjections, dtype=float), fc.volume
    out = []
    for k in range(2):
        vals = np.r_[projections[k], -projections[k][inner]] / volume[rows]
        out.append((sp.csr_matrix((vals, (rows, cols)), shape=(n, faces.size)) @ interp).tocsr())
    return out[0], out[1]


def face_gradient_operator(
    mesh, cell_gradient: tuple[sp.csr_matrix, sp.csr_matrix] | None = None
) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """FiPy's face gradient ``CellVariable.faceGrad`` (without constraints) as two sparse matrices (1/m).

    ``faceGrad v = (Fx @ v, Fy @ v)`` over the faces: the difference of the
    two cells over their distance along the face normal (zero on a boundary
    face), plus the tangential part of the mean of the two cells' gradients,
    which are those of :func:`gauss_gradient_operator` (pass them as
    ``cell_gradient`` if they are at hand). On a planar mesh this is FiPy's
    ``faceGrad``; on an :class:`AxisymmetricGmsh2D` it is the face gradient
    in the (r, z) plane, where FiPy's carries the ``v / r`` of its cell
    gradient into the tangential part.
    """
    if mesh.dim != 2:
        raise ValueError(f"face_gradient_operator needs a 2D mesh, got dim = {mesh.dim}")
    fc = face_cells(mesh)
    n, faces = mesh.numberOfCells, np.arange(mesh.numberOfFaces)
    ones = np.ones(faces.size)
    pick0 = sp.csr_matrix((ones, (faces, fc.id0)), shape=(faces.size, n))
    pick1 = sp.csr_matrix((ones, (faces, fc.id1)), shape=(faces.size, n))
    normal_part = sp.diags(1.0 / np.asarray(mesh._cellDistances, dtype=float)) @ (pick1 - pick0)
    mean = 0.5 * (pick0 + pick1)
    gx, gy = cell_gradient if cell_gradient is not None else gauss_gradient_operator(mesh)
    normals = np.asarray(mesh._orientedFaceNormals, dtype=float)
    tangents = np.asarray(mesh._faceTangents1, dtype=float)
    along = sp.diags(tangents[0]) @ mean @ gx + sp.diags(tangents[1]) @ mean @ gy
    return tuple((sp.diags(normals[k]) @ normal_part + sp.diags(tangents[k]) @ along).tocsr() for k in range(2))


def planar_face_lengths(mesh) -> np.ndarray:
    """Face lengths (m) in the 2D plane, unscaled even for axisymmetric meshes."""
    if isinstance(mesh, AxisymmetricGmsh2D):
        return mesh.planar_face_lengths
    return np.asarray(mesh._faceAreas, dtype=float)


def planar_cell_areas(mesh) -> np.ndarray:
    """Cell areas (m^2) in the 2D plane, unscaled even for axisymmetric meshes."""
    if isinstance(mesh, AxisymmetricGmsh2D):
        return mesh.planar_cell_areas
    return np.asarray(mesh.cellVolumes, dtype=float)


@dataclass(frozen=True)
class MeshReport:
    """Size and quality summary of a mesh.

    Attributes
    ----------
    cells, faces : int
        Number of cells and faces.
    h_min, h_max, h_mean : float
        Smallest, largest and mean cell size (m), the square root of the
        planar cell area (not of the axisymmetric volume).
    max_nonorthogonality_deg, mean_nonorthogonality_deg : float
        Worst and mean angle (degrees) between the line joining the two cell
        centres of an interior face and the face normal.
    planar_area : float
        Sum of the planar cell areas (m^2).
    axisymmetric : bool
        Whether the mesh is an axisymmetric half plane.
    """

    cells: int
    faces: int
    h_min: float
    h_max: float
    max_nonorthogonality_deg: float
    mean_nonorthogonality_deg: float
    h_mean: float = math.nan
    planar_area: float = math.nan
    axisymmetric: bool = False

    def as_dict(self) -> dict[str, float | int | bool]:
        """The fields as a plain dictionary."""
        return asdict(self)

    def __str__(self) -> str:
        kind = "axisymmetric" if self.axisymmetric else "planar"
        return "\n".join(
            [
                f"{kind} mesh: {self.cells} cells, {self.faces} faces",
                (
                    f"cell size: min {self.h_min * 1e3:.3g} mm, "
                    f"mean {self.h_mean * 1e3:.3g} mm, max {self.h_max * 1e3:.3g} mm"
                ),
                (
                    f"non-orthogonality: max {self.max_nonorthogonality_deg:.2f} deg, "
                    f"mean {self.mean_nonorthogonality_deg:.2f} deg"
                ),
                f"planar area: {self.planar_area:.6g} m^2",
            ]
        )


def mesh_report(mesh) -> MeshReport:
    """Size and quality summary of a 2D FiPy mesh.

    Parameters
    ----------
    mesh : fipy mesh
        A 2D FiPy mesh, planar or :class:`AxisymmetricGmsh2D`.

    Returns
    -------
    MeshReport
    """
    areas = planar_cell_areas(mesh)
    h = np.sqrt(areas)
    centres = np.asarray(mesh._cellCenters, dtype=float)
    interior = np.asarray(mesh.interiorFaces.value, dtype=bool)
    ids = MA.filled(mesh.faceCellIDs, 0)[:, interior]
    joins = centres[:, ids[1]] - centres[:, ids[0]]
    normals = np.asarray(mesh.faceNormals, dtype=float)[:, interior]
    if joins.shape[1]:
        cosine = np.abs((joins * normals).sum(axis=0)) / np.sqrt((joins**2).sum(axis=0))
        angles = np.degrees(np.arccos(np.clip(cosine, 0.0, 1.0)))
        worst, mean = float(angles.max()), float(angles.mean())
    else:
        worst = mean = 0.0
    return MeshReport(
        cells=int(mesh.numberOfCells),
        faces=int(mesh.numberOfFaces),
        h_min=float(h.min()),
        h_max=float(h.max()),
        max_nonorthogonality_deg=worst,
        mean_nonorthogonality_deg=mean,
        h_mean=float(h.mean()),
        planar_area=float(areas.sum()),
        axisymmetric=isinstance(mesh, AxisymmetricGmsh2D),
    )


@dataclass
class SiloMesh:
    """A FiPy mesh together with its geometry and named boundary faces.

    Attributes
    ----------
    mesh : fipy.Gmsh2D or AxisymmetricGmsh2D
        The FiPy mesh (coordinates in m).
    geometry : SiloGeometry, ColumnGeometry or HopperSectorGeometry
        The geometry it was generated from.
    boundaries : dict of str to numpy.ndarray
        For every name in :data:`~fipyseg.geometry.shapes.BOUNDARY_NAMES`, a
        boolean array over ``mesh.numberOfFaces``, True on the exterior
        faces of that boundary (all False if the geometry lacks it).
    msh_path : pathlib.Path, optional
        The ``.msh`` file the mesh was read from.
    """

    mesh: fp.Gmsh2D
    geometry: Geometry
    boundaries: dict[str, np.ndarray]
    msh_path: Path | None = field(default=None)

    @property
    def axisymmetric(self) -> bool:
        """Whether the mesh is an axisymmetric (r, z) half plane."""
        return isinstance(self.mesh, AxisymmetricGmsh2D)

    @property
    def planar_face_lengths(self) -> np.ndarray:
        """Unscaled face lengths in the 2D plane (m)."""
        return planar_face_lengths(self.mesh)

    @property
    def planar_cell_areas(self) -> np.ndarray:
        """Unscaled cell areas in the 2D plane (m^2)."""
        return planar_cell_areas(self.mesh)

    def face_mask(self, name: str) -> fp.FaceVariable:
        """Boolean face variable selecting one boundary.

        Usable as ``var.constrain(value, where=silo_mesh.face_mask("top"))``
        and in boundary flux expressions.

        Parameters
        ----------
        name : str
            One of ``outlet``, ``wall``, ``top``, ``axis``.
        """
        if name not in self.boundaries:
            raise KeyError(f"unknown boundary {name!r}; known: {tuple(self.boundaries)}")
        return fp.FaceVariable(mesh=self.mesh, value=self.boundaries[name].copy())

    def boundary_length(self, name: str) -> float:
        """Total planar length (m) of the faces of boundary `name`."""
        return float(self.planar_face_lengths[self.boundaries[name]].sum())

    def report(self) -> MeshReport:
        """Size and quality summary, see :func:`mesh_report`."""
        return mesh_report(self.mesh)


def _ensure_gmsh_on_path() -> None:
    """Make the ``gmsh`` executable findable for FiPy's version check.

    FiPy runs ``gmsh --version`` even to read an existing file and refuses
    the file if that fails.  The gmsh wheel installs the executable next to
    the interpreter, which is not on PATH when a venv's python is run
    without activating the venv.
    """
    if shutil.which("gmsh") is not None:
        return
    bin_dir = Path(sys.executable).parent
    if shutil.which("gmsh", path=str(bin_dir)) is not None:
        os.environ["PATH"] = os.pathsep.join([str(bin_dir), os.environ.get("PATH", "")])
        return
    raise RuntimeError(
        "FiPy needs the gmsh executable on PATH to read meshes; install gmsh or add its directory to PATH"
    )


def classify_boundaries(mesh, geometry: Geometry) -> dict[str, np.ndarray]:
    """Assign every exterior face of `mesh` to the nearest boundary segment.

    Both vertices of a face must lie within ``1e-6 * domain size`` of the
    segment.  Vertices rather than the face centre are tested because the
    centre of a chord lies inside an arc by the sagitta, which is far
    larger than the tolerance.

    Parameters
    ----------
    mesh : fipy mesh
        2D FiPy mesh (m).
    geometry : SiloGeometry, ColumnGeometry or HopperSectorGeometry
        The geometry the mesh discretises.

    Returns
    -------
    dict of str to numpy.ndarray
        Boolean face masks, one per name in ``BOUNDARY_NAMES``.

    Raises
    ------
    RuntimeError
        If, on a serial mesh, an exterior face lies on no segment.
    """
    segments = geometry.segments()
    exterior = np.flatnonzero(np.asarray(mesh.exteriorFaces.value, dtype=bool))
    vertex_ids = MA.filled(mesh.faceVertexIDs, 0)[:, exterior]
    xy = np.asarray(mesh.vertexCoords, dtype=float)
    x0, y0 = xy[0, vertex_ids[0]], xy[1, vertex_ids[0]]
    x1, y1 = xy[0, vertex_ids[1]], xy[1, vertex_ids[1]]
    misfit = np.array([np.maximum(s.distance(x0, y0), s.distance(x1, y1)) for s in segments])
    nearest = np.argmin(misfit, axis=0)
    matched = misfit[nearest, np.arange(exterior.size)] <= (BOUNDARY_TOLERANCE * geometry.domain_size)
    # Under MPI the outer faces of the ghost cells are exterior too and
    # legitimately lie on no segment; only a serial mesh must be covered.
    if not matched.all() and mesh.communicator.Nproc == 1:
        bad = exterior[~matched][0]
        cx, cy = np.asarray(mesh._faceCenters, dtype=float)[:, bad]
        raise RuntimeError(
            f"{(~matched).sum()} exterior faces lie on no boundary segment, "
            f"e.g. the face centred at ({cx:.6g}, {cy:.6g}) m"
        )
    boundaries = {name: np.zeros(mesh.numberOfFaces, dtype=bool) for name in BOUNDARY_NAMES}
    names = np.array([s.name for s in segments])
    for name in BOUNDARY_NAMES:
        boundaries[name][exterior[matched & (names[nearest] == name)]] = True
    return boundaries


def load_mesh(geometry: Geometry, msh_path: str | Path) -> SiloMesh:
    """Read a gmsh ``.msh`` file into FiPy and find its boundaries.

    Parameters
    ----------
    geometry : SiloGeometry, ColumnGeometry or HopperSectorGeometry
        The geometry the file was generated from; an axisymmetric geometry
        gives an :class:`AxisymmetricGmsh2D` mesh, otherwise a
        :class:`fipy.Gmsh2D`.
    msh_path : str or pathlib.Path
        The mesh file (msh2 format).

    Returns
    -------
    SiloMesh
    """
    msh_path = Path(msh_path)
    if not msh_path.is_file():
        raise FileNotFoundError(f"no mesh file at {msh_path}")
    _ensure_gmsh_on_path()
    mesh_class = AxisymmetricGmsh2D if geometry.axisymmetric else fp.Gmsh2D
    mesh = mesh_class(str(msh_path))
    if mesh.numberOfCells == 0:
        raise RuntimeError(f"{msh_path} holds no 2D cells")
    return SiloMesh(
        mesh=mesh,
        geometry=geometry,
        boundaries=classify_boundaries(mesh, geometry),
        msh_path=msh_path,
    )


def make_mesh(
    geometry: Geometry,
    directory: str | Path,
    *,
    element: str | None = None,
    filename: str = "mesh.msh",
    max_cells: int | None = None,
) -> SiloMesh:
    """Generate ``directory/filename`` with :func:`build_mesh` and load it.

    Parameters
    ----------
    geometry : SiloGeometry, ColumnGeometry or HopperSectorGeometry
        Domain description (m).
    directory : str or pathlib.Path
        Output directory, created if missing.
    element : {"triangle", "quad"}, optional
        See :func:`~fipyseg.geometry.builder.build_mesh`.
    filename : str, optional
        Name of the mesh file.
    max_cells : int, optional
        Refuse, before anything is made, a mesh expected to have more cells
        (:func:`~fipyseg.geometry.builder.estimate_cells`); default
        :data:`fipyseg.resources.DEFAULT_MAX_CELLS`, as ``limits.max_cells``.

    Returns
    -------
    SiloMesh

    Raises
    ------
    fipyseg.errors.SceneError
        ``limits.max_cells``, if the expected cell count is above `max_cells`.
    """
    from fipyseg.resources import DEFAULT_MAX_CELLS, check_cells  # imports this package

    if isinstance(geometry, Geometry):  # build_mesh refuses anything else
        check_cells(geometry, DEFAULT_MAX_CELLS if max_cells is None else max_cells, element=element)
    path = build_mesh(geometry, Path(directory) / filename, element=element)
    return load_mesh(geometry, path)


def plot_mesh(silo_mesh: SiloMesh, path: str | Path, *, title: str | None = None) -> Path:
    """Draw the mesh and its named boundaries to a PNG file.

    Cell edges are thin grey lines; each boundary has its own colour and a
    legend entry.  Axes are in millimetres with equal aspect.  No window is
    opened and pyplot's global state is not touched.

    Parameters
    ----------
    silo_mesh : SiloMesh
        The mesh to draw.
    path : str or pathlib.Path
        Output PNG file; parent directories are created.
    title : str, optional
        Figure title.

    Returns
    -------
    pathlib.Path
        The path of the written file.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure

    mesh = silo_mesh.mesh
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mm = 1e3 * np.asarray(mesh.vertexCoords, dtype=float)
    ids = MA.filled(mesh.faceVertexIDs, 0)
    # (faces, 2 end points, 2 coordinates) as LineCollection expects.
    lines = np.stack([mm[:, ids[0]].T, mm[:, ids[1]].T], axis=1)

    x0, y0, x1, y1 = silo_mesh.geometry.bounding_box()
    aspect = (y1 - y0) / max(x1 - x0, 1e-30)
    width = 6.0
    height = float(np.clip(width * aspect, 3.0, 12.0))
    fig = Figure(figsize=(width, height), dpi=150)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax.add_collection(LineCollection(lines, colors="0.6", linewidths=0.25, zorder=1))
    for name in BOUNDARY_NAMES:
        mask = silo_mesh.boundaries.get(name)
        if mask is None or not mask.any():
            continue
        ax.add_collection(
            LineCollection(
                lines[mask],
                colors=_BOUNDARY_COLOURS[name],
                linewidths=1.8,
                label=name,
                zorder=2,
            )
        )
    # Margins keep the boundary lines clear of the axes frame.
    ax.margins(0.03)
    ax.autoscale_view()
    ax.set_aspect("equal")
    radial = "r" if silo_mesh.axisymmetric else "x"
    ax.set_xlabel(f"{radial} (mm)")
    ax.set_ylabel("z (mm)" if silo_mesh.axisymmetric else "y (mm)")
    if title:
        ax.set_title(title)
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    fig.savefig(path, format="png", bbox_inches="tight")
    return path
