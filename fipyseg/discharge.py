"""What is measured in a silo discharge (MODEL.md §5): outlet samples, flow regime, NRMSE.

- :class:`OutletSampler` records, after every step, the cumulative volume of
  solids and of fines that left through the outlet, and cuts the discharged
  material, in the order it left, into samples of fixed volume, like the
  experiments: Ketterhagen et al. (2007) took 18 samples of 55 mL; a planar
  run takes equal fractions of the initial amount. For each sample: the fines
  mass fraction (fines and coarse grains are of one material, so volume and
  mass fractions agree) and that fraction over omega0.
- :func:`stagnant_fraction`: the share of the granular region (by volume)
  that moves slower than 1 % of the mean outlet speed;
  :class:`FlowRegimeObserver` takes it when a given fraction of the mass has
  been discharged (25 % for ``stagnant_fraction_25``), and also the share
  slower than 10 % of the bin's mean descent speed
  (``stagnant_fraction_25_bin``), which compares silos of any outlet-to-bin
  ratio and planar with axisymmetric ones (:func:`bin_descent_speed`).
- the outlet curve's measures (NRMSE against a reference curve, the steady
  stage, the summary of the samples) read result files and live in
  :mod:`fipyseg.analysis.curves`; they are importable from here too.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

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
from .core.observers import Observer

if TYPE_CHECKING:
    from .core.sweep import SweepManager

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


class OutletSampler(Observer):
    """Cumulative solids and fines through the outlet, and the samples cut from them.

    Parameters
    ----------
    solids_out
        Callable giving the cumulative solids volume discharged so far
        (in the mesh's volume unit: m^2 planar per unit depth, m^3/rad
        axisymmetric).
    fines_out
        Callable giving the cumulative fines volume discharged, same unit.
    initial_solids
        Callable giving the solids volume in the silo at t = 0, same unit.
    omega0
        Initial fines fraction.
    n_samples
        Equal samples of the initial amount (planar runs, and the default).
    sample_volume
        Or: the volume of one sample in the mesh's unit (axisymmetric runs:
        55 mL / (2 pi) per radian); overrides ``n_samples``.
    """

    persist = ("t", "solids", "fines", "initial")

    def __init__(
        self,
        solids_out: Callable[[], float],
        fines_out: Callable[[], float],
        initial_solids: Callable[[], float],
        omega0: float,
        n_samples: int = 18,
        sample_volume: float | None = None,
    ) -> None:
        self._solids_out = solids_out
        self._fines_out = fines_out
        self._initial = initial_solids
        self.omega0 = omega0
        self.n_samples = n_samples
        self.sample_volume_setting = sample_volume
        self.t: list[float] = []
        self.solids: list[float] = []
        self.fines: list[float] = []
        self.initial = 0.0

    def on_start(self, run: SweepManager) -> None:
        if not self.t:  # a fresh run (a resumed one keeps its record)
            self.initial = float(self._initial())
            self._record(run)

    def on_step(self, run: SweepManager) -> None:
        self._record(run)

    def _record(self, run: SweepManager) -> None:
        self.t.append(float(run.t))
        self.solids.append(float(self._solids_out()))
        self.fines.append(float(self._fines_out()))

    @property
    def sample_volume(self) -> float:
        """Volume of one sample in the mesh's unit."""
        if self.sample_volume_setting is not None:
            return self.sample_volume_setting
        return self.initial / self.n_samples

    @property
    def fraction_discharged(self) -> float:
        """Solids discharged so far over the initial solids (-)."""
        return self.solids[-1] / self.initial if self.solids and self.initial > 0 else 0.0

    def samples(self) -> list[tuple[int, float, float, float]]:
        """Rows of :data:`SAMPLE_COLUMNS` (see :func:`cut_samples`)."""
        return cut_samples(np.array(self.solids), np.array(self.fines), self.sample_volume, self.omega0, self.initial)

    def time_at_fraction(self, fraction: float) -> float | None:
        """First time (s) at which ``fraction`` of the solids had left, or None."""
        if not self.solids or self.initial <= 0:
            return None
        frac = np.array(self.solids) / self.initial
        hit = np.flatnonzero(frac >= fraction)
        if hit.size == 0:
            return None
        k = int(hit[0])
        if k == 0:
            return self.t[0]
        f0, f1 = frac[k - 1], frac[k]
        w = (fraction - f0) / (f1 - f0) if f1 > f0 else 1.0
        return float(self.t[k - 1] + w * (self.t[k] - self.t[k - 1]))

    def write_csv(self, path: Path) -> Path:
        """Write ``outlet.csv`` with :data:`SAMPLE_COLUMNS`."""
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(SAMPLE_COLUMNS)
            for row in self.samples():
                w.writerow((row[0], f"{row[1]:.6f}", f"{row[2]:.6f}", f"{row[3]:.6f}"))
        return path

    def write_history(self, path: Path) -> Path:
        """Write the per-step record ``t,solids_out,fines_out`` (mesh volume units)."""
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(("t", "solids_out", "fines_out"))
            for row in zip(self.t, self.solids, self.fines, strict=True):
                w.writerow(f"{v:.9g}" for v in row)
        return path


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


