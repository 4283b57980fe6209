"""Tests of the campaign runner (``sac-fmu campaign``, :mod:`sac_fmu.campaign`).

Tiny runs (one or two short motion cycles, two ramp lengths) keep each
campaign to a few seconds.  References: the Python plant and controller
(:mod:`scenarios.closed_loop`) for the metrics of a run, an in-process
execution for the Dask ones, and the plant family's table drawn directly
with numpy for the family sampler.
"""
from __future__ import annotations

import csv
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sac_fmu.campaign import SpecError, prepare, run_campaign
from sac_fmu.campaign.runner import ramp_reference
from sac_fmu.campaign.spec import expand_runs, load_spec

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.fmu

TINY = """
[campaign]
name = "tiny"
plant_fmu = "CMMPlant.fmu"
cycles = {cycles}
seeds = {seeds}
plants = {plants}
family_seed = 3
timeout = {timeout}

[motion]
speed = 1.0
move = 0.65
rest = 0.65
lead = 0.05

[baseline]
ramp_samples = [20]

[controller]
preset = "default"

[plant]
arm_extension = {{ dist = "uniform", low = 0.3, high = 1.0 }}
servo_frequency = {{ dist = "uniform", low = 10.0, high = 16.0 }}
"""


def _spec(tmp_path: Path, name: str = "tiny.toml", cycles: int = 1, seeds=(0,), plants: int = 2,
          timeout: float = 120.0, extra: str = "") -> Path:
    p = tmp_path / name
    p.write_text(TINY.format(cycles=cycles, seeds=list(seeds), plants=plants,
                             timeout=timeout) + extra)
    return p


def _strip(rows):
    return [{k: v for k, v in r.items() if k != "wall_time"} for r in rows]


def _csv(path: Path) -> list[dict]:
    with open(path) as f:
        return list(csv.DictReader(f))


# ------------------------------------------------------------------ spec checks

@pytest.mark.parametrize("extra, needle", [
    ('"arm_mode_dampng" = 0.01\n', "'arm_mode_dampng'"),
    ("servo_gain = { dist = \"uniform\", low = 0.07, high = 0.035 }\n", "low must be < high"),
    ("noise_std = { dist = \"log-uniform\", low = 0.0, high = 0.005 }\n", "low > 0"),
    ("servo_gain = { dist = \"gaussian\", low = 0.03, high = 0.07 }\n", "'gaussian'"),
    ("noise_std = -0.001\n", "noise_std = -0.001 is outside"),
    ("servo_delay = { dist = \"uniform\", low = 0.001, high = 0.006, drift = "
     "{ dist = \"uniform\", low = 0.0, high = 0.001 } }\n", "needs a tunable parameter"),
    ("servo_damping = [0.6, 0.6]\n", "grid values repeat"),
    ("arm_length_retracted = 2.0\n", "arm_length_retracted must be <= arm_length_extended"),
])
def test_bad_plant_entries_are_refused_naming_them(sac_dist, tmp_path, extra, needle):
    spec = _spec(tmp_path, extra=extra)
    out = tmp_path / "out"
    with pytest.raises(SpecError, match=None) as err:
        run_campaign(spec, out, sac_dist, workers=0, stream=None)
    assert needle in str(err.value)
    assert not out.exists()  # refused before anything ran


@pytest.mark.parametrize("text, needle", [
    ("[campaing]\nname = 'x'\n", "'campaing' (did you mean 'campaign'?)"),
    ("[campaign]\ncylces = 2\n", "'cylces' (did you mean 'cycles'?)"),
    ("[motion]\nsped = 1.0\n", "'sped' (did you mean 'speed'?)"),
    ("[controller]\nforgeting = 0.99\n", "'forgeting' (did you mean 'forgetting'?)"),
    ("[controller]\nforgetting = 1.2\n", "forgetting"),
    ("[controller]\nforgetting = [0.99, 1.5]\n", "1.5"),
    ("[campaign]\nplants = 3\n", "needs at least one [plant] distribution"),
    ("[campaign]\nseeds = [0, 0]\n", "seeds repeat"),
    ("[plant]\nseed = 1\n", "[campaign] seeds"),
    ("[campaign]\nname = 'x'\n[plant\n", "not valid TOML"),
    ("[baseline]\nmax_delay = -0.1\n", "max_delay must be >= 0"),
    ("[baseline]\nramp_samples = [0, 10]\n", "ramp_samples must be"),
    ("[fault]\nkind = \"sensor stuk\"\n", "did you mean 'sensor stuck'"),
])
def test_bad_specs_are_refused_naming_the_key(sac_dist, tmp_path, text, needle):
    spec = tmp_path / "bad.toml"
    spec.write_text(text)
    out = tmp_path / "out"
    with pytest.raises(SpecError) as err:
        run_campaign(spec, out, sac_dist, workers=0, stream=None)
    assert needle in str(err.value)
    assert not out.exists()


