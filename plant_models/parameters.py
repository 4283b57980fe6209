"""Every physical parameter of the CMM X-axis plant: one validated table.

:data:`PARAMETER_SPECS` declares each parameter once (name, type, default,
allowed range, unit, one-line description; per-mode fields have one value per
arm mode); :class:`PlantParameters` (frozen) is built on it and validates
every value at construction; :meth:`PlantParameters.to_fmi` and
:meth:`PlantParameters.from_fmi` map it to the plant FMU's parameters (a
per-mode field ``f`` is the scalars ``f[1]`` .. ``f[K]``), which the FMU
declares from the same table.

The plant (see :mod:`plant_models.cmm_plant`) is the X axis of a
horizontal-arm coordinate-measuring machine (paper section 3): a velocity
servo drives the X carriage; the carriage acceleration excites lightly damped
modes of the horizontal arm and of the drive; an accelerometer at the probe
end of the arm (1000 mV/g) is read through a 50 Hz anti-aliasing low-pass.

Sources used in the field comments below:

* **paper** -- the paper, section 3 (400 Hz sampling, 50 Hz low-pass,
  1000 mV/g accelerometer, the peak frequencies of Figs. 3 and 4, velocity
  servo, no position loop in the experiment); its Fig. 4 shows the 30.8 Hz
  peak moving +X only (a drive effect); the model's acceleration output has
  no steady gain (B(1) ~ 0).
* **textbook** -- structural dynamics of beams (Blevins, *Formulas for
  natural frequency and mode shape*): cantilever natural frequency
  ``f ~ sqrt(EI / (m L^3))`` (tip mass dominant, ``L^-1.5``) to
  ``f ~ sqrt(EI / (rho A L^4))`` (uniform beam, ``L^-2``); machine-tool and
  CMM structures have modal damping ratios ``zeta ~ 0.01 .. 0.03``.
* **beam** -- :mod:`plant_models.beam`: the Euler-Bernoulli cantilever with a
  tip mass (frequency equation solved with ``scipy.optimize.brentq``), the
  source of the first bending mode's participation (tip factor
  ``phi_1(L) Gamma_1``) and of its length exponent.
* **judgement** -- values the paper does not give, chosen to be typical of
  a moving-carriage CMM and to reproduce the paper's qualitative facts.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Dict, Mapping, Tuple

from .beam import (
    cantilever_tip_mass_modal_masses,
    cantilever_tip_mass_tip_factors,
    length_exponent,
)
from .validation import ParameterSpec

__all__ = [
    "PARAMETER_SPECS",
    "SPEC_BY_NAME",
    "check_extension",
    "PlantParameters",
    "PRESETS",
    "STANDARD_GRAVITY",
    "ARM_TIP_MASS_RATIO",
    "ARM_BENDING_TIP_FACTOR",
    "ARM_BENDING_EXPONENT",
    "MAX_PARTICIPATION",
    "ARM_OVERHANG_MASS",
    "ARM_BENDING_EFFECTIVE_MASS",
    "ARM_PROBE_MODAL_MASS",
    "FILTER_TYPES",
    "FILTER_ORDERS",
]

#: Standard gravity [m/s^2] (CGPM 1901), used for the 1000 mV/g sensitivity.
STANDARD_GRAVITY: float = 9.80665

#: ``arm_extension`` of the preset plant FMUs (CMMPlant_retracted,
#: CMMPlant_mid, CMMPlant_extended).
PRESETS: Dict[str, float] = {"retracted": 0.0, "mid": 0.5, "extended": 1.0}

#: Tip-mass ratio ``mu = M / (m L_e)`` of the arm at full extension (judgement):
#: a light box-section arm (aluminium, 100 x 100 mm, 5 mm wall: about 5 kg/m,
#: 6.6 kg over the 1.3 m overhang) carrying at its end the probe head with
#: probe and extension, the wrist/end plate and the cable loop (about 4 kg):
#: ``mu = 4 / 6.6 = 0.6``. (A steel arm or a heavier head would move it to
#: 0.3-2; the tip factor then changes between 1.26 and 1.06.)
ARM_TIP_MASS_RATIO: float = 0.6
_ARM_LENGTHS = (0.5, 1.3)  # default overhangs [m], as in PlantParameters below

#: Tip factor ``phi_1(L) Gamma_1`` of the arm's first bending mode at the probe
#: (tip-mass Euler-Bernoulli cantilever, :mod:`plant_models.beam`), 1.167.
ARM_BENDING_TIP_FACTOR: float = round(float(
    cantilever_tip_mass_tip_factors(ARM_TIP_MASS_RATIO, 1)[1][0]), 4)

#: Exponent of ``f_1 ~ L^-p`` for the same beam with the tip mass fixed
#: (``M = mu m L_e``) between the default overhangs, 1.60.
ARM_BENDING_EXPONENT: float = round(length_exponent(
    ARM_TIP_MASS_RATIO * _ARM_LENGTHS[1], 1.0, _ARM_LENGTHS[0], _ARM_LENGTHS[1]), 3)

#: Mass [kg] of the arm's overhang at full extension (judgement, as above:
#: about 5 kg/m over 1.3 m).
ARM_OVERHANG_MASS: float = 6.6

_MODAL_MASSES = cantilever_tip_mass_modal_masses(ARM_TIP_MASS_RATIO, 1)

#: Effective modal mass [kg] of the arm's first bending mode,
#: ``m_eff,1 = Gamma_1^2 N_1`` of the tip-mass cantilever times the overhang
#: mass (:func:`plant_models.beam.cantilever_tip_mass_modal_masses`), 7.543 kg
#: (71 % of the 10.6 kg of arm and probe head).
ARM_BENDING_EFFECTIVE_MASS: float = round(float(_MODAL_MASSES[0][0]) * ARM_OVERHANG_MASS, 3)

#: Point modal mass [kg] of the first bending mode at the probe,
#: ``M_1 = N_1 / phi_1(L)^2`` times the overhang mass, 5.542 kg (Rayleigh's
#: ``M + 0.236 m L`` = 5.56 kg): the mass a force at the probe sees in mode 1.
ARM_PROBE_MODAL_MASS: float = round(float(_MODAL_MASSES[1][0]) * ARM_OVERHANG_MASS, 3)

#: Anti-aliasing filter designs (:func:`scipy.signal.butter`,
#: :func:`scipy.signal.bessel` with ``norm="mag"``: -3 dB at the cut-off).
FILTER_TYPES: Tuple[str, ...] = ("butterworth", "bessel")
#: Allowed anti-aliasing filter orders (even: a cascade of 2nd-order sections).
FILTER_ORDERS: Tuple[int, ...] = (2, 4, 6, 8)

#: Sanity bound on ``|p_i|`` of a mode at the probe (above the largest
#: cantilever tip factor, 1.566); see ``arm_mode_participation``.
MAX_PARTICIPATION: float = 2.0


_S = ParameterSpec
_INF = None
#: Every plant parameter, in FMI declaration order (units are FMI unit names).
PARAMETER_SPECS: Tuple[ParameterSpec, ...] = (
    _S("arm_extension", float, 1.0, 0.0, 1.0, "1",
       "Horizontal arm extension: 0 = fully retracted, 1 = fully extended "
       "(tunable: may change during a run)", variability="tunable"),
    _S("noise_std", float, 0.002, 0.0, _INF, "V",
       "Standard deviation of the white measurement noise added to each sample"),
    _S("sensor_bias", float, 0.01, _INF, _INF, "V",
       "Constant offset (mean) of the measured signal"),
    _S("seed", int, 0, 0, 2 ** 31 - 1, "1",
       "Seed of the measurement-noise generator (same seed, same run)"),
    _S("servo_gain", float, 0.05, 0.0, _INF, "m/(s.V)",
       "Velocity-servo gain from command to steady carriage velocity", min_inclusive=False),
    _S("servo_frequency", float, 12.0, 0.0, _INF, "Hz",
       "Natural frequency of the closed velocity loop", min_inclusive=False),
    _S("servo_damping", float, 0.8, 0.0, _INF, "1",
       "Damping ratio of the closed velocity loop", min_inclusive=False),
    _S("servo_delay", float, 0.003, 0.0, _INF, "s",
       "Transport delay from command to servo (D/A, amplifier)"),
    _S("arm_length_retracted", float, 0.5, 0.0, _INF, "m",
       "Free overhang of the arm at arm_extension = 0", min_inclusive=False),
    _S("arm_length_extended", float, 1.3, 0.0, _INF, "m",
       "Free overhang of the arm at arm_extension = 1 (>= arm_length_retracted)",
       min_inclusive=False),
    _S("arm_mode_frequencies_extended", float, (14.0, 21.2, 26.5, 34.2), 0.0, _INF, "Hz",
       "Natural frequency of the arm mode at full extension", min_inclusive=False,
       per_mode=True),
    _S("arm_mode_exponents", float, (ARM_BENDING_EXPONENT, 2.0, 2.0, 2.0), 0.0, 3.0, "1",
       "Exponent p of the arm mode's length scaling f(e) = f_ext (L_e / L(e))^p",
       per_mode=True),
    _S("arm_mode_damping", float, (0.02, 0.015, 0.015, 0.015), 0.0, 1.0, "1",
       "Modal damping ratio of the arm mode", min_inclusive=False, max_inclusive=False,
       per_mode=True),
    _S("arm_mode_participation", float, (ARM_BENDING_TIP_FACTOR, 0.16, 0.13, 0.11),
       -MAX_PARTICIPATION, MAX_PARTICIPATION, "1",
       "Participation (probe tip factor phi Gamma) of the arm mode in the probe acceleration",
       per_mode=True),
    _S("arm_mode_effective_mass", float, (
        ARM_BENDING_EFFECTIVE_MASS,
        round(0.16 ** 2 * 2.0 * ARM_PROBE_MODAL_MASS, 4),
        round(0.13 ** 2 * 2.0 * ARM_PROBE_MODAL_MASS, 4),
        round(0.11 ** 2 * 2.0 * ARM_PROBE_MODAL_MASS, 4),
    ), 0.0, 1000.0, "kg",
       "Effective modal mass of the arm mode (the probe_force input drives it)",
       min_inclusive=False, per_mode=True),
    _S("drive_mode_frequency", float, 30.8, 0.0, _INF, "Hz",
       "Natural frequency of the drive mode (coupled moving +X only)", min_inclusive=False),
    _S("drive_mode_damping", float, 0.02, 0.0, 1.0, "1",
       "Damping ratio of the drive mode", min_inclusive=False, max_inclusive=False),
    _S("drive_mode_participation", float, 0.12, -MAX_PARTICIPATION, MAX_PARTICIPATION, "1",
       "Participation of the drive mode in the probe acceleration"),
    _S("direction_velocity", float, 0.001, 0.0, _INF, "m/s",
       "Velocity scale of the smooth direction switch of the drive coupling",
       min_inclusive=False),
    _S("filter_cutoff", float, 50.0, 0.0, _INF, "Hz",
       "Cut-off (-3 dB) of the anti-aliasing low-pass", min_inclusive=False),
    _S("filter_order", int, 2, 2, 8, "1",
       "Order of the anti-aliasing low-pass (a cascade of 2nd-order sections)",
       choices=FILTER_ORDERS),
    _S("filter_type", str, "butterworth", None, None, "1",
       "Design of the anti-aliasing low-pass (FMI code: 0 = butterworth, 1 = bessel)",
       choices=FILTER_TYPES),
    _S("accelerometer_sensitivity", float, 1.0, 0.0, _INF, "V/g",
       "Sensitivity of accelerometer and amplifier", min_inclusive=False),
)

#: The specs by field name.
SPEC_BY_NAME: Dict[str, ParameterSpec] = {sp.name: sp for sp in PARAMETER_SPECS}


def check_extension(e: Any) -> float:
    """Validate an arm extension (the bounds of ``arm_extension`` in :data:`PARAMETER_SPECS`).

    Parameters
    ----------
    e : float
        Arm extension.

    Returns
    -------
    float
    """
    return SPEC_BY_NAME["arm_extension"].check(e)


def _default(name: str) -> Any:
    return SPEC_BY_NAME[name].default


@dataclass(frozen=True)
class PlantParameters:
    """Physical parameters of the CMM X-axis plant (frozen, validated).

    Every field is declared (type, default, range, unit, one-line
    description) in :data:`PARAMETER_SPECS` and validated against it at
    construction; per-mode fields accept any sequence and are stored as
    tuples of float, all of the length of ``arm_mode_frequencies_extended``.
    Below, the physics and the source of each default.

    All frequencies are in Hz, times in s, lengths in m, velocities in m/s.
    Tuples ``arm_mode_*`` have one entry per arm mode (same order).

    Parameters
    ----------
    arm_extension : float
        Horizontal-arm extension ``e`` in [0, 1]; 0 = fully retracted,
        1 = fully extended (paper Fig. 3: position (0,0,0) vs (0, Zmax)).
        The plant can change it during a run (``CMMPlant.set_arm_extension``).
    noise_std : float
        Standard deviation [V] of the white measurement noise added to each
        output sample (accelerometer, charge amplifier, floor vibration).
        Default 2 mV = 2 mg rms (judgement: a 1000 mV/g ICP accelerometer has
        a broadband floor well below 1 mg; the rest is ambient vibration).
    sensor_bias : float
        Constant offset [V] of the measured signal (amplifier/ADC offset;
        the paper's eq. (11) estimates this mean). Default 10 mV (judgement).
    seed : int
        Seed of the noise generator (numpy PCG64); same seed, same run.
    servo_gain : float
        Velocity-servo gain K_v [m/s per V] from command to steady carriage
        velocity. Default 0.05 m/s/V (judgement: 1 V -> 50 mm/s, a typical
        CMM positioning speed; gives y peaks of a few 0.1 V for a 1 V step,
        paper scale).
    servo_frequency : float
        Natural frequency [Hz] of the 2nd-order closed velocity loop
        (tachometer feedback, paper Fig. 1). Default 12 Hz (judgement: a
        d.c.-motor velocity loop driving a heavy carriage; high enough that
        the command has authority at 20-35 Hz, which the paper's active
        control needs).
    servo_damping : float
        Damping ratio of the velocity loop, default 0.8 (judgement: a
        tuned PI velocity loop with 1.5% velocity overshoot; a larger
        overshoot reverses the carriage briefly at the end of a -X move and
        then excites the +X-only drive mode, against Fig. 4).
    servo_delay : float
        Transport delay [s] from command to servo (D/A, PWM amplifier,
        current loop). Default 3 ms (judgement: "a few milliseconds"; not a
        multiple of the 2.5 ms sample period, so the model handles
        fractional delays exactly).
    arm_length_retracted, arm_length_extended : float
        Free overhang [m] of the horizontal arm beyond its bearing on the
        column carriage at e = 0 and e = 1; the overhang is linear in e:
        ``L(e) = L_r + e (L_e - L_r)``. Defaults 0.5 m and 1.3 m
        (judgement: a horizontal-arm CMM with about 0.8 m of Y stroke).
    arm_mode_frequencies_extended : tuple of float
        Natural frequencies [Hz] of the arm modes at full extension.
        (14.0, 21.2, 26.5, 34.2): 21.2, 26.5 and 34.2 Hz are the Fig. 3
        peaks that vanish when the arm is retracted (paper). 14.0 Hz is the
        first horizontal bending mode of the extended arm, the dominant
        low mode (judgement: a 1.3 m box-section ram with the probe head at
        its tip; it moves above the 50 Hz filter when retracted).
    arm_mode_exponents : tuple of float
        Exponents p_i of the length scaling ``f_i(e) = f_i,ext (L_e / L(e))^p_i``.
        Mode 1 (bending): derived from the tip-mass cantilever
        (:func:`plant_models.beam.length_exponent`) for the probe head of
        fixed mass ``M = ARM_TIP_MASS_RATIO m L_e`` between the default
        overhangs 0.5 m and 1.3 m: ``p_1 = 1.60`` (between 1.5, tip
        mass dominant, and 2, uniform beam). Modes 2-4: 2.0 (textbook:
        distributed mass dominates).
    arm_mode_damping : tuple of float
        Modal damping ratios (textbook: 0.01-0.03 for CMM structures; the
        ringing lasts about 1 s at 20-30 Hz). Default (0.02, 0.015, 0.015, 0.015).
    arm_mode_participation : tuple of float
        Participation ``p_i = phi_i(probe) Gamma_i`` of each arm mode in the
        absolute X acceleration at the probe under carriage (base)
        acceleration, ``a_p = a_c [1 - sum_i p_i s^2 / (s^2 + 2 zeta_i w_i s + w_i^2)]``.
        Mode 1 (14 Hz, first horizontal bending of the arm): the tip factor
        of an Euler-Bernoulli cantilever with a tip mass,
        ``p_1 = 1.167`` for ``mu = ARM_TIP_MASS_RATIO = 0.6``
        (:func:`plant_models.beam.cantilever_tip_mass_tip_factors`; 1.566
        for a bare uniform beam, -> 1 for a dominant tip mass). It is taken at
        full extension and held for all extensions (mu(L) = M/(m L) rises to
        1.56 retracted, where ``p_1`` would be 1.07; the mode is then at 64 Hz,
        above the filter). The higher bending modes of the same beam (mode 2
        at 8.8 x f_1 = 124 Hz extended, tip factor -0.22, and above) are not
        modelled: above the 50 Hz filter, their in-band (quasi-static)
        contribution ``|p_i| (f / f_i)^2`` is below 2 % at 34 Hz.
        Modes 2-4 (21.2, 26.5, 34.2 Hz, Fig. 3) are not bending harmonics
        (those would be at 6.3-8.8 x and 17.5-27 x f_1) but other arm/ram
        modes that couple into X at the probe (torsion with the probe offset
        from the arm axis, rocking of the ram in its bearing, coupled Y/Z
        modes); their X participation is a fraction of the bending mode's,
        (0.16, 0.13, 0.11) (judgement: the peaks stand about 15 dB above their
        surroundings in a Welch spectrum of a move, as in Fig. 3). Their sign
        is not fixed by theory; the same sign as mode 1 is chosen because an
        opposite sign on the 21.2 Hz mode puts an anti-resonance next to it
        and leaves a peak of only ~5 dB, unlike Fig. 3.
        Requirement (validated): each ``p_i`` finite with ``|p_i| <= 2``
        (any sign). A truncated set of modes has no sum rule: only the
        infinite sum over all modes is 1 (completeness for a rigid unit
        displacement); modes far above the band contribute only
        ``p_i (w / w_i)^2`` and are left out. The bound 2 is a sanity bound
        above the largest tip factor of a cantilever (1.566, uniform beam
        mode 1); for a sensor point carrying the lumped mass fraction
        ``mu / (1 + mu)`` of the structure, Cauchy-Schwarz gives
        ``|phi_i Gamma_i| <= sqrt((1 + mu) / mu)`` (1.63 at mu = 0.6).
    arm_mode_effective_mass : tuple of float
        Effective modal mass ``m_eff,i = Gamma_i^2 m_i`` [kg] of each arm mode
        (the mass that moves with the mode under base acceleration; over all
        modes it sums to the structure's mass). Used only for the
        ``probe_force`` input: a force ``F`` along X at the probe drives the
        modal coordinate as ``q_i'' + 2 zeta_i w_i q_i' + w_i^2 q_i = p_i F / m_eff,i``
        (from ``eta_i'' + ... = phi_i(probe) F / m_i`` with ``q_i = eta_i / Gamma_i``),
        so the probe sees ``p_i^2 F / m_eff,i = F / M_i`` per mode, with the
        point modal mass ``M_i = m_eff,i / p_i^2`` at the probe.
        Mode 1: the tip-mass cantilever (:mod:`plant_models.beam`) with the
        overhang mass ``ARM_OVERHANG_MASS`` = 6.6 kg and ``mu = 0.6``:
        ``m_eff,1 = 7.543 kg``, ``M_1 = 5.542 kg`` (the 4 kg probe head plus
        a quarter of the arm, Rayleigh's ``M + 0.236 m L``). Modes 2-4
        (judgement, from the sum rule of the modes' inertances at a point):
        summed over all modes, ``sum_i 1 / M_i`` is the inverse of the apparent
        mass at the stylus tip, ``1/M + r^2/J`` for a head of mass ``M`` and
        rotary inertia ``J = M k^2`` with the stylus offset ``r`` from the arm
        axis; with ``r = k`` that is 0.5 /kg. Mode 1 takes 1/5.542 = 0.18 /kg,
        the beam's higher bending modes (31.7, 77.8, 149 kg, above the band)
        0.05 /kg, and modes 2-4 (rotations of the head seen in X through the
        offset) share the rest, 0.27 /kg: ``M_i = 2 M_1`` = 11.08 kg each, so
        ``m_eff,i = p_i^2 2 M_1`` = (0.2838, 0.1873, 0.1341) kg. Held for
        all extensions, like the participation. Requirement (validated):
        each value finite, in (0, 1000] kg.
    drive_mode_frequency : float
        Natural frequency [Hz] of the drive (belt / guide) mode, 30.8 Hz
        (paper, Fig. 4: a drive effect, present in +X only).
        Independent of the arm extension (it is in the X drive, not the arm).
    drive_mode_damping : float
        Damping ratio of the drive mode, default 0.02 (textbook range).
    drive_mode_participation : float
        Participation of the drive mode in the probe acceleration when it is
        fully coupled (moving +X); finite, ``|p_d| <= 2`` as above. Default
        0.12 (judgement: the Fig. 4 peak stands 5-7 dB above its surroundings
        moving +X, retracted and extended, and is absent moving -X; with 0.08
        it fell to 3.4 dB retracted once the first mode's participation was
        corrected).
    direction_velocity : float
        Velocity scale v_d [m/s] of the smooth direction switch of the drive
        coupling ``c(v) = (1 + tanh(v / v_d)) / 2`` (1 moving +X, 0 moving -X).
        Default 1 mm/s (judgement: the pre-sliding / Stribeck velocity range
        of guide friction, small compared with the 50 mm/s per V moves).
    filter_cutoff : float
        Cut-off [Hz] (-3 dB) of the anti-aliasing low-pass (paper, section 3:
        "low-pass filter, 50 Hz").
    filter_order : int
        Order of the anti-aliasing low-pass, even, 2..8 (a cascade of
        2nd-order sections, as an active filter is built). Default 2.
    filter_type : str
        Design of the low-pass, ``"butterworth"`` (maximally flat) or
        ``"bessel"`` (maximally flat group delay, -3 dB at the cut-off),
        from :mod:`scipy.signal`. Default ``"butterworth"``.
        The paper gives only "low-pass filter, 50 Hz" at 400 Hz sampling.
        The default, a 2nd-order Butterworth (one Sallen-Key stage), is
        argued from that placement and from the loop it sits in: a cut-off at
        ``f_s / 8`` is where a low-order filter goes (it needs the two octaves
        to reach -24 dB at the 200 Hz Nyquist frequency; a designer with a
        steep filter would put the cut-off near ``f_s / 3`` and keep the
        band's phase), and the filter is inside the control loop, 1.5x above
        the highest mode controlled (34.2 Hz), where its phase lag is 61 deg
        (4th order: 112 deg, 4th-order Bessel 83 deg, 6th order 163 deg).
        The price: the retracted arm modes (64.6-231 Hz) pass at -6 to -27 dB
        and 231 Hz aliases to 169 Hz. ``benchmarks/filter_table2.py`` and
        ``benchmarks/order_vs_extension.py`` (table 5) measure what a steeper
        filter changes.
    accelerometer_sensitivity : float
        Sensitivity [V/g] of accelerometer and amplifier (paper: PCB 308A2,
        1000 mV/g), with g = 9.80665 m/s^2.
    """

    arm_extension: float = _default("arm_extension")
    noise_std: float = _default("noise_std")
    sensor_bias: float = _default("sensor_bias")
    seed: int = _default("seed")
    servo_gain: float = _default("servo_gain")
    servo_frequency: float = _default("servo_frequency")
    servo_damping: float = _default("servo_damping")
    servo_delay: float = _default("servo_delay")
    arm_length_retracted: float = _default("arm_length_retracted")
    arm_length_extended: float = _default("arm_length_extended")
    arm_mode_frequencies_extended: Tuple[float, ...] = _default("arm_mode_frequencies_extended")
    arm_mode_exponents: Tuple[float, ...] = _default("arm_mode_exponents")
    arm_mode_damping: Tuple[float, ...] = _default("arm_mode_damping")
    arm_mode_participation: Tuple[float, ...] = _default("arm_mode_participation")
    arm_mode_effective_mass: Tuple[float, ...] = _default("arm_mode_effective_mass")
    drive_mode_frequency: float = _default("drive_mode_frequency")
    drive_mode_damping: float = _default("drive_mode_damping")
    drive_mode_participation: float = _default("drive_mode_participation")
    direction_velocity: float = _default("direction_velocity")
    filter_cutoff: float = _default("filter_cutoff")
    filter_order: int = _default("filter_order")
    filter_type: str = _default("filter_type")
    accelerometer_sensitivity: float = _default("accelerometer_sensitivity")

    def __post_init__(self) -> None:
        # the number of arm modes K is that of arm_mode_frequencies_extended
        freqs = SPEC_BY_NAME["arm_mode_frequencies_extended"].check(
            self.arm_mode_frequencies_extended)
        for spec in PARAMETER_SPECS:
            value = spec.check(getattr(self, spec.name), len(freqs) if spec.per_mode else None)
            object.__setattr__(self, spec.name, value)
        if not self.arm_length_retracted <= self.arm_length_extended:
            raise ValueError(
                "arm_length_retracted must be <= arm_length_extended, got "
                f"{self.arm_length_retracted!r} > {self.arm_length_extended!r}"
            )

    # ------------------------------------------------------------------ FMI names
    @property
    def n_modes(self) -> int:
        """Number of arm modes K (the length of every per-mode field)."""
        return len(self.arm_mode_frequencies_extended)

    def to_fmi(self) -> Dict[str, Any]:
        """The plant FMU's parameter values by FMI name.

        Returns
        -------
        dict
            ``name -> value`` for every field; a per-mode field ``f`` as
            ``f[1]`` .. ``f[K]``; ``filter_type`` as its Integer code.
        """
        out: Dict[str, Any] = {}
        for spec in PARAMETER_SPECS:
            value = getattr(self, spec.name)
            if spec.per_mode:
                out.update(zip(spec.fmi_names(self.n_modes), value))
            else:
                out[spec.name] = spec.to_fmi(value)
        return out

    @classmethod
    def from_fmi(cls, values: Mapping[str, Any], n_modes: int | None = None) -> "PlantParameters":
        """Parameters from plant FMU parameter values by FMI name.

        Parameters
        ----------
        values : mapping
            ``name -> value`` with FMI names (as :meth:`to_fmi`); names not
            given take their defaults (a per-mode entry its mode's default).
        n_modes : int, optional
            Number of arm modes K (default: that of the defaults, 4).

        Raises
        ------
        ValueError
            A name that is not a plant FMU parameter, or an invalid value.
        """
        k = len(_default("arm_mode_frequencies_extended")) if n_modes is None else n_modes
        known = {name: spec for spec in PARAMETER_SPECS for name in spec.fmi_names(k)}
        unknown = sorted(set(values) - set(known))
        if unknown:
            raise ValueError(
                f"unknown plant parameter(s) {unknown}; expected FMI names such as "
                f"'noise_std' or 'arm_mode_damping[1]'..'arm_mode_damping[{k}]'")
        kwargs: Dict[str, Any] = {}
        for spec in PARAMETER_SPECS:
            if spec.per_mode:
                names = spec.fmi_names(k)
                if any(n in values for n in names):
                    base = list(spec.default) if len(spec.default) == k else [None] * k
                    for i, n in enumerate(names):
                        if n in values:
                            base[i] = values[n]
                        elif base[i] is None:
                            raise ValueError(f"{n} must be given (no default for {k} modes)")
                    kwargs[spec.name] = tuple(base)
            elif spec.name in values:
                kwargs[spec.name] = spec.from_fmi(values[spec.name])
        return cls(**kwargs)

    # ------------------------------------------------------------------
    def arm_length(self, extension: float | None = None) -> float:
        """Free arm overhang ``L(e) = L_r + e (L_e - L_r)`` [m] (``e`` defaults to ``arm_extension``)."""
        e = self.arm_extension if extension is None else check_extension(extension)
        return self.arm_length_retracted + e * (self.arm_length_extended - self.arm_length_retracted)

    def arm_mode_frequencies(self, extension: float | None = None) -> Tuple[float, ...]:
        """Arm mode frequencies [Hz] at extension ``e`` (default ``arm_extension``).

        ``f_i(e) = f_i,ext (L_e / L(e))^p_i`` (cantilever scaling, textbook).
        """
        ratio = self.arm_length_extended / self.arm_length(extension)
        return tuple(f * ratio ** p for f, p in
                     zip(self.arm_mode_frequencies_extended, self.arm_mode_exponents))
