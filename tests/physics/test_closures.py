"""K laws, percolation and diffusion closures: values, floors, registries."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fipyseg.errors import SceneError
from fipyseg.physics import (
    CombinedPercolation,
    ConstantKLaw,
    DiffusionModel,
    FanDiffusion,
    FanPercolation,
    HajraPercolation,
    InverseKLaw,
    InverseSquareKLaw,
    KLaw,
    LinearKLaw,
    Mixture,
    PercolationModel,
)
from fipyseg.physics.klaws import paper_constant_k

MIX = Mixture(d_fine=0.521e-3, d_coarse=2.24e-3, omega0=0.2)


@pytest.mark.parametrize(("omega0", "k"), [(0.05, -5.1), (0.2, -3.9), (0.5, -1.55)])
def test_paper_correlation_matches_quoted_values(omega0, k):
    # MODEL.md §3: K = 2.4 - 7.9 (1 - omega0) -> -5.1, -3.9, -1.55 (rounded in the paper)
    assert paper_constant_k(omega0) == pytest.approx(k, abs=0.03)
    assert ConstantKLaw(omega0=omega0)(np.array([0.3]))[0] == pytest.approx(paper_constant_k(omega0))


def test_linear_law_clips_positive_k_by_default():
    law = LinearKLaw(omega0=0.2, k_t=2.4, k_s=-7.9)
    w = np.array([0.0, 0.5, 0.69, 0.71, 1.0])
    k = law(w)
    assert np.all(k <= 0.0)
    assert k[1] == pytest.approx(2.4 - 7.9 * 0.5)
    assert k[3] == 0.0  # sign change above omega ~ 0.696
    unclipped = LinearKLaw(omega0=0.2, k_t=2.4, k_s=-7.9, clip_positive=False)(w)
    assert unclipped[-1] == pytest.approx(2.4)


@pytest.mark.parametrize("law", [InverseKLaw, InverseSquareKLaw])
def test_singular_laws_are_floored(law):
    k = law(omega0=0.2, omega_min=1e-3)
    at_zero = k(np.array([0.0, 1e-12, 1e-3]))
    assert np.all(np.isfinite(at_zero))
    assert at_zero[0] == at_zero[1] == at_zero[2]


def test_default_inverse_laws_pass_through_the_correlation_at_the_ends():
    for law in (InverseKLaw(omega0=0.2), InverseSquareKLaw(omega0=0.2)):
        assert law(np.array([0.05, 0.5])) == pytest.approx([paper_constant_k(0.05), paper_constant_k(0.5)], abs=2e-3)


def test_combined_rate_is_paper_eq_8():
    perc = CombinedPercolation(mixture=MIX, k_law=ConstantKLaw(omega0=0.2, value=-3.9))
    q = perc.rate(np.array([0.2]), np.array([10.0]))[0]
    # w_s = -K d_c (1 - omega)(1 - d_f/d_c)|gamma_dot| = q (1 - omega)
    assert q == pytest.approx(3.9 * 2.24e-3 * (1 - 0.521 / 2.24) * 10.0, rel=1e-12)
    assert perc.rate(np.array([0.2]), np.array([0.0]))[0] == 0.0  # no percolation without shear


def test_fan_and_hajra_rates():
    fan = FanPercolation(mixture=MIX, c_s=0.26)
    assert fan.rate(np.array([0.4]), np.array([2.0]))[0] == pytest.approx(
        0.26 * 0.521e-3 * math.log(2.24 / 0.521) * 2.0
    )
    hajra = HajraPercolation(mixture=MIX, k_h=5.0)
    assert hajra.rate(np.array([0.4]), np.array([0.0]))[0] == pytest.approx(5.0 * (2.24e-3 - 0.521e-3))


def test_fan_diffusion():
    d = FanDiffusion(mixture=MIX, c_d=0.042).coefficient(np.array([10.0]))[0]
    assert d == pytest.approx(0.042 * 10.0 * MIX.mean_diameter() ** 2)


def test_registries_list_the_builtin_models():
    assert set(PercolationModel.registered()) >= {"combined", "fan", "hajra", "christakis"}
    assert set(KLaw.registered()) >= {"constant", "linear", "inverse", "inverse_square"}
    assert set(DiffusionModel.registered()) >= {"none", "constant", "fan"}


def test_user_extension_by_subclassing_registers_by_name():
    class HalfKLaw(KLaw, name="test_half"):
        def raw(self, omega):
            return -0.5 + 0 * omega

    try:
        assert KLaw.lookup("test_half") is HalfKLaw
        assert HalfKLaw(omega0=0.2)(np.array([0.3]))[0] == -0.5
    finally:
        KLaw._registry.pop("test_half")


def test_unknown_names_and_parameters_are_scene_errors():
    with pytest.raises(SceneError, match="unknown K law 'nope'.*allowed: constant"):
        KLaw.lookup("nope", "segregation.k_law")
    with pytest.raises(SceneError, match=r"segregation.k_law_params.k_x: unknown parameter"):
        LinearKLaw.resolve_params({"k_x": 1.0}, "segregation.k_law_params")
    with pytest.raises(SceneError, match=r"omega_min: must be in \(0, 0.5\]"):
        LinearKLaw.resolve_params({"omega_min": 0.0}, "omega_min")


def test_the_rate_slope_is_the_derivative_of_q_and_exactly_zero_where_q_does_not_depend_on_omega():
    from fipyseg.physics.klaws import KLaw
    from fipyseg.physics.mixture import Mixture
    from fipyseg.physics.percolation import PercolationModel

    mixture = Mixture(0.521e-3, 2.24e-3, 0.2, 1450.0)
    omega = np.linspace(0.05, 0.95, 19)
    shear = np.linspace(0.5, 30.0, 19)
    for name in ("combined", "fan", "hajra", "christakis"):
        cls = PercolationModel.lookup(name)
        k_law = KLaw.lookup("linear")(omega0=0.2) if cls.uses_k_law else None
        model = cls(mixture=mixture, k_law=k_law)
        slope = model.rate_slope(omega, shear)
        fd = PercolationModel.rate_slope(model, omega, shear)  # the base's central differences
        assert slope.shape == omega.shape, name
        assert np.allclose(slope, fd, rtol=1e-6, atol=1e-12), name
        h = 1e-4  # a wider difference: the derivative, not only the base's formula
        wide = (model.rate(omega + h, shear) - model.rate(omega - h, shear)) / (2 * h)
        assert np.allclose(slope, wide, rtol=1e-4, atol=1e-12), name
        if name in ("fan", "hajra", "christakis"):
            assert np.all(slope == 0.0), name
