"""The switching (carrier-PWM) inverter against the averaged model, closed-form ripple and
dead-time error, and the drive's energy balance."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from mhe_drive.drive.parameters import DriveParameters, InverterParameters
from mhe_drive.drive.plant import plant_response
from mhe_drive.drive.profiles import get_profile
from mhe_drive.drive.pwm import switching_response
from mhe_drive.drive.sets import preindl2020, preindl2020_saturated
from mhe_drive.errors import ParameterError
from mhe_drive.simulate import simulate


def _switching(drive: DriveParameters, **inverter) -> DriveParameters:
    return replace(drive, inverter=replace(drive.inverter, model="switching", **inverter))


def _standstill_rl(R: float, T_sw: float, **inverter) -> DriveParameters:
    """preindl2020's machine made isotropic (L_d = L_q): at standstill each phase is an R-L load."""
    d = preindl2020().ideal()
    motor = replace(d.motor, R=R, L_q=d.motor.L_d)
    return _switching(replace(d, motor=motor, Ts=T_sw), T_sw=T_sw, **inverter)


def test_closed_loop_matches_averaged_model_to_second_order_in_T_sw() -> None:
    r"""Sampled currents of the switching model equal the averaged model's to ``O(T_sw^2)``.

    Theory: over one carrier period the pole voltages are symmetric about the period's centre
    and average to the command, so for a linear plant ``dx/dt = A x + B v(t)`` the state at the
    period's end differs from the constant-average solution by
    ``int_0^T e^{A(T-s)} B (v(s) - vbar) ds = -A int (s - T/2) B (v - vbar) ds + O(|A|^2 T^2 V T)``,
    whose first-order term vanishes by the symmetry: the ripple is zero at the regular-sampling
    instants to first order, and the error left per period is ``O(|A|^2 T^3 V_dc)``. The
    closed loop sums it over ``O(1/(|A| T))`` periods: ``O(T^2)``, the product terms of the
    torque (quadratic in the ripple) are ``O(T^2)`` too. Halving ``T_sw`` (and ``Ts``, double
    update) must divide the largest difference of the sampled ``i_dq`` by about 4 (a 2 would
    mean an ``O(T)`` error, e.g. sampling off the pulse centres).
    """
    base = preindl2020().ideal()
    base = replace(base, control=replace(base.control, V_hf=0.0))
    profile = get_profile("preindl2020-speed")
    errors = []
    for f in (1, 2):
        inv = replace(base.inverter, T_sw=base.inverter.T_sw / f)
        averaged = replace(base, Ts=base.Ts / f, inverter=inv)
        ra = simulate(averaged, profile, duration=0.05)
        rs = simulate(_switching(averaged, update="double"), profile, duration=0.05)
        errors.append(float(np.abs(ra.i_dq - rs.i_dq).max()))
        assert np.abs(rs.i_dq).max() > 10.0  # a transient at the current limit
    assert errors[0] < 1e-3  # A, against 15 A of current
    assert 3.5 < errors[0] / errors[1] < 4.5


