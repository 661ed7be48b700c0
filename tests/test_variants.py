"""Solver variants: exact directional derivatives against finite differences, multiple
shooting against single shooting, and all four variants in closed loop."""

import numpy as np
import pytest

import spacempc as smp
from spacempc.models import flexible_chain, rigid_body

VARIANTS = [("single", "fd"), ("single", "exact"), ("multiple", "fd"), ("multiple", "exact")]


def _ctrl(ocp, shooting, derivatives, horizon=smp.Horizon(3.0, 1.0), N=20, kmax=5):
    return smp.CGMRES(ocp, horizon, smp.SolverSettings(N=N, kmax=kmax, shooting=shooting, derivatives=derivatives))


@pytest.mark.parametrize("builder,x", [(rigid_body, [3.0, 0.4]), (flexible_chain, [2.0, 0.1, 0.3, 0.2, -1.1, 0.0])])
def test_exact_sweep_equals_central_differences_of_F(builder, x):
    """The exact sensitivity sweep is the derivative of F along (dU, dx0, dt)."""
    ocp = builder()
    c = _ctrl(ocp, "single", "exact", N=12)
    x = np.array(x, float)
    t = 0.7
    c.init(t, x, solve=False)
    rng = np.random.default_rng(3)
    c.U[:] += 0.3 * rng.normal(size=c.U.size)  # a generic point, not a solution
    core, lin, sh = c._core, c._linear, c.problem.core("shooting")
    T_f, alpha = c.horizon.T_f, c.horizon.alpha
    N, n = c.N, c.U.size
    X, LMD = np.zeros((N + 1, ocp.nx)), np.zeros((N + 1, ocp.nx))

    def F(U, x0, tt):
        out = np.zeros(n)
        sh.F(U, x0, tt, core.horizon_length(tt, T_f, alpha), c.p, X, LMD, c._K, np.zeros(ocp.nx), out)
        return out

    dU, dx0 = rng.normal(size=n), rng.normal(size=ocp.nx)
    eps = 1e-5
    fd = (F(c.U + eps * dU, x + eps * dx0, t + eps) - F(c.U - eps * dU, x - eps * dx0, t - eps)) / (2 * eps)
    # exact: base point, then one sweep along (dU, dx0, dt = 1)
    T = core.horizon_length(t, T_f, alpha)
    Tdot = core.horizon_rate(t, T_f, alpha)
    sh.F(c.U, x, t, T, c.p, c._X, c._LMD, c._K, np.zeros(ocp.nx), np.zeros(n))
    ws, _ = lin.carve(c._W, N)
    sh.F_store(c.U, x, t, T, c.p, c._X, c._LMD, c._K, ws[0], ws[1], ws[2].reshape(n))
    out = np.zeros(n)
    lin.sweep(dU, dx0, 1.0, Tdot, T, 0.0, 0.0, 1.0, t, c.U, c._X, c._LMD, c._K, c.p, ws, c._D[0], c._D[1], out)
    np.testing.assert_allclose(out, fd, rtol=1e-5, atol=1e-5 * np.abs(fd).max())
    # a GMRES product: along dU alone (no x0 or time direction), by the lean product sweep
    fd_u = (F(c.U + eps * dU, x, t) - F(c.U - eps * dU, x, t)) / (2 * eps)
    prod = np.zeros(n)
    lin.sweep_product(dU, T, t, c.U, c._X, c._LMD, c._K, c.p, ws, c._D[0], c._D[1], prod)
    np.testing.assert_allclose(prod, fd_u, rtol=1e-5, atol=1e-5 * np.abs(fd_u).max())
    full = np.zeros(n)
    lin.sweep_single_exact(dU, np.zeros(ocp.nx), 0.0, Tdot, T, 0.0, 1.0, t, c.U, c._X, c._LMD, c._K, c.p, ws, c._D[0],
                           c._D[1], full)
    # the terms it leaves out are zero: the same values up to how the compiler fuses the rest
    np.testing.assert_allclose(prod, full, rtol=1e-12, atol=1e-12 * np.abs(full).max())


