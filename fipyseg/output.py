"""Results a user can open: JSON and PNG figures (maps, profiles, outlet curves).

The observers that write during a run (VTU/PVD fields for ParaView, the
column's profiles) live in :mod:`fipyseg.observers.fields`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np


def cell_polygons(mesh: Any) -> list[np.ndarray]:
    """Vertex coordinates (n_i x 2) of every cell, ordered around the cell."""
    ids = mesh._orderedCellVertexIDs
    ids = np.ma.filled(ids, -1) if np.ma.isMaskedArray(ids) else np.asarray(ids)
    xy = np.asarray(mesh.vertexCoords).T
    return [xy[col[col >= 0]] for col in ids.T]


def cell_triangles(mesh: Any) -> tuple[np.ndarray, np.ndarray]:
    """The cells split into triangles (fans from each cell's first vertex).

    Returns ``(triangles, cell)``: vertex ids (n x 3) and, for every
    triangle, the cell it belongs to. Triangular meshes give their own cells.
    """
    ids = mesh._orderedCellVertexIDs
    ids = np.ma.filled(ids, -1) if np.ma.isMaskedArray(ids) else np.asarray(ids)
    n_vert = (ids >= 0).sum(axis=0)
    tris, owner = [], []
    for k in range(1, int(n_vert.max()) - 1):
        sel = np.flatnonzero(n_vert > k + 1)
        tris.append(np.column_stack([ids[0, sel], ids[k, sel], ids[k + 1, sel]]))
        owner.append(sel)
    return np.concatenate(tris).astype(int), np.concatenate(owner)


def vertex_values(mesh: Any, values: np.ndarray) -> np.ndarray:
    """A cell field averaged to the mesh vertices, weighted by the planar area of the adjacent triangles."""
    tris, owner = cell_triangles(mesh)
    xy = np.asarray(mesh.vertexCoords)
    a, b, c = (xy[:, tris[:, k]] for k in range(3))
    area = 0.5 * np.abs((b[0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (b[1] - a[1]))
    v = np.asarray(values, dtype=float)[owner]
    num = np.zeros(xy.shape[1])
    den = np.zeros(xy.shape[1])
    for k in range(3):
        np.add.at(num, tris[:, k], area * v)
        np.add.at(den, tris[:, k], area)
    return num / np.where(den > 0.0, den, 1.0)


def draw_interface(ax: Any, mesh: Any, phi: np.ndarray, scale: float = 1e3, **style: Any) -> Any:
    """Draw the ``phi = 0.5`` contour of a cell field on ``ax`` (coordinates times ``scale``).

    ``phi`` is averaged to the vertices (:func:`vertex_values`) and
    contoured on the mesh's own triangles, so the line never crosses a
    concave part of the boundary. Returns the contour set, or None when
    ``phi`` does not cross 0.5.
    """
    from matplotlib.tri import Triangulation

    nodal = vertex_values(mesh, phi)
    if not (nodal.min() < 0.5 < nodal.max()):
        return None
    tris, _ = cell_triangles(mesh)
    xy = np.asarray(mesh.vertexCoords) * scale
    style = {"colors": "white", "linewidths": 1.2, **style}
    return ax.tricontour(Triangulation(xy[0], xy[1], tris), nodal, levels=[0.5], **style)


def json_text(data: dict[str, Any]) -> str:
    """Valid JSON text of ``data`` (indented, with a final newline): non-finite floats become null.

    numpy scalars are written as Python numbers; ``NaN`` and ``Infinity``, which
    are not JSON, never appear (``allow_nan=False`` guards it).
    """

    def clean(v: Any) -> Any:
        if isinstance(v, np.generic):
            v = v.item()
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        return v

    return json.dumps(clean(data), indent=2, allow_nan=False) + "\n"


def write_json(path: Path, data: dict[str, Any]) -> None:
    """JSON with non-finite floats written as null (:func:`json_text`)."""
    Path(path).write_text(json_text(data))


def plot_column_profiles(
    rows: list[tuple[float, float, float]], path: Path, exact: Any = None, title: str = ""
) -> Path:
    """omega(z) at up to eight of the output times, with the exact solution if given."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    arr = np.array(rows)
    times = np.unique(arr[:, 0])
    pick = times[np.linspace(0, len(times) - 1, min(8, len(times))).round().astype(int)]
    fig, ax = plt.subplots(figsize=(5.5, 5))
    for i, t in enumerate(pick):
        sel = arr[:, 0] == t
        color = plt.cm.viridis(i / max(1, len(pick) - 1))
        ax.plot(arr[sel, 2], arr[sel, 1] * 1e3, color=color, label=f"t = {t:.3g} s")
        if exact is not None:
            ax.plot(exact(arr[sel, 1], t), arr[sel, 1] * 1e3, color=color, ls=":", lw=1)
    ax.set_xlabel("fines fraction omega (-)")
    ax.set_ylabel("height z (mm)")
    ax.set_xlim(-0.02, 1.02)
    ax.set_title(title + ("  (dotted: exact)" if exact is not None else ""), fontsize=9)
    ax.legend(fontsize=7, loc="center right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def plot_cell_field(
    silo_mesh: Any,
    values: np.ndarray,
    path: Path,
    label: str,
    title: str = "",
    cmap: str = "viridis",
    vmin: float | None = None,
    vmax: float | None = None,
    interface: np.ndarray | None = None,
    reference_interface: np.ndarray | None = None,
) -> Path:
    """A map of a cell field on the mesh (PNG), axes in mm; NaN cells are left blank.

    ``interface``: the cell values of phi, whose ``phi = 0.5`` contour (the
    free surface) is drawn over the map as a white line;
    ``reference_interface``: another phi (e.g. the initial or exact one),
    drawn as a dashed red line.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection
    from matplotlib.lines import Line2D

    mesh = silo_mesh.mesh
    polys = [p * 1e3 for p in cell_polygons(mesh)]
    fig, ax = plt.subplots(figsize=(6, 5))
    shown = np.ma.masked_invalid(np.asarray(values, dtype=float))
    coll = PolyCollection(polys, array=shown, cmap=cmap, edgecolors="face", linewidths=0.3)
    coll.set_clim(vmin, vmax)
    ax.add_collection(coll)
    ax.autoscale_view()
    handles = []
    reference_style = {"colors": "red", "linestyles": "--"}
    if reference_interface is not None and draw_interface(ax, mesh, reference_interface, **reference_style) is not None:
        handles.append(Line2D([], [], color="red", ls="--", label="phi = 0.5 (reference)"))
    if interface is not None and draw_interface(ax, mesh, interface) is not None:
        handles.append(Line2D([], [], color="white", label="phi = 0.5 (interface)"))
    if handles:
        leg = ax.legend(handles=handles, fontsize=7, loc="lower right", facecolor="0.5", framealpha=0.6)
        leg.get_frame().set_edgecolor("none")
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title(title, fontsize=9)
    fig.colorbar(coll, ax=ax, label=label)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def plot_outlet_curve(
    mass_discharged: np.ndarray,
    normalized_fines: np.ndarray,
    path: Path,
    title: str = "",
    references: dict[str, tuple[np.ndarray, np.ndarray]] | None = None,
) -> Path:
    """Normalised fines fraction of the outlet samples against the fraction discharged (PNG).

    ``references``: other curves (label -> (x, y)), e.g. experiments or DEM.
    """
    curves = [OutletCurve("fipyseg", mass_discharged, normalized_fines)]
    curves += [OutletCurve(label, x, y, "s--", 4.0) for label, (x, y) in (references or {}).items()]
    return plot_outlet_curves(curves, path, title)


@dataclass
class OutletCurve:
    """One curve of :func:`plot_outlet_curves`: normalised fines (-) against mass discharged (-)."""

    label: str
    mass_discharged: np.ndarray
    normalized_fines: np.ndarray
    fmt: str = "o-"
    markersize: float | None = None


def plot_outlet_curves(curves: Sequence[OutletCurve], path: Path, title: str = "") -> Path:
    """Several outlet curves (normalised fines against the fraction discharged) in one PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.axhline(1.0, color="0.6", lw=0.8)
    for c in curves:
        ax.plot(c.mass_discharged, c.normalized_fines, c.fmt, ms=c.markersize, label=c.label)
    ax.set_xlabel("mass discharged (-)")
    ax.set_ylabel("fines fraction / omega0 (-)")
    ax.set_xlim(0.0, 1.0)
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)
