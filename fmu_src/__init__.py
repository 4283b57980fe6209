"""FMI glue of sac-fmu: the pythonfmu slave adapters, the FMU builder, the
co-simulation master (:mod:`fmu_src.master`), the FMU validator, the SSP
writer and the value checks of this package (:mod:`fmu_src.validation`).

Nothing in :mod:`controller` or :mod:`plant_models` imports from here; the
slaves in this package are thin adapters around those libraries. Nothing
here imports :mod:`scenarios` or :mod:`sac_fmu` (the command line), which
are above it.
"""
