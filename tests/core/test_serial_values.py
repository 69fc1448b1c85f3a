"""The serial fast path of FiPy's setValue (fipyseg.core.serial_values) gives FiPy's own results."""

from __future__ import annotations

import fipy as fp
import numpy as np
import pytest
from fipy.variables.cellVariable import CellVariable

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


def test_fast_path_is_installed_and_equals_fipys_own(mesh):
    assert serial_values.installed()
    assert CellVariable.setValue is not serial_values._FIPY[CellVariable]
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
        serial_values.install()
    for a, b in zip(*results, strict=True):
        assert np.array_equal(a, b)
    assert len(results[0]) == 8


def test_old_values_and_parallel_meshes_take_fipys_path(mesh, monkeypatch):
    var = fp.CellVariable(mesh=mesh, value=1.0, hasOld=True)
    var.setValue(np.full(mesh.numberOfCells, 2.0))
    var.updateOld()
    assert np.all(var.old.value == 2.0)
    calls = []
    original = serial_values._FIPY[CellVariable]
    monkeypatch.setitem(serial_values._FIPY, CellVariable, lambda *a, **k: calls.append(1) or original(*a, **k))
    serial_values.uninstall()
    serial_values.install()  # rebuilt around the spy
    try:
        var.setValue(np.zeros(mesh.numberOfCells))
        assert calls == []  # serial: the fast path
        monkeypatch.setattr(type(mesh.communicator), "Nproc", property(lambda self: 2), raising=False)
        var.setValue(np.ones(mesh.numberOfCells))
        assert calls == [1] and np.all(var.value == 1.0)
    finally:
        monkeypatch.undo()
        serial_values.uninstall()
        serial_values.install()
    assert CellVariable.setValue.__wrapped__ is serial_values._FIPY[CellVariable]
