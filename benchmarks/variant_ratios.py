"""Each C/GMRES variant's compiled update over single/fd's, in one process, finely interleaved.

The VM this project runs on changes speed by about 2x from one phase to the next, within
seconds; timings of one variant after another then compare phases, not variants. Here every
variant's controller is built in one process and brought to the same closed-loop state (300
samples of the scenario with ideal actuators and the RK4 plant, from its initial state); then
``--rounds`` rounds each time every variant's compiled entry ``step(t, x, S)`` for ``--reps``
calls on a fresh copy of its buffer (the copying timed alone and subtracted; CPU time,
``time.thread_time``). The table gives the median over rounds of the time per update and of its
ratio to the same round's single/fd: a ratio measured within each round.

To compare two commits, run it with each one's sources on ``PYTHONPATH`` (and its own
``SPACEMPC_CACHE_DIR``) and compare the ratio columns. Not a timed test: it measures.

Run: ``python benchmarks/variant_ratios.py --scenarios direct,cooperative --N 50`` (about a
minute with cached kernels; ``planar_cooperative`` takes a few minutes with ``--reps 10``).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from numba import njit

import spacempc as smp
from profile_update import _build  # the controller at a closed-loop state (300 samples)

VARIANTS = ["single/fd", "single/exact", "multiple/fd", "multiple/exact"]


@njit
def _run(step, n, t, x, S0, S):
    for _ in range(n):
        S[:] = S0
        step(t, x, S)


@njit
def _copy_only(n, S0, S):
    for _ in range(n):
        S[:] = S0


def case(ctrl, x, t):
    """``(step, t, x, S0, S)``: a controller's compiled entry at ``(t, x)`` with its buffer
    (``S0``) and a working copy, called once (compiled) for :func:`interleaved_us`."""
    S0, S = ctrl._S.copy(), ctrl._S.copy()
    _run(ctrl._step, 1, t, x, S0, S)
    _copy_only(1, S0, S)
    return ctrl._step, t, x, S0, S


def interleaved_us(cases, reps: int, rounds: int) -> np.ndarray:
    """CPU µs per compiled update, ``(rounds, len(cases))``: each round times ``reps`` updates of
    every case on fresh copies of its buffer (the copying timed alone and subtracted)."""
    rows = []
    for _ in range(rounds):
        row = []
        for step, t, x, S0, S in cases:
            t0 = time.thread_time()
            _run(step, reps, t, x, S0, S)
            a = time.thread_time() - t0
            t0 = time.thread_time()
            _copy_only(reps, S0, S)
            row.append((a - (time.thread_time() - t0)) / reps)
        rows.append(row)
    return np.array(rows) * 1e6


def ratios(name: str, variants: list[str], N: int, reps: int, rounds: int):
    """Median µs per compiled update and median per-round ratio to ``variants[0]``."""
    rows = interleaved_us([case(*_build(name, v, N)) for v in variants], reps, rounds)
    return np.median(rows, axis=0), np.median(rows / rows[:, :1], axis=0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default="direct,cooperative")
    ap.add_argument("--variants", default=",".join(VARIANTS), help="the first is the reference (default single/fd)")
    ap.add_argument("--N", default="50", help="horizon grid sizes, comma separated (default 50)")
    ap.add_argument("--reps", type=int, help="updates per variant and round (default 20000 / N)")
    ap.add_argument("--rounds", type=int, default=41)
    a = ap.parse_args(argv)
    variants = a.variants.split(",")
    print(f"Compiled update, CPU µs (median over {a.rounds} interleaved rounds) and its ratio to {variants[0]} "
          f"(median of the per-round ratios); spacempc from {smp.__file__.rsplit('/src/', 1)[0]}.\n")
    print("| scenario | N | " + " | ".join(variants) + " |")
    print("|---|---|" + "---|" * len(variants))
    for name in a.scenarios.split(","):
        for N in (int(v) for v in a.N.split(",")):
            med, rat = ratios(name, variants, N, a.reps or max(5, 20000 // N), a.rounds)
            print(f"| {name} | {N} | " + " | ".join(f"{m:.2f} ({q:.3f}x)" for m, q in zip(med, rat)) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
