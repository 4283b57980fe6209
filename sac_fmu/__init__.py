"""The ``sac-fmu`` application package: command line and campaign runner."""
