"""From a symbolic :class:`~spacempc.ocp.OCP` to compiled numeric kernels.

The Hamiltonian ``H = L + lmd' f + mu' C`` and every derivative the solvers need are derived
with SymPy, simplified by common-subexpression elimination, printed as straight-line Python and
compiled with numba. The generated module is assembled with the solver's numerical core
(:mod:`spacempc.solver.core`) into one package per problem, so that every hot loop calls the
problem's kernels directly and numba can cache the whole thing on disk.

The package lives in the cache folder ``$SPACEMPC_CACHE_DIR`` (default
``$XDG_CACHE_HOME/spacempc`` or ``~/.cache/spacempc``), in a sub-folder named by a hash of the
symbolic problem, of this generator and of the solver core; it is never written into the
working directory. A second run with the same problem imports it and loads numba's cached
machine code instead of deriving and compiling again.

Kernels (all arrays float64, ``u`` is one stage ``(u, v, mu)`` of length ``nuc``):

==========================================  =================================================
``f(t, x, u, p, out)``                      dynamics ``f`` (reads only ``u[:nu]``)
``phix(t, x, p, out)``                      ``phi_x``
``hxhu(t, x, u, lmd, p, hx, hu)``           ``H_x`` and ``H_u`` in one pass (shared CSE)
``L(t, x, u, p)``, ``phi(t, x, p)``         costs (floats)
``fx(t, x, u, p, out)``                     ``f_x`` (nx, nx)
``fu(t, x, u, p, out)``                     ``f_u`` (nx, nuc)
``hxx, hxu, huu(t, x, u, lmd, p, out)``     second derivatives of ``H``
``phixx(t, x, p, out)``, ``phixt``         ``phi_xx`` (nx, nx) and ``phi_xt`` (nx,)
``ft(t, x, u, p, out)``, ``hxt, hut``       explicit time derivatives (for ``F_t``)
``hvv(t, x, u, lmd, p, out)``              ``d2H/dv_i^2`` of each dummy input (< 0: a maximum)
``f_dir(t, x, u, p, dt, dx, dz, out)``      ``f_x dx + f_z dz + f_t dt``
``hxhu_dir(t, x, u, lmd, p, dt, dx, dz,     directional derivatives of ``H_x`` and ``H_z``
dl, hx, hu)``                               along ``(dt, dx, dz, dl)``
``phix_dir(t, x, p, dt, dx, out)``          ``phi_xx dx + phi_xt dt``
==========================================  =================================================
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType

import numpy as np
import sympy as sp
from sympy.printing.pycode import PythonCodePrinter

from .ocp import OCP

__all__ = ["compile_ocp", "CompiledProblem", "cache_dir", "cache_entries", "clear_disk_cache", "clear_memory_cache"]

GENERATOR_VERSION = "1"
_CORE_DIR = Path(__file__).parent / "solver" / "core"
_MEMO: dict[str, "CompiledProblem"] = {}


def cache_dir() -> Path:
    """Root of the kernel cache: ``$SPACEMPC_CACHE_DIR`` or ``~/.cache/spacempc``."""
    env = os.environ.get("SPACEMPC_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg).expanduser() if xdg else Path.home() / ".cache") / "spacempc"


class _Printer(PythonCodePrinter):
    """Prints scalar math for numba: ``math.*`` functions, plain float literals."""

    def _print_Float(self, expr):
        return repr(float(expr))

    def _print_Rational(self, expr):
        return repr(float(expr))

    def _print_Integer(self, expr):
        return repr(float(expr))

    def _print_Pow(self, expr, rational=False):
        b, e = expr.as_base_exp()
        if e.is_Integer and 1 < abs(int(e)) <= 4:
            n = abs(int(e))
            base = self.parenthesize(b, 100)
            prod = "*".join([base] * n)
            return f"(1.0/({prod}))" if e < 0 else f"({prod})"
        if e == sp.Rational(1, 2):
            return f"math.sqrt({self._print(b)})"
        if e == -1:
            return f"(1.0/{self.parenthesize(b, 100)})"
        return super()._print_Pow(expr, rational=rational)


def _lines_for(outputs: list[tuple[str, list[sp.Expr]]], subs: dict, indent: str = "    ") -> list[str]:
    """Straight-line code: CSE over all outputs, then ``name[i] = expr`` (or ``name[i, j]``)."""
    printer = _Printer({"fully_qualified_modules": True})
    flat: list[sp.Expr] = []
    targets: list[str] = []
    for name, exprs in outputs:
        for idx, e in exprs:
            flat.append(sp.sympify(e).xreplace(subs))
            targets.append(f"{name}[{idx}]")
    repl, reduced = sp.cse(flat, symbols=sp.numbered_symbols("_c"), optimizations="basic")
    lines = [f"{indent}{s} = {printer.doprint(e)}" for s, e in repl]
    for tgt, e in zip(targets, reduced):
        lines.append(f"{indent}{tgt} = {printer.doprint(e)}")
    return lines


def _vec(exprs) -> list[tuple[str, sp.Expr]]:
    return [(str(i), e) for i, e in enumerate(exprs)]


def _mat(M: sp.Matrix) -> list[tuple[str, sp.Expr]]:
    return [(f"{i}, {j}", M[i, j]) for i in range(M.shape[0]) for j in range(M.shape[1])]


@dataclass
class _Derived:
    source: str
    derive_s: float


def _derive(ocp: OCP) -> _Derived:
    """Derive every kernel symbolically and print the problem module's source."""
    t0 = time.perf_counter()
    ocp.validate()
    X, Z, P = ocp.x, ocp.z, ocp.p
    lmd = [sp.Symbol(f"lmd_{i}", real=True) for i in range(ocp.nx)]
    # Map problem symbols to array reads; names chosen so they cannot clash with user names.
    sx = {s: sp.Symbol(f"x[{i}]", real=True) for i, s in enumerate(X)}
    sz = {s: sp.Symbol(f"u[{i}]", real=True) for i, s in enumerate(Z)}
    sp_ = {s: sp.Symbol(f"p[{i}]", real=True) for i, s in enumerate(P)}
    sl = {s: sp.Symbol(f"lmd[{i}]", real=True) for i, s in enumerate(lmd)}
    st = {ocp.t: sp.Symbol("t", real=True)}
    subs = {**sx, **sz, **sp_, **sl, **st}

    fvec = sp.Matrix([sp.sympify(e) for e in ocp.dynamics])
    L = ocp.full_stage_cost()
    phi = sp.sympify(ocp.terminal_cost)
    H = ocp.hamiltonian(lmd)
    xv, zv = sp.Matrix(X), sp.Matrix(Z)
    hx = sp.Matrix([H]).jacobian(xv).T
    hu = sp.Matrix([H]).jacobian(zv).T
    phix = sp.Matrix([phi]).jacobian(xv).T if X else sp.Matrix([])
    fx, fu = fvec.jacobian(xv), fvec.jacobian(zv)
    hxx, hxu, huu = hx.jacobian(xv), hx.jacobian(zv), hu.jacobian(zv)
    phixx = phix.jacobian(xv)
    ft, hxt, hut = fvec.diff(ocp.t), hx.diff(ocp.t), hu.diff(ocp.t)
    phixt = phix.diff(ocp.t)

    # Directional derivatives (Jacobian-vector products), generated so sparsity and CSE are used:
    # d f = f_x dx + f_z dz + f_t dt, and likewise for (H_x, H_z) with a costate direction dl.
    dxs = sp.Matrix([sp.Symbol(f"dx[{i}]", real=True) for i in range(ocp.nx)])
    dzs = sp.Matrix([sp.Symbol(f"dz[{i}]", real=True) for i in range(ocp.nuc)])
    dls = sp.Matrix([sp.Symbol(f"dl[{i}]", real=True) for i in range(ocp.nx)])
    dts = sp.Symbol("dt", real=True)
    lv = sp.Matrix(lmd)
    f_dir = fx * dxs + fu * dzs + ft * dts
    hx_dir = hxx * dxs + hxu * dzs + hx.jacobian(lv) * dls + hxt * dts
    hu_dir = hxu.T * dxs + huu * dzs + hu.jacobian(lv) * dls + hut * dts
    phix_dir = phixx * dxs + phixt * dts

    nx, nuc = ocp.nx, ocp.nuc
    head = [
        f'"""Generated by spacempc.codegen {GENERATOR_VERSION} for problem {ocp.name!r} ({ocp.hash()}). Do not edit."""',
        "import math",
        "import numpy as np",
        "from numba import njit",
        "from spacempc._jit import FASTMATH",
        "",
        f"NX = {nx}",
        f"NU = {ocp.nu}",
        f"NV = {ocp.nv}",
        f"NC = {ocp.nc}",
        f"NW = {ocp.nuc - ocp.nu}",
        f"NUC = {nuc}",
        f"NP = {ocp.np}",
        f"NAME = {ocp.name!r}",
        f"STATE_NAMES = {tuple(ocp.state_names)!r}",
        f"STAGE_NAMES = {tuple(ocp.stage_names)!r}",
        "",
    ]
    body: list[str] = []

    def kernel(sig: str, outputs, ret: sp.Expr | None = None):
        body.append("@njit(cache=True, fastmath=FASTMATH, inline=\"always\")")
        body.append(f"def {sig}:")
        if ret is not None:
            lines = _lines_for([("_r", [("0", ret)])], subs)
            lines[-1] = lines[-1].replace("_r[0] = ", "return ", 1)
            body.extend(lines)
        else:
            body.extend(_lines_for(outputs, subs) or ["    pass"])
        body.append("")
        body.append("")

    kernel("f(t, x, u, p, out)", [("out", _vec(fvec))])
    kernel("phix(t, x, p, out)", [("out", _vec(phix))])
    kernel("hxhu(t, x, u, lmd, p, hx, hu)", [("hx", _vec(hx)), ("hu", _vec(hu))])
    kernel("hu(t, x, u, lmd, p, out)", [("out", _vec(hu))])
    kernel("L(t, x, u, p)", None, ret=L)
    kernel("phi(t, x, p)", None, ret=phi)
    kernel("fx(t, x, u, p, out)", [("out", _mat(fx))])
    kernel("fu(t, x, u, p, out)", [("out", _mat(fu))])
    kernel("hxx(t, x, u, lmd, p, out)", [("out", _mat(hxx))])
    kernel("hxu(t, x, u, lmd, p, out)", [("out", _mat(hxu))])
    kernel("huu(t, x, u, lmd, p, out)", [("out", _mat(huu))])
    kernel("phixx(t, x, p, out)", [("out", _mat(phixx))])
    kernel("phixt(t, x, p, out)", [("out", _vec(phixt))])
    kernel("ft(t, x, u, p, out)", [("out", _vec(ft))])
    kernel("hxt(t, x, u, lmd, p, out)", [("out", _vec(hxt))])
    kernel("hut(t, x, u, lmd, p, out)", [("out", _vec(hut))])
    iv = [ocp.nu + i for i in range(ocp.nv)]
    kernel("hvv(t, x, u, lmd, p, out)", [("out", _vec([huu[i, i] for i in iv] or [sp.Integer(0)]))])
    kernel("f_dir(t, x, u, p, dt, dx, dz, out)", [("out", _vec(f_dir))])
    kernel("hxhu_dir(t, x, u, lmd, p, dt, dx, dz, dl, hx, hu)", [("hx", _vec(hx_dir)), ("hu", _vec(hu_dir))])
    kernel("phix_dir(t, x, p, dt, dx, out)", [("out", _vec(phix_dir))])
    # Zero entries produce no assignment: output arrays must start zeroed where that matters,
    # so each matrix kernel writes every entry (SymPy zeros print as 0.0).
    src = "\n".join(head + body)
    return _Derived(src, time.perf_counter() - t0)


