"""The solver core's fast paths against its general ones: borrowed stage views, the lean
exact sweep without residual terms, multiple shooting's differenced G against its sensitivity
sweep, and the flat scratch buffer of a controller."""

import sys

import numpy as np
import pytest
from numba import njit
from numba.core.errors import TypingError

import spacempc as smp
from spacempc.models import rigid_body


def _views():
    # the module is copied into every generated package; any package's copy is the same source
    return smp.CGMRES(rigid_body(), smp.Horizon(3.0, 1.0), smp.SolverSettings(N=8)).problem.core("views")


def test_borrowed_views_read_and_write_their_parent():
    views = _views()
    seg, row = views.seg, views.row

    @njit
    def use(a, A, out):
        s = seg(a, 2, 3)
        r = row(A, 1)
        for k in range(3):
            out[k] = s[k] + r[k]
        s[0] = -1.0  # writes go to the parent
        r[2] = -2.0
        return s.shape[0], r.shape[0]

    a = np.arange(8.0)
    A = np.arange(12.0).reshape(3, 4)
    out = np.zeros(3)
    expected = a[2:5] + A[1, :3]
    assert use(a, A, out) == (3, 4)
    np.testing.assert_array_equal(out, expected)
    assert a[2] == -1.0 and A[1, 2] == -2.0


def test_borrowed_plane_reads_and_writes_its_slab():
    plane = _views().plane

    @njit
    def use(C, i):
        P = plane(C, i)
        P[1, 2] = -5.0
        return P.shape[0], P.shape[1], P[0, 1] + P[2, 3]

    C = np.arange(2 * 3 * 4, dtype=float).reshape(2, 3, 4)
    expected = C[1, 0, 1] + C[1, 2, 3]
    assert use(C, 1) == (3, 4, expected)
    assert C[1, 1, 2] == -5.0 and C[0, 1, 2] == 6.0


def test_borrowed_views_reject_other_arrays():
    views = _views()
    seg = views.seg

    @njit
    def bad(a):
        return seg(a, 0, 2)[0]

    with pytest.raises(TypingError, match="seg: expected a C-contiguous float64 array of 1 dimension"):
        bad(np.arange(4))  # int64
    with pytest.raises(TypingError, match="seg: expected a C-contiguous float64 array of 1 dimension"):
        bad(np.arange(8.0)[::2])  # strided


def _base_point(shooting, derivatives):
    ocp = rigid_body()
    c = smp.CGMRES(ocp, smp.Horizon(3.0, 1.0), smp.SolverSettings(N=12, shooting=shooting, derivatives=derivatives))
    x = np.array([3.0, 0.4])
    t = 0.7
    c.init(t, x, solve=False)
    rng = np.random.default_rng(5)
    c.U[:] += 0.3 * rng.normal(size=c.U.size)
    if shooting == "multiple":
        c.X[:] += 0.05 * rng.normal(size=c.X.shape)
        c.LMD[:] += 0.05 * rng.normal(size=c.LMD.shape)
    core, lin = c._core, c._linear
    T = core.horizon_length(t, c.horizon.T_f, c.horizon.alpha)
    Tdot = core.horizon_rate(t, c.horizon.T_f, c.horizon.alpha)
    return c, x, t, T, Tdot, lin, rng


def test_lean_single_exact_sweep_equals_the_general_sweep():
    c, x, t, T, Tdot, lin, rng = _base_point("single", "exact")
    sh = c.problem.core("shooting")
    N, n = c.N, c.U.size
    ws, _ = lin.carve(c._W, N)
    X, LMD = c._X, c._LMD
    sh.F_store(c.U, x, t, T, c.p, X, LMD, c._K, ws[0], ws[1], ws[2].reshape(n))
    dz, dx0 = rng.normal(size=n), rng.normal(size=c.nx)
    for s, cu in ((1.0, 1.0), (0.0, 0.0)):
        ref, out = np.zeros(n), np.zeros(n)
        lin.sweep(dz, dx0, s, Tdot, T, cu, 0.0, 0.8, t, c.U, X, LMD, c._K, c.p, ws, c._D[0], c._D[1], ref)
        D_ref = c._D.copy()
        lin.sweep_single_exact(dz, dx0, s, Tdot, T, cu, 0.8, t, c.U, X, LMD, c._K, c.p, ws, c._D[0], c._D[1], out)
        np.testing.assert_allclose(out, ref, rtol=1e-13, atol=1e-13 * np.abs(ref).max())
        np.testing.assert_allclose(c._D, D_ref, rtol=1e-13, atol=1e-13 * np.abs(D_ref).max())


