"""The controller FMU through the FMI API in fmpy: equality, state, errors, bad samples.

Reference for every output: the Python ``controller.SupervisoryAdaptiveController``
built with the FMU's declared start values, in the same closed loop with the
Python plant (the FMU must equal it bit for bit).  State round trips, the
restore in a new process, rejected bytes, two instances and the fixed step
are checked by ``fmu_src.validate`` (the ``sac-fmu validate`` checks).
"""
from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from controller import SupervisoryAdaptiveController
from plant_models import PRESETS, CMMPlant, PlantParameters

pytestmark = pytest.mark.fmu

H = 0.0025
MI = "SupervisoryAdaptiveController"
_LOGS: list = []
_UNZIPPED: dict = {}


def _bits(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float64).view(np.uint64)


def motion(n: int) -> tuple:
    """u_ref and direction of a +X move, a stop, a -X move and a stop (n samples)."""
    k = np.arange(n)
    q = n // 4
    u_ref = np.where(k < 10, 0.0, np.where(k < q, 1.0, np.where(k < 2 * q, 0.0,
                     np.where(k < 3 * q, -1.0, 0.0))))
    direction = np.sign(u_ref).astype(int)
    return u_ref, direction


class Ctl:
    """fmpy FMU2Slave driver of the controller FMU, with captured log messages."""

    def __init__(self, path: Path, name: str, params: dict | None = None, init: bool = True):
        from fmpy import extract, read_model_description

        from fmu_src.master import instantiate_logged

        self.md = read_model_description(str(path))
        self.var = {v.name: v for v in self.md.modelVariables}
        self.name = name
        if str(path) not in _UNZIPPED:
            _UNZIPPED[str(path)] = extract(str(path))
        # one logger per process (fmpy's proxy): a shared list, filtered by instance
        self.fmu = instantiate_logged(self.md, _UNZIPPED[str(path)], name,
                                      lambda inst, status, msg: _LOGS.append((inst, status, msg)))
        self.t = 0.0
        if init:
            self.fmu.enterInitializationMode()
            for k, v in (params or {}).items():
                self.set(k, v)
            self.fmu.exitInitializationMode()
        self.outs = [v for v in self.md.modelVariables if v.causality == "output"]

    @property
    def logs(self) -> list:
        return [(st, m) for inst, st, m in _LOGS if inst == self.name]

    def set(self, name, value):
        v = self.var[name]
        if v.type == "Integer":
            self.fmu.setInteger([v.valueReference], [int(value)])
        elif v.type == "Boolean":
            self.fmu.setBoolean([v.valueReference], [bool(value)])
        else:
            self.fmu.setReal([v.valueReference], [float(value)])

    def get(self, name):
        v = self.var[name]
        f = {"Integer": self.fmu.getInteger, "Boolean": self.fmu.getBoolean,
             "Real": self.fmu.getReal}[v.type]
        return f([v.valueReference])[0]

    def step_status(self, y, u_ref, direction, h=H) -> int:
        """Set the inputs, doStep; the FMI status of doStep (no exception)."""
        self.set("y", y)
        self.set("u_ref", u_ref)
        self.set("direction", direction)
        return self._do_step(h)

    def _do_step(self, h) -> int:
        status = self._do_step_at(self.t, h)
        if status <= 1:
            self.t += h
        return status

    def _do_step_at(self, t, h) -> int:
        f = self.fmu._functions["fmi2DoStep"]  # the raw status (fmpy raises on > warning)
        return int(f(self.fmu.component, t, h, 1))

    def outputs(self) -> dict:
        return {v.name: self.get(v.name) for v in self.outs}

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


def start_parameters(md) -> dict:
    """The FMU's declared parameter start values, typed (an independent reading)."""
    out = {}
    for v in md.modelVariables:
        if v.causality != "parameter":
            continue
        s = v.start
        if v.type == "Real":
            out[v.name] = float(s)
        elif v.type == "Integer":
            out[v.name] = int(s)
        else:
            out[v.name] = s in (True, "true", "1", 1)
    return out


def flat(out: dict, n: int) -> dict:
    """Python controller outputs by FMI name (arrays padded with 0 to n)."""
    d = {k: v for k, v in out.items() if k not in ("a", "b", "loss")}
    for key, first in (("a", 1), ("b", 0), ("loss", 1)):
        vals = list(np.asarray(out[key], dtype=float)) + [0.0] * (n - len(out[key]))
        for i, x in enumerate(vals):
            d[f"{key}[{i + first}]"] = float(x)
    return d


