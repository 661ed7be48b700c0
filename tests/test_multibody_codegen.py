"""The implicit-dynamics code generator's pieces against independent answers: the polynomial
sincos against the C library, the angle-pair rewrite of sin/cos against SymPy, the LLVM-IR
kernels against the same Python body compiled by numba, and a derivation that prints the same
source in every process."""

import math
import os
import subprocess
import sys

import numpy as np
import pytest
import symengine as se
import sympy as sp
from numba import njit

from spacempc import _implicit as imp
from spacempc._jit import FASTMATH

ANGLES = np.concatenate([
    np.linspace(-20.0, 20.0, 4001),
    np.array([k * math.pi / 4 + d for k in range(-16, 17) for d in (-1e-12, 0.0, 1e-12)]),
    np.random.default_rng(0).uniform(-1e4, 1e4, 2000),
    np.array([1e5 - 1.0, 1e5 + 1.0, 3e7, -1e9, 0.0, -0.0]),
])


def _numba_sincos():
    ns = {"njit": njit, "FASTMATH": FASTMATH, "math": math}
    exec(imp.SINCOS_SOURCE.replace("cache=True", "cache=False"), ns)
    f = ns["_sincos"]

    @njit
    def many(a, out):
        for i in range(a.shape[0]):
            out[i, 0], out[i, 1] = f(a[i])

    return many


def _ir_sincos():
    kern = imp.ir_kernel("sc", ("x", "out"), "s, c = _sincos(x[0])\nout[0] = s\nout[1] = c\n", tuple(sorted(FASTMATH)))

    @njit
    def many(a, out):
        for i in range(a.shape[0]):
            kern(a[i:i + 1], out[i])

    return many


@pytest.mark.parametrize("make", [_numba_sincos, _ir_sincos], ids=["numba", "llvm-ir"])
def test_sincos_matches_the_c_library(make):
    out = np.empty((ANGLES.size, 2))
    make()(ANGLES, out)
    ref = np.stack([np.sin(ANGLES), np.cos(ANGLES)], axis=1)
    # absolute error within a few units of the last place of 1 (the reduction by pi/2 in
    # three parts keeps it there up to |a| = 1e5; beyond, the library functions are used)
    assert np.max(np.abs(out - ref)) < 4e-16
    assert np.all(out[ANGLES == 0.0, 0] == 0.0) and np.all(out[ANGLES == 0.0, 1] == 1.0)


def test_angle_pairs_reproduce_sympy():
    q1, q2, th, off, d, w = se.symbols("q1 q2 th off d w")
    exprs = [
        se.cos(th + q1 + off) * se.sin(q2 - q1 - off) + se.sin(th + d),
        se.cos(2 * th + q2) - se.sin(q2 + se.pi / 2) * se.cos(th - q1 - off + 0.3),
        se.sin(0.5 * w + q1) * w + se.cos(q1 * q2),  # non-integer combination; non-linear argument
        se.sin(th) ** 2 + se.cos(-th + d - se.pi),
    ]
    trig = imp._Trig(exprs)
    subbed = [trig.sub(e) for e in exprs]
    # only the non-linear argument keeps its library call
    assert [sorted(map(str, e.atoms(se.sin, se.cos))) for e in subbed] == [[], [], ["cos(q1*q2)"], []]
    rng = np.random.default_rng(1)
    names = {str(v) for e in subbed for v in e.free_symbols}
    for _ in range(5):
        vals = {str(v): float(rng.uniform(-4, 4)) for v in (q1, q2, th, off, d, w)}
        env = dict(vals, _sincos=lambda a: (math.sin(a), math.cos(a)), math=math)
        for line in trig.lines(names, ""):
            exec(line, env)
        for e, s in zip(exprs, subbed):
            ref = float(sp.sympify(e).subs(vals).evalf(30))
            got = eval(imp._pr(s), env)
            assert got == pytest.approx(ref, rel=1e-13, abs=1e-13)
    # derivatives through the pairs equal SymPy's of the original expressions
    for e, s in zip(exprs, subbed):
        for v in (q1, th, w):
            de = sp.diff(sp.sympify(e), sp.Symbol(str(v)))
            ds = trig.diff(s, v)
            vals = {str(x): float(rng.uniform(-4, 4)) for x in (q1, q2, th, off, d, w)}
            env = dict(vals, _sincos=lambda a: (math.sin(a), math.cos(a)), math=math)
            for line in trig.lines({str(x) for x in ds.free_symbols}, ""):
                exec(line, env)
            assert eval(imp._pr(ds), env) == pytest.approx(float(de.subs(vals).evalf(30)), rel=1e-12, abs=1e-12)


