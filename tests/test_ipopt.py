"""The exact NMPC baseline (CasADi + IPOPT) solves the same discretised OCP as C/GMRES:
converged solutions agree with converged C/GMRES, with the Riccati solution on an LQ problem,
and it runs as a controller in the closed-loop simulator."""

import math

import casadi  # noqa: F401 - a dependency: fail loudly if it is missing

import numpy as np
import pytest
import sympy as sp

import spacempc as smp
from spacempc.sim.actuators import OnOffDeadband
from spacempc.sim.plant import RK4Plant
from spacempc.sim.simulate import simulate
from spacempc.solver.init import zero_horizon_newton
from spacempc.solver.ipopt import IpoptNMPC, sympy_to_casadi


N = 50


def _close(a, b, rel=1e-4):
    """Per column: |a - b| <= rel * max(1, max |b|) (inputs in N, dummies, multipliers)."""
    scale = np.maximum(1.0, np.abs(b).max(axis=0))
    return np.abs(a - b).max(axis=0) / scale


# States where both solvers converge to the same KKT point; "sat" ones have a thruster at full
# thrust (within 1e-2 N of 50 N) over part of the horizon, "free" ones stay below 49 N. (From
# farther away, e.g. the rigid body at 15 m, undamped Newton-GMRES can converge to another KKT
# point with positive dummies at some stages, a maximum in v; IPOPT finds the minimum.)
RIGID_STATES = {
    "sat_push": [20.0, 0.0],
    "sat_brake": [30.0, 0.0],
    "free_moving": [18.0, 1.0],
    "free_near": [25.0, -0.5],
}
CHAIN_STATES = {
    "sat_push": [21.5, 0.0, 20.0, 0.0, 18.5, 0.0],
    "sat_brake": [26.5, 0.3, 25.0, 0.3, 23.5, 0.3],
    "free_moving": [24.0, 0.1, 22.5, 0.1, 21.0, 0.1],
    "free_stretched": [28.0, 0.0, 25.0, 0.0, 22.0, 0.0],
}


@pytest.fixture(scope="module")
def rigid_pair(rigid_problem):
    H = smp.Horizon(3.0)
    return IpoptNMPC(rigid_problem, H, smp.SolverSettings(N=N)), smp.CGMRES(rigid_problem, H, smp.SolverSettings(N=N))


@pytest.fixture(scope="module")
def chain_pair(chain_problem):
    H = smp.Horizon(3.0)
    return IpoptNMPC(chain_problem, H, smp.SolverSettings(N=N)), smp.CGMRES(chain_problem, H, smp.SolverSettings(N=N))


def _compare(pair, x, kind):
    ip, cg = pair
    x = np.array(x, dtype=float)
    ip.init(0.0, x)
    u = ip.update(0.0, x)
    assert ip.stats.status == "ok"
    assert ip.stats.residual < 1e-6
    cg.init(0.0, x)
    assert cg.solve(0.0, x, tol=1e-10) < 1e-8
    # first input and the whole sequence (u, v, mu) agree
    np.testing.assert_allclose(u, cg.stages[0, : ip.nu], rtol=1e-4, atol=1e-4)
    assert _close(ip.stages, cg.stages).max() < 1e-6
    lo, hi = ip.input_lower, ip.input_upper
    uu = ip.stages[:, : ip.nu]
    assert np.all(uu > lo) and np.all(uu < hi)  # dummy form: strictly inside the boxes
    if kind.startswith("sat"):  # a thruster at full thrust (the box edge away from 0)
        assert np.abs(uu).max() > 49.99
    else:
        assert np.abs(uu).max() < 49.0
    # the minimum: dummies negative (the +g1 v term), multipliers positive
    assert np.all(ip.stages[:, ip.nu : ip.nu + ip.nv] < 0)
    assert np.all(ip.stages[:, ip.nu + ip.nv :] > 0)
    # costates from IPOPT's dynamics multipliers = the discrete costate recursion
    lmd = ip.predicted_costates(0.0, x)[1:]
    np.testing.assert_allclose(ip.multiplier_costates, lmd, rtol=1e-6, atol=1e-6 * np.abs(lmd).max())


@pytest.mark.parametrize("kind", sorted(RIGID_STATES))
def test_rigid_agrees_with_converged_cgmres(rigid_pair, kind):
    _compare(rigid_pair, RIGID_STATES[kind], kind)