def test_cli_refuses_a_bad_spec_with_exit_status_2(sac_dist, tmp_path, capsys):
    from sac_fmu.cli import main

    spec = _spec(tmp_path, extra="'filter_cutof' = 45.0\n")
    assert main(["campaign", str(spec), "--dist", str(sac_dist), "--workers", "0",
                 "--out", str(tmp_path / "o")]) == 2
    assert not (tmp_path / "o").exists()
    err = capsys.readouterr().err
    assert "'filter_cutof'" in err and "did you mean 'filter_cutoff'" in err


# ------------------------------------------------------------------ variants

VARIANTS = """
[variants]
"paper" = { preset = "paper" }
"slow forgetting" = { forgetting = 0.995, horizon = 12 }
"""


def test_variants_give_one_run_set_each_with_the_presets_values(sac_dist, tmp_path):
    from controller import ControllerParameters

    spec, runs, _ = prepare(_spec(tmp_path, plants=2, seeds=(0, 1), extra=VARIANTS), sac_dist)
    assert len(runs) == 2 * 2 * 2
    assert [r.labels["variant"] for r in runs] == ["paper"] * 4 + ["slow forgetting"] * 4
    assert all(r.swept[0] == "variant" for r in runs)
    plain = prepare(_spec(tmp_path, "plain.toml", plants=2, seeds=(0, 1)), sac_dist)[1]
    ref = {"paper": ControllerParameters.preset("paper").as_dict(),
           "slow forgetting": ControllerParameters.preset("default", forgetting=0.995,
                                                          horizon=12).as_dict()}
    for i, r in enumerate(runs):
        # the same plants, seeds and motion as without variants; only the controller differs
        other = plain[i % 4]
        assert {k: v for k, v in r.config.items() if k != "controller"} == \
            {k: v for k, v in other.config.items() if k != "controller"}
        assert r.labels == {"variant": r.labels["variant"], **other.labels}
        assert r.config["controller"] == pytest.approx(ref[r.labels["variant"]])
    assert len({r.id for r in runs}) == 8


def test_a_variant_runs_as_the_same_controller_table_would(sac_dist, tmp_path):
    spec = _spec(tmp_path, plants=1, extra=VARIANTS)
    res = run_campaign(spec, tmp_path / "v", sac_dist, workers=0, stream=None, plots=False)
    assert res.total == 2 and res.failed == 0
    ref_spec = _spec(tmp_path, "ref.toml", plants=1).read_text().replace(
        '[controller]\npreset = "default"', '[controller]\npreset = "default"\n'
        'forgetting = 0.995\nhorizon = 12')
    (tmp_path / "ref.toml").write_text(ref_spec)
    ref = run_campaign(tmp_path / "ref.toml", tmp_path / "r", sac_dist, workers=0, stream=None,
                       plots=False)
    mine = [{k: v for k, v in r.items() if k != "variant"} for r in res.rows
            if r["variant"] == "slow forgetting"]
    assert _strip(mine) == _strip(ref.rows)
    assert [r["variant"] for r in _csv(tmp_path / "v" / "results.csv")] == \
        ["paper"] * 4 + ["slow forgetting"] * 4
    assert "## By variant" in res.summary and "| slow forgetting | 1 |" in res.summary


