"""On an unconstrained linear-quadratic problem, C/GMRES must equal the Riccati solution of the
same Euler-discretised problem."""

import numpy as np

import spacempc as smp

A = np.array([[0.0, 1.0], [-0.5, -0.1]])
B = np.array([[0.0], [1.0]])
Q = np.diag([2.0, 1.0])
R = np.array([[0.5]])
S = np.diag([3.0, 0.5])
T, N = 2.0, 20


def lq_ocp():
    ocp = smp.OCP("lq")
    x1, x2 = ocp.states("x1 x2", units="m m/s")
    (u,) = ocp.inputs("u", units="N")
    ocp.dynamics = [A[0, 0] * x1 + A[0, 1] * x2 + B[0, 0] * u, A[1, 0] * x1 + A[1, 1] * x2 + B[1, 0] * u]
    xv = [x1, x2]
    ocp.stage_cost = sum(Q[i, i] * xv[i] ** 2 for i in range(2)) / 2 + R[0, 0] * u**2 / 2
    ocp.terminal_cost = sum(S[i, i] * xv[i] ** 2 for i in range(2)) / 2
    return ocp


def riccati_inputs(x0):
    dtau = T / N
    Ad, Bd, Qd, Rd = np.eye(2) + dtau * A, dtau * B, dtau * Q, dtau * R
    P = S.copy()
    K = [None] * N
    for i in range(N - 1, -1, -1):
        K[i] = np.linalg.solve(Rd + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
        P = Qd + Ad.T @ P @ (Ad - Bd @ K[i])
    x, us = np.array(x0, float), []
    for i in range(N):
        u = -K[i] @ x
        us.append(u[0])
        x = Ad @ x + Bd @ u
    return np.array(us), K[0]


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