def test_ir_kernel_equals_numba_on_the_same_body():
    from mb_models import servicer_ocp
    from spacempc import codegen

    m = servicer_ocp(1, constraints=False)
    src = codegen._derive(m.ocp).source.replace("cache=True", "cache=False")
    ns: dict = {"__name__": "spacempc_test_ir_kernel"}
    exec(compile(src, "<generated>", "exec"), ns)
    # f (the smallest kernel with every construct: sincos pairs, solves, powers, divisions,
    # derived parameters); the reference computes its derived parameters on every call
    body = ns["_f_pre"] + "\n" + ns["_f_body"]
    assert ns["_f_derived"] and ns["_f_pre"].strip()
    ref_src = "def f_py(t, x, u, p, out):\n" + "".join("    " + ln + "\n" for ln in body.splitlines() if ln)
    env = {"math": math, "_sincos": ns["_sincos"]}
    exec(ref_src, env)
    ref = njit(fastmath=FASTMATH)(env["f_py"])
    rng = np.random.default_rng(2)
    ocp = m.ocp
    ps = [ocp.param_defaults * (1 + 0.1 * rng.normal(size=ocp.np)) for _ in range(3)]
    # the kernel keeps its derived parameters between calls: alternate between parameter
    # vectors (and repeat one) so that both the kept and the recomputed values are checked
    for k in (0, 1, 1, 2, 0, 0, 2):
        x, z = rng.normal(size=ocp.nx), rng.normal(size=ocp.nuc)
        p = ps[k].copy()
        a = [np.empty(ocp.nx)]
        b = [np.empty(ocp.nx)]
        ns["f"](0.3, x, z, p, *a)
        ref(0.3, x, z, p, *b)
        for u, v in zip(a, b):
            np.testing.assert_allclose(u, v, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(v).max()))


def test_ir_kernel_math_calls_match_numba_bit_for_bit():
    """Every math function of the IR translator (tanh: the C library's, as numba's own) gives
    numba's bits, and a body with tanh (the cruise-speed reference of the planar costs) is one
    the translator takes (so such kernels are not left to numba's slow typing)."""
    from numba import njit

    from spacempc import _implicit as imp

    names = sorted(imp._IR_MATH)
    body = "".join(f"out[{k}] = math.{nm}(x[{k}])\n" for k, nm in enumerate(names))
    assert imp._ir_supported(body)
    # a negative constant power (the pseudo-Huber cost's derivatives print x ** (-1.5))
    assert imp._ir_supported("out[0] = x[0] ** (-1.5) + x[1] ** 2 - x[1] ** (-2)\n")
    kern = imp.ir_kernel("mathcalls", ("x", "out"), body, tuple(sorted(FASTMATH)))

    @njit(fastmath=FASTMATH)
    def via_ir(x, out):
        kern(x, out)

    env = {"math": math}
    exec("def ref(x, out):\n" + "".join("    " + ln + "\n" for ln in body.splitlines()), env)
    ref = njit(fastmath=FASTMATH)(env["ref"])
    rng = np.random.default_rng(5)
    for _ in range(20):
        x = np.abs(rng.normal(size=len(names))) * rng.choice([1e-9, 0.3, 3.0, 30.0]) + 1e-12
        a, b = np.empty(len(names)), np.empty(len(names))
        via_ir(x, a)
        ref(x, b)
        np.testing.assert_array_equal(a, b)


def test_ir_kernel_piecewise_selects_like_numba():
    """A two-piece ``Piecewise`` (the relaxed barrier of ``OCP.barrier``), its condition inline
    or named by common-subexpression elimination, gives numba's bits on both sides of the
    switch, at the switch and for a NaN operand; the log of a negative margin in the piece not
    taken is discarded."""
    from numba import njit

    from spacempc import _implicit as imp

    body = ("c = p[0] < x[0]\n"
            "out[0] = (-math.log(x[0])) if c else (0.5*((x[0] - 2.0*p[0])/p[0])**2 - 0.5 - math.log(p[0]))\n"
            "out[1] = (x[0]*x[0]) if (x[0] >= p[0]) else (3.0)\n"
            "out[2] = (1.0) if (x[0] <= 0.0) else (2.0)\n"
            "out[3] = (1.0) if (x[0] > 0.0) else (2.0)\n"
            "out[4] = (x[0]) if c == True else (-x[0])\n")
    assert imp._ir_supported(body)
    kern = imp.ir_kernel("pw", ("x", "p", "out"), body, tuple(sorted(FASTMATH)))

    @njit(fastmath=FASTMATH)
    def via_ir(x, p, out):
        kern(x, p, out)

    env = {"math": math}
    exec("def ref(x, p, out):\n" + "".join("    " + ln + "\n" for ln in body.splitlines()), env)
    ref = njit(fastmath=FASTMATH)(env["ref"])
    p = np.array([0.1])
    for z in (-2.0, -1e-300, 0.0, 0.05, 0.1, 0.1 + 1e-17, 0.2, 40.0, float("nan")):
        a, b = np.empty(5), np.empty(5)
        via_ir(np.array([z]), p, a)
        ref(np.array([z]), p, b)
        np.testing.assert_array_equal(a, b)
        if z < 0.1:
            assert np.isfinite(a[0])


