"""Matrix-free GMRES(kmax) with modified Gram–Schmidt and Givens rotations.

The vector work is vectorised by hand (:func:`_partial_sums8`, :func:`_axpy_partial_sums8`):
dot products keep eight partial sums, four lanes at a time, and each subtraction of
Gram–Schmidt is fused with the next dot product in one pass, with the bits of the plain loops.

The building blocks are compiled (numba, cached by :func:`spacempc._jit.njit_cached`) and
problem independent: the continuation update (:mod:`spacempc.solver.core.cgmres`) drives them
with its finite-difference operator, and :func:`gmres` drives them with any Python or dense
operator (tests, users). Dot products borrow the Krylov rows (:func:`.core.views.row`).

Happy breakdown: when the Krylov space becomes invariant (``||w|| <= breakdown_tol * beta``)
the current iterate is already the exact solution in that space; iteration stops there without
dividing by (nearly) zero, and a zero initial residual returns the initial guess unchanged
(which is then the exact solution, not a stall).
"""

from __future__ import annotations

import math

import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.core.errors import TypingError
from numba.extending import intrinsic
from numba.np.arrayobj import make_array

from .._jit import njit_cached
from .core.views import row

__all__ = ["gmres", "gmres_start", "arnoldi_givens", "gmres_combine"]


def _check_vectors(name, *vs):
    for v in vs:
        if not (isinstance(v, types.Array) and v.dtype == types.float64 and v.ndim == 1 and v.layout == "C"):
            raise TypingError(f"{name}: expected C-contiguous float64 vectors, got {', '.join(map(str, vs))}")


def _lanes8(context, builder, m, step):
    """Emit ``for i in range(0, m, 8)`` with two ``<4 x double>`` accumulators (lanes 0-3 and
    4-7 of the eight partial sums); ``step(j, acc)`` emits the work on entries ``j .. j + 3``
    and returns the new accumulator. Returns the eight sums as scalars."""
    v4 = ir.VectorType(ir.DoubleType(), 4)
    intp = context.get_value_type(types.intp)
    acc = [cgutils.alloca_once_value(builder, ir.Constant(v4, [0.0] * 4)) for _ in range(2)]
    with cgutils.for_range_slice(builder, ir.Constant(intp, 0), m, ir.Constant(intp, 8), intp=intp) as (i, _):
        for h in range(2):
            j = builder.add(i, ir.Constant(intp, 4 * h))
            builder.store(step(j, builder.load(acc[h])), acc[h])
    i32 = ir.IntType(32)
    return [builder.extract_element(builder.load(acc[h]), ir.Constant(i32, k)) for h in range(2) for k in range(4)]


def _vector_ops(builder):
    """``(load(A, j), store(value, A, j), fma, <4 x double>)``: entries ``j .. j + 3`` of an
    array's data, and ``llvm.fmuladd`` on four lanes."""
    v4 = ir.VectorType(ir.DoubleType(), 4)
    pv4 = v4.as_pointer()
    fma = cgutils.get_or_insert_function(builder.module, ir.FunctionType(v4, [v4, v4, v4]), "llvm.fmuladd.v4f64")

    def load(A, j):
        return builder.load(builder.bitcast(builder.gep(A.data, [j]), pv4), align=8)

    def store(value, A, j):
        builder.store(value, builder.bitcast(builder.gep(A.data, [j]), pv4), align=8)

    return load, store, fma, v4


@intrinsic
def _partial_sums8(typingctx, a, b, m):
    """The eight partial sums ``s_l = sum a[i + l] b[i + l]`` over ``i = 0, 8, ..., m - 8`` of
    two C-contiguous float64 vectors (``m`` a multiple of 8, at most their length), each a chain
    of fused multiply-adds, computed four lanes at a time.

    LLVM does not vectorise the eight scalar running sums of :func:`_dot` by itself (its
    superword vectoriser leaves loop-carried sums alone), so this emits the vector code: two
    ``<4 x double>`` accumulators, lanes 0-3 and 4-7, each lane the same chain of
    ``llvm.fmuladd`` that a scalar ``s += a * b`` is under ``contract`` fast-math. Every lane
    sees the same operations in the same order as the scalar code, so the bits are the same
    (``tests/test_gmres.py`` compares them)."""
    _check_vectors("_partial_sums8", a, b)
    sig = types.UniTuple(types.float64, 8)(a, b, types.intp)

    def codegen(context, builder, sig, args):
        A = make_array(sig.args[0])(context, builder, value=args[0])
        B = make_array(sig.args[1])(context, builder, value=args[1])
        load, _, fma, _ = _vector_ops(builder)
        sums = _lanes8(context, builder, args[2], lambda j, acc: builder.call(fma, [load(A, j), load(B, j), acc]))
        return context.make_tuple(builder, sig.return_type, sums)

    return sig, codegen


