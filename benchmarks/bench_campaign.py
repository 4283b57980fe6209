"""Campaign engine speed: a 48-run campaign serial against 2 Dask workers, and the engine's overhead.

Three executions of the same 48-run campaign (24 drawn plants x 2 noise
seeds, two short motion cycles, ramps of 1, 20 and 30 samples), each into a
fresh folder, side by side in one process:

1. ``serial``: every run in this process, in order, no Dask
   (``--workers 0``);
2. ``2 workers``: a LocalCluster of two single-threaded worker processes;
3. ``2 CLI workers``: a ``dask scheduler`` and two ``dask worker``
   processes (one thread each) started with Dask's command line, each in its
   own session, as on a cluster; the campaign runs with ``--scheduler``;
4. ``1 worker``: a LocalCluster of one worker.

On a machine shared with other sessions, Linux's autogroup scheduling
(``/proc/sys/kernel/sched_autogroup_enabled``) gives every session one fair
share of the CPU: the processes of one session (the serial run, or the
LocalCluster's workers, children of this process) share one share, while
workers started in their own sessions get one each.

Figures:

* speed-up = wall time serial / wall time with 2 workers (cluster start-up
  and the FMU transfer excluded, and included);
* engine overhead per run, from the 1-worker execution: (wall time - start-up
  - sum of the runs' own wall times measured inside the worker) / runs,
  as a fraction of the mean run's wall time: what Dask adds per run
  (serialisation, scheduling, result transfer, the client's bookkeeping).

The rows of the three executions are checked equal (except ``wall_time``).
The CPU time of each run (of the thread that ran it) is printed beside the
wall times: on a machine shared with other work, a run that waits for a core
shows a wall time above its CPU time, which is the machine's load, not the
engine's cost.  Per execution: the mean and the median of the runs' CPU
times (a cost that only some runs pay, e.g. a worker's first, shows as mean
above median), and the CPU time of the processes this one started and
reaped (``RUSAGE_CHILDREN``: the LocalCluster's or the CLI's workers and
scheduler, every thread, start-up included) beside this process's own.

Usage::

    python benchmarks/bench_campaign.py [--dist dist] [--plants 24] [--modes serial,2,cli,1]
    python benchmarks/bench_campaign.py --plants 12 --modes serial,2,serial,2   # side by side
"""
from __future__ import annotations

import argparse
import math
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sac_fmu.campaign import run_campaign  # noqa: E402

SPEC = """
[campaign]
name = "bench"
plant_fmu = "CMMPlant.fmu"
cycles = 2
seeds = [0, 1]
plants = {plants}
family_seed = 11
timeout = 600

[motion]
speed = 1.0
move = 0.7
rest = 0.7
lead = 0.1

[baseline]
ramp_samples = [1, 20, 30]

[plant]
arm_extension = {{ dist = "uniform", low = 0.0, high = 1.0 }}
servo_frequency = {{ dist = "uniform", low = 8.0, high = 20.0 }}
drive_mode_frequency = {{ dist = "uniform", low = 24.0, high = 40.0 }}
"""


def _load() -> str:
    try:
        return " ".join(f"{x:.1f}" for x in os.getloadavg())
    except OSError:
        return "n/a"


def _rusage() -> tuple[float, float]:
    """CPU time (user + system, s) of this process and of its reaped children."""
    me = resource.getrusage(resource.RUSAGE_SELF)
    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime, ch.ru_utime + ch.ru_stime