def test_ir_unsupported_statement_names_the_first_one():
    from spacempc import _implicit as imp

    assert imp._ir_unsupported_statement("a = x[0] * 2.0\nout[0] = math.tanh(a) ** (-1.5)\n") is None
    bad = imp._ir_unsupported_statement("a = x[0]\nout[0] = math.atan2(a, x[1])\nout[1] = abs(a)\n")
    assert bad == "out[0] = math.atan2(a, x[1])"


@pytest.mark.slow
def test_planar_cooperative_kernels_all_go_to_llvm_ir():
    """The 13-DOF cooperative model (cruise reference: tanh; pseudo-Huber: x ** (-1.5)) derives
    without a kernel falling back to numba's typing (which took minutes to compile)."""
    import warnings

    from spacempc import codegen
    from spacempc.models.planar import planar_cooperative

    ocp = planar_cooperative(v_cruise=0.5, cruise_tau_s=4.0, huber_m=0.5)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        src = codegen._derive(ocp).source
    for name in ("f", "hxhu", "hu", "f_keep", "hxhu_kept", "f_dir", "hxhu_dir", "f_dir_store", "f_dir_kept", "hxhu_dir_kept",
                 "hu_dirz"):
        assert f"_{name}_ir = ir_kernel(" in src


def test_ir_kernel_constant_powers():
    from numba import njit

    from spacempc import _implicit as imp

    body = "out[0] = x[0] ** (-1.5)\nout[1] = x[1] ** 2\nout[2] = x[2] ** (-2)\nout[3] = x[0] ** 0.5\n"
    kern = imp.ir_kernel("powers", ("x", "out"), body, tuple(sorted(FASTMATH)))

    @njit(fastmath=FASTMATH)
    def via_ir(x, out):
        kern(x, out)

    x = np.array([2.5, -1.7, 0.3])
    out = np.empty(4)
    via_ir(x, out)
    np.testing.assert_allclose(out, [2.5 ** -1.5, 1.7 ** 2, 0.3 ** -2, 2.5 ** 0.5], rtol=1e-15)


def test_kernel_rejects_non_contiguous_arrays():
    from mb_models import servicer_ocp
    import spacempc as smp

    prob = smp.compile_ocp(servicer_ocp(1, constraints=False).ocp)
    x = np.zeros(2 * prob.nx)[::2]
    with pytest.raises(Exception, match="C-contiguous"):
        prob.f(0.0, x, np.zeros(prob.nuc), prob.p_default, np.zeros(prob.nx))


@pytest.mark.slow
def test_generated_source_is_the_same_in_every_process():
    code = (
        "import hashlib\n"
        "from spacempc.multibody.examples import servicer_ocp\n"
        "from spacempc import codegen\n"
        "print(hashlib.sha256(codegen._derive(servicer_ocp(1).ocp).source.encode()).hexdigest())\n"
    )
    outs = set()
    for seed in ("1", "2"):
        env = dict(os.environ, PYTHONHASHSEED=seed)
        r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
        outs.add(r.stdout.strip())
    assert len(outs) == 1


