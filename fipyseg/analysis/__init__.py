"""Analyses of finished runs: they read result folders (``summary.json``, ``outlet.csv``, ...) only.

- :mod:`fipyseg.analysis.convergence`: the table of a refinement study,
  observed orders, Richardson extrapolation and Roache's grid convergence index.
"""
