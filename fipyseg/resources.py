"""What a run will need, estimated before meshing, and the scene's limits on it.

The ``[limits]`` section of a scene bounds the mesh (``max_cells``) and the
memory (``max_memory_gib``, by default what the machine has available when
the scene is validated). :func:`check_resources` refuses a request beyond
either with one line that gives the estimate and the ``--set`` that raises
the limit, before any file or folder is made.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import SceneError
from .geometry.builder import estimate_cells
from .geometry.shapes import ColumnGeometry, SiloGeometry

__all__ = [
    "DEFAULT_MAX_CELLS",
    "MEMORY_BASE_BYTES",
    "MEMORY_PER_CELL_BYTES",
    "ResourceEstimate",
    "available_memory",
    "check_cells",
    "check_resources",
    "estimate_memory",
]

GIB = 1024**3

#: Default of ``limits.max_cells``. A discharge step's wall time grows with the cells (a step's time on the
#: default mesh: docs/performance.md, *The default scene: a whole discharge*) and a finer mesh takes more
#: steps, so a discharge on a million cells runs for days.
DEFAULT_MAX_CELLS = 1_000_000

#: Peak resident memory of a run (bytes) = MEMORY_BASE_BYTES + MEMORY_PER_CELL_BYTES * cells, fitted to the
#: "Maximum resident set size" of ``/usr/bin/time -v fipyseg run short-funnel-r4.3-w0.20`` (planar, default
#: output) at the coarse, default and fine resolutions: the cost of a cell from the default and the fine runs,
#: the base (the interpreter with NumPy, SciPy, FiPy, gmsh and Matplotlib loaded) such that the line lies a
#: little above every measurement (tests/test_resources.py checks that it bounds a short coarse run from
#: above, and not far above). A discharge is the heaviest
#: kind of scene (the coupled flow's sparse factorisation, the histories, the map snapshots), so the other
#: scenes are over-estimated; the sparse factors grow faster than the cells, so far larger meshes may need more.
MEMORY_BASE_BYTES = 240 * 1024**2
MEMORY_PER_CELL_BYTES = 28 * 1024

_MEMINFO = Path("/proc/meminfo")
#: cgroup memory limit and usage (v2, then v1): a container's share, when it is smaller than the machine's
_CGROUP_FILES = (
    (Path("/sys/fs/cgroup/memory.max"), Path("/sys/fs/cgroup/memory.current")),
    (Path("/sys/fs/cgroup/memory/memory.limit_in_bytes"), Path("/sys/fs/cgroup/memory/memory.usage_in_bytes")),
)


@dataclass(frozen=True)
class ResourceEstimate:
    """Expected size of a run.

    Attributes
    ----------
    cells : int
        Expected number of mesh cells.
    memory_bytes : int
        Expected peak resident memory (bytes).
    """

    cells: int
    memory_bytes: int


def estimate_memory(cells: int) -> int:
    """Expected peak resident memory (bytes) of a run on `cells` cells; see :data:`MEMORY_PER_CELL_BYTES`."""
    return MEMORY_BASE_BYTES + MEMORY_PER_CELL_BYTES * int(cells)


def _read_int(path: Path) -> int | None:
    try:
        return int(path.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def available_memory() -> int | None:
    """Memory (bytes) a new run can use now, or None if it cannot be told.

    ``MemAvailable`` of ``/proc/meminfo`` (Linux), else the free physical
    pages of ``os.sysconf``; the smaller of that and what is left of a cgroup
    (container) memory limit.
    """
    free: int | None = None
    try:
        for line in _MEMINFO.read_text().splitlines():
            if line.startswith("MemAvailable:"):
                free = int(line.split()[1]) * 1024  # kB
                break
    except (OSError, ValueError, IndexError):
        free = None
    if free is None:
        try:
            free = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (AttributeError, ValueError, OSError):
            free = None
    for limit_file, usage_file in _CGROUP_FILES:
        limit, usage = _read_int(limit_file), _read_int(usage_file)
        if limit is not None and usage is not None and limit < 2**60:  # "max" or a huge number: no limit
            left = max(limit - usage, 0)
            free = left if free is None else min(free, left)
            break
    return free if free is None or free >= 0 else None


def _size(nbytes: float) -> str:
    """Bytes as a short text in MiB, GiB or TiB."""
    for unit, scale in (("TiB", 1024**4), ("GiB", GIB)):
        if nbytes >= scale:
            return f"{nbytes / scale:.3g} {unit}"
    return f"{nbytes / 1024**2:.3g} MiB"


def _cells_text(cells: int) -> str:
    return f"{cells:,}" if cells < 10**7 else f"{cells:.2e}"


def _coarsen_hint(geometry: Any) -> str:
    """The scene values that make a mesh of `geometry` coarser."""
    if isinstance(geometry, ColumnGeometry):
        return "fewer geometry.cells_high or geometry.cells_wide"
    if isinstance(geometry, SiloGeometry):
        return "a larger geometry.cell_size, or geometry.outlet_refinement and wall_refinement nearer 1"
    return "a larger geometry.cell_size"


def check_cells(geometry: Any, max_cells: int, *, element: str | None = None) -> int:
    """The expected cell count of meshing `geometry`; :class:`SceneError` if above `max_cells`."""
    cells = estimate_cells(geometry, element)
    if cells > max_cells:
        raise SceneError(
            "limits.max_cells",
            f"the mesh would have about {_cells_text(cells)} cells, more than the limit of {_cells_text(max_cells)}; "
            f"coarsen it ({_coarsen_hint(geometry)}) or raise the limit with --set limits.max_cells=N",
        )
    return cells


def check_resources(geometry: Any, limits: dict[str, Any]) -> ResourceEstimate:
    """Estimate the cells and the memory of a run and check them against a scene's ``[limits]``.

    Parameters
    ----------
    geometry
        The scene's geometry (lengths in m).
    limits
        The resolved ``[limits]`` section: ``max_cells`` (int) and
        ``max_memory_gib`` (GiB, or None for the memory available now; no
        memory check if that cannot be told).

    Returns
    -------
    ResourceEstimate

    Raises
    ------
    SceneError
        ``limits.max_cells`` or ``limits.max_memory_gib``, one line with the
        estimate and how to raise the limit.
    """
    cells = check_cells(geometry, limits["max_cells"])
    memory = estimate_memory(cells)
    limit = limits.get("max_memory_gib")
    if limit is not None:
        allowed, what = limit * GIB, f"the limit of {_size(limit * GIB)}"
    else:
        allowed = available_memory()
        what = f"the {_size(allowed)} available now" if allowed is not None else ""
    if allowed is not None and memory > allowed:
        need = math.ceil(memory / GIB * 10) / 10
        raise SceneError(
            "limits.max_memory_gib",
            f"the run would need about {_size(memory)} of memory for about {_cells_text(cells)} cells, more than "
            f"{what}; coarsen the mesh ({_coarsen_hint(geometry)}) or raise the limit with "
            f"--set limits.max_memory_gib={need:g}",
        )
    return ResourceEstimate(cells=cells, memory_bytes=memory)
