"""The closed-loop SSP archive (controller + ``CMMPlant_mid``) under fmpy's own SSP support.

``fmpy.ssp.simulation.simulate_ssp`` (FMPy 0.3.x) steps every component with
the connector values of the previous step and only then applies the
connections (``do_step`` for each component, then ``end.value =
start.value``): the ``"jacobi"`` exchange of :func:`scenarios.master.closed_loop`
(libcosim's order).  Three differences from that master, handled here:

- every connector starts at 0.0, so the controller's step 0 sees ``y = 0``
  instead of the plant's ``y(t_0)``.  With a noise- and bias-free plant at
  rest ``y(t_0) = 0`` and the runs are bit-identical; with the default
  noise they are bit-identical to the master whose controller sees ``y = 0``
  at step 0 (and differ from the unmodified master);
- open inputs are wired by mistake (``fmpy.ssp.ssd.get_connections`` keeps
  the previous input's ``start_p`` when no connection matches), so the
  archive is written with ``motion_inputs=True``: system inputs ``u_ref``,
  ``direction`` connected to the controller;
- a system input set by ``input[name](t_k)`` reaches the controller one step
  later (it is copied by the connections after the step): the functions
  return the program one sample ahead, and the program starts at rest
  (``u_ref[0] = direction[0] = 0``, the connectors' initial 0).

fmpy also ignores the SSD's ParameterBindings: they are passed as
:func:`fmu_src.ssp.fmpy_parameter_set`.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

fmpy_ssp = pytest.importorskip("fmpy.ssp.simulation")

from fmpy.ssp.ssd import build_path, get_connections, read_ssd  # noqa: E402

from fmu_src.ssp import fmpy_parameter_set, write_closed_loop_ssp  # noqa: E402
from fmu_src import master  # noqa: E402

H = 0.0025
N = 400  # 1.0 s
RECORD = ("u_s", "u_c", "mode")
PLANT_OUT = ("velocity", "position")
#: Contract preset of the controller at the build capacity 8 of ``fmu_dir``
#: (the default preset needs n_max 12); it adapts within the run.
PRESET = "paper"
QUIET = {"noise_std": 0.0, "sensor_bias": 0.0}


def _program() -> tuple[np.ndarray, np.ndarray]:
    """Rest, +X move, rest, -X move, rest (starts at rest, as fmpy's connectors)."""
    u_ref = np.zeros(N)
    direction = np.zeros(N, dtype=int)
    u_ref[20:180], direction[20:180] = 1.0, 1
    u_ref[220:380], direction[220:380] = -1.0, -1
    return u_ref, direction


def _write(fmu_dir: Path, tmp_path: Path, plant_parameters: dict) -> tuple[Path, dict]:
    values = master.controller_start_values(PRESET)
    ssp = write_closed_loop_ssp(
        tmp_path / "table2_fmpy.ssp", fmu_dir / master.CONTROLLER_FMU,
        fmu_dir / master.PLANT_FMUS["mid"], stop_time=N * H, controller_parameters=values,
        plant_parameters={"seed": 0, **plant_parameters}, motion_inputs=True,
        controller_outputs=RECORD, plant_outputs=PLANT_OUT)
    return ssp, values


def _simulate_ssp(ssp: Path, u_ref: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """fmpy's simulate_ssp over the program: N steps of H."""
    def ahead(seq):
        seq = list(seq)
        # fmpy's time is accumulated (t += h): round to the sample index
        return lambda t: seq[min(int(round(t / H)) + 1, N - 1)]

    assert u_ref[0] == 0.0 and direction[0] == 0
    # stop half a step early: N steps whatever the rounding of fmpy's t += h
    return fmpy_ssp.simulate_ssp(str(ssp), stop_time=(N - 0.5) * H, step_size=H,
                                 parameter_set=fmpy_parameter_set(ssp),
                                 input={"u_ref": ahead(u_ref), "direction": ahead(direction)})


def _assert_same(r: np.ndarray, ref: dict, u_ref: np.ndarray, direction: np.ndarray) -> None:
    """fmpy's rows (after step k) against a closed_loop result (before step k)."""
    assert len(r) == N
    np.testing.assert_allclose(r["time"], np.arange(N) * H, rtol=0, atol=1e-12)  # t += h
    # the controller saw the program at its own sample (the one-sample lead)
    assert np.array_equal(r["controller.u_ref"][:-1], u_ref[1:])
    assert np.array_equal(r["controller.direction"][:-1], direction[1:])
    # plant outputs after step k = the master's at t_{k+1}
    assert np.array_equal(r["plant.y"][:-1], ref["y"][1:])
    assert np.array_equal(r["controller.y"], r["plant.y"])
    for name in PLANT_OUT:
        assert np.array_equal(r[f"plant.{name}"][:-1], ref[name][1:]), name
    # the controller's u of step k, and the u the plant applied over step k
    assert np.array_equal(r["controller.u"], ref["u"])
    assert np.array_equal(np.r_[0.0, r["plant.u"][:-1]], ref["u_applied"])
    for name in RECORD:
        assert np.array_equal(r[f"controller.{name}"], ref[name]), name


class _FirstSampleZero:
    """The controller FMU seeing ``y = 0`` at its first step (fmpy's initial connector).

    A Python-controller object for :func:`scenarios.master.closed_loop`.
    """

    def __init__(self, ctrl: master.FmuInstance):
        self.ctrl = ctrl
        self.k = 0

    def step(self, y: float, u_ref: float, direction: int) -> dict:
        self.ctrl.set({"y": 0.0 if self.k == 0 else y, "u_ref": u_ref, "direction": direction})
        self.k += 1
        self.ctrl.do_step(H)
        return {name: self.ctrl.get(name) for name in ("u",) + RECORD}


def test_parameter_set_is_the_archives_bindings_typed(fmu_dir, tmp_path):
    """fmpy_parameter_set: every binding of the archive, prefixed, with its Python type."""
    ssp, values = _write(fmu_dir, tmp_path, QUIET)
    got = {p.name: p.value for p in fmpy_parameter_set(ssp).parameters}
    want = {f"controller.{k}": v for k, v in values.items()}
    want.update({"plant.seed": 0, "plant.noise_std": 0.0, "plant.sensor_bias": 0.0})
    assert got == want
    assert all(type(got[k]) is type(v) for k, v in want.items())
    # a False Boolean is kept False (fmpy would set the SSV text "false" as True)
    assert got["controller.relative_weight"] is False


def test_fmpy_wires_every_input_to_its_source(fmu_dir, tmp_path):
    """With motion_inputs fmpy's connection list is the SSD's; without, it is not."""
    ssp, _ = _write(fmu_dir, tmp_path, QUIET)
    pairs = {(build_path(b), build_path(a)) for a, b in get_connections(read_ssd(str(ssp)).system)}
    assert pairs == {("closed_loop.controller.y", "closed_loop.plant.y"),
                     ("closed_loop.plant.u", "closed_loop.controller.u"),
                     ("closed_loop.controller.u_ref", "closed_loop.u_ref"),
                     ("closed_loop.controller.direction", "closed_loop.direction")}
    # the libcosim archive (open motion inputs): fmpy wires them to plant.y
    plain = write_closed_loop_ssp(tmp_path / "plain.ssp", fmu_dir / master.CONTROLLER_FMU,
                                  fmu_dir / master.PLANT_FMUS["mid"])
    pairs = {(build_path(b), build_path(a))
             for a, b in get_connections(read_ssd(str(plain)).system)}
    assert ("closed_loop.controller.u_ref", "closed_loop.plant.y") in pairs


def test_simulate_ssp_equals_fmpy_master_jacobi(fmu_dir, tmp_path):
    """Noise-free plant at rest (y(t_0) = 0): bit-identical to closed_loop(exchange="jacobi")."""
    u_ref, direction = _program()
    ssp, values = _write(fmu_dir, tmp_path, QUIET)
    r = _simulate_ssp(ssp, u_ref, direction)
    ref = master.run_controlled(fmu_dir, "mid", u_ref, direction, H, values, seed=0,
                               record=RECORD, plant_parameters=QUIET, exchange="jacobi")
    assert ref["y"][0] == 0.0 and ref["u_applied"][0] == 0.0  # fmpy's initial connectors
    # the run exercises the controller: it adapts, switches mode and moves the axis
    assert np.count_nonzero(ref["u_c"]) > N // 4 and len(np.unique(ref["mode"])) > 1
    assert np.abs(ref["position"]).max() > 0.0 and np.all(np.isfinite(ref["y"]))
    _assert_same(r, ref, u_ref, direction)
    # and the contract's other order is a different run
    gs = master.run_controlled(fmu_dir, "mid", u_ref, direction, H, values, seed=0,
                              record=RECORD, plant_parameters=QUIET, exchange="gauss-seidel")
    assert not np.array_equal(r["controller.u"], gs["u"])


def test_simulate_ssp_with_noise_differs_only_by_the_first_input(fmu_dir, tmp_path):
    """Default plant noise: fmpy = jacobi master whose controller sees y = 0 at step 0."""
    u_ref, direction = _program()
    ssp, values = _write(fmu_dir, tmp_path, {})
    r = _simulate_ssp(ssp, u_ref, direction)
    with master.open_plant(fmu_dir, "mid", seed=0) as plant, \
            master.open_controller(fmu_dir, values) as ctrl:
        ref = master.closed_loop(plant, _FirstSampleZero(ctrl), u_ref, direction, H,
                                record=RECORD, exchange="jacobi")
    _assert_same(r, ref, u_ref, direction)
    # the unmodified master (controller sees y(t_0) = bias + noise) is another run
    fj = master.run_controlled(fmu_dir, "mid", u_ref, direction, H, values, seed=0,
                              record=RECORD, exchange="jacobi")
    assert fj["y"][0] != 0.0
    assert not np.array_equal(r["controller.u"], fj["u"])
