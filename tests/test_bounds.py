"""Dummy-input bounds along a closed loop of the paper's scenario 1 (ideal actuators)."""

import numpy as np

import spacempc as smp
from spacempc.sim.actuators import Ideal
from spacempc.models import rigid_body
from spacempc.sim.plant import RK4Plant
from spacempc.sim.simulate import simulate


def test_inputs_stay_in_their_boxes_and_constraints_hold():
    ocp = rigid_body()
    prob = smp.compile_ocp(ocp)
    ctrl = smp.CGMRES(prob, smp.Horizon(3.0, 1.0), smp.SolverSettings(dt=0.01, N=50, kmax=5))
    C_max = []

    class Recording:
        """Wraps the controller to record |C| of the first stage after every update."""

        def __getattr__(self, name):
            return getattr(ctrl, name)

        def update(self, t, x):
            u = ctrl.update(t, x)
            z = ctrl.stages[0]
            C = [(z[i] - b.centre) ** 2 - b.half_width**2 + z[ocp.nu + i] ** 2 for i, b in enumerate(ocp.bounds)]
            C_max.append(max(abs(c) for c in C))
            return u

    res = simulate(Recording(), RK4Plant(prob), Ideal(), np.zeros(2), 30.0)
    lo, hi = ocp.input_lower, ocp.input_upper
    width = hi - lo
    # within 1.5 % of the box width (the continuation overshoots briefly when a bound activates)
    assert np.all(res.u_mpc >= lo - 0.015 * width) and np.all(res.u_mpc <= hi + 0.015 * width)
    # |C| in N^2 relative to the squared half-width (625 N^2): small along the whole run
    assert np.median(C_max) < 1e-3 * 625 and max(C_max) < 0.05 * 625
    assert abs(res.x_final[0] - 25.0) < 0.1
