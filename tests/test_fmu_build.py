"""Building the FMUs: files, modelDescription, documentation, state codec, validator.

References: the registry of FMU specs (``fmu_src.build.fmu_specs``) for the
list of FMUs; ``plant_models.PlantParameters`` defaults and ``PRESETS`` for
the start values; ``fmpy.validation.validate_fmu`` for the FMI schema and
rules; the FMI 2.0 standard for the attributes required here; numpy's own
bytes for the codec's bit-exactness.
"""
from __future__ import annotations

import math
import struct
import xml.etree.ElementTree as ET
import re
import zipfile
from pathlib import Path

import numpy as np
import pytest

from fmu_src import state_codec
from fmu_src.build import _rewrite_imports, fmu_specs
from fmu_src.fmi_base import UNIT_DEFINITIONS, FmuSpec, VarSpec
from plant_models import PRESETS, PlantParameters

pytestmark = pytest.mark.fmu

PLANTS = ["CMMPlant"] + [f"CMMPlant_{p}" for p in PRESETS]


def _md(fmu: Path) -> ET.Element:
    with zipfile.ZipFile(fmu) as z:
        return ET.fromstring(z.read("modelDescription.xml"))


def test_build_all_builds_every_registered_fmu(fmu_dir):
    expected = {s.model_identifier for s in fmu_specs(8)}
    assert set(PLANTS) <= expected
    built = {p.stem for p in fmu_dir.glob("*.fmu")}
    assert built == expected
    for stem in built:
        md = _md(fmu_dir / f"{stem}.fmu")
        # modelIdentifier = model name = file stem; binary named after it
        assert md.get("modelName") == stem
        assert md.find("CoSimulation").get("modelIdentifier") == stem
        with zipfile.ZipFile(fmu_dir / f"{stem}.fmu") as z:
            assert f"binaries/linux64/{stem}.so" in z.namelist()


@pytest.mark.parametrize("name", PLANTS)
def test_fmpy_validation_reports_no_problem(fmu_dir, name):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(fmu_dir / f"{name}.fmu")) == []


@pytest.mark.parametrize("name", PLANTS)
def test_model_description_units_descriptions_structure(fmu_dir, name):
    md = _md(fmu_dir / f"{name}.fmu")
    cs = md.find("CoSimulation")
    assert cs.get("canGetAndSetFMUstate") == "true"
    assert cs.get("canSerializeFMUstate") == "true"
    assert cs.get("canHandleVariableCommunicationStepSize") == "true"  # plant: any h > 0
    assert float(md.find("DefaultExperiment").get("stepSize")) == 0.0025
    units = {u.get("name") for u in md.find("UnitDefinitions")}
    svs = list(md.find("ModelVariables"))
    for sv in svs:
        assert sv.get("description"), sv.get("name")
        assert sv.get("variability"), sv.get("name")
        real = sv.find("Real")
        if real is not None:
            assert real.get("unit") in units, sv.get("name")
    # every unit used is defined with its SI exponents
    for u in md.find("UnitDefinitions"):
        base = u.find("BaseUnit")
        exps = {k: v for k, v in UNIT_DEFINITIONS[u.get("name")].items() if k != "factor"}
        assert {k: int(v) for k, v in base.attrib.items() if k != "factor"} == exps
    by_name = {sv.get("name"): (i + 1, sv) for i, sv in enumerate(svs)}
    assert {"u", "y", "velocity", "position", "arm_extension", "noise_std", "sensor_bias",
            "seed"} <= set(by_name)
    assert by_name["u"][1].get("causality") == "input"
    assert by_name["u"][1].find("Real").get("unit") == "V"
    assert by_name["y"][1].find("Real").get("unit") == "V"
    assert by_name["velocity"][1].find("Real").get("unit") == "m/s"
    assert by_name["position"][1].find("Real").get("unit") == "m"
    assert by_name["arm_extension"][1].get("variability") == "tunable"
    assert by_name["seed"][1].get("variability") == "fixed"
    assert by_name["seed"][1].find("Integer") is not None
    outputs = sorted(i for i, sv in by_name.values() if sv.get("causality") == "output")
    ms = md.find("ModelStructure")
    assert sorted(int(u.get("index")) for u in ms.find("Outputs")) == outputs
    assert sorted(int(u.get("index")) for u in ms.find("InitialUnknowns")) == outputs
    # start values: bit-exact PlantParameters defaults, arm_extension preset
    # (every parameter by its FMI name: per-mode fields as field[1].., filter_type as its code)
    defaults = PlantParameters().to_fmi()
    for fmi_name, value in defaults.items():
        if fmi_name != "arm_extension":
            el = list(by_name[fmi_name][1])[0]
            assert type(value)(el.get("start")) == value, fmi_name
    ext = float(by_name["arm_extension"][1].find("Real").get("start"))
    preset = name.split("_", 1)[1] if "_" in name else None
    assert ext == (PRESETS[preset] if preset else defaults["arm_extension"])


