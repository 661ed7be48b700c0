"""Fault injection: each fault changes the plant (or the measurement) exactly as stated."""

from __future__ import annotations

import numpy as np
import pytest

from spacempc.sim import faults as fl
from spacempc import scenario as sc
from spacempc.sim.plant import RK4Plant


def _profile(seg=4, nu=2, start=1.0):
    return np.arange(start, start + seg * nu).reshape(seg, nu).astype(float)


# ----------------------------------------------------------------------------------------------
# Stuck thruster
# ----------------------------------------------------------------------------------------------


def test_stuck_off_gives_zero_force_from_t(rigid_problem):
    plant = fl.FaultyPlant(rigid_problem, [fl.StuckThruster(0, "off", t_from_s=1.0)])
    prof = _profile()
    np.testing.assert_array_equal(plant.transform_input(0.5, prof, 0.01), prof)  # before: untouched
    after = plant.transform_input(1.0, prof, 0.01)
    np.testing.assert_array_equal(after[:, 0], 0.0)
    np.testing.assert_array_equal(after[:, 1], prof[:, 1])  # the other thruster is untouched
    # segments of one sample straddling t_from: only those starting at or after it
    mid = plant.transform_input(0.99, prof, 0.02)  # segments start 0.99, 0.995, 1.0, 1.005
    np.testing.assert_array_equal(mid[:2], prof[:2])
    np.testing.assert_array_equal(mid[2:, 0], 0.0)


def test_stuck_off_step_equals_plant_without_that_force(rigid_problem):
    faulty = fl.FaultyPlant(rigid_problem, [fl.StuckThruster(0, "off", t_from_s=0.0)])
    clean = RK4Plant(rigid_problem)
    x = np.array([1.0, 0.5])
    prof = np.array([[50.0, -20.0]])
    np.testing.assert_array_equal(faulty.step(2.0, x, prof, 0.01), clean.step(2.0, x, [[0.0, -20.0]], 0.01))


def test_stuck_on_applies_the_constant_force(rigid_problem):
    plant = fl.FaultyPlant(rigid_problem, [fl.StuckThruster(1, "on", t_from_s=3.0, on_force_N=-50.0)])
    prof = np.zeros((2, 2))
    np.testing.assert_array_equal(plant.transform_input(2.0, prof, 0.01), prof)
    np.testing.assert_array_equal(plant.transform_input(3.0, prof, 0.01), [[0.0, -50.0], [0.0, -50.0]])


def test_stuck_off_from_the_scenario_keeps_the_body_from_moving():
    # thruster 1 (the only one pushing +x) stuck off from t = 0: the stack can never move forward
    b = sc.build(sc.load("direct", ["faults.stuck=off", "faults.stuck_index=0", "simulation.duration_s=1"]))
    assert isinstance(b.plant, fl.FaultyPlant)
    r = b.simulate()
    assert np.all(r.x[:, 0] <= 0.0) and r.x_final[0] <= 0.0
    assert np.any(r.u[:, 0] > 0)  # the actuator still fires (recorded command), the plant ignores it


def test_stuck_on_from_the_scenario_uses_the_thrusters_direction():
    s = sc.load("direct", ["faults.stuck=on", "faults.stuck_index=1", "faults.stuck_from_s=2.5"])
    (stuck,) = sc.build_faults(s)
    assert stuck.index == 1 and stuck.on_force_N == -50.0 and stuck.t_from_s == 2.5


# ----------------------------------------------------------------------------------------------
# Thrust magnitude error
# ----------------------------------------------------------------------------------------------


def test_thrust_error_scales_the_force(rigid_problem):
    plant = fl.FaultyPlant(rigid_problem, [fl.ThrustError([0.9, 0.5])])
    prof = _profile()
    np.testing.assert_array_equal(plant.transform_input(0.0, prof, 0.01), prof * [0.9, 0.5])
    clean = RK4Plant(rigid_problem)
    x = np.array([0.0, 0.0])
    np.testing.assert_allclose(plant.step(0.0, x, [[50.0, 0.0]], 0.01), clean.step(0.0, x, [[45.0, 0.0]], 0.01),
                               rtol=0, atol=1e-15)


# ----------------------------------------------------------------------------------------------
# Delays
# ----------------------------------------------------------------------------------------------


def test_actuation_delay_shifts_by_k_samples(rigid_problem):
    plant = fl.FaultyPlant(rigid_problem, [fl.ActuationDelay(2)])
    profiles = [np.full((1, 2), float(k + 1)) for k in range(5)]
    out = [plant.transform_input(0.01 * k, p, 0.01) for k, p in enumerate(profiles)]
    np.testing.assert_array_equal(out[0], 0.0)
    np.testing.assert_array_equal(out[1], 0.0)
    for k in range(2, 5):
        np.testing.assert_array_equal(out[k], profiles[k - 2])
    plant.reset()
    np.testing.assert_array_equal(plant.transform_input(0.0, profiles[4], 0.01), 0.0)


def test_measurement_delay_shifts_by_k_samples(rigid_problem):
    plant = fl.FaultyPlant(rigid_problem, [fl.MeasurementDelay(3)])
    xs = [np.array([float(k), -float(k)]) for k in range(7)]
    seen = [plant.measure(0.01 * k, x) for k, x in enumerate(xs)]
    for k in range(7):
        np.testing.assert_array_equal(seen[k], xs[max(0, k - 3)])
    plant.reset()
    np.testing.assert_array_equal(plant.measure(0.0, xs[6]), xs[6])


