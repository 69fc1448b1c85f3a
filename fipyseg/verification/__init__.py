"""Exact solutions used to verify the submodels (MODEL.md §7)."""

from .gray_thornton import (
    gray_thornton_fronts,
    gray_thornton_profile,
    logistic_profile,
    logistic_z0,
)
from .radial_lead import RadialLeadCurve, percolation_length, radial_lead_for_scene, radial_lead_outlet_curve
from .reference import ghia_re100_u_centerline, two_layer_poiseuille

__all__ = [
    "RadialLeadCurve",
    "ghia_re100_u_centerline",
    "gray_thornton_fronts",
    "gray_thornton_profile",
    "logistic_profile",
    "logistic_z0",
    "percolation_length",
    "radial_lead_for_scene",
    "radial_lead_outlet_curve",
    "two_layer_poiseuille",
]
