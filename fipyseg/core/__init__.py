"""The submodel framework: registries, fields, the sweep manager and observers.

Importing it installs a faster ``setValue`` for FiPy's cell and face variables
in serial runs (:mod:`fipyseg.core.serial_values`).
"""

from . import serial_values

serial_values.install()