@pytest.mark.parametrize("derivatives", ["fd", "exact"])
def test_multiple_shooting_step_equals_single_shooting_at_a_consistent_point(derivatives):
    """With consistent states/costates and a full Krylov space, one multiple-shooting update
    (states and costates condensed) gives the same rate dU as single shooting."""
    ocp = rigid_body()
    x = np.array([2.0, 0.3])
    res = {}
    for shooting in ("single", "multiple"):
        c = _ctrl(ocp, shooting, derivatives, N=10, kmax=60)
        c.init(0.5, x, solve=True)
        c.update(0.5, x)
        res[shooting] = c.dU.copy()
    tol = 1e-8 if derivatives == "exact" else 1e-3
    np.testing.assert_allclose(res["multiple"], res["single"], rtol=tol, atol=tol * np.abs(res["single"]).max())


@pytest.mark.parametrize("builder,x", [(rigid_body, [2.0, 0.3]), (flexible_chain, [2.0, 0.1, 0.3, 0.2, -1.1, 0.0])])
def test_multiple_shooting_fd_rates_of_states_and_costates_equal_the_exact_ones(builder, x):
    """multiple/fd takes the state and costate rates from the trajectories of its Krylov
    products (combined with GMRES's coefficients), multiple/exact from a sensitivity sweep. At
    the same running, inconsistent point (nonzero state and costate residuals), with a full
    Krylov space, both advance U, X and LMD alike, to the order of the differences."""
    ocp = builder()
    x = np.array(x, float)
    c0 = _ctrl(ocp, "multiple", "fd", N=8)
    c0.init(0.0, x)
    for k in range(20):  # a running controller: nonzero rate, residuals of the state/costate unknowns
        c0.update(k * c0.dt, x)
    t = 20 * c0.dt
    state = (c0.U.copy(), c0.dU.copy(), c0.X.copy(), c0.LMD.copy())
    assert c0.stats.residual > 1e-6
    out = {}
    for der in ("fd", "exact"):
        c = _ctrl(ocp, "multiple", der, N=8, kmax=8 * ocp.nuc)
        c.init(0.0, x)
        c.U, c.dU, c.X, c.LMD = state
        c.update(t, x)
        out[der] = [(c.X - state[2]) / c.dt, (c.LMD - state[3]) / c.dt, c.dU.copy()]
    for a, b in zip(out["fd"], out["exact"]):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4 * np.abs(b).max())


def test_fd_update_is_the_newton_step_of_the_difference_continuation_at_the_warm_start():
    """single/fd with a full Krylov space: the new rate solves the forward-difference
    continuation (F(U + h dU', x1, t1) - F(U, x, t)) / h = -zeta F linearised at the warm start
    Uw = U + h dU (products differenced against F(Uw, x1, t1)); numpy.linalg.solve on the same
    differences along unit vectors gives it to O(h) (F is nonlinear in the dummies, so products
    along GMRES's directions differ at that order). The form with products at (U, x1, t1)
    (autogenu's, one evaluation of F more) is farther off: with h = 1e-4 the two differ by about
    9e-6 relative, and the update lies within 2e-6 of the warm-start form."""
    ocp = rigid_body()
    x = np.array([2.0, 0.3])
    c = smp.CGMRES(ocp, smp.Horizon(3.0, 1.0), smp.SolverSettings(N=6, kmax=40, h=1e-4))
    c.init(0.0, x)
    for k in range(30):  # a running controller with a nonzero rate
        c.update(k * c.dt, x)
    t = 30 * c.dt
    U, dU = c.U.copy(), c.dU.copy()
    sh, core = c.problem.core("shooting"), c._core
    h, zeta, dt = c.settings.h, c.settings.zeta_value, c.settings.dt
    n = U.size
    X, LMD = np.zeros((c.N + 1, ocp.nx)), np.zeros((c.N + 1, ocp.nx))

    def F(U_, x_, t_):
        out = np.zeros(n)
        sh.F(U_, x_, t_, core.horizon_length(t_, c.horizon.T_f, c.horizon.alpha), c.p, X, LMD, c._K,
             np.zeros(ocp.nx), out)
        return out

    def jac(Ub, Fb):
        return np.column_stack([(F(Ub + h * e, x1, t1) - Fb) / h for e in np.eye(n)])

    xdot = np.zeros(ocp.nx)
    c.problem.f(t, x, U[: c.nuc], c.p, xdot)
    x1, t1 = x + h * xdot, t + h
    F0, Uw = F(U, x, t), U + h * dU
    Fw = F(Uw, x1, t1)
    r0 = -zeta * F0 - (Fw - F0) / h
    at_warm = dU + np.linalg.solve(jac(Uw, Fw), r0)
    at_U = dU + np.linalg.solve(jac(U, F(U, x1, t1)), r0)
    c.update(t, x)
    scale = np.abs(at_warm).max()
    err_warm, err_U = np.abs(c.dU - at_warm).max() / scale, np.abs(c.dU - at_U).max() / scale
    assert err_warm < 3e-6 and err_warm < 0.5 * err_U, (err_warm, err_U)
    np.testing.assert_allclose(c.U, U + dt * c.dU, rtol=1e-12, atol=1e-12)


