"""Speed-limited tracking (issue 5): v_ref(e) = vc tanh(e / (vc tau)) and pseudo-Huber position
errors in the stage cost; the defaults stay the paper's."""

import math

import numpy as np
import pytest
import sympy as sp

from spacempc import scenario as sc
from spacempc.studies.compare import VARIANTS, _overrides_for, compare
from spacempc.models import flexible_chain, rigid_body


def _stage_cost_at(ocp, x, u, v, params=None):
    syms = {str(s): s for s in sp.sympify(ocp.stage_cost).free_symbols}
    p = dict(zip(ocp.param_names, ocp.param_defaults))
    p.update(params or {})
    stage = ocp.stage_names  # (u..., v_u..., mu_u...)
    vals = {**dict(zip(ocp.state_names, x)), **dict(zip(stage, [*u, *v]))}
    vals.update(p)
    missing = set(syms) - set(vals)
    assert not missing, missing
    return float(ocp.stage_cost.subs({syms[k]: val for k, val in vals.items() if k in syms}))


@pytest.mark.parametrize("builder", [rigid_body, flexible_chain])
def test_defaults_unchanged(builder):
    a = builder()
    for kw in (dict(v_cruise=0.0, huber_m=0.0), dict(v_cruise=None, huber_m=None, cruise_tau_s=9.0)):
        b = builder(**kw)
        assert a.hash() == b.hash()
        assert a.param_names == b.param_names
    assert not {"v_cruise", "cruise_tau", "huber"} & set(a.param_names)


def test_rigid_cruise_cost_matches_the_formula():
    vc, tau, d = 0.7, 3.0, 0.4
    ocp = rigid_body(v_cruise=vc, cruise_tau_s=tau, huber_m=d)
    p = dict(zip(ocp.param_names, ocp.param_defaults))
    assert (p["v_cruise"], p["cruise_tau"], p["huber"]) == (vc, tau, d)
    x, u, v = (3.0, 0.2), (20.0, -5.0), (1.5, -2.0)
    q1, q2, xf = 900.0, 5e3, 25.0
    e = xf - x[0]
    v_ref = vc * math.tanh(e / (vc * tau))
    expected = 0.5 * (q1 * 2 * d * (math.sqrt(d**2 + e**2) - d) + q2 * (x[1] - v_ref) ** 2
                      + u[0] ** 2 + u[1] ** 2 + 1.0 * (v[0] + v[1]))
    assert _stage_cost_at(ocp, x, u, v) == pytest.approx(expected, rel=1e-12)
    # parameters change the term without rebuilding
    vc2 = 0.3
    v_ref2 = vc2 * math.tanh(e / (vc2 * tau))
    exp2 = expected + 0.5 * q2 * ((x[1] - v_ref2) ** 2 - (x[1] - v_ref) ** 2)
    assert _stage_cost_at(ocp, x, u, v, {"v_cruise": vc2}) == pytest.approx(exp2, rel=1e-12)


def test_chain_cruise_term_only_replaces_the_velocity_errors():
    vc, tau = 0.5, 4.0
    base, ocp = flexible_chain(), flexible_chain(v_cruise=vc, cruise_tau_s=tau)
    x = (5.0, 0.3, 3.6, 0.25, 2.0, 0.35)
    u, v = (10.0, -3.0), (2.0, -1.0)
    xf = (26.5, 0.0, 25.0, 0.0, 23.5, 0.0)
    diff = _stage_cost_at(ocp, x, u, v) - _stage_cost_at(base, x, u, v)
    expected = 0.0
    for ip, iv in ((0, 1), (2, 3), (4, 5)):
        v_ref = vc * math.tanh((xf[ip] - x[ip]) / (vc * tau))
        expected += 0.5 * 1e5 * ((x[iv] - v_ref) ** 2 - x[iv] ** 2)
    assert diff == pytest.approx(expected, rel=1e-10)


def test_reference_shape():
    """Near the target v_ref ~ e / tau; far away it saturates at the cruise speed."""
    vc, tau = 0.5, 4.0
    v_ref = lambda e: vc * np.tanh(e / (vc * tau))  # noqa: E731
    assert v_ref(0.01) == pytest.approx(0.01 / tau, rel=1e-4)
    assert v_ref(25.0) == pytest.approx(vc, rel=1e-8)
    assert v_ref(-25.0) == pytest.approx(-vc, rel=1e-8)
    # pseudo-Huber: e^2 near 0, slope bounded by 2 d far away
    d = 0.5
    hub = lambda e: 2 * d * (np.sqrt(d**2 + e**2) - d)  # noqa: E731
    assert hub(1e-3) == pytest.approx(1e-6, rel=1e-5)
    assert (hub(25.0) - hub(24.0)) < 2 * d