def _now(value: float | Callable[[], float]) -> float:
    """A speed given as a number or as a callable giving it now (m/s)."""
    return value() if callable(value) else value


class FlowRegimeObserver(Observer):
    """The stagnant fraction of the granular region when ``at_fraction`` of the solids has left.

    Parameters
    ----------
    sampler
        The run's :class:`OutletSampler` (gives the fraction discharged).
    state
        Callable giving ``(speed, phi, volume)`` cell arrays now (m/s, -, mesh unit).
    reference_speed
        Mean outlet speed (m/s), or a callable giving it: :attr:`value` is the
        share slower than 1 % of it (``MODEL.md`` §5).
    at_fraction
        Fraction of the initial solids discharged at which to measure.
    bin_speed
        Optional: the bin's mean descent speed (m/s, :func:`bin_descent_speed`),
        or a callable giving it: :attr:`value_bin` is the share slower than
        ``bin_threshold`` times it. The outlet-speed measure depends on the
        outlet-to-bin ratio: 1 % of the outlet speed is 12 % of the bin's
        descent speed in the planar short funnel-flow silo but 1.5 times it in
        the cylinder, where a bin in plug flow would count as stagnant.
    bin_threshold
        Fraction of ``bin_speed`` under which material counts as stagnant (-).
    """

    persist = ("value", "time", "value_bin")

    def __init__(
        self,
        sampler: OutletSampler,
        state: Callable[[], tuple[np.ndarray, np.ndarray, np.ndarray]],
        reference_speed: float | Callable[[], float],
        at_fraction: float = 0.25,
        bin_speed: float | Callable[[], float] | None = None,
        bin_threshold: float = 0.1,
    ) -> None:
        self.sampler = sampler
        self._state = state
        self.reference_speed = reference_speed
        self.at_fraction = at_fraction
        self.bin_speed = bin_speed
        self.bin_threshold = bin_threshold
        self.value: float | None = None
        self.value_bin: float | None = None
        self.time: float | None = None
        self.snapshot: dict[str, np.ndarray] | None = None

    def on_step(self, run: SweepManager) -> None:
        if self.value is None and self.sampler.fraction_discharged >= self.at_fraction:
            speed, phi, volume = self._state()
            self.value = stagnant_fraction(speed, phi, volume, _now(self.reference_speed))
            if self.bin_speed is not None:
                self.value_bin = stagnant_fraction(speed, phi, volume, _now(self.bin_speed), self.bin_threshold)
            self.time = float(run.t)


class DischargeStop(Observer):
    """Ask the run to stop once ``fraction`` of the solids has been discharged, or once the outflow stalls.

    Stalled: over the last ``window`` of simulated time (a fraction of the
    time so far), the solids left at less than ``stall`` times their mean
    rate since the start, after at least ``min_fraction`` has left (what
    remains then stays in the silo: the outlet draws air).
    """

    def __init__(
        self,
        sampler: OutletSampler,
        fraction: float,
        stall: float = 0.05,
        window: float = 0.2,
        min_fraction: float = 0.5,
    ) -> None:
        self.sampler = sampler
        self.fraction = fraction
        self.stall = stall
        self.window = window
        self.min_fraction = min_fraction

    def stalled(self) -> bool:
        """True when the recent solids outflow is below ``stall`` times its mean."""
        s = self.sampler
        if s.fraction_discharged < self.min_fraction or len(s.t) < 3 or s.t[-1] <= 0:
            return False
        t_now = s.t[-1]
        start = t_now * (1.0 - self.window)
        k = int(np.searchsorted(np.asarray(s.t), start))
        if k >= len(s.t) - 1 or s.t[k] <= 0:
            return False
        recent = (s.solids[-1] - s.solids[k]) / (t_now - s.t[k])
        mean = s.solids[-1] / t_now
        return recent < self.stall * mean

    def on_step(self, run: SweepManager) -> None:
        if self.sampler.fraction_discharged >= self.fraction:
            run.request_stop(f"{self.fraction:.0%} of the solids discharged")
        elif self.stalled():
            run.request_stop(
                f"the outflow of solids stalled at {self.sampler.fraction_discharged:.1%} discharged "
                f"(below {self.stall:.0%} of its mean rate over the last {self.window:.0%} of the time)"
            )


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