@pytest.mark.parametrize("variants, needle", [
    ('"a" = { forgeting = 0.99 }\n', "'forgeting' (did you mean 'forgetting'?)"),
    ('"a" = { forgetting = [0.99, 0.995] }\n', "a variant's values are scalars"),
    ('"a" = { forgetting = 1.5 }\n', "forgetting"),
    ('"a" = { preset = "papr" }\n', "[variants] 'a' preset"),
    ('"a" = 0.99\n', "must be a table of controller parameter overrides"),
    ('"a" = { forgetting = 0.99 }\n"b" = { forgetting = 0.99 }\n', "give the same controller"),
    ('"a" = { }\n"b" = { preset = "default" }\n', "'b' and 'a' give the same"),
    ('"a" = { horizon = 12 }\n', "also a grid in [controller]"),
    ('', "[variants] is empty"),
])
def test_bad_variants_are_refused_naming_them(sac_dist, tmp_path, variants, needle):
    spec = _spec(tmp_path, extra="[variants]\n" + variants)
    spec.write_text(spec.read_text().replace('[controller]\npreset = "default"',
                                             '[controller]\npreset = "default"\n'
                                             'horizon = [10, 20]'))
    out = tmp_path / "out"
    with pytest.raises(SpecError) as err:
        run_campaign(spec, out, sac_dist, workers=0, stream=None)
    assert needle in str(err.value)
    assert not out.exists()


def test_variant_table_quantiles_against_numpy():
    from sac_fmu.campaign.report import variant_table

    rng = np.random.default_rng(5)
    rows = []
    for v in ("a", "b"):
        for run in range(7):
            for phase in ("cold", "warm"):
                for e in range(4):
                    rows.append({"variant": v, "run": f"{v}{run}", "phase": phase,
                                 "improvement": float(rng.normal()),
                                 "improvement_vs_ff": float(rng.normal()),
                                 "motion_delay": float(rng.uniform(0, 0.1))})
    rows[3]["improvement"] = math.nan  # not counted
    tab = variant_table(rows, ["b", "a"])
    assert [t[0] for t in tab] == ["b", "a"] and tab[0][1] == 7
    for t, v in zip(tab, ("b", "a")):
        cells = []
        for phase in ("cold", "warm"):
            for key in ("improvement", "improvement_vs_ff"):
                x = [r[key] for r in rows if r["variant"] == v and r["phase"] == phase
                     and np.isfinite(r[key])]
                cells += [np.percentile(x, 10), np.percentile(x, 50)]
        assert t[2:10] == pytest.approx(cells, rel=1e-12)
        assert t[10] == max(r["motion_delay"] for r in rows if r["variant"] == v)
        assert t[11] == sum(1 for r in rows if r["variant"] == v and r["improvement"] < -0.02)


# ------------------------------------------------------------------ a run against references

def test_ramp_reference_against_convolution():
    u = np.concatenate([np.zeros(5), np.ones(40), -np.ones(30), np.zeros(10)])
    for L in (1, 2, 7, 30):
        ref = np.convolve(np.concatenate([np.zeros(L - 1), u]), np.ones(L) / L, mode="valid")
        assert np.allclose(ramp_reference(u, L), ref, rtol=0, atol=1e-15)
    assert np.allclose(np.diff(ramp_reference(u, 10)[5:15]), 0.1)  # a linear ramp


def test_run_metrics_against_the_python_plant_and_controller(sac_dist, tmp_path):
    """J without, with the ramp, with control and feed-forward against the Python harness."""
    from controller import ControllerParameters, SupervisoryAdaptiveController
    from plant_models import PlantParameters
    from scenarios.closed_loop import run_closed_loop, run_open_loop
    from scenarios.metrics import EVENT_NAMES, performance_index
    from scenarios.motion import MotionProgram

    spec = _spec(tmp_path, plants=1, extra="")
    res = run_campaign(spec, tmp_path / "out", sac_dist, workers=0, stream=None, plots=False)
    _, runs, _ = prepare(spec, sac_dist)
    (run,) = runs
    assert res.failed == 0 and len(res.rows) == 4
    pp = PlantParameters(**run.config["plant"])
    prog = MotionProgram.standard(speed=1.0, move=0.65, rest=0.65, lead=0.05)
    ref_without = run_open_loop(pp, prog)
    ramp = MotionProgram(u_ref=ramp_reference(prog.u_ref, 20), direction=prog.direction,
                         events=prog.events)
    ref_ramp = run_open_loop(pp, ramp)
    cp = ControllerParameters.preset("default")
    ref_with = run_closed_loop(pp, SupervisoryAdaptiveController(cp), prog, record=("u_c",))
    ref_ff = run_closed_loop(pp, SupervisoryAdaptiveController(
        ControllerParameters.preset("default", enable_control=False)), prog, record=("u_c",))
    for row, e in zip(res.rows, EVENT_NAMES):
        k0 = prog.events[e]
        assert row["event"] == e and row["phase"] == "cold"
        assert math.isclose(row["J_without"], performance_index(ref_without["y"], k0),
                            rel_tol=1e-10)
        assert math.isclose(row["J_with"], performance_index(ref_with["y"], k0), rel_tol=1e-7)
        assert math.isclose(row["J_ff"], performance_index(ref_ff["y"], k0), rel_tol=1e-7)
        assert row["improvement"] == pytest.approx(1 - row["J_with"] / row["J_without"])
        assert row["improvement_vs_ff"] == pytest.approx(1 - row["J_with"] / row["J_ff"])
        if row["ramp_samples"] == 20:
            assert math.isclose(row["J_ramp"], performance_index(ref_ramp["y"], k0),
                                rel_tol=1e-10)
        else:  # the ramp did not fit the controller's motion budget: no ramp
            assert row["ramp_samples"] == 1 and row["J_ramp"] == row["J_without"]


