"""Outlet laws (fipyseg.physics.flow.outlet): one registry; the flow's plug and the discharge time use the same law."""

from __future__ import annotations

import math

import pytest

from fipyseg.errors import SceneError
from fipyseg.geometry import make_mesh, preset_geometry
from fipyseg.physics.flow import OutletLaw, beverloo_flow_rate
from fipyseg.physics.mixture import Mixture
from fipyseg.scene import load_scene
from fipyseg.silo import discharge_time_estimate

from .test_flow import build

SCENE = "short-funnel-r4.3-w0.20"


@pytest.fixture(scope="module")
def silo(tmp_path_factory):
    return make_mesh(preset_geometry("short-funnel", "coarse"), tmp_path_factory.mktemp("outlet") / "funnel")


def test_the_built_in_laws_are_registered_and_a_wrong_name_lists_them():
    assert set(OutletLaw.registered()) >= {"velocity", "flow_rate", "beverloo", "closed"}
    with pytest.raises(SceneError, match=r"^flow\.outlet_mode: must be one of 'velocity', .*got 'plug'"):
        load_scene(SCENE, ["flow.outlet_mode=plug"], "coarse")


def test_each_law_sets_the_plug_of_the_mesh_outlet(silo):
    mixture = Mixture(0.521e-3, 2.24e-3, 0.2, 1450.0)
    width = silo.geometry.outlet_width
    area = math.pi * (width / 2.0) ** 2
    context = {"mixture": mixture}
    v = build(silo, context=context, outlet_mode="velocity", outlet_velocity=0.03).outlet_discharge()
    assert v.velocity == 0.03 and v.flow_rate == pytest.approx(0.03 * area, rel=1e-14)
    q = build(silo, context=context, outlet_mode="flow_rate", outlet_flow_rate=2e-5).outlet_discharge()
    assert q.flow_rate == 2e-5 and q.velocity == pytest.approx(2e-5 / area, rel=1e-14)
    b = build(silo, context=context, outlet_mode="beverloo").outlet_discharge()
    expected = beverloo_flow_rate(width, mixture.mean_diameter(), 1450.0) / 1450.0
    assert b.flow_rate == pytest.approx(expected, rel=1e-14) and b.mass_rate == pytest.approx(1450.0 * expected)
    closed = build(silo, context=context, outlet_mode="closed").outlet_discharge()
    assert closed.velocity == 0.0 and closed.flow_rate == 0.0


def test_a_plugin_law_drives_both_the_flow_and_the_discharge_time(silo):
    class HalfBeverloo(OutletLaw, name="half_beverloo_test"):
        def flow_rate(self, diameter, area, params, mixture):
            return 0.5 * OutletLaw.lookup("beverloo")().flow_rate(diameter, area, params, mixture)

    try:
        base = load_scene(SCENE, ["flow.outlet_mode=beverloo"], "coarse")
        half = load_scene(SCENE, ["flow.outlet_mode=half_beverloo_test"], "coarse")
        assert discharge_time_estimate(half) == pytest.approx(2.0 * discharge_time_estimate(base), rel=1e-14)
        context = {"mixture": half.mixture}
        flow = {k: v for k, v in half.data["flow"].items() if k not in ("model", "gravity")}
        plug = build(silo, context=context, **flow).outlet_discharge()
        full = build(silo, context=context, **{**flow, "outlet_mode": "beverloo"}).outlet_discharge()
        assert plug.mode == "half_beverloo_test" and plug.velocity == pytest.approx(0.5 * full.velocity, rel=1e-14)
    finally:
        OutletLaw._registry.pop("half_beverloo_test")


def test_a_closed_outlet_has_no_discharge_time():
    scene = load_scene(SCENE, ["flow.outlet_mode=closed", "time.t_end=1.0"], "coarse")
    with pytest.raises(SceneError, match=r"^time\.t_end: cannot be 'auto' with a closed outlet"):
        discharge_time_estimate(scene)
