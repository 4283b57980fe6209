"""Helpers shared by the tests and the benchmarks (so that neither imports the other).

- :mod:`sac_fmu.testing.arx`: ARX test systems, their simulation, the on-line
  order of the estimator on them;
- :mod:`sac_fmu.testing.plant_order`: references for the model order in the
  CMM plant (exact sampling, visible modes, balanced truncation, batch ARX
  losses);
- :mod:`sac_fmu.testing.long_run`: the long-run check of the Python closed
  loop (finite, positive definite, memory flat, J steady).
"""