def _read_sources() -> tuple[dict[str, bytes], str]:
    """The solver core's sources and the digest of everything that shapes a generated package.

    Read once per process, at import, so that the package a process writes always matches the
    generator it runs, even if the files on disk change meanwhile.
    """
    here = Path(__file__).parent
    core = {p.name: p.read_bytes() for p in sorted(_CORE_DIR.glob("*.py")) if p.name != "__init__.py"}
    h = hashlib.sha256(GENERATOR_VERSION.encode())
    for p in [Path(__file__), here / "_jit.py", here / "solver" / "gmres.py"]:
        h.update(p.read_bytes())
    for name, src in core.items():
        h.update(name.encode())
        h.update(src)
    import numba

    h.update(numba.__version__.encode())
    h.update(sys.version.encode())
    return core, h.hexdigest()[:12]


_CORE_SOURCES, _CORE_DIGEST = _read_sources()


def _core_digest() -> str:
    return _CORE_DIGEST


def _package_name(ocp: OCP) -> str:
    safe = "".join(c if c.isalnum() else "_" for c in ocp.name)[:32]
    return f"spacempc_gen_{safe}_{ocp.hash()}_{_core_digest()}"


def _write_package(target: Path, source: str) -> None:
    """Write the package atomically: a temporary folder renamed into place."""
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".tmp-", dir=target.parent))
    try:
        (tmp / "__init__.py").write_text('"""Generated problem package (spacempc)."""\n')
        (tmp / "problem.py").write_text(source)
        for name, src in _CORE_SOURCES.items():
            (tmp / name).write_bytes(src)
        try:
            os.rename(tmp, target)
        except OSError:
            if not (target / "problem.py").exists():
                raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def _import_package(name: str, path: Path) -> ModuleType:
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path / "__init__.py", submodule_search_locations=[str(path)])
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


