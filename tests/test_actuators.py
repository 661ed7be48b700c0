"""Tests of spacempc.sim.actuators: eq. 4-5 ON-OFF deadband, Ideal, base-class validation."""

import numpy as np
import pytest

from spacempc.sim.actuators import Actuator, Ideal, OnOffDeadband


def test_deadband_thresholds_are_inclusive():
    act = OnOffDeadband(u_max=50.0, deadband=5.0)
    assert act.substeps == 1
    np.testing.assert_array_equal(act.apply(0.0, [5.0, -5.0], 0.01), [[50.0, -50.0]])
    np.testing.assert_array_equal(act.apply(0.01, [np.nextafter(5.0, 0), np.nextafter(-5.0, 0)], 0.01),
                                  [[0.0, 0.0]])
    np.testing.assert_array_equal(act.apply(0.02, [4.999, -4.999], 0.01), [[0.0, 0.0]])
    np.testing.assert_array_equal(act.apply(0.03, [30.0, -30.0], 0.01), [[50.0, -50.0]])


def test_directions_only_fire_their_way():
    act = OnOffDeadband(u_max=50.0, deadband=5.0)
    # wrong-sign commands never fire: thruster 1 pushes +x only, thruster 2 -x only
    np.testing.assert_array_equal(act.apply(0.0, [-40.0, 40.0], 0.01), [[0.0, 0.0]])
    rev = OnOffDeadband(u_max=10.0, deadband=1.0, directions=(-1, +1, +1))
    np.testing.assert_array_equal(rev.apply(0.0, [-1.0, 1.0, 0.5], 0.01), [[-10.0, 10.0, 0.0]])


def test_per_thruster_values():
    act = OnOffDeadband(u_max=[50.0, 20.0], deadband=[5.0, 1.0])
    np.testing.assert_array_equal(act.apply(0.0, [4.0, -1.0], 0.01), [[0.0, -20.0]])
    np.testing.assert_array_equal(act.apply(0.0, [5.0, -0.5], 0.01), [[50.0, 0.0]])
    zero_db = OnOffDeadband(deadband=0.0)
    np.testing.assert_array_equal(zero_db.apply(0.0, [0.0, 0.0], 0.01), [[50.0, -50.0]])


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"u_max": 0.0}, "u_max"),
        ({"u_max": -1.0}, "u_max"),
        ({"u_max": [50.0, 50.0, 50.0]}, "u_max"),
        ({"u_max": float("nan")}, "u_max"),
        ({"deadband": -0.1}, "deadband"),
        ({"deadband": [1.0, 2.0, 3.0]}, "deadband"),
        ({"deadband": "5"}, "deadband"),
        ({"directions": (1, 0)}, "directions"),
        ({"directions": ()}, "directions"),
    ],
)
def test_bad_arguments_name_the_argument(kwargs, name):
    with pytest.raises(ValueError, match=name):
        OnOffDeadband(**kwargs)


def test_apply_validates_inputs():
    act = OnOffDeadband()
    with pytest.raises(ValueError, match="u_mpc"):
        act.apply(0.0, [1.0, 2.0, 3.0], 0.01)
    with pytest.raises(ValueError, match="u_mpc"):
        act.apply(0.0, [np.nan, 0.0], 0.01)
    with pytest.raises(ValueError, match="u_mpc"):
        act.apply(0.0, [[1.0, 2.0]], 0.01)
    with pytest.raises(ValueError, match="dt"):
        act.apply(0.0, [1.0, 2.0], 0.0)
    with pytest.raises(ValueError, match="t"):
        act.apply(float("inf"), [1.0, 2.0], 0.01)
    act.apply(1.0, [1.0, 2.0], 0.01)
    with pytest.raises(ValueError, match="previous"):
        act.apply(0.5, [1.0, 2.0], 0.01)
    act.reset()
    act.apply(0.5, [1.0, 2.0], 0.01)  # fine after reset


def test_ideal_pass_through_and_clip():
    act = Ideal()
    np.testing.assert_array_equal(act.apply(0.0, [3.0, -7.0, 1e3], 0.01), [[3.0, -7.0, 1e3]])
    clip = Ideal(lower=[0.0, -50.0], upper=[50.0, 0.0])
    np.testing.assert_array_equal(clip.apply(0.0, [60.0, 10.0], 0.01), [[50.0, 0.0]])
    with pytest.raises(ValueError, match="u_mpc"):
        clip.apply(0.0, [1.0], 0.01)
    with pytest.raises(ValueError, match="upper"):
        Ideal(lower=1.0, upper=0.0)


class _Pwm(Actuator):
    """A tiny stateful modulator with substeps > 1, to check the base-class design."""

    def __init__(self, u_max=10.0, slots=4):
        super().__init__(nu=1)
        self.substeps = slots
        self.u_max = u_max
        self.calls = 0

    def _reset(self):
        self.calls = 0

    def _apply(self, t, u, dt):
        self.calls += 1
        n_on = int(round(min(abs(u[0]) / self.u_max, 1.0) * self.substeps))
        col = np.zeros(self.substeps)
        col[:n_on] = np.sign(u[0]) * self.u_max
        return col.reshape(-1, 1)


def test_subclass_with_substeps_and_state():
    act = _Pwm()
    prof = act.apply(0.0, [5.0], 0.01)
    assert prof.shape == (4, 1)
    np.testing.assert_array_equal(prof[:, 0], [10.0, 10.0, 0.0, 0.0])
    assert act.calls == 1 and act.last_profile is prof
    act.reset()
    assert act.calls == 0 and act.last_profile is None


def test_subclass_bad_output_is_caught():
    class Bad(Actuator):
        def _apply(self, t, u, dt):
            return np.zeros((2, u.size))

    with pytest.raises(RuntimeError, match="shape"):
        Bad().apply(0.0, [1.0], 0.1)
