"""Observers of a silo discharge (MODEL.md §5): outlet samples, flow regime, stop, map snapshots, free surface.

The measures they take (:func:`~fipyseg.discharge.cut_samples`,
:func:`~fipyseg.discharge.stagnant_fraction`,
:func:`~fipyseg.discharge.surface_height`, ...) are plain functions of
:mod:`fipyseg.discharge`.
"""

from __future__ import annotations

import csv
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..analysis.curves import SAMPLE_COLUMNS
from ..core.observers import Observer
from ..discharge import cut_samples, stagnant_fraction, surface_height

if TYPE_CHECKING:
    from ..core.sweep import SweepManager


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
        """Rows of :data:`~fipyseg.analysis.curves.SAMPLE_COLUMNS` (see :func:`~fipyseg.discharge.cut_samples`)."""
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
        """Write ``outlet.csv`` with :data:`~fipyseg.analysis.curves.SAMPLE_COLUMNS`."""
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
        Optional: the bin's mean descent speed (m/s,
        :func:`~fipyseg.discharge.bin_descent_speed`), or a callable giving
        it: :attr:`value_bin` is the share slower than ``bin_threshold``
        times it. The outlet-speed measure depends on the outlet-to-bin
        ratio: 1 % of the outlet speed is 12 % of the bin's descent speed in
        the planar short funnel-flow silo but 1.5 times it in the cylinder,
        where a bin in plug flow would count as stagnant.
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
