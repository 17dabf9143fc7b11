"""Frozen parameter objects of the drive.

Estimators receive their own (possibly erroneous) copy of :class:`MotorParameters`
through :func:`dataclasses.replace`; nothing mutates a parameter object.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from mhe_drive.errors import ParameterError
from mhe_drive.signals import inverter_dv


@dataclass(frozen=True)
class MotorParameters:
    """Linear PMSM model parameters (SI).

    Attributes
    ----------
    n_p : int
        Pole pairs; ``omega = n_p * omega_m``.
    R : float
        Stator resistance [ohm].
    L_d, L_q : float
        d- and q-axis inductances [H].
    psi_f : float
        Permanent-magnet flux linkage [Wb].
    """

    n_p: int
    R: float
    L_d: float
    L_q: float
    psi_f: float

    def __post_init__(self) -> None:
        if isinstance(self.n_p, bool) or not isinstance(self.n_p, int) or self.n_p < 1:
            raise ParameterError(f"MotorParameters.n_p must be an int >= 1, got {self.n_p!r}")
        for name in ("L_d", "L_q", "psi_f"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ParameterError(f"MotorParameters.{name} must be a finite number > 0, got {value!r}")
        if not (isinstance(self.R, int | float) and math.isfinite(self.R) and self.R >= 0):
            raise ParameterError(f"MotorParameters.R must be a finite number >= 0, got {self.R!r}")


def _positive(owner: str, name: str, value: object, *, allow_zero: bool = False) -> None:
    """Raise :class:`ParameterError` unless ``value`` is a finite number > 0 (or >= 0)."""
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if ok and isinstance(value, int | float):
        ok = value >= 0 if allow_zero else value > 0
    if not ok:
        bound = ">= 0" if allow_zero else "> 0"
        raise ParameterError(f"{owner}.{name} must be a finite number {bound}, got {value!r}")


def _per_phase(owner: str, name: str, value: object) -> tuple[float, float, float]:
    """Validate a per-phase triple of finite numbers."""
    try:
        triple = tuple(float(v) for v in value)  # type: ignore[attr-defined]
    except TypeError as exc:
        raise ParameterError(f"{owner}.{name} must be three finite numbers, got {value!r}") from exc
    if len(triple) != 3 or not all(math.isfinite(v) for v in triple):
        raise ParameterError(f"{owner}.{name} must be three finite numbers, got {value!r}")
    return triple  # type: ignore[return-value]


@dataclass(frozen=True)
class SaturationParameters:
    r"""Analytic saturation and cross-saturation of the flux map (current as a function of flux).

    With ``lambda_d' = lambda_d - psi_f`` (the armature part of the d flux), the currents are
    the gradient of the magnetic energy ``W(lambda)``:

    .. math::

        W = \frac{a_{d0}}{2}\lambda_d'^2 + \frac{a_{dd}}{S+2}|\lambda_d'|^{S+2}
            + \frac{a_{q0}}{2}\lambda_q^2 + \frac{a_{qq}}{T+2}|\lambda_q|^{T+2}
            + \frac{a_{dq}}{(U+2)(V+2)}|\lambda_d'|^{U+2}|\lambda_q|^{V+2},
        \qquad i_{dq} = \nabla W(\lambda_{dq}),

    with ``a_d0 = 1/L_d``, ``a_q0 = 1/L_q`` from :class:`MotorParameters` (the unsaturated
    inductances). This is the algebraic magnetic model of Hinkkanen et al. (IEEE TIA 2017)
    written about the magnet flux; being a gradient it is reciprocal (energy-consistent), and
    ``W`` is strictly convex, so the inverse map (flux from current) is unique.

    Attributes
    ----------
    a_dd, a_qq : float
        Self-saturation coefficients [A / Wb^(S+1)], [A / Wb^(T+1)], >= 0.
    a_dq : float
        Cross-saturation coefficient [A / Wb^(U+V+3)], >= 0.
    S, T, U, V : float
        Exponents, >= 0.
    """

    a_dd: float = 0.0
    a_qq: float = 0.0
    a_dq: float = 0.0
    S: float = 4.0
    T: float = 4.0
    U: float = 1.0
    V: float = 0.0

    def __post_init__(self) -> None:
        for name in ("a_dd", "a_qq", "a_dq", "S", "T", "U", "V"):
            _positive("SaturationParameters", name, getattr(self, name), allow_zero=True)


@dataclass(frozen=True)
class MechanicalParameters:
    """Shaft mechanics ``J_m d omega_m/dt = T_e - T_L(t) - B omega_m`` (``docs/models.md``).

    Attributes
    ----------
    J_m : float
        Total inertia of rotor, coupling and load machine [kg m^2], > 0.
    B : float
        Viscous friction [N m s/rad], >= 0.
    """

    J_m: float
    B: float = 0.0

    def __post_init__(self) -> None:
        _positive("MechanicalParameters", "J_m", self.J_m)
        _positive("MechanicalParameters", "B", self.B, allow_zero=True)


@dataclass(frozen=True)
class InverterParameters:
    r"""Two-level voltage-source inverter, averaged (default) or switching.

    ``model = "averaged"``: per phase the applied voltage is the commanded one plus the error
    ``-((T_i / T_sw) V_dc + V_on) sat(i_s / i_band)`` (dead time and on-state drop; ``sat``
    clips to ``[-1, 1]``, ``sign(i_s)`` for ``i_band = 0``), and the commanded vector is
    limited to the hexagon ``max(v_abc) - min(v_abc) <= V_dc``.

    Attributes
    ----------
    V_dc : float
        DC-link voltage [V], > 0.
    T_sw : float
        PWM switching period [s], > 0.
    T_i : float
        Interlock (dead) time [s], >= 0 and < T_sw.
    V_on : float
        On-state voltage drop of a conducting switch or diode [V], >= 0.
    i_band : float
        Current band around zero within which the error grows linearly [A], >= 0. A band
        > 0 keeps the plant's right-hand side continuous (RK4 then converges with the
        sub-step); 0 is the ideal ``sign``. Averaged model only.
    model : str
        ``"averaged"`` (the error above) or ``"switching"``: symmetric triangular carrier at
        ``1/T_sw``, regular sampling, dead time at every edge, on-state drop, the machine
        integrated between switching events (:mod:`mhe_drive.drive.pwm`).
    update : str
        Switching model: ``"single"`` (duty updated once per carrier period, ``Ts`` a multiple
        of ``T_sw``) or ``"double"`` (at peak and valley, ``Ts`` a multiple of ``T_sw/2``).
    sample_at : str
        Switching model, single update: the sample instants ``k Ts`` fall on the carrier
        ``"peak"`` or ``"valley"`` (double update: ``k = 0`` on the peak).
    integrator : str
        Switching model, linear flux map: ``"exact"`` (the default; the machine's solution
        between events with the speed held, :mod:`mhe_drive.drive.pwm`) or ``"rk4"`` (one RK4
        step per inter-event interval, the earlier integrator). The saturated flux map always
        takes RK4 sub-steps.
    adc_delay : float
        Delay of the current sampling after the sample instant [s], >= 0 and < ``Ts``: the
        sensed currents of sample ``k`` are the machine's at ``t_k + adc_delay`` (either
        model; the encoder still reads at ``t_k``). 0: sampled at ``t_k`` exactly.
    """

    V_dc: float
    T_sw: float
    T_i: float = 0.0
    V_on: float = 0.0
    i_band: float = 0.05
    model: str = "averaged"
    update: str = "single"
    sample_at: str = "peak"
    integrator: str = "exact"
    adc_delay: float = 0.0

    def __post_init__(self) -> None:
        _positive("InverterParameters", "V_dc", self.V_dc)
        _positive("InverterParameters", "adc_delay", self.adc_delay, allow_zero=True)
        _positive("InverterParameters", "T_sw", self.T_sw)
        _positive("InverterParameters", "T_i", self.T_i, allow_zero=True)
        _positive("InverterParameters", "V_on", self.V_on, allow_zero=True)
        _positive("InverterParameters", "i_band", self.i_band, allow_zero=True)
        if self.T_i >= self.T_sw:
            raise ParameterError(f"InverterParameters.T_i must be < T_sw = {self.T_sw}, got {self.T_i!r}")
        for name, allowed in (
            ("model", ("averaged", "switching")),
            ("update", ("single", "double")),
            ("sample_at", ("peak", "valley")),
            ("integrator", ("exact", "rk4")),
        ):
            if getattr(self, name) not in allowed:
                raise ParameterError(
                    f"InverterParameters.{name} must be one of {allowed}, got {getattr(self, name)!r}"
                )
        if self.model == "switching" and self.T_i >= 0.25 * self.T_sw:
            raise ParameterError(
                f"InverterParameters.T_i must be < T_sw/4 for the switching model, got {self.T_i!r}"
            )

    @property
    def V_max(self) -> float:
        """Radius of the circle inscribed in the voltage hexagon, ``V_dc / sqrt(3)`` [V]."""
        return self.V_dc / math.sqrt(3.0)

    @property
    def dv(self) -> float:
        """Amplitude of the per-phase average voltage error ``(T_i / T_sw) V_dc + V_on`` [V]
        (:func:`mhe_drive.signals.inverter_dv`)."""
        return inverter_dv(self.V_dc, self.T_i, self.T_sw, self.V_on)

    def ideal(self) -> InverterParameters:
        """The same inverter (same model) without dead time and on-state drop."""
        return replace(self, T_i=0.0, V_on=0.0)


@dataclass(frozen=True)
class SensorParameters:
    """Phase-current sensors and the position encoder.

    Measured current of a sensed phase ``s``:
    ``q(gain_s i_s + offset_s + noise_std_s n)``, ``n ~ N(0, 1)`` drawn from the seeded
    generator, ``q`` the ADC quantizer (LSB ``2 adc_full_scale / 2**adc_bits``, clipped to
    the full scale; none when ``adc_bits == 0``).

    Attributes
    ----------
    phases : tuple of int
        Sensed phases, a subset of ``(0, 1, 2)`` (a, b, c): 3, 2 or 1 sensors (000 eq. 11).
    gain, offset, noise_std : tuple of 3 floats
        Per-phase gain [-], offset [A] and noise standard deviation [A] (>= 0).
    adc_bits : int
        ADC resolution [bit]; 0 for no quantization.
    adc_full_scale : float
        ADC range ``+-adc_full_scale`` [A], > 0.
    encoder : bool
        Whether a position sensor exists; without one the measured angle and speed are NaN.
    encoder_counts : int
        Encoder counts per mechanical revolution; 0 for an ideal (unquantized) sensor. With
        counts, the speed reading is the backward difference of the quantized angle over
        one sample; without, it is the true speed.
    """

    phases: tuple[int, ...] = (0, 1, 2)
    gain: tuple[float, float, float] = (1.0, 1.0, 1.0)
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    noise_std: tuple[float, float, float] = (0.0, 0.0, 0.0)
    adc_bits: int = 0
    adc_full_scale: float = 1.0e3
    encoder: bool = True
    encoder_counts: int = 0

    def __post_init__(self) -> None:
        phases = tuple(self.phases)
        if not phases or len(set(phases)) != len(phases) or not all(p in (0, 1, 2) for p in phases):
            raise ParameterError(
                f"SensorParameters.phases must be distinct phase indices from (0, 1, 2), got {self.phases!r}"
            )
        object.__setattr__(self, "phases", tuple(sorted(phases)))
        for name in ("gain", "offset", "noise_std"):
            object.__setattr__(self, name, _per_phase("SensorParameters", name, getattr(self, name)))
        if any(s < 0 for s in self.noise_std):
            raise ParameterError(f"SensorParameters.noise_std must be >= 0, got {self.noise_std!r}")
        for name in ("adc_bits", "encoder_counts"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ParameterError(f"SensorParameters.{name} must be an int >= 0, got {value!r}")
        _positive("SensorParameters", "adc_full_scale", self.adc_full_scale)

    def ideal(self) -> SensorParameters:
        """The same sensor selection without gain error, offset, noise and quantization."""
        return SensorParameters(phases=self.phases, encoder=self.encoder)


@dataclass(frozen=True)
class ControlParameters:
    r"""Field-oriented control (``docs/models.md``).

    Current PI in dq by internal model control, designed for the one-sample computation delay
    (:mod:`mhe_drive.drive.control`; ``K_p -> 2 pi f_i L_{d,q}``, ``K_i -> 2 pi f_i R`` for
    ``Ts -> 0``, closed loop ``~ 1/(1 + s/(2 pi f_i))``), with decoupling
    ``-omega L_q i_q`` / ``omega (L_d i_d + psi_f)``, realizable-reference anti-windup and the
    voltage limit ``V_dc/sqrt(3)``. Two-degree-of-freedom speed PI on the mechanical speed
    designed from ``J_m`` for a first-order reference response of bandwidth ``f_w``
    (:mod:`mhe_drive.drive.control`). References by MTPA or ``i_d = 0``. Rotating HF
    injection (002 section IV): amplitude ``V_hf`` at standstill, scaled linearly to zero at
    ``hf_speed_fraction`` of rated speed, frequency ``f_hf``.

    Attributes
    ----------
    f_i : float
        Current-control bandwidth [Hz], > 0.
    f_w : float
        Speed-control bandwidth [Hz], > 0.
    i_max : float
        Current magnitude limit [A], > 0.
    mtpa : bool
        MTPA references (else ``i_d = 0``).
    decoupling : bool
        Add the dq cross-coupling and back-EMF feed-forward.
    delay_compensation : bool
        Rotate the dq command to ``theta + 1.5 omega Ts`` (middle of the interval it is applied in).
    V_hf : float
        HF injection amplitude at standstill [V], >= 0 (0: no injection).
    f_hf : float
        HF injection frequency [Hz], > 0.
    hf_speed_fraction : float
        Speed (fraction of rated) at which the injection reaches zero, > 0.
    """

    f_i: float
    f_w: float
    i_max: float
    mtpa: bool = True
    decoupling: bool = True
    delay_compensation: bool = True
    V_hf: float = 0.0
    f_hf: float = 5.0e3
    hf_speed_fraction: float = 0.15

    def __post_init__(self) -> None:
        for name in ("f_i", "f_w", "i_max", "f_hf", "hf_speed_fraction"):
            _positive("ControlParameters", name, getattr(self, name))
        _positive("ControlParameters", "V_hf", self.V_hf, allow_zero=True)


@dataclass(frozen=True)
class RatedValues:
    """Rated (base) values used by the profiles' per-unit definitions.

    Attributes
    ----------
    speed_rpm : float
        Rated (base) mechanical speed [rpm].
    torque : float
        Rated torque [N m].
    current : float
        Rated current amplitude [A].
    """

    speed_rpm: float
    torque: float
    current: float

    def __post_init__(self) -> None:
        for name in ("speed_rpm", "torque", "current"):
            _positive("RatedValues", name, getattr(self, name))

    def omega(self, n_p: int) -> float:
        """Rated electrical speed [rad/s] for ``n_p`` pole pairs."""
        return self.speed_rpm * 2.0 * math.pi / 60.0 * n_p


@dataclass(frozen=True)
class DriveParameters:
    """Everything the simulator needs to build a drive.

    Attributes
    ----------
    name : str
        Name of the set (e.g. ``"preindl2020"``).
    motor : MotorParameters
        The plant's motor (unsaturated inductances when ``saturation`` is given).
    mechanics : MechanicalParameters
    inverter : InverterParameters
    sensors : SensorParameters
    control : ControlParameters
    rated : RatedValues
    Ts : float
        Sample (and control) period [s], > 0.
    n_sub : int
        RK4 sub-steps of the plant per sample, >= 1.
    saturation : SaturationParameters or None
        Saturated flux map of the plant; None for the linear machine.
    control_motor : MotorParameters or None
        The controller's own copy of the motor (for detuning studies); None: ``motor``.
    """

    name: str
    motor: MotorParameters
    mechanics: MechanicalParameters
    inverter: InverterParameters
    sensors: SensorParameters
    control: ControlParameters
    rated: RatedValues
    Ts: float
    n_sub: int = 4
    saturation: SaturationParameters | None = None
    control_motor: MotorParameters | None = None

    def __post_init__(self) -> None:
        _positive("DriveParameters", "Ts", self.Ts)
        if isinstance(self.n_sub, bool) or not isinstance(self.n_sub, int) or self.n_sub < 1:
            raise ParameterError(f"DriveParameters.n_sub must be an int >= 1, got {self.n_sub!r}")
        expected = {
            "motor": MotorParameters,
            "mechanics": MechanicalParameters,
            "inverter": InverterParameters,
            "sensors": SensorParameters,
            "control": ControlParameters,
            "rated": RatedValues,
        }
        for name, kind in expected.items():
            if not isinstance(getattr(self, name), kind):
                raise ParameterError(
                    f"DriveParameters.{name} must be a {kind.__name__}, "
                    f"got {type(getattr(self, name)).__name__}"
                )
        if self.saturation is not None and not isinstance(self.saturation, SaturationParameters):
            raise ParameterError("DriveParameters.saturation must be a SaturationParameters or None")
        if self.control_motor is not None and not isinstance(self.control_motor, MotorParameters):
            raise ParameterError("DriveParameters.control_motor must be a MotorParameters or None")
        if self.inverter.adc_delay >= self.Ts:
            raise ParameterError(
                f"InverterParameters.adc_delay must be < Ts = {self.Ts!r} s, got {self.inverter.adc_delay!r}"
            )
        if self.inverter.model == "switching":
            self._check_carrier()

    def _check_carrier(self) -> None:
        """Raise unless ``Ts`` is a whole number of the switching model's update periods."""
        inv = self.inverter
        period = inv.T_sw if inv.update == "single" else 0.5 * inv.T_sw
        m = self.Ts / period
        if round(m) < 1 or abs(m - round(m)) > 1e-9 * m:
            raise ParameterError(
                f"DriveParameters.Ts = {self.Ts!r} must be a whole multiple of the {inv.update}-update "
                f"period {period!r} s of the switching inverter (T_sw = {inv.T_sw!r})"
            )

    @property
    def controller_motor(self) -> MotorParameters:
        """The motor parameters the controller is designed with."""
        return self.motor if self.control_motor is None else self.control_motor

    def ideal(self) -> DriveParameters:
        """The same drive with an ideal inverter and ideal sensors (same sensor selection)."""
        return replace(self, inverter=self.inverter.ideal(), sensors=self.sensors.ideal())
