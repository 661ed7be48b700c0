"""Modulators against their analytic behaviour (issue 5)."""

import numpy as np
import pytest

from spacempc.sim.actuators import (G0_M_PER_S2, PWM, PWPF, OnOffDeadband, Schmitt, SigmaDelta,
                                propellant_kg, pwpf_duty_cycle)
from spacempc.sim.result import Result


def _drive(act, commands, dt=0.01):
    act.reset()
    return np.vstack([act.apply(k * dt, u, dt) for k, u in enumerate(commands)])


def _runs(on):
    d = np.diff(np.concatenate(([0], on.astype(int), [0])))
    starts, stops = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return starts, stops


@pytest.mark.parametrize("r", [0.2, 0.35, 0.5, 0.8])
def test_pwpf_duty_cycle_matches_the_analytic_formula(r):
    gain, on, off, tau = 4.5, 0.45, 0.15, 0.2
    act = PWPF(u_max=50.0, gain=gain, tau_s=tau, on=on, off=off, substeps=20)
    prof = _drive(act, [[50.0 * r, 0.0]] * 4000)  # 40 s, slots of 0.5 ms
    duty = np.mean(prof[2000:, 0] > 0)  # after the transient
    assert duty == pytest.approx(pwpf_duty_cycle(r, gain, on, off), abs=0.01)
    assert np.all(prof[:, 1] == 0.0)


def test_pwpf_dead_zone_and_formula_limits():
    assert pwpf_duty_cycle(0.09, 4.5, 0.45, 0.15) == 0.0  # gain * r <= on
    act = PWPF(gain=4.5, on=0.45, off=0.15)
    assert np.all(_drive(act, [[4.0, -4.0]] * 500) == 0.0)
    with pytest.raises(ValueError, match="off"):
        PWPF(on=0.1, off=0.2)
    with pytest.raises(ValueError, match="tau_s"):
        PWPF(tau_s=0.0)


def test_schmitt_switching_levels():
    act = Schmitt(u_max=50.0, on_N=5.0, off_N=2.0)
    seq = [4.99, 5.0, 3.0, 2.0, 1.99, 4.0, 6.0]
    prof = _drive(act, [[a, -a] for a in seq])
    expected = [0, 1, 1, 1, 0, 0, 1]
    assert prof[:, 0].tolist() == [50.0 * e for e in expected]
    assert prof[:, 1].tolist() == [-50.0 * e for e in expected]
    with pytest.raises(ValueError, match="off_N"):
        Schmitt(on_N=2.0, off_N=3.0)


def test_schmitt_equal_levels_is_the_paper_deadband():
    rng = np.random.default_rng(0)
    cmds = rng.uniform(-10, 10, size=(300, 2))
    a = _drive(Schmitt(on_N=5.0, off_N=5.0), cmds)
    b = _drive(OnOffDeadband(deadband=5.0), cmds)
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("u", [0.0, 5.0, 12.5, 25.0, 37.5, 50.0, 80.0])
def test_pwm_duty_and_impulse_per_sample(u):
    dt, n = 0.01, 20
    act = PWM(u_max=50.0, substeps=n)
    prof = act.apply(0.0, [u, -u], dt)
    duty = min(u / 50.0, 1.0)
    assert act.duty([u, -u]).tolist() == pytest.approx([duty, duty])
    impulse = np.abs(prof).sum(axis=0) * dt / n
    assert impulse == pytest.approx([50.0 * dt * round(duty * n) / n] * 2)
    assert abs(impulse[0] - min(u, 50.0) * dt) <= 0.5 * 50.0 * dt / n + 1e-12


def test_pwm_min_duty_drops_small_pulses():
    act = PWM(substeps=10, min_duty=0.2)
    assert np.all(act.apply(0.0, [9.0, -9.0], 0.01) == 0.0)
    assert np.count_nonzero(act.apply(0.01, [10.0, 0.0], 0.01)[:, 0]) == 2


@pytest.mark.parametrize("make", [
    lambda **k: OnOffDeadband(deadband=5.0, **k),
    lambda **k: Schmitt(on_N=5.0, off_N=2.5, **k),
    lambda **k: PWPF(tau_s=0.05, **k),
    lambda **k: PWM(substeps=5, **k),
    lambda **k: SigmaDelta(substeps=2, **k),
])
def test_minimum_on_and_off_time_are_respected(make):
    dt = 0.01
    rng = np.random.default_rng(1)
    cmds = np.column_stack([rng.uniform(-5, 30, 3000), rng.uniform(-30, 5, 3000)])
    act = make(min_on_s=0.07, min_off_s=0.05)
    prof = _drive(act, cmds, dt)
    h = dt / act.substeps
    for i in range(2):
        starts, stops = _runs(prof[:, i] != 0)
        assert starts.size > 3
        complete = stops < prof.shape[0]
        on = (stops - starts)[complete] * h
        assert np.all(on >= 0.07 - 1e-9)
        gaps = (starts[1:] - stops[:-1]) * h
        assert np.all(gaps >= 0.05 - 1e-9)
    free = _drive(make(), cmds, dt)
    assert np.any(free != prof)  # the constraint did something


def test_timing_state_is_cleared_by_reset():
    act = OnOffDeadband(min_on_s=0.05)
    act.apply(0.0, [10.0, 0.0], 0.01)
    assert act.apply(0.01, [0.0, 0.0], 0.01)[0, 0] == 50.0  # latched on
    act.reset()
    assert act.apply(0.0, [0.0, 0.0], 0.01)[0, 0] == 0.0


