"""The horizon's Euler step against the model's modes (spacempc.solver.discretisation)."""

import io

import numpy as np
import pytest

import spacempc as smp
from spacempc.solver.discretisation import GROWTH_LIMIT, check_euler_step


def spring_damper(k=400.0, c=10.0, m=1.0):
    """m x'' + c x' + k x = u: eigenvalues (-c +- sqrt(c^2 - 4 m k)) / (2 m)."""
    ocp = smp.OCP("spring_damper_check")
    x, v = ocp.states("x v", units="m m/s")
    (u,) = ocp.inputs("u", units="N")
    K = ocp.param("k", k, units="N/m")
    C = ocp.param("c", c, units="N s/m")
    ocp.dynamics = [v, (u - K * x - C * v) / m]
    ocp.stage_cost = x**2 + u**2
    return ocp


def test_growth_and_limit_match_the_analytic_modes():
    k, c = 400.0, 10.0
    lam = np.roots([1.0, c, k])  # -5 +- 19.36j
    prob = smp.compile_ocp(spring_damper(k, c))
    for T, N in ((3.0, 30), (0.3, 30)):
        chk = check_euler_step(prob, T=T, N=N, x=[0.1, 0.0])
        dtau = T / N
        expect = float(np.max(np.abs(1 + lam * dtau)) ** N)
        assert chk.dtau_s == pytest.approx(dtau)
        assert chk.growth == pytest.approx(max(1.0, expect), rel=1e-9)
        assert abs(chk.fastest_mode_per_s - lam[0]) < 1e-6 or abs(chk.fastest_mode_per_s - lam[1]) < 1e-6
        assert chk.ok == (max(1.0, expect) <= GROWTH_LIMIT)
    bad = check_euler_step(prob, T=3.0, N=30, x=[0.1, 0.0])  # dtau 0.1 s: |1 + lam dtau| = 2.0
    assert not bad.ok
    assert bad.dtau_limit_s == pytest.approx(2 * 5.0 / 400.0)  # -2 Re(lam) / |lam|^2 = 0.025 s
    assert "raise solver.N to 120" in bad.message()
    good = check_euler_step(prob, T=0.3, N=30, x=[0.1, 0.0])
    assert good.ok and good.growth == 1.0 and good.dtau_limit_s == np.inf


def test_parameters_change_the_modes_without_recompiling():
    prob = smp.compile_ocp(spring_damper())
    p = prob.params(k=4.0, c=1.0)  # slow and damped: fine at dtau 0.1 s
    assert check_euler_step(prob, T=3.0, N=30, x=[0.1, 0.0], p=p).ok


@pytest.mark.parametrize("kw, match", [(dict(T=0.0, N=10), "T: expected"), (dict(T=1.0, N=0), "N: expected"),
                                       (dict(T=1.0, N=10, x=[0.0]), "x: expected 2"),
                                       (dict(T=1.0, N=10, x=[np.nan, 0.0]), "x: expected 2")])
def test_bad_arguments_are_named(kw, match):
    prob = smp.compile_ocp(spring_damper())
    kw.setdefault("x", [0.0, 0.0])
    with pytest.raises(ValueError, match=match):
        check_euler_step(prob, **kw)


def test_cli_warns_with_the_remedy():
    from spacempc import cli

    err = io.StringIO()
    cli._warn_if_prediction_unstable("demo", {"prediction_euler_growth": 3.4e20,
                                              "prediction_dtau_limit_s": 0.0152}, out=err)
    line = err.getvalue()
    assert line.count("\n") == 1 and "spacempc: warning: demo:" in line
    assert "0.0152 s" in line and "solver.N" in line and "horizon.T_f_s" in line
    quiet = io.StringIO()
    cli._warn_if_prediction_unstable("demo", {"prediction_euler_growth": 1.0}, out=quiet)
    cli._warn_if_prediction_unstable("demo", {}, out=quiet)
    assert quiet.getvalue() == ""


def test_paper_scenarios_pass_the_check():
    from spacempc import factories
    from spacempc.runs import _as_scenario

    for name in ("direct", "cooperative"):
        built = factories.build(_as_scenario(name, ["simulation.duration_s=0.05"]))
        chk = built.prediction_check()
        assert chk is not None and chk.ok, (name, chk)
        m = built.simulate().metrics()
        assert m["prediction_euler_growth"] == chk.growth
        assert "prediction_dtau_limit_s" not in m


@pytest.mark.slow
@pytest.mark.parametrize("name", ["planar_direct", "planar_cooperative", "planar_cooperative_free"])
def test_planar_scenarios_pass_the_check(name):
    """The shipped planar scenarios predict with a stable step (the cooperative ones' first
    grasp values grew their fastest modes 3.4e58x over the horizon: docs/decisions.md)."""
    from spacempc import factories
    from spacempc.runs import _as_scenario

    s = _as_scenario(name)
    chk = check_euler_step(factories.build_ocp(s), s.horizon.T_f_s, s.solver.N, s.task.x0)
    assert chk.ok, chk.message()
