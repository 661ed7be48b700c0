"""Tests of spacempc.sim.simulate with fake controllers and plants (no dependency on the solver),
plus one closed loop with the real rigid model and C/GMRES."""

from types import SimpleNamespace

import numba
import numpy as np
import pytest

from spacempc.sim.actuators import Actuator, Ideal, OnOffDeadband
from spacempc.sim.plant import RK4Plant
from spacempc.sim.simulate import simulate


@numba.njit
def _double_integrator(t, x, u, p, out):
    out[0] = x[1]
    out[1] = (u[0] + u[1]) / p[0]


class FakeProblem:
    nx, nu = 2, 2
    f = staticmethod(_double_integrator)
    state_names = ["x1", "x2"]
    input_names = ["u1", "u2"]
    state_units = ["m", "m/s"]
    input_units = ["N", "N"]

    def params(self, **overrides):
        p = np.array([90.0])
        for k, v in overrides.items():
            if k != "m":
                raise KeyError(k)
            p[0] = v
        return p


class PDController:
    """u = split(-kp (x1 - target) - kd x2) into the + and - thruster; records its calls."""

    nx, nu = 2, 2

    def __init__(self, dt=0.01, target=1.0, kp=100.0, kd=300.0, with_stats=True):
        self.dt, self.target, self.kp, self.kd = dt, target, kp, kd
        self.calls = []
        self.inits = []
        if with_stats:
            self.stats = SimpleNamespace(residual=float("nan"), iterations=0, update_time_s=0.0, status="ok")

    def init(self, t, x):
        self.inits.append((t, np.array(x)))

    def update(self, t, x):
        self.calls.append((t, np.array(x)))
        v = -self.kp * (x[0] - self.target) - self.kd * x[1]
        if hasattr(self, "stats"):
            self.stats.residual = abs(v) * 1e-3
            self.stats.iterations = len(self.calls) % 4
            self.stats.update_time_s = 1e-5
        return np.array([max(v, 0.0), min(v, 0.0)])


def test_recording_semantics():
    ctrl = PDController(dt=0.01)
    plant = RK4Plant(FakeProblem())
    r = simulate(ctrl, plant, Ideal(), x0=[0.0, 0.0], duration_s=0.5, t0=2.0, x_target=[1.0, 0.0])
    n = 50
    assert r.n == n and r.dt == 0.01
    np.testing.assert_allclose(r.t, 2.0 + 0.01 * np.arange(n))
    assert len(ctrl.inits) == 1 and ctrl.inits[0][0] == 2.0
    np.testing.assert_array_equal(ctrl.inits[0][1], [0.0, 0.0])
    # update(t_k, x_k) with the state at the start of each sample
    assert [c[0] for c in ctrl.calls] == list(r.t)
    np.testing.assert_array_equal(np.array([c[1] for c in ctrl.calls]), r.x)
    # x[k+1] = plant.step(x[k], profile[k]); x_final follows the last sample
    for k in range(n):
        nxt = plant.step(r.t[k], r.x[k], r.u_profile[k:k + 1], r.dt)
        np.testing.assert_array_equal(nxt, r.x[k + 1] if k + 1 < n else r.x_final)
    np.testing.assert_array_equal(r.u, r.u_mpc)  # Ideal actuator
    np.testing.assert_allclose(r.residual, np.abs(r.u_mpc.sum(axis=1)) * 1e-3)
    np.testing.assert_array_equal(r.iterations, np.arange(1, n + 1) % 4)
    np.testing.assert_array_equal(r.update_time_s, 1e-5)
    assert r.state_units == ["m", "m/s"] and r.input_units == ["N", "N"]
    assert r.meta["x_target"] == [1.0, 0.0] and r.meta["completed"] is True
    assert r.meta["solver_status_counts"] == {"ok": n}
    assert r.t_final == pytest.approx(2.5)


def test_number_of_samples_is_rounded():
    r = simulate(PDController(dt=0.01), RK4Plant(FakeProblem()), Ideal(), [0.0, 0.0], 0.0149)
    assert r.n == 1
    r = simulate(PDController(dt=0.01), RK4Plant(FakeProblem()), Ideal(), [0.0, 0.0], 0.3)
    assert r.n == 30  # 0.3 / 0.01 = 29.999999999999996