def _axpy_sums_codegen(self_dot):
    def codegen(context, builder, sig, args):
        s = args[0]
        V = make_array(sig.args[1])(context, builder, value=args[1])
        W = make_array(sig.args[2])(context, builder, value=args[2])
        B = None if self_dot else make_array(sig.args[3])(context, builder, value=args[3])
        load, store, fma, v4 = _vector_ops(builder)
        # -s in every lane
        ms = builder.fneg(s)
        msv = ir.Constant(v4, ir.Undefined)
        for k in range(4):
            msv = builder.insert_element(msv, ms, ir.Constant(ir.IntType(32), k))

        def step(j, acc):
            wn = builder.call(fma, [msv, load(V, j), load(W, j)])  # w - s v, one rounding
            store(wn, W, j)
            return builder.call(fma, [wn, wn if self_dot else load(B, j), acc])

        sums = _lanes8(context, builder, args[-1], step)
        return context.make_tuple(builder, sig.return_type, sums)

    return codegen


@intrinsic
def _axpy_partial_sums8(typingctx, s, v, w, b, m):
    """``w[:m] -= s v[:m]`` and, in the same pass, :func:`_partial_sums8` of the updated ``w``
    and ``b``: one step of modified Gram-Schmidt fused with the next one's dot product. Each
    entry of ``w`` gets the fused multiply-add of the plain loop ``w[i] -= s * v[i]`` (under
    ``contract``), and each partial sum the same chain as :func:`_partial_sums8` on the updated
    ``w``, so the bits are those of the two loops one after the other."""
    _check_vectors("_axpy_partial_sums8", v, w, b)
    return types.UniTuple(types.float64, 8)(types.float64, v, w, b, types.intp), _axpy_sums_codegen(False)


@intrinsic
def _axpy_norm_sums8(typingctx, s, v, w, m):
    """:func:`_axpy_partial_sums8` with ``b`` the updated ``w`` itself (the squared norm)."""
    _check_vectors("_axpy_norm_sums8", v, w)
    return types.UniTuple(types.float64, 8)(types.float64, v, w, types.intp), _axpy_sums_codegen(True)


@njit_cached(inline="always")
def _dot(a, b):
    """``a . b`` with eight interleaved partial sums (:func:`_partial_sums8`), combined pairwise.

    A single running sum is a chain of dependent fused multiply-adds, latency-bound at one term
    per 4 cycles (fast-math ``reassoc``, which would let LLVM split it, is off: see
    :mod:`spacempc._jit`). Eight independent sums keep the FMA units busy, four lanes per
    instruction. The order is fixed by the source, so every compile gives the same bits."""
    n = a.shape[0]
    m = n - n % 8
    s0, s1, s2, s3, s4, s5, s6, s7 = _partial_sums8(a, b, m)
    for i in range(m, n):
        s0 += a[i] * b[i]
    return ((s0 + s1) + (s2 + s3)) + ((s4 + s5) + (s6 + s7))


@njit_cached()
def gmres_start(r, V, g):
    """``V[0] = r / ||r||``, ``g[0] = ||r||``; returns ``beta = ||r||``, or 0 when ``r`` is zero
    (the initial guess already solves the system) or not finite (nothing to iterate on)."""
    n = r.shape[0]
    beta = math.sqrt(_dot(r, r))
    if not (beta > 0.0) or not math.isfinite(beta):
        return 0.0
    inv = 1.0 / beta
    for i in range(n):
        V[0, i] = r[i] * inv
    g[0] = beta
    return beta


@njit_cached()
def arnoldi_givens(V, Hm, cs, sn, g, k, w, breakdown_tol):
    """Orthogonalise ``w = A V[k]`` against ``V[:k+1]``, store column ``k`` of the Hessenberg
    matrix ``Hm`` already rotated into upper triangular form, update the rotated right-hand side
    ``g``, and store ``V[k+1]`` unless the space is invariant.

    Returns ``True`` on a happy breakdown (``V[k+1]`` is not formed).
    ``|g[k+1]|`` is the residual norm of the least-squares solution with ``k+1`` vectors.
    """
    n = w.shape[0]
    m8 = n - n % 8
    # modified Gram-Schmidt, each subtraction fused with the next dot product (or the norm)
    s = _dot(w, row(V, 0))
    for j in range(k + 1):
        Hm[j, k] = s
        Vj = row(V, j)
        if j < k:
            Vn = row(V, j + 1)
            s0, s1, s2, s3, s4, s5, s6, s7 = _axpy_partial_sums8(s, Vj, w, Vn, m8)
            for i in range(m8, n):
                w[i] -= s * Vj[i]
                s0 += w[i] * Vn[i]
        else:
            s0, s1, s2, s3, s4, s5, s6, s7 = _axpy_norm_sums8(s, Vj, w, m8)
            for i in range(m8, n):
                w[i] -= s * Vj[i]
                s0 += w[i] * w[i]
        s = ((s0 + s1) + (s2 + s3)) + ((s4 + s5) + (s6 + s7))
    wn = math.sqrt(s)
    Hm[k + 1, k] = wn
    breakdown = wn <= breakdown_tol
    if not breakdown:
        inv = 1.0 / wn
        for i in range(n):
            V[k + 1, i] = w[i] * inv
    _givens(Hm, cs, sn, g, k)
    return breakdown