def _closed_loop(c, x, duration_s, m_kg=90.0):
    xs, us, res = [], [], []
    c.init(0.0, x)
    for k in range(int(round(duration_s / c.dt))):
        u = c.update(k * c.dt, x)
        a = u.sum() / m_kg
        x = np.array([x[0] + x[1] * c.dt + 0.5 * a * c.dt**2, x[1] + a * c.dt])
        xs.append(x)
        us.append(u)
        res.append(c.stats.residual)
    return np.array(xs), np.array(us), np.array(res)


@pytest.mark.parametrize("shooting,derivatives", VARIANTS)
def test_every_variant_controls_the_rigid_body(shooting, derivatives):
    c = _ctrl(rigid_body(), shooting, derivatives, N=30, kmax=5)
    xs, us, res = _closed_loop(c, np.array([0.0, 0.0]), 12.0)
    assert np.all(np.isfinite(xs)) and np.all(np.isfinite(res))
    # u1 in [0, 50] N, u2 in [-50, 0] N, up to the continuation's transient at saturation onset
    assert us[:, 0].min() > -1.0 and us[:, 0].max() < 51.0
    assert us[:, 1].min() > -51.0 and us[:, 1].max() < 1.0
    assert xs[-1, 0] > 20.0  # well on its way to 25 m
    assert np.median(res) < 1.0 and res[-1] < 0.1  # ||F|| is largest while u1 saturates


def test_single_and_multiple_shooting_give_the_same_closed_loop():
    runs = {s: _closed_loop(_ctrl(rigid_body(), s, "exact", N=30, kmax=10), np.array([0.0, 0.0]), 10.0) for s in ("single", "multiple")}
    (xs1, us1, _), (xs2, us2, _) = runs["single"], runs["multiple"]
    assert np.abs(xs1[:, 0] - xs2[:, 0]).max() < 0.05  # m
    assert np.median(np.abs(us1 - us2)) < 0.05  # N


def test_exact_and_fd_single_shooting_agree_in_closed_loop():
    runs = {d: _closed_loop(_ctrl(rigid_body(), "single", d, N=30), np.array([0.0, 0.0]), 8.0) for d in ("fd", "exact")}
    np.testing.assert_allclose(runs["fd"][0], runs["exact"][0], atol=1e-3)


def test_set_grid_changes_N_and_kmax_without_recompiling():
    c = _ctrl(rigid_body(), "single", "fd", N=20)
    x = np.array([0.0, 0.0])
    c.init(0.0, x)
    for k in range(50):
        c.update(k * 0.01, x)
    u_before = c.stages[0, :2].copy()
    module = c.problem.module
    c.set_grid(N=40, kmax=8)
    assert c.N == 40 and c.kmax == 8 and c.U.size == 40 * c.nuc and c.problem.module is module
    np.testing.assert_allclose(c.stages[0, :2], u_before, rtol=0.05, atol=0.05)
    u = c.update(0.5, x)
    assert np.all(np.isfinite(u)) and c.stats.iterations <= 8


