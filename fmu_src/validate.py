"""Check an FMU: fmpy validation, co-simulation, FMU state, libcosim.

:func:`validate_fmu_file` runs, for one ``.fmu`` file:

1. ``fmpy.validation.validate_fmu`` (modelDescription problems);
2. a short co-simulation in fmpy (deterministic inputs, :func:`input_signals`);
3. ``getFMUstate`` / ``setFMUstate`` round trip, twice: the run continues
   bit-identically both times;
4. ``serializeFMUstate`` (twice: same bytes) and ``deSerializeFMUstate`` into a
   fresh instance: it continues bit-identically;
5. the serialized state written to a file and restored in a new process: it
   continues bit-identically;
6. corrupted, foreign, garbage and truncated bytes: rejected with a non-OK
   status (at ``deSerializeFMUstate``/``setFMUstate`` when the FMU has the
   status forwarder, otherwise by refusing the next ``doStep``), an error
   log line, the state unchanged, the process alive;
7. two instances stepped alternately in one process: each equals the run of a
   single instance;
8. for an FMU that cannot handle variable step sizes: a step of 1.5 times
   the default step (not a whole multiple of it) is refused with a non-OK
   status and a log line naming both step sizes;
9. the same run in libcosim (libcosimpy, fixed step in integer ns), with the
   outputs compared with fmpy's.

Checks 2-9 run in a child process (``python -m fmu_src.validate FMU
--worker``), so that a crash of the FMU is reported as a failed check
instead of killing the caller. Every run goes through the project's master
(:func:`fmu_src.master.drive`, :func:`fmu_src.master.run_libcosim`).
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from fmu_src.master import FmuInstance, drive, run_libcosim
from fmu_src.validation import UsageError

#: Number of communication steps of each validation segment.
N_STEPS = 100


@dataclass
class Check:
    """One check of a validation: its name, outcome and details."""

    name: str
    ok: bool
    detail: str = ""


@dataclass
class ValidationReport:
    """Outcome of :func:`validate_fmu_file`.

    Attributes
    ----------
    path : pathlib.Path
    checks : list of Check
    timings : dict
        Measured figures (e.g. ``us_per_step_fmpy``), for information.
    """

    path: Path
    checks: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """All checks passed (and there was at least one)."""
        return bool(self.checks) and all(c.ok for c in self.checks)

    def summary(self) -> str:
        """Human-readable text: one line per check, then the timings."""
        lines = [f"{self.path.name}: {'OK' if self.ok else 'FAILED'}"]
        for c in self.checks:
            lines.append(f"  [{'ok' if c.ok else 'FAIL'}] {c.name}" + (f": {c.detail}" if c.detail else ""))
        for k, v in self.timings.items():
            lines.append(f"  {k} = {v:.1f}")
        return "\n".join(lines)


# ---------------------------------------------------------------------------- helpers
def input_signals(model_description: Any, n: int) -> dict:
    """Deterministic test inputs for every input variable, ``n`` samples each.

    Real inputs: sines of different frequencies (amplitude 1, or clipped to
    the range); Integer inputs: blocks of +1, 0, -1, 0 (clipped to the range);
    Boolean inputs: alternating blocks.

    Returns
    -------
    dict
        name -> list of n values (Python floats, ints or bools).
    """
    out = {}
    k = np.arange(n)
    for j, v in enumerate(x for x in model_description.modelVariables if x.causality == "input"):
        if v.type == "Real":
            s = np.sin(0.05 * (j + 1) * k + 0.3 * j)
            lo = -math.inf if v.min is None else float(v.min)
            hi = math.inf if v.max is None else float(v.max)
            out[v.name] = [float(x) for x in np.clip(s, lo, hi)]
        elif v.type == "Integer":
            pattern = [1, 0, -1, 0]
            vals = [pattern[(i // 40) % 4] for i in range(n)]
            lo = -(2 ** 31) if v.min is None else int(v.min)
            hi = 2 ** 31 - 1 if v.max is None else int(v.max)
            out[v.name] = [min(max(x, lo), hi) for x in vals]
        elif v.type == "Boolean":
            out[v.name] = [bool((i // 30) % 2) for i in range(n)]
    return out


def _bits(rows: Sequence[Sequence[float]]) -> np.ndarray:
    return np.asarray(rows, dtype=np.float64).view(np.uint64)


def _same(*runs: Sequence[Sequence[float]]) -> bool:
    """All runs bit-identical."""
    first = _bits(runs[0])
    return all(np.array_equal(first, _bits(r)) for r in runs[1:])


class _Session:
    """One FMU under validation: its inputs, instances, log and runs.

    Parameters
    ----------
    path : Path
        The ``.fmu`` file.
    unzipdir : str
        A folder to extract it to (shared by the instances).
    """

    def __init__(self, path: Path, unzipdir: str) -> None:
        from fmpy import extract, read_model_description

        self.path = Path(path)
        self.md = read_model_description(str(path))
        de = self.md.defaultExperiment
        self.h = float(de.stepSize) if de is not None and de.stepSize else 0.0025
        self.n = N_STEPS
        self.inputs = input_signals(self.md, 3 * self.n + 2)
        self.outputs = [v.name for v in self.md.modelVariables
                        if v.causality == "output" and v.type == "Real"]
        self.unzipdir = extract(str(path), unzipdir=unzipdir)
        self.logs: list = []  # (status, message) of every instance

    def new(self, name: str) -> FmuInstance:
        """A fresh, initialised instance logging into :attr:`logs`."""
        return FmuInstance(self.path, name, unzipdir=self.unzipdir,
                           log=lambda inst, status, msg: self.logs.append((status, msg)))

    def run(self, inst: FmuInstance, k0: int, n: int) -> list:
        """Steps ``k0 .. k0 + n - 1`` from ``t = k0 h``; the Real outputs after each."""
        inst.time = k0 * self.h
        return drive(inst, self.inputs, self.outputs, self.h, k0, n).tolist()

    def set_inputs(self, inst: FmuInstance, k: int) -> None:
        """Set the inputs of step ``k`` without stepping."""
        inst.set({name: vals[k] for name, vals in self.inputs.items()})

    def rejected_since(self, nlog: int) -> bool:
        """An error was logged after the first ``nlog`` messages."""
        return any(st >= 3 for st, _ in self.logs[nlog:])


# ---------------------------------------------------------------------------- checks 2-9
def check_cosimulation(s: _Session, fmu: FmuInstance) -> tuple[Check, list, float]:
    """2. ``n`` steps in fmpy: finite outputs. Returns the check, the rows, µs per step."""
    t0 = time.perf_counter()
    rows = s.run(fmu, 0, s.n)
    us = (time.perf_counter() - t0) / s.n * 1e6
    finite = bool(np.all(np.isfinite(np.asarray(rows, dtype=float))))
    return (Check(f"co-simulation in fmpy ({s.n} steps of {s.h!r} s)", finite,
                  "" if finite else "non-finite outputs"), rows, us)


def check_state_round_trip(s: _Session, fmu: FmuInstance) -> tuple[Check, Any, list]:
    """3. get the state, run, set it twice: both reruns equal the first run.

    Returns the check, the state (at sample ``n``) and the run from it.
    """
    state = fmu.fmu.getFMUstate()
    seg_a = s.run(fmu, s.n, s.n)
    fmu.fmu.setFMUstate(state)
    seg_b = s.run(fmu, s.n, s.n)
    fmu.fmu.setFMUstate(state)
    seg_b2 = s.run(fmu, s.n, s.n)
    same = _same(seg_a, seg_b, seg_b2)
    return (Check("getFMUstate/setFMUstate: set twice, continues bit-identically", same,
                  "" if same else "outputs differ after setFMUstate"), state, seg_a)


def check_serialization(s: _Session, fmu: FmuInstance, state: Any,
                        seg_a: list) -> tuple[Check, bytes]:
    """4. serialize twice (same bytes), deserialize into a fresh instance: it continues as ``seg_a``."""
    raw1 = bytes(fmu.fmu.serializeFMUstate(state))
    raw2 = bytes(fmu.fmu.serializeFMUstate(state))
    with s.new("validate_b") as fresh:
        st2 = fresh.fmu.deSerializeFMUstate(raw1)
        fresh.fmu.setFMUstate(st2)
        seg_c = s.run(fresh, s.n, s.n)
        fresh.fmu.freeFMUstate(st2)
    same = raw1 == raw2 and _same(seg_a, seg_c)
    detail = (f"{len(raw1)} bytes" if same else
              "serialization not deterministic" if raw1 != raw2 else "outputs differ")
    return (Check("serializeFMUstate/deSerializeFMUstate into a fresh instance: continues "
                  "bit-identically", same, detail), raw1)


def check_restore_in_new_process(s: _Session, raw: bytes, seg_a: list) -> Check:
    """5. the serialized state restored from a file by another Python process."""
    with tempfile.TemporaryDirectory(prefix="sacfmu_validate_") as td:
        blob_file = Path(td) / "state.bin"
        blob_file.write_bytes(raw)
        r = subprocess.run([sys.executable, "-m", "fmu_src.validate", str(s.path), "--restore",
                            str(blob_file)], capture_output=True, text=True, timeout=300)
    name = "serialized state restored from a file in a new process: continues bit-identically"
    try:
        hexrows = json.loads(r.stdout.strip().splitlines()[-1])
        rows = np.array([[int(x, 16) for x in row] for row in hexrows], dtype=np.uint64)
    except (IndexError, ValueError):
        return Check(name, False, f"restore process failed ({r.returncode}): "
                                  f"{r.stderr.strip()[-400:]}")
    same = r.returncode == 0 and bool(np.array_equal(rows, _bits(seg_a)))
    return Check(name, same, "" if same else "outputs differ in the new process")


def _reject(s: _Session, fmu: FmuInstance, blob: bytes) -> str:
    """Where ``blob`` was refused (``""``: accepted) when set as the state of ``fmu``."""
    from fmpy.fmi1 import FMICallException

    try:
        st = fmu.fmu.deSerializeFMUstate(blob)
    except FMICallException as exc:
        return f"deSerializeFMUstate status {exc.status}"
    try:
        fmu.fmu.setFMUstate(st)
    except FMICallException as exc:
        return f"setFMUstate status {exc.status}"
    finally:
        fmu.fmu.freeFMUstate(st)
    # no status forwarder: the error is latched, the next doStep refused
    s.set_inputs(fmu, s.n)
    try:
        fmu.fmu.doStep(s.n * s.h, s.h)
    except FMICallException as exc:
        return f"next doStep refused, status {exc.status}"
    return ""


def check_bad_bytes(s: _Session, fmu: FmuInstance, state: Any, raw: bytes,
                    seg_a: list) -> Check:
    """6. corrupted, foreign, garbage and truncated bytes: refused, logged, state unchanged."""
    from fmu_src import state_codec

    bad = bytearray(raw)
    bad[len(bad) // 2] ^= 0x10
    foreign = state_codec.encode_state({"x": 1.0}, s.md.coSimulation.modelIdentifier + "_other",
                                       "0" * 20)
    outcomes = []
    for label, blob in (("corrupted", bytes(bad)), ("foreign", foreign), ("garbage", b"\x00" * 7),
                        ("truncated", raw[:-1])):
        fmu.fmu.setFMUstate(state)
        nlog = len(s.logs)
        at = _reject(s, fmu, blob)
        logged = s.rejected_since(nlog)
        # the state must be the one set before the bad bytes
        unchanged = _same(s.run(fmu, s.n, s.n), seg_a)
        outcomes.append((label, f"{at or 'NOT rejected'}, logged={logged}, "
                                f"unchanged={unchanged}", bool(at) and logged and unchanged))
    return Check("corrupted/foreign bytes rejected, state unchanged, process alive",
                 all(o[2] for o in outcomes), "; ".join(f"{a}: {b}" for a, b, _ in outcomes))


def check_two_instances(s: _Session, first: list) -> Check:
    """7. two instances stepped alternately, each equal to the run of one alone."""
    with s.new("validate_c") as f1, s.new("validate_d") as f2:
        r1, r2 = [], []
        for k in range(s.n):
            r1 += s.run(f1, k, 1)
            r2 += s.run(f2, k, 1)
    same = _same(first, r1, r2)
    return Check("two instances in one process do not disturb each other", same,
                 "" if same else "alternately stepped instances differ from one alone")


def check_fixed_step(s: _Session) -> Check | None:
    """8. a fixed-step FMU refuses a step of 1.5 sample periods (not a whole multiple), naming both (None: not fixed-step)."""
    from fmpy.fmi1 import FMICallException

    if str(s.md.coSimulation.canHandleVariableCommunicationStepSize).lower() != "false":
        return None
    h = s.h
    with s.new("validate_e") as f:
        nlog = len(s.logs)
        try:
            f.fmu.doStep(0.0, 1.5 * h)
            refused = False
        except FMICallException:
            refused = True
        named = any(repr(h) in m and repr(1.5 * h) in m for _, m in s.logs[nlog:])
    return Check("communication step not a multiple of the sample period refused", refused and named,
                 f"refused={refused}, log names both steps={named}")


def check_libcosim(s: _Session, first: list) -> tuple[Check, float | None]:
    """9. the same inputs in libcosim: outputs bit-identical to fmpy's. Also µs per step."""
    name = "libcosim run (fixed step) equals fmpy"
    try:
        rows, us = run_libcosim(s.path, s.md, s.inputs, s.h, s.n)
    except Exception as exc:  # noqa: BLE001 - reported as the check's outcome
        return Check(name, False, f"{type(exc).__name__}: {exc}"), None
    same = _same(first, rows)
    detail = "outputs bit-identical to fmpy" if same else \
        f"max |diff| = {np.max(np.abs(np.asarray(first) - np.asarray(rows))):.3g}"
    return Check(name, same, detail), us