@pytest.mark.parametrize("name", PLANTS)
def test_documentation_page_lists_every_variable(fmu_dir, name):
    with zipfile.ZipFile(fmu_dir / f"{name}.fmu") as z:
        html = z.read("documentation/index.html").decode("utf-8")
    names = [sv.get("name") for sv in _md(fmu_dir / f"{name}.fmu").find("ModelVariables")]
    for n in names:
        assert f"<td>{n}</td>" in html


def test_module_names_are_unique_per_fmu(fmu_dir):
    """PythonFMU #228: FMUs in one process share Python modules by name."""
    seen: dict = {}
    packages = {s.model_identifier: s.packages for s in fmu_specs(8)}
    assert packages["CMMPlant"] == ("plant_models",)
    for fmu in sorted(fmu_dir.glob("*.fmu")):
        with zipfile.ZipFile(fmu) as z:
            names = z.namelist()
            slave = z.read("resources/slavemodule.txt").decode().strip()
        top = {n.split("/")[1].removesuffix(".py") for n in names
               if n.startswith("resources/") and n.count("/") >= 1}
        top -= {"slavemodule.txt", "pythonfmu"}  # pythonfmu: the same 0.7.0 copy in all
        assert re.fullmatch(rf"{fmu.stem}_[0-9a-f]{{12}}_slave", slave), slave
        for t in top:
            assert t.startswith(fmu.stem + "_"), t
            assert t not in seen, (t, fmu.name, seen.get(t))
            seen[t] = fmu.name
        # the project packages are bundled (no dependency on the checkout)
        for pkg in packages[fmu.stem]:
            assert f"resources/{fmu.stem}_vendor/{pkg}/__init__.py" in names


def test_build_token_separates_builds_of_one_fmu():
    """Two builds of one FMU (another capacity, other code) get other module names.

    Found in CI: a session that loaded the controller FMU of one build and then
    that of another (capacity 12) ran the first build's modules in the second.
    """
    from fmu_src.build import build_token

    by = {n: {s.model_identifier: s for s in fmu_specs(n)} for n in (8, 12)}
    ctl = "SupervisoryAdaptiveController"
    assert build_token(by[8][ctl]) == build_token(by[8][ctl])
    assert build_token(by[8][ctl]) != build_token(by[12][ctl])
    # the plant FMUs do not depend on the controller's capacity
    assert build_token(by[8]["CMMPlant"]) == build_token(by[12]["CMMPlant"])


def test_binary_is_patched_for_non_python_hosts(fmu_dir):
    import subprocess
    import shutil
    import sys

    pe = Path(sys.executable).parent / "patchelf"
    if not pe.is_file() or shutil.which("gcc") is None:
        pytest.skip("patchelf or gcc not available: FMUs work in Python hosts only")
    # the pythonfmu binary sits behind the status forwarder (FmuSpec.error_status)
    inner = "binaries/linux64/libCMMPlant_mid_pythonfmu.so"
    with zipfile.ZipFile(fmu_dir / "CMMPlant_mid.fmu") as z:
        assert "binaries/linux64/CMMPlant_mid.so" in z.namelist()
        z.extract(inner, fmu_dir / "x")
        assert "binaries/linux64/libCMMPlant_mid_pyload.so" in z.namelist()
    so = fmu_dir / "x" / inner
    needed = subprocess.run([pe, "--print-needed", so], capture_output=True, text=True).stdout
    rpath = subprocess.run([pe, "--print-rpath", so], capture_output=True, text=True).stdout
    assert "libCMMPlant_mid_pyload.so" in needed.split()
    assert rpath.strip() == "$ORIGIN"


