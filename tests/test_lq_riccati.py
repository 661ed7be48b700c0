"""On an unconstrained linear-quadratic problem, C/GMRES must equal the Riccati solution of the
same Euler-discretised problem."""

import numpy as np

import spacempc as smp

from lq_problem import N_LQ as N
from lq_problem import T_LQ as T
from lq_problem import A, B, lq_ocp, riccati


def riccati_inputs(x0):
    us, _, _, K = riccati(x0)
    return us, K[0]


def test_converged_solution_equals_riccati():
    ctrl = smp.CGMRES(lq_ocp(), smp.Horizon(T), smp.SolverSettings(N=N, kmax=10))
    x0 = np.array([1.0, -0.5])
    ctrl.init(0.0, x0, solve=False)
    res = ctrl.solve(0.0, x0, tol=1e-12)
    assert res < 1e-9
    u_ric, _ = riccati_inputs(x0)
    np.testing.assert_allclose(ctrl.stages[:, 0], u_ric, atol=1e-6)


def test_continuation_tracks_riccati_feedback_in_closed_loop():
    """In closed loop on the exact discretised model, the continuation keeps F small and the
    applied input equals the Riccati feedback of the current state."""
    dt = 0.01
    ctrl = smp.CGMRES(lq_ocp(), smp.Horizon(T), smp.SolverSettings(dt=dt, N=N, kmax=6))
    x = np.array([1.0, -0.5])
    ctrl.init(0.0, x)
    _, K0 = riccati_inputs(x)
    worst = 0.0
    for k in range(300):
        u = ctrl.update(k * dt, x)
        xdot = A @ x + B @ u
        x = x + dt * xdot
        if k > 20:
            worst = max(worst, abs(ctrl.stages[0, 0] + (K0 @ x)[0]) / (1 + abs((K0 @ x)[0])))
        assert ctrl.stats.residual < 1e-2
    assert worst < 2e-3