def test_bad_timing_arguments_are_named():
    for kw, name in (({"min_on_s": -1.0}, "min_on_s"), ({"min_off_s": float("nan")}, "min_off_s"),
                     ({"isp_s": 0.0}, "isp_s")):
        with pytest.raises(ValueError, match=name):
            OnOffDeadband(**kw)
    with pytest.raises(ValueError, match="substeps"):
        PWM(substeps=0)


def test_propellant_from_impulse_and_isp():
    assert G0_M_PER_S2 == 9.80665
    assert propellant_kg(1000.0, 220.0) == pytest.approx(1000.0 / (220.0 * 9.80665))
    assert OnOffDeadband(isp_s=70.0).propellant_kg(686.4655) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="isp_s"):
        propellant_kg(1.0, -3.0)
    with pytest.raises(ValueError, match="impulse_Ns"):
        propellant_kg(-1.0, 200.0)
    with pytest.raises(ValueError, match="isp_s"):
        OnOffDeadband().propellant_kg(1.0)


def test_propellant_metric_of_a_result():
    n, dt = 10, 0.1
    prof = np.tile([50.0, 0.0], (n, 1))
    r = Result(t=dt * np.arange(n), x=np.zeros((n, 2)), u_mpc=prof, u=prof, u_profile=prof,
               residual=np.zeros(n), iterations=np.zeros(n, int), update_time_s=np.zeros(n),
               state_names=None, input_names=None, state_units=None, input_units=None, dt=dt,
               meta={"isp_s": 200.0})
    m = r.metrics(passive_index=0, target_m=1.0)
    assert m["impulse_Ns"] == pytest.approx(50.0)
    assert m["propellant_kg"] == pytest.approx(50.0 / (200.0 * 9.80665))


@pytest.mark.parametrize("substeps", [1, 4])
def test_sigma_delta_impulse_tracks_the_command_within_one_pulse(substeps):
    """The running delivered impulse stays within one slot's pulse of the commanded impulse, for
    any command (including commands far below every other modulator's dead zone and above u_max)."""
    dt, u_max = 0.01, 50.0
    rng = np.random.default_rng(7)
    cmds = np.column_stack([rng.uniform(0.0, 3.0, 3000), rng.uniform(-80.0, 10.0, 3000)])
    act = SigmaDelta(u_max=u_max, substeps=substeps, directions=(+1, -1))
    prof = _drive(act, cmds, dt)
    h = dt / substeps
    pulse = u_max * h
    assert set(np.unique(prof[:, 0])) <= {0.0, 50.0} and set(np.unique(prof[:, 1])) <= {0.0, -50.0}
    demand = np.column_stack([np.clip(cmds[:, 0], 0, u_max), np.clip(-cmds[:, 1], 0, u_max)])
    owed = np.cumsum(np.repeat(demand, substeps, axis=0) * h, axis=0)
    given = np.cumsum(np.abs(prof) * h, axis=0)
    assert np.max(np.abs(owed - given)) <= pulse * (1 + 1e-12)
    assert np.count_nonzero(prof[:, 0]) > 0  # 0-3 N commands fire (a 5 N deadband would not)
    assert np.all(OnOffDeadband(deadband=5.0).apply(0.0, [3.0, 0.0], dt) == 0.0)


def test_sigma_delta_small_constant_command_and_reset():
    act = SigmaDelta(u_max=50.0, threshold=1.0)
    prof = _drive(act, [[1.0, 0.0]] * 500)
    on = np.flatnonzero(prof[:, 0])
    assert on.size == 10 and np.all(np.diff(on) == 50)  # one sample in 50: 1 N on average
    assert on[0] == 49  # threshold 1: fires only once a whole pulse is owed
    half = SigmaDelta(u_max=50.0)
    assert np.flatnonzero(_drive(half, [[1.0, 0.0]] * 100)[:, 0])[0] == 24  # threshold 0.5: rounds
    act.reset()
    assert np.all(act.apply(0.0, [0.0, 0.0], 0.01) == 0.0)


def test_sigma_delta_bad_threshold_is_named():
    for bad in (0.0, 1.5, float("nan")):
        with pytest.raises(ValueError, match="threshold"):
            SigmaDelta(threshold=bad)


def test_sigma_delta_books_the_pulses_that_min_on_time_lengthens():
    """With a minimum on-time of 3 samples each pulse delivers three times what the command
    asked; the accumulator pays it back, so the running impulse still tracks the command."""
    dt, u_max = 0.01, 50.0
    rng = np.random.default_rng(3)
    cmds = np.column_stack([rng.uniform(0.0, 6.0, 4000), np.zeros(4000)])
    act = SigmaDelta(u_max=u_max, min_on_s=0.03, min_off_s=0.01)
    prof = _drive(act, cmds, dt)
    err = np.cumsum(cmds[:, 0] * dt) - np.cumsum(prof[:, 0] * dt)
    assert np.max(np.abs(err)) <= u_max * 0.03 + u_max * dt + 1e-9
    starts, stops = _runs(prof[:, 0] != 0)
    assert np.all((stops - starts)[stops < prof.shape[0]] >= 3)
    assert abs(err[-1]) < u_max * 0.04  # no drift over 40 s (3.0 N average, 120 N s delivered)
