"""Mesh generation with the gmsh Python API.

The mesh is written as an ASCII Gmsh 2.2 (``msh2``) file, which FiPy's
:class:`fipy.Gmsh2D` reads directly.  No physical groups are written: FiPy
loses them under MPI with gmsh 4.x, so boundaries are identified afterwards
from the face geometry (see :mod:`fipyseg.geometry.mesh`).  Without physical
groups gmsh saves every element, and FiPy builds its cells from the 2D
elements and ignores the rest.
"""

from __future__ import annotations

import ctypes
import itertools
import math
import os
import pickle
import signal
import subprocess
import sys
from pathlib import Path

import gmsh
import numpy as np
from matplotlib.path import Path as PolygonPath

from fipyseg.geometry.shapes import (
    ColumnGeometry,
    Geometry,
    Segment,
    SiloGeometry,
)

__all__ = [
    "IN_PROCESS_CELLS",
    "OUTLET_GRADING_WIDTHS",
    "WALL_GRADING_CELLS",
    "build_mesh",
    "cell_size_for_cells",
    "estimate_cells",
    "target_cell_size",
]

#: Distance over which the outlet refinement grades back to the global cell
#: size, in outlet widths (diameters).
OUTLET_GRADING_WIDTHS = 3.0

#: Distance over which the wall refinement grades back to the global cell
#: size, in global cell sizes.
WALL_GRADING_CELLS = 3.0

#: Meshes expected (:func:`estimate_cells`) to have more cells than this are
#: generated in a child process, which a Ctrl-C stops at once; smaller ones,
#: which gmsh meshes in a moment on one core (with the smoothing passes of
#: :func:`build_mesh`), in this process.
IN_PROCESS_CELLS = 20_000

_ELEMENTS = ("triangle", "quad")


def _threshold(
    distance: np.ndarray,
    size_min: float,
    size_max: float,
    dist_min: float,
    dist_max: float,
) -> np.ndarray:
    """Linear ramp from `size_min` to `size_max`, as gmsh's Threshold field."""
    t = np.clip((distance - dist_min) / (dist_max - dist_min), 0.0, 1.0)
    return size_min + t * (size_max - size_min)


def _outlet_ramp(geometry: SiloGeometry) -> tuple[float, float, float, float]:
    h = geometry.cell_size
    return (
        h * geometry.outlet_refinement,
        h,
        0.0,
        OUTLET_GRADING_WIDTHS * geometry.outlet_width,
    )


def _wall_ramp(geometry: SiloGeometry) -> tuple[float, float, float, float]:
    h = geometry.cell_size
    return (h * geometry.wall_refinement, h, 0.0, WALL_GRADING_CELLS * h)