@pytest.mark.parametrize("v", [40.0, 200.0])
def test_phase_current_ripple_matches_closed_form(v: float) -> None:
    r"""Peak-to-peak ripple of phase a against the closed form for an R-L-EMF load.

    At standstill with ``L_d = L_q = L`` phase a is an ``R``-``L`` load. For the command
    ``v_ab = (v, 0)`` the references are ``(v, -v/2, -v/2)``, the min-max zero sequence
    ``-v/4`` gives ``d_a = 1/2 + 3v/(4 V_dc)``, ``d_b = d_c = 1 - d_a``; within each half period
    phase a alone is on for ``D T_sw/2``, ``D = d_a - d_b = 3v/(2 V_dc)``, seeing
    ``V = 2 V_dc/3`` to the neutral, and a zero vector (0 V) the rest. A pulse train of period
    ``T_p = T_sw/2`` on ``R``-``L`` plus a constant EMF ``E``: rising
    ``i(t) = (V - E)/R + (i_min - (V - E)/R) e^{-t/tau}`` over ``t_on = D T_p``, falling
    ``i(t) = -E/R + (i_max + E/R) e^{-t/tau}`` over ``t_off = (1 - D) T_p``, ``tau = L/R``.
    The periodic solution gives, with ``a = e^{-t_on/tau}``, ``b = e^{-t_off/tau}``,

    ``Delta i_pp = i_max - i_min = (V/R) (1 - a)(1 - b) / (1 - a b)``,

    independent of ``E`` (the EMF moves the mean, not the ripple; here ``E = 0``). For
    ``T_p << tau`` it tends to ``V D (1 - D) T_p / L``.
    """
    R, T_sw = 4.0, 100e-6
    drive = _standstill_rl(R, T_sw)
    L, V_dc = drive.motor.L_d, drive.inverter.V_dc
    n = 400  # 15 time constants: the start-up transient is gone
    still = (np.zeros(1), np.zeros(1))
    res = switching_response(
        drive, np.tile([v, 0.0], (n, 1)), i_dq0=(v / R, 0.0), speed=still, trace_rows=20000
    )
    tr = res.trace[res.trace[:, 0] > (n - 20) * T_sw]
    measured = tr[:, 1].max() - tr[:, 1].min()
    D = 1.5 * v / V_dc
    tau = L / R
    a, b = math.exp(-D * 0.5 * T_sw / tau), math.exp(-(1.0 - D) * 0.5 * T_sw / tau)
    expected = (2.0 * V_dc / 3.0) / R * (1.0 - a) * (1.0 - b) / (1.0 - a * b)
    assert measured == pytest.approx(expected, rel=0.02)
    assert res.duty[0] == pytest.approx([0.5 + 0.75 * v / V_dc, 0.5 - 0.75 * v / V_dc, 0.5 - 0.75 * v / V_dc])


def test_dead_time_error_per_period_is_minus_Ti_over_Tsw_Vdc_sign_i() -> None:
    """Each leg's pole voltage averaged over a carrier period, minus ``d_s V_dc``, is
    ``-(T_i/T_sw) V_dc sign(i_s)`` wherever the current keeps its sign through the period
    (outside the zero-crossing band); rotating currents, single update."""
    T_sw, T_i = 100e-6, 2e-6
    drive = _standstill_rl(0.4, T_sw, T_i=T_i)
    V_dc = drive.inverter.V_dc
    n, w = 2000, 2 * math.pi * 50.0
    t = np.arange(n) * T_sw
    v_ab = 60.0 * np.stack([np.cos(w * t), np.sin(w * t)], axis=1)
    res = switching_response(drive, v_ab, speed=(np.zeros(1), np.zeros(1)))
    i = res.plant.i_abc
    outside = (np.sign(i[:-1]) == np.sign(i[1:])) & (np.abs(i[:-1]) > 0.5)
    error = res.pole_mean - res.duty * V_dc
    expected = -(T_i / T_sw) * V_dc * np.sign(i[:-1])
    assert outside.mean() > 0.9
    assert np.abs(error - expected)[outside].max() < 1e-9 * V_dc
    assert np.abs(error[~outside]).max() <= (T_i / T_sw) * V_dc + 1e-9  # the band: between the two


def test_energy_balance_over_a_transient() -> None:
    """Dc-link energy in = copper loss + magnetic energy change + shaft work + conduction loss.

    An open-loop start from rest (voltage vector held, the rotor swings towards it) through the
    switching inverter with dead time and on-state drop. The zero-current clamp's energy (the
    magnetic energy its current reset removes, ``E_clamp``, about 2e-4 of the total here) is a
    term of its own; with it the balance closes to the integrator's accuracy (tolerance 1e-6
    of the energy drawn; without the term it misses by about 7e-4)."""
    d = preindl2020()
    drive = _switching(d, update="double", T_i=1e-6, V_on=1.5)
    n = 2000
    res = switching_response(drive, np.tile([20.0, 0.0], (n, 1)), theta0=1.0)
    pr = res.plant
    balance = res.E_dc - pr.E_cu - (pr.W_mag - pr.W_mag[0]) - pr.E_mech - res.E_on - res.E_clamp
    assert np.abs(pr.omega).max() > 10.0 and res.E_on[-1] > 0.01 * res.E_dc[-1]
    assert np.abs(balance).max() < 1e-6 * res.E_dc[-1]


