"""A closed loop computes the same bits whether its kernels were just compiled or loaded from
the disk cache, in any process (issue 8). Each run is a fresh subprocess: the first one compiles
into an empty cache, the second loads what the first cached, and their trajectory.csv files
must agree to the last bit (every column but the wall-clock update_time_s).

The model is a cart-pole swing-up: with fast-math reassociation the cold and warm runs of this
very test differed from the 131st sample on (and the pendulum fell in one, swung up in the other).
"""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pandas as pd
import pytest

SCRIPT = textwrap.dedent('''
    import sys
    import numpy as np
    import sympy as sp
    import spacempc as smp

    out, shooting, derivatives = sys.argv[1:4]
    ocp = smp.OCP("cartpole_repro")
    y, th, dy, dth = ocp.states("y th dy dth", units="m rad m/s rad/s")
    (u,) = ocp.inputs("u", units="N")
    mc, mp, l, g = (ocp.param(n, v) for n, v in (("mc", 2.0), ("mp", 0.2), ("l", 0.5), ("g", 9.80665)))
    den = mc + mp * sp.sin(th) ** 2
    ocp.dynamics = [dy, dth, (u + mp * sp.sin(th) * (l * dth**2 + g * sp.cos(th))) / den,
                    (-u * sp.cos(th) - mp * l * dth**2 * sp.cos(th) * sp.sin(th)
                     - (mc + mp) * g * sp.sin(th)) / (l * den)]
    ocp.bound_input(u, -15.0, 15.0, dummy_weight=0.1)
    e = 2.5 * y**2 + 10 * (th - sp.pi) ** 2 + 0.01 * dy**2 + 0.01 * dth**2
    ocp.stage_cost = (e + u**2) / 2
    ocp.terminal_cost = e / 2
    settings = smp.SolverSettings(dt=0.001, N=50, kmax=5, h=1e-8, shooting=shooting, derivatives=derivatives)
    ctrl = smp.CGMRES(ocp, smp.Horizon(2.0, 1.0), settings)
    result = smp.simulate(ctrl, smp.RK4Plant(ocp), smp.Ideal(), x0=np.zeros(4), duration_s=0.5)
    result.save(out)
''')


def _run(tmp_path, cache, name, shooting, derivatives):
    out = tmp_path / name
    env = dict(os.environ, SPACEMPC_CACHE_DIR=str(cache), MPLBACKEND="Agg")
    subprocess.run([sys.executable, "-c", SCRIPT, str(out), shooting, derivatives], check=True, env=env,
                   capture_output=True, timeout=600)
    return pd.read_csv(out / "trajectory.csv").drop(columns=["update_time_s"])


@pytest.mark.parametrize("shooting,derivatives", [
    ("single", "fd"),
    pytest.param("single", "exact", marks=pytest.mark.slow),
    pytest.param("multiple", "fd", marks=pytest.mark.slow),
    pytest.param("multiple", "exact", marks=pytest.mark.slow),
])
def test_cold_and_warm_cache_runs_are_bit_identical(tmp_path, shooting, derivatives):
    cache = tmp_path / "cache"
    cold = _run(tmp_path, cache, "cold", shooting, derivatives)
    assert any(cache.iterdir()), "the first run should have filled the kernel cache"
    warm = _run(tmp_path, cache, "warm", shooting, derivatives)
    assert list(cold.columns) == list(warm.columns)
    num = cold.select_dtypes("number").columns
    a, b = cold[num].to_numpy(), warm[num].to_numpy()
    differ = np.flatnonzero((a != b).any(axis=1))
    assert differ.size == 0, (f"cold and warm runs differ from sample {differ[0]} on "
                              f"(max |diff| {np.abs(a - b).max():.3g})")
    assert (cold["status"] == warm["status"]).all()


MULTIBODY_SCRIPT = textwrap.dedent('''
    import json
    import sys
    import numpy as np
    import spacempc as smp
    from spacempc.codegen import compile_ocp
    from spacempc.multibody.examples import servicer_ocp

    out, derivatives = sys.argv[1:3]
    ocp = servicer_ocp(1, name="serv1_repro").ocp
    mod = compile_ocp(ocp).problem

    def compiled():
        return sorted(k[1:-2] for k in dir(mod) if k.endswith("_k") and getattr(mod, k).compiled)

    at_import = compiled()
    settings = smp.SolverSettings(dt=0.01, N=20, kmax=3, shooting="single", derivatives=derivatives)
    ctrl = smp.CGMRES(ocp, smp.Horizon(1.0, 1.0), settings)
    result = smp.simulate(ctrl, smp.RK4Plant(ocp), smp.Ideal(), x0=np.zeros(ocp.nx), duration_s=2.0)
    result.save(out)
    print(json.dumps({"at_import": at_import, "after": compiled()}))
''')

#: The IR kernels a closed loop of single shooting with finite differences compiles: the stage
#: cache, the plant's f, the initialisation's gradient and Hessian, and f_dir (simulate's check of
#: the prediction step takes f_x); hxhu_dir (most of the generated code) and plain hxhu are left out.
FD_KERNELS = ["f", "f_dir", "f_keep", "hu", "hu_dirz", "hxhu_kept"]


def _mb_run(tmp_path, cache, name, derivatives="fd"):
    out = tmp_path / name
    env = dict(os.environ, SPACEMPC_CACHE_DIR=str(cache), MPLBACKEND="Agg")
    r = subprocess.run([sys.executable, "-c", MULTIBODY_SCRIPT, str(out), derivatives], check=True, env=env,
                       capture_output=True, text=True, timeout=600)
    return pd.read_csv(out / "trajectory.csv").drop(columns=["update_time_s"]), json.loads(r.stdout.splitlines()[-1])


