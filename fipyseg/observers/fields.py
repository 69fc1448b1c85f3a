"""Field output: VTU/PVD fields for ParaView, and the sheared column's profiles and segregation index."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from ..core.observers import Observer

if TYPE_CHECKING:
    from ..core.sweep import SweepManager


class FieldWriter(Observer):
    """Write the named cell fields at every output time as VTU files plus a PVD index.

    Parameters
    ----------
    directory
        Folder for ``fields_NNNN.vtu`` and ``fields.pvd`` (open the latter in ParaView).
    names
        Fields of the run's :class:`~fipyseg.core.fields.FieldRegistry` to
        write (those the run does not provide are skipped); ``phi``, the
        free surface, is always written when it exists.
    """

    persist = ("written",)

    #: written whenever the run provides them, listed in ``names`` or not
    ALWAYS: ClassVar[tuple[str, ...]] = ("phi",)

    def __init__(self, directory: Path, names: Sequence[str]) -> None:
        self.directory = Path(directory)
        self.names = list(names) + [n for n in self.ALWAYS if n not in names]
        self.written: list[tuple[float, str]] = []

    def on_start(self, run: SweepManager) -> None:
        import meshio

        self.directory.mkdir(parents=True, exist_ok=True)
        m = run.mesh.mesh
        ids = m._orderedCellVertexIDs
        ids = np.ma.filled(ids, -1) if np.ma.isMaskedArray(ids) else np.asarray(ids)
        n_vert = (ids >= 0).sum(axis=0)
        self._order = np.concatenate([np.flatnonzero(n_vert == k) for k in (3, 4)] + [np.flatnonzero(n_vert > 4)])
        blocks = []
        for k, kind in ((3, "triangle"), (4, "quad")):
            sel = np.flatnonzero(n_vert == k)
            if sel.size:
                blocks.append(meshio.CellBlock(kind, ids[:k, sel].T.astype(int)))
        for sel in np.flatnonzero(n_vert > 4):
            blocks.append(meshio.CellBlock("polygon", ids[: n_vert[sel], [sel]].T.astype(int)))
        self._blocks = blocks
        self._sizes = [len(b.data) for b in blocks]
        pts = np.asarray(m.vertexCoords).T
        self._points = np.column_stack([pts, np.zeros(len(pts))])
        self._meshio = meshio

    def _split(self, values: np.ndarray) -> list[np.ndarray]:
        ordered = values[..., self._order]
        out, start = [], 0
        for n in self._sizes:
            out.append(np.moveaxis(ordered[..., start : start + n], -1, 0))
            start += n
        return out

    def on_output(self, run: SweepManager) -> None:
        data = {}
        for name in self.names:
            if name not in run.fields:
                continue
            v = np.asarray(run.fields[name].value, dtype=float)
            if v.ndim == 2:  # vectors: pad to 3 components for ParaView
                v = np.vstack([v, np.zeros((1, v.shape[1]))])
            data[name] = self._split(v)
        fname = f"fields_{len(self.written):04d}.vtu"
        self._meshio.write(self.directory / fname, self._meshio.Mesh(self._points, self._blocks, cell_data=data))
        self.written.append((run.t, fname))
        self._write_pvd()

    def _write_pvd(self) -> None:
        rows = "\n".join(f'    <DataSet timestep="{t:.9g}" file="{f}"/>' for t, f in self.written)
        (self.directory / "fields.pvd").write_text(
            '<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n  <Collection>\n'
            f"{rows}\n  </Collection>\n</VTKFile>\n"
        )


class ColumnProfileObserver(Observer):
    """Horizontally averaged omega(z) at every output time, for 1D column scenes."""

    persist = ("rows",)

    def __init__(self) -> None:
        self.rows: list[tuple[float, float, float]] = []

    def on_start(self, run: SweepManager) -> None:
        y = np.asarray(run.mesh.mesh.cellCenters.value[1])
        self._z, self._inverse = np.unique(np.round(y, 12), return_inverse=True)
        self._count = np.bincount(self._inverse)

    def on_output(self, run: SweepManager) -> None:
        w = np.asarray(run.fields["omega"].value)
        mean = np.bincount(self._inverse, weights=w) / self._count
        self.rows.extend((run.t, float(z), float(v)) for z, v in zip(self._z, mean, strict=True))

    def write_csv(self, path: Path) -> None:
        """Write ``t,z,omega`` rows (s, m, -)."""
        with open(path, "w") as fh:
            fh.write("t,z,omega\n")
            fh.writelines(f"{t:.9g},{z:.9g},{w:.12g}\n" for t, z, w in self.rows)


class SegregationIndexObserver(Observer):
    """``S(t) = integral |omega - omega0| / (2 omega0 (1 - omega0) V)``: 0 mixed, 1 fully segregated.

    Records the time at which S first reaches each of ``thresholds`` (linear
    interpolation between steps). In the exact sheared-column solution
    S = q t / H until complete segregation at t = H / q; a smeared numerical
    interface never quite reaches S = 1, so complete segregation is taken as
    S >= 0.99 (the first threshold).
    """

    persist = ("history", "crossing_times")

    def __init__(self, omega0: float, thresholds: Sequence[float] = (0.99, 0.95)) -> None:
        self.omega0 = omega0
        self.thresholds = tuple(thresholds)
        self.history: list[tuple[float, float]] = []
        self.crossing_times: dict[float, float] = {}

    @property
    def segregation_time(self) -> float | None:
        """Time (s) at which S first reached the first threshold, None if it did not."""
        return self.crossing_times.get(self.thresholds[0])

    def _index(self, run: SweepManager) -> float:
        vol = np.asarray(run.mesh.mesh.cellVolumes)
        w = np.asarray(run.fields["omega"].value)
        return float(np.sum(np.abs(w - self.omega0) * vol) / (2 * self.omega0 * (1 - self.omega0) * vol.sum()))

    def on_start(self, run: SweepManager) -> None:
        if not self.history:
            self.history.append((run.t, self._index(run)))

    def load_state(self, state: dict[str, Any]) -> None:
        super().load_state(state)
        # JSON turns the float keys into strings and tuples into lists
        self.crossing_times = {float(k): v for k, v in self.crossing_times.items()}
        self.history = [tuple(h) for h in self.history]

    def on_step(self, run: SweepManager) -> None:
        s = self._index(run)
        t_prev, s_prev = self.history[-1]
        for level in self.thresholds:
            if level not in self.crossing_times and s >= level > s_prev:
                self.crossing_times[level] = t_prev + (level - s_prev) / (s - s_prev) * (run.t - t_prev)
        self.history.append((run.t, s))
