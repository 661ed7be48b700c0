"""Compiler flags shared by every numba kernel of spacempc.

Fast-math without ``nnan``/``ninf``: reassociation and contraction let LLVM vectorise the
sweeps and dot products, while NaN and infinity checks (solver failure detection) stay valid.
"""

FASTMATH = {"reassoc", "contract", "arcp", "nsz", "afn"}