def test_zero_delays_are_identities(rigid_problem):
    plant = fl.FaultyPlant(rigid_problem, [fl.ActuationDelay(0), fl.MeasurementDelay(0)])
    prof = _profile()
    np.testing.assert_array_equal(plant.transform_input(0.0, prof, 0.01), prof)
    np.testing.assert_array_equal(plant.measure(0.0, np.array([1.0, 2.0])), [1.0, 2.0])


# ----------------------------------------------------------------------------------------------
# Measurement noise
# ----------------------------------------------------------------------------------------------


def _noise_seq(problem, seed, n=200, std=(0.01, 0.0)):
    plant = fl.FaultyPlant(problem, [fl.MeasurementNoise(list(std), seed=seed)])
    x = np.array([3.0, 1.0])
    return np.array([plant.measure(0.01 * k, x) for k in range(n)]) - x, plant


def test_noise_is_seeded_and_reproducible(rigid_problem):
    a, plant = _noise_seq(rigid_problem, 7)
    b, _ = _noise_seq(rigid_problem, 7)
    np.testing.assert_array_equal(a, b)
    plant.reset()  # restarts the generator
    x = np.array([3.0, 1.0])
    np.testing.assert_array_equal(np.array([plant.measure(0.01 * k, x) for k in range(200)]) - x, a)
    c, _ = _noise_seq(rigid_problem, 8)
    assert not np.array_equal(a, c)
    np.testing.assert_array_equal(a[:, 1], 0.0)  # zero std: that state is exact
    assert 0.007 < a[:, 0].std() < 0.013


def test_noise_in_a_closed_loop_is_reproducible():
    over = ["faults.noise_std=[0.05, 0.0]", "faults.noise_seed=3", "simulation.duration_s=0.5"]
    r1 = sc.run_scenario("direct", over)
    r2 = sc.run_scenario("direct", over)  # simulate() resets the generator: same run
    np.testing.assert_array_equal(r1.u_mpc, r2.u_mpc)
    r3 = sc.run_scenario("direct", over[:1] + ["faults.noise_seed=4", over[2]])
    assert not np.array_equal(r1.u_mpc, r3.u_mpc)


# ----------------------------------------------------------------------------------------------
# Parameter mismatch
# ----------------------------------------------------------------------------------------------


def test_mismatch_changes_only_the_plants_parameters(rigid_problem):
    plant = fl.FaultyPlant(rigid_problem, [fl.ParameterMismatch(scale={"m": 1.1})])
    names = rigid_problem.ocp.param_names
    i = names.index("m")
    assert plant.p[i] == pytest.approx(99.0)
    mask = np.arange(plant.p.size) != i
    np.testing.assert_array_equal(plant.p[mask], plant.p_model[mask])
    np.testing.assert_array_equal(plant.p_model, rigid_problem.params())  # the model is untouched


def test_mismatch_absolute_values_and_chain_links(chain_problem):
    plant = fl.FaultyPlant(chain_problem, [fl.ParameterMismatch(values={"m2": 440.0}, scale={"k1": 0.8})])
    names = chain_problem.ocp.param_names
    p0 = chain_problem.params()
    changed = {names[j] for j in np.flatnonzero(plant.p != p0)}
    assert changed == {"m2", "k1"}
    assert plant.p[names.index("m2")] == 440.0 and plant.p[names.index("k1")] == pytest.approx(0.8 * p0[names.index("k1")])


def test_mismatch_from_the_scenario_keeps_the_controllers_model():
    b = sc.build(sc.load("cooperative", ["faults.mass_scale=[1.1, 1.0, 0.9]",
                                         "faults.stiffness_scale=[1.2, 1.0]", "faults.damping_scale=[1.0, 0.8]"]))
    names = b.plant.problem.ocp.param_names
    got = dict(zip(names, b.plant.p))
    assert got["m1"] == pytest.approx(99.0) and got["m2"] == 400.0 and got["m3"] == pytest.approx(81.0)
    assert got["k1"] == pytest.approx(12.0) and got["k2"] == 10.0
    assert got["c1"] == 1000.0 and got["c2"] == pytest.approx(800.0)
    ctrl_p = dict(zip(names, b.controller.p))
    assert (ctrl_p["m1"], ctrl_p["m2"], ctrl_p["k1"], ctrl_p["c2"]) == (90.0, 400.0, 10.0, 1000.0)


def test_mismatch_unknown_parameter(rigid_problem):
    with pytest.raises(KeyError, match="'mass'"):
        fl.FaultyPlant(rigid_problem, [fl.ParameterMismatch(scale={"mass": 1.1})])


# ----------------------------------------------------------------------------------------------
# Scenario wiring
# ----------------------------------------------------------------------------------------------


def test_no_faults_means_a_plain_plant():
    b = sc.build(sc.load("direct"))
    assert type(b.plant) is RK4Plant and sc.build_faults(b.scenario) == []
    assert not b.scenario.faults.active


def test_faults_order_from_the_scenario():
    s = sc.load("direct", ["faults.actuation_delay_samples=2", "faults.thrust_scale=[0.9, 1]", "faults.stuck=off",
                           "faults.measurement_delay_samples=1", "faults.noise_std=[0.01, 0]",
                           "faults.mass_scale=[1.05]"])
    kinds = [type(f).__name__ for f in sc.build_faults(s)]
    assert kinds == ["ActuationDelay", "ThrustError", "StuckThruster", "MeasurementDelay", "MeasurementNoise",
                     "ParameterMismatch"]
    assert s.faults.active
    assert sc.loads(s.to_toml()) == s