@pytest.mark.parametrize("shooting,derivatives", VARIANTS)
def test_non_finite_state_raises_and_keeps_the_solution(shooting, derivatives):
    c = _ctrl(rigid_body(), shooting, derivatives)
    x = np.array([1.0, 0.0])
    c.init(0.0, x)
    c.update(0.0, x)
    U = c.U.copy()
    with pytest.raises(ValueError, match="finite state"):
        c.update(0.01, np.array([np.nan, 0.0]))
    np.testing.assert_array_equal(c.U, U)
    assert c.stats.solution_max == pytest.approx(np.abs(U).max())
    assert np.isfinite(c.stats.costate_max)


@pytest.mark.parametrize("shooting,derivatives", VARIANTS)
def test_start_exactly_at_the_box_centres_does_not_stall(shooting, derivatives):
    """Every stage starts at the centre of its boxes (u = ubar, v = -r, mu = 0: a point where
    several Krylov directions vanish). The update must still move U toward the optimum."""
    ocp = rigid_body()
    c = _ctrl(ocp, shooting, derivatives, horizon=smp.Horizon(3.0), N=20)
    x = np.array([25.0, 0.0])  # at rest on the target: the optimum is small thrust, far from the centres
    c.init(0.0, x, solve=False)
    z = np.zeros(ocp.nuc)
    for i, b in enumerate(ocp.bounds):
        z[i] = b.centre
        z[ocp.nu + i] = -b.half_width
    c.U[:] = np.tile(z, c.N)
    c.dU[:] = 0.0
    if shooting == "multiple":
        c._sync(0.0, x)
    r0 = c.residual(0.0, x)
    for k in range(300):
        c.update(k * c.dt, x)
    assert np.abs(c.stages[0, :2] - z[:2]).max() > 10.0  # moved off the centres (25 N, -25 N)
    assert c.residual(3.0, x) < 1e-2 * r0


@pytest.mark.parametrize("shooting,derivatives", [("multiple", "fd"), ("multiple", "exact")])
def test_update_keeps_its_own_copy_of_the_state(shooting, derivatives):
    """The last state is the controller's copy: a caller that reuses its buffer after update does
    not change what set_grid resynchronises multiple shooting from."""
    a, b = _ctrl(rigid_body(), shooting, derivatives), _ctrl(rigid_body(), shooting, derivatives)
    for c in (a, b):
        c.init(0.0, np.array([1.0, 0.0]))
    buf = np.array([1.0, 0.0])
    a.update(0.01, buf)
    b.update(0.01, np.array([1.0, 0.0]))
    buf[:] = [7.0, -3.0]  # the caller reuses its buffer for the next measurement
    a.set_grid(N=30)
    b.set_grid(N=30)
    np.testing.assert_array_equal(a.X, b.X)
    np.testing.assert_array_equal(a.X[0], [1.0, 0.0])


@pytest.mark.parametrize("builder,x", [(rigid_body, [3.0, 0.4]), (flexible_chain, [2.0, 0.1, 0.3, 0.2, -1.1, 0.0])])
def test_multiple_fd_sync_is_the_single_shooting_rollout(builder, x):
    """multiple/fd starts its state and costate unknowns from G with c = 0 (compiled with its
    update) instead of F (which its update never calls): the same numbers bit for bit, at init
    and at a running point, and no other compile of G."""
    c = _ctrl(builder(), "multiple", "fd", N=12)
    x = np.array(x, float)
    c.init(0.0, x)
    G = c.problem.core("multiple").G
    for t in (0.0, 0.3):
        if t > 0:
            for k in range(30):
                c.update(0.01 * k, x)
            c.U[:] += 1e-3  # a point whose rollout differs from the unknowns
        c._sync(t, x)
        X, LMD = c.X.copy(), c.LMD.copy()
        c.X[:], c.LMD[:] = np.nan, np.nan
        c._core.sync_trajectories(t, x, c.U, c.X, c.LMD, c._K, c.p, c._cfg, c._xs[2], c._vecs[0])
        np.testing.assert_array_equal(X, c.X)
        np.testing.assert_array_equal(LMD, c.LMD)
    assert len(G.overloads) == 1  # the update's signature: the sync compiled nothing more
