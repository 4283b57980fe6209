"""FMI glue of sac-fmu: the pythonfmu slave adapters, the FMU builder, the
FMU validator and the ``sac-fmu`` command line.

Nothing in :mod:`controller` or :mod:`plant_models` imports from here; the
slaves in this package are thin adapters around those libraries.
"""
