"""Multibody test systems: the library's examples (spacempc.multibody.examples) and the paper's
chain written with the multibody front end."""

import math

import numpy as np

from spacempc.multibody import PlanarSystem
from spacempc.multibody.examples import servicer_ocp, servicer_system  # noqa: F401

#: State order of :func:`chain_1d` from the paper's chain (positions first, then velocities).
CHAIN_PERM = [0, 2, 4, 1, 3, 5]


def chain_1d():
    """The paper's flexible chain (eq. 6-11) by the multibody front end, one translational
    degree of freedom per body (``dofs="x"``), with the chain's cost in the state order
    :data:`CHAIN_PERM`. Returns the system and its built model."""
    s = PlanarSystem("chain_mb")
    bodies = [s.free_body(nm, mass_kg=mk, inertia_kgm2=1.0, dofs="x")
              for nm, mk in (("s1", 90.0), ("tgt", 400.0), ("s3", 90.0))]
    for a, b in zip(bodies[:-1], bodies[1:]):
        # spring k (pos_b - pos_a + l) + c (vel_b - vel_a) on a: grasp offset -l on a
        s.grasp(a, (-1.5, 0.0), b, (0.0, 0.0), stiffness=(10.0, 0.0, 0.0), damping=(1000.0, 0.0, 0.0))
    s.thruster(bodies[0], (0.0, 0.0), 0.0, 50.0)
    s.thruster(bodies[2], (0.0, 0.0), math.pi, 50.0)
    m = s.build()
    ocp = m.ocp
    Q = np.array([4e3, 1e5, 4e3, 1e5, 4e3, 1e5])[CHAIN_PERM]
    xt = np.array([26.5, 0.0, 25.0, 0.0, 23.5, 0.0])[CHAIN_PERM]
    pos = m.q
    w = ocp.param("w_gap", 200.0, units="1/m^2")
    gap = ocp.param("gap", 1.5, units="m")
    extra = sum(w * (pos[i] - pos[i + 1] - gap) ** 2 for i in range(2))
    m.tracking_cost(x_target=list(xt), Q=list(Q), R=[1.0, 1.0], g1=10.0, extra=extra)
    return s, m