def closed_loop(step, n: int, ext: float) -> list:
    """Python plant in the loop with a controller ``step(y, u_ref, d) -> dict`` (n samples).

    Plant step k uses the u computed at sample k-1 (one sample of computation
    delay, contract).
    """
    plant = CMMPlant(PlantParameters(arm_extension=ext))
    u_ref, direction = motion(n)
    y = float(plant.outputs().y)
    u = 0.0
    rows = []
    for k in range(n):
        out = step(y, float(u_ref[k]), int(direction[k]))
        rows.append(out)
        y = float(plant.step(u, H).y)
        u = out["u"]
    return rows


def test_fmu_in_closed_loop_equals_the_python_controller_bit_exactly(fmu_dir):
    n = 400
    f = Ctl(fmu_dir / f"{MI}.fmu", "loop")
    try:
        params = start_parameters(f.md)
        assert params["n_max"] == 8  # the build capacity
        cap = sum(1 for v in f.md.modelVariables if v.name.startswith("a["))

        def fmu_step(y, ur, d):
            assert f.step_status(y, ur, d) == 0
            return f.outputs()

        got = closed_loop(fmu_step, n, PRESETS["extended"])
    finally:
        f.close()
    py = SupervisoryAdaptiveController(**params)
    ref = [flat(o, cap) for o in closed_loop(py.step, n, PRESETS["extended"])]
    assert any(r["mode"] == 1 for r in ref) and any(abs(r["u_c"]) > 0 for r in ref)
    names = sorted(ref[0])
    assert set(names) == {v.name for v in f.outs}
    for name in names:
        a = np.array([float(r[name]) for r in got])
        b = np.array([float(r[name]) for r in ref])
        assert np.array_equal(_bits(a), _bits(b)), name


def test_validator_passes_on_the_controller(fmu_dir):
    from fmu_src.validate import validate_fmu_file

    report = validate_fmu_file(fmu_dir / f"{MI}.fmu")
    assert report.ok, report.summary()
    text = report.summary()
    for check in ("twice", "fresh instance", "new process", "corrupted", "two instances",
                  "sample period", "libcosim"):
        assert check in text, text


def test_bad_samples_are_skipped_with_a_warning_and_leave_no_trace(fmu_dir):
    """NaN/inf/huge y and u_ref, direction 2: warning, outputs held, later samples as without them."""
    n = 160
    bad = {30: (float("nan"), 1.0, 1), 31: (1.0, float("inf"), 1), 60: (1e300, 1.0, 1),
           61: (0.1, -1e7, 1), 90: (0.1, 1.0, 2), 91: (float("-inf"), 0.0, -5)}
    f = Ctl(fmu_dir / f"{MI}.fmu", "badin")
    try:
        cap = sum(1 for v in f.md.modelVariables if v.name.startswith("a["))
        got = []

        def fmu_step(y, ur, d):
            assert f.step_status(y, ur, d) == 0
            return f.outputs()

        def with_bad(y, ur, d):
            k = len(got)
            if k in bad:
                before = f.outputs()
                n0 = len(f.logs)
                assert f.step_status(*bad[k]) == 1  # fmi2Warning
                assert f.outputs() == before         # held, u never NaN
                msgs = [m for st, m in f.logs[n0:] if st == 1]
                shown = [repr(x) for x in bad[k] if not (abs(x) <= 1e6)][:1] or [repr(bad[k][2])]
                assert msgs and shown[0] in msgs[0] and "skipped" in msgs[0], f.logs[n0:]
            out = fmu_step(y, ur, d)
            got.append(out)
            return out

        closed_loop(with_bad, n, PRESETS["mid"])
    finally:
        f.close()
    py = SupervisoryAdaptiveController(**start_parameters(f.md))
    ref = [flat(o, cap) for o in closed_loop(py.step, n, PRESETS["mid"])]
    for name in ref[0]:
        assert np.array_equal(_bits([float(r[name]) for r in got]),
                              _bits([float(r[name]) for r in ref])), name


def test_python_controller_step_rejects_non_finite_input_without_state_change():
    from fmu_src import state_codec

    c = SupervisoryAdaptiveController(n_max=4, n_init=2)
    for k in range(30):
        c.step(0.01 * k, 1.0, 1)
    before = state_codec.encode_state(c.get_state(), "x", "y")
    for args in ((float("nan"), 0.0, 1), (0.0, float("inf"), 1), (0.0, 0.0, 2)):
        with pytest.raises(ValueError):
            c.step(*args)
        assert state_codec.encode_state(c.get_state(), "x", "y") == before


