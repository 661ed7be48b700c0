"""The paper's two scenarios, end to end through the scenario files (SPEC §6)."""

import numpy as np

from spacempc import scenario as S


def _run(name, *overrides):
    built = S.build(S.load(name, list(overrides)))
    res = built.simulate()
    return res, res.metrics(built.task)


def test_direct_reaches_the_target_with_ideal_actuators():
    res, m = _run("direct", "actuator.kind=ideal")
    assert m["final_error_m"] < 0.1
    assert m["settling_time_s"] is not None and m["settling_time_s"] < 25.0
    assert m["overshoot_m"] < 0.5
    assert np.all(np.isfinite(res.residual))
    assert np.median(res.residual) < 0.05  # ||F|| is largest only while u1 saturates


def test_cooperative_reaches_the_target_and_keeps_its_gaps():
    res, m = _run("cooperative", "actuator.kind=ideal")
    assert m["final_error_m"] < 0.1
    gaps = np.column_stack([res.x[:, 0] - res.x[:, 2], res.x[:, 2] - res.x[:, 4]])
    # the links never collapse nor stretch beyond a third of their 1.5 m length
    assert gaps.min() > 1.4 and gaps.max() < 2.0
    assert m["max_gap_error_m"] < 0.5


def test_on_off_thrusters_chatter_in_the_cooperative_scenario():
    """Paper, scenario 2: the deadband ON-OFF thrusters switch hundreds of times."""
    _, ideal = _run("cooperative", "actuator.kind=ideal", "simulation.duration_s=40")
    res, m = _run("cooperative", "simulation.duration_s=40")
    assert set(np.unique(res.u_profile[:, 0])) <= {0.0, 50.0}
    assert set(np.unique(res.u_profile[:, 1])) <= {-50.0, 0.0}
    assert m["firings"] > 200
    assert ideal["firings"] <= 4  # the continuous command itself is smooth
