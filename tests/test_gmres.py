"""GMRES against numpy.linalg.solve, and its happy-breakdown behaviour."""

import numpy as np
import pytest

from spacempc.solver import gmres


@pytest.mark.parametrize("n", [1, 3, 10, 40])
def test_full_krylov_equals_direct_solve(n):
    rng = np.random.default_rng(n)
    A = rng.normal(size=(n, n)) + n * np.eye(n)
    b = rng.normal(size=n)
    x, k, res = gmres(A, b, x0=rng.normal(size=n), kmax=n)
    np.testing.assert_allclose(x, np.linalg.solve(A, b), rtol=1e-9, atol=1e-10)
    assert k <= n
    assert res < 1e-8 * np.linalg.norm(b)


def test_truncated_gmres_reduces_residual_monotonically():
    rng = np.random.default_rng(1)
    n = 30
    A = rng.normal(size=(n, n)) + 8 * np.eye(n)
    b = rng.normal(size=n)
    res = [np.linalg.norm(b - A @ gmres(A, b, kmax=k)[0]) for k in range(1, 10)]
    assert all(r2 <= r1 + 1e-12 for r1, r2 in zip(res, res[1:]))
    # the reported residual is the true one
    x, k, r = gmres(A, b, kmax=5)
    assert r == pytest.approx(np.linalg.norm(b - A @ x), rel=1e-8)


def test_happy_breakdown_gives_exact_solution_without_nan():
    # b lies in a 2-dimensional invariant subspace of A: GMRES must stop after 2 vectors.
    A = np.diag([2.0, 3.0, 5.0, 7.0])
    b = np.array([1.0, 1.0, 0.0, 0.0])
    x, k, r = gmres(A, b, kmax=4)
    assert k == 2
    np.testing.assert_allclose(x, [0.5, 1 / 3, 0.0, 0.0], atol=1e-14)
    assert np.all(np.isfinite(x))


def test_zero_initial_residual_returns_guess():
    A = np.array([[2.0, 1.0], [0.0, 1.0]])
    x0 = np.array([1.0, -1.0])
    x, k, r = gmres(A, A @ x0, x0=x0, kmax=2)
    assert k == 0 and r == 0.0
    np.testing.assert_array_equal(x, x0)


def test_matrix_free_operator_and_bad_arguments():
    A = np.array([[4.0, 1.0], [2.0, 3.0]])
    x, k, r = gmres(lambda v: A @ v, np.array([1.0, 2.0]))
    np.testing.assert_allclose(A @ x, [1.0, 2.0])
    with pytest.raises(ValueError, match="kmax"):
        gmres(A, np.ones(2), kmax=0)
    with pytest.raises(ValueError, match="x0"):
        gmres(A, np.ones(2), x0=np.ones(3))
    with pytest.raises(ValueError, match="matrix"):
        gmres(np.ones((3, 3)), np.ones(2))


def test_vectorised_dot_gives_the_bits_of_the_scalar_partial_sums():
    """GMRES's dot product computes its eight partial sums four lanes at a time; every lane is
    the chain of fused multiply-adds that the scalar code would run, so the bits are the same
    for every length (the vector part, the tail and both) and scale."""
    import sys

    from numba import njit

    from spacempc._jit import FASTMATH

    dot = sys.modules["spacempc.solver.gmres"]._dot

    @njit(fastmath=FASTMATH)
    def vector(a, b):
        return dot(a, b)

    @njit(fastmath=FASTMATH)
    def scalar(a, b):
        n = a.shape[0]
        s0 = s1 = s2 = s3 = s4 = s5 = s6 = s7 = 0.0
        m = n - n % 8
        for i in range(0, m, 8):
            s0 += a[i] * b[i]
            s1 += a[i + 1] * b[i + 1]
            s2 += a[i + 2] * b[i + 2]
            s3 += a[i + 3] * b[i + 3]
            s4 += a[i + 4] * b[i + 4]
            s5 += a[i + 5] * b[i + 5]
            s6 += a[i + 6] * b[i + 6]
            s7 += a[i + 7] * b[i + 7]
        for i in range(m, n):
            s0 += a[i] * b[i]
        return ((s0 + s1) + (s2 + s3)) + ((s4 + s5) + (s6 + s7))

    rng = np.random.default_rng(3)
    for n in list(range(0, 41)) + [149, 300, 1001]:
        for _ in range(10):
            a = rng.normal(size=n) * 10.0 ** rng.uniform(-8, 8, size=n)
            b = rng.normal(size=n)
            assert vector(a, b) == scalar(a, b)
    a = np.arange(20.0)
    assert vector(a, a) == float(a @ a)  # exact in floating point: small integers


def test_fused_gram_schmidt_gives_the_bits_of_subtract_then_dot():
    """arnoldi_givens fuses each subtraction of modified Gram-Schmidt with the next dot product
    (or the norm) in one vectorised pass; the Hessenberg column, the rotations, the new basis
    vector and the orthogonalised w equal those of the plain loops, one after the other, bit
    for bit (lengths with and without a vector part and a tail; both apply the rotations with
    the kernel's own ``_givens``)."""
    import math
    import sys

    from numba import njit

    from spacempc._jit import FASTMATH
    from spacempc.solver.core.views import row

    g = sys.modules["spacempc.solver.gmres"]
    dot, givens = g._dot, g._givens

    @njit(fastmath=FASTMATH)
    def plain(V, Hm, cs, sn, gg, k, w, tol):
        n = w.shape[0]
        for j in range(k + 1):
            s = dot(w, row(V, j))
            Hm[j, k] = s
            for i in range(n):
                w[i] -= s * V[j, i]
        wn = math.sqrt(dot(w, w))
        Hm[k + 1, k] = wn
        breakdown = wn <= tol
        if not breakdown:
            inv = 1.0 / wn
            for i in range(n):
                V[k + 1, i] = w[i] * inv
        givens(Hm, cs, sn, gg, k)  # the rotations are shared: the Gram-Schmidt is what is tested
        return breakdown

    kmax = 5
    for n in list(range(1, 41)) + [150, 301, 1000]:
        outs = []
        for arnoldi in (g.arnoldi_givens, plain):
            rng = np.random.default_rng(n)
            V, Hm, small = np.zeros((kmax + 1, n)), np.zeros((kmax + 1, kmax)), np.zeros((4, kmax + 1))
            g.gmres_start(rng.normal(size=n), V, small[2])
            ws = []
            for k in range(kmax):
                w = rng.normal(size=n) * 10.0 ** rng.uniform(-3, 3) + 0.5 * V[k]
                arnoldi(V, Hm, small[0], small[1], small[2], k, w, 0.0)
                ws.append(w)
            outs.append((V, Hm, small, np.array(ws)))
        for a, b in zip(*outs):
            np.testing.assert_array_equal(a, b)
