"""The sac-fmu command line and the tools above the FMU packages.

:mod:`sac_fmu.cli` is the ``sac-fmu`` command; it drives :mod:`fmu_src`
(build, validate, SSP, the co-simulation master) and :mod:`scenarios`.
Nothing below this package imports it.
"""