@pytest.mark.parametrize("kind", sorted(CHAIN_STATES))
def test_chain_agrees_with_converged_cgmres(chain_pair, kind):
    _compare(chain_pair, CHAIN_STATES[kind], kind)


def test_time_varying_horizon_agrees_with_cgmres(rigid_problem):
    """Growing horizon at t = 0.7 s: same T(t), t_i in the costs; C/GMRES solved from IPOPT's
    solution perturbed by 1 %."""
    H = smp.Horizon(3.0, 1.0)
    t, x = 0.7, np.array([2.0, 0.8])
    ip = IpoptNMPC(rigid_problem, H, smp.SolverSettings(N=30))
    ip.init(t, x)
    ip.update(t, x)
    assert ip.stats.residual < 1e-6
    cg = smp.CGMRES(rigid_problem, H, smp.SolverSettings(N=30))
    cg.init(t, x, solve=False)
    cg.U[:] = ip.U * (1.0 + 0.01 * np.cos(np.arange(ip.U.size)))
    assert cg.solve(t, x, tol=1e-10) < 1e-8
    assert _close(ip.stages, cg.stages).max() < 1e-6


def test_zero_horizon_equals_cgmres_initialisation(rigid_problem, chain_problem):
    """T(0) = 0 with a growing horizon: the zero-horizon problem, copied to all stages."""
    for prob, x in [(rigid_problem, [0.0, 0.0]), (chain_problem, [1.5, 0.0, 0.0, 0.0, -1.5, 0.0])]:
        x = np.array(x)
        ip = IpoptNMPC(prob, smp.Horizon(3.0, 1.0), smp.SolverSettings(N=10))
        ip.init(0.0, x)
        u = ip.update(0.0, x)
        z, _, _ = zero_horizon_newton(prob, 0.0, x, prob.p_default)
        np.testing.assert_allclose(ip.stages, np.tile(z, (10, 1)), rtol=1e-7, atol=1e-8)
        np.testing.assert_allclose(u, z[: ip.nu], rtol=1e-7, atol=1e-8)
        assert ip.stats.residual < 1e-8 and ip.stats.status == "ok"
        # a tiny positive horizon is continuous with it
        u1 = ip.update(1e-6, x)
        np.testing.assert_allclose(u1, u, rtol=1e-4, atol=1e-4)


def test_user_equality_constraint_and_time_dependence_agree_with_cgmres():
    """A state-dependent user equality (its own multiplier), a box, and t in the cost."""
    ocp = smp.OCP("eq_demo")
    x1, x2 = ocp.states("x1 x2", units="m m/s")
    u1, u2 = ocp.inputs("u1 u2", units="N N")
    k = ocp.param("k", 0.3)
    ocp.dynamics = [x2, u1 + u2 - k * sp.sin(x1)]
    v1 = ocp.bound_input(u1, -1.0, 1.0)
    ocp.stage_cost = ((x1 - sp.cos(ocp.t)) ** 2 + x2**2 + u1**2 + 2 * u2**2 + 0.1 * v1**2) / 2 - 0.05 * v1
    ocp.terminal_cost = x1**2 + x2**2
    ocp.constraints = [u2 - 0.2 * x1 * u1]
    ocp.validate()
    prob = smp.compile_ocp(ocp)
    H, st = smp.Horizon(1.5), smp.SolverSettings(N=15)
    t, x = 0.4, np.array([2.5, 1.0])
    ip = IpoptNMPC(prob, H, st)
    ip.init(t, x)
    ip.update(t, x)
    assert ip.stats.residual < 1e-7 and ip.stats.status == "ok"
    assert np.abs(ip.stages[:, 0]).max() > 0.999  # the box is active
    # From its own zero-horizon start, undamped Newton-GMRES lands here on another KKT point
    # (one stage with a flipped dummy, a maximum in v); from 1 % off IPOPT's, it returns to it.
    cg = smp.CGMRES(prob, H, st)
    cg.init(t, x, solve=False)
    cg.U[:] = ip.U * (1.0 + 0.01 * np.cos(np.arange(ip.U.size)))
    assert cg.solve(t, x, tol=1e-11) < 1e-9
    assert _close(ip.stages, cg.stages).max() < 1e-6
    assert np.all(ip.stages[:, 2] > 0)  # -0.05 v selects positive dummies: the minimum


# ---------------------------------------------------------------------- LQ vs Riccati
from lq_problem import N_LQ, T_LQ, lq_ocp  # noqa: E402 - shared with test_lq_riccati
from lq_problem import riccati as _riccati  # noqa: E402