# ------------------------------------------------------------------ engine

def test_in_process_and_two_worker_local_cluster_give_identical_rows(sac_dist, tmp_path):
    from distributed import Client, LocalCluster

    spec = _spec(tmp_path, plants=2, seeds=(0, 1))
    serial = run_campaign(spec, tmp_path / "serial", sac_dist, workers=0, stream=None,
                          plots=False)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=":0") as cluster, Client(cluster) as client:
        dask = run_campaign(spec, tmp_path / "dask", sac_dist, client=client, stream=None,
                            plots=False)
        assert len(client.scheduler_info()["workers"]) == 2
        # every worker imported the run's modules when the campaign registered its plugin
        from sac_fmu.campaign.engine import RUN_MODULES

        warm = client.run(lambda dask_worker: (getattr(dask_worker, "sac_fmu_warm_up", None),
                                               sorted(set(RUN_MODULES) & set(sys.modules))))
        assert all(t is not None and t > 0 and m == sorted(RUN_MODULES)
                   for t, m in warm.values()), warm
    assert serial.total == dask.total == 4 and dask.executed == 4
    assert len(serial.rows) == 16
    assert _strip(serial.rows) == _strip(dask.rows)
    a = _csv(tmp_path / "serial" / "results.csv")
    b = _csv(tmp_path / "dask" / "results.csv")
    assert _strip(a) == _strip(b)
    assert all(r["status"] == "ok" for r in a)


def test_resume_skips_finished_runs_and_only_reproduces_one(sac_dist, tmp_path):
    out = tmp_path / "out"
    first = run_campaign(_spec(tmp_path, "a.toml", seeds=(0, 1), plants=1), out, sac_dist,
                         workers=0, stream=None, plots=False)
    assert (first.total, first.executed, first.skipped) == (2, 2, 0)
    lines = (out / "runs.jsonl").read_text().splitlines()
    assert len(lines) == 2
    again = run_campaign(_spec(tmp_path, "b.toml", seeds=(0, 1, 2), plants=1), out, sac_dist,
                         workers=0, stream=None, plots=False)
    assert (again.total, again.executed, again.skipped) == (3, 1, 2)
    recs = [json.loads(x) for x in (out / "runs.jsonl").read_text().splitlines()]
    assert len(recs) == 3 and len({r["run"] for r in recs}) == 3
    assert _strip(again.rows[:8]) == _strip(first.rows)
    # --only reruns one run alone, in its own folder, with the same rows
    rid = first.rows[4]["run"]
    only = run_campaign(tmp_path / "a.toml", out, sac_dist, only=rid, stream=None, plots=False)
    assert only.out == out / f"only-{rid}" and only.executed == 1
    assert _strip(only.rows) == _strip(first.rows[4:8])
    with pytest.raises(SpecError, match="no run"):
        run_campaign(tmp_path / "a.toml", out, sac_dist, only="0123456789abcdef", stream=None)


