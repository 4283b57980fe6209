"""The controller FMU with the plant FMU in other hosts: libcosim (programmatic, SSP), ecos.

References: the same closed loop in fmpy (controller FMU + plant FMU, the
contract's exchange: the plant steps with the ``u`` of the previous sample),
which ``tests/test_fmu_controller.py`` ties bit for bit to the Python
controller; for the ``ecos`` CSV (6 decimals), the Python controller and
plant. The libcosim runs are in a child process (a crash fails the test).
"""
from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.fmu

MI = "SupervisoryAdaptiveController"
PLANT = "CMMPlant_mid"
H = 0.0025

_LIBCOSIM = r'''
import sys
import numpy as np
from pathlib import Path
sys.path.insert(0, {tests!r})
from test_fmu_controller import Ctl, motion, _bits
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimManipulator import CosimManipulator
from libcosimpy.CosimObserver import CosimObserver
from libcosimpy.CosimSlave import CosimLocalSlave
from fmu_src.ssp import write_closed_loop_ssp

d = Path({dist!r}); n = {n}
ctl_path, plant_path = d / "{mi}.fmu", d / "{plant}.fmu"
u_ref, direction = motion(n)
cmd = read_model_description(str(ctl_path)); pmd = read_model_description(str(plant_path))
cv = {{v.name: v.valueReference for v in cmd.modelVariables}}
pv = {{v.name: v.valueReference for v in pmd.modelVariables}}

# fmpy: both FMUs, libcosim's exchange (outputs of step k-1 are the inputs of step k)
ctl = Ctl(ctl_path, "fmpy_ctl")
pl = FMU2Slave(guid=pmd.guid, unzipDirectory=extract(str(plant_path)),
               modelIdentifier=pmd.coSimulation.modelIdentifier, instanceName="fmpy_plant")
pl.instantiate(); pl.setupExperiment(startTime=0.0); pl.enterInitializationMode(); pl.exitInitializationMode()
y = pl.getReal([pv["y"]])[0]; u = ctl.get("u")
ref = []
for k in range(n):
    assert ctl.step_status(y, float(u_ref[k]), int(direction[k])) == 0
    pl.setReal([pv["u"]], [u]); pl.doStep(k * {h!r}, {h!r})
    u = ctl.get("u"); y = pl.getReal([pv["y"]])[0]
    ref.append((u, y, ctl.get("order"), ctl.get("a[1]")))
ctl.close(); pl.terminate(); pl.freeInstance()
ref = np.array(ref)
assert np.max(np.abs(ref[:, 0])) > 0.1

log_output_level(CosimLogLevel.WARNING)

def run(ex, cs, ps):
    manip = CosimManipulator.create_override(); ex.add_manipulator(manipulator=manip)
    obs = CosimObserver.create_last_value(); ex.add_observer(observer=obs)
    rows = []
    for k in range(n):
        manip.slave_real_values(cs, [cv["u_ref"]], [float(u_ref[k])])
        manip.slave_integer_values(cs, [cv["direction"]], [int(direction[k])])
        assert ex.step(), k
        rows.append((obs.last_real_values(cs, [cv["u"]])[0], obs.last_real_values(ps, [pv["y"]])[0],
                     obs.last_integer_values(cs, [cv["order"]])[0],
                     obs.last_real_values(cs, [cv["a[1]"]])[0]))
    ex.stop()
    return np.array(rows)

# libcosim, programmatic
ex = CosimExecution.from_step_size(step_size=int(round({h!r} * 1e9)))
cs = ex.add_local_slave(CosimLocalSlave(fmu_path=str(ctl_path), instance_name="controller"))
ps = ex.add_local_slave(CosimLocalSlave(fmu_path=str(plant_path), instance_name="plant"))
assert ex.connect_real_variables(ps, pv["y"], cs, cv["y"]) == 0
assert ex.connect_real_variables(cs, cv["u"], ps, pv["u"]) == 0
prog = run(ex, cs, ps)
assert np.array_equal(_bits(prog), _bits(ref)), np.max(np.abs(prog - ref))

# libcosim, from the SSP archive
ssp = write_closed_loop_ssp(Path({tmp!r}) / "table2.ssp", ctl_path, plant_path)
ex = CosimExecution.from_ssp_file(ssp_path=str(ssp), step_size=int(round({h!r} * 1e9)))
idx = {{s.name.decode(): s.index for s in ex.slave_infos()}}
fromssp = run(ex, idx["controller"], idx["plant"])
assert np.array_equal(_bits(fromssp), _bits(ref)), np.max(np.abs(fromssp - ref))
print("LIBCOSIM-OK")
'''


