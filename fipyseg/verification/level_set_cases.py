"""Level-set verification: Zalesak's slotted disk and the reversed single vortex.

Both run as scene presets (``fipyseg run zalesak|vortex --out DIR``, the
presets of :class:`fipyseg.cases.level_set.LevelSetCase`): the
``conservative_level_set`` submodel advected by a ``prescribed_flow`` on
unstructured triangles, for one period, after which the exact solution is
the initial field.

- ``zalesak``: the slotted disk of Zalesak (1979) (radius 0.15 m at
  (0.5, 0.75) m, slot 0.05 m x 0.25 m) in one solid-body revolution about
  (0.5, 0.5) m. The domain is the disk of radius 0.5 m about the centre of
  rotation, so that the rotation is tangential to the boundary and nothing
  leaves: on the unit square the tanh tail of phi is carried out through
  the sides, beyond the area bound (docs/verification.rst, *Conservative
  level set: Zalesak's disk and the single vortex*).
- ``vortex``: the single vortex of Rider & Kothe (1998) on the unit square,
  ``psi = sin^2(pi x) sin^2(pi y) cos(pi t / T) / pi``, a disk of radius
  0.15 m at (0.5, 0.75) m, reversed at T / 2 (T = 2 s by default).

The errors (:func:`interface_errors`):

- ``area_error``: ``|sum phi V - sum phi_0 V| / sum phi_0 V``, the relative
  change of the granular area (volume per unit depth) that the scheme
  conserves, up to what crosses the boundary;
- ``area_error_contour``: the relative change of the area inside the
  ``phi = 0.5`` contour of the vertex-averaged field (a geometric measure
  the conservation does not guarantee);
- ``shape_error_l1``: ``sum |phi - phi_0| V`` (m^2), the L1 shape error
  against the initial smooth profile.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def area_inside_contour(mesh: Any, phi: np.ndarray, level: float = 0.5) -> float:
    """Area (m^2) where the vertex-averaged, piecewise-linear ``phi`` is at least ``level``.

    ``phi`` (cell values) is averaged to the vertices and interpolated
    linearly on the cells' triangles; each triangle contributes the exact
    area of its part above ``level``.
    """
    from ..output import cell_triangles, vertex_values

    tris, _ = cell_triangles(mesh)
    xy = np.asarray(mesh.vertexCoords)
    v = vertex_values(mesh, phi)[tris] - level  # (n, 3)
    p = xy[:, tris]  # (2, n, 3)
    area = 0.5 * np.abs(
        (p[0, :, 1] - p[0, :, 0]) * (p[1, :, 2] - p[1, :, 0]) - (p[0, :, 2] - p[0, :, 0]) * (p[1, :, 1] - p[1, :, 0])
    )
    above = v >= 0.0
    count = above.sum(axis=1)
    frac = (count == 3).astype(float)  # fraction of each triangle above the level
    for k, inside in ((1, True), (2, False)):
        sel = count == k
        if not sel.any():
            continue
        vs = v[sel]
        # the lone vertex: the one above (k = 1) or below (k = 2) the level
        lone = np.argmax(above[sel] == inside, axis=1)
        rows = np.arange(vs.shape[0])
        a = vs[rows, lone]
        b = vs[rows, (lone + 1) % 3]
        c = vs[rows, (lone + 2) % 3]
        corner = (a / (a - b)) * (a / (a - c))  # area fraction of the lone vertex's corner triangle
        frac[sel] = corner if inside else 1.0 - corner
    return float(np.sum(frac * area))


def interface_errors(mesh: Any, phi: np.ndarray, phi_exact: np.ndarray) -> dict[str, float]:
    """``area_error``, ``area_error_contour`` and ``shape_error_l1`` (m^2) of ``phi`` against ``phi_exact``.

    See the module docstring; volumes are the planar cell areas (m^2).
    """
    vol = np.asarray(mesh.cellVolumes)
    phi = np.asarray(phi, dtype=float)
    exact = np.asarray(phi_exact, dtype=float)
    area0 = float(np.sum(exact * vol))
    inside0 = area_inside_contour(mesh, exact)
    return {
        "area_error": abs(float(np.sum(phi * vol)) - area0) / area0,
        "area_error_contour": abs(area_inside_contour(mesh, phi) - inside0) / inside0,
        "shape_error_l1": float(np.sum(np.abs(phi - exact) * vol)),
    }
