"""Thin FMU adapter of :class:`controller.SupervisoryAdaptiveController`.

One variable table (:func:`controller_variables`), built from the
controller's own parameter table :data:`controller.parameters.PARAMETER_SPECS`
(nothing duplicated here), and one adapter class
(:class:`SacControllerSlave`). :func:`fmu_specs` gives the single FMU
``SupervisoryAdaptiveController`` (``docs/interface.md``) at a build
capacity ``n_max`` (``sac-fmu build --n-max 12``): outputs ``a[1]..a[N]``,
``b[0]..b[N-1]``, ``loss[1]..loss[N]`` with ``N = n_max``; the parameter
``n_max`` (and ``n_init``) is bounded by that capacity.

Behaviour at the FMI boundary (documented in ``docs/interface.md`` and the FMU's
``documentation/index.html``):

- a ``doStep`` of one ``sample_period`` is one sample
  (``SupervisoryAdaptiveController.step``); a step of a whole multiple ``m``
  of it runs ``m`` samples with the inputs held
  (``SupervisoryAdaptiveController.step_held``: held values are not
  measurements, nothing is estimated from them and ``u = u_s``); any other
  step is an error naming both values (:class:`fmu_src.fmi_base.ThinSlave`);
- parameters set before ``exitInitializationMode`` are checked one by one
  against their declared type and range when set, and as a whole
  (:class:`controller.parameters.ControllerParameters`, cross-checks such as
  ``n_init <= n_max``) at ``exitInitializationMode``: an invalid set is an
  error there, with a log line naming the parameter, its value and the range;
- a bad sample (``y`` or ``u_ref`` NaN, infinite or beyond
  :data:`INPUT_LIMIT` in magnitude, ``direction`` not in {-1, 0, 1}) gives a
  warning naming the value and is skipped: the controller state is
  unchanged, every output (``u`` included) holds its last value, and the
  following samples continue exactly as if the bad sample had not been sent.
"""
from __future__ import annotations

import importlib
from typing import Any, Mapping, Optional

from pythonfmu.enums import Fmi2Status

from fmu_src.fmi_base import FmuSpec, ThinSlave, VarSpec
from fmu_src.validation import check_integer, check_real

#: Project packages bundled in the controller FMU.
PACKAGES = ("controller",)

#: Model identifier of the controller FMU (contract name).
MODEL_IDENTIFIER = "SupervisoryAdaptiveController"

#: Largest accepted magnitude of ``y`` and ``u_ref`` (V); beyond it a sample is
#: taken as a sensor or master fault and skipped (accelerometer amplifiers
#: and servo inputs work within +-10 V).
INPUT_LIMIT = 1.0e6

#: Units of the controller's parameter table -> FMI unit (fmi_base.UNIT_DEFINITIONS).
_UNITS = {"s": "s", "": "1", "sample": "1", "sigma": "1", "V^2": "V2", "V": "V"}

# Outputs other than the coefficient arrays: name -> (type, unit, description).
_SCALAR_OUTPUTS = {
    "u": ("Real", "V", "Command to the servo u = u_s + u_c (saturated to [u_min, u_max])"),
    "u_s": ("Real", "V", "Reference after the supervisory smoothing rule (eq. 15)"),
    "u_c": ("Real", "V", "Active vibration-control command (eq. 10)"),
    "order": ("Integer", "1", "Model order in use (accepted by the supervisor)"),
    "order_test": ("Integer", "1", "Order the F-test indicates this sample"),
    "residual": ("Real", "V", "Residual of the highest-order model"),
    "y_pred2": ("Real", "V", "Two-step-ahead prediction of y from the Kalman state (Fig. 7)"),
    "y_pred2_arx": ("Real", "V", "Two-step-ahead forecast of y from the ARX model in use and "
                    "the measured past (Fig. 6)"),
    "noise_mean": ("Real", "V", "Estimated measurement mean (eq. 11)"),
    "identifiable": ("Boolean", "1", "The identifiability condition holds"),
    "estimating": ("Boolean", "1", "Parameter estimation is running (not frozen)"),
    "abrupt_change": ("Boolean", "1", "An abrupt change was detected or signalled this sample"),
    "variance_ratio": ("Real", "1", "Residual variance-ratio statistic f (eq. 13)"),
    "cusum_high": ("Real", "1", "CUSUM sum S_H (eq. 14), standardised residual"),
    "cusum_low": ("Real", "1", "CUSUM sum S_L (eq. 14), standardised residual"),
    "mode": ("Integer", "1", "0 = transient: supervisory rule only, 1 = adaptive control active"),
}
_BAD_OUTPUT_START = {"Real": 0.0, "Integer": 0, "Boolean": False}


