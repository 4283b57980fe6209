"""Size and per-step cost of the standalone controller FMU against the normal build.

Both FMUs are built here (or taken from ``--normal`` / ``--standalone``) and
run side by side, alternately, by the plain C host ``tests/replay_host.c``
on the same recorded inputs (a Python closed loop of controller and plant,
extended preset, moves in both directions). Per run the host reports the
wall time of its step loop (set inputs, ``fmi2DoStep``, get outputs); the
process time around it adds the start (loading, interpreter, imports). With
``--hidden`` the standalone runs with the build Python and the venv hidden
(``unshare -m``, root), as on a host without them. The outputs of both are
compared bit for bit on every run.

Usage::

    .venv/bin/python benchmarks/bench_portable.py [--steps 4000] [--repeats 5] [--hidden]
"""
from __future__ import annotations

import argparse
import json
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

MI = "SupervisoryAdaptiveController"
H = 0.0025


class Unzipped:
    """An unzipped FMU: front binary, resource URI, GUID, recorded build environment."""

    def __init__(self, fmu: Path, dest: Path):
        from fmpy import read_model_description

        with zipfile.ZipFile(fmu) as z:
            z.extractall(dest)
        md = read_model_description(str(fmu))
        self.dir, self.guid = dest, md.guid
        self.so = dest / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
        self.uri = (dest / "resources").as_uri()
        self.env = json.loads((dest / "resources" / f"{MI}_buildenv.json").read_text())


def clean_env() -> dict:
    """Environment of a host that knows nothing of the build's Python."""
    import os

    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "LD_PRELOAD", "PYTHONHOME", "VIRTUAL_ENV")
           and not k.startswith("PYENV")}
    env["PATH"] = "/usr/bin:/bin"
    return env


def reference_inputs(md, n: int) -> list:
    """(y, u_ref, direction) of a Python closed loop: the FMU's start values, extended
    preset, a +X move, a stop, a -X move and a stop; the plant steps with the u of
    the previous sample."""
    from controller import SupervisoryAdaptiveController
    from plant_models import PRESETS, CMMPlant, PlantParameters

    params = {}
    for v in md.modelVariables:
        if v.causality == "parameter":
            params[v.name] = (float(v.start) if v.type == "Real" else int(v.start)
                              if v.type == "Integer" else v.start in (True, "true", "1", 1))
    ctl = SupervisoryAdaptiveController(**params)
    plant = CMMPlant(PlantParameters(arm_extension=PRESETS["extended"]))
    q = n // 4
    y, u, rows = float(plant.outputs().y), 0.0, []
    for k in range(n):
        ur = 0.0 if k < 10 else 1.0 if k < q else 0.0 if k < 2 * q else -1.0 if k < 3 * q else 0.0
        d = int((ur > 0) - (ur < 0))
        rows.append((y, ur, d))
        out = ctl.step(y, ur, d)
        y = float(plant.step(u, H).y)
        u = out["u"]
    return rows


