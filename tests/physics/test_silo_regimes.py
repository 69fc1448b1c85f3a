"""The silo flow regimes with the one calibrated closure (MODEL.md §2, §5; issue: flow solver).

The short funnel-flow silo must develop funnel flow and the short mass-flow
silo mass flow with the same parameters (``fipyseg.silo.FLOW_CLOSURE``): at 25 %
of the mass discharged, the stagnant share of the granular region (speed
below 1 % of the mean outlet speed) is above 0.15 in funnel flow and below
0.05 in mass flow. Coarse planar meshes, moving free surface, no fines
(the regime does not depend on them in the one-way coupling).
"""

from __future__ import annotations

import numpy as np
import pytest

from fipyseg.core.sweep import SweepManager, TimeControl
from fipyseg.geometry import make_mesh, preset_info
from fipyseg.observers import DischargeStop, FlowRegimeObserver, OutletSampler
from fipyseg.physics import ArtoniRheology, ConservativeLevelSet, GranularEnergy, Mixture, NavierStokes
from fipyseg.silo import DISCHARGE_TIME, FLOW_CLOSURE, GLASS_BEADS, SHORT_FLOW_RATES

#: whole silo discharges: deselected by make test-fast
pytestmark = pytest.mark.slow

MIXTURE = Mixture(*GLASS_BEADS["4.3"], omega0=0.2, rho_bulk=1450.0)


def flow_run(
    tmp_path, preset: str, *, outlet: dict, stop_fraction: float, flow_every: int = DISCHARGE_TIME["flow_every"]
):
    """Flow, rheology, energy and free surface of a short silo, coarse planar mesh."""
    info = preset_info(preset, "coarse")
    silo = make_mesh(info.geometry, tmp_path / preset)
    closure = FLOW_CLOSURE
    flow = NavierStokes(**outlet, **closure["flow"])
    rheo_params = {k: v for k, v in closure["rheology"].items() if k != "model"}
    rheology = ArtoniRheology(**rheo_params)
    energy = GranularEnergy(rheology=rheology, **{k: v for k, v in closure["energy"].items() if k != "model"})
    surface = ConservativeLevelSet(fill_height=info.fill_height, granular_density=MIXTURE.rho_bulk, air_density=1.2)
    sampler = OutletSampler(
        lambda: surface.outflow, lambda: MIXTURE.omega0 * surface.outflow, lambda: surface.initial_volume, 0.2
    )

    def state():
        speed = np.sqrt((np.asarray(flow.velocity.value) ** 2).sum(axis=0))
        return speed, np.clip(np.asarray(surface.phi.value), 0.0, 1.0), np.asarray(silo.mesh.cellVolumes)

    regime = FlowRegimeObserver(sampler, state, lambda: flow.outlet_discharge().velocity, 0.25)
    tc = TimeControl(
        dt=1e-3,
        dt_min=1e-6,
        dt_max=DISCHARGE_TIME["dt_max"],
        cfl=DISCHARGE_TIME["cfl"],
        coupling="staged",
        flow_every=flow_every,
        flow_sweeps=DISCHARGE_TIME["flow_sweeps"],
    )
    observers = [sampler, regime, DischargeStop(sampler, stop_fraction)]
    run = SweepManager(silo, [flow, energy, rheology, surface], tc, observers, context={"mixture": MIXTURE})
    return run, flow, surface, sampler, regime


@pytest.mark.parametrize(
    ("preset", "regime_kind"),
    [("short-funnel", "funnel"), ("short-mass", "mass")],
)
def test_one_closure_gives_funnel_and_mass_flow(tmp_path, preset, regime_kind):
    # coarse, planar, one flow sweep every 5 steps, friction limit 0.5: the coarse mesh gives the smallest
    # stagnant zone in funnel flow, mass flow none (docs/theory.rst, Silo flow regimes)
    outlet = {"outlet_mode": "flow_rate", "outlet_flow_rate": SHORT_FLOW_RATES[regime_kind]}
    run, flow, surface, sampler, regime = flow_run(tmp_path, preset, outlet=outlet, stop_fraction=0.26)
    run.run(30.0)
    assert run.stop_reason is not None, "the silo did not reach 26 % discharged"
    assert regime.value is not None
    print(f"{preset}: stagnant share {regime.value:.3f} after {run.step} steps")
    if regime_kind == "funnel":
        assert regime.value > 0.15
    else:
        assert regime.value < 0.05
    # the free surface conserves the solids: in the silo + discharged = initial
    assert surface.conservation_error() < 1e-10
    # the imposed plug: the outlet flux is the feeder's rate
    assert flow.outlet_discharge().flow_rate == pytest.approx(SHORT_FLOW_RATES[regime_kind], rel=1e-12)


def test_closed_outlet_holds_the_material(tmp_path):
    # with the outlet closed the granular material creeps only, and what leaves is carried out through
    # the top by the air (after 1 s: docs/verification.rst, Coupled silo checks)
    run, flow, surface, sampler, _ = flow_run(
        tmp_path, "short-funnel", outlet={"outlet_mode": "closed"}, stop_fraction=2.0, flow_every=1
    )
    run.run(1.0)
    speed = np.sqrt((np.asarray(flow.velocity.value) ** 2).sum(axis=0))
    granular = np.asarray(surface.phi.value) > 0.5
    assert speed[granular].max() < 1e-4
    print(f"max granular speed {speed[granular].max():.3g} m/s, discharged {sampler.fraction_discharged:.3g}")
    assert sampler.fraction_discharged < 1e-6  # fluxes at solver precision through the closed outlet
