"""Sequential MUMPS (multifrontal sparse LU) through a small C library, for the coupled flow system.

MUMPS (Amestoy et al., SIAM J. Matrix Anal. Appl. 23, 2001) factorises with
dense kernels on frontal matrices (BLAS 3); on the (u, v, p) matrices of the
silo scenes, in the same nested-dissection order, it factorises 2-3x faster
than SciPy's SuperLU (``docs/performance.md``). The analysis (symbolic
factorisation) is done once per sparsity pattern; each factorisation takes
new values in it.

The library ``libfipyseg_mumps.so`` is ``mumps_shim.c`` (beside this module)
compiled against the installed MUMPS; ``make`` builds it into the venv's
``lib/`` (Debian/Ubuntu packages ``libmumps-seq-dev`` and
``libopenblas0-pthread``: with the reference BLAS, MUMPS is slower than
SuperLU). ``FIPYSEG_MUMPS_LIB`` names another copy. Without it,
:func:`available` is False and the flow solver uses SuperLU.
"""

from __future__ import annotations

import ctypes
import os
import sys
import weakref
from pathlib import Path

import numpy as np

#: Environment variable naming the compiled interface library (a path).
LIBRARY_ENV = "FIPYSEG_MUMPS_LIB"
LIBRARY_NAME = "libfipyseg_mumps.so"

#: MUMPS's INFOG(1) for a numerically singular matrix.
SINGULAR = -10

_library: ctypes.CDLL | None = None
_load_error: str | None = None


def library_path() -> Path:
    """Where the interface library is looked for: ``$FIPYSEG_MUMPS_LIB``, else ``<venv>/lib/libfipyseg_mumps.so``."""
    named = os.environ.get(LIBRARY_ENV)
    return Path(named) if named else Path(sys.prefix) / "lib" / LIBRARY_NAME


def _load() -> ctypes.CDLL | None:
    global _library, _load_error
    if _library is not None or _load_error is not None:
        return _library
    path = library_path()
    if not path.is_file():
        _load_error = f"{path} does not exist (run 'make' to build it, see docs/howto.rst)"
        return None
    try:
        lib = ctypes.CDLL(str(path))
    except OSError as exc:
        _load_error = f"{path} could not be loaded: {exc}"
        return None
    handle = ctypes.c_void_p
    int_p = ctypes.POINTER(ctypes.c_int)
    double_p = ctypes.POINTER(ctypes.c_double)
    try:
        fn = {name: getattr(lib, f"fsm_{name}") for name in ("version", "create", "info", "factor", "solve", "destroy")}
    except AttributeError as exc:
        _load_error = f"{path} is not the interface library ({exc}); run 'make' to rebuild it"
        return None
    fn["version"].restype, fn["version"].argtypes = ctypes.c_char_p, []
    fn["create"].restype = handle
    fn["create"].argtypes = [ctypes.c_int, ctypes.c_int64, int_p, int_p, int_p]
    fn["info"].restype, fn["info"].argtypes = None, [handle, int_p]
    fn["factor"].restype, fn["factor"].argtypes = ctypes.c_int, [handle, double_p]
    fn["solve"].restype, fn["solve"].argtypes = ctypes.c_int, [handle, double_p]
    fn["destroy"].restype, fn["destroy"].argtypes = None, [handle]
    _library = lib
    return lib


def available() -> bool:
    """True if the MUMPS interface library can be loaded."""
    return _load() is not None


def unavailable_reason() -> str | None:
    """Why :func:`available` is False (None if it is True)."""
    _load()
    return _load_error


def version() -> str | None:
    """The MUMPS version the library was compiled against, or None without it."""
    lib = _load()
    return lib.fsm_version().decode() if lib is not None else None


def _int_pointer(a: np.ndarray) -> ctypes._Pointer:
    return a.ctypes.data_as(ctypes.POINTER(ctypes.c_int))


def _double_pointer(a: np.ndarray) -> ctypes._Pointer:
    return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))


class MumpsLU:
    """LU factors of square sparse matrices with one fixed pattern, by MUMPS.

    Parameters
    ----------
    n
        Number of unknowns.
    rows, cols
        The pattern: row and column (0-based) of each entry, no duplicates.
    order
        Pivot order (``order[k]`` the unknown eliminated k-th), e.g. a nested
        dissection; None lets MUMPS choose. The analysis depends on the
        pattern only (no value-based column permutation; the scaling is
        computed at each factorisation), so the factors of a matrix do not
        depend on the matrices factorised before it.
    """

    def __init__(self, n: int, rows: np.ndarray, cols: np.ndarray, order: np.ndarray | None = None) -> None:
        lib = _load()
        if lib is None:
            raise RuntimeError(f"MUMPS is not available: {_load_error}")
        self._lib = lib
        self.n = int(n)
        self.shape = (self.n, self.n)
        self.nnz = int(rows.size)
        r = np.ascontiguousarray(rows, dtype=np.intc)
        c = np.ascontiguousarray(cols, dtype=np.intc)
        o = None if order is None else np.ascontiguousarray(order, dtype=np.intc)
        handle = lib.fsm_create(
            self.n, self.nnz, _int_pointer(r), _int_pointer(c), None if o is None else _int_pointer(o)
        )
        if not handle:
            raise MemoryError("MUMPS: no memory for the matrix pattern")
        self._handle = ctypes.c_void_p(handle)
        self._finalizer = weakref.finalize(self, lib.fsm_destroy, self._handle)
        err, detail = self._info()
        if err < 0:
            self.close()
            raise RuntimeError(f"MUMPS analysis failed: INFOG(1) = {err}, INFOG(2) = {detail}")

    def _info(self) -> tuple[int, int]:
        info = (ctypes.c_int * 2)()
        self._lib.fsm_info(self._handle, info)
        return int(info[0]), int(info[1])

    def factor(self, values: np.ndarray) -> MumpsLU:
        """Factorise the matrix with these ``values`` (in the pattern's order); returns self.

        Raises RuntimeError if MUMPS fails (numerically singular matrix, or not
        enough memory after four retries with more).
        """
        v = np.ascontiguousarray(values, dtype=np.float64)
        if v.size != self.nnz:
            raise ValueError(f"values: {v.size} entries for a pattern of {self.nnz}")
        err = self._lib.fsm_factor(self._handle, _double_pointer(v))
        if err < 0:
            what = "numerically singular matrix" if err == SINGULAR else "factorisation failed"
            raise RuntimeError(f"MUMPS: {what} (INFOG(1) = {err}, INFOG(2) = {self._info()[1]})")
        return self

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """The solution of ``A x = rhs`` with the last factors (a new array)."""
        x = np.array(rhs, dtype=np.float64, copy=True)
        if x.shape != (self.n,):
            raise ValueError(f"rhs: shape {x.shape}, expected ({self.n},)")
        err = self._lib.fsm_solve(self._handle, _double_pointer(x))
        if err < 0:
            raise RuntimeError(f"MUMPS solve failed: INFOG(1) = {err}")
        return x

    def close(self) -> None:
        """Free MUMPS's memory now (otherwise when the object is collected)."""
        self._finalizer()