def _worker(path: Path) -> dict:
    """Checks 2-9 (run in a child process); returns checks and timings as plain data."""
    with tempfile.TemporaryDirectory(prefix="sacfmu_validate_") as td:
        s = _Session(path, td)
        checks: list = []
        timings: dict = {}
        with s.new("validate_a") as fmu:
            check, first, timings["us_per_step_fmpy"] = check_cosimulation(s, fmu)
            checks.append(check)
            check, state, seg_a = check_state_round_trip(s, fmu)
            checks.append(check)
            check, raw = check_serialization(s, fmu, state, seg_a)
            checks += [check, check_restore_in_new_process(s, raw, seg_a),
                       check_bad_bytes(s, fmu, state, raw, seg_a)]
            fmu.fmu.freeFMUstate(state)
        checks.append(check_two_instances(s, first))
        fixed = check_fixed_step(s)
        if fixed is not None:
            checks.append(fixed)
        check, us = check_libcosim(s, first)
        checks.append(check)
        if us is not None:
            timings["us_per_step_libcosim"] = us
    return {"checks": [asdict(c) for c in checks], "timings": timings}


def _restore_worker(path: Path, blob_file: Path) -> list:
    """Deserialize a state from a file into a fresh instance; run ``N_STEPS`` from sample ``N_STEPS``.

    Returns the Real outputs as hex strings of their bit patterns.
    """
    with tempfile.TemporaryDirectory(prefix="sacfmu_validate_") as td:
        s = _Session(path, td)
        with s.new("validate_restore") as fmu:
            st = fmu.fmu.deSerializeFMUstate(Path(blob_file).read_bytes())
            fmu.fmu.setFMUstate(st)
            rows = s.run(fmu, s.n, s.n)
            fmu.fmu.freeFMUstate(st)
    return [[format(int(x), "x") for x in row] for row in _bits(rows)]


