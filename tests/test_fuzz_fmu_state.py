"""Fuzzed bytes into ``fmi2DeSerializeFMUstate`` of the built FMUs, through fmpy, in a subprocess.

For the plant FMU ``CMMPlant.fmu`` and the controller FMU
``SupervisoryAdaptiveController.fmu`` (when the registry builds it), a child
process instantiates the FMU, steps it, takes a state ``S0`` and records the
outputs of the next steps from ``S0`` (the reference), rewinds to ``S0``, and
then feeds 300 byte strings that are not a state of that FMU to
``deSerializeFMUstate`` (and, when that call accepts them, to
``setFMUstate``): random bytes, the magic followed by random bytes, the
serialized ``S0`` with bit flips, truncated, extended, with bytes inserted or
deleted, a state of the other FMU, payload mutations re-signed with a valid
SHA-256 (so the decoder's structural checks are reached: structural
characters swapped, which never leave a valid state, and characters of values
changed, which sometimes do: such an accepted state is a valid state of the
FMU and is rewound at once), payloads known to
escape the codec as other exceptions (``tests/test_properties.py``), and
well-formed codec states with wrong contents (a key dropped, an array of the
wrong shape, a wrong type).

Checked (the references are the FMU's own outputs before the fuzzing):

* the child process exits normally (a crash of the FMU fails the test);
* every 50 byte strings, and after all of them, the instance still steps
  with exactly the outputs recorded from ``S0``: nothing was changed by the
  rejected bytes, and a valid ``setFMUstate(S0)`` still works;
* (the interface contract: "Bytes that are not a state of this FMU are rejected
  with a non-OK status") each byte string gets a non-OK status from
  ``deSerializeFMUstate`` or ``setFMUstate``.
"""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

N_BLOBS = 300

