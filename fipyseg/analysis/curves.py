"""Outlet curves: what a discharge's ``outlet.csv`` says, and how it compares with a reference curve.

- :func:`read_outlet` and :func:`read_curve` read a run's samples and a
  reference curve, checked (one-line ``ValueError`` naming the file, line
  and column);
- :func:`nrmse`: the paper's Table 2 measure, sqrt(mean((sim - ref)^2)) /
  mean(ref) in %, with the simulation interpolated at the reference
  abscissae; :func:`compare_curves` scores a run against a reference and
  says how much of it the run covers; :func:`sample_differences` compares
  two runs sample by sample;
- :func:`steady_stage` and :func:`summary_of_samples`: the longest run of
  samples within a band of omega0, and the summary of a curve.

Everything here works on the rows of ``outlet.csv`` (sample, mass
discharged, fines fraction, normalised fines), never on a live run.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

#: the columns of a discharge's outlet.csv, one row per sample
SAMPLE_COLUMNS = ("sample", "mass_discharged", "fines_fraction", "normalized_fines")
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
