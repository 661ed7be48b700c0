"""Borrowed array views for the stage loops: no reference counting.

A numba view such as ``X[i]`` or ``U[a:b]`` shares its parent's memory block, so creating it
increments the block's reference count and dropping it decrements it again. Both are atomic
operations (``NRT_incref``/``NRT_decref``), and in the stage loops of the sweeps, where the
kernels of the 1-D models are a handful of flops, they took about a third of the compiled time
of a multiple-shooting update (profiled with ``perf``).

:func:`seg`, :func:`row`, :func:`plane`, :func:`mat`, :func:`cube` and :func:`flat` build the same views without a memory block (``meminfo``
is null), so numba's reference counting sees nothing to count and skips them (a null check, no
atomic).
They *borrow* the parent's memory: a borrowed view must not outlive its parent, must not be
returned, stored or passed out of compiled code. Every use here is an argument of a kernel call
inside the loop that created it, with the parent an argument of the enclosing function, so the
parent is alive throughout. The views are C-contiguous ``float64`` vectors, which is what the
generated kernels (explicit and implicit) expect.
"""

from numba import types
from numba.core import cgutils
from numba.core.errors import TypingError
from numba.extending import intrinsic
from numba.np.arrayobj import make_array, populate_array

_VEC = types.Array(types.float64, 1, "C")
_MAT = types.Array(types.float64, 2, "C")
_CUBE = types.Array(types.float64, 3, "C")


def _check(a, ndim, fname):
    if not (isinstance(a, types.Array) and a.dtype == types.float64 and a.ndim == ndim and a.layout == "C"):
        raise TypingError(f"{fname}: expected a C-contiguous float64 array of {ndim} dimension(s), got {a}")


def _borrowed(context, builder, base, start, length):
    return _borrowed_nd(context, builder, base, start, [length])


def _borrowed_nd(context, builder, base, start, shape):
    """A C-contiguous view of ``shape`` from entry ``start`` of ``base``, without a memory block."""
    ptr = cgutils.gep_inbounds(builder, base.data, start)
    out = make_array({1: _VEC, 2: _MAT, 3: _CUBE}[len(shape)])(context, builder)
    itemsize = context.get_constant(types.intp, 8)
    strides = [itemsize]
    for n in reversed(shape[1:]):
        strides.insert(0, builder.mul(strides[0], n))
    populate_array(out, data=ptr, shape=shape, strides=strides, itemsize=itemsize, meminfo=None)
    return out._getvalue()


@intrinsic
def seg(typingctx, a, start, length):
    """``a[start:start + length]`` of a 1-D C-contiguous float64 array, borrowed (no bounds
    check, no reference count)."""
    _check(a, 1, "seg")
    sig = _VEC(a, types.intp, types.intp)

    def codegen(context, builder, sig, args):
        base = make_array(sig.args[0])(context, builder, value=args[0])
        return _borrowed(context, builder, base, args[1], args[2])

    return sig, codegen


@intrinsic
def row(typingctx, A, i):
    """Row ``A[i]`` of a 2-D C-contiguous float64 array, borrowed (no bounds check, no
    reference count)."""
    _check(A, 2, "row")
    sig = _VEC(A, types.intp)

    def codegen(context, builder, sig, args):
        base = make_array(sig.args[0])(context, builder, value=args[0])
        ncol = builder.extract_value(base.shape, 1)
        start = builder.mul(args[1], ncol)
        return _borrowed(context, builder, base, start, ncol)

    return sig, codegen


@intrinsic
def plane(typingctx, A, i):
    """Slab ``A[i]`` of a 3-D C-contiguous float64 array (a 2-D matrix), borrowed (no bounds
    check, no reference count)."""
    _check(A, 3, "plane")
    sig = _MAT(A, types.intp)

    def codegen(context, builder, sig, args):
        base = make_array(sig.args[0])(context, builder, value=args[0])
        n1 = builder.extract_value(base.shape, 1)
        n2 = builder.extract_value(base.shape, 2)
        start = builder.mul(args[1], builder.mul(n1, n2))
        return _borrowed_nd(context, builder, base, start, [n1, n2])

    return sig, codegen


@intrinsic
def mat(typingctx, a, start, rows, cols):
    """``a[start:start + rows * cols].reshape((rows, cols))`` of a 1-D C-contiguous float64
    array, borrowed (no bounds check, no reference count, no reshape to type)."""
    _check(a, 1, "mat")
    sig = _MAT(a, types.intp, types.intp, types.intp)

    def codegen(context, builder, sig, args):
        base = make_array(sig.args[0])(context, builder, value=args[0])
        return _borrowed_nd(context, builder, base, args[1], [args[2], args[3]])

    return sig, codegen


@intrinsic
def cube(typingctx, a, start, n0, n1, n2):
    """``a[start:start + n0 * n1 * n2].reshape((n0, n1, n2))``, borrowed like :func:`mat`."""
    _check(a, 1, "cube")
    sig = _CUBE(a, types.intp, types.intp, types.intp, types.intp)

    def codegen(context, builder, sig, args):
        base = make_array(sig.args[0])(context, builder, value=args[0])
        return _borrowed_nd(context, builder, base, args[1], [args[2], args[3], args[4]])

    return sig, codegen


@intrinsic
def flat(typingctx, A):
    """All of a C-contiguous float64 array (1-D to 3-D) as a 1-D vector, borrowed (no reference
    count, and none of numba's ``reshape`` machinery: a runtime call and a sizeable compile at
    every use)."""
    if not (isinstance(A, types.Array) and A.dtype == types.float64 and A.layout == "C" and 1 <= A.ndim <= 3):
        raise TypingError(f"flat: expected a C-contiguous float64 array of 1 to 3 dimensions, got {A}")
    sig = _VEC(A)

    def codegen(context, builder, sig, args):
        base = make_array(sig.args[0])(context, builder, value=args[0])
        return _borrowed(context, builder, base, context.get_constant(types.intp, 0), base.nitems)

    return sig, codegen
