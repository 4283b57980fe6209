"""The sac-fmu application: the command line and the tools above the FMU packages.

:mod:`sac_fmu.cli` is the ``sac-fmu`` command; it drives :mod:`fmu_src`
(build, validate, SSP, the co-simulation master), :mod:`scenarios` and the
campaign runner :mod:`sac_fmu.campaign`. :mod:`sac_fmu.testing` holds helpers
shared by the tests and the benchmarks. Nothing below this package imports it.
"""
