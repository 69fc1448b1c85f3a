"""Prescribed bulk flows, so that segregation runs without a momentum equation.

Face fluxes come from a stream function evaluated at the face end points,
``flux = psi(b) - psi(a)``, which makes them exactly (discretely)
divergence-free on any mesh: a uniform fines fraction then stays uniform,
which the boundedness of the transport scheme relies on.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar

import fipy as fp
import numpy as np

from ..core.fields import FieldRegistry
from ..core.registry import Param
from ..core.submodel import FlowModel
from ..errors import SceneError


def face_fluxes_from_stream_function(mesh: fp.meshes.mesh.Mesh, psi: Callable, axisymmetric: bool) -> np.ndarray:
    """Volumetric flux through every face, along FiPy's face normal.

    Parameters
    ----------
    mesh
        A 2D FiPy mesh (face areas scaled by r when ``axisymmetric``).
    psi
        Stream function ``psi(x, y)``: planar, with u = (dpsi/dy, -dpsi/dx)
        (m^2/s); axisymmetric Stokes stream function with
        u_r = -(1/r) dpsi/dz, u_z = (1/r) dpsi/dr (m^3/s per radian).

    Returns
    -------
    Flux per face in FiPy's measure (m^2/s planar, m^3/s per radian axisymmetric).
    """
    verts = mesh.vertexCoords
    fv = np.asarray(mesh.faceVertexIDs.filled(0) if np.ma.isMaskedArray(mesh.faceVertexIDs) else mesh.faceVertexIDs)
    a, b = verts[:, fv[0]], verts[:, fv[1]]
    raw = psi(b[0], b[1]) - psi(a[0], a[1])
    # raw is the flux along the normal (dy, -dx) of the segment a -> b (planar),
    # and along -(dz, -dr) in the axisymmetric convention
    seg_normal = np.array([b[1] - a[1], -(b[0] - a[0])])
    sign = np.sign(np.sum(seg_normal * np.asarray(mesh.faceNormals), axis=0))
    flux = sign * raw
    return -flux if axisymmetric else flux


def cell_velocity_from_fluxes(mesh: fp.meshes.mesh.Mesh, flux: np.ndarray, axisymmetric: bool = False) -> np.ndarray:
    """Cell-centred velocity (m/s) reconstructed from face fluxes.

    u_c = (1/V) sum_f F_f (x_f - x_c), exact for a uniform, divergence-free
    field on a planar mesh (Gauss's theorem applied to x u). Axisymmetric
    fluxes and volumes are first divided by the face and cell radius.
    """
    ids = np.asarray(mesh.faceCellIDs.filled(-1))
    xf = mesh.faceCenters.value
    xc = mesh.cellCenters.value
    vol = mesh.cellVolumes
    if axisymmetric:
        rf = xf[0]
        flux = np.divide(flux, rf, out=np.zeros_like(flux), where=rf > 0)
        vol = vol / xc[0]
    u = np.zeros((2, mesh.numberOfCells))
    for side, s in ((0, 1.0), (1, -1.0)):
        c = ids[side]
        ok = c >= 0
        for k in range(2):
            np.add.at(u[k], c[ok], s * flux[ok] * (xf[k, ok] - xc[k, c[ok]]))
    return u / vol


class PrescribedFlow(FlowModel, name="prescribed_flow"):
    """A bulk velocity given analytically or from a file.

    ``kind``:

    - ``simple_shear``: uniform shear rate ``shear_rate`` (1/s), streamwise
      velocity along x, u = shear_rate * (y - y_mid). The column is taken as
      periodic in x: a streamwise-invariant shear flow then moves no fines
      across cells, so the face fluxes are zero; only the shear rate acts.
    - ``radial_hopper``: the steady converging flow of a wedge (planar,
      speed = c / r) or cone (axisymmetric, speed = c / r^2) hopper towards
      its apex at the origin, discharging ``flow_rate`` (m^2/s per unit depth
      planar, m^3/s axisymmetric). Needs a ``hopper-sector`` geometry.
    - ``file``: a CSV with columns ``x,y,psi`` (stream function, as in
      :func:`face_fluxes_from_stream_function`; axisymmetric: the physical
      Stokes stream function divided by 2 pi) and optionally ``shear_rate``;
      values are interpolated linearly to the mesh.
    - ``rotation``: solid-body rotation about (``center_x``, ``center_y``)
      (m), counter-clockwise, one revolution per ``period`` (s):
      ``psi = -pi r^2 / period`` (Zalesak's slotted-disk test). Zero shear.
    - ``single_vortex``: the reversed single vortex of Rider & Kothe (1998)
      on the unit square ``[0, 1]^2`` (m),
      ``psi = sin^2(pi x) sin^2(pi y) cos(pi t / period) / pi`` (m^2/s): the
      flow stretches a body into a spiral until ``period / 2`` and then
      reverses, so at ``t = period`` the exact solution is the initial one.
      Time dependent: the face fluxes are those at the middle of each step.
    - ``rest``: no flow at all.
    """

    description = "a prescribed velocity field (simple shear, hopper flow, rotation, single vortex, or from a file)"
    provides = ("velocity", "face_velocity", "shear_rate")
    params = {
        "kind": Param(
            "simple_shear",
            str,
            choices=("simple_shear", "radial_hopper", "file", "rotation", "single_vortex", "rest"),
            doc="which prescribed flow (the list of ``[flow]`` says what each one is)",
        ),
        "shear_rate": Param(10.0, float, 0.0, 1e6, unit="1/s", doc=r"``simple_shear``: :math:`|\dot\gamma|`"),
        "flow_rate": Param(
            1e-4,
            float,
            0.0,
            10.0,
            open_low=True,
            unit="m^2/s or m^3/s",
            doc="``radial_hopper``: discharge rate (m²/s per metre of depth if planar, m³/s if axisymmetric)",
        ),
        "file": Param("", str, doc="``file``: the CSV file, with the header ``x,y,psi`` and optionally ``shear_rate``"),
        "period": Param(
            1.0,
            float,
            0.0,
            1e6,
            open_low=True,
            unit="s",
            doc=r"``rotation``: time of a revolution; ``single_vortex``: the period :math:`T`",
        ),
        "center_x": Param(0.5, float, unit="m", doc=r"``rotation``: centre, :math:`x`"),
        "center_y": Param(0.5, float, unit="m", doc=r"``rotation``: centre, :math:`y`"),
    }

    #: kinds whose velocity changes in time
    UNSTEADY: ClassVar[tuple[str, ...]] = ("single_vortex",)

    def setup(self, mesh: Any, fields: FieldRegistry, context: dict[str, Any]) -> None:
        super().setup(mesh, fields, context)
        m = mesh.mesh
        kind = self.p["kind"]
        axi = bool(getattr(mesh, "axisymmetric", False))
        n_cells = m.numberOfCells
        xc, yc = m.cellCenters.value
        if kind == "simple_shear":
            flux = np.zeros(m.numberOfFaces)
            gd = self.p["shear_rate"]
            y_mid = 0.5 * (yc.min() + yc.max())
            u = np.array([gd * (yc - y_mid), np.zeros(n_cells)])
            shear = np.full(n_cells, gd)
        elif kind == "radial_hopper":
            flux, u, shear = self._radial(mesh, axi)
        elif kind == "file":
            flux, shear = self._from_file(mesh, axi)
            u = cell_velocity_from_fluxes(m, flux, axi)
        elif kind in ("rotation", "single_vortex"):
            if axi:
                raise SceneError("flow.kind", f"{kind!r} is a planar flow (the geometry is axisymmetric)")
            flux, u, shear = self._analytic(0.0)
            self._peak_flux = flux
            self._time = 0.0  # s, the time the current velocity belongs to
        else:
            flux = np.zeros(m.numberOfFaces)
            u = np.zeros((2, n_cells))
            shear = np.zeros(n_cells)
        self.face_flux = flux
        area = m._faceAreas
        un = np.divide(flux, area, out=np.zeros_like(flux), where=area > 0)
        self.velocity = fp.CellVariable(mesh=m, name="velocity", rank=1, value=u)
        self.face_velocity = fp.FaceVariable(mesh=m, name="face_velocity", rank=1, value=un * np.asarray(m.faceNormals))
        self.shear_rate = fp.CellVariable(mesh=m, name="shear_rate", value=shear)
        fields.provide("velocity", self.velocity, self.name)
        fields.provide("face_velocity", self.face_velocity, self.name)
        fields.provide("shear_rate", self.shear_rate, self.name)

    def _analytic(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Face fluxes (m^2/s), cell velocity (m/s) and shear rate (1/s) of ``rotation``/``single_vortex`` at t (s)."""
        m = self.mesh.mesh
        period = self.p["period"]
        x, y = m.cellCenters.value
        if self.p["kind"] == "rotation":
            xc, yc = self.p["center_x"], self.p["center_y"]
            omega = 2.0 * math.pi / period

            def psi(px: np.ndarray, py: np.ndarray) -> np.ndarray:
                return -0.5 * omega * ((px - xc) ** 2 + (py - yc) ** 2)

            u = omega * np.array([-(y - yc), x - xc])
            shear = np.zeros_like(x)
        else:
            c = math.cos(math.pi * t / period)

            def psi(px: np.ndarray, py: np.ndarray) -> np.ndarray:
                return c * np.sin(np.pi * px) ** 2 * np.sin(np.pi * py) ** 2 / math.pi

            sx, cx = np.sin(np.pi * x), np.cos(np.pi * x)
            sy, cy = np.sin(np.pi * y), np.cos(np.pi * y)
            # u = dpsi/dy, v = -dpsi/dx
            u = c * np.array([2.0 * sx**2 * sy * cy, -2.0 * sy**2 * sx * cx])
            dudx = c * 4.0 * np.pi * sx * cx * sy * cy
            dudy = c * 2.0 * np.pi * sx**2 * (cy**2 - sy**2)
            dvdx = -c * 2.0 * np.pi * sy**2 * (cx**2 - sx**2)
            shear = np.sqrt(4.0 * dudx**2 + (dudy + dvdx) ** 2)  # sqrt(2 D:D), div u = 0
        return face_fluxes_from_stream_function(m, psi, False), u, shear

    def begin_step(self, t: float, dt: float) -> None:
        if self.p["kind"] in self.UNSTEADY:
            self._time = t + 0.5 * dt
            self._set(*self._analytic(self._time))

    def state(self) -> dict[str, np.ndarray]:
        """The time (s) of the current velocity of an unsteady flow, so that a resumed run sees the same field."""
        return {"flow_time": np.array([self._time])} if self.p["kind"] in self.UNSTEADY else {}

    def load_state(self, state: dict[str, np.ndarray]) -> None:
        if "flow_time" in state:
            self._time = float(np.asarray(state["flow_time"]).ravel()[0])
            self._set(*self._analytic(self._time))

    def _set(self, flux: np.ndarray, u: np.ndarray, shear: np.ndarray) -> None:
        m = self.mesh.mesh
        self.face_flux = flux
        area = m._faceAreas
        un = np.divide(flux, area, out=np.zeros_like(flux), where=area > 0)
        self.face_velocity.setValue(un * np.asarray(m.faceNormals))
        self.velocity.setValue(u)
        self.shear_rate.setValue(shear)

    def _radial(self, mesh: Any, axi: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        geo = mesh.geometry
        if not hasattr(geo, "half_angle") or not hasattr(geo, "r_outlet"):
            raise SceneError("flow.kind", "'radial_hopper' needs a hopper-sector geometry")
        alpha = math.radians(geo.half_angle)
        q = self.p["flow_rate"]
        x, y = mesh.mesh.cellCenters.value
        rho = np.hypot(x, y)
        if axi:
            c = q / (2.0 * math.pi * (1.0 - math.cos(alpha)))  # speed = c / rho^2

            def psi(px: np.ndarray, py: np.ndarray) -> np.ndarray:
                return c * py / np.hypot(px, py)

            speed = c / rho**2
            shear = 2.0 * math.sqrt(3.0) * c / rho**3
        else:
            c = q / (2.0 * alpha)  # speed = c / rho

            def psi(px: np.ndarray, py: np.ndarray) -> np.ndarray:
                return c * np.arctan2(px, py)

            speed = c / rho
            shear = 2.0 * c / rho**2
        flux = face_fluxes_from_stream_function(mesh.mesh, psi, axi)
        u = -speed * np.array([x, y]) / rho
        return flux, u, shear

    def _from_file(self, mesh: Any, axi: bool) -> tuple[np.ndarray, np.ndarray]:
        from scipy.interpolate import LinearNDInterpolator, NearestNDInterpolator

        path = Path(self.p["file"])
        try:
            data = np.genfromtxt(path, delimiter=",", names=True)
        except OSError as exc:
            raise SceneError("flow.file", f"cannot read {str(path)!r}: {exc.strerror or exc}") from None
        names = data.dtype.names or ()
        if not {"x", "y", "psi"} <= set(names):
            raise SceneError("flow.file", f"{str(path)!r} needs the columns x,y,psi (has: {','.join(names)})")
        pts = np.column_stack([data["x"], data["y"]])

        def interp(values: np.ndarray) -> Callable:
            lin = LinearNDInterpolator(pts, values)
            near = NearestNDInterpolator(pts, values)

            def f(px: np.ndarray, py: np.ndarray) -> np.ndarray:
                v = lin(px, py)
                bad = ~np.isfinite(v)
                v[bad] = near(px[bad], py[bad])
                return v

            return f

        flux = face_fluxes_from_stream_function(mesh.mesh, interp(data["psi"]), axi)
        x, y = mesh.mesh.cellCenters.value
        shear = interp(data["shear_rate"])(x, y) if "shear_rate" in names else np.zeros_like(x)
        return flux, np.abs(shear)

    def max_speed_per_size(self) -> float:
        """max over faces of the normal speed / centre distance (1/s).

        For the unsteady ``single_vortex`` that of the peak flow (``cos = 1``),
        so that the step cannot grow while the flow reverses and then be too
        long when it speeds up again.
        """
        m = self.mesh.mesh
        d = m._cellDistances
        flux = self._peak_flux if self.p["kind"] in self.UNSTEADY else self.face_flux
        un = np.abs(flux) / np.where(m._faceAreas > 0, m._faceAreas, np.inf)
        return float(np.max(un / d)) if un.size else 0.0
