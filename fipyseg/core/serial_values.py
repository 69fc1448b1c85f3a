"""A faster ``setValue`` for FiPy's cell and face variables in serial runs.

FiPy's ``CellVariable.setValue`` and ``FaceVariable.setValue`` first map the
given global values to the local (ghost-including) ones of a parallel mesh:
they wrap the array in a FiPy ``_Constant``, index it with the mesh's
overlapping global IDs (a list built anew at every call for Gmsh meshes) and
evaluate the result. In a serial run that mapping is the identity, and it
cost about a quarter of the fines' and of the level set's time on the
default silo mesh (``docs/performance.md``): fipyseg sets a dozen arrays a
step, and FiPy sets every old value too.

:func:`install` replaces the two methods by one that, for a NumPy array on a
mesh of a single process, skips the mapping and calls FiPy's
``MeshVariable.setValue`` directly (which copies the array, as before);
every other case (other values, ``where`` masks with other values, parallel
meshes) goes through FiPy's own method; :func:`uninstall` restores FiPy's
methods. Importing fipyseg changes nothing in FiPy: the sweep manager holds
the fast path only while it marches (:func:`fast_set_values`, re-entrant),
and restores FiPy's methods when the run ends or fails, so FiPy code run in
the same process outside a fipyseg run sees FiPy's own methods. The switch
is process-wide while it is held (not per thread).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
from fipy.variables.cellVariable import CellVariable
from fipy.variables.faceVariable import FaceVariable
from fipy.variables.meshVariable import MeshVariable

_FIPY = {CellVariable: CellVariable.setValue, FaceVariable: FaceVariable.setValue}
_HELD = [0]  # depth of nested fast_set_values blocks


def _serial(mesh: Any) -> bool:
    communicator = getattr(mesh, "communicator", None)
    return communicator is not None and getattr(communicator, "Nproc", 2) == 1


def _make(cls: type) -> Any:
    fipy_set = _FIPY[cls]

    def setValue(self: Any, value: Any, unit: Any = None, where: Any = None) -> None:  # noqa: N802 (FiPy's name)
        if type(value) is np.ndarray and _serial(self.mesh):
            MeshVariable.setValue(self, value=value, unit=unit, where=where)
        else:
            fipy_set(self, value, unit=unit, where=where)

    setValue.__doc__ = fipy_set.__doc__
    setValue.__wrapped__ = fipy_set
    return setValue


def install() -> None:
    """Use the serial fast path in ``CellVariable.setValue`` and ``FaceVariable.setValue``."""
    for cls in _FIPY:
        if cls.setValue is _FIPY[cls]:
            cls.setValue = _make(cls)


def uninstall() -> None:
    """Restore FiPy's own methods."""
    for cls, method in _FIPY.items():
        cls.setValue = method


def installed() -> bool:
    """True if the fast path is in place."""
    return all(cls.setValue is not method for cls, method in _FIPY.items())


@contextmanager
def fast_set_values() -> Iterator[None]:
    """Hold the fast path for the block (nested blocks share it); FiPy's methods come back after the
    outermost block, also when it raises. A path installed before the block stays installed."""
    own = _HELD[0] == 0 and not installed()
    if own:
        install()
    _HELD[0] += 1
    try:
        yield
    finally:
        _HELD[0] -= 1
        if own:
            uninstall()