@dataclass
class CompiledProblem:
    """Numeric kernels of one OCP, plus its sizes, names and default parameters.

    Attributes
    ----------
    ocp : OCP
        The symbolic problem it was built from.
    module : module
        The generated package (``problem``, and the solver core modules bound to it).
    p_default : ndarray
        Default parameter vector, in :attr:`OCP.param_names` order.
    derive_s, load_s : float
        Seconds spent deriving the kernels (0 when the cache had them) and importing them.
    cached : bool
        True when the generated package was already in the cache folder.
    """

    ocp: OCP
    module: ModuleType
    path: Path
    p_default: np.ndarray
    derive_s: float = 0.0
    load_s: float = 0.0
    cached: bool = False
    _warm: bool = field(default=False, repr=False)

    @property
    def problem(self) -> ModuleType:
        return self.module.problem

    def __getattr__(self, name):
        # Kernels (f, phix, hxhu, ...) are attributes of the generated problem module.
        if name.startswith("_") or name in ("module", "ocp"):
            raise AttributeError(name)
        try:
            return getattr(self.module.problem, name)
        except AttributeError:
            raise AttributeError(f"CompiledProblem has no attribute or kernel {name!r}") from None

    @property
    def nx(self) -> int:
        return self.ocp.nx

    @property
    def nu(self) -> int:
        return self.ocp.nu

    @property
    def nuc(self) -> int:
        return self.ocp.nuc

    def core(self, name: str) -> ModuleType:
        """A solver core module (``shooting``, ``gmres``, ``cgmres``...) bound to this problem."""
        return importlib.import_module(f"{self.module.__name__}.{name}")

    def params(self, values: dict | None = None, **overrides) -> np.ndarray:
        """Parameter vector with named overrides; unknown names raise ``KeyError`` naming them."""
        p = self.p_default.copy()
        names = self.ocp.param_names
        for k, v in {**(values or {}), **overrides}.items():
            if k not in names:
                raise KeyError(f"unknown parameter {k!r} for problem {self.ocp.name!r}; known: {', '.join(names)}")
            try:
                val = float(v)
            except (TypeError, ValueError):
                raise TypeError(f"parameter {k!r}: expected a number, got {v!r}") from None
            if not np.isfinite(val):
                raise ValueError(f"parameter {k!r}: expected a finite number, got {v!r}")
            p[names.index(k)] = val
        return p


