"""Implicit-dynamics kernels against independent numbers; every solver variant and IPOPT on a
free-flying servicer with an arm; general inequalities: converged C/GMRES equals IPOPT."""

import numpy as np
import pytest
import sympy as sp

import spacempc as smp
from mb_models import servicer_ocp
from spacempc.solver.ipopt import IpoptNMPC

RNG = np.random.default_rng(3)


@pytest.fixture(scope="module")
def model():
    return servicer_ocp(2)


@pytest.fixture(scope="module")
def prob(model):
    return smp.compile_ocp(model.ocp)


def _independent(model):
    """f, H by NumPy: lambdified M and r, ``numpy.linalg.solve`` (no generated code)."""
    ocp = model.ocp
    nq = len(model.q)
    lmd = sp.symbols(f"l0:{ocp.nx}")
    args = [ocp.x, ocp.z, ocp.p]
    Mf = sp.lambdify([ocp.x, ocp.p], ocp.mass_matrix, "numpy")
    rf = sp.lambdify(args, list(ocp.forcing), "numpy")
    G = ocp.full_stage_cost() + sum(m * c for m, c in zip(ocp.mu, ocp.constraint_exprs()))
    Gf = sp.lambdify(args, G, "numpy")

    def f(x, z, p):
        a = np.linalg.solve(np.asarray(Mf(x, p), float), np.asarray(rf(x, z, p), float))
        return np.concatenate([x[nq:], a])

    def H(x, z, lm, p):
        return Gf(x, z, p) + lm @ f(x, z, p)

    return f, H, lmd


def _point(ocp):
    x = RNG.normal(size=ocp.nx) * 0.5
    z = RNG.normal(size=ocp.nuc)
    lm = RNG.normal(size=ocp.nx)
    return x, z, lm