class FractionSnapshots(Observer):
    """Cell fields when given fractions of the solids have been discharged (for the maps).

    Parameters
    ----------
    sampler
        The run's :class:`OutletSampler`.
    grab
        Callable giving a dict of cell arrays to keep (e.g. omega, shear rate, phi).
    fractions
        Fractions discharged (0..1) at which to take a snapshot; 0 is the start.
    """

    persist = ("taken",)

    def __init__(
        self,
        sampler: OutletSampler,
        grab: Callable[[], dict[str, np.ndarray]],
        fractions: Sequence[float] = (0.0, 0.25, 0.5, 0.75),
    ) -> None:
        self.sampler = sampler
        self.grab = grab
        self.fractions = sorted(fractions)
        #: fraction (as text) -> {"t": s, "fraction": -, field: list of cell values}
        self.taken: dict[str, dict[str, Any]] = {}

    @staticmethod
    def key(fraction: float) -> str:
        """The key of the snapshot at ``fraction`` in :attr:`taken` (``"0.25"``)."""
        return f"{fraction:g}"

    def _take(self, run: SweepManager) -> None:
        done = self.sampler.fraction_discharged
        for f in self.fractions:
            key = self.key(f)
            if key not in self.taken and done >= f:
                snap: dict[str, Any] = {"t": float(run.t), "fraction": float(done)}
                snap.update({k: np.asarray(v, dtype=float).tolist() for k, v in self.grab().items()})
                self.taken[key] = snap

    def on_start(self, run: SweepManager) -> None:
        self._take(run)

    def on_step(self, run: SweepManager) -> None:
        self._take(run)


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


class SurfaceObserver(Observer):
    """Free-surface height at the centre line and next to the wall, after every step.

    Parameters
    ----------
    sampler
        The run's :class:`OutletSampler` (fraction discharged).
    state
        Callable giving ``(x, y, phi)`` of the cells (m, m, -).
    center, wall
        x of the centre line (the axis) and of the line next to the wall (m).
    half_width
        Half width of the strip of cells read for each line (m).
    """

    persist = ("rows",)

    def __init__(
        self,
        sampler: OutletSampler,
        state: Callable[[], tuple[np.ndarray, np.ndarray, np.ndarray]],
        center: float,
        wall: float,
        half_width: float,
    ) -> None:
        self.sampler = sampler
        self._state = state
        self.center, self.wall, self.half_width = center, wall, half_width
        #: (t, fraction discharged, height at the centre, height at the wall)
        self.rows: list[tuple[float, float, float, float]] = []

    def _record(self, run: SweepManager) -> None:
        x, y, phi = self._state()
        self.rows.append(
            (
                float(run.t),
                self.sampler.fraction_discharged,
                surface_height(x, y, phi, self.center, self.half_width),
                surface_height(x, y, phi, self.wall, self.half_width),
            )
        )

    def on_start(self, run: SweepManager) -> None:
        if not self.rows:
            self._record(run)

    def on_step(self, run: SweepManager) -> None:
        self._record(run)

    def drops_at(self, fraction: float) -> tuple[float, float] | None:
        """Fall of the surface (m) at the centre and at the wall when ``fraction`` has been discharged."""
        hit = [r for r in self.rows if r[1] >= fraction]
        if not hit or not self.rows:
            return None
        first, now = self.rows[0], hit[0]
        return first[2] - now[2], first[3] - now[3]

    def write_csv(self, path: Path) -> Path:
        """``surface.csv``: t (s), fraction discharged (-), surface height at the centre and at the wall (m)."""
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(("t", "fraction_discharged", "height_center", "height_wall"))
            for row in self.rows:
                w.writerow(f"{v:.9g}" for v in row)
        return path
