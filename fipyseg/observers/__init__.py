"""The run observers: everything that watches a run and is not physics (progress, checks, output).

Each is an :class:`~fipyseg.core.observers.Observer` (the protocol the
:class:`~fipyseg.core.sweep.SweepManager` calls, which stays in the core).
What each watches, and what it writes:

Progress (:mod:`fipyseg.observers.progress`)

- :class:`.ProgressObserver`: the simulated time or a measure of progress
  (the share discharged) after every step; a rich bar or a plain line every
  few seconds on standard error.
- :class:`.StudyProgressObserver`: the steps and the share of a run done in a
  study; reports ``(name, kind, data)`` into the study's events queue.

Checks and checkpoints (:mod:`fipyseg.observers.conservation`,
:mod:`fipyseg.observers.checkpoint`)

- :class:`.ConservationObserver`: a conserved quantity's balance after every
  step; the worst relative error (``max_error``, the summary's
  ``fines_conservation_error``) and its history.
- :class:`.CheckpointObserver`: the steps and the wall time between steps;
  the run's ``checkpoint.npz`` (every so many steps, or at an interval that
  adapts to the cost of writing one).

Fields (:mod:`fipyseg.observers.fields`)

- :class:`.FieldWriter`: the named cell fields at every output time;
  ``fields_NNNN.vtu`` files and their ``fields.pvd`` index for ParaView.
- :class:`.ColumnProfileObserver`: the horizontally averaged omega(z) of a
  column at every output time; ``profiles.csv`` (``t,z,omega``).
- :class:`.SegregationIndexObserver`: the segregation index S(t) after every
  step; its history and the times it crossed its thresholds (the column's
  ``segregation_time_s`` in the summary).

Silo discharges (:mod:`fipyseg.observers.discharge`)

- :class:`.OutletSampler`: the cumulative solids and fines through the
  outlet after every step; ``outlet.csv`` (the samples) and
  ``outlet_history.csv`` (the per-step record).
- :class:`.FlowRegimeObserver`: the speeds of the granular region when a
  fraction of the solids has left; the stagnant fractions
  (``stagnant_fraction_25`` and ``stagnant_fraction_25_bin``).
- :class:`.DischargeStop`: the fraction discharged and the outflow rate
  after every step; writes nothing, asks the run to stop.
- :class:`.FractionSnapshots`: cell fields when given fractions of the solids
  have left; the snapshots behind the maps and the wall fines ratio.
- :class:`.SurfaceObserver`: the free-surface height at the centre line and
  next to the wall after every step; ``surface.csv``.

The measures these observers take are plain functions of
:mod:`fipyseg.discharge`, :mod:`fipyseg.output` and
:mod:`fipyseg.analysis.curves`, which never import this package (nor does
:mod:`fipyseg.core`).
"""

from .checkpoint import CHECKPOINT_SHARE, FIRST_CHECKPOINT_S, CheckpointObserver, checkpoint_interval
from .conservation import ConservationObserver
from .discharge import DischargeStop, FlowRegimeObserver, FractionSnapshots, OutletSampler, SurfaceObserver
from .fields import ColumnProfileObserver, FieldWriter, SegregationIndexObserver
from .progress import REPORT_SECONDS, ProgressObserver, StudyProgressObserver

__all__ = [
    "CHECKPOINT_SHARE",
    "FIRST_CHECKPOINT_S",
    "REPORT_SECONDS",
    "CheckpointObserver",
    "ColumnProfileObserver",
    "ConservationObserver",
    "DischargeStop",
    "FieldWriter",
    "FlowRegimeObserver",
    "FractionSnapshots",
    "OutletSampler",
    "ProgressObserver",
    "SegregationIndexObserver",
    "StudyProgressObserver",
    "SurfaceObserver",
    "checkpoint_interval",
]
