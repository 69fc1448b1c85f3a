"""The submodel framework: registries, fields, the sweep manager and observers.

The sweep manager marches with a faster ``setValue`` for FiPy's cell and face
variables in serial runs (:mod:`fipyseg.core.serial_values`); importing the
package leaves FiPy unchanged.
"""
