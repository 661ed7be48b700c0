"""General inequalities by a relaxed logarithmic barrier (``OCP.barrier``): the function, the
declaration and its errors, the generated derivatives against central differences on both
sides of the barrier's switch, converged C/GMRES equals IPOPT, and a closed loop that keeps a
speed limit which the unconstrained problem breaks."""

import math

import numpy as np
import pytest
import sympy as sp

import spacempc as smp
from spacempc.ocp import relaxed_log_barrier

V_MAX = 0.3  # [m/s]


def test_relaxed_log_barrier_is_c2_at_the_switch():
    z, d = sp.Symbol("z", real=True), sp.Rational(1, 10)
    B = relaxed_log_barrier(z, d)
    for k in range(3):
        Bk = sp.diff(B, z, k)
        lo, hi = float(Bk.subs(z, d - sp.Rational(1, 10**12))), float(Bk.subs(z, d + sp.Rational(1, 10**12)))
        assert lo == pytest.approx(hi, rel=1e-9, abs=1e-9)
    assert float(B.subs(z, 1)) == 0.0  # -ln z above the width
    assert float(B.subs(z, -5)) == pytest.approx(0.5 * 52**2 - 0.5 - math.log(0.1))  # finite below
    assert float(sp.diff(B, z).subs(z, -5)) < float(sp.diff(B, z).subs(z, 0))  # steeper when violated


def _di(method="barrier", weight=0.01, width=0.005):
    """A double integrator (m, m/s; N) driven to x1 = 1 m, with a speed limit x2 <= V_MAX."""
    ocp = smp.OCP(f"di_speed_{method}")
    x1, x2 = ocp.states("x1 x2", units="m m/s")
    (u,) = ocp.inputs("u", units="N")
    ocp.dynamics = [x2, u]
    ocp.stage_cost = (x1 - 1) ** 2 + 0.1 * x2**2 + 0.1 * u**2
    ocp.terminal_cost = (x1 - 1) ** 2 + x2**2
    if method == "barrier":
        w = ocp.param("w", weight)
        ocp.barrier(x2 <= V_MAX, weight=w, width=width, name="speed")
    elif method == "slack":
        ocp.inequality(x2 <= V_MAX, dummy_weight=0.01, name="speed")
    return ocp


def test_barrier_declaration_and_errors():
    ocp = _di()
    (b,) = ocp.barriers
    assert b.name == "speed" and b.g == ocp.x[1] - V_MAX
    assert ocp.nuc == 1 and ocp.ng == 0 and len(ocp.all_inequalities) == 1  # no dummy, no multiplier
    assert ocp.full_stage_cost().has(sp.Piecewise)
    assert "barriers=1" in repr(ocp)
    x1, x2 = ocp.x
    with pytest.raises(ValueError, match="barrier: weight must be finite and > 0"):
        ocp.barrier(x1 <= 2, weight=0.0)
    with pytest.raises(ValueError, match="barrier: width must be finite and > 0"):
        ocp.barrier(x1 <= 2, width=-1.0)
    with pytest.raises(ValueError, match="barrier: width may use parameters only"):
        ocp.barrier(x1 <= 2, width=x2)
    with pytest.raises(TypeError, match="barrier: weight must be a number"):
        ocp.barrier(x1 <= 2, weight="heavy!")
    with pytest.raises(ValueError, match="already used by another inequality"):
        ocp.barrier(x1 <= 2, name="speed")
    with pytest.raises(ValueError, match="barrier: the constraint is always True"):
        ocp.barrier(sp.true)
    with pytest.raises(ValueError, match="barrier: uses symbols that are not states"):
        ocp.barrier(sp.Symbol("y") <= 1)


def test_barrier_changes_the_problem_hash():
    from spacempc.codegen import _package_name

    assert _package_name(_di("barrier")) != _package_name(_di("none"))
    assert _package_name(_di("barrier", width=0.05)) != _package_name(_di("barrier", width=0.1))


@pytest.fixture(scope="module")
def prob():
    return smp.compile_ocp(_di())


