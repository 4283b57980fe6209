"""Every scenario's ``run`` documents each of its parameters (numpydoc, :func:`scenarios.cosim.run_doc`)."""
from __future__ import annotations

import importlib
import inspect
import re

import pytest

from sac_fmu.cli import SCENARIOS


@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
def test_run_docstring_names_every_parameter(scenario):
    run = importlib.import_module(SCENARIOS[scenario]).run
    doc = inspect.getdoc(run)
    assert doc and doc.splitlines()[0].endswith("."), scenario
    documented = re.findall(r"^(\w+) : ", doc.split("Parameters\n----------\n")[1], re.M)
    assert documented == list(inspect.signature(run).parameters), scenario
    assert "Returns\n-------\nstr\n" in doc