# ---------------------------------------------------------------------------- entry points
def validate_fmu_file(path: Path) -> ValidationReport:
    """Validate one FMU file (see the module docstring for the checks).

    Parameters
    ----------
    path : pathlib.Path
        The ``.fmu`` file.

    Returns
    -------
    ValidationReport
        ``.ok`` and ``.summary()``.

    Raises
    ------
    fmu_src.validation.UsageError
        ``path`` is a folder (the message lists its ``.fmu`` files) or does
        not exist.
    """
    from fmpy.validation import validate_fmu

    path = Path(path)
    if path.is_dir():
        found = sorted(p.name for p in path.glob("*.fmu"))
        holds = (f"it holds {', '.join(found)}: validate one, e.g. `sac-fmu validate "
                 f"{path / found[0]}`" if found else
                 "it holds no .fmu file: run `sac-fmu build` first")
        raise UsageError(f"{path} is a folder, not an FMU file; {holds}")
    if not path.is_file():
        raise UsageError(f"no such file {path} (expected an .fmu file, e.g. "
                         "dist/SupervisoryAdaptiveController.fmu after `sac-fmu build`)")
    report = ValidationReport(path=path)
    try:
        problems = validate_fmu(str(path))
    except Exception as exc:  # noqa: BLE001 - a broken file is a failed check
        problems = [f"{type(exc).__name__}: {exc}"]
    report.checks.append(Check("fmpy.validation.validate_fmu", not problems,
                               "no problems" if not problems else "; ".join(map(str, problems))))
    if problems:
        return report
    r = subprocess.run([sys.executable, "-m", "fmu_src.validate", str(path), "--worker"],
                       capture_output=True, text=True, timeout=600)
    try:
        result = json.loads(r.stdout.strip().splitlines()[-1])
    except (IndexError, ValueError):
        report.checks.append(Check(
            "co-simulation checks (child process)", False,
            f"child process ended with status {r.returncode}: {r.stderr.strip()[-800:]}"))
        return report
    report.checks += [Check(**c) for c in result["checks"]]
    report.timings.update(result["timings"])
    if r.returncode != 0:
        report.checks.append(Check("child process exit", False, f"status {r.returncode}"))
    return report


def _main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m fmu_src.validate",
        description="Validate one FMU (as `sac-fmu validate FMU`).")
    ap.add_argument("fmu", type=Path, help="the .fmu file")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--worker", action="store_true",
                      help="internal: run checks 2-9 in this process, print them as JSON")
    mode.add_argument("--restore", type=Path, metavar="STATE_FILE",
                      help="internal: continue from a serialized state, print the outputs' bits")
    args = ap.parse_args(argv)
    if args.worker or args.restore is not None:
        out = _worker(args.fmu) if args.worker else _restore_worker(args.fmu, args.restore)
        sys.stdout.flush()
        print(json.dumps(out))
        return 0
    try:
        report = validate_fmu_file(args.fmu)
    except UsageError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(report.summary())
    return 0 if report.ok else 1


if __name__ == "__main__":
    sys.exit(_main())