def test_failing_runs_are_recorded_and_the_campaign_goes_on(sac_dist, tmp_path, monkeypatch):
    from fmu_src.master import CosimError
    from sac_fmu.campaign import runner

    real = runner._simulate

    def flaky(config, paths, t0):
        if config["plant"]["seed"] == 1:
            raise CosimError("CMMPlant.fmu: doStep at t=0.5 returned status 3")
        return real(config, paths, t0)

    monkeypatch.setattr(runner, "_simulate", flaky)
    res = run_campaign(_spec(tmp_path, seeds=(0, 1, 2), plants=1), tmp_path / "out", sac_dist,
                       workers=0, stream=None, plots=False)
    assert (res.total, res.failed) == (3, 1)
    by_seed = {}
    for r in _csv(tmp_path / "out" / "results.csv"):
        by_seed.setdefault(r["seed"], []).append(r)
    assert [len(by_seed[s]) for s in ("0", "1", "2")] == [4, 1, 4]
    assert by_seed["1"][0]["status"].startswith("CosimError: CMMPlant.fmu: doStep")
    assert by_seed["1"][0]["J_with"] == "nan"
    assert all(r["status"] == "ok" for s in ("0", "2") for r in by_seed[s])
    summary = (tmp_path / "out" / "summary.md").read_text()
    assert "## Failed runs" in summary and by_seed["1"][0]["run"] in summary