def test_implicit_kernels_against_numpy_and_central_differences(model, prob):
    ocp = model.ocp
    f_np, H_np, _ = _independent(model)
    p = prob.p_default
    e = 1e-6
    for _ in range(3):
        x, z, lm = _point(ocp)
        out = np.zeros(ocp.nx)
        prob.f(0.0, x, z, p, out)
        np.testing.assert_allclose(out, f_np(x, z, p), rtol=1e-11, atol=1e-11)
        hx, hu = np.zeros(ocp.nx), np.zeros(ocp.nuc)
        prob.hxhu(0.0, x, z, lm, p, hx, hu)
        I_x, I_z = np.eye(ocp.nx), np.eye(ocp.nuc)
        hx_cd = [(H_np(x + e * d, z, lm, p) - H_np(x - e * d, z, lm, p)) / (2 * e) for d in I_x]
        hu_cd = [(H_np(x, z + e * d, lm, p) - H_np(x, z - e * d, lm, p)) / (2 * e) for d in I_z]
        np.testing.assert_allclose(hx, hx_cd, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(hu, hu_cd, rtol=1e-6, atol=1e-6)
        # the sweeps' stage cache: f_keep equals f to rounding (its stores change how LLVM fuses
        # the multiply-adds that they read: equal bits at some points only) and leaves its
        # accelerations in keep; hxhu_kept from that keep equals hxhu to rounding
        keep, out_k = np.full(prob.problem.NK, np.nan), np.zeros(ocp.nx)
        prob.problem.f_keep(0.0, x, z, p, out_k, keep)
        np.testing.assert_allclose(out_k, out, rtol=1e-13, atol=1e-13 * np.abs(out).max())
        names = prob.problem.KEEP_NAMES
        assert np.all(np.isfinite(keep[:names.index("_da0")]))  # the directional sweeps' slots follow
        nq = len(model.q)
        np.testing.assert_array_equal([keep[names.index(f"_a{i}")] for i in range(nq)], out_k[nq:])
        hx_k, hu_k = np.zeros(ocp.nx), np.zeros(ocp.nuc)
        prob.problem.hxhu_kept(0.0, x, z, lm, p, keep, hx_k, hu_k)
        np.testing.assert_allclose(hx_k, hx, rtol=1e-13, atol=1e-13 * np.abs(hx).max())
        np.testing.assert_allclose(hu_k, hu, rtol=1e-13, atol=1e-13 * np.abs(hu).max())
        # directional (second-order) kernels against central differences of the first-order ones
        dx, dz, dl = RNG.normal(size=ocp.nx), RNG.normal(size=ocp.nuc), RNG.normal(size=ocp.nx)
        fd = np.zeros(ocp.nx)
        prob.f_dir(0.0, x, z, p, 0.0, dx, dz, fd)
        fp, fm = np.zeros(ocp.nx), np.zeros(ocp.nx)
        prob.f(0.0, x + e * dx, z + e * dz, p, fp)
        prob.f(0.0, x - e * dx, z - e * dz, p, fm)
        np.testing.assert_allclose(fd, (fp - fm) / (2 * e), rtol=1e-6, atol=1e-7)
        hxd, hud = np.zeros(ocp.nx), np.zeros(ocp.nuc)
        prob.hxhu_dir(0.0, x, z, lm, p, 0.0, dx, dz, dl, hxd, hud)
        hxp, hup, hxm, hum = np.zeros(ocp.nx), np.zeros(ocp.nuc), np.zeros(ocp.nx), np.zeros(ocp.nuc)
        prob.hxhu(0.0, x + e * dx, z + e * dz, lm + e * dl, p, hxp, hup)
        prob.hxhu(0.0, x - e * dx, z - e * dz, lm - e * dl, p, hxm, hum)
        np.testing.assert_allclose(hxd, (hxp - hxm) / (2 * e), rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(hud, (hup - hum) / (2 * e), rtol=1e-6, atol=1e-6)
        # the exact sweeps' stage cache, along time directions too: the forcing sweep's
        # f_dir_store loads the forward sweep's stage and leaves da and the residual's Jacobian
        # R_w, a product's f_dir_kept reads R_w too (along another direction), hxhu_dir_kept
        # reads them all; each equals the kernel that computes everything itself to rounding
        assert names.index("_da0") == names.index("_R0") - nq and names[-1].startswith("_R")
        for f_dir_k in (prob.problem.f_dir_store, prob.problem.f_dir_kept):
            dt, dx, dz, dl = RNG.normal(), RNG.normal(size=ocp.nx), RNG.normal(size=ocp.nuc), RNG.normal(size=ocp.nx)
            fd_t, fd_k = np.zeros(ocp.nx), np.zeros(ocp.nx)
            prob.f_dir(0.0, x, z, p, dt, dx, dz, fd_t)
            f_dir_k(0.0, x, z, p, dt, dx, dz, keep, fd_k)
            assert np.all(np.isfinite(keep))  # every slot written by now
            np.testing.assert_allclose(fd_k, fd_t, rtol=1e-12, atol=1e-12 * np.abs(fd_t).max())
            np.testing.assert_array_equal([keep[names.index(f"_da{i}")] for i in range(nq)], fd_k[nq:])
            hxd_t, hud_t, hxd_k, hud_k = np.zeros(ocp.nx), np.zeros(ocp.nuc), np.zeros(ocp.nx), np.zeros(ocp.nuc)
            prob.hxhu_dir(0.0, x, z, lm, p, dt, dx, dz, dl, hxd_t, hud_t)
            prob.problem.hxhu_dir_kept(0.0, x, z, lm, p, dt, dx, dz, dl, keep, hxd_k, hud_k)
            np.testing.assert_allclose(hxd_k, hxd_t, rtol=1e-12, atol=1e-12 * np.abs(hxd_t).max())
            np.testing.assert_allclose(hud_k, hud_t, rtol=1e-12, atol=1e-12 * np.abs(hud_t).max())
        # the Jacobian kernels are the directional ones on unit vectors
        J = np.zeros((ocp.nuc, ocp.nuc))
        prob.huu(0.0, x, z, lm, p, J)
        np.testing.assert_allclose(J @ dz, _hu_dir(prob, x, z, lm, p, dz), rtol=1e-12, atol=1e-10)
        g = np.zeros(ocp.ng)
        prob.g_ineq(0.0, x, z, p, g)
        assert g.shape == (3,) and np.all(np.isfinite(g))


def test_exact_sweeps_on_the_stage_cache_equal_central_differences_of_F(model, prob):
    """The sensitivity sweeps of the exact variants read each stage's factorisation and
    accelerations from the stage cache that ``F_store`` leaves, and (backward) ``da`` and the
    residual's Jacobian from their own forward sweep or from the forcing sweep before them: along
    (dU, dx0, dt = 1) and along dU alone (a GMRES product) they are the derivatives of F, by
    central differences at a generic point."""
    ocp = model.ocp
    c = smp.CGMRES(prob, smp.Horizon(2.0, 1.0), smp.SolverSettings(dt=0.01, N=8, kmax=3, derivatives="exact"))
    t = 0.4
    c.init(t, _x0(model), solve=False)
    x = _x0(model) + 0.2 * RNG.normal(size=ocp.nx)  # a generic point, not a solution
    c.U[:] += 0.3 * RNG.normal(size=c.U.size)
    core, lin, sh = c._core, c._linear, prob.core("shooting")
    N, n = c.N, c.U.size
    X, LMD = np.zeros((N + 1, ocp.nx)), np.zeros((N + 1, ocp.nx))
    K = np.zeros_like(c._K)

    def F(U, x0, tt):
        out = np.zeros(n)
        sh.F(U, x0, tt, core.horizon_length(tt, 2.0, 1.0), c.p, X, LMD, K, np.zeros(ocp.nx), out)
        return out

    dU, dx0, e = RNG.normal(size=n), RNG.normal(size=ocp.nx), 1e-6
    T, Tdot = core.horizon_length(t, 2.0, 1.0), core.horizon_rate(t, 2.0, 1.0)
    ws, _ = lin.carve(c._W, N)
    c._K[:] = np.nan  # everything the sweeps read is written by F_store first
    sh.F_store(c.U, x, t, T, c.p, c._X, c._LMD, c._K, ws[0], ws[1], ws[2].reshape(n))
    full, prod = np.zeros(n), np.zeros(n)
    lin.sweep_single_exact(dU, dx0, 1.0, Tdot, T, 0.0, 1.0, t, c.U, c._X, c._LMD, c._K, c.p, ws, c._D[0], c._D[1],
                           full)
    cd = (F(c.U + e * dU, x + e * dx0, t + e) - F(c.U - e * dU, x - e * dx0, t - e)) / (2 * e)
    np.testing.assert_allclose(full, cd, rtol=1e-5, atol=1e-5 * np.abs(cd).max())
    lin.sweep_product(dU, T, t, c.U, c._X, c._LMD, c._K, c.p, ws, c._D[0], c._D[1], prod)
    cd_u = (F(c.U + e * dU, x, t) - F(c.U - e * dU, x, t)) / (2 * e)
    np.testing.assert_allclose(prod, cd_u, rtol=1e-5, atol=1e-5 * np.abs(cd_u).max())
    # single/exact's forcing in one pass (prediction and sweep together) from an empty cache
    ref, one = np.zeros(n), np.zeros(n)
    lin.sweep_single_exact(dU, dx0, 1.0, Tdot, T, 1.0, 0.8, t, c.U, c._X, c._LMD, c._K, c.p, ws, c._D[0], c._D[1],
                           ref)
    D_ref, X_ref, L_ref = c._D.copy(), c._X.copy(), c._LMD.copy()
    c._K[:], c._X[:], c._LMD[:] = np.nan, np.nan, np.nan
    lin.store_and_sweep(dU, dx0, Tdot, T, 0.8, t, x, c.U, c._X, c._LMD, c._K, c.p, ws, c._D[0], c._D[1], one)
    for got, want in ((c._X, X_ref), (c._LMD, L_ref), (c._D, D_ref), (one, ref)):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())


def test_kept_directional_kernels_on_a_grasped_body_in_orbit():
    """The stage-cache directional kernels on a model with every element the 2-link servicer
    lacks (a grasped body, Hill terms, a spinning wheel, joint stiffness and damping): after
    ``f_keep`` and ``hxhu_kept``, the forcing sweep's ``f_dir_store`` and then two products'
    ``f_dir_kept`` (each followed by ``hxhu_dir_kept``) equal the self-contained kernels."""
    from spacempc.multibody.examples import servicer_system

    s = servicer_system(2, orbit=True, wheel="spin", joint_damping=0.5, joint_stiffness=2.0, with_body=True,
                        name="kept_orbit_spin")
    m = s.build()
    m.tracking_cost(x_target=[0.0] * m.ocp.nx, Q=[1.0] * m.ocp.nx, R=[0.1] * len(m.u), g1=1e-2)
    prob = smp.compile_ocp(m.ocp)
    pm, nx, nuc, p = prob.problem, prob.nx, prob.nuc, prob.p_default
    rng = np.random.default_rng(7)
    x, z, lm = rng.normal(size=nx) * 0.5, rng.normal(size=nuc), rng.normal(size=nx)
    keep, o, hx, hu = np.full(pm.NK, np.nan), np.zeros(nx), np.zeros(nx), np.zeros(nuc)
    pm.f_keep(0.3, x, z, p, o, keep)
    pm.hxhu_kept(0.3, x, z, lm, p, keep, hx, hu)
    for f_dir_k in (pm.f_dir_store, pm.f_dir_kept, pm.f_dir_kept):
        dt, dx, dz, dl = rng.normal(), rng.normal(size=nx), rng.normal(size=nuc), rng.normal(size=nx)
        ref, got = np.zeros(nx), np.zeros(nx)
        prob.f_dir(0.3, x, z, p, dt, dx, dz, ref)
        f_dir_k(0.3, x, z, p, dt, dx, dz, keep, got)
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
        hx_r, hu_r, hx_g, hu_g = np.zeros(nx), np.zeros(nuc), np.zeros(nx), np.zeros(nuc)
        prob.hxhu_dir(0.3, x, z, lm, p, dt, dx, dz, dl, hx_r, hu_r)
        pm.hxhu_dir_kept(0.3, x, z, lm, p, dt, dx, dz, dl, keep, hx_g, hu_g)
        np.testing.assert_allclose(hx_g, hx_r, rtol=1e-12, atol=1e-12 * np.abs(hx_r).max())
        np.testing.assert_allclose(hu_g, hu_r, rtol=1e-12, atol=1e-12 * np.abs(hu_r).max())
    assert np.all(np.isfinite(keep))


def _hu_dir(prob, x, z, lm, p, dz):
    hx, hu = np.zeros(prob.nx), np.zeros(prob.nuc)
    prob.hxhu_dir(0.0, x, z, lm, p, 0.0, np.zeros(prob.nx), dz, np.zeros(prob.nx), hx, hu)
    return hu


def _x0(model):
    return np.zeros(model.ocp.nx)


def test_inequalities_converged_cgmres_equals_ipopt(model, prob):
    """Fixed horizon, same (t, x), speed limit active: IPOPT's solution (CasADi's own linear
    solve of M a = r and its AD) is a root of the compiled C/GMRES optimality function F, and
    Newton-GMRES started near it converges to the same stages to 1e-6."""
    ocp = model.ocp
    settings = smp.SolverSettings(dt=0.01, N=20, kmax=5)
    hor = smp.Horizon(2.0, 0.0)
    x0 = _x0(model)
    names = ocp.state_names
    x0[names.index("s1b_x_d")] = 0.07  # near the 0.08 m/s speed limit
    ip = IpoptNMPC(prob, hor, settings, ipopt_options={"tol": 1e-12, "acceptable_tol": 1e-12})
    ip.init(0.0, x0)
    assert ip.residual(0.0, x0) < 1e-10  # ||F|| of the compiled kernels at IPOPT's optimum
    cg = smp.CGMRES(prob, hor, settings)
    cg.init(0.0, x0, solve=False)
    cg.U[:] = ip.U * (1.0 + 1e-3 * RNG.standard_normal(ip.U.shape))
    assert cg.residual(0.0, x0) > 1e-4
    r_cg = cg.solve(0.0, x0, tol=1e-11, maxiter=100)
    assert r_cg < 1e-9
    np.testing.assert_allclose(cg.stages, ip.stages, atol=1e-6)
    # the inequalities hold along the prediction, and the speed limit is (nearly) active
    X = cg.predicted_states(0.0, x0)
    g = np.zeros(ocp.ng)
    worst = []
    for i in range(settings.N):
        prob.g_ineq(0.0, X[i], cg.stages[i], prob.p_default, g)
        worst.append(g.copy())
    worst = np.array(worst)
    assert worst.max() <= 1e-9
    # the speed limit is nearly active: the slack form with dummy weight 0.1 keeps the optimum
    # a little inside, here above 85 % of v_max (g = v^2 - v_max^2)
    v_max = prob.p_default[ocp.param_names.index("v_max")]
    assert worst[:, 0].max() > -(1 - 0.85**2) * v_max**2


@pytest.mark.parametrize("shooting,derivatives", [
    ("single", "fd"),
    pytest.param("single", "exact", marks=pytest.mark.slow),
    pytest.param("multiple", "fd", marks=pytest.mark.slow),
    pytest.param("multiple", "exact", marks=pytest.mark.slow)])
def test_every_variant_tracks_on_the_servicer(model, prob, shooting, derivatives):
    """Each variant keeps the optimality residual small and moves the base toward its target
    within the speed limit.

    The residual is bounded by its median and, loosely, by its maximum: this closed loop at
    kmax = 5 amplifies rounding (two runs whose x0 differ by 1e-13 m part from about the 27th
    update on, the gap doubling every update), so the largest ||F|| along it is a matter of
    chance. Measured over x0[0] in {0, +-1e-13, +-1e-12, 1e-11}: the maximum took 0.2 to 1.8
    (11.6 for single/exact at 1e-13 with the kernels of 479abe6), the median 0.06 to 0.73. Wrong
    derivatives give ||F|| of 1e3 and more within a second."""
    from spacempc.sim.actuators import Ideal
    from spacempc.sim.plant import RK4Plant
    from spacempc.sim.simulate import simulate

    settings = smp.SolverSettings(dt=0.01, N=50, kmax=5, shooting=shooting, derivatives=derivatives)
    ctrl = smp.CGMRES(prob, smp.Horizon(2.0, 1.0), settings)
    res = simulate(ctrl, RK4Plant(prob), Ideal(), _x0(model), 3.0)
    assert all(s == "ok" for s in res.status)
    assert np.nanmedian(res.residual[50:]) < 1.0
    assert np.nanmax(res.residual[50:]) < 30.0
    names = model.ocp.state_names
    assert res.x_final[names.index("s1b_x")] > 0.01  # it moved toward the 1 m target (2 cm in 3 s)
    # the speed limit holds (up to the continuation's tracking error)
    v2 = res.x[:, names.index("s1b_x_d")] ** 2 + res.x[:, names.index("s1b_y_d")] ** 2
    assert np.sqrt(v2.max()) < 0.08 * 1.05


def test_ipopt_closed_loop_on_the_servicer(model, prob):
    from spacempc.sim.actuators import Ideal
    from spacempc.sim.plant import RK4Plant
    from spacempc.sim.simulate import simulate

    settings = smp.SolverSettings(dt=0.01, N=20, kmax=5)
    ctrl = IpoptNMPC(prob, smp.Horizon(2.0, 1.0), settings)
    res = simulate(ctrl, RK4Plant(prob), Ideal(), _x0(model), 0.5)
    assert all(s == "ok" for s in res.status)
