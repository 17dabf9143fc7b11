"""The switching inverter's exact path (linear machine), its ADC delay and its continuous-current
statistics, against an independent integration of the same piecewise-constant voltage.

The reference builds the ideal inverter's pole voltages from the duty cycles and the carrier
itself (no dead time, no on-state drop), and integrates the rotor-frame flux equations with
``theta(t) = theta0 + omega t`` by scipy's DOP853 at ``rtol = 1e-12``, restarted at every edge,
together with the integrals of each phase and dq current and of its square over each sample.
It shares with the code under test only the Clarke/Park conventions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from mhe_drive.drive.parameters import DriveParameters
from mhe_drive.drive.profiles import get_profile
from mhe_drive.drive.pwm import switching_response
from mhe_drive.drive.sets import eull2020, preindl2020
from mhe_drive.signals import clarke, inverse_clarke, inverse_park, park
from mhe_drive.simulate import simulate

W = 900.0  # imposed electrical speed [rad/s]


@dataclass
class Reference:
    """The reference run: ``i_dq`` at ``t_k`` (``k = 0..n``), the per-sample means and mean
    squares of ``i_abc`` and ``i_dq``, and ``i_abc`` at the extra instants asked for."""

    i_dq: np.ndarray
    i_abc_mean: np.ndarray
    i_abc_ms: np.ndarray
    i_dq_mean: np.ndarray
    i_dq_ms: np.ndarray
    i_abc_at: np.ndarray


def _voltage_cuts(drive: DriveParameters, v_a: float, v_b: float, k: int) -> list[tuple[float, float, tuple]]:
    """``(t0, t1, v_ab)`` of sample ``k``: the ideal inverter's switched voltage, piecewise constant."""
    inv = drive.inverter
    T2 = 0.5 * inv.T_sw
    n_half = int(round(drive.Ts / T2))
    valley = int(inv.update == "single" and inv.sample_at == "valley")
    p = np.array(inverse_clarke(v_a, v_b))
    d = 0.5 + (p - 0.5 * (p.max() + p.min())) / inv.V_dc
    assert np.all((d > 0.05) & (d < 0.95))  # no rail, no dropped edge
    out = []
    for j in range(n_half):
        t_start = k * drive.Ts + j * T2
        falling = (k * n_half + j + valley) % 2 == 0
        edges = (1.0 - d) * T2 if falling else d * T2
        cuts = sorted({0.0, T2, *edges.tolist()})
        for a, b in zip(cuts[:-1], cuts[1:]):
            mid = 0.5 * (a + b)
            on = mid > edges if falling else mid < edges
            out.append((t_start + a, t_start + b, clarke(*(inv.V_dc * on.astype(float)))))
    return out


def _rates(drive: DriveParameters, theta0: float, omega: float, v_ab: tuple):
    """Flux rates and the statistics' integrands at the imposed speed ``omega``, voltage ``v_ab``."""
    m = drive.motor

    def f(t: float, y: np.ndarray) -> np.ndarray:
        th = theta0 + omega * t
        v_d, v_q = park(th, *v_ab)
        i_d = (y[0] - m.psi_f) / m.L_d
        i_q = y[1] / m.L_q
        i_abc = np.array(inverse_clarke(*inverse_park(th, i_d, i_q)))
        return np.concatenate(
            [
                [v_d - m.R * i_d + omega * y[1], v_q - m.R * i_q - omega * y[0]],
                i_abc,
                i_abc**2,
                [i_d, i_q, i_d * i_d, i_q * i_q],
            ]
        )

    return f


