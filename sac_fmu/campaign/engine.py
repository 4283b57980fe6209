"""Running a campaign's runs: in this process, or on a Dask cluster.

Scheduling is Dask's (:mod:`dask.distributed`): each run is one task,
submitted with the run's configuration hash as its key; the scheduler places
tasks on workers, and when a worker dies it reschedules the tasks that were
running or stored there on the others (up to its ``allowed-failures``; a
task that has killed that many workers ends as
:class:`distributed.KilledWorker`, recorded as the run's failure).

How the FMUs reach the workers: the client reads each ``.fmu`` file once and
scatters its bytes to every worker (``Client.scatter(..., broadcast=True)``);
a worker writes them once into its local cache
(:func:`sac_fmu.campaign.runner.fmu_cache_path`, keyed by the file's SHA-256)
and instantiates from there.  Workers need no shared filesystem, only the
same installation of the project (same Python, same path: the FMUs embed the
build's Python, see the README).

Worker start: a run's code (the master, the metrics, numpy, scipy, fmpy,
python-control) is imported by every worker when it starts
(:func:`warm_up_plugin`: also for workers that join later), not
inside its first run: that import costs about 2 s of CPU once per worker
process, which a cold worker charged to its first run (+2.4 s measured on
a 2-3 s run).  A LocalCluster's workers run without Dask's statistical
profiler (``distributed.worker.profile.enabled`` false: a thread that
samples every thread's stack 100 times a second, for the dashboard's
profile page; the worker's threads other than the run's used 6% of a core
with it and 3% without, one measurement at load ~10).
Workers started with ``dask worker`` take their configuration from their
own environment (``DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED=False``,
docs/campaigns.md).

Results: the client appends each finished run to ``DIR/runs.jsonl`` as it
arrives (one JSON line per run, flushed): the client is the only writer, so
a run appears once however often the scheduler had to run it.  A new
campaign in the same folder skips every run whose id (the configuration
hash) is already there.
"""
from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence, TextIO

from .runner import execute_run, fmu_cache_path
from .spec import RunSpec

__all__ = ["ResultStore", "Progress", "run_serial", "run_dask", "worker_run", "warm_up",
           "warm_up_plugin", "LOCAL_WORKER_CONFIG"]

#: Dask configuration of a LocalCluster's workers (see the module docstring).
LOCAL_WORKER_CONFIG: dict[str, Any] = {"distributed.worker.profile.enabled": False}

#: Modules a run imports (:func:`sac_fmu.campaign.runner._simulate` and the fault runs).
RUN_MODULES: tuple[str, ...] = ("numpy", "scipy.signal", "fmpy", "fmpy.fmi2", "fmu_src.master",
                                "scenarios.closed_loop", "scenarios.metrics",
                                "scenarios.motion", "scenarios.faults", "controller",
                                "plant_models")


