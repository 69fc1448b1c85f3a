"""The lid-driven square cavity: a verification case of the flow solver against Ghia, Ghia & Shin (1982).

:class:`LidDrivenCavity` (registered as the flow model ``lid_driven_cavity``)
is the Navier-Stokes submodel with a moving lid; :class:`Cavity` is the kind
of run, its centre-line profiles compared with Ghia et al.'s table at Re = 100.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..core.fields import FieldRegistry
from ..core.registry import Param
from ..core.submodel import FlowModel
from ..physics.flow import NavierStokes, VelocityBC
from ..verification.reference import ghia_re100_u_centerline
from .base import Case

if TYPE_CHECKING:
    from ..core.scene import Scene
    from .base import Run

#: the Reynolds number of Ghia et al.'s tabulated centre lines that the run is compared with
GHIA_REYNOLDS = 100.0


class LidDrivenCavity(NavierStokes, name="lid_driven_cavity"):
    """The lid-driven square cavity: the top moves at ``lid_velocity``, the other walls stick.

    The viscosity is set from the Reynolds number, eta = rho U L / Re with L
    the cavity height; inertia is on and gravity off.
    """

    description = "lid-driven cavity at a given Reynolds number (verification against Ghia et al. 1982)"
    params = {
        "reynolds": Param(
            100.0,
            float,
            0.0,
            1e4,
            open_low=True,
            doc=r":math:`Re = \rho U L/\eta`, with the cavity height as :math:`L`; sets :math:`\eta`",
        ),
        "lid_velocity": Param(1.0, float, 0.0, None, open_low=True, unit="m/s", doc="lid speed :math:`U`"),
        "inertia": Param(True, bool, doc=r"include :math:`\rho\,\mathbf u\cdot\nabla\mathbf u`"),
        "gravity": Param(0.0, float, 0.0, None, unit="m/s^2", doc=r":math:`|\mathbf g|` (0: none)"),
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


def plot_cavity_centerlines(rows: list[tuple], path: Path, reynolds: float) -> Path:
    """u on x = 0.5 and v on y = 0.5 of the cavity (lid units), with Ghia et al. (1982) at Re = 100."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    vert = np.array([(r[2], r[3]) for r in rows if r[0] == "vertical"])
    hor = np.array([(r[1], r[4]) for r in rows if r[0] == "horizontal"])
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(9, 4))
    ax1.plot(vert[:, 1], vert[:, 0], label="fipyseg")
    if reynolds == 100.0:
        ref = ghia_re100_u_centerline()
        ax1.plot(ref[:, 1], ref[:, 0], "ko", ms=4, label="Ghia et al. 1982")
    ax1.set(xlabel="u / U", ylabel="y / L", title="vertical centre line x = 0.5")
    ax2.plot(hor[:, 0], hor[:, 1])
    ax2.set(xlabel="x / L", ylabel="v / U", title="horizontal centre line y = 0.5")
    ax1.legend(fontsize=8)
    fig.suptitle(f"lid-driven cavity, Re = {reynolds:g}", fontsize=10)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


class Cavity(Case, name="cavity"):
    """A flow of the ``lid_driven_cavity`` model (or a subclass): centre lines, and their error at Re = 100."""

    order = 30

    @classmethod
    def applies(cls, scene: Scene) -> bool:
        model = scene.data["flow"]["model"]
        return model != "none" and issubclass(FlowModel.lookup(model), LidDrivenCavity)

    @classmethod
    def presets(cls) -> dict[str, dict[str, Any]]:
        return {
            "cavity": {
                "scene": {
                    "name": "cavity",
                    "description": "lid-driven square cavity (Re = 100 by default), centre lines against Ghia et al. "
                    "1982",
                },
                "geometry": {"preset": "cavity"},
                "domain": {"model": "none"},
                "flow": {"model": "lid_driven_cavity", "reynolds": 100.0},
                "segregation": {"model": "none"},
                # two implicit steps of 1000 lid times: the transient term is negligible, each step a steady solve
                "time": {"t_end": 2000.0, "dt": 1000.0, "adaptive": False, "max_sweeps": 40},
                "output": {"times": 2},
            }
        }

    def results(self, run: Run, stage: Path, figures: bool) -> dict[str, Any]:
        """centerlines.csv (line,x,y,u,v in lid units), and the RMS error against Ghia at Re = 100."""
        cavity = next(sm for sm in run.manager.submodels if isinstance(sm, LidDrivenCavity))
        rows = cavity_centerlines(run.manager.mesh, cavity.velocity.value, cavity.p["lid_velocity"])
        with open(stage / "centerlines.csv", "w") as fh:
            fh.write("line,x,y,u,v\n")
            fh.writelines(f"{line},{x:.6g},{y:.6g},{u:.9g},{v:.9g}\n" for line, x, y, u, v in rows)
        out: dict[str, Any] = {"reynolds": cavity.p["reynolds"], "centerline_points_per_line": len(rows) // 2}
        if cavity.p["reynolds"] == GHIA_REYNOLDS:
            out["ghia_rms_u"] = ghia_re100_rms(run.manager.mesh, cavity.velocity.value, cavity.p["lid_velocity"])
        out.update(cavity.diagnostics())
        if figures:
            plot_cavity_centerlines(rows, stage / "figures" / "centerlines.png", cavity.p["reynolds"])
        return out
