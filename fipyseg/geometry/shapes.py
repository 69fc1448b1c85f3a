"""Geometry descriptions of the simulated domains and their boundary segments.

All lengths are in metres and all angles of the public fields are in
degrees, except the arc angles of :class:`Segment`, which are in radians.

Coordinates are 2D: ``x`` is horizontal (the radius ``r`` in axisymmetric
runs) and ``y`` points up.  The outlet centre of a silo is the origin and the
outlet is a horizontal segment at ``y = 0``.  Planar silos are meshed over the
full symmetric width ``-W/2 <= x <= W/2``; axisymmetric silos over the half
plane ``0 <= r <= W/2`` with the symmetry axis at ``r = 0``.

Every exterior face of a mesh belongs to exactly one of the boundaries named
in :data:`BOUNDARY_NAMES`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

__all__ = [
    "BOUNDARY_NAMES",
    "ColumnGeometry",
    "DiskGeometry",
    "Geometry",
    "HopperSectorGeometry",
    "RectangleGeometry",
    "Segment",
    "SiloGeometry",
]

#: Names of the boundaries, in the order used for plots and reports.
BOUNDARY_NAMES: tuple[str, ...] = ("outlet", "wall", "top", "axis")

Point = tuple[float, float]


#: the largest length a geometry takes (m): beyond it the arithmetic of its outline loses its digits
MAX_LENGTH = 1e3


def _require_positive(name: str, value: float, unit: str = "m") -> None:
    # ``not value > 0`` also rejects NaN, which ``value <= 0`` would let pass.
    if not value > 0 or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number > 0 {unit}, got {value!r}")
    if unit == "m" and value > MAX_LENGTH:
        raise ValueError(f"{name} must be in (0, {MAX_LENGTH:g}] m, got {value!r}")


def _require_coordinate(name: str, value: float) -> None:
    if not (math.isfinite(value) and abs(value) <= MAX_LENGTH):
        raise ValueError(f"{name} must be in [-{MAX_LENGTH:g}, {MAX_LENGTH:g}] m, got {value!r}")


def _require_fraction(name: str, value: float) -> None:
    if not 0 < value <= 1:
        raise ValueError(f"{name} must be in (0, 1], got {value!r}")


@dataclass(frozen=True)
class Segment:
    """A named piece of the domain boundary: a straight line or a circular arc.

    Parameters
    ----------
    name : str
        Boundary name, one of :data:`BOUNDARY_NAMES`.
    kind : {"line", "arc"}
        Segment type.
    start, end : tuple of float, optional
        End points of a line (m).
    center : tuple of float, optional
        Centre of an arc (m).
    radius : float, optional
        Radius of an arc (m).
    angle_start, angle_end : float, optional
        Angular range of an arc (rad), measured counter-clockwise from the
        +x axis, ``angle_start < angle_end <= angle_start + 2*pi``.
    """

    name: str
    kind: Literal["line", "arc"]
    start: Point | None = None
    end: Point | None = None
    center: Point | None = None
    radius: float | None = None
    angle_start: float | None = None
    angle_end: float | None = None

    def __post_init__(self) -> None:
        if self.name not in BOUNDARY_NAMES:
            raise ValueError(f"Segment name must be one of {BOUNDARY_NAMES}, got {self.name!r}")
        if self.kind == "line":
            if self.start is None or self.end is None:
                raise ValueError("a line Segment needs start and end points")
            if self.start == self.end:
                raise ValueError("a line Segment needs distinct start and end points")
        elif self.kind == "arc":
            if self.center is None or self.radius is None or self.angle_start is None or self.angle_end is None:
                raise ValueError("an arc Segment needs center, radius, angle_start and angle_end")
            _require_positive("Segment.radius", self.radius)
            if not self.angle_start < self.angle_end <= self.angle_start + 2 * math.pi:
                raise ValueError("Segment angles must satisfy angle_start < angle_end <= angle_start + 2*pi (rad)")
        else:
            raise ValueError(f"Segment kind must be 'line' or 'arc', got {self.kind!r}")

    @classmethod
    def line(cls, name: str, start: Point, end: Point) -> Segment:
        """Straight segment from `start` to `end` (m)."""
        return cls(
            name=name,
            kind="line",
            start=(float(start[0]), float(start[1])),
            end=(float(end[0]), float(end[1])),
        )

    @classmethod
    def arc(
        cls,
        name: str,
        center: Point,
        radius: float,
        angle_start: float,
        angle_end: float,
    ) -> Segment:
        """Circular arc of `radius` (m) about `center` (m) between two angles (rad)."""
        return cls(
            name=name,
            kind="arc",
            center=(float(center[0]), float(center[1])),
            radius=float(radius),
            angle_start=float(angle_start),
            angle_end=float(angle_end),
        )

    @property
    def endpoints(self) -> tuple[Point, Point]:
        """The two end points (m); for arcs at `angle_start` then `angle_end`."""
        if self.kind == "line":
            return self.start, self.end
        cx, cy = self.center
        return (
            (
                cx + self.radius * math.cos(self.angle_start),
                cy + self.radius * math.sin(self.angle_start),
            ),
            (
                cx + self.radius * math.cos(self.angle_end),
                cy + self.radius * math.sin(self.angle_end),
            ),
        )

    @property
    def length(self) -> float:
        """Length of the segment (m)."""
        if self.kind == "line":
            return math.dist(self.start, self.end)
        return self.radius * (self.angle_end - self.angle_start)

    def points(self, n: int = 2) -> np.ndarray:
        """`n` equally spaced points along the segment, shape ``(2, n)`` (m).

        Lines are exact for any ``n >= 2``; arcs are sampled on the circle.
        """
        t = np.linspace(0.0, 1.0, max(int(n), 2))
        if self.kind == "line":
            (x0, y0), (x1, y1) = self.start, self.end
            return np.vstack([x0 + t * (x1 - x0), y0 + t * (y1 - y0)])
        theta = self.angle_start + t * (self.angle_end - self.angle_start)
        cx, cy = self.center
        return np.vstack([cx + self.radius * np.cos(theta), cy + self.radius * np.sin(theta)])

    def distance(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Euclidean distance of points to the segment itself (m).

        This is the distance to the finite line segment or arc, not to the
        infinite line or full circle carrying it.

        Parameters
        ----------
        x, y : array_like
            Point coordinates (m), broadcastable against each other.

        Returns
        -------
        numpy.ndarray
            Distances (m), same shape as the broadcast inputs.
        """
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        if self.kind == "line":
            (x0, y0), (x1, y1) = self.start, self.end
            dx, dy = x1 - x0, y1 - y0
            t = ((x - x0) * dx + (y - y0) * dy) / (dx * dx + dy * dy)
            t = np.clip(t, 0.0, 1.0)
            return np.hypot(x - (x0 + t * dx), y - (y0 + t * dy))

        cx, cy = self.center
        rho = np.hypot(x - cx, y - cy)
        theta = np.arctan2(y - cy, x - cx)
        span = self.angle_end - self.angle_start
        # Angles wrap, so measure the offset from angle_start modulo 2*pi.
        offset = np.mod(theta - self.angle_start, 2 * math.pi)
        within = offset <= span
        (xa, ya), (xb, yb) = self.endpoints
        to_ends = np.minimum(np.hypot(x - xa, y - ya), np.hypot(x - xb, y - yb))
        return np.where(within, np.abs(rho - self.radius), to_ends)