class ResultStore:
    """The finished runs of a campaign folder (``runs.jsonl``), by run id.

    Parameters
    ----------
    path : Path
        The JSON-lines file (created on the first :meth:`add`).
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        self.results: dict[str, dict] = {}
        if self.path.exists():
            with open(self.path) as f:
                for i, line in enumerate(f, start=1):
                    line = line.strip()
                    if not line:
                        continue
                    try:
                        rec = json.loads(line)
                    except json.JSONDecodeError:
                        # a line cut by a crash of the client: that run is rerun
                        print(f"{self.path}:{i}: incomplete line ignored", file=sys.stderr)
                        continue
                    self.results[rec["run"]] = rec

    def __contains__(self, run: str) -> bool:
        return run in self.results

    def add(self, result: dict) -> bool:
        """Record a run's result; False (nothing written) if it is already recorded as ok.

        A run recorded as failed may be recorded again (``--retry-failed``):
        the later line wins when the file is read.
        """
        old = self.results.get(result["run"])
        if old is not None and old["status"] == "ok":
            return False
        self.results[result["run"]] = result
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a") as f:
            f.write(json.dumps(result, default=_json_default) + "\n")
            f.flush()
            os.fsync(f.fileno())
        return True


def _json_default(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.bool_):
        return bool(o)
    raise TypeError(f"not JSON serialisable: {o!r}")


class Progress:
    """Runs done / total, failures and ETA, one line per update on ``stream``."""

    def __init__(self, total: int, skipped: int, label: str, stream: TextIO | None = sys.stderr,
                 every: float = 2.0):
        self.total, self.skipped, self.label = total, skipped, label
        self.stream, self.every = stream, every
        self.done = 0
        self.failed = 0
        self.t0 = time.perf_counter()
        self._last = -math.inf

    def update(self, status: str) -> None:
        self.done += 1
        self.failed += status != "ok"
        now = time.perf_counter()
        todo = self.total - self.skipped
        if self.stream is None or (now - self._last < self.every and self.done < todo):
            return
        self._last = now
        el = now - self.t0
        eta = el / self.done * (todo - self.done)
        self.stream.write(f"{self.label}: {self.skipped + self.done}/{self.total} runs "
                          f"({self.skipped} resumed), {self.failed} failed, "
                          f"{el:.0f} s elapsed, ETA {_fmt_time(eta)}\n")
        self.stream.flush()


def _fmt_time(s: float) -> str:
    if s < 90:
        return f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.1f} min"
    return f"{s / 3600:.1f} h"


def run_serial(runs: Sequence[RunSpec], fmu_paths: dict, store: ResultStore,
               progress: Progress | None = None,
               execute: Callable[..., dict] = execute_run) -> None:
    """Run each run in this process, in order, recording each result.

    The run's modules are imported first (:func:`warm_up`), as in a Dask
    worker, so that no run's CPU time includes them.
    """
    warm_up()
    for r in runs:
        res = execute(r.config, fmu_paths, r.id)
        store.add(res)
        if progress is not None:
            progress.update(res["status"])


def warm_up() -> float:
    """Import the modules a run needs (:data:`RUN_MODULES`); the thread CPU time it took (s)."""
    import importlib

    c0 = time.thread_time()
    for name in RUN_MODULES:
        importlib.import_module(name)
    return time.thread_time() - c0


def warm_up_plugin() -> Any:
    """A :class:`distributed.WorkerPlugin` that runs :func:`warm_up` when a worker starts.

    Dask runs its ``setup`` on every worker of the cluster when it is
    registered (:func:`run_dask` does, before sending the FMUs) and on each
    worker that joins later (a restarted one included); the CPU time it took
    is kept as the worker's attribute ``sac_fmu_warm_up`` (s).
    """
    from distributed import WorkerPlugin

    class WarmUp(WorkerPlugin):
        name = "sac-fmu-warm-up"
        idempotent = True

        def setup(self, worker) -> None:
            worker.sac_fmu_warm_up = warm_up()

    return WarmUp()


def worker_run(config: dict, fmus: dict, run: str) -> dict:
    """The task a Dask worker runs: cache the scattered FMU bytes, then :func:`execute_run`.

    Parameters
    ----------
    config : dict
        The run's configuration.
    fmus : dict
        ``{"plant": (sha256, bytes), "controller": (sha256, bytes)}`` (Dask
        replaces the scattered futures by the bytes on the worker).
    run : str
        The run's id.
    """
    paths = {role: str(fmu_cache_path(digest, data)) for role, (digest, data) in fmus.items()}
    return execute_run(config, paths, run)


def run_dask(runs: Sequence[RunSpec], fmu_files: dict, store: ResultStore,
             scheduler: str | None = None, workers: int | None = None,
             progress: Progress | None = None, client: Any = None) -> dict:
    """Run on a Dask cluster: a LocalCluster, or the scheduler at ``scheduler``.

    Parameters
    ----------
    runs : sequence of RunSpec
        The runs to do (those not yet in ``store``).
    fmu_files : dict
        ``{"plant": Path, "controller": Path}``.
    store : ResultStore
        Where each result is recorded when it arrives.
    scheduler : str, optional
        ``tcp://HOST:PORT`` of a running scheduler; None: a LocalCluster.
    workers : int, optional
        LocalCluster workers (default: one per core); one thread each.
    progress : Progress, optional
    client : distributed.Client, optional
        An existing client (then ``scheduler`` and ``workers`` are unused).

    Returns
    -------
    dict
        ``{"startup": s}``: time to start or connect to the cluster and send the FMUs.
    """
    from distributed import Client, KilledWorker, LocalCluster, as_completed

    t0 = time.perf_counter()
    own: list = []
    if client is None:
        if scheduler is None:
            n = workers or _cores()
            import dask

            # a Nanny hands the configuration of its creation to the worker process
            with dask.config.set(LOCAL_WORKER_CONFIG):
                cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                       dashboard_address=":0")
            own.append(cluster)
            client = Client(cluster)
        else:
            client = Client(scheduler)
        own.insert(0, client)
    try:
        from .spec import file_digest

        client.register_plugin(warm_up_plugin())
        scattered = {}
        for role, path in fmu_files.items():
            data = Path(path).read_bytes()
            digest = file_digest(path)
            scattered[role] = (digest, client.scatter(data, broadcast=True, hash=False))
        startup = time.perf_counter() - t0
        futures = {}
        for r in runs:
            f = client.submit(worker_run, r.config, scattered, r.id, key=f"sac-fmu-run-{r.id}",
                              pure=False, retries=0)
            futures[f] = r
        for fut in as_completed(list(futures)):
            r = futures[fut]
            try:
                res = fut.result()
            except KilledWorker as exc:
                res = {"run": r.id, "status": f"KilledWorker: {exc}"[:300], "error": str(exc),
                       "wall_time": math.nan, "ramp_samples": None, "rows": []}
            except Exception as exc:  # noqa: BLE001 - recorded, the campaign goes on
                res = {"run": r.id, "status": f"{type(exc).__name__}: {exc}"[:300],
                       "error": repr(exc), "wall_time": math.nan, "ramp_samples": None,
                       "rows": []}
            store.add(res)
            if progress is not None:
                progress.update(res["status"])
            fut.release()
        return {"startup": startup}
    finally:
        for o in own:
            # every result is recorded by now: a slow shutdown (a loaded machine) must not
            # fail the campaign
            try:
                o.close(timeout=60)
            except Exception as exc:  # noqa: BLE001
                print(f"warning: closing {type(o).__name__} failed: {type(exc).__name__}: "
                      f"{exc}", file=sys.stderr)


def _cores() -> int:
    """Cores this process may run on (its CPU affinity where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0)) or 1
    except AttributeError:
        return os.cpu_count() or 1


def pending(runs: Iterable[RunSpec], store: ResultStore, retry_failed: bool = False
            ) -> list[RunSpec]:
    """The runs not yet recorded (or recorded as failed, with ``retry_failed``)."""
    out = []
    for r in runs:
        rec = store.results.get(r.id)
        if rec is None or (retry_failed and rec["status"] != "ok"):
            out.append(r)
    return out