_CHILD = textwrap.dedent(r'''
import hashlib, json, struct, sys
import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from fmu_src import state_codec as sc

path, other_path, n_blobs = sys.argv[1], sys.argv[2], int(sys.argv[3])
H = 0.0025


class Inst:
    def __init__(self, path, name):
        self.md = read_model_description(path)
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.f = FMU2Slave(guid=self.md.guid, unzipDirectory=extract(path),
                           modelIdentifier=self.md.coSimulation.modelIdentifier,
                           instanceName=name)
        self.f.instantiate()
        self.f.setupExperiment(startTime=0.0)
        self.f.enterInitializationMode()
        self.f.exitInitializationMode()
        self.t = 0.0
        self.inputs = [v for v in self.md.modelVariables if v.causality == "input"]
        self.outs = [v.valueReference for v in self.md.modelVariables
                     if v.causality == "output" and v.type == "Real"]

    def step(self, k):
        """Set the inputs of sample k (deterministic), step; returns the Real outputs."""
        for v in self.inputs:
            if v.type == "Real":
                self.f.setReal([v.valueReference], [0.3 * np.sin(0.2 * k) + (0.5 if v.name == "u_ref" else 0.0)])
            elif v.type == "Integer":
                self.f.setInteger([v.valueReference], [1 if (k // 40) % 2 == 0 else -1])
        self.f.doStep(self.t, H)
        self.t += H
        return [float(x) for x in self.f.getReal(self.outs)]


def header(raw):
    pos = len(sc.MAGIC) + 2
    fields = []
    for _ in range(2):
        (n,) = struct.unpack_from(">H", raw, pos)
        fields.append(raw[pos + 2:pos + 2 + n].decode())
        pos += 2 + n
    return fields[0], fields[1], raw[pos + 8:-32]


def signed(payload, mid, fp):
    body = (sc.MAGIC + struct.pack(">H", sc.FORMAT_VERSION) + struct.pack(">H", len(mid))
            + mid.encode() + struct.pack(">H", len(fp)) + fp.encode()
            + struct.pack(">Q", len(payload)) + payload)
    return body + hashlib.sha256(body).digest()


inst = Inst(path, "fuzz")
k = 0
for _ in range(60):
    inst.step(k); k += 1
s0 = inst.f.getFMUstate()
t0, k0 = inst.t, k
raw = bytes(inst.f.serializeFMUstate(s0))
ref = [inst.step(k0 + i) for i in range(20)]
inst.f.setFMUstate(s0); inst.t = t0

other = Inst(other_path, "other")
for i in range(10):
    other.step(i)
foreign = bytes(other.f.serializeFMUstate(other.f.getFMUstate()))
other.f.terminate(); other.f.freeInstance()

mid, fp, payload = header(raw)
state = sc.decode_state(raw, mid, fp)
rng = np.random.default_rng(20261213)


def rand_bytes(n):
    return rng.integers(0, 256, n, dtype=np.uint8).tobytes()


def wrong_contents(i):
    st = json.loads(json.dumps(list(state)))   # key names
    s = dict(state)
    key = st[i % len(st)]
    kind = (i // len(st)) % 3
    if kind == 0:
        del s[key]
    elif kind == 1:
        s[key] = np.zeros((3, 7, 2))
    else:
        s[key] = "not a value"
    return sc.encode_state(s, mid, fp)


DEEP = b'{"t":"d","v":{"x":' + b'{"t":"l","v":[' * 3000 + b'{"t":"n"}' + b"]}" * 3000 + b"}}"
ESCAPING = [json.dumps({"t": "d", "v": {"x": node}}).encode() for node in (
    {"t": "i", "v": "--5"}, {"t": "i", "v": "1" * 5000},
    {"t": "a", "d": "<f8", "s": [0, 2 ** 70], "v": ""},
    {"t": "a", "d": "<f8", "s": [2 ** 32, 2 ** 32], "v": ""})] + [DEEP]

blobs = []
kinds = ["random", "magic+random", "bit flips", "truncated", "extended", "insert/delete",
         "foreign", "re-signed structural mutation", "re-signed value mutation",
         "escaping payload", "wrong contents"]
weights = [40, 20, 50, 35, 20, 30, 1, 40, 30, len(ESCAPING), 29]
#: Kinds that may legitimately be a valid state (a digit or letter changed in a value).
MAY_BE_VALID = {"re-signed value mutation"}
for kind, w in zip(kinds, weights):
    for i in range(w):
        # a mutation can give the original bytes back (two flips of one bit, a
        # character replaced by itself): draw again, so that every blob differs
        for _attempt in range(20):
            if kind == "random":
                b = rand_bytes(int(rng.integers(0, 4096)))
            elif kind == "magic+random":
                b = sc.MAGIC + rand_bytes(int(rng.integers(0, 512)))
            elif kind == "bit flips":
                b = bytearray(raw)
                for _ in range(int(rng.integers(1, 9))):
                    j = int(rng.integers(0, len(b)))
                    b[j] ^= 1 << int(rng.integers(0, 8))
                b = bytes(b)
            elif kind == "truncated":
                b = raw[:int(rng.integers(0, len(raw)))]
            elif kind == "extended":
                b = raw + rand_bytes(int(rng.integers(1, 64)))
            elif kind == "insert/delete":
                j = int(rng.integers(0, len(raw)))
                b = (raw[:j] + rand_bytes(int(rng.integers(1, 16))) + raw[j:]) if i % 2 else \
                    (raw[:j] + raw[j + int(rng.integers(1, 16)):])
            elif kind == "foreign":
                b = foreign
            elif kind.startswith("re-signed"):
                chars = list(b'{}[]",:' if "structural" in kind else b"0123456789-abtvdsn+.")
                p = bytearray(payload)
                for _ in range(int(rng.integers(1, 6))):
                    j = int(rng.integers(0, len(p)))
                    if "structural" in kind:
                        # replace a structural character by another one (JSON or tree broken)
                        while chr(p[j]) not in '{}[]",:':
                            j = (j + 1) % len(p)
                        p[j] = int(rng.choice([c for c in chars if c != p[j]]))
                    else:
                        p[j] = int(rng.choice(chars))
                b = signed(bytes(p), mid, fp)
            elif kind == "escaping payload":
                b = signed(ESCAPING[i], mid, fp)
            else:
                b = wrong_contents(i)
            if b != raw:
                break
        if b != raw:
            blobs.append((kind, b))
blobs = blobs[:n_blobs]

report = {"n": len(blobs), "rejected_deser": 0, "rejected_set": 0, "accepted": [],
          "accepted_may_be_valid": 0, "checks": [], "discarded_steps": 0,
          "kinds": {k: sum(1 for kk, _ in blobs if kk == k) for k in kinds}}


def check_unchanged():
    """Step from the current state: must equal the reference from S0; then rewind to S0."""
    got = []
    for i in range(len(ref)):
        try:
            got.append(inst.step(k0 + i))
        except FMICallException as e:
            if "status 2" not in str(e) or i > 0:
                raise
            report["discarded_steps"] += 1   # refused once after a rejected state; repeat
            got.append(inst.step(k0 + i))
    inst.f.setFMUstate(s0)
    inst.t = t0
    return got == ref


for n, (kind, b) in enumerate(blobs):
    try:
        st = inst.f.deSerializeFMUstate(b)
    except FMICallException:
        report["rejected_deser"] += 1
    else:
        try:
            inst.f.setFMUstate(st)
        except FMICallException:
            report["rejected_set"] += 1
        else:
            if kind in MAY_BE_VALID:
                report["accepted_may_be_valid"] += 1
            else:
                report["accepted"].append(kind)
            inst.f.setFMUstate(s0)   # an accepted (mutated but valid) state: rewind
        try:
            inst.f.freeFMUstate(st)
        except FMICallException:
            pass
        inst.t = t0
    if (n + 1) % 50 == 0:
        report["checks"].append(check_unchanged())
report["checks"].append(check_unchanged())
inst.f.freeFMUstate(s0)
inst.f.terminate()
inst.f.freeInstance()
print("FUZZ-REPORT " + json.dumps(report))
''')


