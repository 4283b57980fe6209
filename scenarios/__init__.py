"""Scenario scripts: fmpy co-simulations of the FMUs in ``dist/``.

Each module has ``run(dist, out, short=False) -> str`` that writes CSV, PNG
and a Markdown summary under ``out`` and returns the summary text.
"""
