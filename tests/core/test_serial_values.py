"""The serial fast path of FiPy's setValue (fipyseg.core.serial_values) gives FiPy's own results."""

from __future__ import annotations

import fipy as fp
import numpy as np
import pytest
from fipy.variables.cellVariable import CellVariable
from fipy.variables.faceVariable import FaceVariable

from fipyseg.core import serial_values
from fipyseg.geometry import make_mesh, preset_geometry


@pytest.fixture(scope="module")
def mesh(tmp_path_factory):
    # an unstructured Gmsh mesh: the case whose global-to-local mapping is costly
    return make_mesh(preset_geometry("short-funnel", "coarse"), tmp_path_factory.mktemp("serial") / "funnel").mesh


def _variables(mesh):
    return [
        fp.CellVariable(mesh=mesh, hasOld=True),
        fp.CellVariable(mesh=mesh, rank=1),
        fp.FaceVariable(mesh=mesh),
        fp.FaceVariable(mesh=mesh, rank=1),
    ]


def _assign(var, rng, where=False):
    value = rng.normal(size=var.shape)
    if where:
        var.setValue(value, where=rng.uniform(size=var.shape[-1]) > 0.5)
    else:
        var.setValue(value)
    var.value = 2.0 * value  # the property goes through setValue too
    var.setValue(3.0, where=np.arange(var.shape[-1]) % 2 == 0)  # a scalar: FiPy's own path
    var.setValue(list(np.ravel(value)[: var.shape[-1]]) if var.rank == 0 else value.tolist())
    return value


def test_importing_fipyseg_leaves_fipy_unchanged():
    import fipyseg.runner  # noqa: F401 - everything a run imports

    assert not serial_values.installed()
    assert CellVariable.setValue is serial_values._FIPY[CellVariable]
    assert FaceVariable.setValue is serial_values._FIPY[FaceVariable]


def test_the_fast_path_is_held_for_a_block_and_restored_after_it_even_on_error():
    with serial_values.fast_set_values():
        assert serial_values.installed()
        with serial_values.fast_set_values():  # nested: shared
            assert serial_values.installed()
        assert serial_values.installed()
    assert not serial_values.installed()
    with pytest.raises(RuntimeError), serial_values.fast_set_values():
        raise RuntimeError("a step failed")
    assert not serial_values.installed()
    serial_values.install()  # installed by hand before the block: the block leaves it installed
    try:
        with serial_values.fast_set_values():
            pass
        assert serial_values.installed()
    finally:
        serial_values.uninstall()


def test_a_sweep_manager_holds_the_fast_path_while_it_marches(mesh):
    from fipyseg.core.observers import Observer
    from fipyseg.core.submodel import Submodel
    from fipyseg.core.sweep import SweepManager, TimeControl

    seen = []

    class Decay(Submodel):
        name = "decay"

        def setup(self, mesh, fields, context):
            self.x = fp.CellVariable(mesh=mesh, value=1.0, hasOld=True)

        def begin_step(self, t, dt):
            self.x.updateOld()

        def sweep(self, dt):
            seen.append(serial_values.installed())
            self.x.setValue(np.asarray(self.x.old.value) / (1.0 + dt))
            return 0.0

    class Spy(Observer):
        def on_step(self, run):
            seen.append(serial_values.installed())

    decay = Decay()
    run = SweepManager(mesh, [decay], TimeControl(dt=0.1, adaptive=False), [Spy()])
    run.run(0.3)
    assert seen and all(seen) and not serial_values.installed()
    run.advance_one(0.1)  # a step taken by hand (the benchmarks) holds it too
    assert seen[-1] and not serial_values.installed()
    assert np.allclose(decay.x.value, 1.1**-4)


def test_fast_path_equals_fipys_own(mesh):
    results = []
    try:
        for fast in (True, False):
            (serial_values.install if fast else serial_values.uninstall)()
            rng = np.random.default_rng(7)
            out = []
            for var in _variables(mesh):
                for where in (False, True):
                    source = _assign(var, rng, where)
                    var.setValue(source)
                    source += 1.0  # the variable keeps a copy
                    out.append(np.array(var.value))
            results.append(out)
    finally:
        serial_values.uninstall()
    for a, b in zip(*results, strict=True):
        assert np.array_equal(a, b)
    assert len(results[0]) == 8


def test_old_values_and_parallel_meshes_take_fipys_path(mesh, monkeypatch):
    var = fp.CellVariable(mesh=mesh, value=1.0, hasOld=True)
    calls = []
    original = serial_values._FIPY[CellVariable]
    monkeypatch.setitem(serial_values._FIPY, CellVariable, lambda *a, **k: calls.append(1) or original(*a, **k))
    serial_values.uninstall()  # the spy in FiPy's place
    serial_values.install()  # and the fast path built around it
    try:
        var.setValue(np.full(mesh.numberOfCells, 2.0))
        var.updateOld()
        assert np.all(var.old.value == 2.0)
        calls.clear()
        var.setValue(np.zeros(mesh.numberOfCells))
        assert calls == []  # serial: the fast path
        monkeypatch.setattr(type(mesh.communicator), "Nproc", property(lambda self: 2), raising=False)
        var.setValue(np.ones(mesh.numberOfCells))
        assert calls == [1] and np.all(var.value == 1.0)
    finally:
        monkeypatch.undo()
        serial_values.uninstall()
    assert CellVariable.setValue is serial_values._FIPY[CellVariable]
