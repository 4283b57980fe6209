"""Shared fixtures of the FMU tests: the FMUs are built once per session."""
from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory) -> Path:
    """Folder with every FMU of the registry, built once by ``build_all``."""
    from fmu_src.build import build_all

    out = tmp_path_factory.mktemp("dist")
    build_all(out, n_max=8)
    return out
