"""Controller-side remedies in the OCP (issue 5); the defaults stay the paper's."""

import numpy as np
import pytest
import sympy as sp

from spacempc import scenario as sc
from spacempc.sim.actuators import SignedToPair
from spacempc.models import flexible_chain, rigid_body


def _symbols(ocp):
    exprs = [ocp.stage_cost, ocp.terminal_cost, *ocp.dynamics]
    return {str(x): x for e in exprs for x in sp.sympify(e).free_symbols}


@pytest.mark.parametrize("builder", [rigid_body, flexible_chain])
def test_defaults_unchanged(builder):
    a, b = builder(), builder(w_opposing=0.0, w_fuel=0.0)
    assert a.hash() == b.hash()
    assert a.param_names == b.param_names
    assert "w_opp" not in a.param_names and "w_fuel" not in a.param_names


@pytest.mark.parametrize("builder", [rigid_body, flexible_chain])
def test_opposing_and_fuel_terms_in_the_stage_cost(builder):
    ocp = builder(w_opposing=2.0, w_fuel=3.0, fuel_eps_N=0.5)
    sym = _symbols(ocp)
    u1, u2, w_opp, w_fuel, eps = (sym[n] for n in ("u1", "u2", "w_opp", "w_fuel", "fuel_eps"))
    base = builder().stage_cost
    extra = sp.simplify(ocp.stage_cost - base)
    expected = (-w_opp * u1 * u2 + w_fuel * (sp.sqrt(u1**2 + eps**2) - eps + sp.sqrt(u2**2 + eps**2) - eps)) / 2
    assert sp.simplify(extra - expected) == 0
    p = dict(zip(ocp.param_names, ocp.param_defaults))
    assert (p["w_opp"], p["w_fuel"], p["fuel_eps"]) == (2.0, 3.0, 0.5)


def test_opposing_penalty_is_nonnegative_on_the_box():
    u1, u2 = np.meshgrid(np.linspace(0, 50, 11), np.linspace(-50, 0, 11))
    assert np.all(-u1 * u2 >= 0)


@pytest.mark.parametrize("builder", [rigid_body, flexible_chain])
def test_signed_input_model(builder):
    ocp = builder(signed_input=True)
    assert ocp.nu == 1 and ocp.input_names == ["u1"]
    assert list(ocp.input_lower) == [-50.0] and list(ocp.input_upper) == [50.0]


def test_signed_chain_splits_the_force_onto_the_right_bodies():
    ocp = flexible_chain(signed_input=True, split_eps_N=1e-3)
    sym = _symbols(ocp)
    args = [sym[n] for n in ocp.state_names] + [sym["u1"]] + [sym[n] for n in ocp.param_names]
    f = [sp.lambdify(args, e) for e in ocp.dynamics]
    x = [1.5, 0, 0, 0, -1.5, 0]
    p = list(ocp.param_defaults)
    # +20 N pushes servicer 1 (mass 90) only; -20 N servicer 3 only
    assert f[1](*x, 20.0, *p) == pytest.approx(20.0 / 90.0, rel=1e-4)
    assert f[5](*x, 20.0, *p) == pytest.approx(0.0, abs=1e-4)
    assert f[5](*x, -20.0, *p) == pytest.approx(-20.0 / 90.0, rel=1e-4)
    assert f[1](*x, -20.0, *p) == pytest.approx(0.0, abs=1e-4)


class _Fake:
    nu, nx, dt = 1, 2, 0.01
    stats = None

    def __init__(self, values):
        self.values = list(values)

    def init(self, t, x):
        pass

    def update(self, t, x):
        return np.array([self.values.pop(0)])


def test_signed_to_pair_never_commands_both():
    ad = SignedToPair(_Fake([3.0, -4.0, 0.0]))
    assert ad.nu == 2
    assert ad.update(0, None).tolist() == [3.0, 0.0]
    assert ad.update(0, None).tolist() == [0.0, -4.0]
    assert ad.update(0, None).tolist() == [0.0, 0.0]
    with pytest.raises(ValueError, match="controller"):
        SignedToPair(type("C", (), {"nu": 2})())


def test_scenario_keys_reach_the_ocp_and_are_validated():
    s = sc.load("cooperative", ["cost.w_fuel=10", "cost.w_opposing=1"])
    ocp = sc.build_ocp(s)
    assert "w_fuel" in ocp.param_names and "w_opp" in ocp.param_names
    assert sc.build_ocp(s, plant=True).param_names == sc.build_ocp(sc.load("cooperative")).param_names
    with pytest.raises(sc.ScenarioError, match="cost.w_opposing"):
        sc.load("direct", ["cost.input_mode=signed", "cost.w_opposing=1"])
    with pytest.raises(sc.ScenarioError, match="cost.input_mode"):
        sc.load("direct", ["cost.input_mode=single"])
    with pytest.raises(sc.ScenarioError, match="actuator.off_N"):
        sc.load("direct", ["actuator.kind=schmitt", "actuator.off_N=6"])
    assert sc.load("direct").cost.input_mode == "pair"  # paper default


def test_signed_scenario_builds_a_pair_plant():
    b = sc.build(sc.load("direct", ["cost.input_mode=signed", "simulation.duration_s=0.5"]))
    assert isinstance(b.controller, SignedToPair)
    assert b.plant.nu == 2
    r = b.simulate()
    m = r.metrics(b.task)
    assert m["time_both_on_s"] == 0.0 and m["completed"]
