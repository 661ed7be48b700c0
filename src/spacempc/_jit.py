"""Compiler flags shared by every numba kernel of spacempc.

Fast-math without ``reassoc``, ``nnan`` and ``ninf``:

* ``contract`` (fused multiply-add), ``arcp`` (reciprocals), ``nsz`` (signed zeros) and ``afn``
  (approximate functions) give the speed of fast-math on the generated straight-line kernels.
* ``reassoc`` is left out because it made results depend on *where* the machine code came from:
  LLVM reassociates sums differently once kernels are inlined into a fresh compile than in the
  code that numba loads back from its disk cache, so a closed loop run by the process that
  compiled the kernels differed (by ~1e-9 from the first samples, enough to flip a cart-pole
  swing-up) from the same run in any later process. Without it a run is bit-identical whether
  its kernels were just compiled or loaded from the cache (``tests/test_reproducible.py``).
* ``nnan`` and ``ninf`` are left out so that the NaN and infinity checks (solver failure
  detection) stay valid.
"""

FASTMATH = {"contract", "arcp", "nsz", "afn"}