def test_averaged_model_is_the_default_and_unchanged() -> None:
    """``model = "averaged"`` is the default; plant_response dispatches on the model."""
    d = preindl2020()
    assert d.inverter.model == "averaged"
    v = np.tile([30.0, 5.0], (50, 1))
    ra = plant_response(d, v)
    rs = plant_response(_switching(d, update="double"), v)
    assert not np.array_equal(ra.i_dq, rs.i_dq)
    assert np.abs(ra.i_dq - rs.i_dq).max() < 0.1


def test_bad_inverter_options_raise() -> None:
    with pytest.raises(ParameterError, match="model"):
        InverterParameters(V_dc=100.0, T_sw=1e-4, model="ideal")
    with pytest.raises(ParameterError, match="whole multiple"):
        _switching(preindl2020(), update="single")  # Ts = T_sw / 2


def test_experiment_plant_table_selects_the_switching_model() -> None:
    """``[plant.inverter] model = "switching"`` in an experiment file reaches the drive."""
    from mhe_drive.experiments.simulation import build_drive

    profile = get_profile("preindl2020-speed")
    plant = {"inverter": {"model": "switching", "update": "double", "T_i": 1e-6}}
    drive = build_drive("", profile, {}, plant, {})
    assert (drive.inverter.model, drive.inverter.update, drive.inverter.T_i) == ("switching", "double", 1e-6)
    assert build_drive("", profile, {}, {}, {}).inverter.model == "averaged"


def test_saturated_plant_converges_with_the_sub_step() -> None:
    """Saturated flux map: RK4 sub-steps of ``Ts/n_sub`` between events; n_sub = 2 and 8 agree
    (fourth order: the difference is far below the ripple), and both stay near the averaged model."""
    d = preindl2020_saturated().ideal()
    d = replace(d, control=replace(d.control, V_hf=0.0))
    profile = get_profile("preindl2020-speed")
    runs = [
        simulate(_switching(replace(d, n_sub=m), update="double"), profile, duration=0.02) for m in (2, 8)
    ]
    averaged = simulate(d, profile, duration=0.02)
    assert np.abs(runs[0].i_dq - runs[1].i_dq).max() < 1e-6
    assert np.abs(runs[1].i_dq - averaged.i_dq).max() < 1e-2


def test_valley_sampling_single_update_averages_like_peak_sampling() -> None:
    """Single update sampled at the valley: same duties, pulses centred on the peak instead;
    the sampled currents still match the averaged model (the symmetry argument holds there too)."""
    d = preindl2020().ideal()
    d = replace(d, Ts=d.inverter.T_sw, control=replace(d.control, V_hf=0.0))
    profile = get_profile("preindl2020-speed")
    averaged = simulate(d, profile, duration=0.02)
    for at in ("peak", "valley"):
        run = simulate(_switching(d, update="single", sample_at=at), profile, duration=0.02)
        assert np.abs(run.i_dq - averaged.i_dq).max() < 1e-4  # measured 1.5e-5 and 1.6e-5 A


class _Passive:
    """Runs alongside the Python sample loop and estimates nothing."""

    provides: frozenset[str] = frozenset()

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        return None

    def step(self, meas):  # type: ignore[no-untyped-def]
        from mhe_drive.estimators.base import Estimate

        return Estimate()


def test_python_sample_loop_equals_compiled_loop() -> None:
    """With an estimator the loop runs sample by sample from Python: same switching run, bit for bit."""
    d = _switching(preindl2020(), update="double", T_i=1e-6, V_on=1.0)
    profile = get_profile("preindl2020-speed")
    compiled = simulate(d, profile, duration=0.01, seed=1)
    stepped = simulate(d, profile, duration=0.01, seed=1, estimator=_Passive())
    assert np.array_equal(compiled.i_dq, stepped.i_dq)
    assert np.array_equal(compiled.v_ab_applied, stepped.v_ab_applied)