def _fmus(fmu_dir: Path) -> list[str]:
    names = ["CMMPlant"]
    if (fmu_dir / "SupervisoryAdaptiveController.fmu").exists():
        names.append("SupervisoryAdaptiveController")
    return names


@pytest.fixture(scope="module")
def fuzz_reports(fmu_dir) -> dict[str, dict]:
    names = _fmus(fmu_dir)
    reports = {}
    for name in names:
        other = next((o for o in names if o != name), "CMMPlant_mid")
        r = subprocess.run(
            [sys.executable, "-c", _CHILD, str(fmu_dir / f"{name}.fmu"),
             str(fmu_dir / f"{other}.fmu"), str(N_BLOBS)],
            capture_output=True, text=True, timeout=600, cwd=Path(__file__).parent.parent)
        line = next((ln for ln in r.stdout.splitlines() if ln.startswith("FUZZ-REPORT ")), None)
        reports[name] = {"returncode": r.returncode, "stderr": r.stderr[-3000:],
                         "report": None if line is None else json.loads(line[12:])}
    return reports


@pytest.mark.parametrize("name", ["CMMPlant", "SupervisoryAdaptiveController"])
def test_fuzzed_state_bytes_do_not_crash_and_leave_the_state(fuzz_reports, name):
    if name not in fuzz_reports:
        pytest.skip(f"{name}.fmu is not built by the registry")
    r = fuzz_reports[name]
    assert r["returncode"] == 0, f"child exited with {r['returncode']}:\n{r['stderr']}"
    rep = r["report"]
    assert rep["n"] == N_BLOBS
    assert len(rep["checks"]) == N_BLOBS // 50 + 1
    assert all(rep["checks"]), rep["checks"]


@pytest.mark.parametrize("name", ["CMMPlant", "SupervisoryAdaptiveController"])
def test_fuzzed_state_bytes_rejected_with_non_ok_status(fuzz_reports, name):
    if name not in fuzz_reports:
        pytest.skip(f"{name}.fmu is not built by the registry")
    rep = fuzz_reports[name]["report"]
    assert rep is not None
    assert rep["accepted"] == [], sorted(set(rep["accepted"]))
    assert rep["rejected_deser"] + rep["rejected_set"] + rep["accepted_may_be_valid"] == N_BLOBS
    # most value mutations break the tree too (base64, float hex, tags)
    assert rep["accepted_may_be_valid"] < rep["kinds"]["re-signed value mutation"]
