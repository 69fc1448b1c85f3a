"""The submodel framework: registry, dependency order, SweepManager time control, observers."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from fipyseg.core.observers import Observer
from fipyseg.core.registry import Param
from fipyseg.core.submodel import Submodel
from fipyseg.core.sweep import SweepManager, TimeControl, dependency_order
from fipyseg.errors import SceneError, TimeStepError


class _Fake(Submodel):
    """A scalar ODE dx/dt = -x solved by implicit Euler with a fixed-point sweep."""

    nonlinear = True

    def __init__(self, name: str, requires=(), provides=(), lagged=(), fail_above_dt: float = 1e9, **kw):
        super().__init__(tolerance=1e-12, **kw)
        self.name = name
        self.requires, self.provides, self.lagged = tuple(requires), tuple(provides), tuple(lagged)
        self.fail_above_dt = fail_above_dt
        self.x = self.x_old = 1.0
        self.accepted: list[float] = []

    def setup(self, mesh, fields, context):
        self.mesh, self.fields = mesh, fields

    def begin_step(self, t, dt):
        self.x_old = self.x

    def sweep(self, dt):
        if dt > self.fail_above_dt:
            return float("nan")
        new = self.x_old / (1.0 + dt)
        change, self.x = abs(new - self.x), new
        return change

    def advance(self, dt):
        self.accepted.append(dt)

    def rollback(self):
        self.x = self.x_old

    def max_speed_per_size(self):
        return 1.0


def _manager(submodels, **tc):
    return SweepManager(SimpleNamespace(mesh=None), submodels, TimeControl(**tc))


def test_dependency_order_puts_providers_first_and_keeps_ties():
    a = _Fake("a", requires=("omega",), provides=("theta",))
    b = _Fake("b", provides=("omega",))
    c = _Fake("c", provides=("phi",))
    assert [s.name for s in dependency_order([a, b, c])] == ["b", "a", "c"]


def test_missing_provider_and_cycles_are_scene_errors():
    with pytest.raises(SceneError, match="'a' needs the field 'omega', which no listed submodel provides"):
        dependency_order([_Fake("a", requires=("omega",))])
    x = _Fake("x", requires=("theta",), provides=("omega",))
    y = _Fake("y", requires=("omega",), provides=("theta",))
    with pytest.raises(SceneError, match="dependency cycle"):
        dependency_order([x, y])
    x.lagged = ("theta",)  # read from the previous sweep: the loop is allowed
    assert [s.name for s in dependency_order([y, x])] == ["x", "y"]


def test_two_providers_of_one_field_are_rejected():
    with pytest.raises(SceneError, match="provided by both"):
        dependency_order([_Fake("a", provides=("phi",)), _Fake("b", provides=("phi",))])


def test_failing_step_is_rolled_back_and_halved():
    sm = _Fake("ode", fail_above_dt=0.1)
    mgr = _manager([sm], dt=0.4, cfl=100.0)
    mgr.run(1.0)
    assert mgr.stats.rejected_steps >= 2
    assert max(sm.accepted) <= 0.1
    assert mgr.t == pytest.approx(1.0)


def test_fixed_step_failure_raises_a_clear_error_after_closing_the_outputs():
    class Record(Observer):
        def __init__(self):
            self.outputs, self.finished = [], False

        def on_output(self, run):
            self.outputs.append(run.t)

        def on_finish(self, run):
            self.finished = True

    rec = Record()
    mgr = _manager([_Fake("ode", fail_above_dt=0.1)], dt=0.4, adaptive=False)
    mgr.observers.append(rec)
    with pytest.raises(TimeStepError, match="fixed dt = 0.4 s failed") as failed:
        mgr.run(1.0)
    assert mgr.failure is failed.value
    assert rec.outputs == [0.0, 0.0] and rec.finished  # the start, then the stop at the last accepted state


def test_cfl_limits_the_adaptive_step_and_outputs_are_hit_exactly():
    class Times(Observer):
        def __init__(self):
            self.out = []

        def on_output(self, run):
            self.out.append(run.t)

    obs = Times()
    sm = _Fake("ode")
    mgr = SweepManager(SimpleNamespace(mesh=None), [sm], TimeControl(dt=1.0, cfl=0.05), observers=[obs])
    mgr.run(1.0, output_times=[0.333, 0.5])
    assert max(sm.accepted) <= 0.05 + 1e-12
    assert obs.out[0] == 0.0 and obs.out[-1] == pytest.approx(1.0)
    assert any(abs(t - 0.333) < 1e-12 for t in obs.out) and any(abs(t - 0.5) < 1e-12 for t in obs.out)


def test_param_checks_types_and_ranges():
    p = Param(0.5, float, 0.0, 1.0, open_low=True)
    assert p.check("f", 1) == 1.0
    for bad in (0.0, 1.5, "x", True, float("nan")):
        with pytest.raises(SceneError, match=r"^f: must be"):
            p.check("f", bad)
    assert Param(3, int, 1, 9).check("n", 4.0) == 4
    with pytest.raises(SceneError, match="one of 'a', 'b'"):
        Param("a", str, choices=("a", "b")).check("s", "c")


def test_duplicate_registration_is_refused():
    class One(Submodel, name="test_dup"):
        pass

    try:
        with pytest.raises(ValueError, match="already registered"):

            class Two(Submodel, name="test_dup"):
                pass
    finally:
        Submodel._registry.pop("test_dup")


class _Counting(_Fake):
    """A _Fake that counts its sweeps and lives in a given coupling stage."""

    def __init__(self, name: str, stage: int, **kw):
        super().__init__(name, **kw)
        self.stage = stage
        self.sweeps = 0

    def sweep(self, dt):
        self.sweeps += 1
        return super().sweep(dt)


def test_staged_coupling_orders_by_stage_and_sweeps_each_stage_to_convergence():
    # the transport (stage 1) needs the flow's field and the flow reads the transport's one step late
    flow = _Counting("flow", 0, requires=("phi",), provides=("face_velocity",))
    transport = _Counting("transport", 1, requires=("face_velocity",), provides=("phi",))
    with pytest.raises(SceneError, match="cycle"):
        dependency_order([transport, flow])
    assert [s.name for s in dependency_order([transport, flow], staged=True)] == ["flow", "transport"]
    run = _manager([transport, flow], dt=0.1, adaptive=False, coupling="staged")
    assert [[s.name for s in g] for g in run.stages()] == [["flow"], ["transport"]]
    run.run(0.3)
    assert run.step == 3
    assert flow.x == pytest.approx(1.1**-3, rel=1e-12) and transport.x == pytest.approx(1.1**-3, rel=1e-12)
    assert flow.sweeps == transport.sweeps  # each converges on its own, in turn


def test_frozen_flow_is_swept_only_every_n_steps():
    flow = _Counting("flow", 0, provides=("face_velocity",))
    transport = _Counting("transport", 1, requires=("face_velocity",))
    run = _manager([flow, transport], dt=0.1, adaptive=False, coupling="staged", flow_every=3)
    run.run(0.6)
    assert run.step == 6
    per_step = transport.sweeps / 6
    assert flow.sweeps == pytest.approx(2 * per_step)  # steps 0 and 3 only
    # the same schedule in simulated time: the first step, then once 0.25 s have passed
    flow = _Counting("flow", 0, provides=("face_velocity",))
    transport = _Counting("transport", 1, requires=("face_velocity",))
    run = _manager([flow, transport], dt=0.1, adaptive=False, coupling="staged", flow_every=1, flow_interval=0.25)
    run.run(0.6)
    assert flow.sweeps == pytest.approx(2 * transport.sweeps / 6)  # steps 0 (t = 0) and 3 (after 0.3 s)
    assert run.since_flow == pytest.approx(0.2)
    with pytest.raises(SceneError, match="time.coupling"):
        TimeControl(dt=0.1, coupling="sideways")


def test_unconverged_flow_updates_are_counted_with_their_worst_residual_after_the_first_step():
    class Scripted(_Counting):
        """A flow whose n-th sweep returns residuals[n] (tolerance 1e-3)."""

        def __init__(self, residuals):
            super().__init__("flow", 0, provides=("face_velocity",))
            self.tolerance, self.residuals = 1e-3, list(residuals)

        def sweep(self, dt):
            self.sweeps += 1
            return self.residuals[self.sweeps - 1]

    # one sweep per update, every 2 steps: updates at steps 1, 3, 5 and 7; the first starts from rest
    flow = Scripted([1.0, 0.05, 5e-4, 0.02])
    transport = _Counting("transport", 1, requires=("face_velocity",))
    run = _manager([flow, transport], dt=0.1, adaptive=False, coupling="staged", flow_every=2, flow_sweeps=1)
    run.run(0.8)
    assert run.step == 8 and flow.sweeps == 4
    assert run.stats.flow_updates == 4 and run.stats.unconverged_flow_updates == 3
    assert run.stats.worst_flow_residual_ratio == pytest.approx(50.0)  # 0.05 / 1e-3, not the start's 1000
    assert run.stats.worst_flow_residual_submodel == "flow"


def test_an_observer_can_stop_the_run_and_the_last_step_is_an_output():
    class StopAtStep(Observer):
        outputs: list[float] = []

        def on_step(self, run):
            if run.step == 4:
                run.request_stop("enough")

        def on_output(self, run):
            self.outputs.append(run.t)

    obs = StopAtStep()
    run = SweepManager(SimpleNamespace(mesh=None), [_Fake("a")], TimeControl(dt=0.1, adaptive=False), [obs])
    run.run(10.0)
    assert run.step == 4 and run.stop_reason == "enough"
    assert obs.outputs == [0.0, pytest.approx(0.4)]
