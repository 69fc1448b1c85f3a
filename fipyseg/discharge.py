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
- :func:`nrmse`: the paper's Table 2 measure, sqrt(mean((sim - ref)^2)) /
  mean(ref) in %, with the simulation interpolated at the reference abscissae;
  :func:`read_curve` checks a reference curve, :func:`compare_curves` scores
  a run against one and says how much of it the run covers.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .core.observers import Observer

if TYPE_CHECKING:
    from .core.sweep import SweepManager

#: Ketterhagen et al. (2007): samples of 55 mL of the short silos (m^3)
KETTERHAGEN_SAMPLE_VOLUME = 55e-6
SAMPLE_COLUMNS = ("sample", "mass_discharged", "fines_fraction", "normalized_fines")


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


# -- comparison with reference curves -----------------------------------------------------
#: reference abscissae up to this much (fraction discharged, -) past a run's last sample count as covered
COVERAGE_TOLERANCE = 1e-9


def _read_rows(path: str | Path) -> tuple[list[str], list[tuple[int, dict[str, str]]]]:
    """Header (names stripped) and ``(line number, row)`` of a CSV file; a UTF-8 byte-order mark is skipped."""
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            reader = csv.DictReader(fh)
            names = [n.strip() for n in reader.fieldnames or []]
            reader.fieldnames = names
            return names, [(reader.line_num, row) for row in reader]
    except UnicodeDecodeError:
        raise ValueError(f"{path}: is not UTF-8 text (a CSV file is expected)") from None
    except csv.Error as exc:
        raise ValueError(f"{path}: is not a readable CSV file ({exc})") from None
    except OSError as exc:
        raise ValueError(f"{path}: cannot be read ({exc.strerror or exc})") from None


def _number(path: str | Path, line: int, row: dict[str, str], name: str) -> float:
    raw = (row.get(name) or "").strip()  # a short row leaves the last columns None
    try:
        value = float(raw)
    except ValueError:
        got = repr(raw) if raw else "nothing"
        raise ValueError(f"{path}, line {line}: {name} must be a number, got {got}") from None
    if not math.isfinite(value):
        raise ValueError(f"{path}, line {line}: {name} must be a finite number, got {raw}")
    return value


