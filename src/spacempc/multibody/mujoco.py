"""A :class:`~spacempc.multibody.PlanarSystem` as a MuJoCo model, and a plant stepped by MuJoCo.

:func:`to_mjcf` writes the MJCF of a planar system with the values of its OCP parameters, and
:class:`MujocoPlant` steps that model with MuJoCo's own RK4 integrator, the inputs held over each
sample, behind the same interface as :class:`spacempc.sim.plant.RK4Plant` (``step``, ``measure``,
``transform_input``, ``reset``). The controller keeps its own (SymPy-derived) model: the plant's
mass matrix, bias forces, kinematics, Jacobians and integrator are MuJoCo's.

How each element of the planar system becomes MuJoCo:

* **free body**: a body of ``worldbody`` with a ``slide`` joint along ``x`` and/or ``y`` and a
  ``hinge`` about ``z`` at its origin (its ``dofs``, in that order), and an ``inertial`` with the
  mass at ``com_m`` and the central inertia about ``z``;
* **revolute**: a child body placed so that its point ``child_at_m`` sits on the parent's
  ``at_m`` at angle ``offset_rad``, with a ``hinge`` at ``child_at_m`` carrying the joint's
  ``stiffness`` and ``damping`` (MuJoCo's joint spring, reference 0, and damper);
* **weld**: a child body with no joint;
* **thruster**: a ``site`` at the thruster's point whose ``x`` axis is its direction and a
  ``motor`` actuator on that site (``gear = 1 0 0 0 0 0``: force along the site's ``x``);
* **ideal torque** (``reaction_wheel(spin_state=False)``): a ``motor`` on a site at the body's
  origin with ``gear = 0 0 0 0 0 1`` (torque about ``z``);
* **joint motor** and **reaction wheel** (a massless disc on a revolute joint): a ``motor`` on
  the hinge; MuJoCo needs a positive mass on moving bodies, so a massless body gets
  :data:`MASSLESS_KG` at its joint point, taken off its parent (mass, mass centre and inertia
  adjusted so that the pair's mass properties are unchanged);
* **grasp, rotation**: a ``fixed`` tendon over the hinge angles, ``L = phi_a - phi_b`` (the sum of
  the hinges from each body's root), with the grasp's ``kth``, ``cth`` and rest length
  ``rest_angle_rad`` minus the constant joint offsets;
* **grasp, translation** and **orbit**: MuJoCo has neither a spring whose stiffness and damping
  act on the components of an offset in a body's frame nor a Hill frame, so both are applied by
  a passive-force callback (``mjcb_passive``) computed from MuJoCo's kinematics at every
  evaluation of the dynamics (each RK4 stage): the grasp force ``F = -R_b (K d + C d')`` with
  ``d = R_b' (r_a - r_b)``, on body ``a`` at ``r_a`` and ``-F`` on body ``b`` at ``r_a``
  (equivalent to the grasp's virtual work); the Clohessy-Wiltshire force
  ``m (3 n^2 x + 2 n y', -2 n x')`` at each body's mass centre. Forces go through MuJoCo's
  ``mj_applyFT`` (its Jacobians) into ``qfrc_passive``.

Gravity is off, contacts are disabled and the geometry (boxes, capsules, cylinders derived from
the mass properties and points) is for viewing only.

MuJoCo is an optional dependency: ``pip install "spacempc[mujoco]"``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from ..sim.faults import FaultHooks, resolve_faults
from ..sim.plant import checked_step

__all__ = ["MujocoPlant", "to_mjcf", "system_of", "attach", "parameter_values", "require_mujoco",
           "MASSLESS_KG", "MISSING_MESSAGE"]

#: One line naming the extra, raised as ImportError when MuJoCo is missing.
MISSING_MESSAGE = "the MuJoCo plant (plant.kind = 'mujoco') needs MuJoCo: pip install 'spacempc[mujoco]'"

#: Mass (kg) given to a massless moving body (a reaction wheel's disc) and taken off its parent.
MASSLESS_KG = 1e-9


def require_mujoco():
    """The ``mujoco`` module, or :class:`ImportError` with :data:`MISSING_MESSAGE`."""
    try:
        import mujoco
    except ImportError as e:
        raise ImportError(MISSING_MESSAGE) from e
    return mujoco


# ---------------------------------------------------------------------------------- the system
def system_of(problem):
    """The :class:`~spacempc.multibody.PlanarSystem` an OCP (or a compiled problem) was built
    from, as recorded by :func:`attach` (attribute ``multibody``), or None."""
    from .planar import PlanarSystem

    for src in (problem, getattr(problem, "ocp", None)):
        s = getattr(src, "multibody", None) if src is not None else None
        if isinstance(s, PlanarSystem):
            return s
    return None


def attach(ocp, system) -> None:
    """Record on ``ocp`` the :class:`~spacempc.multibody.PlanarSystem` it was built from
    (``ocp.multibody``), so that ``plant.kind = "mujoco"`` can build the MuJoCo plant.

    Raises
    ------
    ValueError
        When the OCP's states and inputs are not the system's (another system's OCP).
    """
    from .planar import PlanarSystem

    if not isinstance(system, PlanarSystem):
        raise TypeError(f"system: expected a spacempc.multibody.PlanarSystem, got {type(system).__name__}")
    _check_names(system, ocp)
    ocp.multibody = system


def _coords(system) -> list[str]:
    return [f"{b.name}_{d}" for b in system.bodies for d in b.dofs]


def _check_names(system, problem) -> None:
    ocp = getattr(problem, "ocp", problem)
    q = _coords(system)
    xs = q + [f"{n}_d" for n in q]
    us = [a.name for a in system.actuators]
    sn, un = list(getattr(ocp, "state_names", [])), list(getattr(ocp, "input_names", []))
    if sn != xs:
        raise ValueError(f"problem: expected the states of system {system.name!r} ({', '.join(xs)}), "
                         f"got {', '.join(sn) or 'none'}")
    if un != us:
        raise ValueError(f"problem: expected the inputs of system {system.name!r} ({', '.join(us)}), "
                         f"got {', '.join(un) or 'none'}")


def parameter_values(system, problem, p=None) -> dict[str, float]:
    """The physical parameters of ``system`` by name (``<body>_m``, ``<grasp>_kx``, ``n``, ...)
    from the parameter vector ``p`` of ``problem`` (default: its defaults).

    Raises
    ------
    ValueError
        If a parameter the system needs is not a parameter of ``problem``.
    """
    ocp = getattr(problem, "ocp", problem)
    names = list(ocp.param_names)
    p = np.asarray(ocp.param_defaults if p is None else p, dtype=float)
    if p.shape != (len(names),):
        raise ValueError(f"p: expected a parameter vector of shape ({len(names)},), got {p.shape}")
    vals = dict(zip(names, (float(v) for v in p)))
    need = []
    for b in system.bodies:
        need += [f"{b.name}_{k}" for k in ("m", "I", "cx", "cy")]
        if b.kind != "free":
            need += [f"{b.name}_{k}" for k in ("px", "py", "jx", "jy", "off")]
        if b.kind == "revolute":
            need += [f"{b.name}_k", f"{b.name}_c"]
    for g in system.grasps:
        need += [f"{g.name}_{k}" for k in ("ax", "ay", "bx", "by", "kx", "ky", "kth", "cx", "cy", "cth", "th0")]
    for a in system.actuators:
        if a.kind == "thruster":
            need += [f"{a.name}_{k}" for k in ("x", "y", "dir")]
    if system.orbit:
        need.append("n")
    missing = [k for k in need if k not in vals]
    if missing:
        raise ValueError(f"problem: expected the parameters of system {system.name!r}, missing "
                         f"{', '.join(missing)} (was the OCP built by PlanarSystem.build?)")
    return {k: vals[k] for k in need}


# ---------------------------------------------------------------------------------- MJCF
def _f(v: float) -> str:
    return repr(float(v))  # shortest round-trip text: MuJoCo parses the same double back


def _v(*vals) -> str:
    return " ".join(_f(v) for v in vals)


def _path(body):
    out, b = [], body
    while b is not None:
        out.append(b)
        b = b.parent
    return out


def _mass_properties(system, pv):
    """Per body: (mass, com (2,), izz) as MuJoCo gets them (massless bodies moved onto parents)."""
    props = {b.name: [pv[f"{b.name}_m"], np.array([pv[f"{b.name}_cx"], pv[f"{b.name}_cy"]]), pv[f"{b.name}_I"]]
             for b in system.bodies}
    for b in system.bodies:
        if props[b.name][0] >= MASSLESS_KG or b.parent is None:
            continue
        # the massless body gets eps at its joint point (fixed in the parent): same for the pair
        eps = MASSLESS_KG - props[b.name][0]
        props[b.name][1] = np.array([pv[f"{b.name}_jx"], pv[f"{b.name}_jy"]])
        m_old = props[b.name][0]
        props[b.name][0] = MASSLESS_KG
        par = props[b.parent.name]
        if par[0] - eps < MASSLESS_KG:
            continue  # nothing to take it from: an error of eps kg
        r = np.array([pv[f"{b.name}_px"], pv[f"{b.name}_py"]])  # the point, parent frame
        m, c, izz = par
        m2 = m - eps
        c2 = (m * c - eps * r) / m2
        # inertia about c unchanged: izz = izz2 + m2 |c2 - c|^2 + eps |r - c|^2
        izz2 = izz - m2 * float((c2 - c) @ (c2 - c)) - eps * float((r - c) @ (r - c))
        if izz2 <= 0:
            props[b.name][0] = m_old  # cannot compensate: leave it to MuJoCo's check
            continue
        props[b.parent.name] = [m2, c2, izz2]
    return props


def to_mjcf(system, problem=None, p=None, *, timestep_s: float = 1e-3, geometry: bool = True) -> str:
    """The MJCF text of ``system`` with the parameter values of ``problem``.

    Parameters
    ----------
    system : PlanarSystem
    problem : OCP or CompiledProblem, optional
        The system's OCP (default: ``system.build().ocp``); its parameter names give the values.
    p : array_like, optional
        Its parameter vector (default: the problem's defaults).
    timestep_s : float, default 1e-3
        MuJoCo's ``option/timestep`` (s); :class:`MujocoPlant` sets its own per step.
    geometry : bool, default True
        Add geoms for viewing (no contacts, no mass: the ``inertial`` elements hold the mass).

    Returns
    -------
    str
        The model; joints are named after the coordinates (``<body>_x``, ``<body>_th``,
        ``<link>_q``), actuators after the inputs, in the OCP's input order.
    """
    if problem is None:
        problem = system.build().ocp
    pv = parameter_values(system, problem, p)
    ts = float(timestep_s)
    if not (math.isfinite(ts) and ts > 0):
        raise ValueError(f"timestep_s: expected a time step > 0 s, got {timestep_s!r}")
    props = _mass_properties(system, pv)
    children: dict = {}
    for b in system.bodies:
        children.setdefault(b.parent.name if b.parent else None, []).append(b)
    sites: dict = {b.name: [] for b in system.bodies}
    for a in system.actuators:
        if a.kind == "thruster":
            sites[a.body.name].append(
                f'<site name="{a.name}" pos="{_v(pv[a.name + "_x"], pv[a.name + "_y"], 0)}" '
                f'euler="0 0 {_f(pv[a.name + "_dir"])}" type="box" size="0.1 0.03 0.03" rgba="1 0.5 0 1"/>')
        elif a.kind == "torque":
            sites[a.body.name].append(f'<site name="{a.name}" pos="0 0 0" size="0.02"/>')
    for g in system.grasps:
        sites[g.a.name].append(f'<site name="{g.name}_a" pos="{_v(pv[g.name + "_ax"], pv[g.name + "_ay"], 0)}" '
                               f'size="0.04" rgba="0 1 0 1"/>')
        sites[g.b.name].append(f'<site name="{g.name}_b" pos="{_v(pv[g.name + "_bx"], pv[g.name + "_by"], 0)}" '
                               f'size="0.04" rgba="0 0.6 0 1"/>')

    def geom(b):
        m, izz = pv[f"{b.name}_m"], pv[f"{b.name}_I"]
        cx, cy = pv[f"{b.name}_cx"], pv[f"{b.name}_cy"]
        style = 'contype="0" conaffinity="0" group="1"'
        if b.kind == "revolute" and m < MASSLESS_KG:  # a wheel
            return f'<geom type="cylinder" size="0.12 0.02" {style} rgba="0.3 0.3 0.3 1"/>'
        if b.kind == "free" or m <= 0:
            a = math.sqrt(6.0 * izz / m) if m > 0 else 0.2  # a square plate of the same inertia
            return (f'<geom type="box" pos="{_v(cx, cy, 0)}" size="{_v(a / 2, a / 2, 0.05)}" {style} '
                    f'rgba="0.55 0.6 0.7 1"/>')
        jx, jy = (pv[f"{b.name}_jx"], pv[f"{b.name}_jy"])
        tip = b.points.get("tip", (2 * cx - jx, 2 * cy - jy))
        if math.hypot(tip[0] - jx, tip[1] - jy) < 1e-6:
            return f'<geom type="sphere" size="0.05" pos="{_v(cx, cy, 0)}" {style}/>'
        return (f'<geom type="capsule" fromto="{_v(jx, jy, 0, tip[0], tip[1], 0)}" size="0.04" {style} '
                f'rgba="0.8 0.8 0.3 1"/>')

    def body_xml(b, ind):
        out = []
        if b.parent is None:
            out.append(f'{ind}<body name="{b.name}" pos="0 0 0">')
            for d in b.dofs:
                if d == "th":
                    out.append(f'{ind}  <joint name="{b.name}_th" type="hinge" axis="0 0 1" pos="0 0 0"/>')
                else:
                    ax = "1 0 0" if d == "x" else "0 1 0"
                    out.append(f'{ind}  <joint name="{b.name}_{d}" type="slide" axis="{ax}" pos="0 0 0"/>')
        else:
            px, py, jx, jy, off = (pv[f"{b.name}_{k}"] for k in ("px", "py", "jx", "jy", "off"))
            c, s = math.cos(off), math.sin(off)
            out.append(f'{ind}<body name="{b.name}" pos="{_v(px - (c * jx - s * jy), py - (s * jx + c * jy), 0)}" '
                       f'euler="0 0 {_f(off)}">')
            if b.kind == "revolute":
                out.append(f'{ind}  <joint name="{b.name}_q" type="hinge" axis="0 0 1" pos="{_v(jx, jy, 0)}" '
                           f'stiffness="{_f(pv[b.name + "_k"])}" damping="{_f(pv[b.name + "_c"])}"/>')
        m, com, izz = props[b.name]
        out.append(f'{ind}  <inertial pos="{_v(com[0], com[1], 0)}" mass="{_f(m)}" diaginertia="{_v(izz, izz, izz)}"/>')
        if geometry:
            out.append(f"{ind}  {geom(b)}")
        out += [f"{ind}  {s_}" for s_ in sites[b.name]]
        for ch in children.get(b.name, []):
            out += body_xml(ch, ind + "  ")
        out.append(f"{ind}</body>")
        return out

    lines = [f'<mujoco model="{system.name}">',
             '  <compiler angle="radian" autolimits="true"/>',
             f'  <option timestep="{_f(ts)}" integrator="RK4" gravity="0 0 0">',
             '    <flag contact="disable"/>',
             '  </option>',
             '  <worldbody>']
    for root in children[None]:
        lines += body_xml(root, "    ")
    lines.append("  </worldbody>")
    tendons = []
    for g in system.grasps:
        kth, cth = pv[g.name + "_kth"], pv[g.name + "_cth"]
        if kth == 0 and cth == 0:
            continue
        coef: dict[str, float] = {}
        const = -pv[g.name + "_th0"]
        for body, sign in ((g.a, 1.0), (g.b, -1.0)):
            for bb in _path(body):
                if bb.kind == "free" and "th" in bb.dofs:
                    coef[f"{bb.name}_th"] = coef.get(f"{bb.name}_th", 0.0) + sign
                if bb.kind != "free":
                    const += sign * pv[f"{bb.name}_off"]
                if bb.kind == "revolute":
                    coef[f"{bb.name}_q"] = coef.get(f"{bb.name}_q", 0.0) + sign
        coef = {k: v for k, v in coef.items() if v != 0.0}
        if not coef:
            continue  # a constant angle: no generalised force
        rest = -const  # e = L + const = L - rest
        flip = 1.0
        if rest == -1.0:  # MJCF's "-1 -1" means "the length at qpos0": use -L, rest 1 instead
            flip, rest = -1.0, 1.0
        joints = "".join(f'<joint joint="{k}" coef="{_f(flip * v)}"/>' for k, v in coef.items())
        tendons.append(f'    <fixed name="{g.name}_rot" stiffness="{_f(kth)}" damping="{_f(cth)}" '
                       f'springlength="{_v(rest, rest)}">{joints}</fixed>')
    if tendons:
        lines += ["  <tendon>"] + tendons + ["  </tendon>"]
    acts = []
    for a in system.actuators:
        if a.kind == "thruster":
            acts.append(f'    <motor name="{a.name}" site="{a.name}" gear="1 0 0 0 0 0"/>')
        elif a.kind == "torque":
            acts.append(f'    <motor name="{a.name}" site="{a.name}" gear="0 0 0 0 0 1"/>')
        else:
            acts.append(f'    <motor name="{a.name}" joint="{a.body.name}_q" gear="1"/>')
    lines += ["  <actuator>"] + acts + ["  </actuator>", "</mujoco>"]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------- the model
class _Engine:
    """The compiled MuJoCo model of a system with the callback forces and the state maps."""

    def __init__(self, system, problem, p):
        mujoco = require_mujoco()
        self.mujoco = mujoco
        self.xml = to_mjcf(system, problem, p)
        self.m = mujoco.MjModel.from_xml_string(self.xml)
        self.d = mujoco.MjData(self.m)
        m = self.m
        pv = parameter_values(system, problem, p)
        qn = _coords(system)
        if m.nq != len(qn) or m.nv != len(qn):
            raise RuntimeError(f"MuJoCo model: expected {len(qn)} coordinates, got nq = {m.nq}, nv = {m.nv}")
        jid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in qn]
        self.qadr = np.array([m.jnt_qposadr[j] for j in jid], dtype=int)
        self.dadr = np.array([m.jnt_dofadr[j] for j in jid], dtype=int)
        aid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, a.name) for a in system.actuators]
        if aid != list(range(m.nu)):
            raise RuntimeError("MuJoCo model: actuators out of the OCP's input order")
        bid = {b.name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b.name) for b in system.bodies}
        self.nq = len(qn)
        # orbit: each massive body's mass and mass centre (body frame), from the parameters
        self.n = pv["n"] if system.orbit else 0.0
        self.cw = [(bid[b.name], pv[f"{b.name}_m"], np.array([pv[f"{b.name}_cx"], pv[f"{b.name}_cy"]]))
                   for b in system.bodies if pv[f"{b.name}_m"] > 0]
        # grasps: translational springs (the rotational ones are tendons)
        self.grasps = []
        for g in system.grasps:
            k = np.array([pv[g.name + "_kx"], pv[g.name + "_ky"]])
            c = np.array([pv[g.name + "_cx"], pv[g.name + "_cy"]])
            if not (k.any() or c.any()):
                continue
            self.grasps.append((bid[g.a.name], np.array([pv[g.name + "_ax"], pv[g.name + "_ay"]]),
                                bid[g.b.name], np.array([pv[g.name + "_bx"], pv[g.name + "_by"]]), k, c))
        self.rootid = np.asarray(m.body_rootid)
        self._zero3 = np.zeros(3)
        self.needs_callback = bool(self.grasps) or (system.orbit and self.n != 0.0)

    # velocity of a world point r on body i (MuJoCo's cvel: [w, v] at the root's subtree com)
    def _point(self, i, local):
        d = self.d
        R = d.xmat[i].reshape(3, 3)[:2, :2]
        r = d.xpos[i][:2] + R @ local
        cv = d.cvel[i]
        o = d.subtree_com[self.rootid[i]][:2]
        w = cv[2]
        v = cv[3:5] + w * np.array([-(r[1] - o[1]), r[0] - o[0]])
        return r, v, R, w

    def passive(self, m, d):
        """``mjcb_passive``: grasp springs and orbit terms into ``d.qfrc_passive``."""
        mj = self.mujoco
        F3 = np.zeros(3)
        P3 = np.zeros(3)
        for ia, la, ib, lb, k, c in self.grasps:
            ra, va, _, _ = self._point(ia, la)
            rb, vb, Rb, wb = self._point(ib, lb)
            w_ = ra - rb
            dd = Rb.T @ w_
            # d' = R_b' (w' - w_b z x w)
            ddot = Rb.T @ (va - vb - wb * np.array([-w_[1], w_[0]]))
            F = -(Rb @ (k * dd + c * ddot))
            F3[:2] = F
            P3[:2] = ra
            mj.mj_applyFT(m, d, F3, self._zero3, P3, ia, d.qfrc_passive)
            F3[:2] = -F
            mj.mj_applyFT(m, d, F3, self._zero3, P3, ib, d.qfrc_passive)
        n = self.n
        if n != 0.0:
            for i, mass, com in self.cw:
                r, v, _, _ = self._point(i, com)
                F3[0] = mass * (3.0 * n * n * r[0] + 2.0 * n * v[1])
                F3[1] = mass * (-2.0 * n * v[0])
                P3[:2] = r
                mj.mj_applyFT(m, d, F3, self._zero3, P3, i, d.qfrc_passive)

    def set_state(self, t, x):
        d = self.d
        d.time = t
        d.qpos[self.qadr] = x[:self.nq]
        d.qvel[self.dadr] = x[self.nq:]
        d.qfrc_applied[:] = 0.0
        d.xfrc_applied[:] = 0.0

    def state(self):
        return np.concatenate([self.d.qpos[self.qadr], self.d.qvel[self.dadr]])

    def _run(self, fn):
        """``fn()`` with this model's passive callback installed (the previous one restored)."""
        mj = self.mujoco
        if not self.needs_callback:
            return fn()
        prev = mj.get_mjcb_passive()
        mj.set_mjcb_passive(self.passive)
        try:
            return fn()
        finally:
            mj.set_mjcb_passive(prev)

    def step(self, t, x, prof, dt_seg, substeps):
        mj, m, d = self.mujoco, self.m, self.d
        self.set_state(t, x)
        m.opt.timestep = dt_seg / substeps

        def run():
            for row in prof:
                d.ctrl[:] = row
                mj.mj_step(m, d, nstep=substeps)

        self._run(run)
        return self.state()

    def accelerations(self, x, u):
        self.set_state(0.0, x)
        self.d.ctrl[:] = u
        self._run(lambda: self.mujoco.mj_forward(self.m, self.d))
        return self.d.qacc[self.dadr].copy()


# ---------------------------------------------------------------------------------- the plant
def _param_vector(problem, params) -> np.ndarray:
    ocp = getattr(problem, "ocp", problem)
    names = list(ocp.param_names)
    base = np.asarray(problem.params() if callable(getattr(problem, "params", None)) else ocp.param_defaults,
                      dtype=float)
    if params is None:
        p = base
    elif isinstance(params, Mapping):
        p = base.copy()
        for k, v in params.items():
            if k not in names:
                raise KeyError(f"params: unknown parameter {k!r} for problem {ocp.name!r}; known: {', '.join(names)}")
            try:
                p[names.index(k)] = float(v)
            except (TypeError, ValueError):
                raise TypeError(f"params[{k!r}]: expected a number, got {v!r}") from None
    else:
        p = np.asarray(params, dtype=float)
        if p.shape != base.shape:
            raise ValueError(f"params: expected a dict of named overrides or a vector of shape {base.shape}, "
                             f"got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"params: expected finite parameter values, got {p!r}")
    return np.ascontiguousarray(p, dtype=float)


class MujocoPlant(FaultHooks):
    """A plant stepped by MuJoCo: the model of a :class:`~spacempc.multibody.PlanarSystem`
    written by :func:`to_mjcf`, integrated with MuJoCo's RK4, inputs held over each sample.

    Same interface as :class:`spacempc.sim.plant.RK4Plant` (and its fault hooks), so
    :func:`spacempc.sim.simulate.simulate` takes either; ``plant.kind = "mujoco"`` in a scenario
    selects it.

    Parameters
    ----------
    problem : OCP or CompiledProblem
        The system's OCP (or its compiled problem): its parameters give the plant's values and
        its states ``x = (q, q')`` and inputs the maps to and from MuJoCo.
    system : PlanarSystem, optional
        The system the OCP was built from (default: :func:`system_of` ``(problem)``, recorded by
        :func:`attach`).
    params : mapping of str to float, or array_like, optional
        The plant's own parameters (named overrides of the problem's defaults or a full vector),
        as for RK4Plant: the MJCF is written with them.
    substeps : int, default 1
        MuJoCo steps per segment of the force profile: the time step is
        ``dt / (segments * substeps)`` (s), set before each sample, so it always divides the
        sample and the segment boundaries fall on steps.
    faults : sequence of spacempc.sim.faults.Fault, default ()
        Applied as :class:`spacempc.sim.faults.FaultyPlant` applies them: input hooks on every
        :meth:`step`, measurement hooks on every :meth:`measure`, parameter hooks once here.

    Attributes
    ----------
    kind : str
        ``"mujoco"``.
    nx, nu : int
    p, p_model : numpy.ndarray
        The plant's parameters (after the parameter faults) and before them.
    mjcf : str
        The MuJoCo model (MJCF text).
    model, data : mujoco.MjModel, mujoco.MjData
    state_names, state_units, input_names, input_units : list of str

    Raises
    ------
    ImportError
        Without MuJoCo (:data:`MISSING_MESSAGE`).
    ValueError
        When ``problem`` is not a multibody OCP or not ``system``'s.
    """

    kind = "mujoco"

    def __init__(self, problem, system=None, params=None, substeps: int = 1, faults: Sequence = ()):
        require_mujoco()
        if system is None:
            system = system_of(problem)
            if system is None:
                raise ValueError("problem: expected an OCP built with spacempc.multibody.PlanarSystem and "
                                 "recorded by spacempc.multibody.mujoco.attach (ocp.multibody), got "
                                 f"{type(problem).__name__} {getattr(getattr(problem, 'ocp', problem), 'name', '')!r}")
        _check_names(system, problem)
        if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
            raise ValueError(f"substeps: expected an integer >= 1 (MuJoCo steps per profile segment), got {substeps!r}")
        self.problem = problem
        self.system = system
        self.substeps = int(substeps)
        ocp = getattr(problem, "ocp", problem)
        self.nx, self.nu = int(ocp.nx), int(ocp.nu)
        self.state_names = [str(s) for s in ocp.state_names]
        self.input_names = [str(s) for s in ocp.input_names]
        self.state_units = list(ocp.state_units)
        self.input_units = list(ocp.input_units)
        self.p_model = _param_vector(problem, params)
        self.faults, self.p = resolve_faults(problem, faults, self.nx, self.nu, self.p_model)
        self._engine = _Engine(system, problem, self.p)
        self.mjcf = self._engine.xml
        self.model, self.data = self._engine.m, self._engine.d
        self.reset()

    # -- integration ------------------------------------------------------------------------
    def step(self, t: float, x, profile, dt: float) -> np.ndarray:
        """Advance the state over one sampling period ``[t, t + dt]`` with MuJoCo.

        Parameters and errors as :meth:`spacempc.sim.plant.RK4Plant.step`: ``profile`` is
        ``(segments, nu)`` forces (N, N m) held over equal sub-intervals of ``dt`` (s).
        """
        t, x, prof, dt_seg = checked_step(self, t, x, profile, dt)
        return self._engine.step(t, x, prof, dt_seg, self.substeps)

    def accelerations(self, x, u=None) -> np.ndarray:
        """``q''`` (spacempc's coordinate order) that MuJoCo computes at state ``x`` under the
        inputs ``u`` (default 0): its ``mj_forward`` with the callback forces."""
        x = np.ascontiguousarray(x, dtype=float)
        if x.shape != (self.nx,):
            raise ValueError(f"x: expected a state of shape ({self.nx},), got {x.shape}")
        u = np.zeros(self.nu) if u is None else np.asarray(u, dtype=float).reshape(self.nu)
        return self._engine.accelerations(x, u)

    def __repr__(self) -> str:
        return (f"MujocoPlant(system={self.system.name!r}, nx={self.nx}, nu={self.nu}, substeps={self.substeps}, "
                f"faults={list(self.faults)!r})")
