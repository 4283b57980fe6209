"""Validated, frozen parameters of the supervisory adaptive controller.

One table, :data:`PARAMETER_SPECS`, is the single source of truth for every
parameter: name, Python type, default, allowed range, unit and a one-line
description.  The frozen dataclass :class:`ControllerParameters` is built on
it and validates every value (:mod:`controller.validation`) and the
cross-checks between values at construction.  The FMU adapter reads
:data:`PARAMETER_SPECS` to declare the FMI parameters (``fmi_type`` gives the
FMI 2.0 type name).

The first names are the controller's fixed interface names (those of the
paper's section 3.3 and the supervision switches); the ones after them are
the project's additions (control law, estimation window, transient-end test,
monitors).

Presets
-------
``PRESETS["default"]``
    The project's best documented set, chosen on the Python closed loop at
    the three arm presets, seeds 0-3, cold and warm starts; the evidence
    behind each value is in ``docs/defaults.md``.
``PRESETS["paper"]``
    The published algorithm after the errata, nothing added: the paper's
    section 3.3 values (N_p = 4, R = 0.05 absolute, lambda = 0.99, N = 120,
    confidence 0.99, N_f = 3 in both directions, n_max = 8, n_init = 2,
    N_1 = N_2 = 50, F_alpha = 2.73, Delta = 0.1, a_s = 0.95), ARX on u
    (eq. 1), estimation at every sample with the newest estimate in use,
    the single-move law (eq. 10), eq. (15) alone, the cumulative mean
    (eq. 11), no identifiability freeze (removed in the paper's experiment),
    and none of the project's additions (no shaping, estimation windows,
    direction memory, correction bound, stability check, stuck or mean-step
    monitor); the transient mode lasts a fixed N_1 + N_2 = 100 samples.
    What it gives, and why, is in docs/paper-fidelity.md.

Examples
--------
>>> p = ControllerParameters.preset("paper", cusum_h=2.0)
>>> p.horizon, p.control_horizon
(4, 1)
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Mapping

from controller.validation import check_bool, check_int, check_real, fmt_number

__all__ = [
    "ParameterSpec",
    "PARAMETER_SPECS",
    "SPEC_BY_NAME",
    "ControllerParameters",
    "PRESETS",
]

_FMI_TYPES = {float: "Real", int: "Integer", bool: "Boolean", str: "String"}


@dataclass(frozen=True)
class ParameterSpec:
    """Declaration of one controller parameter.

    Attributes
    ----------
    name : str
        Parameter name (FMI variable name).
    type : type
        ``float``, ``int`` or ``bool``.
    default : float, int or bool
        Project default.
    min, max : float or None
        Allowed range (None = unbounded on that side; ignored for bool).
    min_inclusive, max_inclusive : bool
        Whether the bounds themselves are allowed.
    unit : str
        Physical unit ("" = dimensionless, "sample" = number of samples).
    description : str
        One-line description.
    """

    name: str
    type: type
    default: Any
    min: float | None
    max: float | None
    unit: str
    description: str
    min_inclusive: bool = True
    max_inclusive: bool = True

    @property
    def fmi_type(self) -> str:
        """FMI 2.0 type name (``Real``, ``Integer``, ``Boolean``)."""
        return _FMI_TYPES[self.type]

    def range_text(self) -> str:
        """Allowed range in interval notation, e.g. ``(0, 1]``, ``[1, inf)`` (FMI descriptions)."""
        if self.type is bool:
            return "{True, False}"
        lo = "-inf" if self.min is None else fmt_number(self.min)
        hi = "inf" if self.max is None else fmt_number(self.max)
        left = "[" if (self.min is not None and self.min_inclusive) else "("
        right = "]" if (self.max is not None and self.max_inclusive) else ")"
        return f"{left}{lo}, {hi}{right}"

    def check(self, value: Any) -> Any:
        """Validate and normalise one value (:mod:`controller.validation`).

        Returns
        -------
        value
            The value converted to the declared type (an integral float is
            accepted for an integer parameter).

        Raises
        ------
        TypeError
            Wrong type (e.g. a float for an integer parameter).
        ValueError
            Out of range or not finite; the message names the parameter, the
            value and the allowed range.
        """
        if self.type is bool:
            return check_bool(self.name, value)
        if self.type is int:
            return check_int(self.name, value, self.min, self.max, integral_float=True)
        return check_real(self.name, value, self.min, self.max, lo_inclusive=self.min_inclusive,
                          hi_inclusive=self.max_inclusive)


# Maximum model order the controller supports (state-space dimension).
N_MAX_LIMIT = 24

_S = ParameterSpec
#: Every controller parameter, in FMI declaration order.
PARAMETER_SPECS: tuple[ParameterSpec, ...] = (
    # ---- contract names ---------------------------------------------------
    _S("sample_period", float, 0.0025, 0.0, None, "s",
       "controller sample period (one FMU communication step)", min_inclusive=False),
    _S("n_max", int, 12, 1, N_MAX_LIMIT, "",
       "highest order of the candidate model set ARX(n, n-1), eq. (2)"),
    _S("n_init", int, 12, 1, N_MAX_LIMIT, "",
       "initial model order"),
    _S("forgetting", float, 0.998, 0.0, 1.0, "",
       "forgetting factor lambda of the on-line DDS modelling", min_inclusive=False),
    _S("order_window", int, 120, 3, 100000, "sample",
       "receding window N of the order F-test (Table 1 steps 8-9)"),
    _S("order_confidence", float, 0.99, 0.0, 1.0, "",
       "confidence level of the order F-test", min_inclusive=False, max_inclusive=False),
    _S("horizon", int, 20, 1, 200, "sample",
       "prediction horizon N_p of the predictive law (eq. 9)"),
    _S("control_weight", float, 3.0, 0.0, None, "",
       "control weight R of eq. (9); relative to the model gain if relative_weight"),
    _S("order_persistence", int, 3, 1, 100000, "sample",
       "consecutive F-test indications N_f needed to accept an order increase"),
    _S("order_persistence_down", int, 100000, 1, 1000000, "sample",
       "consecutive F-test indications needed to accept an order decrease (100000: the "
       "order held at n_init; 60 with order_robust and order_excitation: the on-line rule "
       "of docs/algorithm.md)"),
    _S("order_robust", bool, True, None, None, "",
       "robust boundary of the order rule: a decrease only if the controller on the lower "
       "order suffices on the higher-order estimate, an increase only if the controller in "
       "use does not (stable within stability_margin, damping within order_robust_ratio)"),
    _S("order_robust_ratio", float, 1.0, 1.0, None, "",
       "a lower order's controller suffices on a higher-order estimate if the energy of "
       "its response to an input impulse is at most this multiple of that under the "
       "higher order's controller"),
    _S("order_excitation", bool, True, None, None, "",
       "excitation gate of the order rule: a decrease indication counts only after the "
       "vibration energy has been above 10 sigma^2 for 80 samples (a window at the noise "
       "floor is no evidence for a lower order)"),
    _S("change_window_1", int, 50, 2, 100000, "sample",
       "older window N_1 of the residual variance F-test (eqs. 12-13)"),
    _S("change_window_2", int, 50, 2, 100000, "sample",
       "newer window N_2 of the residual variance F-test (eqs. 12-13)"),
    _S("change_f_alpha", float, 2.73, 0.0, None, "",
       "threshold F_alpha of the variance ratio f = S_2^2/S_1^2", min_inclusive=False),
    _S("cusum_delta", float, 0.1, 0.0, None, "sigma",
       "monitored shift Delta of the residual mean, in residual standard deviations "
       "(CUSUM eq. 14 on the standardised residual, b = Delta/2)", min_inclusive=False),
    _S("cusum_h", float, 50.0, 0.0, None, "sigma",
       "CUSUM decision interval h in residual standard deviations (alarm if S_H > h or "
       "S_L > h; 50: in-control ARL ~1.6e4 samples for Delta = 0.1)", min_inclusive=False),
    _S("smoothing", float, 0.95, 0.0, 1.0, "",
       "trade-off coefficient a_s of the reference smoothing rule, eq. (15)",
       min_inclusive=False),
    _S("kalman_reset", float, 100.0, 0.0, None, "V^2",
       "P_s: Kalman state covariance reset to P_s*I on an abrupt change", min_inclusive=False),
    _S("info_init", float, 1e6, 0.0, None, "",
       "rho: initial D(0) = rho*I of the DDS factorisation", min_inclusive=False),
    _S("u_min", float, -10.0, None, None, "V", "lower saturation of the servo command u"),
    _S("u_max", float, 10.0, None, None, "V", "upper saturation of the servo command u"),
    _S("enable_control", bool, True, None, None, "",
       "add the active control command u_c (False: u = u_s)"),
    _S("supervise_order", bool, True, None, None, "",
       "order-change rule (N_f); False: the F-test order is used at once"),
    _S("supervise_mean", bool, True, None, None, "",
       "remove the estimated measurement mean before modelling (eq. 11)"),
    _S("supervise_identifiability", bool, True, None, None, "",
       "freeze estimation when the data carry no information"),
    _S("supervise_change", bool, True, None, None, "",
       "abrupt-change detection (F-test, CUSUM, direction) and its reactions"),
    _S("supervise_transient", bool, True, None, None, "",
       "transient mode 0 (smoothed reference only) after changes, divergence and failed "
       "closed-loop stability checks; False also disables the stability check"),
    # ---- project additions ------------------------------------------------
    _S("shaping_samples", int, 40, 1, 4000, "sample",
       "length L of a moving-average pre-filter of u_ref before eq. (15) (a step becomes a "
       "ramp over L samples: least rigid-body acceleration energy per motion delay); 1 = off"),
    _S("control_horizon", int, 5, 1, 200, "sample",
       "number of free future control moves (1 = paper's law eq. 10, >1 = GPC)"),
    _S("relative_weight", bool, True, None, None, "",
       "control_weight multiplies the model's energy sum g_i^2 (same meaning on every plant)"),
    _S("increment_model", bool, True, None, None, "",
       "identify y on input increments du(t) = u(t) - u(t-1) instead of u"),
    _S("estimation_window", int, 300, 0, 1000000, "sample",
       "estimate only this many samples after each move starts or stops (0 = always)"),
    _S("direction_memory", bool, True, None, None, "",
       "keep the model of each travel direction and restore it on a reversal"),
    _S("noise_mean_forgetting", float, 1.0, 0.0, 1.0, "",
       "1 = cumulative mean eq. (11); < 1 = exponentially weighted mean", min_inclusive=False),
    _S("identifiability_threshold", float, 1e-10, 0.0, None, "V^2",
       "absolute floor on the smallest pivot of the information matrix (the windowed energy "
       "of the least excited regressor direction): estimation frozen while it is below this "
       "or below 100/info_init (only with supervise_identifiability)"),
    _S("transient_min_samples", int, 40, 0, 1000000, "sample",
       "minimum length of the transient mode after a change"),
    _S("transient_max_samples", int, 400, 0, 1000000, "sample",
       "transient mode ends at the latest after this many samples (0 = no limit)"),
    _S("transient_error_ratio", float, 0.5, 0.0, None, "",
       "transient ends when the windowed 2-step prediction error energy is below "
       "this fraction of the output energy", min_inclusive=False),
    _S("transient_noise_ratio", float, 2.0, 0.0, None, "",
       "transient also ends when that energy is below this multiple of the noise floor "
       "(1 + a_1^2) sigma^2, sigma^2 = the residual variance when the transient began "
       "(0 = off)"),
    _S("model_interval", int, 32, 1, 100000, "sample",
       "while estimating, the model in use (law, Kalman model) is renewed every this many "
       "samples, and at once on an order change or a move event"),
    _S("correction_limit", float, 0.5, 0.0, None, "V",
       "bound on |u_c|; a run of saturated corrections sends the controller to mode 0",
       min_inclusive=False),
    _S("correction_run", int, 20, 1, 1000000, "sample",
       "consecutive samples with |u_c| at correction_limit that count as divergence"),
    _S("stability_margin", float, 0.995, 0.0, 1.0, "",
       "largest allowed closed-loop pole modulus of model + law", min_inclusive=False),
    _S("mean_step_threshold", float, 0.0015, 0.0, None, "V",
       "measurement-mean step detector: restart the mean when the mean of mean_step_window "
       "quiet samples differs from the quiet level by more than this (0 = off)"),
    _S("mean_step_window", int, 100, 2, 100000, "sample",
       "window of the measurement-mean step detector"),
    _S("mean_step_quiet", int, 200, 0, 1000000, "sample",
       "samples after a move event before the mean step detector looks at y"),
    _S("mean_step_z", float, 6.0, 0.0, None, "",
       "the mean step must also exceed this many standard errors of the window mean "
       "(from the window's own spread: a vibration is not a step)"),
    _S("safety", bool, True, None, None, "",
       "safety supervisor: authority of the correction in [0, 1], dropped when the "
       "correction hurts, returned only on a model that predicts (controller/safety.py)"),
    _S("safety_growth", float, 2.5, 1.0, None, "",
       "energy growth ratio of y_c over 48 samples while u_s is constant, spread over "
       "its four 12-sample blocks, that counts as a hurting correction", min_inclusive=False),
    _S("safety_limit_run", int, 2, 1, 1000000, "sample",
       "consecutive samples of the correction at correction_limit that count as hurting"),
    _S("safety_fall_samples", int, 4, 1, 1000000, "sample",
       "samples for the authority to fall from 1 to 0 once the correction hurts"),
    _S("safety_rise_samples", int, 100, 1, 1000000, "sample",
       "samples for the authority to rise from 0 to 1 on a qualified model"),
    _S("safety_qualify_ratio", float, 0.25, 0.0, None, "",
       "a model takes authority back when its 2-step prediction error energy is below "
       "this fraction of the energy of y_c", min_inclusive=False),
    _S("safety_confirm_events", int, 2, 0, 1000, "",
       "move events since the cold start the estimation must have seen before a model may "
       "take authority (0 or 1: the first move's model)"),
    _S("stuck_samples", int, 5, 0, 1000000, "sample",
       "stuck-measurement monitor: y(t) == y(t-1) exactly for this many consecutive samples "
       "freezes estimation and the mean and gives u = u_s until y moves (0 = off)"),
    _S("stability_check", bool, True, None, None, "",
       "check the closed-loop poles of model + law each time the law is rebuilt; a failure "
       "gives u_c = 0 and mode 0 until a model passes (only with supervise_transient)"),
    _S("rest_control", bool, False, None, None, "",
       "while the command is constant, control the vibration a disturbance drives with a "
       "second model (AR fit of the constant-command data, input gains with that AR fixed "
       "over the moves and the correction's own data; controller/rest.py), where that model "
       "predicts a gain"),
    _S("rest_gate", float, 0.8, 0.0, 1.0, "",
       "the rest control is used only if its model predicts a vibration power below this "
       "fraction of that without it", min_inclusive=False),
)

SPEC_BY_NAME: dict[str, ParameterSpec] = {s.name: s for s in PARAMETER_SPECS}


def _default(name: str) -> Any:
    return SPEC_BY_NAME[name].default


@dataclass(frozen=True)
class ControllerParameters:
    """All parameters of :class:`controller.sac.SupervisoryAdaptiveController`.

    Every field is declared (type, default, range, unit, description) in
    :data:`PARAMETER_SPECS`; values are validated and converted at
    construction.  See that table for the meaning of each field.

    Raises
    ------
    TypeError, ValueError
        A value of the wrong type or out of its range, or inconsistent values
        (e.g. ``n_init > n_max``); the message names the parameter(s), the
        value(s) and what was expected.
    """

    sample_period: float = _default("sample_period")
    n_max: int = _default("n_max")
    n_init: int = _default("n_init")
    forgetting: float = _default("forgetting")
    order_window: int = _default("order_window")
    order_confidence: float = _default("order_confidence")
    horizon: int = _default("horizon")
    control_weight: float = _default("control_weight")
    order_persistence: int = _default("order_persistence")
    order_persistence_down: int = _default("order_persistence_down")
    order_robust: bool = _default("order_robust")
    order_robust_ratio: float = _default("order_robust_ratio")
    order_excitation: bool = _default("order_excitation")
    change_window_1: int = _default("change_window_1")
    change_window_2: int = _default("change_window_2")
    change_f_alpha: float = _default("change_f_alpha")
    cusum_delta: float = _default("cusum_delta")
    cusum_h: float = _default("cusum_h")
    smoothing: float = _default("smoothing")
    kalman_reset: float = _default("kalman_reset")
    info_init: float = _default("info_init")
    u_min: float = _default("u_min")
    u_max: float = _default("u_max")
    enable_control: bool = _default("enable_control")
    supervise_order: bool = _default("supervise_order")
    supervise_mean: bool = _default("supervise_mean")
    supervise_identifiability: bool = _default("supervise_identifiability")
    supervise_change: bool = _default("supervise_change")
    supervise_transient: bool = _default("supervise_transient")
    shaping_samples: int = _default("shaping_samples")
    control_horizon: int = _default("control_horizon")
    relative_weight: bool = _default("relative_weight")
    increment_model: bool = _default("increment_model")
    estimation_window: int = _default("estimation_window")
    direction_memory: bool = _default("direction_memory")
    noise_mean_forgetting: float = _default("noise_mean_forgetting")
    identifiability_threshold: float = _default("identifiability_threshold")
    transient_min_samples: int = _default("transient_min_samples")
    transient_max_samples: int = _default("transient_max_samples")
    transient_error_ratio: float = _default("transient_error_ratio")
    transient_noise_ratio: float = _default("transient_noise_ratio")
    model_interval: int = _default("model_interval")
    correction_limit: float = _default("correction_limit")
    correction_run: int = _default("correction_run")
    stability_margin: float = _default("stability_margin")
    mean_step_threshold: float = _default("mean_step_threshold")
    mean_step_window: int = _default("mean_step_window")
    mean_step_quiet: int = _default("mean_step_quiet")
    mean_step_z: float = _default("mean_step_z")
    safety: bool = _default("safety")
    safety_growth: float = _default("safety_growth")
    safety_limit_run: int = _default("safety_limit_run")
    safety_fall_samples: int = _default("safety_fall_samples")
    safety_rise_samples: int = _default("safety_rise_samples")
    safety_qualify_ratio: float = _default("safety_qualify_ratio")
    safety_confirm_events: int = _default("safety_confirm_events")
    stuck_samples: int = _default("stuck_samples")
    stability_check: bool = _default("stability_check")
    rest_control: bool = _default("rest_control")
    rest_gate: float = _default("rest_gate")

    def __post_init__(self) -> None:
        for spec in PARAMETER_SPECS:
            value = spec.check(getattr(self, spec.name))
            object.__setattr__(self, spec.name, value)
        self._cross_check()

    def _cross_check(self) -> None:
        if self.n_init > self.n_max:
            raise ValueError(
                f"n_init must be <= n_max = {self.n_max}, got n_init = {self.n_init}")
        # Table 1 step 9: F ~ F(2(j-i), m - 2j) with m = min(t-j, N) -> N;
        # the highest order compared is j = n_max, so N - 2 n_max >= 1.
        if self.order_window - 2 * self.n_max < 1:
            raise ValueError(
                f"order_window must be >= 2*n_max + 1 = {2 * self.n_max + 1} "
                f"(F-test denominator degrees of freedom N - 2*n_max > 0), "
                f"got order_window = {self.order_window}")
        if not self.u_min < self.u_max:
            raise ValueError(
                f"u_min must be < u_max, got u_min = {self.u_min}, u_max = {self.u_max}")
        if self.control_horizon > self.horizon:
            raise ValueError(
                f"control_horizon must be <= horizon = {self.horizon}, "
                f"got control_horizon = {self.control_horizon}")
        if (self.transient_max_samples != 0
                and self.transient_max_samples < self.transient_min_samples):
            raise ValueError(
                f"transient_max_samples must be 0 or >= transient_min_samples = "
                f"{self.transient_min_samples}, got {self.transient_max_samples}")
        if self.control_weight == 0.0 and self.control_horizon > 1:
            # The multi-move normal equations G^T G + R I are singular when
            # the control horizon exceeds the rank of G and R = 0.
            raise ValueError(
                f"control_weight must be > 0 when control_horizon > 1, "
                f"got control_weight = {self.control_weight}")

    # ------------------------------------------------------------------
    @classmethod
    def preset(cls, name: str, **overrides: Any) -> "ControllerParameters":
        """Parameters of a named preset, with optional overrides.

        Parameters
        ----------
        name : str
            A key of :data:`PRESETS` (``"default"``, ``"paper"``).
        **overrides
            Field values replacing the preset's.

        Raises
        ------
        KeyError
            Unknown preset name.
        TypeError
            Unknown parameter name in ``overrides``.
        """
        if name not in PRESETS:
            raise KeyError(f"preset must be one of {sorted(PRESETS)}, got {name!r}")
        return dataclasses.replace(PRESETS[name], **overrides)

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> "ControllerParameters":
        """Build from a mapping, rejecting unknown names with a clear message."""
        unknown = sorted(set(values) - set(SPEC_BY_NAME))
        if unknown:
            raise TypeError(f"unknown controller parameter(s) {unknown}; "
                            f"known: {[s.name for s in PARAMETER_SPECS]}")
        return cls(**dict(values))

    def replace(self, **changes: Any) -> "ControllerParameters":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict[str, Any]:
        """All fields as a plain ``{name: value}`` dict (declaration order)."""
        return {s.name: getattr(self, s.name) for s in PARAMETER_SPECS}


assert [f.name for f in dataclasses.fields(ControllerParameters)] == [
    s.name for s in PARAMETER_SPECS], "ControllerParameters and PARAMETER_SPECS disagree"


#: The published algorithm (paper sections 2 and 3.3) after the errata, nothing
#: added; every value is argued in docs/paper-fidelity.md.
_PAPER_VALUES: dict[str, Any] = dict(
    # section 3.3, item 1: 400 Hz
    sample_period=0.0025,
    # item 2: on-line modelling
    n_max=8,
    n_init=2,
    forgetting=0.99,
    order_window=120,
    order_confidence=0.99,
    # item 3: predictive control, eq. (10): one move, absolute weight R in eq. (9)
    horizon=4,
    control_weight=0.05,
    control_horizon=1,
    relative_weight=False,
    # item 4: supervision; N_f = 3 in both directions ("greater than N_f")
    order_persistence=3,
    order_persistence_down=3,
    # the robust boundary and the excitation gate of the order rule are this project's additions
    order_robust=False,
    order_excitation=False,
    change_window_1=50,
    change_window_2=50,
    change_f_alpha=2.73,
    cusum_delta=0.1,
    smoothing=0.95,
    # eq. (1) and Table 1 step 1: ARX on u, estimated at every sample
    increment_model=False,
    estimation_window=0,
    model_interval=1,
    # eq. (11): the cumulative mean; section 3.3 has no other mean monitor
    noise_mean_forgetting=1.0,
    mean_step_threshold=0.0,
    stuck_samples=0,
    # identifiability: section 2.3 stops estimation only if M(t) is not positive
    # definite (the information matrix here always is); the final Discussion
    # removed the detection in the experiment: estimation never frozen
    supervise_identifiability=False,
    # eq. (15) alone on u_ref (no moving-average shaping)
    shaping_samples=1,
    # section 3.2: no direction memory, no correction bound, no stability check;
    # the transient mode (u = u_s) lasts a fixed N_1 + N_2 = 100 samples after a
    # change (the paper gives no end test)
    direction_memory=False,
    correction_limit=1e9,
    stability_check=False,
    transient_min_samples=100,
    transient_max_samples=100,
    # the safety supervisor is this project's addition, not the paper's
    safety=False,
    rest_control=False,
)

#: Named parameter sets.
PRESETS: dict[str, ControllerParameters] = {
    "default": ControllerParameters(),
    "paper": ControllerParameters(**_PAPER_VALUES),
}