def test_on_off_closed_loop_and_metrics():
    ctrl = PDController(dt=0.01, target=1.0)
    r = simulate(ctrl, RK4Plant(FakeProblem(), params={"m": 10.0}), OnOffDeadband(u_max=20.0, deadband=5.0),
                 [0.0, 0.0], 20.0, x_target=[1.0, 0.0])
    assert set(np.unique(r.u_profile[:, 0])) <= {0.0, 20.0}
    assert set(np.unique(r.u_profile[:, 1])) <= {0.0, -20.0}
    m = r.metrics()
    assert m["final_error_m"] < 0.1
    assert m["firings"] >= 2
    assert m["impulse_Ns"] == pytest.approx(np.abs(r.u_profile).sum() * 0.01)
    assert r.meta["deadband_N"] == [5.0, 5.0]


def test_controller_without_stats_and_substeps():
    class TwoSlot(Actuator):
        substeps = 2

        def _apply(self, t, u, dt):
            return np.vstack([u, np.zeros_like(u)])

    ctrl = PDController(with_stats=False)
    r = simulate(ctrl, RK4Plant(FakeProblem()), TwoSlot(), [0.0, 0.0], 0.1)
    assert r.u_profile.shape == (20, 2) and r.substeps == 2
    np.testing.assert_allclose(r.u, r.u_mpc / 2)
    assert np.all(np.isnan(r.residual)) and np.all(r.iterations == -1)
    assert np.all(r.update_time_s >= 0)  # measured here
    assert "solver_status_counts" not in r.meta


def test_non_finite_controller_output_stops():
    class Diverging(PDController):
        def update(self, t, x):
            u = super().update(t, x)
            return u * np.nan if len(self.calls) > 5 else u

    r = simulate(Diverging(), RK4Plant(FakeProblem()), Ideal(), [0.0, 0.0], 1.0)
    assert r.n == 5 and r.meta["completed"] is False and "non-finite" in r.meta["status"]
    assert np.all(np.isfinite(r.x_final))
    assert r.metrics()["completed"] is False
    with pytest.raises(FloatingPointError):
        simulate(Diverging(), RK4Plant(FakeProblem()), Ideal(), [0.0, 0.0], 1.0, stop_on_failure=False)


def test_measure_hook_feeds_the_controller():
    class Biased(RK4Plant):
        def measure(self, t, x):
            return x + np.array([0.5, 0.0])

    ctrl = PDController()
    r = simulate(ctrl, Biased(FakeProblem()), Ideal(), [0.0, 0.0], 0.05)
    np.testing.assert_allclose(ctrl.calls[0][1], [0.5, 0.0])
    np.testing.assert_allclose(r.x[0], [0.0, 0.0])  # the true state is recorded


@pytest.mark.parametrize(
    "kwargs, name",
    [({"x0": [0.0]}, "x0"), ({"x0": [np.nan, 0.0]}, "x0"), ({"duration_s": 0.0}, "duration_s"),
     ({"duration_s": 0.001}, "duration_s"), ({"t0": np.inf}, "t0"), ({"x_target": [1.0]}, "x_target")],
)
def test_bad_arguments(kwargs, name):
    args = dict(x0=[0.0, 0.0], duration_s=1.0)
    args.update(kwargs)
    with pytest.raises(ValueError, match=name):
        simulate(PDController(), RK4Plant(FakeProblem()), Ideal(), **args)


def test_real_rigid_model_closed_loop(tmp_path):
    from spacempc.codegen import compile_ocp
    from spacempc.horizon import Horizon
    from spacempc.models import rigid_body
    from spacempc.settings import SolverSettings
    from spacempc.solver import CGMRES

    problem = compile_ocp(rigid_body())
    ctrl = CGMRES(problem, Horizon(3.0, 1.0), SolverSettings(dt=0.01, N=50, kmax=5))
    plant = RK4Plant(rigid_body())  # an OCP is compiled by the plant itself
    r = simulate(ctrl, plant, OnOffDeadband(50.0, 5.0), [0.0, 0.0], 8.0, x_target=[25.0, 0.0],
                 meta={"scenario": "direct"})
    assert r.n == 800 and r.meta["completed"]
    assert r.state_names == ["x1", "x2"] and r.state_units == ["m", "m/s"]
    assert np.all(np.isfinite(r.residual))
    m = r.metrics()
    # after 8 s the body is moving toward 25 m and has been accelerated by u1 = 50 N
    assert 5.0 < r.x_final[0] < 25.0 and r.x_final[1] > 0
    assert m["firings_per_thruster"][0] >= 1
    assert set(np.unique(r.u_profile[:, 0])) <= {0.0, 50.0}
    out = r.save(tmp_path / "direct", figures=True)
    assert (out / "actuator.png").exists() and (out / "metrics.json").exists()