def _polygon_area(points: list[Point]) -> float:
    """Signed shoelace area (m^2) of a closed polygon given by its vertices."""
    xy = np.asarray(points, dtype=float)
    x, y = xy[:, 0], xy[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


@dataclass(frozen=True)
class SiloGeometry:
    """A flat-bottomed or conical (wedge-shaped if planar) silo with a bin on top.

    The hopper wall runs from the outlet edge ``(D0/2, 0)`` to
    ``(W/2, h_hopper)`` with ``h_hopper = (W/2 - D0/2) / tan(alpha)``; the bin
    wall is vertical from there up to ``y_top = h_hopper + cylinder_height``,
    where the top of the domain is a horizontal boundary open to the
    atmosphere.

    Parameters
    ----------
    bin_width : float
        Bin diameter ``W`` if axisymmetric, full bin width if planar (m).
    cylinder_height : float
        Height of the vertical bin section of the domain (m).
    hopper_half_angle : float
        Hopper half-angle ``alpha`` measured from the vertical (degrees),
        ``0 < alpha <= 90``; 90 is a flat bottom.
    outlet_width : float
        Outlet diameter ``D0`` if axisymmetric, full outlet width if planar (m).
    axisymmetric : bool, optional
        Mesh the (r, z) half plane of a cylindrical silo instead of the full
        width of a planar (quasi-2D) silo.
    cell_size : float, optional
        Global target cell size (m).
    outlet_refinement : float, optional
        Cell size at the outlet as a fraction of `cell_size`, in (0, 1]; the
        size grades back to `cell_size` over a few outlet widths.
    wall_refinement : float, optional
        Cell size on the walls as a fraction of `cell_size`, in (0, 1]; graded
        over a few cell sizes.  1.0 disables wall refinement.
    """

    bin_width: float
    cylinder_height: float
    hopper_half_angle: float
    outlet_width: float
    axisymmetric: bool = False
    cell_size: float = 0.003
    outlet_refinement: float = 0.35
    wall_refinement: float = 1.0

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Check the parameters.

        Raises
        ------
        ValueError
            With a one-line message naming the offending field and its
            allowed range.
        """
        _require_positive("bin_width", self.bin_width)
        _require_positive("cylinder_height", self.cylinder_height)
        _require_positive("outlet_width", self.outlet_width)
        _require_positive("cell_size", self.cell_size)
        if not self.outlet_width < self.bin_width:
            raise ValueError(f"outlet_width must be < bin_width = {self.bin_width!r} m, got {self.outlet_width!r}")
        if not 0 < self.hopper_half_angle <= 90:
            raise ValueError(
                f"hopper_half_angle must be in (0, 90] degrees from the vertical, got {self.hopper_half_angle!r}"
            )
        _require_fraction("outlet_refinement", self.outlet_refinement)
        _require_fraction("wall_refinement", self.wall_refinement)

    # -- derived dimensions -------------------------------------------------

    @property
    def bin_half_width(self) -> float:
        """Half the bin width, i.e. the bin radius if axisymmetric (m)."""
        return 0.5 * self.bin_width

    @property
    def outlet_radius(self) -> float:
        """Half the outlet width, i.e. the outlet radius if axisymmetric (m)."""
        return 0.5 * self.outlet_width

    @property
    def half_outlet(self) -> float:
        """Alias of :attr:`outlet_radius` (m)."""
        return self.outlet_radius

    @property
    def hopper_height(self) -> float:
        """Height of the hopper section, 0 for a flat bottom (m)."""
        if self.hopper_half_angle == 90:
            return 0.0
        run = self.bin_half_width - self.outlet_radius
        return run / math.tan(math.radians(self.hopper_half_angle))

    @property
    def top_height(self) -> float:
        """Height ``y_top`` of the top boundary above the outlet (m)."""
        return self.hopper_height + self.cylinder_height

    @property
    def domain_size(self) -> float:
        """Diagonal of the bounding box, the length scale for tolerances (m)."""
        x0, y0, x1, y1 = self.bounding_box()
        return math.hypot(x1 - x0, y1 - y0)

    def bounding_box(self) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)`` of the meshed domain (m)."""
        x_min = 0.0 if self.axisymmetric else -self.bin_half_width
        return (x_min, 0.0, self.bin_half_width, self.top_height)

    def half_width_at(self, y: np.ndarray | float) -> np.ndarray:
        """Half width (radius if axisymmetric) of the domain at height `y` (m).

        Heights outside ``[0, y_top]`` are clipped to that range.
        """
        y = np.clip(np.asarray(y, dtype=float), 0.0, self.top_height)
        h = self.hopper_height
        if h == 0.0:
            return np.full_like(y, self.bin_half_width)
        slope = (self.bin_half_width - self.outlet_radius) / h
        return np.where(y < h, self.outlet_radius + slope * y, self.bin_half_width)

    # -- boundary -----------------------------------------------------------

    def segments(self) -> list[Segment]:
        """Boundary segments in counter-clockwise order, starting at the outlet.

        Returns
        -------
        list of Segment
            Planar: outlet, right hopper wall, right bin wall, top, left bin
            wall, left hopper wall.  Axisymmetric: outlet, hopper wall, bin
            wall, top, axis.  At a 90 degree half-angle the hopper walls are
            the horizontal flat bottom.
        """
        r0, rb = self.outlet_radius, self.bin_half_width
        hh, yt = self.hopper_height, self.top_height
        if self.axisymmetric:
            return [
                Segment.line("outlet", (0.0, 0.0), (r0, 0.0)),
                Segment.line("wall", (r0, 0.0), (rb, hh)),
                Segment.line("wall", (rb, hh), (rb, yt)),
                Segment.line("top", (rb, yt), (0.0, yt)),
                Segment.line("axis", (0.0, yt), (0.0, 0.0)),
            ]
        return [
            Segment.line("outlet", (-r0, 0.0), (r0, 0.0)),
            Segment.line("wall", (r0, 0.0), (rb, hh)),
            Segment.line("wall", (rb, hh), (rb, yt)),
            Segment.line("top", (rb, yt), (-rb, yt)),
            Segment.line("wall", (-rb, yt), (-rb, hh)),
            Segment.line("wall", (-rb, hh), (-r0, 0.0)),
        ]

    # -- sizes ------------------------------------------------------------

    def planar_area(self) -> float:
        """Area of the meshed 2D region (m^2), half domain if axisymmetric."""
        loop = [seg.start for seg in self.segments()]
        return _polygon_area(loop)

    def interior_volume(self) -> float:
        """Size of the whole silo domain.

        Returns
        -------
        float
            The real 3D volume (m^3) if axisymmetric, otherwise the area of
            the planar domain (m^2, i.e. volume per unit depth).
        """
        return self.volume_below(self.top_height)

    def volume_below(self, y: float) -> float:
        """Size of the domain below height `y`, analytic.

        Parameters
        ----------
        y : float
            Height above the outlet (m); clipped to ``[0, y_top]``.

        Returns
        -------
        float
            Volume (m^3) if axisymmetric, area (m^2) if planar.
        """
        y = min(max(float(y), 0.0), self.top_height)
        r0, rb, hh = self.outlet_radius, self.bin_half_width, self.hopper_height
        y_cone = min(y, hh)
        r_cone = float(self.half_width_at(y_cone))
        y_bin = y - y_cone
        if self.axisymmetric:
            frustum = math.pi * y_cone / 3.0 * (r0 * r0 + r0 * r_cone + r_cone * r_cone)
            return frustum + math.pi * rb * rb * y_bin
        return y_cone * (r0 + r_cone) + 2.0 * rb * y_bin

    def height_for_volume(self, volume: float) -> float:
        """Height below which the domain holds `volume` (inverse of
        :meth:`volume_below`).

        Parameters
        ----------
        volume : float
            Volume (m^3) if axisymmetric, area (m^2) if planar; must lie in
            ``[0, interior_volume()]``.

        Returns
        -------
        float
            Height above the outlet (m).
        """
        total = self.interior_volume()
        if not 0.0 <= volume <= total:
            raise ValueError(f"volume must be in [0, {total!r}], got {volume!r}")
        lo, hi = 0.0, self.top_height
        # volume_below is monotonic and smooth, so bisection to machine
        # precision is cheap and avoids a piecewise cubic inversion.
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if self.volume_below(mid) < volume:
                lo = mid
            else:
                hi = mid
            if hi - lo <= 1e-15 * self.top_height:
                break
        return 0.5 * (lo + hi)

    def with_cell_size(self, cell_size: float) -> SiloGeometry:
        """Copy with another global cell size (m)."""
        return dataclasses.replace(self, cell_size=cell_size)


@dataclass(frozen=True)
class ColumnGeometry:
    """Rectangle ``[0, width] x [0, height]`` for the 1D sheared-column test.

    It is meshed with structured (transfinite) quadrilaterals.  The bottom
    and both vertical sides are ``wall``, the top side is ``top``.

    Parameters
    ----------
    height : float
        Column height (m).
    width : float
        Column width (m).
    cells_high : int
        Number of cells over the height.
    cells_wide : int, optional
        Number of cells over the width.
    """

    height: float
    width: float
    cells_high: int
    cells_wide: int = 2

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Check the parameters, raising ``ValueError`` naming the field."""
        _require_positive("height", self.height)
        _require_positive("width", self.width)
        for name in ("cells_high", "cells_wide"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")

    @property
    def axisymmetric(self) -> bool:
        """Always False: the column is planar."""
        return False

    @property
    def cell_size(self) -> float:
        """Cell height ``height / cells_high`` (m)."""
        return self.height / self.cells_high

    @property
    def top_height(self) -> float:
        """Height of the top boundary (m)."""
        return self.height

    @property
    def domain_size(self) -> float:
        """Diagonal of the rectangle (m)."""
        return math.hypot(self.width, self.height)

    def bounding_box(self) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)`` (m)."""
        return (0.0, 0.0, self.width, self.height)

    def segments(self) -> list[Segment]:
        """Bottom, right, top, left sides, counter-clockwise."""
        w, h = self.width, self.height
        return [
            Segment.line("wall", (0.0, 0.0), (w, 0.0)),
            Segment.line("wall", (w, 0.0), (w, h)),
            Segment.line("top", (w, h), (0.0, h)),
            Segment.line("wall", (0.0, h), (0.0, 0.0)),
        ]

    def planar_area(self) -> float:
        """Area of the rectangle (m^2)."""
        return self.width * self.height

    def interior_volume(self) -> float:
        """Area of the rectangle (m^2, volume per unit depth)."""
        return self.planar_area()

    def with_cell_size(self, cell_size: float) -> ColumnGeometry:
        """Copy with ``cells_high`` chosen to give cells `cell_size` high (m)."""
        _require_positive("cell_size", cell_size)
        return dataclasses.replace(self, cells_high=max(1, round(self.height / cell_size)))


@dataclass(frozen=True)
class HopperSectorGeometry:
    """Part of a wedge (planar) or cone (axisymmetric) between two apex arcs.

    The virtual apex is at the origin and the hopper opens upwards: the
    domain is ``r_outlet <= sqrt(x^2 + y^2) <= r_top`` with the angle from
    the +y axis at most `half_angle` (both sides of the axis if planar,
    ``x >= 0`` if axisymmetric).  The inner arc is the ``outlet``, the outer
    arc the ``top`` (inflow), the straight radial sides are ``wall``, and the
    ``axis`` runs along ``x = 0`` if axisymmetric.  Meant for radial
    converging-flow tests, with unstructured triangles.

    Parameters
    ----------
    half_angle : float
        Half-angle from the vertical (degrees), ``0 < half_angle < 90``.
    r_outlet : float
        Distance from the apex to the outlet arc (m).
    r_top : float
        Distance from the apex to the top arc (m), ``> r_outlet``.
    axisymmetric : bool, optional
        Conical (axisymmetric half plane) instead of wedge (planar) hopper.
    cell_size : float, optional
        Target cell size (m).
    """

    half_angle: float
    r_outlet: float
    r_top: float
    axisymmetric: bool = False
    cell_size: float = 0.004

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Check the parameters, raising ``ValueError`` naming the field."""
        if not 0 < self.half_angle < 90:
            raise ValueError(f"half_angle must be in (0, 90) degrees, got {self.half_angle!r}")
        _require_positive("r_outlet", self.r_outlet)
        _require_positive("r_top", self.r_top)
        _require_positive("cell_size", self.cell_size)
        if not self.r_top > self.r_outlet:
            raise ValueError(f"r_top must be > r_outlet = {self.r_outlet!r} m, got {self.r_top!r}")

    @property
    def apex(self) -> Point:
        """Virtual apex of the hopper (m)."""
        return (0.0, 0.0)

    @property
    def _half_angle_rad(self) -> float:
        return math.radians(self.half_angle)

    @property
    def top_height(self) -> float:
        """Highest point of the domain, the top of the outer arc (m)."""
        return self.r_top

    @property
    def domain_size(self) -> float:
        """Diagonal of the bounding box (m)."""
        x0, y0, x1, y1 = self.bounding_box()
        return math.hypot(x1 - x0, y1 - y0)

    def bounding_box(self) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)`` (m)."""
        s = math.sin(self._half_angle_rad)
        x_max = self.r_top * s
        y_min = self.r_outlet * math.cos(self._half_angle_rad)
        return (0.0 if self.axisymmetric else -x_max, y_min, x_max, self.r_top)

    def segments(self) -> list[Segment]:
        """Outlet arc, right wall, top arc, then left wall or axis.

        Arcs always run with increasing angle; the list order is
        counter-clockwise around the domain.
        """
        a = self._half_angle_rad
        s, c = math.sin(a), math.cos(a)
        r1, r2 = self.r_outlet, self.r_top
        right = math.pi / 2 - a
        left = math.pi / 2 if self.axisymmetric else math.pi / 2 + a
        segs = [
            Segment.arc("outlet", self.apex, r1, right, left),
            Segment.line("wall", (r1 * s, r1 * c), (r2 * s, r2 * c)),
            Segment.arc("top", self.apex, r2, right, left),
        ]
        if self.axisymmetric:
            segs.append(Segment.line("axis", (0.0, r2), (0.0, r1)))
        else:
            segs.append(Segment.line("wall", (-r2 * s, r2 * c), (-r1 * s, r1 * c)))
        return segs

    def planar_area(self) -> float:
        """Area of the meshed 2D region (m^2), analytic (curved arcs)."""
        opening = self._half_angle_rad * (1.0 if self.axisymmetric else 2.0)
        return 0.5 * opening * (self.r_top**2 - self.r_outlet**2)

    def interior_volume(self) -> float:
        """3D volume of the spherical-shell cone sector (m^3) if axisymmetric,
        otherwise the planar area (m^2)."""
        if not self.axisymmetric:
            return self.planar_area()
        cap = 1.0 - math.cos(self._half_angle_rad)
        return 2.0 * math.pi / 3.0 * cap * (self.r_top**3 - self.r_outlet**3)

    def with_cell_size(self, cell_size: float) -> HopperSectorGeometry:
        """Copy with another cell size (m)."""
        return dataclasses.replace(self, cell_size=cell_size)


@dataclass(frozen=True)
class RectangleGeometry:
    """Rectangle ``[x0, x0 + width] x [y0, y0 + height]`` meshed with unstructured triangles.

    Uniform target cell size, every side a ``wall``.  Meant for verification
    cases on unstructured meshes (the single-vortex level-set test); unlike
    :class:`ColumnGeometry` it is never meshed with structured quads.

    Parameters
    ----------
    width, height : float, optional
        Side lengths (m).
    x0, y0 : float, optional
        Lower-left corner (m).
    cell_size : float, optional
        Target triangle edge length (m).
    """

    width: float = 1.0
    height: float = 1.0
    x0: float = 0.0
    y0: float = 0.0
    cell_size: float = 0.02

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Check the parameters, raising ``ValueError`` naming the field."""
        _require_positive("width", self.width)
        _require_positive("height", self.height)
        _require_positive("cell_size", self.cell_size)
        for name in ("x0", "y0"):
            _require_coordinate(name, getattr(self, name))

    @property
    def axisymmetric(self) -> bool:
        """Always False: the rectangle is planar."""
        return False

    @property
    def top_height(self) -> float:
        """Height of the top side (m)."""
        return self.y0 + self.height

    @property
    def domain_size(self) -> float:
        """Diagonal of the rectangle (m)."""
        return math.hypot(self.width, self.height)

    def bounding_box(self) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)`` (m)."""
        return (self.x0, self.y0, self.x0 + self.width, self.y0 + self.height)

    def segments(self) -> list[Segment]:
        """Bottom, right, top, left sides, counter-clockwise, all ``wall``."""
        x0, y0, x1, y1 = self.bounding_box()
        return [
            Segment.line("wall", (x0, y0), (x1, y0)),
            Segment.line("wall", (x1, y0), (x1, y1)),
            Segment.line("wall", (x1, y1), (x0, y1)),
            Segment.line("wall", (x0, y1), (x0, y0)),
        ]

    def planar_area(self) -> float:
        """Area of the rectangle (m^2)."""
        return self.width * self.height

    def interior_volume(self) -> float:
        """Area of the rectangle (m^2, volume per unit depth)."""
        return self.planar_area()

    def with_cell_size(self, cell_size: float) -> RectangleGeometry:
        """Copy with another cell size (m)."""
        return dataclasses.replace(self, cell_size=cell_size)


@dataclass(frozen=True)
class DiskGeometry:
    """Disk of ``radius`` about ``(center_x, center_y)`` meshed with unstructured triangles.

    Uniform target cell size, the circle is a ``wall``.  A solid-body
    rotation about the centre is tangential to the boundary, so nothing
    crosses it (Zalesak's slotted-disk test).

    Parameters
    ----------
    radius : float, optional
        Radius (m).
    center_x, center_y : float, optional
        Centre (m).
    cell_size : float, optional
        Target triangle edge length (m).
    """

    radius: float = 0.5
    center_x: float = 0.5
    center_y: float = 0.5
    cell_size: float = 0.02

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Check the parameters, raising ``ValueError`` naming the field."""
        _require_positive("radius", self.radius)
        _require_positive("cell_size", self.cell_size)
        for name in ("center_x", "center_y"):
            _require_coordinate(name, getattr(self, name))

    @property
    def axisymmetric(self) -> bool:
        """Always False: the disk is planar."""
        return False

    @property
    def top_height(self) -> float:
        """Highest point of the circle (m)."""
        return self.center_y + self.radius

    @property
    def domain_size(self) -> float:
        """Diameter (m)."""
        return 2.0 * self.radius

    def bounding_box(self) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)`` (m)."""
        cx, cy, r = self.center_x, self.center_y, self.radius
        return (cx - r, cy - r, cx + r, cy + r)

    def segments(self) -> list[Segment]:
        """Upper and lower half circles, counter-clockwise, both ``wall``."""
        c = (self.center_x, self.center_y)
        return [
            Segment.arc("wall", c, self.radius, 0.0, math.pi),
            Segment.arc("wall", c, self.radius, math.pi, 2.0 * math.pi),
        ]

    def planar_area(self) -> float:
        """Area of the disk (m^2), analytic (the mesh's polygon is a little smaller)."""
        return math.pi * self.radius**2

    def interior_volume(self) -> float:
        """Area of the disk (m^2, volume per unit depth)."""
        return self.planar_area()

    def with_cell_size(self, cell_size: float) -> DiskGeometry:
        """Copy with another cell size (m)."""
        return dataclasses.replace(self, cell_size=cell_size)


#: Any geometry the builder knows how to mesh.
Geometry = SiloGeometry | ColumnGeometry | HopperSectorGeometry | RectangleGeometry | DiskGeometry
