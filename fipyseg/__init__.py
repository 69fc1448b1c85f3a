"""fipyseg: segregation of binary granular mixtures during silo discharge, on FiPy.

The pieces, in the direction data flows:

- :mod:`fipyseg.geometry`: parametric silos and verification domains, gmsh
  meshes, boundaries identified from the geometry;
- :mod:`fipyseg.scene`: TOML scenes, validated; presets;
- :mod:`fipyseg.core`: registries, the field contract, submodels, the
  SweepManager and observers;
- :mod:`fipyseg.physics`: the submodels (fines transport with percolation,
  prescribed flows, fixed domain, Navier-Stokes) and their closures;
- :mod:`fipyseg.solvers`: the linear solvers every equation solves through;
- :mod:`fipyseg.runner` and :mod:`fipyseg.cli`: runs, results, checkpoints.

The extension API (``from fipyseg import KLaw, PercolationModel,
DiffusionModel, Rheology, Submodel, FlowModel, OutletLaw, Case, Param,
Observer``): subclass a role's class with a ``name`` and a scene picks it by
that name; from the command line, ``--plugin FILE.py`` loads such classes
(:mod:`fipyseg.plugins`). A direct linear solver is a
:class:`~fipyseg.solvers.DirectSolver` given to ``register_backend``.
"""

from importlib import metadata

try:
    __version__ = metadata.version("fipyseg")
except metadata.PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.1.0"

#: the public extension API: name -> the module that defines it (imported on first use, so that
#: ``import fipyseg`` stays cheap)
_EXTENSION_API = {
    "Param": "fipyseg.core.registry",
    "Submodel": "fipyseg.core.submodel",
    "DomainModel": "fipyseg.core.submodel",
    "FlowModel": "fipyseg.core.submodel",
    "EnergyModel": "fipyseg.core.submodel",
    "TransportModel": "fipyseg.core.submodel",
    "Observer": "fipyseg.core.observers",
    "Case": "fipyseg.cases.base",
    "KLaw": "fipyseg.physics.klaws",
    "PercolationModel": "fipyseg.physics.percolation",
    "DiffusionModel": "fipyseg.physics.percolation",
    "Rheology": "fipyseg.physics.rheology",
    "OutletLaw": "fipyseg.physics.flow.outlet",
    "DirectSolver": "fipyseg.solvers.base",
    "register_backend": "fipyseg.solvers.base",
    "load_plugin": "fipyseg.plugins",
}

__all__ = ["__version__", *_EXTENSION_API]


def __getattr__(name: str) -> object:
    """The classes of the extension API, from their modules (``from fipyseg import KLaw``)."""
    if name in _EXTENSION_API:
        import importlib

        return getattr(importlib.import_module(_EXTENSION_API[name]), name)
    raise AttributeError(f"module 'fipyseg' has no attribute {name!r}")