def target_cell_size(geometry: Geometry, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Target cell size (m) at points, as prescribed to gmsh by the size fields.

    Parameters
    ----------
    geometry : SiloGeometry, ColumnGeometry or HopperSectorGeometry
        Domain description.
    x, y : array_like
        Point coordinates (m).

    Returns
    -------
    numpy.ndarray
        Target element edge length (m) at each point.
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    size = np.full(np.broadcast(x, y).shape, float(geometry.cell_size))
    if not isinstance(geometry, SiloGeometry):
        return size
    segments = geometry.segments()
    if geometry.outlet_refinement < 1.0:
        d = _min_distance([s for s in segments if s.name == "outlet"], x, y)
        size = np.minimum(size, _threshold(d, *_outlet_ramp(geometry)))
    if geometry.wall_refinement < 1.0:
        d = _min_distance([s for s in segments if s.name == "wall"], x, y)
        size = np.minimum(size, _threshold(d, *_wall_ramp(geometry)))
    return size


def _min_distance(segments: list[Segment], x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.min([s.distance(x, y) for s in segments], axis=0)


def _boundary_polygon(geometry: Geometry, points_per_arc: int = 256) -> np.ndarray:
    """Closed polyline (m) around the domain, arcs finely sampled."""
    chain = _oriented_segments(geometry.segments())
    vertices: list[np.ndarray] = []
    for segment, forward in chain:
        pts = segment.points(points_per_arc if segment.kind == "arc" else 2)
        if not forward:
            pts = pts[:, ::-1]
        vertices.append(pts[:, :-1])
    return np.hstack(vertices).T


def cell_size_for_cells(geometry: Geometry, n_cells: int) -> float:
    """Estimate the global cell size giving about `n_cells` triangles.

    The estimate integrates the local target size of the refinement fields
    over the planar domain, assuming every triangle covers the area of an
    equilateral triangle whose edge is the local target size.  Expect the
    real count to be within a few per cent of `n_cells` (gmsh's
    Frontal-Delaunay triangles on the presets: 1 to 4 % more cells).

    Parameters
    ----------
    geometry : SiloGeometry, ColumnGeometry or HopperSectorGeometry
        Domain; only its shape and refinement factors are used.
    n_cells : int
        Desired number of cells.

    Returns
    -------
    float
        Global cell size (m) to pass to ``geometry.with_cell_size``.  For a
        :class:`ColumnGeometry` the cell height that gives
        ``cells_high * cells_wide`` closest to `n_cells`.
    """
    if n_cells < 1:
        raise ValueError(f"n_cells must be >= 1, got {n_cells!r}")
    if isinstance(geometry, ColumnGeometry):
        cells_high = max(1, round(n_cells / geometry.cells_wide))
        return geometry.height / cells_high

    x0, y0, x1, y1 = geometry.bounding_box()
    n_side = 400
    dx, dy = (x1 - x0) / n_side, (y1 - y0) / n_side
    xs = x0 + dx * (np.arange(n_side) + 0.5)
    ys = y0 + dy * (np.arange(n_side) + 0.5)
    gx, gy = np.meshgrid(xs, ys)
    inside = PolygonPath(_boundary_polygon(geometry)).contains_points(np.column_stack([gx.ravel(), gy.ravel()]))
    px, py = gx.ravel()[inside], gy.ravel()[inside]
    equilateral = math.sqrt(3.0) / 4.0

    def estimated_cells(h: float) -> float:
        local = target_cell_size(geometry.with_cell_size(h), px, py)
        return float(np.sum(dx * dy / (equilateral * local**2)))

    # The count falls monotonically with h, so bisect on log(h).
    lo = math.log(geometry.domain_size * 1e-6)
    hi = math.log(geometry.domain_size)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if estimated_cells(math.exp(mid)) > n_cells:
            lo = mid
        else:
            hi = mid
    return math.exp(0.5 * (lo + hi))


#: Area of an equilateral triangle over the square of its edge: the cell of
#: edge ``h`` that gmsh's Frontal-Delaunay triangles approximate.
_EQUILATERAL = math.sqrt(3.0) / 4.0


def _ramp_cells(length: float, growth: float, fraction: float, span: float) -> float:
    """Cells added by one refinement ramp beyond those at the global size.

    Lengths are in global cell sizes. The ramp's size grows linearly from
    ``fraction`` on the refined curves to 1 at distance ``span``; the curve
    at distance ``d`` inside the domain is taken as ``length + growth * d``
    long (``growth`` is the angle, rad, the domain opens round the curves'
    free ends). The integral of ``1 / (equilateral * size^2)`` over that
    band, less the same band at the global size, in closed form.
    """
    if not fraction < 1.0:
        return 0.0
    f = fraction
    # the integrals of (f + b d)^-2 - 1 and of d ((f + b d)^-2 - 1) over [0, span], b = (1 - f) / span
    strip = length * span * (1.0 / f - 1.0)
    fan = growth * span * span * ((math.log(1.0 / f) + f - 1.0) / (1.0 - f) ** 2 - 0.5)
    return (strip + fan) / _EQUILATERAL


def estimate_cells(geometry: Geometry, element: str | None = None) -> int:
    """Expected number of cells of :func:`build_mesh` for `geometry`, without meshing.

    Cheap (closed form, no sampling), so it can guard a request before gmsh
    runs. A :class:`ColumnGeometry` gives its exact ``cells_high *
    cells_wide``. Otherwise the planar area is divided by the area of an
    equilateral triangle of the global cell size (a square of it for
    ``element="quad"``), and a silo's outlet and wall refinement ramps add
    the cells of their graded bands near the outlet and the walls. The bands
    are taken as straight strips along the refined curves widened by the
    angle the hopper opens at the outlet's ends (where the two bands meet,
    both are counted), and half a cell is added per boundary edge. On the
    presets, planar and axisymmetric, and on silos with stronger outlet or
    wall refinement the estimate is within 5 % of gmsh's count
    (``tests/test_resources.py`` holds it to 10 %).

    Parameters
    ----------
    geometry : SiloGeometry, ColumnGeometry, HopperSectorGeometry, RectangleGeometry or DiskGeometry
        Domain description (m).
    element : {"triangle", "quad"}, optional
        As for :func:`build_mesh`.

    Returns
    -------
    int
        Estimated number of 2D cells, at least 1 and at most ``sys.maxsize``.
    """
    if isinstance(geometry, ColumnGeometry):
        return geometry.cells_high * geometry.cells_wide
    h = geometry.cell_size
    shape = 1.0 if element == "quad" else _EQUILATERAL  # cell area over h^2
    area = geometry.planar_area() / h / h  # in cell sizes squared (h * h could round to zero)
    cells = area / shape
    # the boundary's half cells: the cells along the boundary are cut to fit it, so there are more of
    # them than the area alone gives, about half a cell per boundary edge on the presets' meshes
    cells += 0.5 * sum(s.length for s in geometry.segments()) / h
    if isinstance(geometry, SiloGeometry):
        refined = 0.0
        smallest = 1.0
        if geometry.outlet_refinement < 1.0:
            ends = 1 if geometry.axisymmetric else 2
            outlet = geometry.outlet_radius if geometry.axisymmetric else geometry.outlet_width
            growth = ends * math.radians(geometry.hopper_half_angle)
            span = OUTLET_GRADING_WIDTHS * geometry.outlet_width / h
            refined += _ramp_cells(outlet / h, growth, geometry.outlet_refinement, span)
            smallest = min(smallest, geometry.outlet_refinement)
        if geometry.wall_refinement < 1.0:
            walls = sum(s.length for s in geometry.segments() if s.name == "wall")
            refined += _ramp_cells(walls / h, 0.0, geometry.wall_refinement, WALL_GRADING_CELLS)
            smallest = min(smallest, geometry.wall_refinement)
        # the ramps' cells are counted as triangles; no more cells than if all of the domain had the smallest size
        cells = min(cells + refined * _EQUILATERAL / shape, area / shape / smallest / smallest)
    if not cells < sys.maxsize:  # also inf: a cell size next to nothing
        return sys.maxsize
    return max(1, math.ceil(cells))


def _oriented_segments(segments: list[Segment]) -> list[tuple[Segment, bool]]:
    """Pair each segment with True if it is traversed from its first end point.

    The segments must form a single closed loop in the listed order.
    """
    scale = max(s.length for s in segments)
    tol = 1e-9 * scale
    chain: list[tuple[Segment, bool]] = []
    first_start, first_end = segments[0].endpoints
    second = segments[1].endpoints if len(segments) > 1 else ()
    # The first segment's direction is whichever makes it lead into the
    # second one.
    forward = any(math.dist(first_end, p) <= tol for p in second)
    current = first_end if forward else first_start
    chain.append((segments[0], forward))
    for segment in segments[1:]:
        a, b = segment.endpoints
        if math.dist(a, current) <= tol:
            chain.append((segment, True))
            current = b
        elif math.dist(b, current) <= tol:
            chain.append((segment, False))
            current = a
        else:
            raise ValueError("geometry segments do not form a closed chain")
    start = first_start if forward else first_end
    if math.dist(current, start) > tol:
        raise ValueError("geometry segments do not close the loop")
    return chain


class _PointRegistry:
    """Create each geo-kernel point once, keyed by rounded coordinates."""

    def __init__(self, scale: float) -> None:
        self._quantum = 1e-10 * scale
        self._tags: dict[tuple[int, int], int] = {}

    def __call__(self, p: tuple[float, float]) -> int:
        key = (round(p[0] / self._quantum), round(p[1] / self._quantum))
        if key not in self._tags:
            self._tags[key] = gmsh.model.geo.addPoint(p[0], p[1], 0.0)
        return self._tags[key]


def _add_curves(segment: Segment, point: _PointRegistry) -> list[int]:
    """Add the gmsh curves of one segment, in the segment's own direction."""
    a, b = segment.endpoints
    if segment.kind == "line":
        return [gmsh.model.geo.addLine(point(a), point(b))]
    # gmsh arcs must be shorter than pi, so split long arcs evenly.
    span = segment.angle_end - segment.angle_start
    pieces = max(1, math.ceil(span / (0.75 * math.pi)))
    angles = np.linspace(segment.angle_start, segment.angle_end, pieces + 1)
    cx, cy = segment.center
    centre = point(segment.center)
    tags = []
    ends = [(cx + segment.radius * math.cos(t), cy + segment.radius * math.sin(t)) for t in angles]
    # Snap the first and last points to the exact end points so they merge
    # with the neighbouring segments.
    ends[0], ends[-1] = a, b
    for p, q in itertools.pairwise(ends):
        tags.append(gmsh.model.geo.addCircleArc(point(p), centre, point(q)))
    return tags


def _set_size_fields(
    geometry: SiloGeometry,
    curves: dict[str, list[int]],
    curve_lengths: dict[int, float],
) -> None:
    """Background size field: global size, refined near outlet and walls."""
    field = gmsh.model.mesh.field
    h = geometry.cell_size
    fields = []
    constant = field.add("MathEval")
    field.setString(constant, "F", repr(float(h)))
    fields.append(constant)

    ramps = []
    if geometry.outlet_refinement < 1.0:
        ramps.append((curves["outlet"], _outlet_ramp(geometry)))
    if geometry.wall_refinement < 1.0:
        ramps.append((curves["wall"], _wall_ramp(geometry)))
    for curve_tags, (size_min, size_max, dist_min, dist_max) in ramps:
        distance = field.add("Distance")
        field.setNumbers(distance, "CurvesList", curve_tags)
        # Sample the curves well below the smallest cell size so the
        # distance seen by the size field is smooth along the curve.
        longest = max(curve_lengths[t] for t in curve_tags)
        samples = math.ceil(longest / (0.25 * size_min)) + 1
        field.setNumber(distance, "Sampling", min(max(samples, 20), 20000))
        threshold = field.add("Threshold")
        field.setNumber(threshold, "InField", distance)
        field.setNumber(threshold, "SizeMin", size_min)
        field.setNumber(threshold, "SizeMax", size_max)
        field.setNumber(threshold, "DistMin", dist_min)
        field.setNumber(threshold, "DistMax", dist_max)
        fields.append(threshold)

    background = field.add("Min")
    field.setNumbers(background, "FieldsList", fields)
    field.setAsBackgroundMesh(background)


def build_mesh(geometry: Geometry, path: str | Path, *, element: str | None = None) -> Path:
    """Generate a 2D mesh of `geometry` and write it as an ASCII msh2 file.

    Parameters
    ----------
    geometry : SiloGeometry, ColumnGeometry, HopperSectorGeometry, RectangleGeometry or DiskGeometry
        Domain description; lengths in metres.
    path : str or pathlib.Path
        Output file; should end in ``.msh``.  Parent directories are created.
    element : {"triangle", "quad"}, optional
        Element type of unstructured meshes.  ``"quad"`` recombines the
        triangles into quadrilaterals (a few triangles may remain).  The
        default is triangles, except for :class:`ColumnGeometry`, which is
        always meshed with structured (transfinite) quadrilaterals.

    Returns
    -------
    pathlib.Path
        The path of the written file.

    Notes
    -----
    Same input gives a byte-identical file.  If the caller already holds a
    gmsh session it is reused (a separate model is added and removed
    again), but the options set here stay set.  Otherwise a mesh expected
    to have more than :data:`IN_PROCESS_CELLS` cells is generated in a child
    process, so that a Ctrl-C (KeyboardInterrupt) stops it at once; the
    partial file is removed either way.
    """
    if element is not None and element not in _ELEMENTS:
        raise ValueError(f"element must be one of {_ELEMENTS}, got {element!r}")
    if isinstance(geometry, ColumnGeometry) and element == "triangle":
        raise ValueError("ColumnGeometry is always meshed with structured quads")
    if not isinstance(geometry, Geometry):
        raise TypeError(f"cannot mesh a {type(geometry).__name__}")
    geometry.validate()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.stem}.{os.getpid()}.partial.msh")
    try:
        if gmsh.isInitialized() or estimate_cells(geometry, element) <= IN_PROCESS_CELLS:
            _write_mesh(geometry, element, partial)
        else:
            _write_mesh_in_child(geometry, element, partial)
        # gmsh picks the format from the extension, so the temporary file
        # keeps ".msh"; the rename makes the final file appear atomically.
        os.replace(partial, path)
    finally:
        partial.unlink(missing_ok=True)
    return path


def _initialize_gmsh() -> None:
    """Start a gmsh session, keeping this process's SIGTERM handler.

    gmsh's initialisation resets SIGTERM to the default action at the C
    level (the process would die without clean-up, leaving a staging
    folder); the handler Python had is installed again.
    """
    import threading

    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.getsignal(signal.SIGTERM) if main_thread else None
    gmsh.initialize(readConfigFiles=False, interruptible=False)
    if previous is not None:
        signal.signal(signal.SIGTERM, previous)


def _write_mesh(geometry: Geometry, element: str | None, target: Path) -> None:
    """Mesh `geometry` with gmsh in this process and write it to `target` (msh2)."""
    owns_session = not gmsh.isInitialized()
    if owns_session:
        # No config files, so a user's gmshrc cannot change the mesh; not
        # interruptible, because installing a SIGINT handler fails outside
        # the main thread (and gmsh's would kill the process without any
        # clean-up): a Ctrl-C is seen once gmsh returns, which
        # IN_PROCESS_CELLS keeps short.
        _initialize_gmsh()
        previous_model = None
    else:
        previous_model = gmsh.model.getCurrent()
    model_name = f"fipyseg-{os.getpid()}-{id(geometry)}"
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add(model_name)
        gmsh.model.setCurrent(model_name)
        _build_model(geometry, element)
        gmsh.option.setNumber("Mesh.MshFileVersion", 2.2)
        gmsh.option.setNumber("Mesh.Binary", 0)
        gmsh.option.setNumber("Mesh.SaveAll", 0)
        gmsh.write(str(target))
    finally:
        if owns_session:
            gmsh.finalize()
        else:
            if model_name in gmsh.model.list():
                gmsh.model.setCurrent(model_name)
                gmsh.model.remove()
            if previous_model in gmsh.model.list():
                gmsh.model.setCurrent(previous_model)


_CHILD = "from fipyseg.geometry.builder import _child_main; _child_main()"


def _write_mesh_in_child(geometry: Geometry, element: str | None, target: Path) -> None:
    """:func:`_write_mesh` in a child process, killed if this one is interrupted (or fails) meanwhile.

    gmsh's meshing loop is C++ and does not return to Python, so in this
    process a Ctrl-C would wait for the whole mesh; the parent instead waits
    for the child, sees the KeyboardInterrupt at once and kills the child.
    """
    root = str(Path(__file__).resolve().parents[2])  # the folder holding the fipyseg package
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
    payload = pickle.dumps((geometry, element, str(target), os.getpid()))
    child = subprocess.Popen(
        [sys.executable, "-c", _CHILD],
        stdin=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env=env,
    )
    try:
        _, err = child.communicate(payload)
    except BaseException:
        child.kill()
        child.wait()
        raise
    if child.returncode != 0:
        lines = err.decode(errors="replace").strip().splitlines()
        raise RuntimeError(
            f"gmsh failed in its child process (exit code {child.returncode}): {lines[-1] if lines else 'no message'}"
        )


def _child_main() -> None:
    """Entry point of the meshing child process: arguments pickled on standard input, errors on standard error."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent stops the child
    geometry, element, target, parent = pickle.loads(sys.stdin.buffer.read())
    try:  # Linux: die with the parent, also when it is killed without a chance to kill the child
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (AttributeError, OSError, TypeError):  # no prctl (not Linux)
        pass
    if os.getppid() != parent:  # the parent died before prctl
        raise SystemExit(1)
    try:
        _write_mesh(geometry, element, Path(target))
    except Exception as exc:
        sys.stderr.write(f"{type(exc).__name__}: {exc}\n")
        raise SystemExit(1) from None


def _build_model(geometry: Geometry, element: str | None) -> None:
    """Create the geometry and the 2D mesh in the current gmsh model."""
    segments = geometry.segments()
    point = _PointRegistry(geometry.domain_size)
    loop_tags: list[int] = []
    curves: dict[str, list[int]] = {}
    curve_lengths: dict[int, float] = {}
    side_curves: list[list[int]] = []
    for segment, forward in _oriented_segments(segments):
        tags = _add_curves(segment, point)
        curves.setdefault(segment.name, []).extend(tags)
        curve_lengths.update((t, segment.length / len(tags)) for t in tags)
        side_curves.append(tags)
        loop_tags.extend(tags if forward else [-t for t in reversed(tags)])
    loop = gmsh.model.geo.addCurveLoop(loop_tags)
    surface = gmsh.model.geo.addPlaneSurface([loop])
    gmsh.model.geo.synchronize()

    opt = gmsh.option.setNumber
    opt("General.NumThreads", 1)
    opt("Mesh.MeshSizeExtendFromBoundary", 0)
    opt("Mesh.MeshSizeFromPoints", 0)
    opt("Mesh.MeshSizeFromCurvature", 0)
    opt("Mesh.MeshSizeMin", 0.0)
    # The size fields rule; the cap only guards against a field mistake.
    opt("Mesh.MeshSizeMax", geometry.cell_size)
    opt("Mesh.RecombineAll", 0)
    opt("Mesh.ElementOrder", 1)
    # A few more Laplacian smoothing passes than gmsh's default of one
    # lower the non-orthogonality FiPy's two-point fluxes are sensitive to.
    opt("Mesh.Smoothing", 5)

    if isinstance(geometry, ColumnGeometry):
        mesh = gmsh.model.mesh
        # Segment order is bottom, right, top, left.
        counts = (geometry.cells_wide, geometry.cells_high) * 2
        for tags, n in zip(side_curves, counts, strict=True):
            for tag in tags:
                mesh.setTransfiniteCurve(tag, n + 1)
        mesh.setTransfiniteSurface(surface)
        mesh.setRecombine(2, surface)
    else:
        if isinstance(geometry, SiloGeometry):
            _set_size_fields(geometry, curves, curve_lengths)
        else:
            field = gmsh.model.mesh.field
            constant = field.add("MathEval")
            field.setString(constant, "F", repr(float(geometry.cell_size)))
            field.setAsBackgroundMesh(constant)
        if element == "quad":
            opt("Mesh.Algorithm", 8)
            opt("Mesh.RecombinationAlgorithm", 1)
            gmsh.model.mesh.setRecombine(2, surface)
        else:
            opt("Mesh.Algorithm", 6)
    gmsh.model.mesh.generate(2)