def test_generated_derivatives_against_central_differences_across_the_switch(prob):
    p = prob.p_default
    e = 1e-6
    rng = np.random.default_rng(7)
    # speeds below the relaxed zone (-ln), inside it (quadratic) and violating the limit
    for v in (0.0, 0.2, 0.294, 0.297, 0.3, 0.4):
        x = np.array([0.3, v])
        z = np.array([0.2])
        lm = rng.normal(size=2)
        hx, hu = np.zeros(2), np.zeros(1)
        prob.hxhu(0.0, x, z, lm, p, hx, hu)
        Hx_fd = np.zeros(2)
        for i in range(2):
            d = np.zeros(2)
            d[i] = e
            L = [prob.L(0.0, x + s * d, z, p) for s in (1, -1)]
            fp, fm = np.zeros(2), np.zeros(2)
            prob.f(0.0, x + d, z, p, fp)
            prob.f(0.0, x - d, z, p, fm)
            Hx_fd[i] = (L[0] - L[1]) / (2 * e) + lm @ (fp - fm) / (2 * e)
        np.testing.assert_allclose(hx, Hx_fd, rtol=1e-6, atol=1e-6)
        # the exact Jacobian kernel (curvature of the barrier) against differences of hx
        J = np.zeros((2, 2))
        prob.hxx(0.0, x, z, lm, p, J)
        for i in range(2):
            d = np.zeros(2)
            d[i] = e
            a, b = np.zeros(2), np.zeros(2)
            prob.hxhu(0.0, x + d, z, lm, p, a, np.zeros(1))
            prob.hxhu(0.0, x - d, z, lm, p, b, np.zeros(1))
            np.testing.assert_allclose(J[:, i], (a - b) / (2 * e), rtol=1e-5, atol=1e-4)


def test_converged_cgmres_equals_ipopt_with_the_barrier_active(prob):
    from spacempc.solver.ipopt import IpoptNMPC

    settings = smp.SolverSettings(dt=0.01, N=20, kmax=5)
    hor = smp.Horizon(2.0, 0.0)
    x0 = np.array([0.0, 0.25])
    ip = IpoptNMPC(prob, hor, settings, ipopt_options={"tol": 1e-12, "acceptable_tol": 1e-12})
    ip.init(0.0, x0)
    assert ip.residual(0.0, x0) < 1e-9
    cg = smp.CGMRES(prob, hor, settings)
    cg.init(0.0, x0, solve=False)
    cg.U[:] = ip.U * (1.0 + 1e-3 * np.random.default_rng(1).standard_normal(ip.U.shape))
    assert cg.residual(0.0, x0) > 1e-4
    assert cg.solve(0.0, x0, tol=1e-11, maxiter=100) < 1e-9
    np.testing.assert_allclose(cg.stages, ip.stages, atol=1e-6)
    X = cg.predicted_states(0.0, x0)
    assert X[:, 1].max() > V_MAX - 0.03  # the barrier is what holds the speed ...
    assert X[:, 1].max() < V_MAX  # ... below the limit


@pytest.mark.parametrize("method", ["barrier", "none"])
def test_closed_loop_keeps_the_speed_limit_with_the_barrier(prob, method):
    from spacempc.sim.actuators import Ideal
    from spacempc.sim.plant import RK4Plant
    from spacempc.sim.simulate import simulate

    pr = prob if method == "barrier" else smp.compile_ocp(_di("none"))
    ctrl = smp.CGMRES(pr, smp.Horizon(2.0, 1.0), smp.SolverSettings(dt=0.01, N=20, kmax=5))
    res = simulate(ctrl, RK4Plant(pr), Ideal(), np.zeros(2), 8.0)
    assert all(s == "ok" for s in res.status)
    assert np.nanmax(res.residual[10:]) < 0.1
    assert abs(res.x_final[0] - 1.0) < 0.01
    vmax = res.x[:, 1].max()
    if method == "barrier":
        from spacempc.factories import monitored

        assert vmax < V_MAX
        assert vmax > V_MAX - 0.03  # it drives at the limit, not far below it
        assert monitored(pr.ocp, res)["max_constraint_violation"] == 0.0
    else:
        assert vmax > V_MAX + 0.05  # without it the speed limit is broken: the test can fail
