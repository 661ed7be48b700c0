"""Tests of spacempc.sim.plant.RK4Plant against analytic solutions, with fake compiled problems."""

import numpy as np
import numba
import pytest
from scipy.linalg import expm

from spacempc.sim.plant import RK4Plant, rk4_step


@numba.njit
def _double_integrator(t, x, u, p, out):
    out[0] = x[1]
    out[1] = (u[0] + u[1]) / p[0]


@numba.njit
def _spring_damper(t, x, u, p, out):
    # p = (m, k, c); m x'' = -k x - c x' + u
    out[0] = x[1]
    out[1] = (-p[1] * x[0] - p[2] * x[1] + u[0]) / p[0]


class FakeProblem:
    """Stands in for a CompiledProblem: f, nx, nu, params(**overrides)."""

    def __init__(self, f, names, defaults, nx, nu, units=None):
        self.f = f
        self.param_names = list(names)
        self.p_default = np.asarray(defaults, dtype=float)
        self.nx, self.nu = nx, nu
        self.state_names = [f"x{i + 1}" for i in range(nx)]
        self.input_names = [f"u{i + 1}" for i in range(nu)]
        if units:
            self.state_units = units

    def params(self, **overrides):
        p = self.p_default.copy()
        for k, v in overrides.items():
            if k not in self.param_names:
                raise KeyError(k)
            p[self.param_names.index(k)] = v
        return p


def rigid_problem():
    return FakeProblem(_double_integrator, ["m"], [90.0], 2, 2, units=["m", "m/s"])


def spring_problem():
    return FakeProblem(_spring_damper, ["m", "k", "c"], [2.0, 10.0, 1.0], 2, 1)


def test_double_integrator_constant_force_is_exact():
    plant = RK4Plant(rigid_problem())
    x0 = np.array([1.0, -0.5])
    T, F = 2.0, 50.0
    x = plant.step(0.0, x0, np.array([[F, -20.0]]), T)
    a = (F - 20.0) / 90.0
    np.testing.assert_allclose(x, [x0[0] + x0[1] * T + 0.5 * a * T**2, x0[1] + a * T], rtol=1e-14)
    assert plant.state_units == ["m", "m/s"]


def test_piecewise_profile_and_param_override():
    plant = RK4Plant(rigid_problem(), params={"m": 10.0})
    prof = np.array([[10.0, 0.0], [0.0, -10.0]])  # +1 m/s^2 then -1 m/s^2, 0.5 s each
    x = plant.step(0.0, np.zeros(2), prof, 1.0)
    np.testing.assert_allclose(x, [0.25, 0.0], atol=1e-14)
    # a 1-D profile is a single segment
    np.testing.assert_allclose(plant.step(0.0, np.zeros(2), np.array([10.0, 0.0]), 1.0), [0.5, 1.0])
    with pytest.raises(KeyError):
        RK4Plant(rigid_problem(), params={"mass": 1.0})


@pytest.mark.parametrize("substeps", [1, 4])
def test_spring_damper_matches_matrix_exponential(substeps):
    prob = spring_problem()
    plant = RK4Plant(prob, substeps=substeps)
    m, k, c = prob.p_default
    F = 3.0
    A = np.array([[0.0, 1.0], [-k / m, -c / m]])
    B = np.array([0.0, 1.0 / m])
    dt = 0.01
    x = np.array([1.0, 0.0])
    ex = x.copy()
    # exact discrete step with constant input: augmented matrix exponential
    M = np.zeros((3, 3))
    M[:2, :2] = A
    M[:2, 2] = B * F
    E = expm(M * dt)
    for i in range(500):
        x = plant.step(i * dt, x, np.array([[F]]), dt)
        ex = E[:2, :2] @ ex + E[:2, 2]
    err = np.max(np.abs(x - ex))
    assert err < (1e-8 if substeps == 1 else 1e-10)


def test_rk4_is_fourth_order():
    prob = spring_problem()
    m, k, c = prob.p_default
    A = np.array([[0.0, 1.0], [-k / m, -c / m]])
    x0 = np.array([1.0, 0.0])
    exact = expm(A * 1.0) @ x0
    errs = []
    for s in (5, 10):
        x = RK4Plant(prob, substeps=s).step(0.0, x0, np.zeros((1, 1)), 1.0)
        errs.append(np.max(np.abs(x - exact)))
    assert 12.0 < errs[0] / errs[1] < 20.0  # ~16 for a 4th-order method


def test_compiled_path_equals_python_path():
    """A compiled problem's RK4 (generated package) equals the Python reference loop."""
    from spacempc.codegen import compile_ocp
    from spacempc.models import flexible_chain

    prob = compile_ocp(flexible_chain())
    plant = RK4Plant(prob, params={"m2": 350.0}, substeps=3)
    assert plant._rk4 is not None
    prof = np.array([[50.0, 0.0], [0.0, -50.0], [20.0, -5.0]])
    x0 = np.array([1.6, 0.1, 0.0, 0.05, -1.4, 0.0])
    x = plant.step(0.1, x0, prof, 0.05)
    ref = rk4_step(prob.f, 0.1, x0, prof, 0.05 / 3, 3, plant.p)
    np.testing.assert_allclose(x, ref, rtol=1e-13, atol=1e-14)


def test_python_kernel_fallback():
    def f(t, x, u, p, out):
        out[0] = x[1]
        out[1] = u[0] / p[0]

    prob = FakeProblem(f, ["m"], [2.0], 2, 1)
    plant = RK4Plant(prob)
    assert plant._rk4 is None
    np.testing.assert_allclose(plant.step(0.0, np.zeros(2), [[4.0]], 1.0), [1.0, 2.0])


def test_transform_input_hook():
    class StuckOff(RK4Plant):
        def transform_input(self, t, profile, dt):
            out = profile.copy()
            out[:, 0] = 0.0  # thruster 1 failed off
            return out

    plant = StuckOff(rigid_problem())
    np.testing.assert_allclose(plant.step(0.0, np.zeros(2), [[50.0, -9.0]], 1.0), [-0.05, -0.1])


def test_bad_arguments():
    prob = rigid_problem()
    with pytest.raises(ValueError, match="substeps"):
        RK4Plant(prob, substeps=0)
    with pytest.raises(TypeError, match="problem"):
        RK4Plant(object())
    with pytest.raises(ValueError, match="params"):
        RK4Plant(prob, params=[1.0, 2.0])
    plant = RK4Plant(prob)
    with pytest.raises(ValueError, match="x"):
        plant.step(0.0, np.zeros(3), [[0.0, 0.0]], 0.01)
    with pytest.raises(ValueError, match="profile"):
        plant.step(0.0, np.zeros(2), [[0.0, 0.0, 0.0]], 0.01)
    with pytest.raises(ValueError, match="profile"):
        plant.step(0.0, np.zeros(2), [[np.nan, 0.0]], 0.01)
    with pytest.raises(ValueError, match="dt"):
        plant.step(0.0, np.zeros(2), [[0.0, 0.0]], -0.01)