def test_store_and_sweep_is_the_prediction_then_the_forcing_sweep():
    """single/exact's one-pass forcing equals ``F_store`` followed by ``sweep_single_exact``
    (``s = 1``, ``cu = 1``): the prediction, H_z, the stage cache and the sweep's rates and rows,
    to rounding (the compiler may fuse the multiply-adds of the joined loops differently)."""
    c, x, t, T, Tdot, lin, rng = _base_point("single", "exact")
    sh = c.problem.core("shooting")
    N, n, nx, zeta = c.N, c.U.size, c.nx, 0.8
    ws, _ = lin.carve(c._W, N)
    dz, dx0 = rng.normal(size=n), rng.normal(size=nx)
    X, LMD, ref = np.zeros((N + 1, nx)), np.zeros((N + 1, nx)), np.zeros(n)
    sh.F_store(c.U, x, t, T, c.p, X, LMD, c._K, ws[0], ws[1], ws[2].reshape(n))
    RU_ref, K_ref = ws[2].copy(), c._K.copy()
    lin.sweep_single_exact(dz, dx0, 1.0, Tdot, T, 1.0, zeta, t, c.U, X, LMD, c._K, c.p, ws, c._D[0], c._D[1], ref)
    D_ref = c._D.copy()
    c._D[:], ws[2][:], c._K[:] = np.nan, np.nan, np.nan
    X2, LMD2, out = np.full_like(X, np.nan), np.full_like(LMD, np.nan), np.zeros(n)
    lin.store_and_sweep(dz, dx0, Tdot, T, zeta, t, x, c.U, X2, LMD2, c._K, c.p, ws, c._D[0], c._D[1], out)
    for got, want in ((X2, X), (LMD2, LMD), (ws[2], RU_ref), (c._K, K_ref), (c._D, D_ref), (out, ref)):
        np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-13 * max(1.0, np.abs(want).max(initial=0.0)))


def test_differenced_G_of_multiple_shooting_equals_its_sensitivity_sweep():
    """At an inconsistent point (nonzero state and costate residuals), the forward difference of
    multiple shooting's G along (dz, dx0, dt = 1), with G keeping (1 - h zeta) times the
    residuals, is the exact sweep with the residual terms: the H_z rows (plus zeta RU) and the
    state and costate rates, to O(h). The fd and exact variants solve the same system."""
    c, x, t, T, Tdot, lin, rng = _base_point("multiple", "exact")
    msh = c.problem.core("multiple")
    N, n, zeta = c.N, c.U.size, 0.8
    ws, _ = lin.carve(c._W, N)
    FI, HXI, RU, RX, RL, PX = ws[:6]
    c.X[0] = x
    msh.residuals(t, T, c.U, c.X, c.LMD, c.p, c._K, FI, HXI, RU, RX, RL, PX)
    assert np.abs(RX).max() > 1e-2 and np.abs(RL).max() > 1e-2
    dz, dx0 = rng.normal(size=n), rng.normal(size=c.nx)
    exact = np.zeros(n)
    lin.sweep(dz, dx0, 1.0, Tdot, T, 1.0, 1.0, zeta, t, c.U, c.X, c.LMD, c._K, c.p, ws, c._D[0], c._D[1], exact)
    D = c._D.copy()
    RU0 = RU.reshape(n).copy()
    for h in (1e-5, 1e-6):
        Xs, Ls, out = np.zeros_like(c.X), np.zeros_like(c.LMD), np.zeros(n)
        T1 = c._core.horizon_length(t + h, c.horizon.T_f, c.horizon.alpha)
        msh.G(c.U + h * dz, x + h * dx0, t + h, T1, c.p, RX, RL, 1.0 - h * zeta, Xs, Ls, c._K, np.zeros(c.nx), out)
        fd = (out - RU0) / h + zeta * RU0
        tol = 50 * h
        np.testing.assert_allclose(fd, exact, rtol=tol, atol=tol * np.abs(exact).max())
        np.testing.assert_allclose((Xs - c.X) / h, D[0], rtol=tol, atol=tol * np.abs(D[0]).max())
        np.testing.assert_allclose((Ls - c.LMD) / h, D[1], rtol=tol, atol=tol * np.abs(D[1]).max())