@pytest.mark.parametrize("params, names", [
    ({"forgetting": 0.0}, ["forgetting"]),                 # exclusive bound (0, 1]
    ({"n_max": 4, "n_init": 6}, ["n_init", "n_max"]),       # cross-check
    ({"order_window": 12}, ["order_window"]),               # too short for order 8
    ({"u_min": 5.0, "u_max": 1.0}, ["u_min", "u_max"]),
])
def test_bad_parameter_sets_are_rejected_at_exit_initialization(fmu_dir, params, names):
    from fmpy.fmi1 import FMICallException

    f = Ctl(fmu_dir / f"{MI}.fmu", f"badp{len(_LOGS)}", init=False)
    try:
        f.fmu.enterInitializationMode()
        for k, v in params.items():
            f.set(k, v)  # accepted one by one (within the declared ranges)
        n0 = len(f.logs)
        with pytest.raises(FMICallException) as exc:
            f.fmu.exitInitializationMode()
        assert exc.value.status == 3
        errs = [m for st, m in f.logs[n0:] if st == 3]
        assert errs and all(name in errs[0] for name in names), errs
        # the reference: the controller's own validation rejects the same set
        with pytest.raises((ValueError, TypeError)):
            SupervisoryAdaptiveController(**{**start_parameters(f.md), **params})
        with pytest.raises(FMICallException):  # no model: no step
            f.fmu.doStep(0.0, H)
    finally:
        f.close()


def test_out_of_range_values_and_fmi_order_errors_return_error_status(fmu_dir):
    from fmpy.fmi1 import FMICallException

    f = Ctl(fmu_dir / f"{MI}.fmu", "order", init=False)
    try:
        # doStep before initialization
        n0 = len(f.logs)
        with pytest.raises(FMICallException) as exc:
            f.fmu.doStep(0.0, H)
        assert exc.value.status == 3
        assert any(st == 3 and "exitInitializationMode" in m for st, m in f.logs[n0:])
        f.fmu.enterInitializationMode()
        # beyond the declared range: rejected by the setter itself
        for name, value in (("forgetting", 1.2), ("control_weight", -1.0), ("n_max", 99)):
            n0 = len(f.logs)
            with pytest.raises(FMICallException) as exc:
                f.set(name, value)
            assert exc.value.status == 3
            assert any(st == 3 and name in m and repr(value) in m for st, m in f.logs[n0:])
        f.fmu.exitInitializationMode()
        start = start_parameters(f.md)
        assert f.get("forgetting") == start["forgetting"]
        # a fixed parameter after initialization
        n0 = len(f.logs)
        with pytest.raises(FMICallException) as exc:
            f.set("horizon", 3)
        assert exc.value.status == 3
        assert any(st == 3 and "horizon" in m and "fixed" in m for st, m in f.logs[n0:])
        assert f.get("horizon") == start["horizon"]
        # a step other than the sample period names both values
        n0 = len(f.logs)
        with pytest.raises(FMICallException):
            f.fmu.doStep(0.0, 0.001)
        assert any("0.001" in m and "0.0025" in m for _, m in f.logs[n0:])
        # the instance keeps working and equals a fresh Python controller
        py = SupervisoryAdaptiveController(**start)
        for k in range(20):
            assert f.step_status(0.01 * k, 1.0, 1) == 0
            ref = py.step(0.01 * k, 1.0, 1)
            assert f.get("u") == ref["u"]
        # outputs of the last step read with the wrong type or an unknown reference
        # (getReal's fast path falls back to the checked one): error status, named
        for get, vr, text in ((f.fmu.getReal, f.var["mode"].valueReference, "not a Real"),
                              (f.fmu.getInteger, f.var["u"].valueReference, "not a Integer"),
                              (f.fmu.getReal, 10 ** 6, "1000000")):
            n0 = len(f.logs)
            with pytest.raises(FMICallException):
                get([vr])
            assert any(st == 3 and text in m for st, m in f.logs[n0:]), f.logs[n0:]
        # after accepted steps (doStep's fast path for a repeated step size): a
        # different step size, a wrong time and a step after terminate are refused
        for t, h, text in ((f.t, 0.001, "0.001"), (f.t + H, H, "currentCommunicationPoint")):
            n0 = len(f.logs)
            assert f._do_step_at(t, h) == 3
            assert any(st == 3 and text in m for st, m in f.logs[n0:])
        assert f.step_status(0.2, 1.0, 1) == 0
        assert f.get("u") == py.step(0.2, 1.0, 1)["u"]
        f.fmu.terminate()
        n0 = len(f.logs)
        assert f._do_step_at(f.t, H) == 3
        assert any(st == 3 and "terminated" in m for st, m in f.logs[n0:])
    finally:
        f.fmu.freeInstance()


