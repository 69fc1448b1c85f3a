"""Verification case of the flow solver: the lid-driven square cavity against Ghia et al. (1982).

:class:`LidDrivenCavity` (registered as the flow model ``lid_driven_cavity``)
and the centre-line profiles compared with Ghia et al.'s table at Re = 100.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ...core.fields import FieldRegistry
from ...core.registry import Param
from ...verification.reference import ghia_re100_u_centerline
from .boundary import VelocityBC
from .navier_stokes import NavierStokes


class LidDrivenCavity(NavierStokes, name="lid_driven_cavity"):
    """The lid-driven square cavity: the top moves at ``lid_velocity``, the other walls stick.

    The viscosity is set from the Reynolds number, eta = rho U L / Re with L
    the cavity height; inertia is on and gravity off.
    """

    description = "lid-driven cavity at a given Reynolds number (verification against Ghia et al. 1982)"
    params = {
        "reynolds": Param(100.0, float, 0.0, 1e4, open_low=True, doc="Re = rho U L / eta"),
        "lid_velocity": Param(1.0, float, 0.0, None, open_low=True, unit="m/s", doc="lid speed U"),
        "inertia": Param(True, bool, doc="include rho u.grad u"),
        "gravity": Param(0.0, float, 0.0, None, unit="m/s^2", doc="|g|"),
    }

    def __init__(self, **params: Any) -> None:
        super().__init__(**params)
        self.bcs = [VelocityBC("top", self.p["lid_velocity"], 0.0)]

    def setup(self, mesh: Any, fields: FieldRegistry, context: dict[str, Any]) -> None:
        x, y = np.asarray(mesh.mesh.vertexCoords)
        height = float(y.max() - y.min())
        self.p["viscosity"] = self.p["density"] * self.p["lid_velocity"] * height / self.p["reynolds"]
        super().setup(mesh, fields, context)


def centerline_profile(
    silo: Any, velocity: np.ndarray, lid_velocity: float, line: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Velocity (lid units) along the ``vertical`` (x = 0.5) or ``horizontal`` (y = 0.5) centre line.

    Cell values of the two rows/columns of cells either side of the line are
    averaged, and the wall (and lid) values added at the ends. Returns the
    positions along the line (in units of the cavity size) and u, v there.
    """
    x, y = np.asarray(silo.mesh.cellCenters.value)
    vx, vy = np.asarray(silo.mesh.vertexCoords)
    size = vx.max() - vx.min()
    xs, ys = (x - vx.min()) / size, (y - vy.min()) / size
    u, v = np.asarray(velocity) / lid_velocity
    h = np.sqrt(np.asarray(silo.mesh.cellVolumes).min()) / size
    across, along = (xs, ys) if line == "vertical" else (ys, xs)
    near = np.abs(across - 0.5) < 0.6 * h
    pos = np.unique(np.round(along[near], 9))
    mean_u = np.array([u[near & (np.abs(along - p) < 1e-8)].mean() for p in pos])
    mean_v = np.array([v[near & (np.abs(along - p) < 1e-8)].mean() for p in pos])
    top_u = 1.0 if line == "vertical" else 0.0  # the lid closes the vertical line
    return np.r_[0.0, pos, 1.0], np.r_[0.0, mean_u, top_u], np.r_[0.0, mean_v, 0.0]


def cavity_centerlines(silo: Any, velocity: np.ndarray, lid_velocity: float, n_points: int = 101) -> list[tuple]:
    """Rows ``(line, x, y, u, v)`` on both centre lines, interpolated linearly to ``n_points`` each.

    x, y in units of the cavity size, u, v in lid units (see :func:`centerline_profile`).
    """
    s = np.linspace(0.0, 1.0, n_points)
    rows: list[tuple] = []
    for line in ("vertical", "horizontal"):
        pos, u, v = centerline_profile(silo, velocity, lid_velocity, line)
        uu, vv = np.interp(s, pos, u), np.interp(s, pos, v)
        for k, p in enumerate(s):
            rows.append((line, 0.5, p, uu[k], vv[k]) if line == "vertical" else (line, p, 0.5, uu[k], vv[k]))
    return rows


def ghia_re100_u_at(silo: Any, velocity: np.ndarray, lid_velocity: float = 1.0) -> np.ndarray:
    """u / U on the vertical centre line at the heights of Ghia et al.'s table (Re = 100)."""
    pos, u, _ = centerline_profile(silo, velocity, lid_velocity, "vertical")
    return np.interp(ghia_re100_u_centerline()[:, 0], pos, u)


def ghia_re100_rms(silo: Any, velocity: np.ndarray, lid_velocity: float = 1.0) -> float:
    """RMS difference of u / U on the vertical centre line from Ghia et al. (1982), Re = 100."""
    ref = ghia_re100_u_centerline()
    return float(np.sqrt(np.mean((ghia_re100_u_at(silo, velocity, lid_velocity) - ref[:, 1]) ** 2)))
