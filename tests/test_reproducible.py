"""A closed loop computes the same bits whether its kernels were just compiled or loaded from
the disk cache, in any process (issue 8). Each run is a fresh subprocess: the first one compiles
into an empty cache, the second loads what the first cached, and their trajectory.csv files
must agree to the last bit (every column but the wall-clock update_time_s).

The model is a cart-pole swing-up: with fast-math reassociation the cold and warm runs of this
very test differed from the 131st sample on (and the pendulum fell in one, swung up in the other).
"""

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