def test_lifted_parameter_work_reproduces_the_expressions():
    # parameter-only subtrees, parameter groups of sums and products, terms that differ only in
    # parameter factors and terms that share one: evaluated through the derived parameters'
    # lines, the lifted expressions equal the originals
    P = [se.Symbol(f"p[{i}]") for i in range(4)]
    x = [se.Symbol(f"x[{i}]") for i in range(3)]
    exprs = [
        (P[0] + P[1]) * x[0] + P[2] * P[3] + x[1] * x[2],
        x[0] * P[0] + x[0] * P[1] - 2 * x[1] * P[2] + x[1] * P[3] * P[0],
        se.sin(x[2] + P[1]) * (P[0] * P[2] + 1) + se.cos(P[3]) * x[0] ** 2,
        x[0] * x[1] * P[2] + x[2] * P[2] + 3.0 + P[1] ** 2,
        (x[0] + P[0]) ** 2 / (P[1] + 2.0) + se.sqrt(P[2] * P[2] + 1.0) * x[1],
    ]
    trig = imp._Trig(exprs)
    lift = imp._Lift(trig)
    lifted = [lift(trig.sub(e)) for e in exprs]
    assert lift.derived  # some parameter work was lifted
    used = {str(v) for e in lifted for v in e.free_symbols}
    pre, names = lift.lines(trig.closure(used), "")
    assert not any(n.startswith("x[") for n in names)
    rng = np.random.default_rng(4)
    for _ in range(5):
        env = {"_sincos": lambda a: (math.sin(a), math.cos(a)), "math": math, "p": rng.uniform(-2, 2, 4)}
        for line in pre:  # the derived parameters read only p (no x in env yet)
            exec(line, env)
        env["x"] = rng.uniform(-2, 2, 3)
        for line in trig.lines(used, "", set(names)):
            exec(line, env)
        for e, le in zip(exprs, lifted):
            ref = float(sp.sympify(e).subs({sp.Symbol(f"p[{i}]"): env["p"][i] for i in range(4)} | {
                sp.Symbol(f"x[{i}]"): env["x"][i] for i in range(3)}).evalf(30))
            assert eval(imp._pr(le), env) == pytest.approx(ref, rel=1e-12, abs=1e-12)


def test_lazy_kernel_compiles_when_typed_or_first_called(tmp_path, monkeypatch):
    """``_implicit.LazyKernel``: nothing compiles at construction; typing a caller compiles the
    kernel and leaves a marker, after which a new instance (a later process) loads it at once;
    a call through the pointer slot before any compile (a caller another process cached)
    compiles it there, runs it and fills the slot."""
    import ctypes
    import importlib

    from numba import types

    (tmp_path / "lazyprobe.py").write_text(
        "from spacempc import _implicit as imp\n"
        "kern = imp.ir_kernel('lazy_probe', ('t', 'x', 'out'), 'out[0] = x[0] * x[1] + t\\nout[1] = math.sin(x[0])',"
        " ('afn', 'arcp', 'contract', 'nsz'))\n\n\n"
        "def probe_c(t, x, out):\n    kern(t, x, out)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "lazyprobe", raising=False)
    mod = importlib.import_module("lazyprobe")
    sig = types.void(types.float64, types.uint64, types.uint64)
    x = np.array([0.3, 2.0])
    want = [0.3 * 2.0 + 0.5, np.sin(0.3)]
    sym = f"spacempc_test_lazy_probe_{os.getpid()}"

    k1 = imp.LazyKernel(sym, mod.probe_c, sig, 3, tmp_path)
    assert not k1.compiled and not k1.marker.exists()
    call = k1.call

    @njit
    def caller(t, x, out):
        call(t, imp.address(x), imp.address(out))

    out = np.zeros(2)
    caller(0.5, x, out)
    assert k1.compiled and k1.marker.exists() and out.tolist() == pytest.approx(want, rel=1e-15)
    k2 = imp.LazyKernel(sym, mod.probe_c, sig, 3, tmp_path)  # a later process: the marker is there
    assert k2.compiled and k2.cfunc.cache_hits == 1
    # no marker (a caller cached by another process): the first call through the slot compiles
    k3 = imp.LazyKernel(sym + "_c", mod.probe_c, sig, 3, tmp_path, cache=False)
    assert k3.marker is None and not k3.compiled
    first = k3.slot.value
    out = np.zeros(2)
    ctypes.CFUNCTYPE(None, ctypes.c_double, ctypes.c_uint64, ctypes.c_uint64)(first)(
        0.5, x.ctypes.data, out.ctypes.data)
    assert k3.compiled and k3.slot.value == k3.cfunc.address != first
    assert out.tolist() == pytest.approx(want, rel=1e-15)


def test_lazy_kernel_that_cannot_compile_at_its_first_call_stops_the_process(tmp_path):
    """Reached from compiled code, a kernel that fails to compile cannot raise into its caller
    (which would go on with unwritten outputs): the process stops with one line naming it."""
    code = (
        "import ctypes\n"
        "from numba import types\n"
        "from spacempc import _implicit as imp\n"
        "def bad(t):\n"
        "    undefined_name(t)\n"
        "k = imp.LazyKernel('spacempc_test_bad_kernel', bad, types.void(types.float64), 3, None, cache=False)\n"
        "ctypes.CFUNCTYPE(None, ctypes.c_double)(k.slot.value)(1.0)\n"
        "print('went on')\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 70 and "went on" not in r.stdout
    assert "spacempc: kernel spacempc_test_bad_kernel could not be compiled at its first call" in r.stderr