def array_names(n_max: int) -> tuple:
    """FMI names of the array outputs at capacity ``n_max``: (a, b, loss) name tuples."""
    return (tuple(f"a[{i}]" for i in range(1, n_max + 1)),
            tuple(f"b[{i}]" for i in range(n_max)),
            tuple(f"loss[{i}]" for i in range(1, n_max + 1)))


def _parameter_rows(n_max: int) -> list:
    from controller.parameters import PARAMETER_SPECS

    rows = []
    for p in PARAMETER_SPECS:
        typ = p.fmi_type
        default, lo, hi = p.default, p.min, p.max
        if p.name in ("n_max", "n_init"):
            # bounded by the build capacity (the number of array outputs)
            hi = n_max if hi is None else min(hi, n_max)
            default = min(default, n_max)
        unit = _UNITS.get(p.unit)
        if unit is None:
            raise ValueError(f"parameter {p.name}: unit {p.unit!r} has no FMI unit "
                             f"(expected one of {sorted(_UNITS)})")
        text = p.description
        if p.unit in ("sample", "sigma", "V^2"):
            text += f" [{p.unit}]"
        if p.name in ("n_max", "n_init"):
            # the declared range, not the controller's N_MAX_LIMIT
            text += (f"; allowed [{p.min}, {hi}] (the FMU's build capacity; "
                     "`sac-fmu build --n-max N` builds another)")
        elif typ != "Boolean":
            text += f"; allowed {p.range_text()}"
        if typ == "Real":
            default = float(default)
            lo = None if lo is None else float(lo)
            hi = None if hi is None else float(hi)
        elif typ == "Integer":
            default = int(default)
            lo = None if lo is None else int(lo)
            hi = None if hi is None else int(hi)
        else:
            default, lo, hi = bool(default), None, None
        rows.append(VarSpec(p.name, typ, "parameter", "fixed", text, start=default,
                            unit=unit, min=lo, max=hi))
    return rows


def controller_variables(n_max: int = 8) -> tuple:
    """Variable table of the controller FMU at build capacity ``n_max``.

    Parameters
    ----------
    n_max : int
        Build capacity: highest model order, length of ``a``, ``b``, ``loss``.

    Returns
    -------
    tuple of VarSpec
        Inputs, scalar outputs, array outputs, then the parameters in the
        order of ``PARAMETER_SPECS``.
    """
    from controller.parameters import N_MAX_LIMIT

    n_max = int(n_max)
    if not 1 <= n_max <= N_MAX_LIMIT:
        raise ValueError(f"n_max must be an integer in [1, {N_MAX_LIMIT}], got {n_max}")
    rows = [
        VarSpec("y", "Real", "input", "discrete",
                "Measured vibration (accelerometer) at the communication point (NaN, infinite "
                "or beyond the range: the sample is skipped with a warning)", start=0.0,
                unit="V", min=-INPUT_LIMIT, max=INPUT_LIMIT),
        VarSpec("u_ref", "Real", "input", "discrete",
                "Reference command from the motion program (NaN, infinite or beyond the "
                "range: the sample is skipped with a warning)", start=0.0, unit="V",
                min=-INPUT_LIMIT, max=INPUT_LIMIT),
        VarSpec("direction", "Integer", "input", "discrete",
                "Direction of X travel: +1, -1, 0 = at rest (a reversal is a known abrupt "
                "change; another value: the sample is skipped with a warning)", start=0,
                min=-1, max=1),
    ]
    for name, (typ, unit, text) in _SCALAR_OUTPUTS.items():
        rows.append(VarSpec(name, typ, "output", "discrete", text, unit=unit))
    a_names, b_names, l_names = array_names(n_max)
    for i, name in enumerate(a_names, start=1):
        rows.append(VarSpec(name, "Real", "output", "discrete",
                            f"ARX coefficient a_{i} of the model in use (0 beyond its order)",
                            unit="1"))
    for i, name in enumerate(b_names):
        rows.append(VarSpec(name, "Real", "output", "discrete",
                            f"ARX coefficient b_{i} of the model in use (0 beyond its order)",
                            unit="1"))
    for i, name in enumerate(l_names, start=1):
        rows.append(VarSpec(name, "Real", "output", "discrete",
                            f"Windowed residual sum of squares of the order-{i} candidate "
                            "(0 beyond the parameter n_max)", unit="V2"))
    rows.extend(_parameter_rows(n_max))
    return tuple(rows)


