"""The plant FMUs in FMI hosts: fmpy, libcosim, a C host; state; errors.

Reference for every output: the Python ``plant_models.CMMPlant`` run with the
same parameters, inputs and step sizes (the FMU must equal it bit for bit).
Crash-prone checks (many instantiations, several FMUs side by side, libcosim,
the C host) run in a child process, so that a crash fails the test.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
import re
import zipfile
from pathlib import Path

import numpy as np
import pytest

from plant_models import PRESETS, CMMPlant, PlantParameters

pytestmark = pytest.mark.fmu

H = 0.0025
N = 300
PLANTS = ["CMMPlant"] + [f"CMMPlant_{p}" for p in PRESETS]
OUTS = ["y", "velocity", "position"]


def _u(n: int) -> np.ndarray:
    # a move: steps, a reversal and a sine (deterministic)
    k = np.arange(n)
    return np.where(k < n // 3, 1.0, np.where(k < 2 * n // 3, -0.7, 0.4 * np.sin(0.3 * k)))


def _python_run(params: PlantParameters, u, hs, ext_change=None) -> np.ndarray:
    plant = CMMPlant(params)
    rows = []
    for k, (uk, hk) in enumerate(zip(u, hs)):
        if ext_change is not None and k == ext_change[0]:
            plant.set_arm_extension(ext_change[1])
        rows.append(tuple(plant.step(float(uk), float(hk))))
    return np.array(rows)


_LOGS: list = []
_UNZIPPED: dict = {}  # FMU path -> extraction folder (extract once per process)


class Fmu:
    """Minimal fmpy FMU2Slave driver with captured log messages."""

    def __init__(self, path: Path, name: str = "inst", params: dict | None = None):
        from fmpy import extract, read_model_description

        from fmu_src.master import instantiate_logged

        self.md = read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.types = {v.name: v.type for v in self.md.modelVariables}
        self.name = name
        if str(path) not in _UNZIPPED:
            _UNZIPPED[str(path)] = extract(str(path))
        # fmpy's logger proxy keeps one Python logger per process: log to a
        # shared list, filtered by instance name
        self.fmu = instantiate_logged(self.md, _UNZIPPED[str(path)], name,
                                      lambda inst, status, msg: _LOGS.append((inst, status, msg)))
        self.fmu.enterInitializationMode()
        for k, v in (params or {}).items():
            self.set(k, v)
        self.fmu.exitInitializationMode()
        self.t = 0.0

    @property
    def logs(self) -> list:
        return [(st, m) for inst, st, m in _LOGS if inst == self.name]

    def set(self, name, value):
        if self.types[name] == "Integer":
            self.fmu.setInteger([self.vr[name]], [int(value)])
        else:
            self.fmu.setReal([self.vr[name]], [float(value)])

    def get(self, name):
        if self.types[name] == "Integer":
            return self.fmu.getInteger([self.vr[name]])[0]
        return self.fmu.getReal([self.vr[name]])[0]

    def step(self, u, h=H):
        self.set("u", u)
        self.fmu.doStep(self.t, h)
        self.t += h
        return tuple(self.fmu.getReal([self.vr[n] for n in OUTS]))

    def run(self, u, hs=None, ext_change=None):
        rows = []
        for k, uk in enumerate(u):
            if ext_change is not None and k == ext_change[0]:
                self.set("arm_extension", ext_change[1])
            rows.append(self.step(float(uk), H if hs is None else float(hs[k])))
        return np.array(rows)

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


def _bits(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float64).view(np.uint64)


@pytest.mark.parametrize("name", PLANTS)
def test_fmu_equals_python_plant_bit_exactly(fmu_dir, name):
    preset = name.split("_", 1)[1] if "_" in name else None
    ext = PRESETS[preset] if preset else PlantParameters().arm_extension
    u = _u(N)
    f = Fmu(fmu_dir / f"{name}.fmu")
    try:
        assert f.get("arm_extension") == ext
        got = f.run(u)
    finally:
        f.close()
    ref = _python_run(PlantParameters(arm_extension=ext), u, [H] * N)
    assert np.array_equal(_bits(got), _bits(ref))
    assert np.std(ref[:, 0]) > 0  # the run does move the plant


def test_parameters_and_tunable_arm_extension(fmu_dir):
    u = _u(N)
    params = dict(arm_extension=0.3, noise_std=0.01, sensor_bias=-0.02, seed=7, servo_gain=0.04)
    f = Fmu(fmu_dir / "CMMPlant.fmu", params=params)
    try:
        got = f.run(u, ext_change=(N // 2, 0.8))
    finally:
        f.close()
    ref = _python_run(PlantParameters(**params), u, [H] * N, ext_change=(N // 2, 0.8))
    assert np.array_equal(_bits(got), _bits(ref))
    other = _python_run(PlantParameters(**{**params, "seed": 8}), u, [H] * N,
                        ext_change=(N // 2, 0.8))
    assert not np.array_equal(got[:, 0], other[:, 0])  # the seed is used


def test_disturbance_inputs_and_filter_parameters(fmu_dir):
    # the plant FMU with a steeper Bessel filter, floor vibration and probe
    # touches as inputs equals the Python plant bit for bit
    from fmpy import read_model_description

    md = {v.name: v for v in read_model_description(str(fmu_dir / "CMMPlant.fmu")).modelVariables}
    for name, unit in (("base_acceleration", "m/s2"), ("probe_force", "N")):
        v = md[name]
        assert (v.causality, v.type, v.unit, float(v.start)) == ("input", "Real", unit, 0.0)
    assert (md["filter_order"].type, md["filter_order"].start) == ("Integer", "2")
    assert (md["filter_type"].type, md["filter_type"].start) == ("Integer", "0")
    rng = np.random.default_rng(3)
    u = _u(N)
    ab = 0.2 * rng.standard_normal(N)
    fp = np.where((np.arange(N) % 100) < 2, 15.0, 0.0)
    params = dict(filter_order=4, filter_type="bessel", arm_extension=0.6)
    f = Fmu(fmu_dir / "CMMPlant.fmu", params={**params, "filter_type": 1})  # 1 = bessel
    try:
        assert f.get("filter_type") == 1 and f.get("filter_order") == 4
        rows = []
        for k in range(N):
            f.set("base_acceleration", ab[k])
            f.set("probe_force", fp[k])
            rows.append(f.step(float(u[k])))
        got = np.array(rows)
    finally:
        f.close()
    plant = CMMPlant(PlantParameters(**params))
    ref = np.array([tuple(plant.step(float(u[k]), H, base_acceleration=float(ab[k]),
                                     probe_force=float(fp[k]))) for k in range(N)])
    assert np.array_equal(_bits(got), _bits(ref))
    plain = _python_run(PlantParameters(**params), u, [H] * N)
    assert np.max(np.abs(ref[:, 0] - plain[:, 0])) > 0.01  # the inputs are used


def test_every_physical_parameter_is_an_fmu_parameter(fmu_dir):
    # declared from the plant's table: names, types, units, bounds, variability
    from fmpy import read_model_description

    from plant_models.parameters import PARAMETER_SPECS

    for name in PLANTS:
        md = read_model_description(str(fmu_dir / f"{name}.fmu"))
        params = {v.name: v for v in md.modelVariables if v.causality == "parameter"}
        flat = PlantParameters().to_fmi()
        assert list(params) == list(flat)  # every field, per-mode as field[1]..field[K]
        assert {v.name for v in md.modelVariables if v.causality == "input"} == {
            "u", "base_acceleration", "probe_force"}
        for spec in PARAMETER_SPECS:
            for fmi_name in spec.fmi_names():
                v = params[fmi_name]
                assert v.variability == spec.variability
                assert v.description and spec.description in v.description
                if spec.type is float:
                    assert v.type == "Real" and v.unit == spec.unit
                    assert (None if v.min is None else float(v.min)) == spec.min
                    assert (None if v.max is None else float(v.max)) == spec.max
                else:
                    assert v.type == "Integer"
        assert [n for n, v in params.items() if v.variability == "tunable"] == ["arm_extension"]


def test_per_mode_parameters_through_fmi(fmu_dir):
    u = _u(N)
    values = {"arm_mode_frequencies_extended[1]": 12.5, "arm_mode_damping[1]": 0.008,
              "arm_mode_participation[2]": -0.25, "arm_mode_effective_mass[1]": 5.0,
              "filter_order": 6, "filter_type": 1, "servo_frequency": 15.0}
    f = Fmu(fmu_dir / "CMMPlant_extended.fmu", "modes", params=values)
    try:
        got = f.run(u)
        # a fixed per-mode parameter cannot change after initialization: refused, kept
        from fmpy.fmi1 import FMICallException

        with pytest.raises(FMICallException):
            f.set("arm_mode_damping[2]", 1.5)
        assert f.get("arm_mode_damping[2]") == PlantParameters().arm_mode_damping[1]
    finally:
        f.close()
    ref = _python_run(PlantParameters.from_fmi({**values, "arm_extension": 1.0}), u, [H] * N)
    assert np.array_equal(_bits(got), _bits(ref))
    default = _python_run(PlantParameters(), u, [H] * N)
    assert np.max(np.abs(ref[:, 0] - default[:, 0])) > 0.01  # the values are used


def test_variable_communication_steps(fmu_dir):
    u = _u(120)
    hs = np.resize([0.001, 0.0025, 0.004, 0.0005], 120)
    f = Fmu(fmu_dir / "CMMPlant_mid.fmu")
    try:
        got = f.run(u, hs=hs)
    finally:
        f.close()
    ref = _python_run(PlantParameters(arm_extension=PRESETS["mid"]), u, hs)
    assert np.array_equal(_bits(got), _bits(ref))


def test_state_round_trip_and_serialization_through_fmi(fmu_dir):
    from fmpy.fmi1 import FMICallException

    u = _u(2 * N)
    params = dict(noise_std=0.005, seed=11, sensor_bias=0.003)
    f = Fmu(fmu_dir / "CMMPlant.fmu", "a", params=params)
    g = Fmu(fmu_dir / "CMMPlant.fmu", "b")  # default parameters: restored from the state
    try:
        f.run(u[:N], ext_change=(N // 3, 0.25))
        st = f.fmu.getFMUstate()
        t_saved = f.t
        cont = f.run(u[N:])
        f.fmu.setFMUstate(st)
        f.t = t_saved
        again = f.run(u[N:])
        raw = f.fmu.serializeFMUstate(st)
        assert bytes(raw) == bytes(f.fmu.serializeFMUstate(st))  # deterministic
        s2 = g.fmu.deSerializeFMUstate(raw)
        g.fmu.setFMUstate(s2)
        assert g.get("seed") == 11 and g.get("noise_std") == 0.005  # parameters restored
        assert g.get("arm_extension") == 0.25
        # the FMU time is restored: a step from the wrong time is refused
        with pytest.raises(FMICallException):
            g.fmu.doStep(0.0, H)
        g.t = t_saved
        fresh = g.run(u[N:])
        g.fmu.freeFMUstate(s2)
        f.fmu.freeFMUstate(st)
    finally:
        f.close()
        g.close()
    ref = _python_run(PlantParameters(**params), u, [H] * (2 * N), ext_change=(N // 3, 0.25))[N:]
    assert np.array_equal(_bits(cont), _bits(ref))
    assert np.array_equal(_bits(again), _bits(ref))
    assert np.array_equal(_bits(fresh), _bits(ref))


def test_rejected_bytes_and_values_leave_the_state_unchanged(fmu_dir):
    from fmpy.fmi1 import FMICallException

    from fmu_src import state_codec

    u = _u(2 * N)
    ref = _python_run(PlantParameters(arm_extension=PRESETS["extended"]), u, [H] * (2 * N))
    f = Fmu(fmu_dir / "CMMPlant_extended.fmu", "rej_f")
    other = Fmu(fmu_dir / "CMMPlant_mid.fmu", "rej_other")
    try:
        f.run(u[:N])
        raw = bytes(f.fmu.serializeFMUstate(f.fmu.getFMUstate()))
        bad = bytearray(raw)
        bad[len(bad) // 3] ^= 0x04
        foreign = bytes(other.fmu.serializeFMUstate(other.fmu.getFMUstate()))
        blobs = [bytes(bad), foreign, raw[:-1], b"", state_codec.MAGIC + b"\x00" * 60]
        k = N
        for blob in blobs:
            # the status forwarder: the failing call itself returns fmi2Error
            n0 = len(f.logs)
            with pytest.raises(FMICallException) as exc:
                f.fmu.setFMUstate(f.fmu.deSerializeFMUstate(blob))
            assert exc.value.status == 3
            assert any(st == 3 for st, m in f.logs[n0:]), f.logs[n0:]
            assert np.array_equal(_bits(f.step(float(u[k]))), _bits(ref[k]))
            k += 1
        # a value out of range, a fixed parameter after initialization
        for name, value in (("arm_extension", 1.5), ("noise_std", 0.1), ("seed", 3)):
            before = f.get(name)
            n0 = len(f.logs)
            with pytest.raises(FMICallException) as exc:
                f.set(name, value)
            assert exc.value.status == 3
            assert f.get(name) == before
            assert any(st == 3 and name in m for st, m in f.logs[n0:])
            assert np.array_equal(_bits(f.step(float(u[k]))), _bits(ref[k]))
            k += 1
    finally:
        f.close()
        other.close()


_SIDE_BY_SIDE = r'''
import sys, numpy as np
from pathlib import Path
sys.path.insert(0, {tests!r})
from test_fmu_plant import Fmu, _python_run, _u, _bits, _tagged, H, PLANTS
from plant_models import PRESETS, PlantParameters
d = Path({dist!r})
u = _u(60)
# the same FMU instantiated 20 times in one process (pythonfmu globals refcount)
refs = []
for i in range(20):
    f = Fmu(d / "CMMPlant_mid.fmu", f"i{{i}}")
    got = f.run(u)
    mod = sys.modules[_tagged("CMMPlant_mid", "slave")]
    refs.append(sys.getrefcount(mod.__dict__))
    f.close()
ref = _python_run(PlantParameters(arm_extension=PRESETS["mid"]), u, [H] * 60)
assert np.array_equal(_bits(got), _bits(ref))
# balanced: the wrapper drops one reference per instantiation, the slave adds one
assert len(set(refs[1:])) == 1, refs
kept = sys.modules[_tagged("CMMPlant_mid", "fmi_base")]._KEPT_GLOBALS_COUNT[0]
assert kept == 20, kept
# the four plant FMUs side by side, several instances alive at once
insts = [(n, Fmu(d / f"{{n}}.fmu", f"s{{j}}")) for j in range(2) for n in PLANTS]
outs = {{(n, id(f)): [] for n, f in insts}}
for k in range(60):
    for n, f in insts:
        outs[(n, id(f))].append(f.step(float(u[k])))
for n, f in insts:
    ext = PRESETS[n.split("_", 1)[1]] if "_" in n else PlantParameters().arm_extension
    r = _python_run(PlantParameters(arm_extension=ext), u, [H] * 60)
    assert np.array_equal(_bits(outs[(n, id(f))]), _bits(r)), n
    f.close()
mods = [m for m in sys.modules if m.endswith("plant_models")]
assert len(mods) >= 5, mods  # the checkout's + one private copy per FMU
print("SIDE-BY-SIDE-OK")
'''


def test_many_instantiations_and_fmus_side_by_side(fmu_dir):
    code = _SIDE_BY_SIDE.format(tests=str(Path(__file__).parent), dist=str(fmu_dir))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "SIDE-BY-SIDE-OK" in r.stdout


_LIBCOSIM = r'''
import sys, json
from pathlib import Path
from fmpy import read_model_description
from fmu_src.master import run_libcosim
p = Path(sys.argv[1])
u = [float(x) for x in json.loads(sys.argv[2])]
rows, us = run_libcosim(p, read_model_description(str(p)), {"u": u}, 0.0025, len(u))
print(json.dumps([[float(x).hex() for x in r] for r in rows]))
'''


@pytest.mark.parametrize("name", ["CMMPlant_retracted", "CMMPlant"])
def test_libcosim_equals_fmpy_and_python(fmu_dir, name):
    import json

    u = _u(N)
    r = subprocess.run([sys.executable, "-c", _LIBCOSIM, str(fmu_dir / f"{name}.fmu"),
                        json.dumps([float(x) for x in u])],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    lib = np.array([[float.fromhex(x) for x in row] for row in json.loads(r.stdout.splitlines()[-1])])
    f = Fmu(fmu_dir / f"{name}.fmu")
    try:
        fm = f.run(u)
    finally:
        f.close()
    # output order of run_libcosim: model-description order of Real outputs = y, velocity, position
    assert np.array_equal(_bits(lib), _bits(fm))
    ext = PRESETS["retracted"] if name.endswith("retracted") else PlantParameters().arm_extension
    assert np.array_equal(_bits(lib), _bits(_python_run(PlantParameters(arm_extension=ext), u,
                                                        [H] * N)))


_C_HOST = r'''
#include "fmi2_host.h"
#include <math.h>
static void logger(void* e, const char* i, int s, const char* c, const char* m, ...) {
    fprintf(stderr, "[%s %d] %s\n", i, s, m);
}
int main(int argc, char** argv) {
    /* host lib.so resource-uri guid n vr_u vr_y vr_v vr_p */
    void* h = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!h) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 3; }
    Fmi2 f;
    fmi2_bind(h, &f);
    CB cb = {logger, calloc, free, NULL, NULL};
    C c = f.inst("chost", 1, argv[3], argv[2], &cb, 0, 1);
    if (!c) return 4;
    int n = atoi(argv[4]);
    VR vu = atoi(argv[5]), vo[3] = {atoi(argv[6]), atoi(argv[7]), atoi(argv[8])};
    if (f.setup(c, 0, 0.0, 0.0, 0, 0.0) || f.enter(c) || f.leave(c)) return 5;
    double t = 0.0, dt = 0.0025;
    for (int k = 0; k < n; k++) {
        double u, o[3];
        if (scanf("%la", &u) != 1) return 6;
        if (f.setr(c, &vu, 1, &u) || f.dostep(c, t, dt, 1) || f.getr(c, vo, 3, o)) return 7;
        t += dt;
        printf("%a %a %a\n", o[0], o[1], o[2]);
    }
    if (f.term(c)) return 8;
    f.freei(c);
    return 0;
}
'''


def test_c_host_without_preload_or_pythonpath(fmu_dir, tmp_path):
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("no gcc: the FMUs then work in Python hosts only")
    (tmp_path / "host.c").write_text(_C_HOST)
    exe = tmp_path / "host"
    subprocess.run([gcc, "-O1", "-I", str(Path(__file__).parent), "-o", str(exe),
                    str(tmp_path / "host.c"), "-ldl", "-lm"],
                   check=True, capture_output=True)
    name = "CMMPlant_extended"
    unz = tmp_path / "fmu"
    with zipfile.ZipFile(fmu_dir / f"{name}.fmu") as z:
        z.extractall(unz)
    from fmpy import read_model_description

    md = read_model_description(str(fmu_dir / f"{name}.fmu"))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    u = _u(N)
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "LD_PRELOAD", "PYTHONHOME", "VIRTUAL_ENV")}
    env["PATH"] = "/usr/bin:/bin"
    r = subprocess.run(
        [str(exe), str(unz / "binaries/linux64" / f"{name}.so"), (unz / "resources").as_uri(),
         md.guid, str(N), str(vr["u"]), str(vr["y"]), str(vr["velocity"]), str(vr["position"])],
        input="\n".join(float(x).hex() for x in u) + "\n", capture_output=True, text=True,
        env=env, cwd=str(tmp_path), timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    got = np.array([[float.fromhex(x) for x in line.split()] for line in r.stdout.splitlines()])
    ref = _python_run(PlantParameters(arm_extension=PRESETS["extended"]), u, [H] * N)
    assert np.array_equal(_bits(got), _bits(ref))
    # exit: pythonfmu's double destruction of its interpreter holder and
    # scipy's _uarray teardown made about 1 exit in 4 crash (SIGSEGV) before
    # the fixes in pyload_shim.c / fmi_base.pin_extension_modules
    codes = []
    for _ in range(3):
        r = subprocess.run(
            [str(exe), str(unz / "binaries/linux64" / f"{name}.so"),
             (unz / "resources").as_uri(), md.guid, "3", str(vr["u"]), str(vr["y"]),
             str(vr["velocity"]), str(vr["position"])],
            input="0x0p+0\n" * 3, capture_output=True, text=True, env=env, timeout=300)
        codes.append(r.returncode)
    assert codes == [0] * 3, codes


_INSTANTIATE_20 = r'''
import sys
from pathlib import Path
sys.path.insert(0, {tests!r})
from test_fmu_plant import Fmu, _tagged
for i in range(20):
    f = Fmu(Path({fmu!r}), f"i{{i}}")
    f.run([0.1] * 5)
    f.close()
    print(sys.getrefcount(sys.modules[_tagged("CMMPlant_mid", "slave")].__dict__), flush=True)
print("SURVIVED")
'''


def _tagged(mi: str, name: str) -> str:
    """The loaded module ``<mi>_<build token>_<name>`` (see fmu_src.build.build_token)."""
    found = [m for m in sys.modules if re.fullmatch(rf"{mi}_[0-9a-f]{{12}}_{name}", m)]
    assert len(found) == 1, found
    return found[0]


def test_pythonfmu_globals_fault_without_the_compensation(fmu_dir, tmp_path):
    """Negative control: the same FMU with the compensation switched off."""
    src = fmu_dir / "CMMPlant_mid.fmu"
    dst = tmp_path / "CMMPlant_mid.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info.filename)
            if re.fullmatch(r"resources/CMMPlant_mid_[0-9a-f]{12}_slave\.py", info.filename):
                text = data.decode()
                assert "    SPEC = _FmuSpec" in text
                data = text.replace("    SPEC = _FmuSpec",
                                    "    KEEP_MODULE_GLOBALS = False\n    SPEC = _FmuSpec").encode()
            zout.writestr(info, data)
    runs = {}
    # the product FMU ("fixed") is instantiated 20 times in
    # test_many_instantiations_and_fmus_side_by_side
    for label, fmu in (("control", dst),):
        code = _INSTANTIATE_20.format(tests=str(Path(__file__).parent), fmu=str(fmu))
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           timeout=300)
        counts = [int(x) for x in r.stdout.split() if x.isdigit()]
        runs[label] = (r.returncode, "SURVIVED" in r.stdout, counts)
    code, survived, counts = runs["control"]
    # each fmi2Instantiate drops one reference: the globals are freed and the
    # next instantiation fails (or the process crashes)
    assert not survived, runs
    assert all(b == a - 1 for a, b in zip(counts, counts[1:])), runs


def test_ecos_cli_cpp_host(fmu_dir, tmp_path, ecos_cli):
    """The ``ecos`` command line of ecospy (a C++ host): no preload, clean environment.

    Its CSV has 6 decimals, so the comparison with the Python plant is to
    the CSV rounding (u = 0: the outputs are bias + seeded noise).
    """
    import csv

    ecos = ecos_cli
    env = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    r = subprocess.run([str(ecos), "simulate", "--path", str(fmu_dir / "CMMPlant_extended.fmu"),
                        "--stepSize", "0.0025", "--stopTime", "0.25", "--noParallel"],
                       capture_output=True, text=True, env=env, cwd=str(tmp_path), timeout=300)
    assert r.returncode == 0, (r.stdout + r.stderr)[-3000:]
    with open(tmp_path / "CMMPlant_extended.csv", newline="") as fh:
        rows = list(csv.reader(fh, skipinitialspace=True))
    head = rows[0]
    col = {h.split("::")[-1].split("[")[0]: i for i, h in enumerate(head)}
    data = np.array([[float(x) for x in row] for row in rows[1:]])
    n = len(data) - 1
    assert n >= 90
    plant = CMMPlant(PlantParameters(arm_extension=PRESETS["extended"]))
    ref = [tuple(plant.outputs())] + [tuple(plant.step(0.0, H)) for _ in range(n)]
    ref = np.array(ref)
    assert np.allclose(data[:, 1], np.arange(n + 1) * H, atol=1e-12)
    for j, name in enumerate(OUTS):
        assert np.max(np.abs(data[:, col[name]] - ref[:, j])) <= 5.1e-7, name


def test_reset_restarts_from_the_start_values(fmu_dir):
    u = _u(80)
    f = Fmu(fmu_dir / "CMMPlant_retracted.fmu", "reset", params={"seed": 5})
    try:
        f.run(u)
        f.fmu.reset()  # pythonfmu re-creates the Python slave object
        f.fmu.setupExperiment(startTime=0.0)
        f.fmu.enterInitializationMode()
        f.fmu.exitInitializationMode()
        f.t = 0.0
        assert f.get("seed") == 0
        got = f.run(u)
    finally:
        f.close()
    ref = _python_run(PlantParameters(arm_extension=PRESETS["retracted"]), u, [H] * 80)
    assert np.array_equal(_bits(got), _bits(ref))


_LIBCOSIM_4 = r'''
import sys, json
import numpy as np
sys.path.insert(0, {tests!r})
from pathlib import Path
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimManipulator import CosimManipulator
from libcosimpy.CosimObserver import CosimObserver
from libcosimpy.CosimSlave import CosimLocalSlave
from fmpy import read_model_description
from test_fmu_plant import PLANTS, _python_run, _u, _bits, H
from plant_models import PRESETS, PlantParameters
log_output_level(CosimLogLevel.WARNING)
d = Path({dist!r})
ex = CosimExecution.from_step_size(step_size=2_500_000)
manip = CosimManipulator.create_override(); ex.add_manipulator(manipulator=manip)
obs = CosimObserver.create_last_value(); ex.add_observer(observer=obs)
slaves = {{}}
for n in PLANTS:
    slaves[n] = ex.add_local_slave(CosimLocalSlave(fmu_path=str(d / f"{{n}}.fmu"), instance_name=n))
md = read_model_description(str(d / "CMMPlant.fmu"))
vr = {{v.name: v.valueReference for v in md.modelVariables}}
u = _u(120)
rows = {{n: [] for n in PLANTS}}
for k in range(120):
    for n, s in slaves.items():
        manip.slave_real_values(s, [vr["u"]], [float(u[k])])
    assert ex.step()
    for n, s in slaves.items():
        rows[n].append(obs.last_real_values(s, [vr["y"], vr["velocity"], vr["position"]]))
for n in PLANTS:
    ext = PRESETS[n.split("_", 1)[1]] if "_" in n else PlantParameters().arm_extension
    ref = _python_run(PlantParameters(arm_extension=ext), u, [H] * 120)
    assert np.array_equal(_bits(rows[n]), _bits(ref)), n
print("LIBCOSIM-4-OK")
'''


def test_four_plant_fmus_in_one_libcosim_execution(fmu_dir):
    code = _LIBCOSIM_4.format(tests=str(Path(__file__).parent), dist=str(fmu_dir))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "LIBCOSIM-4-OK" in r.stdout