def test_fuzzed_state_bytes_never_crash_and_leave_the_state(fmu_dir):
    from fmpy.fmi1 import FMICallException
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    f = Ctl(fmu_dir / f"{MI}.fmu", "fuzz")
    try:
        for k in range(40):
            f.step_status(0.01 * k, 1.0, 1)
        state = f.fmu.getFMUstate()
        raw = bytes(f.fmu.serializeFMUstate(state))
        after_ref = None

        @settings(max_examples=40, deadline=None, database=None,
                  suppress_health_check=list(HealthCheck))
        @given(pos=st.integers(0, len(raw) - 1), xor=st.integers(1, 255),
               cut=st.integers(0, len(raw)), junk=st.binary(max_size=64))
        def check(pos, xor, cut, junk):
            for blob in (raw[:pos] + bytes([raw[pos] ^ xor]) + raw[pos + 1:], raw[:cut] + junk):
                if blob == raw:
                    continue
                with pytest.raises(FMICallException):
                    f.fmu.deSerializeFMUstate(blob)

        check()
        f.fmu.setFMUstate(state)
        t = f.t
        f.step_status(0.3, 1.0, 1)
        after = f.get("u")
        f.fmu.setFMUstate(state)
        f.t = t
        f.step_status(0.3, 1.0, 1)
        assert f.get("u") == after
        f.fmu.freeFMUstate(state)
    finally:
        f.close()


def test_build_capacity_n_max_12_from_the_command_line(tmp_path):
    """``sac-fmu build --n-max 12``: 12 coefficients of each kind, runs equal to Python."""
    out = tmp_path / "dist12"
    r = subprocess.run([sys.executable, "-m", "sac_fmu.cli", "build", "--out", str(out),
                        "--n-max", "12"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    path = out / f"{MI}.fmu"
    with zipfile.ZipFile(path) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    names = [sv.get("name") for sv in root.iter("ScalarVariable")]
    for key, first in (("a", 1), ("b", 0), ("loss", 1)):
        assert [n for n in names if n.startswith(key + "[")] == \
            [f"{key}[{i}]" for i in range(first, first + 12)]
    nmax = next(sv for sv in root.iter("ScalarVariable") if sv.get("name") == "n_max")
    assert nmax.find("Integer").get("start") == "12" and nmax.find("Integer").get("max") == "12"
    # run in a fresh process: this one has the n_max = 8 build loaded (two
    # builds in one process are the build test's concern, fmu_src.build.build_token)
    code = _CAP12.format(tests=str(Path(__file__).parent), path=str(path))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and "CAP12-OK" in r.stdout, (r.stdout + r.stderr)[-3000:]


_CAP12 = r'''
import sys
sys.path.insert(0, {tests!r})
import numpy as np
from pathlib import Path
from test_fmu_controller import Ctl, SupervisoryAdaptiveController, start_parameters, motion, flat, _bits
f = Ctl(Path({path!r}), "cap12")
py = SupervisoryAdaptiveController(**start_parameters(f.md))
assert py.params.n_max == 12
u_ref, d = motion(120)
for k in range(120):
    y = 0.2 * np.sin(0.3 * k)
    assert f.step_status(y, float(u_ref[k]), int(d[k])) == 0
    ref = flat(py.step(y, float(u_ref[k]), int(d[k])), 12)
got = f.outputs()
bad = [n for n in ref if _bits(got[n]) != _bits(ref[n])]
assert not bad, bad
f.close()
print("CAP12-OK")
'''


def test_error_status_in_two_extractions_of_the_fmu_in_one_process(fmu_dir):
    """fmpy and libcosim each extract the FMU: two loaded forwarders, one Python module.

    Each instance must report its errors to its own forwarder (else its
    calls would return fmi2OK / fmi2Discard instead of fmi2Error).
    """
    from fmpy import extract
    from fmpy.fmi1 import FMICallException

    path = fmu_dir / f"{MI}.fmu"
    insts = []
    try:
        for i in range(2):
            _UNZIPPED[str(path)] = extract(str(path))  # a new folder each time
            insts.append(Ctl(path, f"twodirs{i}"))
        assert insts[0].fmu.unzipDirectory != insts[1].fmu.unzipDirectory
        for f in insts:
            with pytest.raises(FMICallException) as exc:
                f.set("horizon", 3)  # fixed parameter after initialization
            assert exc.value.status == 3
            with pytest.raises(FMICallException) as exc:
                f.fmu.deSerializeFMUstate(b"not a state" * 8)
            assert exc.value.status == 3
            with pytest.raises(FMICallException) as exc:
                f.fmu.doStep(0.0, 1.5 * H)  # not a whole multiple
            assert exc.value.status == 3
    finally:
        for f in insts:
            f.close()
