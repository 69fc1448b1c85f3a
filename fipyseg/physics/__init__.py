"""Physics submodels and the closures they use.

Importing this package registers every built-in submodel, percolation
model, K law and diffusion model.
"""

from .domain import FixedDomain
from .energy import GranularEnergy
from .flow import NavierStokes, PressureBC, SlipBC, VelocityBC
from .klaws import ConstantKLaw, InverseKLaw, InverseSquareKLaw, KLaw, LinearKLaw
from .level_set import ConservativeLevelSet
from .mixture import Mixture
from .percolation import (
    ChristakisPercolation,
    CombinedPercolation,
    ConstantDiffusion,
    DiffusionModel,
    FanDiffusion,
    FanPercolation,
    HajraPercolation,
    NoDiffusion,
    PercolationModel,
)
from .prescribed_flow import PrescribedFlow
from .rheology import ArtoniRheology, ConstantViscosity, MuIRheology, Rheology
from .species import FinesTransport

__all__ = [
    "ArtoniRheology",
    "ChristakisPercolation",
    "ConservativeLevelSet",
    "CombinedPercolation",
    "ConstantDiffusion",
    "ConstantKLaw",
    "ConstantViscosity",
    "DiffusionModel",
    "FanDiffusion",
    "FanPercolation",
    "FinesTransport",
    "FixedDomain",
    "GranularEnergy",
    "HajraPercolation",
    "InverseKLaw",
    "InverseSquareKLaw",
    "KLaw",
    "LinearKLaw",
    "Mixture",
    "MuIRheology",
    "NavierStokes",
    "NoDiffusion",
    "PercolationModel",
    "PrescribedFlow",
    "PressureBC",
    "Rheology",
    "SlipBC",
    "VelocityBC",
]