def riccati(x0):
    us, xs, P, _ = _riccati(x0)
    return us, xs, P


def test_lq_equals_riccati():
    ctrl = IpoptNMPC(lq_ocp(), smp.Horizon(T_LQ), smp.SolverSettings(N=N_LQ))
    x0 = np.array([1.0, -0.5])
    ctrl.init(0.0, x0)
    u = ctrl.update(0.0, x0)
    u_ric, x_ric, P = riccati(x0)
    np.testing.assert_allclose(ctrl.stages[:, 0], u_ric, atol=1e-9)
    np.testing.assert_allclose(u[0], u_ric[0], atol=1e-9)
    np.testing.assert_allclose(ctrl.predicted_states(0.0, x0), x_ric, atol=1e-9)
    # costates lmd_i = P_i x_i, read from IPOPT's dynamics multipliers (sign and 1/dtau scaling)
    lmd = np.array([P[i] @ x_ric[i] for i in range(1, N_LQ + 1)])
    np.testing.assert_allclose(ctrl.multiplier_costates, lmd, atol=1e-8)
    assert ctrl.stats.residual < 1e-9
    # a new state: one Newton step solves a QP exactly (warm start)
    x1 = np.array([-0.3, 0.7])
    ctrl.update(0.01, x1)
    np.testing.assert_allclose(ctrl.stages[:, 0], riccati(x1)[0], atol=1e-9)
    assert ctrl.stats.iterations <= 1


# ---------------------------------------------------------------------- closed loop
@pytest.mark.parametrize("which", ["rigid", "chain"])
def test_closed_loop_inputs_in_boxes_and_residual_small(which, rigid_problem, chain_problem):
    prob, x0, xf = {
        "rigid": (rigid_problem, [0.0, 0.0], [25.0, 0.0]),
        "chain": (chain_problem, [1.5, 0.0, 0.0, 0.0, -1.5, 0.0], [26.5, 0.0, 25.0, 0.0, 23.5, 0.0]),
    }[which]
    ctrl = IpoptNMPC(prob, smp.Horizon(3.0, 1.0), smp.SolverSettings(N=20, dt=0.01))
    res = simulate(ctrl, RK4Plant(prob), OnOffDeadband(u_max=50.0, deadband=5.0, directions=(+1, -1)), x0, 2.0,
                   x_target=xf)
    assert res.meta["completed"] and len(res.t) == 200
    assert res.meta["solver_status_counts"] == {"ok": 200}
    lo, hi = ctrl.input_lower, ctrl.input_upper
    assert np.all(res.u_mpc >= lo) and np.all(res.u_mpc <= hi)
    assert np.nanmax(res.residual) < 1e-6
    assert np.all(res.iterations >= 0) and res.iterations.max() < 20
    # the body moves toward the target
    assert res.x_final[0 if which == "rigid" else 2] > x0[0 if which == "rigid" else 2] + 0.1


def test_cgmres_tracks_exact_nmpc_in_closed_loop(rigid_problem):
    """On the same closed loop (ideal actuator), C/GMRES's output follows the exact solution."""
    dt, H, st = 0.01, smp.Horizon(3.0, 1.0), smp.SolverSettings(N=20, dt=0.01)
    ip = IpoptNMPC(rigid_problem, H, st)
    cg = smp.CGMRES(rigid_problem, H, st)
    plant = RK4Plant(rigid_problem)
    x = np.array([0.0, 0.0])
    ip.init(0.0, x)
    cg.init(0.0, x)
    worst = 0.0
    for k in range(150):
        t = k * dt
        u = cg.update(t, x)  # u_0 of U(t + dt)
        x = plant.step(t, x, u[None, :], dt)
        u_ex = ip.update(t + dt, x)  # exact solution at the next sample
        if k >= 10:
            worst = max(worst, np.abs(u - u_ex).max())
    assert worst < 1.0  # N, out of a 50 N range