def unpacked_bytes(fmu: Path) -> int:
    with zipfile.ZipFile(fmu) as z:
        return sum(i.file_size for i in z.infolist())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--normal", type=Path, help="a normally built controller FMU")
    ap.add_argument("--standalone", type=Path, help="a standalone controller FMU")
    ap.add_argument("--hidden", action="store_true",
                    help="run the standalone FMU with the build Python and venv hidden")
    args = ap.parse_args(argv)

    from fmpy import read_model_description

    with tempfile.TemporaryDirectory(prefix="bench_portable_") as td:
        td = Path(td)
        t_normal = t_alone = None  # (FMUs given: not built here)
        if args.normal is None:
            from fmu_src.build import build_all

            t = time.perf_counter()
            args.normal = next(p for p in build_all(td / "dist", n_max=8) if p.stem == MI)
            t_normal = time.perf_counter() - t
        if args.standalone is None:
            from fmu_src.standalone import build_standalone

            t = time.perf_counter()
            args.standalone = build_standalone(td / "standalone", n_max=8)
            t_alone = time.perf_counter() - t
        normal = Unzipped(args.normal, td / "u_normal")
        alone = Unzipped(args.standalone, td / "u_alone")
        host = td / "replay"
        subprocess.run([shutil.which("gcc") or "gcc", "-O2", "-o", str(host),
                        str(ROOT / "tests" / "replay_host.c"), "-ldl"], check=True)
        rows = reference_inputs(read_model_description(str(normal.dir)), args.steps)
        text = "".join(f"{float(y).hex()} {float(ur).hex()} {int(d)}\n" for y, ur, d in rows)
        empty = td / "empty"
        empty.mkdir()

        def run(u: Unzipped, hide) -> tuple:
            md = read_model_description(str(u.dir))
            vr = {v.name: v.valueReference for v in md.modelVariables}
            cmd = [str(host), str(u.so), u.uri, u.guid, str(len(rows)), str(vr["y"]),
                   str(vr["u_ref"]), str(vr["direction"]), str(vr["u"]), str(vr["a[1]"])]
            if hide:
                mounts = [f"mount --bind {shlex.quote(str(empty))} {shlex.quote(str(p))}"
                          for p in hide]
                cmd = ["unshare", "-m", "sh", "-c", " && ".join(mounts + ['exec "$@"']), "sh",
                       *cmd]
            t0 = time.perf_counter()
            r = subprocess.run(cmd, input=text, capture_output=True, text=True, env=clean_env())
            wall = time.perf_counter() - t0
            if r.returncode != 0:
                raise RuntimeError(r.stderr[-3000:])
            ns = int(r.stderr.split("STEP_NS ")[1].split()[0])
            cpu = int(r.stderr.split("STEP_CPU_NS ")[1].split()[0])
            return r.stdout, ns / len(rows) / 1e3, wall - ns / 1e9, cpu / len(rows) / 1e3

        hide = [normal.env["python_home"], sys.prefix] if args.hidden else []
        res = {"normal": [], "standalone": []}
        for _ in range(args.repeats):
            out_n, *meas_n = run(normal, [])
            out_a, *meas_a = run(alone, hide)
            if out_n != out_a:
                raise RuntimeError("the standalone FMU's outputs differ from the normal build's")
            res["normal"].append(meas_n)
            res["standalone"].append(meas_a)

        def med(label, i):
            return statistics.median(r[i] for r in res[label])

        report = {
            "steps": args.steps, "repeats": args.repeats, "hidden": bool(args.hidden),
            "fmu_MB": {"normal": args.normal.stat().st_size / 1e6,
                       "standalone": args.standalone.stat().st_size / 1e6},
            "unpacked_MB": {"normal": unpacked_bytes(args.normal) / 1e6,
                            "standalone": unpacked_bytes(args.standalone) / 1e6},
            "build_s": {"normal (all 5 FMUs)": t_normal, "standalone": t_alone},
            "us_per_step_median": {"normal": med("normal", 0), "standalone": med("standalone", 0)},
            "cpu_us_per_step_median": {"normal": med("normal", 2),
                                       "standalone": med("standalone", 2)},
            "start_s_median": {"normal": med("normal", 1), "standalone": med("standalone", 1)},
            "outputs_bit_identical": True,
        }
        for key in ("us_per_step_median", "cpu_us_per_step_median"):
            report[f"{key}_ratio_standalone_over_normal"] = (
                report[key]["standalone"] / report[key]["normal"])
        per_run = {k: [round(r[0], 2) for r in v] for k, v in res.items()}
        cpu_run = {k: [round(r[2], 2) for r in v] for k, v in res.items()}
        starts = {k: [round(r[1], 2) for r in v] for k, v in res.items()}
        print(json.dumps(report, indent=1))
        print("us/step per run (alternating):", json.dumps(per_run))
        print("start s per run (alternating):", json.dumps(starts))
        print("CPU us/step per run (alternating):", json.dumps(cpu_run))
    return 0


if __name__ == "__main__":
    sys.exit(main())
