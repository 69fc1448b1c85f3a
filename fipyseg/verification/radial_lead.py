"""The outlet of an ideal mass-flow hopper: percolation lead in a radial flow.

In a mass-flow hopper the bulk converges towards the virtual apex of the
wedge (planar) or cone (axisymmetric) along straight lines, with the speed
``u = C / r`` (wedge) or ``u = C / r^2`` (cone) of Jenike's radial field; the
bin above it moves down as a plug. Such a flow shears at

    gamma_dot = sqrt(2 D:D) = c u / r,   c = 2 (wedge), 2 sqrt(3) (cone),

so a percolation speed ``w = k gamma_dot`` (a percolation model whose
speed is proportional to the shear rate, linearised at omega0: for the
combined model of MODEL.md eq. 8 ``k = -K d_c (1 - omega0)(1 - d_f/d_c)``, m)
moves the fines of every parcel towards the outlet ahead of the bulk. A
parcel starting at the radius R (from the apex) leaves when the volume
``V(R)`` below it has left; its fines leave earlier, when ``V(R) - L(R)``
has, with the lead

    L(R) = Q * integral_{r_out}^{R} (1/u - 1/(u + w)) dr
         = b [(R - r_out) - b ln((R + b) / (r_out + b))]                 (wedge)
         = b [(R^2 - r_out^2)/2 - b (R - r_out) + b^2 ln((R + b)/(r_out + b))]  (cone)

per unit angle of the flow (``b = c k``); parcels of the bin lead by
``L(R_top)``. The outlet's normalised fines fraction over a sample is the
bulk volume whose fines arrive in it over the sample's volume. The lead is
largest for the last parcels, whose fines-free tail ``L(R_top)`` is the
deficit at the end of the discharge.

Assumptions (what makes the model ideal): smooth walls (no wall shear
layer), the radial field throughout the hopper, no shear in the bin or at
the free surface, the percolation along the streamlines (vertical
percolation has the radial component cos a >= cos alpha, 0.966 at 15
degrees), small segregation (``1 - omega`` taken at omega0), and the
hopper's volume taken between the arcs through the edges of the outlet and
of the bin (the flat outlet and hopper top cut it slightly). It is a
reference for the coupled discharge with free-slip walls, not for the
paper's partial slip.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.optimize import brentq

if TYPE_CHECKING:
    from ..core.scene import Scene
    from ..physics.percolation import PercolationModel


@dataclass(frozen=True)
class RadialLeadCurve:
    """The outlet of the ideal mass-flow discharge (all fractions of the initial volume)."""

    #: cumulative fraction discharged at the end of each sample (-)
    mass_discharged: np.ndarray
    #: the samples' fines fraction over omega0 (-)
    normalized_fines: np.ndarray
    #: the fines-free tail ``L(R_top)``: the last parcels' lead (-)
    tail_fraction: float
    #: the hopper's share of the fill (-); up to ``hopper_fraction - tail_fraction``
    #: discharged the fines at the outlet come from the hopper's radial field
    hopper_fraction: float

    @property
    def radial_samples(self) -> int:
        """How many samples end while the fines come from the hopper's initial content."""
        return int(np.count_nonzero(self.mass_discharged <= self.hopper_fraction - self.tail_fraction))


def percolation_length(percolation: PercolationModel, omega0: float) -> float:
    """Percolation speed per unit shear rate at omega0 (m): ``w_s / |gamma_dot| = q (1 - omega0)``.

    For the combined model ``-K(omega0) d_c (1 - omega0)(1 - d_f/d_c)``.
    Raises ValueError for a model whose speed is not proportional to the
    shear rate (the ideal hopper needs that).
    """
    omega = np.array([omega0, omega0])
    q1, q2 = (float(v) for v in percolation.rate(omega, np.array([1.0, 2.0])))
    q0 = float(percolation.rate(omega[:1], np.zeros(1))[0])
    if q0 != 0.0 or not math.isclose(q2, 2.0 * q1, rel_tol=1e-12, abs_tol=0.0):
        raise ValueError(f"needs a percolation speed proportional to the shear rate ({percolation.name!r} is not)")
    return q1 * (1.0 - omega0)