def _cli_cluster(tmp: Path, n: int):
    """A ``dask scheduler`` and ``n`` ``dask worker`` processes, each in its own session."""
    import socket
    import subprocess

    from distributed import Client

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    addr = f"tcp://127.0.0.1:{port}"
    dask = Path(sys.executable).with_name("dask")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    log = open(tmp / "dask.log", "w")
    procs = [subprocess.Popen([str(dask), "scheduler", "--host", "127.0.0.1", "--port",
                               str(port), "--no-dashboard"], stdout=log, stderr=log, env=env,
                              start_new_session=True)]
    procs += [subprocess.Popen([str(dask), "worker", addr, "--nthreads", "1", "--no-nanny",
                                "--no-dashboard"], stdout=log, stderr=log, env=env,
                               start_new_session=True) for _ in range(n)]
    with Client(addr, timeout=120) as c:
        c.wait_for_workers(n, timeout=120)
    return addr, procs[::-1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dist", default=str(ROOT / "dist"))
    ap.add_argument("--plants", type=int, default=24, help="plants (x 2 seeds = runs)")
    ap.add_argument("--modes", default="serial,2,cli,1",
                    help="executions, in this order: serial, 2 (workers), cli (2 CLI workers), "
                         "1 (worker); serial and 2 side by side: --modes serial,2,serial,2")
    args = ap.parse_args()
    names = {"serial": ("serial", 0), "2": ("2 workers", 2), "cli": ("2 CLI workers", None),
             "1": ("1 worker", 1)}
    modes = [m.strip() for m in args.modes.split(",")]
    bad = [m for m in modes if m not in names]
    if bad or "serial" not in modes:
        raise SystemExit(f"--modes: expected a list of {list(names)} with serial, got "
                         f"{args.modes!r}")
    if args.plants < 1:
        raise SystemExit(f"--plants must be >= 1, got {args.plants}")
    tmp = Path(tempfile.mkdtemp(prefix="bench_campaign_"))
    spec = tmp / "bench.toml"
    spec.write_text(SPEC.format(plants=args.plants))
    print(f"load average before: {_load()}", flush=True)
    res = {}
    rounds: dict[str, list] = {}
    for i, m in enumerate(modes):
        label, workers = names[m]
        procs = []
        scheduler = None
        ru0 = _rusage()
        if workers is None:
            scheduler, procs = _cli_cluster(tmp, 2)
        t0 = time.perf_counter()
        try:
            r = run_campaign(spec, tmp / f"{i}_{label.replace(' ', '_')}", args.dist,
                             workers=workers,
                             scheduler=scheduler, stream=None, plots=False)
        finally:
            for p in procs:
                p.terminate()
            for p in procs:
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:  # a worker that lost its scheduler may linger
                    p.kill()
                    p.wait()
        wall = time.perf_counter() - t0
        ru1 = _rusage()
        runs = {row["run"]: row["wall_time"] for row in r.rows}
        cpus = [x.get("cpu_time", math.nan) for x in r.results.values()]
        cpu = sum(cpus)
        res[label] = (wall, r.startup, sum(runs.values()), len(runs), r)
        rounds.setdefault(label, []).append(res[label])
        print(f"{label:13s}: {wall:7.1f} s for {len(runs)} runs (start-up {r.startup:.1f} s, "
              f"sum of run wall times {sum(runs.values()):.1f} s, of their CPU times "
              f"{cpu:.1f} s; run CPU mean {cpu / len(cpus):.2f} s, median "
              f"{statistics.median(cpus):.2f} s; CPU of this process {ru1[0] - ru0[0]:.1f} s, "
              f"of its reaped children {ru1[1] - ru0[1]:.1f} s), load {_load()}", flush=True)
    strip = [[{k: v for k, v in row.items() if k != "wall_time"} for row in x[4].rows]
             for x in res.values()]
    assert all(s == strip[0] for s in strip), "rows differ between executions"
    ws, _, sum_s, n, _ = res["serial"]
    if "2 workers" in res:
        w2, s2, _, _, _ = res["2 workers"]
        print(f"speed-up serial / 2 workers: {ws / (w2 - s2):.2f}x without start-up, "
              f"{ws / w2:.2f}x with start-up ({s2:.1f} s)")
        if len(rounds["serial"]) > 1 and len(rounds["2 workers"]) > 1:
            pairs = list(zip(rounds["serial"], rounds["2 workers"]))
            print("per round (serial / 2 workers, without start-up): " + ", ".join(
                f"{a[0] / (b[0] - b[1]):.2f}x" for a, b in pairs))
    if "2 CLI workers" in res:
        wc, sc, _, _, _ = res["2 CLI workers"]
        print(f"speed-up serial / 2 CLI workers (own sessions): {ws / (wc - sc):.2f}x without "
              f"start-up, {ws / wc:.2f}x with the connection and FMU transfer ({sc:.1f} s)")
    cpu = {k: sum(x.get("cpu_time", math.nan) for x in v[4].results.values()) / v[3]
           for k, v in res.items()}
    med = {k: statistics.median(x.get("cpu_time", math.nan) for x in v[4].results.values())
           for k, v in res.items()}
    print("CPU time per run (mean): " + ", ".join(f"{k} {v:.2f} s" for k, v in cpu.items()))
    print("CPU time per run (median): " + ", ".join(f"{k} {v:.2f} s" for k, v in med.items()))
    print("CPU per run in a worker / serial (mean): " + ", ".join(
        f"{k} {v / cpu['serial']:.3f}" for k, v in cpu.items() if k != "serial"))
    if "2 workers" in res:
        print(f"bound with two free cores (2 x serial CPU per run / 2-worker CPU per run): "
              f"{2 * cpu['serial'] / cpu['2 workers']:.2f}x")
    if "1 worker" in res:
        w1, s1, sum_1, _, _ = res["1 worker"]
        over = (w1 - s1 - sum_1) / n
        mean_run = sum_1 / n
        print(f"engine overhead per run (1 worker): {1e3 * over:.0f} ms = "
              f"{100 * over / mean_run:.1f}% of a run (mean run {mean_run:.2f} s); "
              f"cluster start-up + FMU transfer {s1:.1f} s")
    print(f"serial: mean run {sum_s / n:.2f} s, execution overhead "
          f"{100 * (ws - sum_s) / ws:.1f}% (spec check, result files)")
    print(f"rows identical in the {len(strip)} executions: yes ({len(strip[0])} rows)")


if __name__ == "__main__":
    main()