def test_generated_kernels_evaluate_the_new_term():
    from spacempc.codegen import compile_ocp

    ocp = flexible_chain(v_cruise=0.5, cruise_tau_s=4.0, huber_m=0.5)
    cp = compile_ocp(ocp)
    x = np.array([5.0, 0.3, 3.6, 0.25, 2.0, 0.35])
    z = np.zeros(ocp.nuc)
    z[:2] = (10.0, -3.0)
    z[2:4] = (2.0, -1.0)
    L = cp.L(0.0, x, z, cp.p_default)
    assert L == pytest.approx(_stage_cost_at(ocp, x, z[:2], z[2:4]), rel=1e-10)


def test_builders_reject_bad_values():
    with pytest.raises(ValueError, match="v_cruise"):
        rigid_body(v_cruise=-1.0)
    with pytest.raises(ValueError, match="cruise_tau_s"):
        flexible_chain(v_cruise=0.5, cruise_tau_s=0.0)
    with pytest.raises(ValueError, match="huber_m"):
        flexible_chain(huber_m=float("nan"))


def test_scenario_keys():
    s = sc.load("cooperative", ["cost.v_cruise_m_per_s=0.5", "cost.cruise_tau_s=4", "cost.huber_m=0.5"])
    assert (s.cost.v_cruise_m_per_s, s.cost.cruise_tau_s, s.cost.huber_m) == (0.5, 4.0, 0.5)
    ocp = sc.build_ocp(s)
    p = dict(zip(ocp.param_names, ocp.param_defaults))
    assert (p["v_cruise"], p["cruise_tau"], p["huber"]) == (0.5, 4.0, 0.5)
    # the plant stays the paper's model
    assert sc.build_ocp(s, plant=True).hash() == sc.build_ocp(sc.load("cooperative")).hash()
    d = sc.load("direct")
    assert (d.cost.v_cruise_m_per_s, d.cost.huber_m) == (0.0, 0.0)
    assert sc.build_ocp(d).hash() == rigid_body().hash()


@pytest.mark.parametrize("item,key", [
    ("cost.v_cruise_m_per_s=-0.1", "cost.v_cruise_m_per_s"),
    ("cost.v_cruise_m_per_s=fast", "cost.v_cruise_m_per_s"),
    ("cost.cruise_tau_s=0", "cost.cruise_tau_s"),
    ("cost.cruise_tau_s=-2", "cost.cruise_tau_s"),
    ("cost.huber_m=-1", "cost.huber_m"),
    ("cost.huber_m=inf", "cost.huber_m"),
])
def test_scenario_keys_validated(item, key):
    with pytest.raises(sc.ScenarioError) as ei:
        sc.load("cooperative", [item])
    assert ei.value.key == key
    assert key in str(ei.value)


def test_cruise_variants_per_scenario():
    for name in ("signed_cruise", "signed_cruise_pwpf"):
        _, ov = VARIANTS[name]
        direct, coop = _overrides_for(ov, "direct"), _overrides_for(ov, "cooperative")
        assert "cost.v_cruise_m_per_s=1.5" in direct and "cost.v_cruise_m_per_s=0.5" in coop
        assert "cost.input_mode=signed" in coop
        sc.load("direct", list(direct)), sc.load("cooperative", list(coop))  # valid overrides


def test_short_closed_loop_with_the_cruise_variant():
    table = compare("cooperative", variants=["signed_cruise_pwpf"], duration_s=3.0,
                    keep_results=True)
    row = table.row("cooperative", "signed_cruise_pwpf")
    assert row["completed"]
    assert "cost.v_cruise_m_per_s=0.5" in row["overrides"]
    r = table.results[("cooperative", "signed_cruise_pwpf")]
    assert np.all(np.isfinite(r.x)) and np.all(np.isfinite(r.u_mpc))
    assert r.x[-1, 3] > 0.0  # the passive body starts moving toward the target
    # never both opposing thrusters on
    assert not np.any((r.u[:, 0] > 0) & (r.u[:, 1] < 0))