def test_libcosim_programmatic_and_ssp_equal_the_fmpy_closed_loop(fmu_dir, tmp_path):
    code = _LIBCOSIM.format(tests=str(Path(__file__).parent), dist=str(fmu_dir), n=300, mi=MI,
                            plant=PLANT, h=H, tmp=str(tmp_path))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0 and "LIBCOSIM-OK" in r.stdout, (r.stdout + r.stderr)[-3000:]


def test_ecos_cli_runs_the_closed_loop_ssp_without_preload(fmu_dir, tmp_path, ecos_cli):
    """ecos (C++ host, clean environment): SSP of controller + plant, against Python."""
    from controller import SupervisoryAdaptiveController
    from plant_models import PRESETS, CMMPlant, PlantParameters

    from test_fmu_controller import start_parameters

    ssp = tmp_path / "table2.ssp"  # written by the command line
    r = subprocess.run([sys.executable, "-m", "sac_fmu.cli", "ssp", "--dist", str(fmu_dir),
                        "--plant", PLANT, "--out", str(ssp)], capture_output=True, text=True)
    assert r.returncode == 0 and ssp.is_file(), r.stderr
    env = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    r = subprocess.run([str(ecos_cli), "simulate", "--path", str(ssp), "--stepSize", repr(H),
                        "--stopTime", "0.25", "--noParallel"], capture_output=True, text=True,
                       env=env, cwd=str(tmp_path), timeout=300)
    assert r.returncode == 0, (r.stdout + r.stderr)[-3000:]
    with open(tmp_path / "table2.csv", newline="") as fh:
        rows = list(csv.reader(fh, skipinitialspace=True))
    col = {h.split("[")[0]: i for i, h in enumerate(rows[0])}
    data = np.array([[float(x) for x in row] for row in rows[1:]])
    n = len(data) - 1
    assert n >= 90
    # Python reference: row 0 = initial values, row k = after k steps
    from fmpy import read_model_description

    params = start_parameters(read_model_description(str(fmu_dir / f"{MI}.fmu")))
    c = SupervisoryAdaptiveController(**params)
    plant = CMMPlant(PlantParameters(arm_extension=PRESETS["mid"]))
    y, u = float(plant.outputs().y), 0.0
    ref = [(u, y)]
    for _ in range(n):
        out = c.step(y, 0.0, 0)
        y = float(plant.step(u, H).y)
        u = out["u"]
        ref.append((u, y))
    ref = np.array(ref)
    assert np.max(np.abs(data[:, col["controller::u"]] - ref[:, 0])) <= 5.1e-7
    assert np.max(np.abs(data[:, col["plant::y"]] - ref[:, 1])) <= 5.1e-7
    assert np.max(np.abs(ref[:, 1])) > 1e-3  # a non-trivial signal (bias + noise)


_EXIT_HOOK = r'''
import ctypes, sys, zipfile
from pathlib import Path
d = Path({tmp!r})
with zipfile.ZipFile({fmu!r}) as z:
    z.extractall(d)
b = d / "binaries" / "linux64"
inner = ctypes.CDLL(str(b / "lib{mi}_pythonfmu.so"))
shim = ctypes.CDLL(str(b / "lib{mi}_pyload.so"))
shim.sacfmu_register_exit_hook.argtypes = [ctypes.c_char_p]
first = shim.sacfmu_register_exit_hook(str(b / "lib{mi}_pythonfmu.so").encode())
again = shim.sacfmu_register_exit_hook(str(b / "lib{mi}_pythonfmu.so").encode())
print("HOOK", first, again)
'''


def test_exit_hook_is_registered_in_python_hosts_too(fmu_dir, tmp_path):
    """pythonfmu destroys its interpreter holder twice at exit, in Python hosts too.

    valgrind showed an invalid read in ``finalizePythonInterpreter`` at the
    exit of a plain fmpy run (freed in the static destructors), and a process
    using fmpy and libcosim aborted with "corrupted double-linked list" about
    once in 12 runs; with the loader's exit hook registered in Python hosts
    as well, valgrind is clean and 24 runs exited cleanly. Here: the loader
    registers the hook in a Python process (2), once (then 0), and the
    process exits with status 0.
    """
    code = _EXIT_HOOK.format(tmp=str(tmp_path), fmu=str(fmu_dir / f"{MI}.fmu"), mi=MI)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "HOOK 2 0" in r.stdout, r.stdout