# the presets share all code with CMMPlant: validate two of the four (time budget)
@pytest.mark.parametrize("name", ["CMMPlant", "CMMPlant_retracted"])
def test_validator_passes(fmu_dir, name):
    from fmu_src.validate import validate_fmu_file

    report = validate_fmu_file(fmu_dir / f"{name}.fmu")
    assert report.ok, report.summary()
    assert {c.name.split(" ")[0] for c in report.checks} >= {
        "fmpy.validation.validate_fmu", "getFMUstate/setFMUstate:", "libcosim"}


def test_validator_reports_a_broken_file(tmp_path):
    from fmu_src.validate import validate_fmu_file

    bad = tmp_path / "Broken.fmu"
    bad.write_bytes(b"not a zip file")
    report = validate_fmu_file(bad)
    assert not report.ok
    assert "FAIL" in report.summary()


# ------------------------------------------------------------------ import rewriting
def test_rewrite_imports_of_bundled_helpers():
    src = ("from fmu_src import state_codec as _codec\nfrom fmu_src.fmi_base import A, B\n"
           "    from fmu_src import fmi_base\n")
    out = _rewrite_imports(src, "X_")
    assert out == ("import X_state_codec as _codec\nfrom X_fmi_base import A, B\n"
                   "    import X_fmi_base as fmi_base\n")
    with pytest.raises(ValueError):
        _rewrite_imports("import fmu_src.build\n", "X_")


# ------------------------------------------------------------------ variable table
def test_varspec_validation_names_the_problem():
    with pytest.raises(ValueError, match="needs a unit"):
        VarSpec("x", "Real", "output", "continuous", "d")
    with pytest.raises(ValueError, match="fixed or tunable"):
        VarSpec("p", "Real", "parameter", "continuous", "d", start=1.0, unit="1")
    with pytest.raises(ValueError, match="needs a start"):
        VarSpec("p", "Real", "parameter", "fixed", "d", unit="1")
    with pytest.raises(ValueError, match="description"):
        VarSpec("p", "Real", "input", "continuous", "", start=0.0, unit="V")
    v = VarSpec("p", "Real", "parameter", "fixed", "d", start=0.5, unit="1", min=0.0, max=1.0)
    with pytest.raises(ValueError, match=r"p must be <= 1.0, got 1.5"):
        v.check_value(1.5)
    with pytest.raises(ValueError, match="finite"):
        v.check_value(math.nan)


def test_fmu_spec_json_round_trip_is_exact():
    spec = fmu_specs(8)[0]
    back = FmuSpec.from_json(spec.to_json())
    assert back == spec
    assert back.fingerprint == spec.fingerprint and back.guid == spec.guid


# ------------------------------------------------------------------ state codec
def _sample_state() -> dict:
    rng = np.random.default_rng(3)
    return {
        "f": 0.1, "neg0": -0.0, "inf": math.inf, "nan": math.nan, "tiny": 5e-324,
        "big": 2 ** 130 + 7, "neg": -12, "flag": True, "none": None, "s": "ü-text",
        "a64": rng.standard_normal((3, 4)), "a32": rng.standard_normal(5).astype(np.float32),
        "ai": np.arange(6, dtype=np.int64).reshape(2, 3), "ab": np.array([True, False]),
        "empty": np.zeros((0, 3)), "fortran": np.asfortranarray(rng.standard_normal((2, 3))),
        "np_scalars": [np.float64(1.5), np.int64(-3), np.bool_(True), np.float32(0.25)],
        "nested": {"deep": {"x": (1, 2.5, "z")}},
    }


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray):
        return (isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape
                and a.tobytes() == np.ascontiguousarray(b).tobytes()
                and np.ascontiguousarray(a).tobytes() == np.ascontiguousarray(b).tobytes())
    if isinstance(a, np.generic):
        return type(a) is type(b) and a.tobytes() == b.tobytes()
    if isinstance(a, float):
        return isinstance(b, float) and struct.pack("<d", a) == struct.pack("<d", b)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(map(_same, a, b))
    return type(a) is type(b) and a == b


def test_codec_round_trip_is_bit_exact_and_deterministic():
    st = _sample_state()
    raw = state_codec.encode_state(st, "M", "fp")
    assert raw == state_codec.encode_state(_sample_state(), "M", "fp")
    back = state_codec.decode_state(raw, "M", "fp")
    for k in st:
        if k == "fortran":
            assert np.array_equal(back[k], st[k]) and back[k].dtype == st[k].dtype
        else:
            assert _same(st[k], back[k]), k
    assert back["a64"].flags.writeable and back["a64"].flags.owndata
    assert b"pickle" not in raw and raw.startswith(state_codec.MAGIC)


