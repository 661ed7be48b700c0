"""Multibody front end: free-flying servicers with arms, grasps, thrusters, orbit (the paper's eq. 1).

Declare bodies, joints, grasps and actuators with :class:`PlanarSystem` and get an
:class:`~spacempc.ocp.OCP` with implicit dynamics ``H(q) q'' = Q - C(q, q')`` that the
C/GMRES variants and the IPOPT baseline solve without ever inverting ``H`` symbolically.

>>> from spacempc.multibody import PlanarSystem
>>> s = PlanarSystem("servicer")
>>> base = s.free_body("base", mass_kg=100.0, inertia_kgm2=10.0)
>>> arm = s.link("l1", parent=base, at_m=(0.5, 0.0), length_m=1.0, mass_kg=5.0, motor_max_Nm=10.0)
>>> s.thruster(base, at_m=(-0.5, 0.0), direction_rad=0.0, f_max_N=10.0)
'base_thr1'
>>> model = s.build()
>>> model.ocp.nx, model.ocp.nu, [str(q) for q in model.q]
(8, 2, ['base_x', 'base_y', 'base_th', 'l1_q'])
"""

from .planar import Body, MultibodyModel, PlanarSystem

__all__ = ["PlanarSystem", "Body", "MultibodyModel"]