def read_curve(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a reference curve ``(mass_discharged, normalized_fines)`` from a CSV file.

    The abscissa column may be called ``mass_discharged`` or
    ``mass_discharged_mid`` (the DEM reference files); it is the fraction of
    the initial mass discharged (-), in [0, 1] and increasing from row to row.
    ``normalized_fines`` is the fines fraction over omega0 (-): finite, at
    least 0, not all 0 (the NRMSE divides by their mean). At least 3 rows. A
    leading UTF-8 byte-order mark is accepted. Raises ``ValueError``, one
    line naming the file, the line or column and what is allowed.
    """
    names, rows = _read_rows(path)
    xname = next((n for n in ("mass_discharged", "mass_discharged_mid") if n in names), None)
    if xname is None or "normalized_fines" not in names:
        found = ", ".join(n for n in names if n) or "none, the file is empty"
        raise ValueError(
            f"{path}: needs columns mass_discharged (or mass_discharged_mid) and normalized_fines (found: {found})"
        )
    xs, ys = [], []
    for line, row in rows:
        xs.append(_number(path, line, row, xname))
        ys.append(_number(path, line, row, "normalized_fines"))
        if ys[-1] < 0.0:
            raise ValueError(
                f"{path}, line {line}: normalized_fines must be at least 0 (fines fraction / omega0), got {ys[-1]:g}"
            )
    if len(xs) < 3:
        raise ValueError(f"{path}: needs at least 3 rows (points of the curve), got {len(xs)}")
    x, y = np.array(xs), np.array(ys)
    if x.min() < 0.0 or x.max() > 1.0:
        hint = ": it looks like per cent; divide the column by 100" if x.min() >= 0.0 and 1.0 < x.max() <= 100.0 else ""
        raise ValueError(
            f"{path}: {xname} must be the fraction of the mass discharged, in [0, 1], "
            f"got {x.min():g} to {x.max():g}{hint}"
        )
    back = np.flatnonzero(np.diff(x) <= 0.0)
    if back.size:
        k = int(back[0]) + 1
        raise ValueError(
            f"{path}, line {rows[k][0]}: {xname} must increase from row to row, got {x[k]:g} after {x[k - 1]:g}"
        )
    if not y.max() > 0.0:
        raise ValueError(f"{path}: normalized_fines are all 0; the NRMSE divides by their mean, which must be positive")
    return x, y


def nrmse(sim_x: Sequence[float], sim_y: Sequence[float], ref_x: Sequence[float], ref_y: Sequence[float]) -> float:
    """NRMSE in % (MODEL.md §5): sqrt(mean((sim - ref)^2)) / mean(ref) * 100.

    The simulation is interpolated linearly at the reference abscissae; a
    reference point outside the simulated range takes the nearest end value.
    Raises ``ValueError`` for non-finite values or a reference whose mean is
    not positive (the NRMSE would not be a number).
    """
    sx, sy = np.asarray(sim_x, dtype=float), np.asarray(sim_y, dtype=float)
    rx, ry = np.asarray(ref_x, dtype=float), np.asarray(ref_y, dtype=float)
    if not all(np.all(np.isfinite(a)) for a in (sx, sy, rx, ry)):
        raise ValueError("nrmse: the curves must hold finite numbers only")
    if ry.size == 0 or not np.mean(ry) > 0.0:
        raise ValueError("nrmse: the reference must have a positive mean (it is the normalisation)")
    order = np.argsort(sx)
    at = np.interp(rx, sx[order], sy[order])
    with np.errstate(over="ignore"):  # values beyond ~1e154 square to inf, which JSON writes as null
        return float(np.sqrt(np.mean((at - ry) ** 2)) / np.mean(ry) * 100.0)


def read_outlet(path: str | Path) -> list[tuple[int, float, float, float]]:
    """The rows of an ``outlet.csv`` (:data:`SAMPLE_COLUMNS`): sample, mass discharged (-), fines fraction (-),
    normalised fines (-).

    Raises ``ValueError`` (one line naming the file and the line) for a
    missing column, a value that is not a finite number, or a mass
    discharged outside [0, 1] or not increasing. A leading UTF-8 byte-order
    mark is accepted.
    """
    names, rows = _read_rows(path)
    missing = [c for c in SAMPLE_COLUMNS if c not in names]
    if missing:
        raise ValueError(f"{path}: needs the columns {', '.join(SAMPLE_COLUMNS)} (missing: {', '.join(missing)})")
    out = []
    for line, row in rows:
        sample, mass, fines, norm = (_number(path, line, row, c) for c in SAMPLE_COLUMNS)
        if not -1e-9 <= mass <= 1.0 + 1e-6 or (out and mass <= out[-1][1]):
            raise ValueError(
                f"{path}, line {line}: mass_discharged must increase from sample to sample within [0, 1], got {mass:g}"
            )
        out.append((int(sample), mass, fines, norm))
    return out


def sample_midpoints(rows: Sequence[tuple[int, float, float, float]]) -> tuple[np.ndarray, np.ndarray]:
    """Sample rows to ``(mass discharged at the sample midpoint, normalized fines)`` (both -)."""
    ends = np.array([r[1] for r in rows], dtype=float)
    starts = np.r_[0.0, ends[:-1]]
    return 0.5 * (starts + ends), np.array([r[3] for r in rows], dtype=float)


def compare_curves(
    rows: Sequence[tuple[int, float, float, float]], ref_x: Sequence[float], ref_y: Sequence[float]
) -> dict[str, Any]:
    """Score an outlet curve against a reference curve, and say how much of the reference the run covers.

    Parameters
    ----------
    rows
        The run's samples (:func:`read_outlet`), at least one.
    ref_x, ref_y
        The reference (:func:`read_curve`): mass discharged (-), increasing, and normalised fines (-).

    Returns
    -------
    ``nrmse_percent``: the NRMSE (%) over all reference points, the
    simulated curve held at its last sample's value beyond it (so a run that
    stops early is scored on the whole reference, never on an easier part
    of it); ``nrmse_covered_percent``: the NRMSE (%) over the reference
    points up to the end of the run's last sample only (None if none, or if
    their mean is 0); ``coverage``: ``run`` (the span of mass discharged the
    samples cover, [0, end]), ``reference`` (its first and last abscissa),
    ``fraction`` (the share of the reference span the run covers, 0..1),
    ``points`` and ``reference_points`` (covered and all); ``warning``: one
    line when some reference points lie beyond the run, else None.
    """
    if not rows:
        raise ValueError("compare_curves: the run holds no samples")
    sim_x, sim_y = sample_midpoints(rows)
    rx, ry = np.asarray(ref_x, dtype=float), np.asarray(ref_y, dtype=float)
    end = float(rows[-1][1])
    covered = rx <= end + COVERAGE_TOLERANCE
    n, m = int(rx.size), int(covered.sum())
    lo, hi = float(rx.min()), float(rx.max())
    fraction = 1.0 if m == n else float(np.clip((end - lo) / (hi - lo), 0.0, 1.0))  # read_curve: hi > lo
    value = nrmse(sim_x, sim_y, rx, ry)
    on_covered = nrmse(sim_x, sim_y, rx[covered], ry[covered]) if m and ry[covered].mean() > 0.0 else None
    warning = None
    if m < n:
        warning = (
            f"the run's samples cover 0-{end:.1%} discharged, the reference {lo:.1%}-{hi:.1%} "
            f"({fraction:.0%} of its span): {n - m} of {n} reference points lie beyond the last sample and are "
            "scored against its value"
            + (f"; NRMSE over the {m} covered points {on_covered:.3g} %" if on_covered is not None else "")
        )
    return {
        "nrmse_percent": value,
        "nrmse_covered_percent": on_covered,
        "coverage": {
            "run": [0.0, end],
            "reference": [lo, hi],
            "fraction": fraction,
            "points": m,
            "reference_points": n,
        },
        "warning": warning,
    }


def sample_differences(
    samples: Sequence[float], reference: Sequence[float], head: int | None = None
) -> dict[str, float | int | None]:
    """How far two outlet curves are apart, sample by sample (normalised fines, -).

    Compared are the samples both curves hold (the first ``compared``; they
    must be cut alike: the same number of equal samples, or the same sample
    volume). ``max`` and ``mean``: the largest and the mean ``|samples -
    reference|`` over them; ``max_head``: the largest over the first ``head``
    of them (``None`` without ``head``). All ``None`` when nothing is compared.
    """
    n = min(len(samples), len(reference))
    if n == 0:
        return {"compared": 0, "max": None, "mean": None, "max_head": None}
    d = np.abs(np.asarray(samples[:n], dtype=float) - np.asarray(reference[:n], dtype=float))
    return {
        "compared": n,
        "max": float(d.max()),
        "mean": float(d.mean()),
        "max_head": None if head is None else float(d[: max(1, min(head, n))].max()),
    }


#: half-width of the band around 1 of a pseudo-steady stage (normalised fines)
STEADY_BAND = 0.15


def steady_stage(
    rows: Sequence[tuple[int, float, float, float]], band: float = STEADY_BAND
) -> tuple[float, float] | None:
    """The pseudo-steady stage of an outlet curve: the longest run of consecutive samples within ``band`` of 1.

    Returns the fractions discharged ``(start, end)`` at the start of its
    first sample and the end of its last one (0..1), or None when no sample
    lies within the band. The stage before it is the initial transient, the
    one after it the final transient (MODEL.md §6: about 18 % and 78 % for
    the tall silos). Ties go to the earliest run.
    """
    best: tuple[int, int] | None = None
    start = None
    for k, row in enumerate([*rows, None]):
        inside = row is not None and abs(row[3] - 1.0) <= band + 1e-12  # inclusive, up to round-off
        if inside and start is None:
            start = k
        elif not inside and start is not None:
            if best is None or k - start > best[1] - best[0]:
                best = (start, k)
            start = None
    if best is None:
        return None
    first, stop = best
    return (float(rows[first - 1][1]) if first > 0 else 0.0, float(rows[stop - 1][1]))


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


def summary_of_samples(rows: Sequence[tuple[int, float, float, float]]) -> dict[str, Any]:
    """Scalar measures of an outlet curve: max deviation from 1, where it lies, the pseudo-steady stage."""
    if not rows:
        return {"samples": 0}
    norm = np.array([r[3] for r in rows])
    k = int(np.argmax(np.abs(norm - 1.0)))
    stage = steady_stage(rows)
    return {
        "samples": len(rows),
        "max_abs_deviation": float(np.abs(norm - 1.0).max()),
        "max_deviation_at": float(rows[k][1]),
        "first_normalized_fines": float(norm[0]),
        "last_normalized_fines": float(norm[-1]),
        "min_normalized_fines": float(norm.min()),
        "max_normalized_fines": float(norm.max()),
        "steady_stage_band": STEADY_BAND,
        "steady_stage_start": stage[0] if stage else None,
        "steady_stage_end": stage[1] if stage else None,
    }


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