def test_codec_rejects_foreign_corrupted_and_unsupported():
    raw = state_codec.encode_state({"x": np.arange(3.0)}, "M", "fp")
    with pytest.raises(state_codec.StateCodecError, match="belongs to model 'M'"):
        state_codec.decode_state(raw, "N", "fp")
    with pytest.raises(state_codec.StateCodecError, match="fingerprint"):
        state_codec.decode_state(raw, "M", "other")
    for i in (0, 9, len(raw) // 2, len(raw) - 1):
        bad = bytearray(raw)
        bad[i] ^= 0x01
        with pytest.raises(state_codec.StateCodecError):
            state_codec.decode_state(bytes(bad), "M", "fp")
    for n in (0, 5, len(raw) - 1):
        with pytest.raises(state_codec.StateCodecError):
            state_codec.decode_state(raw[:n], "M", "fp")
    with pytest.raises(state_codec.StateCodecError, match="object"):
        state_codec.encode_state({"o": np.array([object()])}, "M", "fp")
    with pytest.raises(state_codec.StateCodecError, match="dict key"):
        state_codec.encode_state({"d": {1: 2}}, "M", "fp")
    with pytest.raises(state_codec.StateCodecError, match="not serializable"):
        state_codec.encode_state({"s": {1, 2}}, "M", "fp")


# ------------------------------------------------------------------ generic machinery
# A toy adapter with what the controller FMU needs: a fixed step, array
# names, Integer and Boolean inputs/outputs, a nested state with numpy
# scalars, arrays and bools.
_TOY_ADAPTER = '''
"""Toy adapter for the tests of the generic FMU machinery."""
import numpy as np

from fmu_src.fmi_base import FmuSpec, ThinSlave, VarSpec


class Toy:
    def __init__(self, gain):
        self.gain = gain
        self.s = 0.0
        self.hist = np.zeros(2)
        self.count = np.int64(0)
        self.flag = False

    def step(self, x, direction, hold):
        if x > 100.0:
            raise RuntimeError("toy overflow")
        if not hold:
            self.s += self.gain * x * direction
        self.hist = np.roll(self.hist, 1)  # new array; the old one must not alias
        self.hist[0] = self.s
        self.count += 1
        self.flag = bool(self.s > 0)

    def get_state(self):
        return {"acc": {"s": self.s, "hist": self.hist.copy()}, "count": self.count,
                "flag": self.flag}

    def set_state(self, st):
        self.s = float(st["acc"]["s"])
        self.hist = np.array(st["acc"]["hist"], dtype=float)
        self.count = np.int64(st["count"])
        self.flag = bool(st["flag"])


class ToySlave(ThinSlave):
    def _build_model(self, params):
        return Toy(params["gain"])

    def _model_outputs(self, m):
        return {"s": m.s, "a[1]": float(m.hist[0]), "a[2]": float(m.hist[1]),
                "count": int(m.count), "positive": m.flag}

    def _model_step(self, m, inputs, t, h):
        m.step(inputs["x"], inputs["direction"], inputs["hold"])
        return self._model_outputs(m)
'''


def _toy_spec() -> FmuSpec:
    v = VarSpec
    return FmuSpec(
        "ToyFixedStep", "toy accumulator", (
            v("x", "Real", "input", "continuous", "input signal", start=0.0, unit="V"),
            v("direction", "Integer", "input", "discrete", "sign", start=1, unit="1",
              min=-1, max=1),
            v("hold", "Boolean", "input", "discrete", "freeze the sum", start=False, unit="1"),
            v("s", "Real", "output", "discrete", "sum", unit="V"),
            v("a[1]", "Real", "output", "discrete", "newest sum", unit="V"),
            v("a[2]", "Real", "output", "discrete", "previous sum", unit="V"),
            v("count", "Integer", "output", "discrete", "steps", unit="1"),
            v("positive", "Boolean", "output", "discrete", "sum > 0", unit="1"),
            v("gain", "Real", "parameter", "fixed", "gain", start=0.5, unit="1"),
        ), adapter_module="toy_adapter", adapter_class="ToySlave", fixed_step=True,
        sample_period=0.0025)


@pytest.fixture(scope="module")
def toy_fmu(tmp_path_factory) -> Path:
    import subprocess
    import sys

    d = tmp_path_factory.mktemp("toy")
    (d / "toy_adapter.py").write_text(_TOY_ADAPTER)
    code = ("import sys; from pathlib import Path; sys.path.insert(0, %r)\n"
            "from test_fmu_build import _toy_spec\nfrom fmu_src.build import build_fmu\n"
            "print(build_fmu(_toy_spec(), Path(%r), adapter_dir=Path(%r)))"
            % (str(Path(__file__).parent), str(d), str(d)))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return d / "ToyFixedStep.fmu"


def test_toy_fmu_fixed_step_arrays_and_nested_state(toy_fmu):
    from fmpy.fmi1 import FMICallException
    from fmpy.validation import validate_fmu

    from test_fmu_plant import Fmu

    assert validate_fmu(str(toy_fmu)) == []
    md = _md(toy_fmu)
    assert md.find("CoSimulation").get("canHandleVariableCommunicationStepSize") == "false"
    f = Fmu(toy_fmu, "toy")
    vr = f.vr
    xs = [0.5, -1.0, 2.0, 0.25, 1.5, -0.75]
    dirs = [1, 1, -1, 0, 1, -1]
    holds = [False, False, False, True, False, False]

    def step(k):
        f.fmu.setReal([vr["x"]], [xs[k]])
        f.fmu.setInteger([vr["direction"]], [dirs[k]])
        f.fmu.setBoolean([vr["hold"]], [holds[k]])
        f.fmu.doStep(k * 0.0025, 0.0025)
        return (f.fmu.getReal([vr["s"], vr["a[1]"], vr["a[2]"]]),
                f.fmu.getInteger([vr["count"]])[0], f.fmu.getBoolean([vr["positive"]])[0])

    try:
        # a step other than the sample period is refused, naming both values
        n0 = len(f.logs)
        with pytest.raises(FMICallException):
            f.fmu.doStep(0.0, 0.005)
        assert any("0.005" in m and "0.0025" in m for _, m in f.logs[n0:])
        # an exception inside the model does not cross the FMI boundary
        # (pythonfmu would turn it into fmi2Fatal and free the instance):
        # logged, doStep refused with fmi2Discard, the instance keeps working
        n0 = len(f.logs)
        f.fmu.setReal([vr["x"]], [1000.0])
        with pytest.raises(FMICallException) as exc:
            f.fmu.doStep(0.0, 0.0025)
        assert exc.value.status == 2
        assert any(st == 3 and "toy overflow" in m for st, m in f.logs[n0:])
        out = [step(k) for k in range(3)]
        st = f.fmu.getFMUstate()
        raw = bytes(f.fmu.serializeFMUstate(st))
        tail = [step(k) for k in range(3, 6)]
        f.fmu.setFMUstate(st)
        again = [step(k) for k in range(3, 6)]
        s2 = f.fmu.deSerializeFMUstate(raw)
        f.fmu.setFMUstate(s2)
        again2 = [step(k) for k in range(3, 6)]
    finally:
        f.close()
    # independent reference: the recurrence written out
    s, prev, ref = 0.0, 0.0, []
    for k in range(6):
        if not holds[k]:
            s += 0.5 * xs[k] * dirs[k]
        ref.append(([s, s, prev], k + 1, s > 0))
        prev = s
    assert out + tail == ref
    assert again == tail and again2 == tail


def test_toy_fmu_passes_the_validator(toy_fmu):
    from fmu_src.validate import validate_fmu_file

    report = validate_fmu_file(toy_fmu)
    assert report.ok, report.summary()


def test_build_without_gcc_warns_and_still_builds(tmp_path, monkeypatch):
    from fmpy.validation import validate_fmu

    from fmu_src.build import build_all

    monkeypatch.setenv("PATH", str(tmp_path / "empty"))  # no gcc, no cc
    with pytest.warns(UserWarning, match="Python hosts"):
        paths = build_all(tmp_path / "dist")
    assert {p.stem for p in paths} >= set(PLANTS)
    with zipfile.ZipFile(tmp_path / "dist" / "CMMPlant.fmu") as z:
        assert not any("pyload" in n for n in z.namelist())
    assert validate_fmu(str(tmp_path / "dist" / "CMMPlant.fmu")) == []
