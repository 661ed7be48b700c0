"""Generated kernels against independent finite differences of SymPy's own H, f, phi."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

import spacempc as smp
from spacempc.models import flexible_chain, rigid_body

RNG = np.random.default_rng(0)


def _independent(ocp):
    """H(x, z, lmd), f(x, z), phi(x) by sympy.lambdify (no CSE, no numba): a separate path."""
    lmd = [sp.Symbol(f"l{i}") for i in range(ocp.nx)]
    args = [ocp.t, ocp.x, ocp.z, lmd, ocp.p]
    H = sp.lambdify(args, ocp.hamiltonian(lmd), "math")
    f = sp.lambdify(args, list(ocp.dynamics), "math")
    phi = sp.lambdify([ocp.t, ocp.x, ocp.p], ocp.terminal_cost, "math")
    return H, f, phi


def _fd_grad(fun, v, eps=1e-4):
    g = np.zeros(len(v))
    for i in range(len(v)):
        e = np.zeros(len(v))
        e[i] = eps
        g[i] = (fun(v + e) - fun(v - e)) / (2 * eps)
    return g


def _point(ocp):
    x = RNG.normal(size=ocp.nx) * 3
    z = RNG.normal(size=ocp.nuc) * 5
    lmd = RNG.normal(size=ocp.nx) * 10
    p = ocp.param_defaults * (1 + 0.1 * RNG.random(ocp.np))
    p[ocp.param_names.index("sf1")] = 2.0  # a non-zero terminal cost so phi_x is exercised
    return 0.3, x, z, lmd, p


@pytest.mark.parametrize("builder", [rigid_body, flexible_chain])
def test_first_derivatives_match_finite_differences(builder):
    ocp = builder()
    prob = smp.compile_ocp(ocp)
    Hs, fs, phis = _independent(ocp)
    for _ in range(3):
        t, x, z, lmd, p = _point(ocp)
        hx, hu = np.zeros(ocp.nx), np.zeros(ocp.nuc)
        prob.hxhu(t, x, z, lmd, p, hx, hu)
        hx_fd = _fd_grad(lambda xx: Hs(t, xx, z, lmd, p), x)
        hu_fd = _fd_grad(lambda zz: Hs(t, x, zz, lmd, p), z)
        np.testing.assert_allclose(hx, hx_fd, rtol=1e-6, atol=1e-5)
        np.testing.assert_allclose(hu, hu_fd, rtol=1e-6, atol=1e-5)
        out = np.zeros(ocp.nx)
        prob.f(t, x, z, p, out)
        np.testing.assert_allclose(out, fs(t, x, z, lmd, p), rtol=1e-12, atol=1e-12)
        prob.phix(t, x, p, out)
        np.testing.assert_allclose(out, _fd_grad(lambda xx: phis(t, xx, p), x), rtol=1e-6, atol=1e-5)
        # the separate hu kernel agrees with the fused one
        hu2 = np.zeros(ocp.nuc)
        prob.hu(t, x, z, lmd, p, hu2)
        np.testing.assert_allclose(hu2, hu, rtol=1e-14, atol=1e-12)


@pytest.mark.parametrize("builder", [rigid_body, flexible_chain])
def test_second_derivatives_match_finite_differences_of_first(builder):
    ocp = builder()
    prob = smp.compile_ocp(ocp)
    nx, nuc = ocp.nx, ocp.nuc
    t, x, z, lmd, p = _point(ocp)

    def hx_of(xx, zz):
        hx, hu = np.zeros(nx), np.zeros(nuc)
        prob.hxhu(t, xx, zz, lmd, p, hx, hu)
        return hx, hu

    def jac(fun, v, m, eps=1e-4):
        J = np.zeros((m, len(v)))
        for i in range(len(v)):
            e = np.zeros(len(v))
            e[i] = eps
            J[:, i] = (fun(v + e) - fun(v - e)) / (2 * eps)
        return J

    def fvec(xx, zz):
        out = np.zeros(nx)
        prob.f(t, xx, zz, p, out)
        return out

    cases = [
        ("hxx", (nx, nx), lambda: jac(lambda xx: hx_of(xx, z)[0], x, nx)),
        ("hxu", (nx, nuc), lambda: jac(lambda zz: hx_of(x, zz)[0], z, nx)),
        ("huu", (nuc, nuc), lambda: jac(lambda zz: hx_of(x, zz)[1], z, nuc)),
    ]
    for name, shape, fd in cases:
        out = np.zeros(shape)
        getattr(prob, name)(t, x, z, lmd, p, out)
        np.testing.assert_allclose(out, fd(), rtol=1e-5, atol=1e-4, err_msg=name)
    out = np.zeros((nx, nx))
    prob.fx(t, x, z, p, out)
    np.testing.assert_allclose(out, jac(lambda xx: fvec(xx, z), x, nx), rtol=1e-6, atol=1e-6)
    out = np.zeros((nx, nuc))
    prob.fu(t, x, z, p, out)
    np.testing.assert_allclose(out, jac(lambda zz: fvec(x, zz), z, nx), rtol=1e-6, atol=1e-6)


def test_time_varying_problem_has_time_derivatives():
    ocp = smp.OCP("tv")
    (x,) = ocp.states("x", units="m")
    (u,) = ocp.inputs("u", units="N")
    ocp.dynamics = [u * sp.cos(ocp.t)]
    ocp.stage_cost = (x - sp.sin(ocp.t)) ** 2 / 2 + u**2 / 2
    prob = smp.compile_ocp(ocp)
    out = np.zeros(1)
    t = 0.7
    prob.ft(t, np.array([0.2]), np.array([1.5]), prob.p_default, out)
    assert out[0] == pytest.approx(-1.5 * np.sin(t))
    hx = np.zeros(1)
    prob.hxt(t, np.array([0.2]), np.array([1.5]), np.array([0.0]), prob.p_default, hx)
    assert hx[0] == pytest.approx(-np.cos(t))


def test_params_overrides_and_errors(rigid_problem):
    p = rigid_problem.params(m=100.0)
    assert p[rigid_problem.ocp.param_names.index("m")] == 100.0
    assert rigid_problem.p_default[rigid_problem.ocp.param_names.index("m")] == 90.0
    with pytest.raises(KeyError, match="mass"):
        rigid_problem.params(mass=1.0)
    with pytest.raises(ValueError, match="'m'"):
        rigid_problem.params(m=float("nan"))


def test_cache_is_outside_working_dir_and_reused(tmp_path):
    """A second process loads the package from the cache (no derivation) and writes nothing to cwd."""
    env = dict(os.environ, SPACEMPC_CACHE_DIR=str(tmp_path / "cache"))
    work = tmp_path / "work"
    work.mkdir()
    code = (
        "import spacempc as smp; p = smp.compile_ocp(smp.models.rigid_body(name='cachetest'));"
        "print(p.cached, p.derive_s > 0, p.path)"
    )
    outs = [subprocess.run([sys.executable, "-c", code], cwd=work, env=env, capture_output=True, text=True, check=True).stdout.split() for _ in range(2)]
    assert outs[0][:2] == ["False", "True"]
    assert outs[1][:2] == ["True", "False"]
    assert Path(outs[1][2]).is_relative_to(tmp_path / "cache")
    assert list(work.iterdir()) == []


def test_hash_changes_with_expressions_not_parameter_values():
    a, b = rigid_body(mass_kg=90.0), rigid_body(mass_kg=120.0)
    assert a.hash() == b.hash()
    assert rigid_body(u_max=(40.0, 0.0)).hash() != a.hash()


def test_same_structure_different_parameters_keep_their_own_defaults():
    """Two problems that differ only in parameter values share kernels but not values."""
    a = smp.compile_ocp(rigid_body(mass_kg=90.0, g1=1.0))
    b = smp.compile_ocp(rigid_body(mass_kg=150.0, g1=3.0))
    assert a.module is b.module
    names = a.ocp.param_names
    assert a.p_default[names.index("m")] == 90.0 and b.p_default[names.index("m")] == 150.0
    assert b.p_default[names.index("g1")] == 3.0


def test_cache_command_lists_and_clears(tmp_path, monkeypatch, capsys):
    from spacempc import cli, codegen

    monkeypatch.setenv("SPACEMPC_CACHE_DIR", str(tmp_path))
    codegen.clear_memory_cache()
    smp.compile_ocp(rigid_body(name="cache_cmd"))
    assert cli.main(["cache"]) == 0
    assert "spacempc_gen_cache_cmd" in capsys.readouterr().out
    assert cli.main(["cache", "--clear"]) == 0
    assert codegen.cache_entries() == []
    (tmp_path / "keep.txt").write_text("not ours")
    codegen.clear_disk_cache()
    assert (tmp_path / "keep.txt").exists()
