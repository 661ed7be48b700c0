#!/usr/bin/env python
"""The IR kernels of the single-shooting sweeps (``f_keep`` + ``hxhu_kept``) compiled with two
sets of fast-math flags, timed side by side in one process.

Both sets compile the same generated bodies through ``spacempc._implicit.ir_kernel``:
``FASTMATH`` (numba's kernels) and ``IR_FASTMATH`` (``FASTMATH`` plus ``reassoc``, what the
implicit models ship). A compiled loop calls one stage's pair ``n`` times at a random state; the
two sets alternate over ``--rounds`` rounds (``time.thread_time``), so the VM's alternating speed
hits both alike. Prints the medians and the median of the paired ratios.

    python benchmarks/kernel_flags_ab.py planar_cooperative      # ~1 min with cached kernels
    python benchmarks/kernel_flags_ab.py servicer2               # the 2-link servicer
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def _pair(mod, flags, tag):
    from numba import types

    from spacempc._implicit import LazyKernel, ir_kernel

    kernels = []
    for name, args in (("f_keep", ("t", "x", "u", "p", "out", "keep")),
                       ("hxhu_kept", ("t", "x", "u", "lmd", "p", "keep", "hx", "hu"))):
        ir = ir_kernel(name, args, getattr(mod, f"_{name}_body"), tuple(sorted(flags)),
                       getattr(mod, f"_{name}_pre"), getattr(mod, f"_{name}_derived"))
        ns = {"ir": ir}
        exec(f"def c_{name}({', '.join(args)}):\n    ir({', '.join(args)})", ns)
        sig = types.void(*[types.float64 if a == "t" else types.uint64 for a in args])
        k = LazyKernel(f"spacempc_flags_ab_{tag}_{name}", ns[f"c_{name}"], sig, 3, None, cache=False)
        k.ensure()
        kernels.append(k.call)
    return kernels


def _loop(fk, hk):
    from numba import njit

    from spacempc._implicit import address

    @njit
    def loop(n, t, x, u, lmd, p, out, keep, hx, hu):
        s = 0.0
        for _ in range(n):
            fk(t, address(x), address(u), address(p), address(out), address(keep))
            hk(t, address(x), address(u), address(lmd), address(p), address(keep), address(hx), address(hu))
            x[0] += 1e-9 * out[0]
            s += hu[0]
        return s

    return loop


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("system", help="a scenario with implicit dynamics (planar_cooperative, ...) or servicer1..3")
    ap.add_argument("--rounds", type=int, default=30)
    a = ap.parse_args(argv)
    from spacempc import scenario as sc
    from spacempc._jit import FASTMATH, IR_FASTMATH
    from spacempc.codegen import compile_ocp

    if a.system.startswith("servicer"):
        from spacempc.multibody.examples import servicer_ocp

        ocp = servicer_ocp(int(a.system[8:])).ocp
    else:
        ocp = sc.build_ocp(sc.load(a.system, []))
    prob = compile_ocp(ocp)
    mod = prob.problem
    if not getattr(mod, "NK", 0):
        raise SystemExit(f"{a.system}: not an implicit model (no stage cache kernels)")
    loops = {tag: _loop(*_pair(mod, flags, tag)) for tag, flags in (("FASTMATH", FASTMATH), ("IR_FASTMATH", IR_FASTMATH))}
    rng = np.random.default_rng(0)
    p = prob.params()
    x, u, lmd = 0.1 * rng.normal(size=ocp.nx), np.abs(rng.normal(size=ocp.nuc)) + 0.5, rng.normal(size=ocp.nx)
    bufs = dict(out=np.empty(ocp.nx), keep=np.empty(mod.NK), hx=np.empty(ocp.nx), hu=np.empty(ocp.nuc))
    for loop in loops.values():
        loop(10, 0.1, x.copy(), u, lmd, p, **bufs)
    n = 4000 if ocp.nx > 20 else 20000
    ns = {tag: [] for tag in loops}
    for r in range(a.rounds):
        for tag in (list(loops) if r % 2 else list(loops)[::-1]):
            t0 = time.thread_time()
            loops[tag](n, 0.1, x.copy(), u, lmd, p, **bufs)
            ns[tag].append((time.thread_time() - t0) / n * 1e9)
    old, new = np.array(ns["FASTMATH"]), np.array(ns["IR_FASTMATH"])
    print(f"{a.system}: f_keep + hxhu_kept per stage, {a.rounds} interleaved rounds of {n} calls\n")
    print("| flags | median ns |")
    print("|---|---|")
    print(f"| FASTMATH | {np.median(old):.0f} |")
    print(f"| IR_FASTMATH (+ reassoc) | {np.median(new):.0f} |")
    print(f"\nmedian of the paired ratios IR_FASTMATH / FASTMATH: {np.median(new / old):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
