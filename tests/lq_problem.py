"""An unconstrained linear-quadratic problem and the Riccati solution of its Euler
discretisation: the independent answer both NMPC solvers are checked against."""

import numpy as np

import spacempc as smp

A = np.array([[0.0, 1.0], [-0.5, -0.1]])
B = np.array([[0.0], [1.0]])
Q = np.diag([2.0, 1.0])
R = np.array([[0.5]])
S = np.diag([3.0, 0.5])
T_LQ, N_LQ = 2.0, 20


def lq_ocp():
    """x' = A x + B u, L = (x'Qx + u'Ru)/2, phi = x'Sx/2, no bounds."""
    ocp = smp.OCP("lq")
    x1, x2 = ocp.states("x1 x2", units="m m/s")
    (u,) = ocp.inputs("u", units="N")
    ocp.dynamics = [A[0, 0] * x1 + A[0, 1] * x2 + B[0, 0] * u, A[1, 0] * x1 + A[1, 1] * x2 + B[1, 0] * u]
    xv = [x1, x2]
    ocp.stage_cost = sum(Q[i, i] * xv[i] ** 2 for i in range(2)) / 2 + R[0, 0] * u**2 / 2
    ocp.terminal_cost = sum(S[i, i] * xv[i] ** 2 for i in range(2)) / 2
    return ocp


def riccati(x0, T=T_LQ, N=N_LQ):
    """Inputs ``(N,)``, states ``(N + 1, 2)``, Riccati matrices ``P_0..P_N`` and gains
    ``K_0..K_{N-1}`` of the problem discretised as x_{i+1} = x_i + dtau (A x_i + B u_i) with the
    cost sum dtau L + phi (the discretisation C/GMRES and IPOPT solve)."""
    dtau = T / N
    Ad, Bd, Qd, Rd = np.eye(2) + dtau * A, dtau * B, dtau * Q, dtau * R
    P = [None] * (N + 1)
    P[N] = S.copy()
    K = [None] * N
    for i in range(N - 1, -1, -1):
        K[i] = np.linalg.solve(Rd + Bd.T @ P[i + 1] @ Bd, Bd.T @ P[i + 1] @ Ad)
        P[i] = Qd + Ad.T @ P[i + 1] @ (Ad - Bd @ K[i])
    x, us, xs = np.array(x0, float), [], [np.array(x0, float)]
    for i in range(N):
        u = -K[i] @ x
        us.append(u[0])
        x = Ad @ x + Bd @ u
        xs.append(x)
    return np.array(us), np.array(xs), P, K
