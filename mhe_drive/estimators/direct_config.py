r"""The options of the ``direct`` estimator (:class:`DirectEstimatorConfig`) and the nameplate
rules that fill in the ones left ``None`` (:func:`nameplate_config`); the estimator is
:mod:`mhe_drive.estimators.direct`."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

from formulations.direct import HESSIANS
from mhe_drive.drive.parameters import MotorParameters
from mhe_drive.errors import ConfigError
from mhe_drive.estimators._common import solver_settings
from solvers import SolverSettings, available_solvers

OUTPUT_FILTERS = ("none", "fir", "dual-pll")
GUESSES = ("raw", "filtered")
#: Default settings of the bounded FIR's QP backend (the keys ``solver_settings`` overrides).
FIR_SOLVER_SETTINGS: dict[str, Any] = {"eps_abs": 1e-9, "eps_rel": 1e-9}
TWO_PI = 2.0 * math.pi
#: Consecutive consistent samples that end a coarse search; the samples it fits at once.
ACQUIRE_SAMPLES = 10
SEARCH_SAMPLES = 16


@dataclass(frozen=True)
class DirectEstimatorConfig:
    r"""Options of :class:`DirectEstimator` (defaults need only the nameplate parameters; why
    they are what they are: docs/notes/direct.md).

    Attributes
    ----------
    omega_base : float or None
        Speed normalization ``Omega`` of ``z = [theta/pi, omega/Omega]`` [rad/s, electrical].
        Newton's iterates do not depend on it; it sets the scale of ``eps`` and of ``rho``.
        ``None`` (default): the electrical speed of 1500 rpm, ``n_p 2 pi 25``.
    max_iter : int
        Newton iteration cap ``M`` (default 5).
    eps : float
        Newton tolerance on ``||grad c||`` (default 1e-4).
    step : float
        Newton step size ``gamma`` in (0, 1] (default 1).
    hessian : {"hybrid", "exact", "gauss-newton"}
        Hessian of the Newton step, eigenvalue check and robustness factor
        (:class:`~formulations.direct.NewtonSettings`). Default "hybrid": exact Hessian, with
        a Gauss-Newton step where it is not positive definite (the paper's plain Newton,
        "exact", returns the guess there).
    theta_domain, omega_domain : float
        Search domain ``D`` (002 eq. 2) around the guess [rad], [rad/s]; a solution outside
        it is discarded (defaults pi/4 and inf). At standstill ``theta`` and ``theta + pi``
        fit equally well; the angle domain keeps a noisy sample from jumping between them.
    rho_min : float
        Selective-filter threshold on the robustness factor (default 0: off; the paper: 50
        with its base speed).
    output_filter : {"none", "fir", "dual-pll"}
        Output filter (default "fir").
    guess : {"filtered", "raw"}
        Newton's guess, which also replaces a rejected sample: the previous filtered output
        (default) or the previous direct estimate (002: "the (extrapolated) estimate of the
        previous sample"). With "filtered" a replaced sample lets the output filter predict
        (the FIR window takes the extrapolated output, the PLL integrates its speed without
        correction); with "raw" the replaced sample is the previous direct estimate
        extrapolated, fed to the filter.
    fir_N : int
        FIR window ``N`` (``N + 1`` estimates; default 10).
    alpha_max, omega_max : float
        Bounds of the FIR fit on acceleration [rad/s^2] and speed [rad/s]; when either is
        finite the fit is a QP solved by ``solver`` (default inf: closed form).
    solver : str
        QP backend of the bounded FIR (default "clarabel").
    solver_settings : mapping or None
        Its settings, keys the fields of :class:`solvers.SolverSettings`; a key not given
        takes :data:`FIR_SOLVER_SETTINGS` (``eps_abs = eps_rel = 1e-9``) or, beyond those,
        the settings' own default.
    pll_bandwidth : float or None
        Dual-PLL position bandwidth ``f_bw`` [Hz]; ``None`` (default): ``1 / (20 Ts)``, the
        paper's 1 kHz at 20 kHz (its highest stable bandwidth, 1/20 of the sampling rate).
    pll_k2_ratio, pll_k3_ratio : float
        ``k2/k1`` and ``k3/k1`` (defaults 1e-2 and 1).
    compensate_resistance : bool
        Subtract ``R i`` from the voltage (default True).
    inverter_drop : float
        Per-phase inverter voltage error ``dv = (T_i / T_sw) V_dc + V_on`` [V] to compensate:
        ``v_bar -= dv T sat(i_abc / inverter_band)`` with the interval's mean current (default
        0: none, as in the paper's results).
    inverter_band : float
        Current band [A] within which that error falls linearly to zero (default 0: the
        ``sign`` of the phase current).
    speed_chord : bool
        Read the model's speed as the chord of the flux circle (default True): at constant
        speed the interval's mean back-EMF is ``omega psi_f sin(omega Ts/2) / (omega Ts/2)``,
        so Newton's ``omega_m`` is ``(2/Ts) sin(omega Ts/2)`` and ``omega = (2/Ts)
        asin(omega_m Ts/2)`` (3 % at ``omega Ts = 0.84``; False: ``omega = omega_m``, the paper).
    acquisition : bool
        Flying start and re-acquisition (default True): the coarse search over the angle
        while the prediction residual says the estimate is lost, and the polarity check
        (:class:`LockMonitor`); False runs Newton from the guess only, as the paper does.
    sigma_v : float or None
        Residual noise scale of the lock test [V]; ``None`` (default): ``2 L_S sigma_i / Ts``,
        the difference quotient's noise for a current noise ``sigma_i = 0.005 psi_f / L_q``.
    """

    omega_base: float | None = None
    max_iter: int = 5
    eps: float = 1e-4
    step: float = 1.0
    hessian: str = "hybrid"
    theta_domain: float = math.pi / 4
    omega_domain: float = math.inf
    rho_min: float = 0.0
    output_filter: str = "fir"
    guess: str = "filtered"
    fir_N: int = 10
    alpha_max: float = math.inf
    omega_max: float = math.inf
    solver: str = "clarabel"
    solver_settings: Mapping[str, Any] | None = None
    pll_bandwidth: float | None = None
    pll_k2_ratio: float = 1e-2
    pll_k3_ratio: float = 1.0
    compensate_resistance: bool = True
    inverter_drop: float = 0.0
    inverter_band: float = 0.0
    speed_chord: bool = True
    acquisition: bool = True
    sigma_v: float | None = None

    def __post_init__(self) -> None:
        def number(name: str, *, low: float, strict: bool, allow_inf: bool = False) -> None:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or math.isnan(value):
                raise ConfigError(f"{name} = {value!r}: expected a number")
            if not allow_inf and math.isinf(value):
                raise ConfigError(f"{name} = {value!r}: must be finite")
            if value < low or (strict and value == low):
                raise ConfigError(f"{name} = {value!r}: must be {'>' if strict else '>='} {low}")

        if self.omega_base is not None:
            number("omega_base", low=0.0, strict=True)
        number("eps", low=0.0, strict=True)
        number("step", low=0.0, strict=True)
        if self.step > 1.0:
            raise ConfigError(f"step = {self.step!r}: must be in (0, 1]")
        number("rho_min", low=0.0, strict=False)
        number("inverter_drop", low=0.0, strict=False)
        number("inverter_band", low=0.0, strict=False)
        number("theta_domain", low=0.0, strict=True, allow_inf=True)
        number("omega_domain", low=0.0, strict=True, allow_inf=True)
        number("alpha_max", low=0.0, strict=True, allow_inf=True)
        number("omega_max", low=0.0, strict=True, allow_inf=True)
        for name in ("pll_bandwidth", "sigma_v"):
            if getattr(self, name) is not None:
                number(name, low=0.0, strict=True)
        number("pll_k2_ratio", low=0.0, strict=True)
        number("pll_k3_ratio", low=0.0, strict=True)
        for name, low in (("max_iter", 1), ("fir_N", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ConfigError(f"{name} = {value!r}: expected an int >= {low}")
        if self.hessian not in HESSIANS:
            raise ConfigError(f"hessian = {self.hessian!r}: allowed values are {list(HESSIANS)}")
        if self.guess not in GUESSES:
            raise ConfigError(f"guess = {self.guess!r}: allowed values are {list(GUESSES)}")
        if self.output_filter not in OUTPUT_FILTERS:
            raise ConfigError(
                f"output_filter = {self.output_filter!r}: allowed values are {list(OUTPUT_FILTERS)}"
            )
        for name in ("compensate_resistance", "acquisition", "speed_chord"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"{name} = {getattr(self, name)!r}: expected a bool")
        if self.bounded_fir:
            solvers = available_solvers()
            if self.solver not in solvers:
                raise ConfigError(f"solver = {self.solver!r}: allowed values are {solvers}")
        self.qp_settings()

    @property
    def bounded_fir(self) -> bool:
        """The output filter is the bounded FIR (a QP): ``"fir"`` with a finite bound."""
        bounded = math.isfinite(self.alpha_max) or math.isfinite(self.omega_max)
        return self.output_filter == "fir" and bounded

    def qp_settings(self) -> SolverSettings:
        """:data:`FIR_SOLVER_SETTINGS` overridden by ``solver_settings``."""
        return solver_settings("", self.solver_settings, FIR_SOLVER_SETTINGS)


def nameplate_config(
    motor: MotorParameters, Ts: float, config: DirectEstimatorConfig
) -> DirectEstimatorConfig:
    """``config`` with the nameplate rules filled in where it says ``None`` (docs/defaults.md):
    ``omega_base = n_p 2 pi 25``, ``pll_bandwidth = 1 / (20 Ts)``,
    ``sigma_v = 2 L_S (0.005 psi_f / L_q) / Ts``."""
    sigma_v = (motor.L_d + motor.L_q) * 0.005 * (motor.psi_f / motor.L_q) / Ts  # 2 L_S sigma_i / Ts
    return replace(
        config,
        omega_base=motor.n_p * 2.0 * math.pi * 25.0 if config.omega_base is None else config.omega_base,
        pll_bandwidth=1.0 / (20.0 * Ts) if config.pll_bandwidth is None else config.pll_bandwidth,
        sigma_v=sigma_v if config.sigma_v is None else config.sigma_v,
    )
