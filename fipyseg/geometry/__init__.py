"""Silo geometries, gmsh mesh generation and FiPy mesh loading.

Lengths are in metres.  See :mod:`fipyseg.geometry.shapes` for the
coordinate conventions and boundary names.
"""

from fipyseg.geometry.builder import build_mesh, cell_size_for_cells, estimate_cells, target_cell_size
from fipyseg.geometry.mesh import (
    AxisymmetricGmsh2D,
    MeshReport,
    SiloMesh,
    classify_boundaries,
    load_mesh,
    make_mesh,
    mesh_report,
    planar_cell_areas,
    planar_face_lengths,
    plot_mesh,
)
from fipyseg.geometry.presets import (
    GEOMETRY_PRESETS,
    RESOLUTIONS,
    PresetInfo,
    list_geometry_presets,
    preset_geometry,
    preset_info,
)
from fipyseg.geometry.shapes import (
    BOUNDARY_NAMES,
    ColumnGeometry,
    DiskGeometry,
    Geometry,
    HopperSectorGeometry,
    RectangleGeometry,
    Segment,
    SiloGeometry,
)

__all__ = [
    "BOUNDARY_NAMES",
    "GEOMETRY_PRESETS",
    "RESOLUTIONS",
    "AxisymmetricGmsh2D",
    "ColumnGeometry",
    "DiskGeometry",
    "Geometry",
    "HopperSectorGeometry",
    "MeshReport",
    "PresetInfo",
    "RectangleGeometry",
    "Segment",
    "SiloGeometry",
    "SiloMesh",
    "build_mesh",
    "cell_size_for_cells",
    "classify_boundaries",
    "estimate_cells",
    "list_geometry_presets",
    "load_mesh",
    "make_mesh",
    "mesh_report",
    "planar_cell_areas",
    "planar_face_lengths",
    "plot_mesh",
    "preset_geometry",
    "preset_info",
    "target_cell_size",
]
