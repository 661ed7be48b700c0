"""Planar multibody systems on :mod:`sympy.physics.mechanics`: bodies, joints, grasps, actuators.

Every body moves in the plane of the inertial frame ``N`` (or of the Hill/LVLH frame of a
circular reference orbit: ``x`` radial, ``y`` along-track, ``z`` orbit normal). A body has a
reference point (its *origin*), a frame ``B`` rotated by its absolute angle ``phi`` about
``N.z`` (never about ``x``), a mass, a central inertia about ``z`` and a mass centre at
``com_m`` in ``B``. Bodies form trees:

* a **free body** (a free-floating servicer base or the passive body) is a root with up to three
  coordinates ``x, y`` (m, origin in ``N``) and ``th`` (rad); ``dofs`` picks a subset (e.g.
  ``"x"`` for the paper's 1-D cases), the others are held at 0;
* a **revolute** joint (arm joint) adds one relative angle ``q`` (rad) between a point of the
  parent and a point of the child, with optional stiffness, damping and a bounded motor;
* a **weld** fixes a child to its parent at a pose (rigid attachment, no coordinate).

Force elements, each with its generalised force derived from virtual work:

* a **grasp** joins a point of one body (end effector) and a point of another (the passive
  body) by spring-dampers in ``x``, ``y`` of the second body's frame and in rotation (the 2-D
  analogue of the paper's ``k, c`` links);
* a **thruster** fixed on a body at a point and direction pushes with ``u`` in ``[0, f_max]``
  (force and moment follow from the point);
* a **reaction wheel** on a body: a spinning disc on a revolute joint at the body's origin
  driven by a bounded torque (momentum exchange modelled, the wheel's angle and rate are states)
  or, with ``spin_state=False``, an ideal bounded torque on the body;
* a **joint motor**: a bounded torque on a revolute joint (``motor_max_Nm``);
* **orbit**: with ``orbit=True`` the Clohessy-Wiltshire (Hill) terms act on every body's mass
  centre, ``m (3 n^2 x + 2 n y', -2 n x')``, with the mean motion ``n`` (rad/s) a runtime
  parameter (0: free space; 1.13e-3 rad/s: a 400 km orbit). The gravity-gradient *torque*
  needs the in-plane inertias and is not modelled.

The equations of motion are Kane's, written with the Jacobians of the mass centres:
``H(q) = sum_b m_b Jc_b' Jc_b + I_b Jphi_b' Jphi_b`` and ``C(q, q') = sum_b m_b Jc_b' (dJc_b/dt
q')`` (``Jc_b`` = d r_c / d q; the planar ``Jphi_b`` is constant; ``dJc_b/dt q'`` is the mass
centre's centripetal acceleration, one squared angle rate per lever). Every physical value (masses,
inertias, points, angles, stiffness, damping, ``n``) is an OCP parameter, so changing it never
recompiles; the thrust and torque *limits* are input boxes, part of the problem structure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import sympy as sp

from ..ocp import OCP

__all__ = ["PlanarSystem", "Body", "MultibodyModel"]


def _pair(name: str, value) -> tuple[float, float]:
    try:
        a, b = (float(v) for v in value)
    except (TypeError, ValueError):
        raise TypeError(f"{name}: expected two numbers (x, y) in m, got {value!r}") from None
    if not (math.isfinite(a) and math.isfinite(b)):
        raise ValueError(f"{name}: expected finite numbers, got {value!r}")
    return a, b


def _num(name: str, value, *, positive=False, nonneg=False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{name}: expected a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name}: expected a finite number, got {value!r}")
    if positive and not v > 0:
        raise ValueError(f"{name}: expected a value > 0, got {value!r}")
    if nonneg and v < 0:
        raise ValueError(f"{name}: expected a value >= 0, got {value!r}")
    return v


class _PVec:
    """A planar vector as a sum of rotated local vectors ``sum_k R(alpha_k) (ax_k, ay_k)``.

    Kept in this form, dot and cross products come out as ``cos``/``sin`` of angle
    *differences* (``cos(q2)`` for a two-link arm, instead of products of sines and cosines
    of absolute angles), derivatives stay in the same form (``dR(alpha)/dq = R(alpha + pi/2)
    dalpha/dq``), and the mass matrix, Coriolis terms and their derivatives stay compact.
    """

    __slots__ = ("t",)

    def __init__(self, terms=None):
        self.t = dict(terms or {})

    @staticmethod
    def local(angle, ax, ay) -> "_PVec":
        return _PVec({sp.expand(sp.sympify(angle)): (sp.sympify(ax), sp.sympify(ay))})

    def __add__(self, other):
        t = dict(self.t)
        for k, (ax, ay) in other.t.items():
            if k in t:
                bx, by = t[k]
                t[k] = (bx + ax, by + ay)
            else:
                t[k] = (ax, ay)
        return _PVec(t)

    def scale(self, s):
        return _PVec({k: (s * ax, s * ay) for k, (ax, ay) in self.t.items()})

    def __neg__(self):
        return self.scale(-1)

    def __sub__(self, other):
        return self + (-other)

    def rotate(self, beta):
        out = _PVec()
        for k, (ax, ay) in self.t.items():
            out = out + _PVec.local(k + beta, ax, ay)
        return out

    def diff(self, q):
        t = {}
        for k, (ax, ay) in self.t.items():
            dk = sp.diff(k, q)
            nx, ny = sp.diff(ax, q) - dk * ay, sp.diff(ay, q) + dk * ax
            if nx != 0 or ny != 0:
                t[k] = (nx, ny)
        return _PVec(t)

    def centripetal(self, q, qd) -> "_PVec":
        """``dJ/dt q'`` of this position (``J = d r / d q``): its acceleration at ``q'' = 0``,
        ``sum_k R(alpha_k) (2 alpha_k' R(pi/2) a_k' - alpha_k'^2 a_k)`` for local vectors
        ``a_k`` linear in ``q`` (compact: one squared angle rate per term); the generic
        ``sum_k d(J q')/dq_k q'_k`` otherwise."""
        rates = {}
        out = _PVec()
        for k, (ax, ay) in self.t.items():
            al = sum((sp.diff(k, qj) * qdj for qj, qdj in zip(q, qd)), sp.Integer(0))
            adx = sum((sp.diff(ax, qj) * qdj for qj, qdj in zip(q, qd)), sp.Integer(0))
            ady = sum((sp.diff(ay, qj) * qdj for qj, qdj in zip(q, qd)), sp.Integer(0))
            if any(sp.diff(e, qj) != 0 for e in (adx, ady) for qj in q):
                break
            rates[k] = al
            w2 = al**2
            out = out + _PVec({k: (-w2 * ax - 2 * al * ady, -w2 * ay + 2 * al * adx)})
        else:
            return _PVec({k: v for k, v in out.t.items() if v[0] != 0 or v[1] != 0})
        vel = _PVec()
        for qj, qdj in zip(q, qd):
            vel = vel + self.diff(qj).scale(qdj)
        acc = _PVec()
        for qj, qdj in zip(q, qd):
            acc = acc + vel.diff(qj).scale(qdj)
        return acc

    def _pairs(self, other, cross: bool):
        cs: dict = {}
        for a_k, (ax, ay) in self.t.items():
            for b_k, (bx, by) in other.t.items():
                g = sp.expand(b_k - a_k)
                dot, crs = ax * bx + ay * by, ax * by - ay * bx
                sgn = 1
                if g.could_extract_minus_sign():
                    g, sgn = -g, -1
                c0, s0 = cs.get(g, (0, 0))
                # dot: (a.b) cos g - (a x b) sin g; cross: (a.b) sin g + (a x b) cos g
                if cross:
                    cs[g] = (c0 + crs, s0 + sgn * dot)
                else:
                    cs[g] = (c0 + dot, s0 - sgn * crs)
        return sum(c * sp.cos(g) + s_ * sp.sin(g) for g, (c, s_) in cs.items())

    def dot(self, other):
        return self._pairs(other, cross=False)

    def cross(self, other):
        """z-component of ``self x other``."""
        return self._pairs(other, cross=True)

    def comp(self, i: int):
        """Component along ``N.x`` (0) or ``N.y`` (1)."""
        e = _PVec.local(0, 1, 0) if i == 0 else _PVec.local(0, 0, 1)
        return e.dot(self)


@dataclass
class Body:
    """One rigid body of a :class:`PlanarSystem` (returned by its builder methods)."""

    name: str
    mass_kg: float
    inertia_kgm2: float
    com_m: tuple[float, float]
    parent: "Body | None" = None
    kind: str = "free"  # free, revolute, weld
    dofs: tuple[str, ...] = ()
    parent_point_m: tuple[float, float] = (0.0, 0.0)
    child_point_m: tuple[float, float] = (0.0, 0.0)
    angle_rad: float = 0.0  # weld angle or revolute zero offset
    stiffness_Nm_per_rad: float = 0.0
    damping_Nms_per_rad: float = 0.0
    motor_max_Nm: float | None = None
    points: dict = field(default_factory=dict)

    def __hash__(self):
        return id(self)

    def __eq__(self, other):
        return self is other


@dataclass
class _Grasp:
    a: Body
    pa: tuple[float, float]
    b: Body
    pb: tuple[float, float]
    k: tuple[float, float, float]
    c: tuple[float, float, float]
    rest_angle_rad: float
    name: str


@dataclass
class _Actuator:
    kind: str  # thruster, torque, motor
    name: str
    body: Body
    lower: float
    upper: float
    point: tuple[float, float] = (0.0, 0.0)
    direction_rad: float = 0.0


@dataclass
class MultibodyModel:
    """What :meth:`PlanarSystem.build` returns: the OCP and the symbols to write a cost with.

    Attributes
    ----------
    ocp : OCP
        States ``x = (q, q')``, inputs (one per actuator, boxes declared), parameters, implicit
        dynamics ``H(q) q'' = Q - C`` (:attr:`OCP.mass_matrix`, :attr:`OCP.forcing`). Its stage
        cost is ``sum u^2 / 2`` until you set one (e.g. :meth:`tracking_cost`).
    q, qd : list of sympy.Symbol
        Generalised coordinates and their rates (states).
    u, v : list of sympy.Symbol
        Inputs and the dummy inputs of their boxes, one per input (``None`` for a torque whose
        box is a barrier: ``build(torque_bounds="barrier")``).
    H, C, Q : sympy.Matrix
        Mass matrix, velocity-product terms (Coriolis, centrifugal) and generalised forces (all
        actuators, springs, dampers, orbit terms), for inspection and tests.
    energy, momentum : sympy.Expr
        Kinetic + spring potential energy (J; the orbit's effective potential is not included)
        and ``(p_x, p_y, L_z)``: linear momentum (kg m/s) and angular momentum about the origin
        of ``N`` (kg m^2/s).
    potential : sympy.Expr
        The springs' potential energy ``V(q)`` (J): grasps and joint stiffness.
    """

    ocp: OCP
    q: list
    qd: list
    u: list
    v: list
    H: sp.Matrix
    C: sp.Matrix
    Q: sp.Matrix
    energy: sp.Expr
    momentum: tuple
    mass_centres: dict
    potential: sp.Expr = field(repr=False)
    _frames: dict = field(default_factory=dict, repr=False)

    def position(self, body: str, at_m=(0.0, 0.0)) -> sp.Matrix:
        """``(X, Y)`` (m, in ``N``) of the point ``at_m`` (body frame, m) of ``body`` (its name),
        as expressions of the states and parameters (for costs and inequalities)."""
        if body not in self._frames:
            raise ValueError(f"position: no body {body!r} (bodies: {', '.join(self._frames)})")
        org, phi = self._frames[body]
        r = org + _PVec.local(phi, at_m[0], at_m[1])
        return sp.Matrix([r.comp(0), r.comp(1)])

    def angle(self, body: str) -> sp.Expr:
        """Absolute angle of ``body`` (rad) as an expression of the states and parameters."""
        if body not in self._frames:
            raise ValueError(f"angle: no body {body!r} (bodies: {', '.join(self._frames)})")
        return self._frames[body][1]

    def numeric(self, expr):
        """``fun(x, p)`` evaluating ``expr`` (of states and parameters) with NumPy (lambdify)."""
        return sp.lambdify([self.ocp.x, self.ocp.p], expr, "numpy")

    def rest_state(self, fix: dict | None = None, guess=None, params: dict | None = None,
                   tol_N: float = 1e-6):
        """An assembled state at rest: every spring (grasps, joint stiffness) unloaded.

        The coordinates named in ``fix`` keep their values; the others minimise the springs'
        potential ``V(q)`` (:attr:`potential`) by Newton's method with
        its generated gradient and Hessian, from ``guess``; every rate is zero. At the result
        no spring pushes any coordinate, fixed or free, so with no inputs and ``n = 0`` the
        state stays where it is (``q'' = 0``). Use it for initial states and targets that do
        not start with stretched grasps.

        Parameters
        ----------
        fix : dict of str to float, optional
            Coordinate name (``str(q)``, e.g. ``"s1b_x"``) to value (m or rad).
        guess : array_like, optional
            Starting coordinates ``q`` (``nq``) or a whole state ``x`` (``2 nq``); zeros by
            default.
        params : dict, optional
            Parameter overrides by name (stiffness, points, ...); the defaults otherwise.
        tol_N : float
            Largest generalised spring force (N or N m) accepted at the result.

        Returns
        -------
        ndarray, shape (nx,)
            ``x = (q, 0)``.

        Raises
        ------
        ValueError
            An unknown coordinate in ``fix``, a ``guess`` of the wrong length, or no unloaded
            configuration near ``guess`` with these fixed values (the largest generalised
            spring force is named).

        Examples
        --------
        >>> from spacempc.multibody.examples import servicer_ocp
        >>> m = servicer_ocp(1, with_body=True)   # a base, one 1 m link, a grasped body
        >>> x0 = m.rest_state(fix={"s1b_x": 0.0, "s1b_y": 0.0, "s1b_th": 0.0, "s1l1_q": 0.0})
        >>> [round(float(v), 9) + 0.0 for v in x0[4:7]]   # the body: 1 m beyond the tip
        [2.5, 0.1, 0.0]
        """
        import numpy as np
        from scipy.optimize import minimize

        names = [str(q) for q in self.q]
        nq = len(names)
        fix = dict(fix or {})
        for k in fix:
            if k not in names:
                raise ValueError(f"rest_state: fix names no coordinate {k!r} (coordinates: {', '.join(names)})")
        try:
            q0 = np.zeros(nq) if guess is None else np.array(guess, dtype=float).ravel()
        except (TypeError, ValueError):
            raise TypeError(f"rest_state: guess must be numbers, got {guess!r}") from None
        if q0.size not in (nq, 2 * nq):
            raise ValueError(f"rest_state: guess needs {nq} coordinates (or a {2 * nq}-state), got {q0.size}")
        q0 = q0[:nq].copy()
        for k, v in fix.items():
            try:
                q0[names.index(k)] = float(v)
            except (TypeError, ValueError):
                raise TypeError(f"rest_state: fix[{k!r}] must be a number (m or rad), got {v!r}") from None
        if isinstance(tol_N, bool) or not isinstance(tol_N, (int, float)) or not tol_N > 0:
            raise ValueError(f"rest_state: tol_N must be a positive number (N or N m), got {tol_N!r}")
        if not np.all(np.isfinite(q0)):
            raise ValueError("rest_state: guess and fix must be finite")
        p = self.ocp.param_defaults
        pnames = self.ocp.param_names
        for k, v in (params or {}).items():
            if k not in pnames:
                raise ValueError(f"rest_state: params names no parameter {k!r}")
            try:
                p[pnames.index(k)] = float(v)
            except (TypeError, ValueError):
                raise TypeError(f"rest_state: params[{k!r}] must be a number, got {v!r}") from None
        import symengine as se

        # SymEngine, as the kernels' derivation: its diff and Lambdify take ~0.1 s where SymPy's
        # diff and lambdify took ~2.4 s on the 13-coordinate two-servicer system
        qs, ps, V = [se.sympify(q) for q in self.q], [se.sympify(v) for v in self.ocp.p], se.sympify(self.potential)
        grad = [V.diff(q) for q in qs]
        fg_ = se.Lambdify(qs + ps, grad, cse=True)

        def at(q):
            return np.concatenate([q, p])

        def fg(q):
            return np.asarray(fg_(at(q)), dtype=float).ravel()

        def full(z):
            q = q0.copy()
            q[free] = z
            return q

        free = [i for i in range(nq) if names[i] not in fix]
        q = q0
        if free:
            n = len(free)
            fV = se.Lambdify(qs + ps, [V], cse=True)
            fH = se.Lambdify(qs + ps, [grad[i].diff(qs[j]) for i in free for j in free], cse=True)
            sol = minimize(lambda z: float(np.asarray(fV(at(full(z)))).ravel()[0]), q0[free],
                           jac=lambda z: fg(full(z))[free],
                           hess=lambda z: np.asarray(fH(at(full(z))), dtype=float).reshape(n, n),
                           method="trust-exact", options={"gtol": 1e-12, "maxiter": 500})
            q = full(sol.x)
        g = fg(q)
        worst = int(np.argmax(np.abs(g)))
        if not np.all(np.isfinite(g)) or abs(g[worst]) > tol_N:
            raise ValueError(f"rest_state: no unloaded configuration found near the guess with {sorted(fix)} "
                             f"fixed: the springs still push {names[worst]} with {g[worst]:.3g} (N or N m)")
        return np.concatenate([q, np.zeros(nq)])

    def tracking_cost(self, x_target, Q, R, *, g1: float = 1.0, r_dummy=None, S_f=None, extra=0) -> None:
        """The paper's cost (SPEC §4) with every weight and the target as parameters:
        ``L = 1/2 [(x - x_f)' Q (x - x_f) + sum r_i u_i^2 + sum r_d,i v_i^2 + g1 sum v_i + extra]``,
        ``phi = 1/2 (x - x_f)' S_f (x - x_f)`` (see :func:`spacempc.models._common.paper_cost`)."""
        from ..models._common import paper_cost

        nu = self.ocp.nu
        paper_cost(self.ocp, self.ocp.x, self.u, self.v, Q=Q, R=R,
                   r_dummy=[0.0] * nu if r_dummy is None else r_dummy, g1=g1, x_target=x_target,
                   S_f=S_f, extra=extra)


class PlanarSystem:
    """A planar system of rigid bodies, joints, grasps and actuators; :meth:`build` makes the OCP.

    Parameters
    ----------
    name : str
        Name of the OCP (cache folder, reports).
    orbit : bool, default False
        Add the Clohessy-Wiltshire terms of a circular reference orbit (Hill frame, ``x``
        radial, ``y`` along-track) on every body; parameter ``n`` (rad/s).
    mean_motion_rad_s : float, default 0.0
        Default value of ``n`` (1.13e-3 rad/s for a 400 km orbit).

    Examples
    --------
    Two bodies on a line joined by a spring-damper grasp, each pushed by a thruster (the
    paper's chain with one servicer):

    >>> s = PlanarSystem("pair")
    >>> a = s.free_body("a", mass_kg=90.0, inertia_kgm2=1.0, dofs="x")
    >>> b = s.free_body("b", mass_kg=400.0, inertia_kgm2=1.0, dofs="x")
    >>> s.grasp(a, (-1.5, 0.0), b, (0.0, 0.0), stiffness=(10.0, 10.0, 10.0), damping=(1e3, 1e3, 1e3))
    'grasp1'
    >>> s.thruster(a, (0.0, 0.0), 0.0, 50.0)
    'a_thr1'
    >>> m = s.build()
    >>> m.ocp.state_names
    ['a_x', 'b_x', 'a_x_d', 'b_x_d']
    """

    def __init__(self, name: str = "multibody", *, orbit: bool = False, mean_motion_rad_s: float = 0.0):
        if not isinstance(name, str) or not name.isidentifier():
            raise ValueError(f"name: expected an identifier, got {name!r}")
        self.name = name
        self.orbit = bool(orbit)
        self.mean_motion = _num("mean_motion_rad_s", mean_motion_rad_s, nonneg=True)
        if self.mean_motion > 0 and not self.orbit:
            raise ValueError("mean_motion_rad_s: given without orbit=True")
        self.bodies: list[Body] = []
        self.grasps: list[_Grasp] = []
        self.actuators: list[_Actuator] = []

    # ------------------------------------------------------------------ declaration
    def _check_new(self, name):
        if not isinstance(name, str) or not name.isidentifier():
            raise ValueError(f"body name: expected an identifier, got {name!r}")
        if any(b.name == name for b in self.bodies):
            raise ValueError(f"body name: {name!r} is already used")

    def _check_body(self, what, body):
        if not isinstance(body, Body) or body not in self.bodies:
            raise ValueError(f"{what}: expected a body of this system, got {body!r}")

    def _mass(self, name, mass_kg, inertia_kgm2, com_m, allow_massless=False):
        m = _num(f"{name}: mass_kg", mass_kg, nonneg=allow_massless, positive=not allow_massless)
        inertia = _num(f"{name}: inertia_kgm2", inertia_kgm2, positive=True)
        return m, inertia, _pair(f"{name}: com_m", com_m)

    def free_body(self, name: str, mass_kg: float, inertia_kgm2: float, com_m=(0.0, 0.0),
                  dofs: str = "x y th") -> Body:
        """A free-floating body (servicer base, passive body): the root of a tree.

        Parameters
        ----------
        name : str
            Identifier; its coordinates are ``<name>_x``, ``<name>_y`` (m), ``<name>_th`` (rad).
        mass_kg, inertia_kgm2 : float
            Mass (kg, > 0) and central inertia about ``z`` (kg m^2, > 0).
        com_m : (2,) float
            Mass centre in the body frame, m (default: the origin).
        dofs : str
            Which of ``x y th`` move (the others stay 0), e.g. ``"x"`` for 1-D motion.
        """
        self._check_new(name)
        m, inertia, com = self._mass(name, mass_kg, inertia_kgm2, com_m)
        ds = tuple(str(dofs).replace(",", " ").split())
        if not ds or any(d not in ("x", "y", "th") for d in ds) or len(set(ds)) != len(ds):
            raise ValueError(f"{name}: dofs must be distinct names among 'x y th', got {dofs!r}")
        b = Body(name, m, inertia, com, None, "free", tuple(d for d in ("x", "y", "th") if d in ds))
        self.bodies.append(b)
        return b

    def revolute(self, name: str, parent: Body, mass_kg: float, inertia_kgm2: float, at_m=(0.0, 0.0),
                 child_at_m=(0.0, 0.0), com_m=(0.0, 0.0), *, offset_rad: float = 0.0,
                 stiffness_Nm_per_rad: float = 0.0, damping_Nms_per_rad: float = 0.0,
                 motor_max_Nm: float | None = None, _massless: bool = False) -> Body:
        """A body on a revolute joint: its angle is the parent's plus ``<name>_q + offset_rad``.

        Parameters
        ----------
        parent : Body
        mass_kg, inertia_kgm2, com_m : see :meth:`free_body` (``com_m`` in the child frame)
        at_m : (2,) float
            Joint point on the parent, parent frame, m.
        child_at_m : (2,) float
            Joint point on the child, child frame, m (default: the child's origin).
        offset_rad : float
            Child angle relative to the parent at ``q = 0``, rad.
        stiffness_Nm_per_rad, damping_Nms_per_rad : float
            Joint spring ``-k q`` and damper ``-c q'`` (the paper's flexible joints), >= 0.
        motor_max_Nm : float, optional
            A joint motor: input ``<name>_tau`` in ``[-max, max]`` N m acting on the joint.
        """
        self._check_new(name)
        self._check_body("parent", parent)
        m, inertia, com = self._mass(name, mass_kg, inertia_kgm2, com_m, allow_massless=_massless)
        b = Body(name, m, inertia, com, parent, "revolute", ("q",), _pair(f"{name}: at_m", at_m),
                 _pair(f"{name}: child_at_m", child_at_m), _num(f"{name}: offset_rad", offset_rad),
                 _num(f"{name}: stiffness_Nm_per_rad", stiffness_Nm_per_rad, nonneg=True),
                 _num(f"{name}: damping_Nms_per_rad", damping_Nms_per_rad, nonneg=True))
        self.bodies.append(b)
        if motor_max_Nm is not None:
            tmax = _num(f"{name}: motor_max_Nm", motor_max_Nm, positive=True)
            b.motor_max_Nm = tmax
            self.actuators.append(_Actuator("motor", f"{name}_tau", b, -tmax, tmax))
        return b

    def link(self, name: str, parent: Body, at_m, length_m: float, mass_kg: float,
             inertia_kgm2: float | None = None, **joint) -> Body:
        """A slender arm link on a revolute joint at ``at_m`` of the parent: joint at the link's
        origin, mass centre at ``(length/2, 0)``, named point ``"tip"`` at ``(length, 0)``;
        inertia default ``m l^2 / 12`` (uniform rod). Keywords go to :meth:`revolute`."""
        ell = _num(f"{name}: length_m", length_m, positive=True)
        m = _num(f"{name}: mass_kg", mass_kg, positive=True)
        inertia = m * ell**2 / 12.0 if inertia_kgm2 is None else inertia_kgm2
        b = self.revolute(name, parent, m, inertia, at_m, (0.0, 0.0), (ell / 2, 0.0), **joint)
        b.points["tip"] = (ell, 0.0)
        return b

    def weld(self, name: str, parent: Body, mass_kg: float, inertia_kgm2: float, at_m=(0.0, 0.0),
             child_at_m=(0.0, 0.0), com_m=(0.0, 0.0), angle_rad: float = 0.0) -> Body:
        """A body rigidly attached to ``parent`` (no coordinate): point ``child_at_m`` of the
        child on point ``at_m`` of the parent, child angle = parent angle + ``angle_rad``."""
        self._check_new(name)
        self._check_body("parent", parent)
        m, inertia, com = self._mass(name, mass_kg, inertia_kgm2, com_m)
        b = Body(name, m, inertia, com, parent, "weld", (), _pair(f"{name}: at_m", at_m),
                 _pair(f"{name}: child_at_m", child_at_m), _num(f"{name}: angle_rad", angle_rad))
        self.bodies.append(b)
        return b

    def grasp(self, body_a: Body, at_a_m, body_b: Body, at_b_m, stiffness, damping,
              rest_angle_rad: float = 0.0, name: str | None = None) -> str:
        """A compliant grasp: spring-dampers between point ``at_a_m`` of ``body_a`` (the end
        effector) and point ``at_b_m`` of ``body_b`` (the passive body).

        With ``d = R(phi_b)' (r_a - r_b)`` (the offset in ``body_b``'s frame) and
        ``e = phi_a - phi_b - rest_angle_rad``, the potential is ``(kx dx^2 + ky dy^2 + kth
        e^2) / 2`` and the dissipation ``(cx dx'^2 + cy dy'^2 + cth e'^2) / 2``.

        Parameters
        ----------
        stiffness : (3,) float
            ``(kx, ky, kth)``: N/m, N/m, N m/rad (>= 0).
        damping : (3,) float
            ``(cx, cy, cth)``: N s/m, N s/m, N m s/rad (>= 0).

        Returns
        -------
        str
            The grasp's name (prefix of its parameters).
        """
        self._check_body("body_a", body_a)
        self._check_body("body_b", body_b)
        if body_a is body_b:
            raise ValueError("grasp: body_a and body_b must differ")
        try:
            k = tuple(_num("grasp stiffness", v, nonneg=True) for v in stiffness)
            c = tuple(_num("grasp damping", v, nonneg=True) for v in damping)
        except TypeError:
            raise TypeError(f"grasp: stiffness and damping must be three numbers each, got {stiffness!r}, {damping!r}") from None
        if len(k) != 3 or len(c) != 3:
            raise ValueError(f"grasp: stiffness and damping need 3 values (x, y, rotation), got {len(k)} and {len(c)}")
        nm = name or f"grasp{len(self.grasps) + 1}"
        if not nm.isidentifier():
            raise ValueError(f"grasp name: expected an identifier, got {nm!r}")
        self.grasps.append(_Grasp(body_a, _pair("at_a_m", at_a_m), body_b, _pair("at_b_m", at_b_m), k, c,
                                  _num("rest_angle_rad", rest_angle_rad), nm))
        return nm

    def thruster(self, body: Body, at_m, direction_rad: float, f_max_N: float, name: str | None = None) -> str:
        """A thruster fixed on ``body`` at ``at_m`` (body frame, m) pushing along the body-frame
        direction ``direction_rad`` with ``u`` in ``[0, f_max_N]`` N. Returns the input's name."""
        self._check_body("body", body)
        fmax = _num("f_max_N", f_max_N, positive=True)
        k = 1 + sum(a.kind == "thruster" and a.body is body for a in self.actuators)
        nm = name or f"{body.name}_thr{k}"
        self.actuators.append(_Actuator("thruster", nm, body, 0.0, fmax, _pair("at_m", at_m),
                                        _num("direction_rad", direction_rad)))
        return nm

    def reaction_wheel(self, body: Body, tau_max_Nm: float, inertia_kgm2: float = 0.05, *,
                       spin_state: bool = True, name: str | None = None) -> str:
        """A reaction wheel on ``body``: torque ``tau`` in ``[-tau_max, tau_max]`` N m.

        With ``spin_state`` (default) the wheel is a disc (inertia ``inertia_kgm2``, no mass) on a
        revolute joint at the body's origin, driven by ``tau``: the body feels ``-tau`` and the
        wheel angle ``<name>_q`` and rate are states (momentum exchange, wheel speed visible to
        the controller). Without, ``tau`` acts on the body as an ideal external torque.
        Returns the input's name.
        """
        self._check_body("body", body)
        tmax = _num("tau_max_Nm", tau_max_Nm, positive=True)
        k = 1 + sum(a.kind in ("torque",) and a.body is body for a in self.actuators) + sum(
            b.parent is body and b.name.startswith(f"{body.name}_rw") for b in self.bodies)
        nm = name or f"{body.name}_rw{k}"
        if spin_state:
            self.revolute(nm, body, 0.0, inertia_kgm2, (0.0, 0.0), _massless=True, motor_max_Nm=tmax)
            return f"{nm}_tau"
        self.actuators.append(_Actuator("torque", nm, body, -tmax, tmax))
        return nm

    # ------------------------------------------------------------------ building
    def build(self, name: str | None = None, *, torque_bounds: str = "dummy",
              torque_barrier_weight: float = 1.0, torque_barrier_width: float = 0.05) -> MultibodyModel:
        """Derive the kinematics and Kane's equations and return the :class:`MultibodyModel`.

        Parameters
        ----------
        name : str, optional
            Name of the OCP (default: the system's).
        torque_bounds : {"dummy", "barrier"}, default "dummy"
            How the boxes of the continuous torques (joint motors, reaction wheels) enter the
            OCP. ``"dummy"``: a dummy input and a multiplier per box (SPEC section 4), as every
            thruster has. ``"barrier"``: a relaxed log barrier
            ``w B(1 - ((u - c) / r)^2)`` in the stage cost (:meth:`~spacempc.ocp.OCP.barrier`,
            ``c`` and ``r`` the box's centre and half width), named ``<input>_box``: no dummy,
            no multiplier, so the optimality system is smaller (2 unknowns fewer per torque)
            and has no dummy/multiplier pair that the continuation can lose while the torque
            is far from its bounds; the box is soft (the actuator clips the command). Thrusters
            always keep their dummies: a one-way thruster sits at its zero bound, where a
            barrier would hold it on.
        torque_barrier_weight : float, default 1.0
            ``w`` (cost units), the OCP parameter ``torque_box_w`` (runtime).
        torque_barrier_width : float, default 0.05
            ``delta`` (-): the barrier is quadratic where ``1 - ((u - c) / r)^2 < delta`` (for
            0.05, beyond 97.5 % of the half width); the OCP parameter ``torque_box_delta``.
        """
        if not self.bodies:
            raise ValueError("build: no bodies declared")
        if torque_bounds not in ("dummy", "barrier"):
            raise ValueError(f"torque_bounds: expected 'dummy' or 'barrier', got {torque_bounds!r}")
        tb_w = _num("torque_barrier_weight", torque_barrier_weight, positive=True)
        tb_d = _num("torque_barrier_width", torque_barrier_width, positive=True)
        if not self.actuators:
            raise ValueError("build: no actuators declared (thruster, reaction_wheel or a joint motor)")
        ocp = OCP(name or self.name)
        # coordinates: per tree, in declaration order
        qn, qunits = [], []
        for b in self.bodies:
            for d in b.dofs:
                qn.append(f"{b.name}_{d}")
                qunits.append("m" if d in ("x", "y") else "rad")
        q = list(ocp.states(qn, units=qunits))
        qd = list(ocp.states([f"{n}_d" for n in qn], units=[f"{u}/s" for u in qunits]))
        qs = dict(zip(qn, q))
        us = list(ocp.inputs([a.name for a in self.actuators],
                             units=["N" if a.kind == "thruster" else "N*m" for a in self.actuators]))
        if torque_bounds == "barrier" and any(a.kind != "thruster" for a in self.actuators):
            w_box = ocp.param("torque_box_w", tb_w, units="-")
            d_box = ocp.param("torque_box_delta", tb_d, units="-")
        vs = []
        for u, a in zip(us, self.actuators):
            if torque_bounds == "barrier" and a.kind != "thruster":
                c, r = 0.5 * (a.upper + a.lower), 0.5 * (a.upper - a.lower)
                ocp.barrier(((u - c) / r) ** 2 - 1 <= 0, weight=w_box, width=d_box, name=f"{u}_box")
                vs.append(None)
            else:
                vs.append(ocp.bound_input(u, a.lower, a.upper))
        acc = list(ocp.accelerations([f"{n}_dd" for n in qn], units=[f"{u}/s^2" for u in qunits]))

        def par(pname, value, units):
            return ocp.param(pname, value, units=units)

        P = {}  # parameters per body
        origins, phis, mc = {}, {}, {}
        for b in self.bodies:
            pb = P[b.name] = {}
            pb["m"] = par(f"{b.name}_m", b.mass_kg, "kg")
            pb["I"] = par(f"{b.name}_I", b.inertia_kgm2, "kg*m^2")
            pb["cx"] = par(f"{b.name}_cx", b.com_m[0], "m")
            pb["cy"] = par(f"{b.name}_cy", b.com_m[1], "m")
            if b.kind == "free":
                phi = qs.get(f"{b.name}_th", sp.Integer(0))
                org = _PVec.local(0, qs.get(f"{b.name}_x", sp.Integer(0)), qs.get(f"{b.name}_y", sp.Integer(0)))
            else:
                pp = b.parent.name
                pb["px"] = par(f"{b.name}_px", b.parent_point_m[0], "m")
                pb["py"] = par(f"{b.name}_py", b.parent_point_m[1], "m")
                pb["jx"] = par(f"{b.name}_jx", b.child_point_m[0], "m")
                pb["jy"] = par(f"{b.name}_jy", b.child_point_m[1], "m")
                pb["off"] = par(f"{b.name}_off", b.angle_rad, "rad")
                phi = phis[pp] + pb["off"] + (qs[f"{b.name}_q"] if b.kind == "revolute" else 0)
                org = (origins[pp] + _PVec.local(phis[pp], pb["px"], pb["py"])
                       - _PVec.local(phi, pb["jx"], pb["jy"]))
                if b.kind == "revolute":
                    pb["k"] = par(f"{b.name}_k", b.stiffness_Nm_per_rad, "N*m/rad")
                    pb["c"] = par(f"{b.name}_c", b.damping_Nms_per_rad, "N*m*s/rad")
            origins[b.name], phis[b.name] = org, phi
            mc[b.name] = org + _PVec.local(phi, pb["cx"], pb["cy"])

        def at(body, pt):
            return origins[body.name] + _PVec.local(phis[body.name], pt[0], pt[1])

        n = len(q)

        def jac(r):
            return [r.diff(qj) for qj in q]

        def vel(J):
            out = _PVec()
            for Jj, qdj in zip(J, qd):
                out = out + Jj.scale(qdj)
            return out

        H = sp.zeros(n, n)
        Qv = sp.zeros(n, 1)
        px_, py_, Lz, T = sp.Integer(0), sp.Integer(0), sp.Integer(0), sp.Integer(0)
        rc_all = {}
        Cv = sp.zeros(n, 1)
        nmot = par("n", self.mean_motion, "rad/s") if self.orbit else None
        for b in self.bodies:
            pb = P[b.name]
            rc = mc[b.name]
            rc_all[b.name] = sp.Matrix([rc.comp(0), rc.comp(1)])
            Jc = jac(rc)
            Jp = [sp.diff(phis[b.name], qj) for qj in q]
            for i in range(n):
                for j in range(i + 1):
                    e = pb["m"] * Jc[i].dot(Jc[j]) + pb["I"] * Jp[i] * Jp[j]
                    H[i, j] += e
            vc = vel(Jc)
            # velocity-product terms, Kane's form: C = sum_b m_b Jc_b' (dJc_b/dt q') (Jp_b is constant);
            # dJc_b/dt q' = sum_k d(vc)/dq_k q'_k, the centripetal acceleration of the mass centre
            kap = rc.centripetal(q, qd)
            for j in range(n):
                if Jc[j].t:
                    Cv[j] += pb["m"] * Jc[j].dot(kap)
            om = sum(Jp[j] * qd[j] for j in range(n))
            px_ += pb["m"] * vc.comp(0)
            py_ += pb["m"] * vc.comp(1)
            Lz += pb["m"] * rc.cross(vc) + pb["I"] * om
            T += (pb["m"] * vc.dot(vc) + pb["I"] * om**2) / 2
            if nmot is not None:
                Fo = _PVec.local(0, 3 * nmot**2 * rc.comp(0) + 2 * nmot * vc.comp(1), -2 * nmot * vc.comp(0))
                for j in range(n):
                    Qv[j] += pb["m"] * Jc[j].dot(Fo)
        for i in range(n):
            for j in range(i + 1, n):
                H[i, j] = H[j, i]

        V = sp.Integer(0)
        for b in self.bodies:
            if b.kind == "revolute":
                pb = P[b.name]
                j = q.index(qs[f"{b.name}_q"])
                Qv[j] += -pb["k"] * q[j] - pb["c"] * qd[j]
                V += pb["k"] * q[j] ** 2 / 2
        for g in self.grasps:
            pg = {k: par(f"{g.name}_{k}", v, u) for k, v, u in (
                ("ax", g.pa[0], "m"), ("ay", g.pa[1], "m"), ("bx", g.pb[0], "m"), ("by", g.pb[1], "m"),
                ("kx", g.k[0], "N/m"), ("ky", g.k[1], "N/m"), ("kth", g.k[2], "N*m/rad"),
                ("cx", g.c[0], "N*s/m"), ("cy", g.c[1], "N*s/m"), ("cth", g.c[2], "N*m*s/rad"),
                ("th0", g.rest_angle_rad, "rad"))}
            ph = phis[g.b.name]
            rel = (at(g.a, (pg["ax"], pg["ay"])) - at(g.b, (pg["bx"], pg["by"]))).rotate(-ph)
            d = [rel.comp(0), rel.comp(1), phis[g.a.name] - ph - pg["th0"]]
            drel = [rel.diff(qj) for qj in q]
            Jds = [[dr.comp(0) for dr in drel], [dr.comp(1) for dr in drel], [sp.diff(d[2], qj) for qj in q]]
            K = [pg["kx"], pg["ky"], pg["kth"]]
            Cg = [pg["cx"], pg["cy"], pg["cth"]]
            for di, ki, ci, Jd in zip(d, K, Cg, Jds):
                dd = sum(Jd[j] * qd[j] for j in range(n))
                f_ = ki * di + ci * dd
                for j in range(n):
                    if Jd[j] != 0:
                        Qv[j] += -Jd[j] * f_
                V += ki * di**2 / 2
        for u, a in zip(us, self.actuators):
            if a.kind == "thruster":
                pa = {k: par(f"{a.name}_{k}", v, un) for k, v, un in (
                    ("x", a.point[0], "m"), ("y", a.point[1], "m"), ("dir", a.direction_rad, "rad"))}
                Jp_ = jac(at(a.body, (pa["x"], pa["y"])))
                F = _PVec.local(phis[a.body.name] + pa["dir"], u, sp.Integer(0))
                for j in range(n):
                    Qv[j] += Jp_[j].dot(F)
            elif a.kind == "torque":
                for j in range(n):
                    Qv[j] += sp.diff(phis[a.body.name], q[j]) * u
            else:  # joint motor
                Qv[q.index(qs[f"{a.body.name}_q"])] += u
        ocp.dynamics = list(qd) + list(acc)
        ocp.mass_matrix = H
        ocp.forcing = list(Qv - Cv)
        ocp.stage_cost = sum(ui**2 for ui in us) / 2  # a default: set your own (tracking_cost)
        ocp.validate()
        frames = {b.name: (origins[b.name], phis[b.name]) for b in self.bodies}
        ocp.multibody = self  # the system it came from: what plant.kind = "mujoco" builds
        return MultibodyModel(ocp, q, qd, us, vs, H, Cv, Qv, T + V, (px_, py_, Lz), rc_all, V, frames)