def radial_lead_outlet_curve(
    *,
    k_length: float,
    bin_width: float,
    hopper_half_angle: float,
    outlet_width: float,
    fill_height: float,
    axisymmetric: bool = False,
    sample_edges: np.ndarray | None = None,
) -> RadialLeadCurve:
    """Normalised fines fraction of the outlet samples of an ideal mass-flow discharge.

    Parameters
    ----------
    k_length
        Percolation speed per unit shear rate (m), see :func:`percolation_length`;
        0 gives no segregation.
    bin_width
        Width (planar) or diameter (axisymmetric) of the bin (m).
    hopper_half_angle
        Half-angle of the hopper from the vertical (degrees, 0 < angle < 90).
    outlet_width
        Width or diameter of the outlet (m).
    fill_height
        Height of the flat fill above the top of the hopper (m, >= 0).
    axisymmetric
        Cone and cylinder instead of wedge and slab.
    sample_edges
        Cumulative fractions of the initial volume at the ends of the samples
        (increasing, in (0, 1]); default the first 17 of 18 equal samples,
        those of a planar run stopped at 95 % discharged.

    Returns
    -------
    The curve, see :class:`RadialLeadCurve`.
    """
    if not 0.0 < hopper_half_angle < 90.0:
        raise ValueError(f"hopper_half_angle must be in (0, 90) degrees, got {hopper_half_angle}")
    if not 0.0 < outlet_width < bin_width:
        raise ValueError(f"outlet_width must be in (0, bin_width), got {outlet_width}")
    if fill_height < 0.0 or k_length < 0.0:
        raise ValueError("fill_height and k_length must be >= 0")
    a = math.radians(hopper_half_angle)
    r_out = 0.5 * outlet_width / math.sin(a)
    r_top = 0.5 * bin_width / math.sin(a)
    b = (2.0 * math.sqrt(3.0) if axisymmetric else 2.0) * k_length
    # volumes and leads per unit angle of the flow (per radian, or per steradian)
    if axisymmetric:

        def volume(r: float) -> float:
            return (r**3 - r_out**3) / 3.0

        def lead(r: float) -> float:
            return b * ((r**2 - r_out**2) / 2.0 - b * (r - r_out) + b**2 * math.log((r + b) / (r_out + b)))

        def radius(v: float) -> float:
            return (3.0 * v + r_out**3) ** (1.0 / 3.0)

        v_bin = (0.5 * bin_width) ** 2 * fill_height / (2.0 * (1.0 - math.cos(a)))
    else:

        def volume(r: float) -> float:
            return (r**2 - r_out**2) / 2.0

        def lead(r: float) -> float:
            return b * ((r - r_out) - b * math.log((r + b) / (r_out + b)))

        def radius(v: float) -> float:
            return math.sqrt(2.0 * v + r_out**2)

        v_bin = bin_width * fill_height / (2.0 * a)
    v_hopper = volume(r_top)
    total = v_hopper + v_bin
    tail = lead(r_top)

    def fines_arrival(v0: float) -> float:
        """Volume discharged when the fines of the parcel with v0 of material below it leave."""
        return v0 - (lead(radius(v0)) if v0 < v_hopper else tail)

    def parcels_out(v: float) -> float:
        """Bulk volume whose fines have left once v has left (the inverse of fines_arrival)."""
        if v >= total - tail:
            return total
        if v <= 0.0:
            return 0.0
        return brentq(lambda v0: fines_arrival(v0) - v, 0.0, total, xtol=1e-14 * total)

    if sample_edges is None:
        sample_edges = np.arange(1, 18) / 18.0
    edges = np.asarray(sample_edges, dtype=float)
    if edges.size == 0 or np.any(np.diff(edges) <= 0) or edges[0] <= 0.0 or edges[-1] > 1.0:
        raise ValueError("sample_edges must increase within (0, 1]")
    out = np.array([parcels_out(e * total) for e in np.concatenate([[0.0], edges])])
    normalized = np.diff(out) / (np.diff(np.concatenate([[0.0], edges])) * total)
    return RadialLeadCurve(edges, normalized, tail / total, v_hopper / total)


def radial_lead_for_scene(scene: Scene, sample_edges: np.ndarray | None = None) -> RadialLeadCurve:
    """:func:`radial_lead_outlet_curve` for a silo scene (e.g. ``load_scene(RUN / "scene.toml")``).

    Needs a :class:`~fipyseg.geometry.shapes.SiloGeometry` filled flat
    (``domain.fill_height`` measured from the outlet) to the top of its
    hopper or above, and fines whose percolation speed is proportional to
    the shear rate (its K law, if any, taken at omega0).
    """
    from ..build import build_segregation
    from ..geometry.shapes import SiloGeometry

    geo, dom = scene.geometry, scene.data["domain"]
    if not isinstance(geo, SiloGeometry):
        raise ValueError(f"needs a silo geometry, got {type(geo).__name__}")
    if dom.get("initial_shape", "flat") != "flat" or dom.get("fill_height") is None:
        raise ValueError("needs a flat fill (domain.initial_shape = 'flat' with a fill_height)")
    species = build_segregation(scene)
    if species is None:
        raise ValueError("needs a scene with fines (segregation.model is 'none')")
    top = geo.hopper_height  # m above the outlet
    fill = float(dom["fill_height"]) - top
    if fill < 0.0:
        raise ValueError(f"the fill ({dom['fill_height']} m) is below the top of the hopper ({top:.4g} m)")
    return radial_lead_outlet_curve(
        k_length=percolation_length(species.percolation, scene.mixture.omega0),
        bin_width=geo.bin_width,
        hopper_half_angle=geo.hopper_half_angle,
        outlet_width=geo.outlet_width,
        fill_height=fill,
        axisymmetric=geo.axisymmetric,
        sample_edges=sample_edges,
    )
