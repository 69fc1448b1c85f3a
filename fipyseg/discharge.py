"""What is measured in a silo discharge (MODEL.md §5): outlet samples, flow regime, NRMSE.

- :class:`~fipyseg.observers.discharge.OutletSampler` records, after every
  step, the cumulative volume of solids and of fines that left through the
  outlet, and :func:`cut_samples` cuts the discharged material, in the order
  it left, into samples of fixed volume, like the experiments: Ketterhagen
  et al. (2007) took 18 samples of 55 mL; a planar run takes equal fractions
  of the initial amount. For each sample: the fines mass fraction (fines and
  coarse grains are of one material, so volume and mass fractions agree) and
  that fraction over omega0.
- :func:`stagnant_fraction`: the share of the granular region (by volume)
  that moves slower than 1 % of the mean outlet speed;
  :class:`~fipyseg.observers.discharge.FlowRegimeObserver` takes it when a
  given fraction of the mass has been discharged (25 % for
  ``stagnant_fraction_25``), and also the share slower than 10 % of the
  bin's mean descent speed (``stagnant_fraction_25_bin``), which compares
  silos of any outlet-to-bin ratio and planar with axisymmetric ones
  (:func:`bin_descent_speed`).
- the outlet curve's measures (NRMSE against a reference curve, the steady
  stage, the summary of the samples) read result files and live in
  :mod:`fipyseg.analysis.curves`; they are importable from here too.

The observers that take these measures during a run live in
:mod:`fipyseg.observers.discharge`; this module holds the plain functions.
"""

from __future__ import annotations

import math

import numpy as np

from .analysis.curves import (  # noqa: F401  (also read from here)
    COVERAGE_TOLERANCE,
    SAMPLE_COLUMNS,
    STEADY_BAND,
    compare_curves,
    nrmse,
    read_curve,
    read_outlet,
    sample_differences,
    sample_midpoints,
    steady_stage,
    summary_of_samples,
)

#: Ketterhagen et al. (2007): samples of 55 mL of the short silos (m^3)
KETTERHAGEN_SAMPLE_VOLUME = 55e-6


def cut_samples(
    solids: np.ndarray, fines: np.ndarray, sample_volume: float, omega0: float, initial_solids: float
) -> list[tuple[int, float, float, float]]:
    """Cut a cumulative discharge record into samples of ``sample_volume``.

    Parameters
    ----------
    solids, fines
        Cumulative volumes of solids and of fines discharged (non-decreasing,
        one entry per step, the first 0), in one unit (m^3, m^2 planar, ...).
    sample_volume
        Volume of one sample, in the same unit.
    omega0
        Initial fines fraction (normalisation).
    initial_solids
        Solids in the silo at the start (same unit): ``mass_discharged`` is
        the cumulative discharged amount at the end of a sample over it.

    Returns
    -------
    Rows ``(sample, mass_discharged, fines_fraction, normalized_fines)``. The
    fines at a sample boundary are interpolated linearly in the discharged
    solids. A last partial sample is kept only if it holds at least half a
    sample.
    """
    solids = np.asarray(solids, dtype=float)
    fines = np.asarray(fines, dtype=float)
    if sample_volume <= 0 or solids.size < 2 or solids[-1] <= 0:
        return []
    # strictly increasing abscissa for the interpolation (steps with no outflow drop out)
    keep = np.r_[True, np.diff(solids) > 0]
    s, f = solids[keep], fines[keep]
    full = int(math.floor(s[-1] / sample_volume + 1e-9))
    edges = list(sample_volume * np.arange(full + 1))
    if s[-1] - edges[-1] >= 0.5 * sample_volume:
        edges.append(float(s[-1]))
    cum_fines = np.interp(edges, s, f)
    rows = []
    for k in range(1, len(edges)):
        volume = edges[k] - edges[k - 1]
        fraction = (cum_fines[k] - cum_fines[k - 1]) / volume
        rows.append((k, edges[k] / initial_solids, float(fraction), float(fraction / omega0)))
    return rows


def stagnant_fraction(
    speed: np.ndarray, phi: np.ndarray, volume: np.ndarray, reference_speed: float, threshold: float = 0.01
) -> float:
    """Share (by volume, -) of the granular region moving slower than ``threshold * reference_speed``.

    The granular region is weighted by ``phi`` (cells), so interface cells
    count by their granular content.
    """
    w = np.asarray(phi, dtype=float) * np.asarray(volume, dtype=float)
    total = w.sum()
    if total <= 0:
        return 0.0
    slow = np.asarray(speed) < threshold * reference_speed
    return float(w[slow].sum() / total)


def bin_descent_speed(outlet_speed: float, outlet_width: float, bin_width: float, axisymmetric: bool) -> float:
    """Mean descent speed of the material in the bin, the outlet's plug flow spread over the bin (m/s).

    ``outlet_speed`` (m/s) times the ratio of the outlet's cross-section to
    the bin's: ``D0/D`` for a planar slot, ``(D0/D)^2`` for a round orifice
    (axisymmetric); widths and diameters in m.
    """
    ratio = outlet_width / bin_width
    return outlet_speed * (ratio**2 if axisymmetric else ratio)


def wall_fines_ratio(omega: np.ndarray, phi: np.ndarray, volume: np.ndarray, wall: np.ndarray) -> float | None:
    """How much richer in fines the granular material on the walls is than the granular region (-).

    The phi-weighted mean fines fraction of the granular cells (phi > 1/2)
    that touch a wall (``wall``: boolean over the cells) over that of all
    granular cells; above 1 where the fines gather at the walls (MODEL.md §6,
    findings 1-2). None when no granular cell touches a wall.
    """
    omega, phi, volume, wall = (np.asarray(a) for a in (omega, phi, volume, wall))
    granular = phi > 0.5
    at_wall = granular & wall.astype(bool)
    if not at_wall.any():
        return None
    weight = np.clip(phi, 0.0, 1.0) * volume
    mean_wall = float(np.sum((weight * omega)[at_wall]) / np.sum(weight[at_wall]))
    mean_all = float(np.sum((weight * omega)[granular]) / np.sum(weight[granular]))
    return mean_wall / mean_all if mean_all > 0.0 else None


def surface_height(x: np.ndarray, y: np.ndarray, phi: np.ndarray, x0: float, half_width: float) -> float:
    """Height (m) of the free surface (phi = 0.5) above the vertical line x = x0.

    Cells whose centres lie within ``half_width`` of the line are sorted by
    height; the surface is the topmost downward crossing of phi = 0.5,
    interpolated linearly between cell centres. NaN if there is none.
    """
    near = np.abs(np.asarray(x) - x0) <= half_width
    if near.sum() < 2:
        return math.nan
    order = np.argsort(np.asarray(y)[near])
    ys, ps = np.asarray(y)[near][order], np.asarray(phi)[near][order]
    cross = np.flatnonzero((ps[:-1] >= 0.5) & (ps[1:] < 0.5))
    if cross.size == 0:
        return math.nan if ps.max() < 0.5 else float(ys.max())
    k = int(cross[-1])
    w = (ps[k] - 0.5) / (ps[k] - ps[k + 1])
    return float(ys[k] + w * (ys[k + 1] - ys[k]))
