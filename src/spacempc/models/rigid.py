"""Scenario 1 model: a rigid body pushed directly by two ON-OFF thrusters (SPEC §2.1, eq. 2–3)."""

from __future__ import annotations

from typing import Literal

from ..config.fields import key
from ..ocp import OCP
from ._common import bounded_thrusters, paper_cost, remedy_cost, scalar, signed_thruster
from .spec import ModelSection, ModelSpec, register

__all__ = ["rigid_body", "RigidModel", "SPEC"]


def rigid_body(
    mass_kg: float = 90.0,
    Q=(900.0, 5e3),
    R=(1.0, 1.0),
    r_dummy=(0.0, 0.0),
    g1: float = 1.0,
    u_min=(0.0, -50.0),
    u_max=(50.0, 0.0),
    x_target=(25.0, 0.0),
    S_f=None,
    name: str = "rigid",
    *,
    w_opposing: float = 0.0,
    w_fuel: float = 0.0,
    fuel_eps_N: float = 1.0,
    signed_input: bool = False,
    v_cruise: float | None = None,
    cruise_tau_s: float = 5.0,
    huber_m: float | None = None,
) -> OCP:
    """The servicers rigidly attached to the passive body: ``x1' = x2, x2' = (u1 + u2) / m``.

    Parameters
    ----------
    mass_kg : float
        Mass of the stack ``m``, kg (paper: 90).
    Q : (2,) weights on (position error, m^-2; velocity error, (m/s)^-2).
    R : (2,) weights ``r1, r2`` on the thrust commands, N^-2.
    r_dummy : (2,) weights ``r3, r4`` on the dummy inputs, N^-2 (paper: 0).
    g1 : float
        Linear dummy-input weight of SPEC §4 (paper: 1), N^-1.
    u_min, u_max : (2,) thrust boxes, N (paper: u1 in [0, 50], u2 in [-50, 0]).
    x_target : (2,) target state (25 m, 0 m/s).
    S_f : (2,) terminal weights, or None for phi = 0 (paper).
    w_opposing, w_fuel, fuel_eps_N : float
        Optional remedy terms of :func:`~spacempc.models._common.remedy_cost` (default 0: none).
    signed_input : bool, default False
        One signed input ``u1`` in ``[u_min[1], u_max[0]]`` instead of the thruster pair (use
        with :class:`spacempc.sim.actuators.SignedToPair`); ``R`` and ``r_dummy`` are averaged.
    v_cruise, cruise_tau_s, huber_m : float, optional
        Speed-limited tracking of :func:`~spacempc.models._common.cruise_errors` (default
        None: none): velocity error ``x2 - v_ref(e)``, ``v_ref = v_cruise tanh(e / (v_cruise
        cruise_tau_s))``, ``e = xf1 - x1`` (m/s, s); pseudo-Huber position error (m).

    Every weight, the mass and the target are parameters of the OCP (``m``, ``q1, q2``,
    ``r1..r4``, ``g1``, ``xf1, xf2``, ``sf1, sf2``): change them without recompiling.

    Examples
    --------
    >>> ocp = rigid_body()
    >>> ocp.state_names, ocp.input_names, ocp.nuc
    (['x1', 'x2'], ['u1', 'u2'], 6)
    """
    m_val = scalar("mass_kg", mass_kg, positive=True)
    ocp = OCP(name)
    x1, x2 = ocp.states("x1 x2", units="m m/s")
    if signed_input:
        us, vs = signed_thruster(ocp, u_min, u_max)
        R = [sum(float(r) for r in R) / len(R)]
        r_dummy = [sum(float(r) for r in r_dummy) / len(r_dummy)]
    else:
        us, vs = bounded_thrusters(ocp, u_min, u_max)
    m = ocp.param("m", m_val, units="kg")
    ocp.dynamics = [x2, sum(us) / m]
    extra = remedy_cost(ocp, us, w_opposing=0.0 if signed_input else w_opposing, w_fuel=w_fuel,
                        fuel_eps_N=fuel_eps_N)
    paper_cost(ocp, [x1, x2], us, vs, Q=Q, R=R, r_dummy=r_dummy, g1=g1, x_target=x_target, S_f=S_f,
               extra=extra, pairs=[(0, 1)], v_cruise=v_cruise, cruise_tau_s=cruise_tau_s,
               huber_m=huber_m)
    ocp.validate()
    return ocp


class RigidModel(ModelSection):
    """``[model]`` of ``kind = "rigid"``: the rigid stack of eq. 2-3."""

    kind: Literal["rigid"] = key(doc=ModelSection.KIND_DOC)
    mass_kg: float = key(unit="kg", gt=0.0, doc="mass of the rigid stack")

    def builder_kwargs(self) -> dict:
        return {"mass_kg": self.mass_kg}


SPEC = register(ModelSpec(
    name="rigid",
    description="servicers rigidly attached to the passive body: one mass, eq. 2-3",
    section=RigidModel,
    builder=rigid_body,
    state_names=("x1", "x2"),
    state_units=("m", "m/s"),
    input_names=("u1", "u2"),
    body_names=("passive body",),
    body_of_state=(0, 0),
    position_index=(0,),
    input_labels=("thruster of servicer 1", "thruster of servicer 2"),
    tracked_body=0,
    fault_params={"mass_scale": ("m",)},
))
