"""Test-suite set-up shared by every test: PATH for gmsh, Agg plots, numpy FP errors."""

import os
import sys
from pathlib import Path

import matplotlib
import numpy as np
import pytest

# FiPy's Gmsh2D runs the `gmsh` executable; the venv's bin directory holds it.
# (Not resolved: sys.executable's own directory is the venv's, not the base Python's.)
_BIN = str(Path(sys.executable).parent)
if _BIN not in os.environ.get("PATH", "").split(os.pathsep):
    os.environ["PATH"] = _BIN + os.pathsep + os.environ.get("PATH", "")

# No display in tests; subprocesses (e.g. the CLI) inherit the backend too.
os.environ["MPLBACKEND"] = "Agg"
matplotlib.use("Agg")


@pytest.fixture(autouse=True)
def _raise_on_floating_point_errors():
    """Turn numpy's division by zero, overflow and invalid operations into exceptions during each test.

    Code that meets one of them on purpose opens its own narrow
    ``np.errstate`` with a comment saying why (e.g. FiPy's convection
    weights, -convection/diffusion, are 0/0 on faces where both coefficients
    vanish: the sweeps of the submodels wrap the FiPy call). `under` stays
    ignored: FiPy's convection terms underflow harmlessly (exp, squares) at
    large Peclet numbers, and an underflow to 0 is not an error of the model.
    """
    with np.errstate(divide="raise", over="raise", invalid="raise", under="ignore"):
        yield
