"""Cases: one registered class per kind of run (:class:`~fipyseg.cases.base.Case`).

The built-in kinds: the sheared column, the hopper sector, the lid-driven
cavity, runs with the conservative level set (and its periodic verification
flows), the paper's silo discharges and the DEM discharges. Each owns its
presets, its end-time rule, its observers, its results and figures; the
runner marches any of them without knowing which. A plugin adds a kind by
subclassing :class:`Case` with a ``name``.
"""

from . import cavity, column, discharge, hopper, level_set
from .base import Case, Run, case_presets, cases_for
from .column import segregation_time

__all__ = [
    "Case",
    "Run",
    "case_presets",
    "cases_for",
    "cavity",
    "column",
    "discharge",
    "hopper",
    "level_set",
    "segregation_time",
]
