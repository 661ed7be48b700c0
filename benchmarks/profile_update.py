"""Where one C/GMRES update goes: CPU time of its compiled pieces, per variant, in one process.

For a scenario (ideal actuators, the RK4 plant) each variant runs 300 closed-loop samples to
reach a realistic state; then the pieces of its compiled update are timed in compiled loops
(``time.thread_time``, median of 7 repeats of ``--reps`` calls):

* ``update``: the whole compiled update (``step_fd``, ``step_single_exact`` or
  multiple shooting's ``step_fd``/``step_exact``) on copies of the same state, the copying subtracted;
* ``F``: one single-shooting evaluation of the optimality function (forward and backward sweep);
* ``arnoldi x kmax``: ``gmres_start`` and ``kmax`` Arnoldi steps with Givens rotations on vectors
  of ``N * nuc`` entries (the Krylov size of every variant);
* multiple shooting only: ``residuals`` (``f``, ``H_x``, ``H_z`` and the state and costate
  residuals at the unknowns, once per update) and one evaluation of ``G`` (``fd``: ``kmax + 1``
  per update) or one sensitivity sweep with the residual terms (``exact``: 2 per update, beside
  ``kmax`` sweeps of single shooting).

The machine's timing is noisy and, on a shared VM, bimodal from one process to the next: run it
two or three times and compare processes, not single numbers. Not a timed test: it measures.

Run: ``python benchmarks/profile_update.py --scenario direct --N 50``.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from numba import njit

import spacempc as smp
from spacempc import scenario as sc
from spacempc.solver.gmres import arnoldi_givens, gmres_start

VARIANTS = ["single/fd", "single/exact", "multiple/fd", "multiple/exact"]


def _build(name, variant, N, warm=300):
    shoot, der = variant.split("/")
    if name.startswith("servicer"):  # servicer1..3: bench_multibody's servicer (its settings)
        from spacempc.multibody.examples import servicer_ocp
        ocp = servicer_ocp(int(name[8:])).ocp
        ctrl = smp.CGMRES(ocp, smp.Horizon(2.0, 1.0),
                          smp.SolverSettings(dt=0.01, N=N, kmax=5, shooting=shoot, derivatives=der))
        plant, x = smp.RK4Plant(ocp), np.zeros(ocp.nx)
        ctrl.init(0.0, x)
        for k in range(warm):
            u = ctrl.update(k * ctrl.dt, x)
            x = plant.step(k * ctrl.dt, x, u[None, :], ctrl.dt)
        return ctrl, x, warm * ctrl.dt
    s = sc.load(name, [f"solver.shooting={shoot}", f"solver.derivatives={der}", "actuator.kind=ideal",
                       f"solver.N={N}"])
    ocp = sc.build_ocp(s)
    ctrl = smp.CGMRES(ocp, sc.build_horizon(s), sc.build_settings(s))
    plant = smp.RK4Plant(ocp)
    x = np.array(s.task.x0, dtype=float)
    ctrl.init(0.0, x)
    for k in range(warm):
        u = ctrl.update(k * ctrl.dt, x)
        x = plant.step(k * ctrl.dt, x, u[None, :], ctrl.dt)
    return ctrl, x, warm * ctrl.dt


def _median_us(fn, reps, *args):
    fn(1, *args)
    out = []
    for _ in range(7):
        t0 = time.thread_time()
        fn(reps, *args)
        out.append((time.thread_time() - t0) / reps)
    return 1e6 * float(np.median(out))


def profile(name: str, variant: str, N: int, reps: int, pieces: bool = True) -> dict:
    """CPU microseconds per call of each piece of ``variant``'s update (see the module notes)."""
    ctrl, x, t = _build(name, variant, N)
    core = ctrl._core
    pkg = core.__name__.rsplit(".", 1)[0]
    lin, sh = sys.modules[pkg + ".linear"], sys.modules[pkg + ".shooting"]
    S, p = ctrl._S, ctrl.p
    U0, dU0, X0, L0 = ctrl.U.copy(), ctrl.dU.copy(), ctrl.X.copy(), ctrl.LMD.copy()
    multiple = variant.startswith("multiple")
    mode = (0 if variant.endswith("exact") else 1) if multiple else 0
    nuc, nu, nx, kmax = ctrl.nuc, ctrl.nu, ctrl.nx, ctrl.kmax
    step, scratch = ctrl._step, core.scratch
    msh = sys.modules[pkg + ".multiple"] if multiple else None
    hl, hr = core.horizon_length, core.horizon_rate
    carve, F, fprob = lin.carve, sh.F, sys.modules[pkg + ".problem"].f
    gstart, arnoldi = gmres_start, arnoldi_givens
    # the solution, its rate, the parameters and multiple shooting's unknowns: the buffer's prefix
    held = ctrl._LMDv.ctypes.data + ctrl._LMDv.nbytes - S.ctypes.data
    S0, m = S.copy(), held // S.itemsize

    @njit
    def run_update(n, copy_only, t, x, S0, S):
        for _ in range(n):
            S[:m] = S0[:m]
            if copy_only:
                continue
            step(t, x, S)

    @njit
    def run_F(n, t, x, U0, S, p):
        cfg, U, dU, pS, xl, XU, LMDU, X, LMD, V, Hm, vecs, small, xs, D, W, K = scratch(S)
        T = hl(t, cfg[0], cfg[1])
        for _ in range(n):
            F(U0, x, t, T, p, X, LMD, K, xs[2], vecs[0])

    nk = N * nuc

    @njit
    def run_arnoldi(n, U0, S):
        cfg, U, dU, pS, xl, XU, LMDU, X, LMD, V, Hm, vecs, small, xs, D, W, K = scratch(S)
        r = np.sin(np.arange(nk) + 1.0)
        w = np.empty(nk)
        for _ in range(n):
            gstart(r, V, small[2])
            for k in range(kmax):
                for i in range(nk):
                    w[i] = r[i] * (k + 1.0) + V[k, i]
                arnoldi(V, Hm, small[0], small[1], small[2], k, w, 0.0)

    out = {"update": _median_us(run_update, reps, False, t, x, S0, S) - _median_us(run_update, reps, True, t, x, S0, S),
           "sizes": f"nx {nx}, nuc {nuc}, nu {nu}, N {N}, kmax {kmax}"}
    if not pieces:
        return out
    out["F"] = _median_us(run_F, reps, t, x, U0, S, p)
    out[f"arnoldi x {kmax}"] = _median_us(run_arnoldi, reps, U0, S)
    if multiple:
        residuals, G, lsweep = msh.residuals, msh.G, lin.sweep

        @njit
        def run_piece(n, what, t, x, U0, dU0, X0, L0, S, p, mode):
            Nn = U0.shape[0] // nuc
            cfg, Ub, dUb, pS, xl, XU, LMDU, Xs, Ls, V, Hm, vecs, small, xs, D, W, K = scratch(S)
            h, zeta = cfg[2], cfg[3]
            ws, _ = carve(W, Nn)
            T, Tdot = hl(t, cfg[0], cfg[1]), hr(t, cfg[0], cfg[1])
            X, L, U = X0.copy(), L0.copy(), U0.copy()
            FI, HXI, RU, RX, RL, PX = ws[0], ws[1], ws[2], ws[3], ws[4], ws[5]
            residuals(t, T, U, X, L, p, K, FI, HXI, RU, RX, RL, PX)
            dx0 = xs[0]
            fprob(t, x, U[0:nuc], p, dx0)
            w = vecs[4]
            for _ in range(n):
                if what == 0:
                    residuals(t, T, U, X, L, p, K, FI, HXI, RU, RX, RL, PX)
                elif mode == 1:
                    G(U, x, t, T, p, RX, RL, 1.0 - h * zeta, Xs, Ls, K, xs[2], w)
                else:
                    lsweep(dU0, dx0, 1.0, Tdot, T, 1.0, 1.0, zeta, t, U, X, L, p, ws, D[0], D[1], w)

        out["residuals"] = _median_us(run_piece, reps, 0, t, x, U0, dU0, X0, L0, S, p, mode)
        out["G" if mode == 1 else "sweep"] = _median_us(run_piece, reps, 1, t, x, U0, dU0, X0, L0, S, p, mode)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="direct")
    ap.add_argument("--N", type=int, default=50)
    ap.add_argument("--reps", type=int, default=2000, help="calls per timed repeat (default 2000)")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--update-only", action="store_true", help="time only the whole compiled update")
    a = ap.parse_args(argv)
    rows = {v: profile(a.scenario, v, a.N, a.reps, not a.update_only) for v in a.variants.split(",")}
    keys = [k for k in dict.fromkeys(k for r in rows.values() for k in r) if k != "sizes"]
    first = next(iter(rows.values()))
    print(f"Scenario {a.scenario} ({first['sizes'].split(', nu ')[0]}), N = {a.N}; CPU µs per call, median of 7 "
          f"repeats of {a.reps} calls; ratio = update / single/fd's.\n")
    print("| variant | " + " | ".join(keys) + " | ratio |")
    print("|---|" + "---|" * (len(keys) + 1))
    base = rows.get("single/fd", first)["update"]
    for v, r in rows.items():
        cells = [f"{r[k]:.2f}" if k in r else "" for k in keys]
        print(f"| {v} | " + " | ".join(cells) + f" | {r['update'] / base:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
