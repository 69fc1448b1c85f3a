"""Incompressible flow of the two-phase pseudo-fluid, MODEL.md eqs. (1)-(2).

    div u = 0                                                                  (1)
    rho (du/dt + u.grad u) = -grad p + div[eta (grad u + grad u^T)] + rho g   (2)

with cell fields rho (kg/m^3) and eta (Pa s), planar (x, y) or axisymmetric
(r, z) on FiPy meshes whose face areas and cell volumes are weighted by r.

Discretisation: cell-centred finite volumes on FiPy's mesh geometry, one
coupled (u, v, p) linear system per sweep, solved by sparse LU (SuperLU).
:meth:`NavierStokes._assemble` writes eq. (2) as one sum of named operators.
Notation per interior face: ``n`` the unit normal from cell P (``faceCellIDs[0]``)
to cell N, ``t = (-n_y, n_x)``, ``d`` the centre-to-centre distance, ``c`` and
``s`` the cosine and sine of the angle between ``x_N - x_P`` and ``n``, ``a_P``
and ``a_N`` the normal distances of the two centres from the face line.

- Viscous flux, normal part: ``eta_f A (u_N - u_P) / (d c)`` with the harmonic
  face viscosity over the normal distances ``a_P, a_N`` (exact stress
  continuity across a layer interface on a face, on any mesh). Non-orthogonal
  correction ("over-relaxed" decomposition): ``- eta_f A (s / c) du/dt``, the
  tangential derivative taken along the face from its two vertex velocities,
  so that the flux is exact for a linear velocity on any mesh. It vanishes on
  orthogonal faces, where the scheme is the two-point flux unchanged.
- Vertex velocities (for ``du/dt``): least-squares linear fits of the cells
  around a vertex (exact for a linear field), blended towards the
  viscosity-weighted mean where the viscosity around the vertex varies (weight
  ``min eta / max eta`` of the fit), so that a stiff region sets the velocity
  of its boundary vertices; on velocity boundaries the boundary-condition
  value (mean of the adjacent wall faces).
- Transpose term div(eta grad u^T), ``transpose_form``:
  ``"tangential"`` uses the incompressible identity
  ``(grad u)^T n - n div u = J du/dt`` (J a rotation by +90 degrees), i.e. the
  face traction ``eta_f A J du/dt`` (axisymmetric: ``- eta_f A n u_r / r``
  more), with the vertex-based ``du/dt``. For a constant viscosity it sums to
  exactly zero around every cell, as div(eta grad u^T) = eta grad(div u) does.
  ``"gradient"``: the face-normal part ``eta_f n_i (u_N - u_P).n / d`` plus the
  tangential part from least-squares cell gradients interpolated to the face,
  weighted by the face conductance ``eta_f A / d`` (so that a very viscous
  region is not driven by the strain of its soft neighbours). The gradient
  form is first order on triangles (measured 2.5 % error of plane Poiseuille
  on 1232 Gmsh triangles); ``"auto"`` (default) uses it on orthogonal meshes,
  where it is second order and where all earlier verification was done, and
  the tangential form otherwise.
- Pressure and gravity are treated together, face by face ("balanced
  force"): the face force ``R_f = [-(p_N - p_P) + rho_f g.(x_N - x_P)] / d``
  is reconstructed to the cells by a balanced Gauss-Green sum,
  ``V_P f_P = sum_f A n [a-share of d R_f + fbar_f.(x_f - x_I)]``, with ``x_I``
  where the centre line crosses the face and ``fbar`` the interpolated
  least-squares face force (walls: the cell's own least-squares force
  extrapolated). It is exact for a uniform force on any mesh, zero for a
  fluid at rest however sharp its density jump, and conservative: an
  oscillating pressure exerts no net force. ``rho_f`` (``face_density``):
  for the level set's blended density, the mean along the centre line of
  the level set's profile, so that a level layering is the difference of
  one potential and a pressure balances it to round-off; otherwise
  weighted by where the centre line crosses the face (exact for a jump at
  the face). (A purely least-squares
  reconstruction, exact and balanced too, is not conservative; on triangles
  the pressure oscillations that carry the Rhie-Chow flux then biased plane
  Poiseuille flow by 2-3 % at every resolution.) On orthogonal uniform meshes
  the two coincide.
- Pressure-velocity coupling, ``pressure_stabilisation``:
  ``"rhie_chow"`` (default) momentum interpolation in the "H/a" form,
  ``F_f = A [u_f.n + tau_f R_f - (tau f)_f.d_hat + transient part]``, with
  ``tau`` the inverse momentum diagonal per volume (~ h^2 / (4 eta)) and
  ``(.)_f`` the linear interpolation to ``x_I`` plus the skewness correction
  ``(x_f - x_I).t du/dt``; the correction vanishes for a linear pressure.
  ``"brezzi_pitkaranta"``: ``F_f = A [u_f.n + tau_f R_f]``, a pressure
  Laplacian, lower order but a smaller stencil. Either way the continuity
  equation is ``sum_f F_f = 0`` with exactly these fluxes, all implicit, so
  the fluxes handed to the transport equations (``face_velocity . n A = F_f``)
  are divergence-free to solver precision.
- Inertia (optional): non-conservative ``rho_f F_f (u_f - u_P)``, central or
  upwind, Newton- (default) or Picard-linearised about the last sweep.
- Axisymmetric: hoop stress ``-2 eta u_r / r^2`` as an implicit source; the
  shear rate includes the hoop strain u_r / r.
- Linear solver: rows equilibrated, unknowns ordered once per mesh by
  geometric nested dissection (:func:`nested_dissection`) on a sparsity
  pattern fixed per mesh (:class:`SystemPattern`), factorised by the run's
  direct solver (:mod:`fipyseg.solvers`: PARDISO where it is installed,
  SuperLU with diagonal pivoting, or PETSc; ``linear_solver``,
  ``lu_ordering``); the factors are kept and precondition
  GMRES on the next sweeps' matrices until it needs too many iterations
  (``lu_reuse``, ``linear_tolerance``). See ``docs/flow_formulations.md`` for
  the measurements.

Why not FiPy terms joined with ``&``: FiPy's ``ConvectionTerm`` as the
pressure gradient takes the wall-face pressure equal to the cell value (a
first-order error in the normal gradient that breaks hydrostatic balance at
every wall), and the balanced body force, the Rhie-Chow flux and the implicit
transpose term are face operators with wider stencils that FiPy's terms do
not offer. The operators are assembled from FiPy's mesh data instead.

Boundary conditions are objects over a set of exterior faces, given to the
constructor (:class:`VelocityBC`, :class:`SlipBC`, :class:`PressureBC`).
Faces not covered get the defaults of their boundary name: ``wall`` a Navier
slip wall with ``slip_length`` (0 = no slip; free slip where there is air, see
``air_wall``), ``top`` atmospheric pressure p = 0, ``outlet`` a plug outflow
set by ``outlet_mode``, ``axis`` symmetry. A pressure face is an
outflow/inflow face: p imposed, du/dn = 0.

Walls in two phases (MODEL.md section 4), ``air_wall = "free_slip"`` with a
``phi`` field: the tangential wall conductance of a Navier wall,
``eta A / (lambda + d_n)`` (``d_n`` the normal distance of the wall cell's
centre), is multiplied by ``phi`` of the wall cell (clipped to [0, 1], read
from the last sweep): free slip in air, the granular slip length in
granular material, and a smooth blend across the interface, where the
effective slip length is ``(lambda + d_n) / phi - d_n``.

Outlet (``outlet_mode``): ``"velocity"`` imposes ``outlet_velocity``;
``"flow_rate"`` imposes a volumetric rate ``outlet_flow_rate`` (m^3/s),
exactly through the outlet of an axisymmetric mesh (area ``2 pi int r dr``)
and, on a planar mesh, as the velocity ``Q / (pi (W/2)^2)`` of the real
cylindrical outlet of diameter W = the planar outlet width; ``"beverloo"``
takes Q from :func:`beverloo_flow_rate` (mixture diameter and bulk density
from ``context["mixture"]`` or the parameters); ``"closed"`` makes the outlet
a no-slip wall. :meth:`NavierStokes.outlet_discharge` reports what is imposed.

Known limits: a *sharp* density step across a tilted interface drives
spurious air currents (the discrete pressure cannot be continuous there): use
the smooth profile of the level set (a tanh over about one cell removes it).
Near the axis the r-weighted face fluxes are first order (O(h/r) truncation
in the first cells), as for any finite-volume axisymmetric scheme.

Layout of the package (one job a module): :mod:`~fipyseg.physics.flow.boundary`
(boundary conditions, the boundary faces and the outlet),
:mod:`~fipyseg.physics.flow.operators` (the mesh geometry and the mesh
operators, incl. the least-squares and balanced Gauss-Green
reconstructions), :mod:`~fipyseg.physics.flow.gradients` (cell gradients,
vertex velocities and tangential face derivatives),
:mod:`~fipyseg.physics.flow.viscous` (the viscous tractions),
:mod:`~fipyseg.physics.flow.outlet` (the outlet laws),
:mod:`~fipyseg.physics.flow.assembly` (the other named operators of the
coupled system and their sum), :mod:`~fipyseg.physics.flow.ordering` (unknown ordering and the
matrix pattern), :mod:`~fipyseg.physics.flow.solver` (the LU / GMRES solve
policy), :mod:`~fipyseg.physics.flow.navier_stokes` (the submodel). The lid-driven
cavity, a verification case of it, is :mod:`fipyseg.cases.cavity`.
"""

from .boundary import BoundaryCondition, FaceSelector, PressureBC, SlipBC, VelocityBC
from .navier_stokes import NavierStokes
from .ordering import SystemPattern, coupling_graph, nested_dissection
from .outlet import BEVERLOO_C, BEVERLOO_K, OutletDischarge, OutletLaw, beverloo_flow_rate

__all__ = [
    "BEVERLOO_C",
    "BEVERLOO_K",
    "BoundaryCondition",
    "FaceSelector",
    "NavierStokes",
    "OutletDischarge",
    "OutletLaw",
    "PressureBC",
    "SlipBC",
    "SystemPattern",
    "VelocityBC",
    "beverloo_flow_rate",
    "coupling_graph",
    "nested_dissection",
]