def _currents(drive: DriveParameters, theta: float, lam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    m = drive.motor
    i_dq = np.array([(lam[0] - m.psi_f) / m.L_d, lam[1] / m.L_q])
    return i_dq, np.array(inverse_clarke(*inverse_park(theta, *i_dq)))


def reference(
    drive: DriveParameters,
    v_ab: np.ndarray,
    i_dq0: tuple,
    theta0: float,
    omega: float = W,
    delay: float = 0.0,
    averaged: bool = False,
) -> Reference:
    """The reference run of the commands ``v_ab`` (switched, or held per sample for ``averaged``)
    at the imposed speed ``omega`` [rad/s]; ``i_abc_at``: the currents at ``t_k + delay``."""
    m = drive.motor
    lam = np.array([m.psi_f + m.L_d * i_dq0[0], m.L_q * i_dq0[1]])
    i_dq, mean, ms, dq_mean, dq_ms, at = [_currents(drive, theta0, lam)[0]], [], [], [], [], []
    for k, (v_a, v_b) in enumerate(v_ab):
        t_k = k * drive.Ts
        pieces = [(t_k, t_k + drive.Ts, (v_a, v_b))] if averaged else _voltage_cuts(drive, v_a, v_b, k)
        y = np.concatenate([lam, np.zeros(10)])
        for t0, t1, v in pieces:
            stops = [t0, t_k + delay, t1] if delay > 0 and t0 < t_k + delay < t1 else [t0, t1]
            for a, b in zip(stops[:-1], stops[1:]):
                sol = solve_ivp(
                    _rates(drive, theta0, omega, v), (a, b), y, method="DOP853", rtol=1e-12, atol=1e-15
                )
                y = sol.y[:, -1]
                if delay > 0 and math.isclose(b, t_k + delay, rel_tol=0, abs_tol=1e-15):
                    at.append(_currents(drive, theta0 + omega * b, y[:2])[1])
        lam = y[:2]
        i_dq.append(_currents(drive, theta0 + omega * (t_k + drive.Ts), lam)[0])
        mean.append(y[2:5] / drive.Ts)
        ms.append(y[5:8] / drive.Ts)
        dq_mean.append(y[8:10] / drive.Ts)
        dq_ms.append(y[10:12] / drive.Ts)
    return Reference(*(np.array(a) for a in (i_dq, mean, ms, dq_mean, dq_ms, at)))


def _drive(**inverter) -> DriveParameters:
    d = preindl2020().ideal()
    return replace(d, inverter=replace(d.inverter, model="switching", update="double", **inverter))


def _commands(drive: DriveParameters, n: int, theta0: float) -> np.ndarray:
    """A rotating voltage near the steady state of ``i_dq = (0, 10 A)`` at the imposed speed."""
    m = drive.motor
    v_d, v_q = -W * m.L_q * 10.0, W * m.psi_f + m.R * 10.0
    th = theta0 + W * (np.arange(n) + 0.5) * drive.Ts
    return np.column_stack(inverse_park(th, v_d, v_q))


def _open_loop(drive: DriveParameters, n: int = 40, theta0: float = 0.3):
    v_ab = _commands(drive, n, theta0)
    still = (np.zeros(1), np.array([W]))
    return v_ab, switching_response(drive, v_ab, i_dq0=(-5.0, 3.0), omega0=W, theta0=theta0, speed=still)


def test_exact_path_equals_an_independent_integration_and_beats_rk4() -> None:
    """Sampled ``i_dq`` of the exact path against DOP853 at rtol 1e-12 of the same switched
    voltage: 1e-9 relative to the current (measured 7e-15); the earlier integrator (one RK4
    step per interval) misses by more (measured 1.1e-7) on the same run."""
    drive = _drive()
    v_ab, exact = _open_loop(drive)
    _, rk4 = _open_loop(_drive(integrator="rk4"))
    ref = reference(drive, v_ab, (-5.0, 3.0), 0.3)
    scale = np.abs(ref.i_dq).max()
    err_exact = np.abs(exact.plant.i_dq - ref.i_dq).max() / scale
    err_rk4 = np.abs(rk4.plant.i_dq - ref.i_dq).max() / scale
    assert err_exact < 1e-9
    assert err_rk4 > 10.0 * err_exact
    assert np.ptp(exact.plant.i_dq[:, 1]) > 1.0  # A: a transient


def test_continuous_current_statistics_equal_the_reference_integrals() -> None:
    """Per-sample means and mean squares of the phase and dq currents against the reference's
    integrals (measured: 1e-13 relative; the RK4 path's 2e-6); the ripple (mean square about the
    sample's mean) to 1e-6 of itself (measured 4e-10)."""
    drive = _drive()
    v_ab, run = _open_loop(drive)
    ref = reference(drive, v_ab, (-5.0, 3.0), 0.3)
    for got, want in (
        (run.i_abc_mean, ref.i_abc_mean),
        (run.i_abc_ms, ref.i_abc_ms),
        (run.i_dq_mean, ref.i_dq_mean),
        (run.i_dq_ms, ref.i_dq_ms),
    ):
        assert np.abs(got - want).max() < 1e-9 * np.abs(want).max()
    ripple = np.sum(run.i_dq_ms - run.i_dq_mean**2, axis=1)
    ripple_ref = np.sum(ref.i_dq_ms - ref.i_dq_mean**2, axis=1)
    assert ripple_ref.min() > 1e-3  # A^2: the PWM ripple is there
    assert np.abs(ripple - ripple_ref).max() < 1e-6 * ripple_ref.max()


def test_statistics_of_simulate_are_the_per_sample_ones() -> None:
    """``simulate`` exposes the kernel's statistics: the mean of ``i_dq_mean`` over a steady window
    is the sampled currents' mean to the ripple's order; the continuous mean square exceeds the
    sampled one by the PWM ripple; the averaged model's ripple is far smaller."""
    d = eull2020().ideal()
    profile = get_profile("eull2020-torque-step")
    sw = simulate(replace(d, inverter=replace(d.inverter, model="switching", update="double")), profile)
    av = simulate(d, profile)
    ss = slice(sw.t.size // 2, None)
    assert np.abs(sw.i_dq_mean[ss].mean(axis=0) - sw.i_dq[ss].mean(axis=0)).max() < 0.05
    assert np.allclose(sw.i_ab_mean, np.column_stack(clarke(*sw.i_abc_mean.T)))
    assert sw.i_dq_ripple_ms[ss].mean() > 100.0 * av.i_dq_ripple_ms[ss].mean()


def _loop_drive(**inverter) -> DriveParameters:
    """eull2020, ideal, with a 300 Hz current loop and V_dc = 1400 V: the 10 A step of its
    torque-step profile (at 2.5 ms) keeps every duty off the rails."""
    d = eull2020().ideal()
    inv = replace(d.inverter, V_dc=1400.0, **inverter)
    return replace(d, inverter=inv, control=replace(d.control, f_i=300.0))


@pytest.mark.parametrize("delay", [7.3e-6, 31.0e-6])
def test_adc_delay_samples_the_current_later(delay: float) -> None:
    """Closed loop with imposed speed: the sensed phase currents (ideal sensors) of sample ``k`` are
    the reference's currents at ``t_k + adc_delay`` for the commands the run applied, 1e-9
    relative (measured 2e-14); they differ from the currents at ``t_k`` by far more (2e-2 and
    1e-1 of the current here)."""
    d = _loop_drive(model="switching", update="double", adc_delay=delay)
    profile = get_profile("eull2020-torque-step")
    res = simulate(d, profile, duration=0.004)
    ref = reference(d, res.v_ab, (0.0, 0.0), profile.theta0, float(res.omega[0]), delay)
    scale = np.abs(ref.i_abc_at).max()
    assert scale > 5.0
    assert np.abs(res.i_abc_meas - ref.i_abc_at).max() < 1e-9 * scale
    assert np.abs(res.i_abc_meas - res.i_abc).max() > 1e-3 * scale


def test_adc_delay_on_the_averaged_model() -> None:
    """The averaged model (ideal inverter: the command held over the sample) reads the current
    at ``t_k + adc_delay`` too (RK4 of the run and the look-ahead: 1e-6 relative, measured 4e-10)."""
    delay = 20e-6
    d = _loop_drive(adc_delay=delay)
    profile = get_profile("eull2020-torque-step")
    res = simulate(d, profile, duration=0.004)
    ref = reference(d, res.v_ab, (0.0, 0.0), profile.theta0, float(res.omega[0]), delay, averaged=True)
    scale = np.abs(ref.i_abc_at).max()
    assert np.abs(res.i_abc_meas - ref.i_abc_at).max() < 1e-6 * scale
    assert np.abs(res.i_abc_meas - res.i_abc).max() > 1e-3 * scale


def test_zero_adc_delay_changes_nothing() -> None:
    d = eull2020()
    profile = get_profile("eull2020-torque-step")
    a = simulate(d, profile, duration=0.002, seed=2)
    b = simulate(replace(d, inverter=replace(d.inverter, adc_delay=0.0)), profile, duration=0.002, seed=2)
    assert np.array_equal(a.i_abc_meas, b.i_abc_meas)


def test_paper_inverter_tables_take_the_integrator_and_the_adc_delay() -> None:
    from mhe_drive.errors import ConfigError
    from mhe_drive.papers.inverter import with_inverter

    d = with_inverter(preindl2020(), {"integrator": "rk4", "adc_delay": 2e-6})
    assert (d.inverter.integrator, d.inverter.adc_delay) == ("rk4", 2e-6)
    with pytest.raises(ConfigError, match=r"^inverter\.adc_delay: .*must be < Ts"):
        with_inverter(preindl2020(), {"adc_delay": 1e-3})
    with pytest.raises(ConfigError, match=r"^inverter\.integrator"):
        with_inverter(preindl2020(), {"integrator": 4})


def test_free_shaft_holds_the_speed_to_the_accuracy_of_the_earlier_integrator() -> None:
    """A free shaft (speed control, a 15 A transient): the exact path holds the speed over each
    interval, an approximation. Against RK4 in steps of Ts/128 (the saturated map's path, forced
    by a negligible saturation), the sampled currents agree to 1e-6 A (measured 3.7e-7 A; the
    rk4 integrator's 5.6e-7 A) and the speed to 1e-5 rad/s (measured 4.1e-6; rk4's 1.7e-6)."""
    from mhe_drive.drive.parameters import SaturationParameters

    d = preindl2020().ideal()
    d = replace(d, Ts=d.inverter.T_sw, control=replace(d.control, V_hf=0.0))
    profile = get_profile("preindl2020-speed")

    def run(drive: DriveParameters, **inverter):
        inv = replace(drive.inverter, model="switching", update="single", sample_at="valley", **inverter)
        return simulate(replace(drive, inverter=inv), profile, duration=0.02)

    fine = run(replace(d, saturation=SaturationParameters(a_dd=1e-30), n_sub=128))
    exact = run(d)
    assert np.abs(fine.i_dq).max() > 10.0
    assert np.abs(exact.i_dq - fine.i_dq).max() < 1e-6
    assert np.abs(exact.omega - fine.omega).max() < 1e-5


def test_the_switching_module_imports_first_in_a_fresh_interpreter():
    # the averaged and the switching kernels import each other; the public module must load
    # on its own, before anything else of the drive package
    import subprocess
    import sys

    command = [sys.executable, "-c", "import mhe_drive.drive.pwm"]
    done = subprocess.run(command, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
