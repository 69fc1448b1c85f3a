"""Analyses of finished runs: they read result folders (``summary.json``, ``outlet.csv``, ...) only.

- :mod:`fipyseg.analysis.curves`: a discharge's outlet curve, its NRMSE
  against a reference curve, its steady stage and summary;
- :mod:`fipyseg.analysis.convergence`: the table of a refinement study,
  observed orders, Richardson extrapolation and Roache's grid convergence index.
"""