def test_a_run_over_its_time_limit_is_recorded_as_a_timeout(sac_dist, tmp_path):
    res = run_campaign(_spec(tmp_path, plants=1, timeout=1e-6), tmp_path / "out", sac_dist,
                       workers=0, stream=None, plots=False)
    assert res.failed == 1
    assert res.rows[0]["status"].startswith("RunTimeout: run exceeded its time limit")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_scheduler_and_workers_as_subprocesses_survive_a_killed_worker(sac_dist, tmp_path):
    """A real ``dask scheduler`` and two ``dask worker``; one is killed mid-campaign."""
    dask = Path(sys.executable).with_name("dask")
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
           "PYTHONPATH": str(ROOT)}
    logs = tmp_path / "logs"
    logs.mkdir()
    procs = []

    def start(args, name):
        f = open(logs / f"{name}.log", "w")
        p = subprocess.Popen([str(dask), *args], stdout=f, stderr=subprocess.STDOUT, env=env,
                             cwd=tmp_path, start_new_session=True)
        procs.append(p)
        return p

    spec = _spec(tmp_path, plants=2, seeds=(0, 1))
    out = tmp_path / "out"
    try:
        start(["scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
              "scheduler")
        workers = [start(["worker", addr, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                          "--name", f"w{i}"], f"worker{i}") for i in range(2)]
        from distributed import Client

        with Client(addr, timeout=60) as c:
            c.wait_for_workers(2, timeout=60)
        camp = subprocess.Popen(
            [sys.executable, "-m", "sac_fmu.campaign", str(spec), "--scheduler", addr,
             "--dist", str(sac_dist), "--out", str(out)], env=env, cwd=ROOT,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        store = out / "runs.jsonl"
        t_end = time.monotonic() + 240
        while time.monotonic() < t_end and camp.poll() is None:
            if store.exists() and store.read_text().count("\n") >= 1:
                break
            time.sleep(0.05)
        done_at_kill = store.read_text().count("\n")
        assert 1 <= done_at_kill < 4, "the worker must be killed mid-campaign"
        workers[0].send_signal(signal.SIGKILL)
        text, _ = camp.communicate(timeout=300)
        assert camp.returncode == 0, text
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
    recs = [json.loads(x) for x in store.read_text().splitlines()]
    ids = [r["run"] for r in recs]
    assert len(ids) == 4 and len(set(ids)) == 4
    assert all(r["status"] == "ok" for r in recs)
    rows = _csv(out / "results.csv")
    assert len(rows) == 4 * 4
    assert sorted({r["run"] for r in rows}) == sorted(ids)
    # the same rows as in this process
    ref = run_campaign(spec, tmp_path / "ref", sac_dist, workers=0, stream=None, plots=False)
    assert _strip(_csv(tmp_path / "ref" / "results.csv")) == _strip(rows)
    assert ref.total == 4


# ------------------------------------------------------------------ the plant family

def test_family_spec_draws_the_same_plants_as_sample_family_plant(sac_dist):
    """campaigns/family.toml against plant_models.family (a second implementation)."""
    from plant_models.family import FAMILY_TABLE, draw_family_plant, sample_family_plant
    from sac_fmu.campaign.spec import read_fmu_variables

    spec = load_spec(ROOT / "campaigns" / "family.toml")
    assert spec.plants >= 200 and spec.cycles >= 2
    ctrl = read_fmu_variables(sac_dist / "SupervisoryAdaptiveController.fmu")
    plant = read_fmu_variables(sac_dist / "CMMPlant.fmu")
    runs = expand_runs(spec, plant, ctrl)  # validated against the plant FMU
    assert len(runs) == spec.plants * len(spec.seeds)
    drawn = [n for n in runs[0].labels if n not in ("plant_index", "seed", "arm_extension_end")]
    assert drawn == [r.name for r in FAMILY_TABLE if r.name != "arm_extension_drift"]
    for run in runs:
        i = run.labels["plant_index"]
        ref = sample_family_plant(i, spec.family_seed)
        got = {n: run.labels[n] for n in drawn}
        assert got == ref, i  # bit for bit
        assert run.labels["arm_extension_end"] == \
            draw_family_plant(i, spec.family_seed).arm_extension_final
        assert run.config["drift"] == {"arm_extension": run.labels["arm_extension_end"]}
        assert {k: run.config["plant"][k] for k in drawn} == ref


def test_drift_schedule_equals_the_family_extension_schedule():
    from plant_models.family import extension_schedule
    from sac_fmu.campaign.runner import _Stepper

    for a, b, n in ((0.2, 0.5, 1000), (0.9, 1.0, 2160), (0.6, 0.3, 777), (1.0, 0.0, 41)):
        st = _Stepper({"arm_extension": (a, b)}, n, 40, math.inf)
        ours = np.array([st.value(a, b, k) for k in range(n)])
        assert np.allclose(ours, extension_schedule(a, b, n, every=40), rtol=0, atol=1e-15)

        class Plant:
            values: list = []

            def set(self, v):
                self.values.append((k, v["arm_extension"]))

        p = Plant()
        for k in range(n):
            st(k, p)
        assert [k for k, _ in p.values] == list(range(0, n, 40))  # set once per block
        assert all(v == ours[k] for k, v in p.values)


def test_fault_runs_against_the_faults_scenario(sac_dist, tmp_path):
    """A sensor-stuck campaign run against scenarios.faults' own fault run and reference."""
    from scenarios import cosim
    from scenarios import faults as F
    from scenarios.closed_loop import repeat_program
    from scenarios.metrics import EVENT_NAMES, performance_index
    from scenarios.motion import MotionProgram

    spec = tmp_path / "f.toml"
    spec.write_text("""
[campaign]
cycles = 3
[motion]
move = 0.65
rest = 0.65
lead = 0.05
[baseline]
ramp_samples = [1]
[plant]
arm_extension = 1.0
[fault]
kind = "sensor stuck"
cycle = 2
""")
    res = run_campaign(spec, tmp_path / "out", sac_dist, workers=0, stream=None, plots=False)
    assert res.failed == 0 and len(res.rows) == 12
    one = MotionProgram.standard(move=0.65, rest=0.65, lead=0.05)
    prog, _ = repeat_program(one, 3)
    n1 = len(one.u_ref)
    named = MotionProgram(u_ref=prog.u_ref, direction=prog.direction,
                          events={f"c{c + 1} {e}": c * n1 + one.events[e]
                                  for c in range(3) for e in EVENT_NAMES})
    fault = F.faults_for(named, 1)[0]
    assert fault.name == "sensor stuck"
    values = cosim.controller_start_values("default")
    r_fault = F._run_one(sac_dist, named, fault, 0, 1.0, values, None)
    r_ref = F._run_one(sac_dist, named, None, 0, 1.0, values, None)
    for row in res.rows:
        k0 = named.events[f"c{row['cycle']} {row['event']}"]
        jf, jr = performance_index(r_fault["y"], k0), performance_index(r_ref["y"], k0)
        assert math.isclose(row["J_fault"], jf, rel_tol=1e-9)
        assert math.isclose(row["fault_ratio"], jf / jr, rel_tol=1e-7)
        assert math.isclose(row["J_with"], jr, rel_tol=1e-7)
    assert {r["fault_window"] for r in res.rows if r["cycle"] == 1} == {"before"}
    assert [r["fault_window"] for r in res.rows if r["cycle"] == 2][0] == "during"
    summary = (tmp_path / "out" / "summary.md").read_text()
    assert "## Faults" in summary and "| sensor stuck |" in summary