def compile_ocp(ocp: OCP, *, verbose: bool = False) -> CompiledProblem:
    """Derive, generate and compile the kernels of ``ocp`` (cached by its hash).

    Parameters
    ----------
    ocp : OCP
        The symbolic problem; validated first.
    verbose : bool
        Print where the kernels come from and how long it took.

    Returns
    -------
    CompiledProblem

    Examples
    --------
    >>> from spacempc.models import rigid_body
    >>> prob = compile_ocp(rigid_body())
    >>> prob.nx, prob.nuc
    (2, 6)
    """
    if not isinstance(ocp, OCP):
        raise TypeError(f"compile_ocp: expected an OCP, got {type(ocp).__name__}")
    ocp.validate()
    name = _package_name(ocp)
    t0 = time.perf_counter()
    if name in _MEMO:
        # Same structure: share the compiled kernels, but take this OCP's own parameter values
        # (the hash leaves them out, so each problem carries its defaults).
        base = _MEMO[name]
        return CompiledProblem(ocp, base.module, base.path, ocp.param_defaults, cached=True, load_s=time.perf_counter() - t0)
    path = cache_dir() / name
    cached = (path / "problem.py").exists()
    derive_s = 0.0
    if not cached:
        d = _derive(ocp)
        derive_s = d.derive_s
        _write_package(path, d.source)
    mod = _import_package(name, path)
    importlib.import_module(f"{name}.problem")
    cp = CompiledProblem(ocp, mod, path, ocp.param_defaults, derive_s=derive_s, cached=cached)
    cp.load_s = time.perf_counter() - t0
    if verbose:
        how = "loaded from cache" if cached else f"derived in {derive_s:.2f} s"
        print(f"spacempc: kernels for {ocp.name!r} {how} ({path})")
    _MEMO[name] = cp
    return cp


def clear_memory_cache() -> None:
    """Forget compiled problems held in this process (the on-disk cache stays)."""
    _MEMO.clear()


def cache_entries() -> list[tuple[str, int]]:
    """Generated packages in :func:`cache_dir`: ``(folder name, size in bytes)``, sorted."""
    root = cache_dir()
    if not root.is_dir():
        return []
    out = []
    for d in sorted(root.glob("spacempc_gen_*")):
        if d.is_dir():
            out.append((d.name, sum(f.stat().st_size for f in d.rglob("*") if f.is_file())))
    return out


def clear_disk_cache() -> int:
    """Delete every generated package in :func:`cache_dir` (they are rebuilt on demand).
    Returns the number of packages removed. Only ``spacempc_gen_*`` folders are touched."""
    n = 0
    for name, _ in cache_entries():
        shutil.rmtree(cache_dir() / name, ignore_errors=True)
        n += 1
    clear_memory_cache()
    return n