def _carved_sums(core):
    scratch = core.scratch

    @njit
    def probe(S):
        cfg, U, dU, p, xl, XU, LMDU, X, LMD, V, Hm, vecs, small, xs, D, W, K = scratch(S)
        return [cfg.sum(), U.sum(), dU.sum(), p.sum(), xl.sum(), XU.sum(), LMDU.sum(), X.sum(), LMD.sum(), V.sum(), Hm.sum(),
                vecs.sum(), small.sum(), xs.sum(), D.sum(), W.sum(), K.sum()]

    return probe


def _public_and_scratch(c):
    return (c._cfg, c.U, c.dU, c.p, c._xl, c.X, c.LMD, c._X, c._LMD, c._V, c._Hm, c._vecs, c._small, c._xs, c._D, c._W,
            c._K)


def test_scratch_buffer_layout_and_rebinding():
    """The solution, its rate, the parameters, multiple shooting's unknowns and every scratch
    array are views of one flat buffer, carved alike by Python and the compiled entries;
    set_grid rebuilds it with the same settings and parameters; assigning a public array copies
    into the buffer (the next update reads it), with its shape checked."""
    ocp = rigid_body()
    c = smp.CGMRES(ocp, smp.Horizon(3.0, 1.0), smp.SolverSettings(N=10, kmax=4, shooting="multiple"),
                   params={"m": 123.0})
    for a in _public_and_scratch(c):
        assert a.size == 0 or np.shares_memory(a, c._S)
    assert c._K.shape == (10, 0)  # explicit dynamics: no stage cache
    assert c._V.shape == (5, 10 * c.nuc) and c._D.shape == (2, 11, c.nx)
    cfg, p = c._cfg.copy(), c.p.copy()
    assert p[ocp.param_names.index("m")] == 123.0
    c.set_grid(N=16, kmax=6)
    np.testing.assert_array_equal(c._cfg, cfg)
    np.testing.assert_array_equal(c.p, p)
    # multiple/fd keeps the trajectories of its kmax Krylov products after the sweep workspace
    store = c.problem.core("multiple").trajectory_store_size(16, 6)
    assert store == 2 * 6 * 17 * c.nx
    assert c._V.shape == (7, 16 * c.nuc) and c._W.size == c._linear.workspace_size(16) + store
    assert c._linear.carve(c._W, 16)[1] == c._linear.workspace_size(16)  # the compiled carving's size
    assert c.U.shape == (16 * c.nuc,) and c.X.shape == (17, c.nx)
    # the compiled carving reads the same layout: fill every view with its index, read back
    views = _public_and_scratch(c)
    for k, a in enumerate(views):
        a[...] = k + 1.0
    assert _carved_sums(c._core)(c._S) == [float((k + 1) * a.size) for k, a in enumerate(views)]
    x = np.array([3.0, 0.4])
    c.init(0.0, x)
    U = c.U.copy()
    c.U = U + 0.5  # assigning the solution: copied into the buffer, the next update reads it
    assert np.shares_memory(c.U, c._S) and np.array_equal(c.U, U + 0.5)
    c.update(0.0, x)
    assert not np.array_equal(c.U, U + 0.5)
    # the last state is the buffer's copy of x, not the caller's array
    assert np.array_equal(c._x_last, x) and np.shares_memory(c._x_last, c._S)
    x[0] = 99.0
    assert c._x_last[0] == 3.0
    with pytest.raises(ValueError, match="finite"):
        c.update(0.01, [np.nan, 0.4])
    assert c._x_last[0] == 3.0  # a rejected state is not kept
    c.p = p  # likewise the parameters
    np.testing.assert_array_equal(c.p, p)
    with pytest.raises(ValueError, match=r"U: expected shape \(96,\), got \(3,\)"):
        c.U = np.zeros(3)
    with pytest.raises(ValueError, match="p: expected shape"):
        c.p = np.zeros(1)