# ---------------------------------------------------------------------- API details
def test_api_and_errors(rigid_problem):
    ctrl = IpoptNMPC(rigid_problem, smp.Horizon(3.0), smp.SolverSettings(N=10, dt=0.02), params={"m": 100.0})
    assert (ctrl.nx, ctrl.nu, ctrl.dt, ctrl.N) == (2, 2, 0.02, 10)
    assert ctrl.state_names == ["x1", "x2"] and ctrl.input_names == ["u1", "u2"]
    np.testing.assert_array_equal(ctrl.input_lower, [0.0, -50.0])
    np.testing.assert_array_equal(ctrl.input_upper, [50.0, 0.0])
    assert ctrl.p[rigid_problem.ocp.param_names.index("m")] == 100.0
    with pytest.raises(RuntimeError, match="init"):
        ctrl.update(0.0, [0.0, 0.0])
    with pytest.raises(ValueError, match="shape"):
        ctrl.init(0.0, [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="finite"):
        ctrl.init(0.0, [np.nan, 0.0])
    with pytest.raises(TypeError, match="Horizon"):
        IpoptNMPC(rigid_problem, 3.0)
    with pytest.raises(KeyError, match="nope"):
        IpoptNMPC(rigid_problem, smp.Horizon(3.0), params={"nope": 1.0})
    ctrl.init(0.0, [20.0, 0.0])
    u = ctrl.update(0.0, [20.0, 0.0])
    assert u.shape == (2,) and ctrl.stages.shape == (10, 6)
    assert ctrl.stats.update_time_s > 0 and ctrl.stats.iterations >= 0
    assert ctrl.ipopt_stats["success"]


def test_parameters_change_the_model(rigid_problem):
    """A heavier model needs more thrust for the same approach: the params reach the NLP."""
    x = np.array([24.0, 0.1])
    us = []
    for m in (90.0, 900.0):
        c = IpoptNMPC(rigid_problem, smp.Horizon(3.0), smp.SolverSettings(N=20), params={"m": m})
        c.init(0.0, x)
        us.append(c.update(0.0, x))
        assert c.stats.residual < 1e-6
    assert abs(us[1][0] - us[0][0]) > 1.0


def test_sympy_to_casadi_matches_sympy():
    a, b, c = sp.symbols("a b c", real=True)
    exprs = [
        a**2 * b + 3 * c - sp.Rational(1, 3),
        sp.sin(a) * sp.exp(-b) + sp.sqrt(c) + sp.log(c + 1) / a,
        sp.Abs(a - b) + sp.atan2(a, b) + sp.tanh(c) + a ** (-2) + c**sp.Rational(3, 2) + a**b,
        sp.Min(a, b, c) + sp.Max(a, 0) + sp.cos(sp.pi * c) + sp.E,
        sp.Piecewise((a, b > 0.5), (b**2, c < 0), (1.0, True)),
        sp.Integer(7),
    ]
    A_, B_, C_ = casadi.SX.sym("a"), casadi.SX.sym("b"), casadi.SX.sym("c")
    mapping = {a: A_, b: B_, c: C_}
    for e in exprs:
        f = casadi.Function("f", [A_, B_, C_], [casadi.SX(sympy_to_casadi(e, mapping))])
        for pt in [(0.7, 1.3, 0.4), (1.9, 0.2, 2.5)]:
            want = float(e.subs({a: pt[0], b: pt[1], c: pt[2]}).evalf())
            assert math.isclose(float(f(*pt)), want, rel_tol=1e-12, abs_tol=1e-12), e
    with pytest.raises(ValueError, match="symbol"):
        sympy_to_casadi(a + sp.Symbol("zz"), mapping)
    with pytest.raises(TypeError, match="unsupported"):
        sympy_to_casadi(sp.gamma(a), mapping)


def test_spurious_stationary_points_are_repaired_in_both_solvers():
    """At x = (15 m, 0) plain IPOPT stops at a KKT point of the dummy-input form where stages
    sit at a maximum in their dummy input; both controllers reflect such stages and re-solve,
    and then agree on the proper optimum."""
    ocp = smp.models.rigid_body()
    x = np.array([15.0, 0.0])
    H, st = smp.Horizon(3.0), smp.SolverSettings(N=50)
    ip = IpoptNMPC(ocp, H, st)
    ip.init(0.0, x)
    cg = smp.CGMRES(ocp, H, st)
    cg.init(0.0, x)
    assert not ip.dummy_maxima(0.0, x).any() and not cg.dummy_maxima(0.0, x).any()
    assert cg.residual(0.0, x) < 1e-8
    np.testing.assert_allclose(ip.stages[:, :2], cg.stages[:, :2], atol=1e-6)
    ip.repair_attempts = 0  # without the repair IPOPT keeps the spurious point here
    ip.init(0.0, x)
    assert ip.dummy_maxima(0.0, x).any()