def test_multibody_kernels_cold_and_warm_runs_are_bit_identical(tmp_path):
    """The implicit models' LLVM IR kernels are compiled with ``reassoc`` (``_jit.IR_FASTMATH``):
    standalone C callbacks, called by symbol and never inlined, so the machine code a process
    compiles is the code it caches. A servicer with a 1-link arm, 200 closed-loop samples: the
    run that compiled its kernels and the run that loaded them agree to the last bit. (This loop
    is sensitive: with and without ``reassoc`` its inputs differ by 1e-2 N m within 2 s.)

    The callbacks compile when first needed (``_implicit.LazyKernel``): the cold fd run compiles
    only the kernels it calls, the warm one loads exactly those at import (its solver, loaded
    from numba's cache, calls them through its pointer slots), a process that finds the solver
    cached but no kernel marked compiles each kernel at its first call, and an exact run
    compiles the directional ones."""
    from spacempc._jit import FASTMATH, IR_FASTMATH

    assert "reassoc" in IR_FASTMATH and "reassoc" not in FASTMATH
    cache = tmp_path / "cache"
    cold, kc = _mb_run(tmp_path, cache, "cold")
    warm, kw = _mb_run(tmp_path, cache, "warm")
    assert kc == {"at_import": [], "after": FD_KERNELS}
    assert kw == {"at_import": FD_KERNELS, "after": FD_KERNELS}
    assert len(cold) == 200 and list(cold.columns) == list(warm.columns)
    num = cold.select_dtypes("number").columns
    a, b = cold[num].to_numpy(), warm[num].to_numpy()
    differ = np.flatnonzero((a != b).any(axis=1))
    assert differ.size == 0, (f"cold and warm runs differ from sample {differ[0]} on "
                              f"(max |diff| {np.abs(a - b).max():.3g})")
    # a solver loaded from numba's cache in a process that did not compile the kernels it calls
    # (another process wrote that cache after this one imported the module: parallel workers on
    # an empty cache): each kernel compiles at its first call, and the run is the same
    for marker in cache.glob("spacempc_gen_serv1_repro_*/*.compiled"):
        marker.unlink()
    late, kl = _mb_run(tmp_path, cache, "late")
    assert kl == {"at_import": [], "after": FD_KERNELS}
    assert (late[num].to_numpy() == a).all(), "a kernel compiled at its first call changed the run"
    exact, ke = _mb_run(tmp_path, cache, "exact", "exact")
    # the exact sweeps read the stage cache: their kernels load the factorisation, never
    # compiling the hxhu_dir that evaluates everything itself
    assert ke["at_import"] == FD_KERNELS and ke["after"] == sorted(FD_KERNELS + ["f_dir_kept", "f_dir_store", "hxhu_dir_kept"])
    assert (exact["status"] == "ok").all()
    # the exact controller follows the same loop (its derivatives are the fd ones' limit)
    assert np.abs(exact["s1b_x"] - cold["s1b_x"]).max() < 1e-3


KERNEL_PROBE = textwrap.dedent('''
    import numpy as np
    from spacempc import _jit
    import importlib
    g = importlib.import_module("spacempc.solver.gmres")

    x, k, r = g.gmres(np.array([[4.0, 1.0], [2.0, 3.0]]), np.array([1.0, 2.0]))
    assert np.allclose(np.array([[4.0, 1.0], [2.0, 3.0]]) @ x, [1.0, 2.0])
    print(_jit.KERNEL_DIGEST, len(g.arnoldi_givens.stats.cache_hits) > 0,
          g.arnoldi_givens._cache._cache_path)
''')


def _probe(src, cache):
    env = dict(os.environ, SPACEMPC_CACHE_DIR=str(cache), PYTHONPATH=str(src))
    out = subprocess.run([sys.executable, "-c", KERNEL_PROBE], check=True, env=env, capture_output=True,
                         text=True, timeout=600, cwd=src).stdout.split()
    digest, hit, path = out
    return digest, hit == "True", path


def test_package_kernels_recompile_when_the_compiler_flags_change(tmp_path):
    """numba invalidates a cached function only when its own source file changes; spacempc's own
    kernels (GMRES) are cached in a folder named by the flags and versions, so a checkout whose
    flags changed in ``_jit.py`` never loads machine code compiled under the old ones."""
    import shutil

    import spacempc

    src = tmp_path / "src"
    shutil.copytree(os.path.dirname(spacempc.__file__), src / "spacempc",
                    ignore=shutil.ignore_patterns("__pycache__"))
    cache = tmp_path / "cache"
    d1, hit1, path1 = _probe(src, cache)
    d2, hit2, path2 = _probe(src, cache)
    assert (hit1, hit2) == (False, True), "the second process should load the first one's GMRES"
    assert d1 == d2 and path1 == path2 and path1.startswith(str(cache / f"numba_kernels_{d1}"))
    assert not (src / "spacempc" / "solver" / "__pycache__").exists() or not any(
        (src / "spacempc" / "solver" / "__pycache__").glob("*.nbi")), "nothing cached in the source tree"
    jit = src / "spacempc" / "_jit.py"
    text = jit.read_text()
    assert 'FASTMATH = {"contract", "arcp", "nsz", "afn"}' in text
    jit.write_text(text.replace('FASTMATH = {"contract", "arcp", "nsz", "afn"}',
                                'FASTMATH = {"contract", "arcp", "nsz", "afn", "reassoc"}'))
    d3, hit3, path3 = _probe(src, cache)
    assert d3 != d1 and not hit3, "new flags must compile GMRES afresh, not load the old machine code"
    assert path3.startswith(str(cache / f"numba_kernels_{d3}"))
