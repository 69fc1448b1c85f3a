"""Outlet sampling, the flow-regime measure and the NRMSE (fipyseg.discharge and its observers), MODEL.md §5."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from fipyseg.discharge import (
    bin_descent_speed,
    cut_samples,
    nrmse,
    read_curve,
    sample_differences,
    sample_midpoints,
    stagnant_fraction,
    steady_stage,
    summary_of_samples,
    wall_fines_ratio,
)
from fipyseg.observers import FlowRegimeObserver


def test_uniform_outflow_gives_equal_samples_at_omega0():
    solids = np.linspace(0.0, 1.0, 101)
    fines = 0.2 * solids
    rows = cut_samples(solids, fines, sample_volume=0.1, omega0=0.2, initial_solids=1.0)
    assert len(rows) == 10
    assert [r[0] for r in rows] == list(range(1, 11))
    np.testing.assert_allclose([r[1] for r in rows], np.linspace(0.1, 1.0, 10), atol=1e-12)
    np.testing.assert_allclose([r[2] for r in rows], 0.2, atol=1e-12)
    np.testing.assert_allclose([r[3] for r in rows], 1.0, atol=1e-12)


def test_samples_follow_a_changing_composition_and_conserve_fines():
    # fines fraction of the outflow rises linearly from 0.1 to 0.3 with the solids discharged s
    s = np.linspace(0.0, 2.0, 2001)
    fines = 0.1 * s + 0.05 * s**2  # d(fines)/ds = 0.1 + 0.1 s
    rows = cut_samples(s, fines, sample_volume=0.25, omega0=0.2, initial_solids=2.0)
    assert len(rows) == 8
    mids = np.array([0.125 + 0.25 * k for k in range(8)])
    np.testing.assert_allclose([r[2] for r in rows], 0.1 + 0.1 * mids, rtol=1e-6)
    # the samples hold all the fines that left
    total = sum(r[2] * 0.25 for r in rows)
    assert total == pytest.approx(fines[-1], rel=1e-9)


def test_partial_last_sample_kept_only_above_half():
    s = np.array([0.0, 1.0, 2.0, 2.4])
    f = 0.2 * s
    assert len(cut_samples(s, f, 1.0, 0.2, 2.4)) == 2  # 0.4 of a sample dropped
    s2 = np.array([0.0, 1.0, 2.0, 2.6])
    rows = cut_samples(s2, 0.2 * s2, 1.0, 0.2, 2.6)
    assert len(rows) == 3 and rows[-1][1] == pytest.approx(1.0)
    # no outflow: no samples
    assert cut_samples(np.zeros(5), np.zeros(5), 1.0, 0.2, 1.0) == []


def test_steps_without_outflow_are_harmless():
    s = np.array([0.0, 0.0, 0.5, 0.5, 1.0])
    f = np.array([0.0, 0.0, 0.1, 0.1, 0.2])
    rows = cut_samples(s, f, 0.5, 0.2, 1.0)
    np.testing.assert_allclose([r[3] for r in rows], [1.0, 1.0])


def test_stagnant_fraction_weights_by_phi_and_volume():
    speed = np.array([0.0, 0.5, 0.001, 1.0])
    phi = np.array([1.0, 1.0, 0.5, 0.0])  # the last cell is air: it does not count
    vol = np.array([1.0, 2.0, 2.0, 5.0])
    # slow: cells 0 (1 x 1) and 2 (0.5 x 2) of a granular volume 1 + 2 + 1 = 4
    assert stagnant_fraction(speed, phi, vol, reference_speed=1.0) == pytest.approx(0.5)
    assert stagnant_fraction(speed, np.zeros(4), vol, 1.0) == 0.0


def test_bin_relative_stagnant_share_does_not_count_a_slow_plug_as_stagnant():
    # the short funnel-flow silo's outlet: 12.5 mm in a 152 mm bin, at 0.179 m/s
    u, d0, d = 0.179, 0.0125, 0.152
    assert bin_descent_speed(u, d0, d, axisymmetric=False) == pytest.approx(u * d0 / d)
    assert bin_descent_speed(u, d0, d, axisymmetric=True) == pytest.approx(u * (d0 / d) ** 2)
    v_bin = bin_descent_speed(u, d0, d, axisymmetric=True)  # 0.68 % of the outlet speed
    # a whole cylinder bin descending as a plug at its mean speed, two cells at rest
    speed = np.r_[np.full(8, v_bin), 0.0, 0.0]
    phi, vol = np.ones(10), np.ones(10)

    class Sampler:
        fraction_discharged = 0.0

    sampler = Sampler()
    obs = FlowRegimeObserver(sampler, lambda: (speed, phi, vol), u, 0.25, lambda: v_bin)
    obs.on_step(SimpleNamespace(t=0.5))
    assert obs.value is None and obs.value_bin is None  # not yet 25 % discharged
    sampler.fraction_discharged = 0.25
    obs.on_step(SimpleNamespace(t=1.0))
    assert obs.value == pytest.approx(1.0)  # slower than 1 % of the outlet speed: all of it
    assert obs.value_bin == pytest.approx(0.2) and obs.time == 1.0  # slower than 10 % of v_bin: the resting two
    assert obs.state() == {"value": obs.value, "time": 1.0, "value_bin": obs.value_bin}
    # a planar slot of the same widths descends at 8.2 % of the outlet speed: both measures see the plug move
    v_slot = bin_descent_speed(u, d0, d, axisymmetric=False)
    speed[:8] = v_slot
    assert stagnant_fraction(speed, phi, vol, u) == pytest.approx(0.2)
    assert stagnant_fraction(speed, phi, vol, v_slot, 0.1) == pytest.approx(0.2)


def test_nrmse_definition():
    x = np.linspace(0.05, 0.95, 10)
    ref = 1.0 + 0.2 * np.sin(3 * x)
    assert nrmse(x, ref, x, ref) == pytest.approx(0.0, abs=1e-12)
    shifted = ref + 0.1
    assert nrmse(x, shifted, x, ref) == pytest.approx(10.0 / ref.mean(), rel=1e-9)
    # the simulation is interpolated at the reference abscissae
    fine = np.linspace(0.0, 1.0, 1001)
    assert nrmse(fine, 2.0 * fine, x, 2.0 * x) == pytest.approx(0.0, abs=1e-9)


def test_sample_midpoints():
    rows = [(1, 0.25, 0.2, 1.0), (2, 0.5, 0.3, 1.5)]
    mid, norm = sample_midpoints(rows)
    np.testing.assert_allclose(mid, [0.125, 0.375])
    np.testing.assert_allclose(norm, [1.0, 1.5])


def test_sample_differences_compare_the_samples_both_curves_hold():
    d = sample_differences([1.4, 1.0, 0.5], [1.0, 1.2, 0.8, 2.0], head=2)
    assert d["compared"] == 3
    assert d["max"] == pytest.approx(0.4) and d["mean"] == pytest.approx(0.3)
    assert d["max_head"] == pytest.approx(0.4)
    assert sample_differences([1.0, 1.5], [1.1, 1.0], head=1)["max_head"] == pytest.approx(0.1)
    assert sample_differences([1.0], [1.0])["max_head"] is None  # no head asked
    assert sample_differences([], [1.0]) == {"compared": 0, "max": None, "mean": None, "max_head": None}


def test_read_curve_accepts_both_abscissa_names(tmp_path):
    a = tmp_path / "a.csv"
    a.write_text("sample,mass_discharged,fines_fraction,normalized_fines\n1,0.5,0.2,1.0\n2,0.75,0.2,1.0\n3,1.0,0.3,1.5\n")
    x, y = read_curve(a)
    np.testing.assert_allclose(x, [0.5, 0.75, 1.0])
    b = tmp_path / "b.csv"
    b.write_text("sample,mass_discharged_mid,fines_fraction,normalized_fines\n1,0.25,0.2,1.0\n2,0.5,0.2,1\n3,0.75,0.3,1.5\n")
    np.testing.assert_allclose(read_curve(b)[0], [0.25, 0.5, 0.75])
    bad = tmp_path / "bad.csv"
    bad.write_text("x,y\n1,2\n")
    with pytest.raises(ValueError, match="mass_discharged"):
        read_curve(bad)
    text = tmp_path / "text.csv"
    text.write_text("mass_discharged,normalized_fines\n0.1,abc\n0.2,1\n0.3,1\n")
    with pytest.raises(ValueError, match="line 2"):
        read_curve(text)


def test_discharge_stop_on_fraction_and_on_a_stalled_outflow():
    from types import SimpleNamespace

    from fipyseg.observers import DischargeStop, OutletSampler

    record = {"solids": 0.0}
    sampler = OutletSampler(lambda: record["solids"], lambda: 0.0, lambda: 1.0, 0.2)
    stop = DischargeStop(sampler, fraction=0.95, stall=0.05, window=0.2, min_fraction=0.5)
    run = SimpleNamespace(t=0.0, stop_reason=None)
    run.request_stop = lambda why: setattr(run, "stop_reason", why)
    sampler.initial = 1.0
    # steady outflow of 0.1 per second up to 0.86, then nothing
    for k in range(1, 200):
        run.t = 0.1 * k
        record["solids"] = min(0.01 * k, 0.86)
        sampler.on_step(run)
        stop.on_step(run)
        if run.stop_reason:
            break
    assert "stalled at 86.0%" in run.stop_reason
    # stops once the last 20 % of the time (t > 0.8 t) holds less than 5 % of the mean rate
    assert 10.7 < run.t < 11.0
    run2 = SimpleNamespace(t=0.0, stop_reason=None)
    run2.request_stop = lambda why: setattr(run2, "stop_reason", why)
    s2 = OutletSampler(lambda: run2.t, lambda: 0.0, lambda: 1.0, 0.2)
    s2.initial = 1.0
    st2 = DischargeStop(s2, fraction=0.95)
    while not run2.stop_reason:
        run2.t += 0.01
        s2.on_step(run2)
        st2.on_step(run2)
    assert run2.stop_reason == "95% of the solids discharged" and run2.t == pytest.approx(0.95, abs=0.011)


def _rows(values):
    n = len(values)
    return [(k + 1, (k + 1) / n, 0.2 * v, v) for k, v in enumerate(values)]


def test_steady_stage_is_the_longest_run_within_the_band():
    # 10 samples of 0.1: transient, steady from 20 % to 80 %, transient
    rows = _rows([1.4, 1.2, 1.1, 0.9, 1.0, 1.05, 0.95, 1.14, 0.7, 1.6])
    assert steady_stage(rows) == pytest.approx((0.2, 0.8))
    # a longer run later wins over a short one first; ties go to the first
    assert steady_stage(_rows([1.0, 1.3, 1.0, 1.0, 1.3])) == pytest.approx((0.4, 0.8))
    assert steady_stage(_rows([1.0, 1.3, 1.0])) == pytest.approx((0.0, 1.0 / 3.0))
    # the band is inclusive, and its width is a parameter
    assert steady_stage(_rows([1.15, 0.85])) == pytest.approx((0.0, 1.0))
    assert steady_stage(_rows([1.3, 1.3])) is None
    assert steady_stage(_rows([1.3, 1.3]), band=0.3) == pytest.approx((0.0, 1.0))
    summary = summary_of_samples(rows)
    assert summary["steady_stage_start"] == pytest.approx(0.2) and summary["steady_stage_end"] == pytest.approx(0.8)
    assert summary["steady_stage_band"] == 0.15


def test_wall_fines_ratio_compares_the_wall_cells_with_the_granular_region():
    omega = np.array([0.4, 0.4, 0.1, 0.1, 0.9])
    phi = np.array([1.0, 1.0, 1.0, 1.0, 0.2])  # the last cell is air: left out
    volume = np.array([1.0, 1.0, 1.0, 1.0, 1.0])
    wall = np.array([True, True, False, False, True])
    # walls 0.4 against the granular mean 0.25
    assert wall_fines_ratio(omega, phi, volume, wall) == pytest.approx(1.6)
    assert wall_fines_ratio(omega, phi, volume, np.zeros(5, bool)) is None
    assert wall_fines_ratio(np.full(5, 0.2), phi, volume, wall) == pytest.approx(1.0)
