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


@pytest.fixture(scope="session")
def sac_dist(fmu_dir, tmp_path_factory) -> Path:
    """FMUs whose controller capacity holds the defaults' n_max (built once if
    ``fmu_dir``'s does not: the scenario tests run the project defaults)."""
    from controller import ControllerParameters
    from fmu_src.master import controller_capacity

    need = ControllerParameters.preset("default").n_max
    if controller_capacity(fmu_dir) >= need:
        return fmu_dir
    from fmu_src.build import build_all

    out = tmp_path_factory.mktemp(f"dist_n{need}")
    build_all(out, n_max=need)
    return out


@pytest.fixture(scope="session")
def ecos_cli(tmp_path_factory) -> Path:
    """An executable copy of the ``ecos`` command line shipped by ecospy.

    The ecospy wheel installs its binaries without the execute bit, so they
    are copied (with the shared library beside them) and made executable.
    Skips when ecospy is missing or ecos cannot run (it needs Debian's
    ``libtbb12``, which ``.ci/run`` installs).
    """
    import importlib.util
    import shutil
    import stat
    import subprocess

    spec = importlib.util.find_spec("ecospy")
    if spec is None:
        pytest.skip("ecospy not installed")
    src = Path(spec.origin).parent / "binaries"
    dst = tmp_path_factory.mktemp("ecos") / "binaries"
    shutil.copytree(src, dst)
    for name in ("ecos", "proxyfmu"):
        exe = dst / name
        if exe.exists():
            exe.chmod(exe.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
    ecos = dst / "ecos"
    probe = subprocess.run([str(ecos), "--version"], capture_output=True, text=True,
                           env={"PATH": "/usr/bin:/bin"})
    if probe.returncode != 0:
        pytest.skip(f"ecos does not run here (needs Debian libtbb12): {probe.stderr.strip()}")
    return ecos