def fmu_specs(n_max: int = 8) -> list:
    """The controller FMU at build capacity ``n_max`` (one spec).

    Parameters
    ----------
    n_max : int
        Build capacity (``sac-fmu build --n-max``).

    Returns
    -------
    list of FmuSpec
    """
    from controller.parameters import SPEC_BY_NAME

    return [FmuSpec(
        MODEL_IDENTIFIER,
        f"Supervisory adaptive vibration controller of a CMM X axis (capacity n_max = "
        f"{int(n_max)}); one sample period = one sample, a step of m periods = m samples "
        "with the inputs held",
        controller_variables(n_max), adapter_module="sac_controller_slave",
        adapter_class="SacControllerSlave", packages=PACKAGES,
        sample_period=float(SPEC_BY_NAME["sample_period"].default), fixed_step=True,
        error_status=True, stop_time=2.0)]


class SacControllerSlave(ThinSlave):
    """pythonfmu adapter of :class:`controller.SupervisoryAdaptiveController`."""

    DEFER_PARAMETER_VALIDATION = True

    def _ctl(self) -> Any:
        mod = getattr(self, "_sac_module", None)
        if mod is None:
            pkg = self.bundled("controller")
            # bundled: every module is imported (fmi_base.import_bundled); the
            # checkout's package (no resources, tests) imports lazily
            mod = getattr(pkg, "sac", None) or importlib.import_module("controller.sac")
            self._sac_module = mod
            n = sum(1 for v in self.SPEC.variables if v.name.startswith("a["))
            self._names = array_names(n)
            self._n_cap = n
        return mod

    def _build_model(self, params: dict) -> Any:
        return self._ctl().SupervisoryAdaptiveController(**params)

    def _model_outputs(self, model: Any) -> dict:
        # before the first sample: all zero, the initial order
        out = {name: _BAD_OUTPUT_START[t] for name, (t, _, _) in _SCALAR_OUTPUTS.items()}
        out["order"] = out["order_test"] = int(model.params.n_init)
        for names in self._names:
            out.update(dict.fromkeys(names, 0.0))
        return out

    def _check_input(self, var: VarSpec, value: Any) -> Any:
        # bad samples are accepted here and skipped (with a warning) at doStep
        if type(value) is float and var.type == "Real":
            return value
        if var.type == "Integer":
            return check_integer(var.name, value)
        return check_real(var.name, value, finite=False)

    def _model_step(self, model: Any, inputs: dict, time: float, h: float) -> Optional[Mapping]:
        y = inputs["y"]
        u_ref = inputs["u_ref"]
        d = inputs["direction"]
        # abs(nan) <= limit is False: one comparison per input covers NaN, inf, huge
        if abs(y) <= INPUT_LIMIT and abs(u_ref) <= INPUT_LIMIT and -1 <= d <= 1:
            return model.step(y, u_ref, d)
        self._log_bad_sample(time, y, u_ref, d)
        return None

    def _model_steps(self, model: Any, inputs: dict, time: float, h: float,
                     samples: int) -> Optional[Mapping]:
        # a communication step of `samples` sample periods, the inputs held over it
        y = inputs["y"]
        u_ref = inputs["u_ref"]
        d = inputs["direction"]
        if abs(y) <= INPUT_LIMIT and abs(u_ref) <= INPUT_LIMIT and -1 <= d <= 1:
            return model.step_held(y, u_ref, d, samples)
        self._log_bad_sample(time, y, u_ref, d)
        return None

    def _log_bad_sample(self, time: float, y: float, u_ref: float, d: int) -> None:
        bad = []
        if not abs(y) <= INPUT_LIMIT:
            bad.append(f"y = {y!r}")
        if not abs(u_ref) <= INPUT_LIMIT:
            bad.append(f"u_ref = {u_ref!r}")
        if not -1 <= d <= 1:
            bad.append(f"direction = {d!r} (expected -1, 0 or 1)")
        self._log(f"doStep(t={time!r}): bad sample {', '.join(bad)} (|y|, |u_ref| must be "
                  f"finite and <= {INPUT_LIMIT!r} V): sample skipped, controller state "
                  "unchanged, outputs held", Fmi2Status.warning)

    def _expand_outputs(self, raw: Mapping) -> dict:
        out = {name: raw[name] for name in _SCALAR_OUTPUTS}
        n = self._n_cap
        for names, key in zip(self._names, ("a", "b", "loss")):
            vals = [float(x) for x in raw[key]]
            vals.extend([0.0] * (n - len(vals)))
            out.update(zip(names, vals))
        return out