@pytest.mark.parametrize("residual_limit", [1e9, 1e-12])
def test_supervisor_reads_plain_stats_like_any_stats(residual_limit):
    """The supervisor's attribute fast path for UpdateStats and its general reading of any
    controller's stats decide alike (healthy updates, and a residual beyond the limit)."""
    from spacempc.solver.base import UpdateStats
    from spacempc.solver.supervisor import Supervisor

    class Generic(UpdateStats):
        pass

    ocp = rigid_body()
    sups = []
    for generic in (False, True):
        c = smp.CGMRES(ocp, smp.Horizon(3.0, 1.0), smp.SolverSettings(N=10))
        sup = Supervisor(c, residual_limit=residual_limit, reinit=False)
        sup.init(0.0, [3.0, 0.4])
        if generic:
            c.stats = Generic()
        sups.append(sup)
    x = np.array([3.0, 0.4])
    for k in range(20):
        us = [sup.update(0.01 * k, x) for sup in sups]
        np.testing.assert_array_equal(us[0], us[1])
        a, b = sups[0].stats, sups[1].stats
        assert (a.status, a.reason, a.residual, a.iterations) == (b.status, b.reason, b.residual, b.iterations) \
            or (a.status == b.status == "failed" and a.reason == b.reason)
        x = x + 0.01 * np.array([x[1], us[0].sum() / 90.0])
    assert sups[0].stats.status == ("ok" if residual_limit > 1 else "failed")


def test_flat_view_is_the_whole_array_in_order():
    """views.flat: a C-contiguous array of 1 to 3 dimensions as one borrowed vector (row-major
    order, writes reach the array); other arrays are refused at compile time."""
    from spacempc.solver.core.views import flat

    @njit
    def scaled_copy(A, out):
        v = flat(A)
        for i in range(v.shape[0]):
            out[i] = v[i]
            v[i] *= 2.0

    for shape in [(7,), (3, 4), (2, 3, 5)]:
        A = np.arange(float(np.prod(shape))).reshape(shape) + 1.0
        out = np.zeros(A.size)
        ref = A.copy()
        scaled_copy(A, out)
        np.testing.assert_array_equal(out, ref.ravel())
        np.testing.assert_array_equal(A, 2.0 * ref)
    with pytest.raises(TypingError, match="flat: expected a C-contiguous float64"):
        scaled_copy(np.zeros((4, 4))[:, ::2], np.zeros(8))


def _first_run_probe_ocp():
    """A problem of its own (so its package's dispatchers start empty in this process): a box-
    bounded double integrator."""
    ocp = smp.OCP("first_run_probe")
    x1, x2 = ocp.states("x1 x2", units="m m/s")
    (u,) = ocp.inputs("u", units="N")
    ocp.dynamics = [x2, u - 0.1 * x2]
    ocp.stage_cost = (x1 - 1.0) ** 2 / 2 + x2**2 / 2 + u**2 / 20
    ocp.terminal_cost = (x1 - 1.0) ** 2 + x2**2
    ocp.bound_input(u, -1.0, 1.0, dummy_weight=0.01)
    return ocp


def test_a_first_run_compiles_only_what_the_update_needs():
    """First-run compile cost (issue 13): the multiple-shooting update, its initialisation and the
    plant compile each function once, with one signature; the update bodies and the workspace
    carving are inlined into the entry (no library of their own), and multiple/fd starts its
    unknowns with the G its update compiles, not with F."""
    ocp = _first_run_probe_ocp()
    c = smp.CGMRES(ocp, smp.Horizon(1.0, 1.0), smp.SolverSettings(N=8, kmax=3, shooting="multiple"))
    x = np.array([0.0, 0.0])
    c.init(0.0, x)
    u = c.update(0.0, x)
    smp.RK4Plant(c.problem).step(0.0, x, u, 0.01)
    pkg = c._core.__name__.rsplit(".", 1)[0]
    compiled = {}
    for name in ("cgmres", "multiple", "linear", "shooting", "integrate", "problem"):
        mod = sys.modules[f"{pkg}.{name}"]
        for attr, obj in vars(mod).items():
            if getattr(obj, "__module__", None) == mod.__name__ and hasattr(obj, "overloads"):
                compiled[f"{name}.{attr}"] = len(obj.overloads)
    assert compiled["multiple.step_fd"] == 1 and compiled["integrate.rk4_into"] == 1
    assert {k: v for k, v in compiled.items() if v > 1} == {}  # no function compiled twice
    for inlined in ("multiple.update_fd", "multiple.krylov_G", "linear.carve", "cgmres.update", "cgmres.krylov_solve"):
        assert compiled[inlined] == 0, inlined
    assert compiled["shooting.F"] == 0  # the start of the unknowns used G
