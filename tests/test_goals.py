"""The issues' quantitative goals, held as regressions (full-length closed loops)."""

import numpy as np
import pytest

from spacempc import scenario as sc
from spacempc.studies.compare import compare


def test_issue5_goal_on_the_cooperative_scenario():
    """Best remedy vs the paper's deadband on scenario 2: >= 50 % fewer firings, >= 30 % less
    impulse, final error and max gap error no worse, opposing thrusters never on together."""
    table = compare("cooperative", variants=["signed_cruise_pwpf"], keep_results=False)
    paper, best = table.row("cooperative", "paper"), table.row("cooperative", "signed_cruise_pwpf")
    assert best["firings"] <= 0.5 * paper["firings"]
    assert best["impulse_Ns"] <= 0.7 * paper["impulse_Ns"]
    assert best["final_error_m"] <= paper["final_error_m"]
    assert best["max_gap_error_m"] <= paper["max_gap_error_m"]
    assert best["time_both_on_s"] == 0.0


def _closed_loop_cost(res, Q, R, x_target):
    e = res.x - np.asarray(x_target)
    return float(np.sum(0.5 * (np.einsum("ij,j,ij->i", e, Q, e) + np.einsum("ij,j,ij->i", res.u, R, res.u))) * res.dt)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["direct", "cooperative"])
def test_closed_loop_cost_within_one_percent_of_exact_nmpc(name):
    """C/GMRES against IPOPT (exact NMPC of the same OCP) over the whole scenario, ideal
    actuators: closed-loop cost (without the solver's dummy terms) within 1 %."""
    costs = {}
    for kind in ("cgmres", "ipopt"):
        s = sc.load(name, ["actuator.kind=ideal", f"solver.kind={kind}"])
        built = sc.build(s)
        res = built.simulate()
        costs[kind] = _closed_loop_cost(res, np.array(s.cost.Q), np.array(s.cost.R), s.task.x_target)
    assert abs(costs["cgmres"] / costs["ipopt"] - 1.0) < 0.01
