"""Compiler flags and the disk cache shared by every numba kernel of spacempc.

Fast-math without ``reassoc``, ``nnan`` and ``ninf``:

* ``contract`` (fused multiply-add), ``arcp`` (reciprocals), ``nsz`` (signed zeros) and ``afn``
  (approximate functions) give the speed of fast-math on the generated straight-line kernels.
* ``reassoc`` is left out because it made results depend on *where* the machine code came from:
  LLVM reassociates sums differently once kernels are inlined into a fresh compile than in the
  code that numba loads back from its disk cache, so a closed loop run by the process that
  compiled the kernels differed (by ~1e-9 from the first samples, enough to flip a cart-pole
  swing-up) from the same run in any later process. Without it a run is bit-identical whether
  its kernels were just compiled or loaded from the cache (``tests/test_reproducible.py``).
* The implicit models' LLVM IR kernels do use ``reassoc`` (:data:`IR_FASTMATH`): each is compiled
  on its own into a C callback that the solver calls through a pointer, never inlined into a caller, so
  there is no second compile that could regroup its sums differently. The same test checks a
  multibody model's cold and warm runs bit for bit.
* ``nnan`` and ``ninf`` are left out so that the NaN and infinity checks (solver failure
  detection) stay valid.

Where the machine code is cached
--------------------------------
Kernels generated for a problem live in a package whose folder name hashes the problem, the
generator, the solver core, these flags and the numba version (:mod:`spacempc.codegen`).
The few kernels defined in spacempc's own modules (:mod:`spacempc.solver.gmres`) are compiled
by :func:`njit_cached`, which caches them in :func:`kernel_cache_dir`, a folder of the same
cache root named by :data:`KERNEL_DIGEST` (it covers :data:`KERNEL_SOURCES`). numba itself
invalidates a cached function only when *its own* source file changes, so with its default
in-tree ``__pycache__`` a checkout whose flags changed here (or whose numba or Python changed
under the same files) loaded machine code compiled under the old flags, and computed different
bits (``tests/test_reproducible.py``).
"""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

FASTMATH = {"contract", "arcp", "nsz", "afn"}

#: Flags of the implicit models' LLVM IR kernels (:func:`spacempc._implicit.ir_kernel`):
#: :data:`FASTMATH` and ``reassoc``. These kernels are compiled standalone, each from its own IR
#: into a C callback (``cfunc``) that the solver calls through a pointer and never inlines, so the machine
#: code a process just compiled is the one it caches, and a rerun computes the same bits
#: (``tests/test_reproducible.py`` checks a multibody model cold and warm). ``reassoc`` lets LLVM
#: regroup their long sums of products: ``f_keep`` + ``hxhu_kept`` ran ~2 % faster (0.98x on
#: ``planar_cooperative``, 0.97-0.99x on the 2-link servicer; both flag sets compiled in one
#: process, 30 interleaved rounds; docs/decisions.md).
IR_FASTMATH = FASTMATH | {"reassoc"}

__all__ = ["FASTMATH", "IR_FASTMATH", "KERNEL_DIGEST", "KERNEL_SOURCES", "cache_root", "kernel_cache_dir", "njit_cached"]


def cache_root() -> Path:
    """Root of spacempc's kernel cache: ``$SPACEMPC_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/spacempc``, else ``~/.cache/spacempc``."""
    env = os.environ.get("SPACEMPC_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg).expanduser() if xdg else Path.home() / ".cache") / "spacempc"


#: Sources that the :func:`njit_cached` kernels compile in besides their own file (numba checks
#: only that one): these flags and the borrowed views GMRES reads its Krylov rows through.
KERNEL_SOURCES = ("_jit.py", "solver/core/views.py")


def _kernel_digest() -> str:
    """Hash of everything that shapes the machine code of the package-level kernels beyond their
    own source file: :data:`KERNEL_SOURCES`, numba, llvmlite and the Python build."""
    import llvmlite
    import numba

    here = Path(__file__).parent
    h = hashlib.sha256()
    for rel in KERNEL_SOURCES:
        h.update((here / rel).read_bytes())
    for part in (numba.__version__, llvmlite.__version__, sys.version):
        h.update(part.encode())
    return h.hexdigest()[:12]


KERNEL_DIGEST = _kernel_digest()


def kernel_cache_dir() -> Path:
    """Folder where :func:`njit_cached` kernels are cached (under :func:`cache_root` at import)."""
    return _KERNEL_DIR


_KERNEL_DIR = cache_root() / f"numba_kernels_{KERNEL_DIGEST}"


def njit_cached(**options):
    """``numba.njit(cache=True, fastmath=FASTMATH, **options)``, cached in :func:`kernel_cache_dir`.

    numba picks a function's cache folder when it is decorated, from ``numba.config.CACHE_DIR``;
    it is set to the digest-named folder for that moment only, so user code that uses numba is
    not affected. Where that folder cannot be created the kernel is compiled in every process
    instead (never loaded from a cache that might be stale).
    """
    from numba import config, njit

    try:
        _KERNEL_DIR.mkdir(parents=True, exist_ok=True)
        writable = os.access(_KERNEL_DIR, os.W_OK)
    except OSError:
        writable = False

    def wrap(func):
        if not writable:
            return njit(cache=False, fastmath=FASTMATH, **options)(func)
        saved = config.CACHE_DIR
        config.CACHE_DIR = str(_KERNEL_DIR)
        try:
            return njit(cache=True, fastmath=FASTMATH, **options)(func)
        finally:
            config.CACHE_DIR = saved

    return wrap