@njit_cached(inline="always")
def _givens(Hm, cs, sn, g, k):
    """Apply the previous rotations to column ``k`` of ``Hm``, form rotation ``k`` that zeroes
    ``Hm[k+1, k]``, and rotate the right-hand side ``g`` with it."""
    for j in range(k):
        a = Hm[j, k]
        b = Hm[j + 1, k]
        Hm[j, k] = cs[j] * a + sn[j] * b
        Hm[j + 1, k] = -sn[j] * a + cs[j] * b
    a = Hm[k, k]
    b = Hm[k + 1, k]
    r = math.hypot(a, b)
    if r == 0.0:
        cs[k] = 1.0
        sn[k] = 0.0
    else:
        cs[k] = a / r
        sn[k] = b / r
    Hm[k, k] = r
    Hm[k + 1, k] = 0.0
    g[k + 1] = -sn[k] * g[k]
    g[k] = cs[k] * g[k]


@njit_cached()
def gmres_combine(V, Hm, g, m, y, out):
    """``out += V[:m]' y`` with ``y`` solving the rotated triangular system ``Hm[:m,:m] y = g[:m]``.

    A zero pivot (a singular projected system) drops that direction instead of dividing by zero.
    """
    n = out.shape[0]
    for i in range(m - 1, -1, -1):
        s = g[i]
        for j in range(i + 1, m):
            s -= Hm[i, j] * y[j]
        d = Hm[i, i]
        y[i] = s / d if d != 0.0 else 0.0
    for j in range(m):
        yj = y[j]
        for i in range(n):
            out[i] += yj * V[j, i]


def gmres(matvec, b, x0=None, kmax=None, breakdown_tol=1e-14):
    """Solve ``A x = b`` with GMRES(kmax) from ``x0``, ``A`` given only through ``matvec``.

    Parameters
    ----------
    matvec : callable or ndarray
        ``v -> A v``, or a dense square matrix.
    b : array_like, shape (n,)
    x0 : array_like, optional
        Initial guess (default zeros).
    kmax : int, optional
        Number of Krylov iterations (default ``n``: exact in exact arithmetic).
    breakdown_tol : float
        Relative tolerance on ``||w|| / ||r0||`` for a happy breakdown.

    Returns
    -------
    x : ndarray
    iterations : int
        Krylov vectors used.
    residual : float
        ``||b - A x||`` estimated from the rotated right-hand side.

    Examples
    --------
    >>> A = np.array([[4.0, 1.0], [2.0, 3.0]]); b = np.array([1.0, 2.0])
    >>> x, k, r = gmres(A, b)
    >>> bool(np.allclose(A @ x, b)), k
    (True, 2)
    """
    b = np.asarray(b, dtype=float)
    if b.ndim != 1:
        raise ValueError(f"gmres: b must be 1-D, got shape {b.shape}")
    n = b.shape[0]
    if isinstance(matvec, np.ndarray):
        A = np.asarray(matvec, dtype=float)
        if A.shape != (n, n):
            raise ValueError(f"gmres: matrix must be ({n}, {n}), got {A.shape}")
        matvec = A.__matmul__
    if not callable(matvec):
        raise TypeError("gmres: matvec must be callable or a square ndarray")
    kmax = n if kmax is None else int(kmax)
    if kmax < 1:
        raise ValueError(f"gmres: kmax must be >= 1, got {kmax}")
    x = np.zeros(n) if x0 is None else np.array(x0, dtype=float)
    if x.shape != (n,):
        raise ValueError(f"gmres: x0 must have shape ({n},), got {x.shape}")
    r = b - matvec(x)
    beta = float(np.linalg.norm(r))
    if beta == 0.0:
        return x, 0, 0.0
    V = np.zeros((kmax + 1, n))
    Hm = np.zeros((kmax + 1, kmax))
    cs, sn, g, y = np.zeros(kmax), np.zeros(kmax), np.zeros(kmax + 1), np.zeros(kmax)
    V[0] = r / beta
    g[0] = beta
    m = 0
    for k in range(kmax):
        w = np.array(matvec(V[k]), dtype=float)
        m = k + 1
        if arnoldi_givens(V, Hm, cs, sn, g, k, w, breakdown_tol * beta):
            break
    gmres_combine(V, Hm, g, m, y, x)
    return x, m, abs(float(g[m]))
