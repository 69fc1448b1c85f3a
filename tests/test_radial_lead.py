"""The ideal mass-flow outlet (fipyseg.verification.radial_lead): its closed forms and limits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

from fipyseg.physics.klaws import ConstantKLaw
from fipyseg.physics.mixture import Mixture
from fipyseg.physics.percolation import CombinedPercolation, FanPercolation, HajraPercolation
from fipyseg.scene import load_scene
from fipyseg.verification import percolation_length, radial_lead_for_scene, radial_lead_outlet_curve

# the short mass-flow silo (MODEL.md §6): 102 mm bin, 15 degrees, 25 mm outlet, 60 mm of fill above the cone
SILO = {"bin_width": 0.102, "hopper_half_angle": 15.0, "outlet_width": 0.025, "fill_height": 0.06}
MIXTURE = Mixture(d_fine=0.521e-3, d_coarse=2.24e-3, omega0=0.2)
K_PAPER = percolation_length(CombinedPercolation(mixture=MIXTURE, k_law=ConstantKLaw(omega0=0.2, value=-3.92)), 0.2)


@pytest.mark.parametrize("axisymmetric", [False, True], ids=["wedge", "cone"])
def test_no_percolation_no_segregation_and_the_fines_are_conserved(axisymmetric):
    flat = radial_lead_outlet_curve(k_length=0.0, axisymmetric=axisymmetric, **SILO)
    np.testing.assert_allclose(flat.normalized_fines, 1.0, atol=1e-12)
    assert flat.tail_fraction == 0.0
    # over the whole discharge every parcel's fines leave: the one sample holds omega0
    whole = radial_lead_outlet_curve(k_length=K_PAPER, axisymmetric=axisymmetric, sample_edges=[1.0], **SILO)
    assert whole.normalized_fines[0] == pytest.approx(1.0, abs=1e-12)
    # the fines lead: an excess first, none in the last parcels' tail
    curve = radial_lead_outlet_curve(k_length=K_PAPER, axisymmetric=axisymmetric, sample_edges=[0.05, 0.99], **SILO)
    assert curve.normalized_fines[0] > 1.1
    last = radial_lead_outlet_curve(
        k_length=K_PAPER, axisymmetric=axisymmetric, sample_edges=[1 - curve.tail_fraction, 1.0], **SILO
    )
    assert last.normalized_fines[1] == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize(("axisymmetric", "c"), [(False, 2.0), (True, 2.0 * math.sqrt(3.0))], ids=["wedge", "cone"])
def test_lead_is_the_integral_of_the_time_gained_and_the_first_fines_come_at_one_plus_b_over_r(axisymmetric, c):
    a = math.radians(SILO["hopper_half_angle"])
    r_out = 0.5 * SILO["outlet_width"] / math.sin(a)
    r_top = 0.5 * SILO["bin_width"] / math.sin(a)
    # speed C / r^n towards the apex; shear rate c u / r; per unit angle Q = C and the volume element r^n dr
    n = 2 if axisymmetric else 1

    def gained(r):  # Q (1/u - 1/(u + w)), w = k c u / r
        u = 1.0 / r**n
        return 1.0 / u - 1.0 / (u + K_PAPER * c * u / r)

    lead, _ = quad(gained, r_out, r_top, epsabs=1e-16, epsrel=1e-12)
    volume = (r_top ** (n + 1) - r_out ** (n + 1)) / (n + 1)
    if axisymmetric:
        volume += (0.5 * SILO["bin_width"]) ** 2 * SILO["fill_height"] / (2.0 * (1.0 - math.cos(a)))
    else:
        volume += SILO["bin_width"] * SILO["fill_height"] / (2.0 * a)
    curve = radial_lead_outlet_curve(k_length=K_PAPER, axisymmetric=axisymmetric, sample_edges=[1e-7], **SILO)
    assert curve.tail_fraction == pytest.approx(lead / volume, rel=1e-10)
    # at the first instant dV'/dV = 1 + b / r_out, b = c k
    assert curve.normalized_fines[0] == pytest.approx(1.0 + c * K_PAPER / r_out, rel=1e-5)


def test_the_excess_grows_with_k_and_the_cone_leads_more_than_the_wedge():
    weak = radial_lead_outlet_curve(k_length=0.5 * K_PAPER, **SILO)
    paper = radial_lead_outlet_curve(k_length=K_PAPER, **SILO)
    cone = radial_lead_outlet_curve(k_length=K_PAPER, axisymmetric=True, **SILO)
    assert np.all(paper.normalized_fines[:5] > weak.normalized_fines[:5])
    assert cone.normalized_fines[0] > paper.normalized_fines[0] and cone.tail_fraction > paper.tail_fraction
    # the paper's K in the short mass-flow silo: 1.17, 1.12, 1.10 ... and 4.9 % fines-free at the end
    np.testing.assert_allclose(paper.normalized_fines[:3], [1.169, 1.121, 1.100], atol=1e-3)
    assert paper.tail_fraction == pytest.approx(0.0487, abs=1e-4)
    assert paper.radial_samples == 10


def test_percolation_length_is_the_models_speed_per_unit_shear_rate():
    # -K d_c (1 - omega0)(1 - d_f/d_c) = 3.92 * 2.24 mm * 0.8 * 0.767 = 5.39 mm
    assert K_PAPER == pytest.approx(3.92 * 2.24e-3 * 0.8 * (1 - 0.521 / 2.24), rel=1e-12)
    fan = FanPercolation(mixture=MIXTURE)  # C_S d_f ln(d_c/d_f) (1 - omega0)
    assert percolation_length(fan, 0.2) == pytest.approx(0.26 * 0.521e-3 * math.log(2.24 / 0.521) * 0.8, rel=1e-12)
    with pytest.raises(ValueError, match="proportional to the shear rate"):
        percolation_length(HajraPercolation(mixture=MIXTURE), 0.2)  # no shear dependence


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="hopper_half_angle"):
        radial_lead_outlet_curve(k_length=K_PAPER, **{**SILO, "hopper_half_angle": 90.0})
    with pytest.raises(ValueError, match="outlet_width"):
        radial_lead_outlet_curve(k_length=K_PAPER, **{**SILO, "outlet_width": 0.2})
    with pytest.raises(ValueError, match="sample_edges"):
        radial_lead_outlet_curve(k_length=K_PAPER, sample_edges=[0.5, 0.4], **SILO)
    # a scene: the preset's own K and fill give the curve of the direct call
    scene = load_scene("short-mass-r4.3-w0.20", resolution="coarse")
    direct = radial_lead_outlet_curve(k_length=K_PAPER, **SILO)
    np.testing.assert_allclose(radial_lead_for_scene(scene).normalized_fines, direct.normalized_fines, rtol=1e-9)
    with pytest.raises(ValueError, match="proportional to the shear rate"):
        radial_lead_for_scene(load_scene("short-mass-r4.3-w0.20", ["segregation.percolation=hajra"], "coarse"))
    with pytest.raises(ValueError, match="below the top of the hopper"):
        radial_lead_for_scene(load_scene("short-mass-r4.3-w0.20", ["domain.fill_height=0.1"], "coarse"))
