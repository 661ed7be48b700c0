"""Pieces shared by the model builders: the paper's cost (SPEC §4) and argument checks."""

from __future__ import annotations

import math

import sympy as sp

from ..ocp import OCP


def vector(name: str, value, n: int, *, positive: bool = False, nonneg: bool = False) -> list[float]:
    """Check a length-``n`` sequence of finite numbers; clear errors name the argument."""
    try:
        vals = [float(v) for v in value]
    except TypeError:
        raise TypeError(f"{name}: expected a sequence of {n} numbers, got {value!r}") from None
    except ValueError:
        raise ValueError(f"{name}: expected numbers, got {value!r}") from None
    if len(vals) != n:
        raise ValueError(f"{name}: expected {n} values, got {len(vals)}: {list(value)!r}")
    for v in vals:
        if not math.isfinite(v):
            raise ValueError(f"{name}: expected finite values, got {list(value)!r}")
        if positive and v <= 0:
            raise ValueError(f"{name}: expected values > 0, got {list(value)!r}")
        if nonneg and v < 0:
            raise ValueError(f"{name}: expected values >= 0, got {list(value)!r}")
    return vals


def scalar(name: str, value, *, positive: bool = False, nonneg: bool = False) -> float:
    (v,) = vector(name, [value] if not isinstance(value, (list, tuple)) else value, 1, positive=positive, nonneg=nonneg)
    return v


def bounded_thrusters(ocp: OCP, u_min, u_max, units="N") -> tuple[list[sp.Symbol], list[sp.Symbol]]:
    """Declare inputs ``u1..un`` with boxes ``[u_min_i, u_max_i]``; returns (inputs, dummies)."""
    n = len(u_min)
    lo = vector("u_min", u_min, n)
    hi = vector("u_max", u_max, n)
    for i, (a, b) in enumerate(zip(lo, hi)):
        if not a < b:
            raise ValueError(f"u_min/u_max: expected u_min[{i}] < u_max[{i}], got {a} and {b} N")
    us = ocp.inputs(" ".join(f"u{i + 1}" for i in range(n)), units=" ".join([units] * n))
    vs = [ocp.bound_input(u, a, b) for u, a, b in zip(us, lo, hi)]
    return list(us), vs


def paper_cost(ocp: OCP, xs, us, vs, *, Q, R, r_dummy, g1, x_target, S_f, extra=0,
               pairs=(), v_cruise: float | None = None, cruise_tau_s: float = 5.0,
               huber_m: float | None = None) -> None:
    """Set ``L`` and ``phi`` of SPEC §4 with every weight and the target as parameters:

    L = 1/2 [ (x - x_f)' Q (x - x_f) + sum r_i u_i^2 + sum r_{d,i} v_i^2 + g1 sum v_i + extra ]
    phi = 1/2 (x - x_f)' S_f (x - x_f)

    ``vs`` has one entry per input, ``None`` for an input without a dummy (a box handled by a
    barrier); ``r_dummy`` is per input, its entries for those inputs unused.

    Optional speed limit (issue 5, see :func:`cruise_errors`) for the ``(position index,
    velocity index)`` ``pairs`` of the state: ``v_cruise`` (m/s) > 0 replaces each velocity
    error by ``x_vel - x_f,vel - v_ref(e)``, ``huber_m`` (m) > 0 each position error term
    ``q e^2`` by its pseudo-Huber ``q 2 d (sqrt(d^2 + e^2) - d)``. ``None`` or 0: no term
    (the paper's cost, same hash). ``phi`` keeps the plain quadratic errors.
    """
    nx, nu = len(xs), len(us)
    Qv = vector("Q", Q, nx, nonneg=True)
    Rv = vector("R", R, nu, nonneg=True)
    Dv = vector("r_dummy", r_dummy, nu, nonneg=True)
    Sv = vector("S_f", [0.0] * nx if S_f is None else S_f, nx, nonneg=True)
    xf = vector("x_target", x_target, nx)
    g = scalar("g1", g1)
    units = ocp.state_units
    q = [ocp.param(f"q{i + 1}", Qv[i], units=f"1/({units[i]})^2") for i in range(nx)]
    sf = [ocp.param(f"sf{i + 1}", Sv[i], units=f"1/({units[i]})^2") for i in range(nx)]
    xt = [ocp.param(f"xf{i + 1}", xf[i], units=units[i]) for i in range(nx)]
    r = [ocp.param(f"r{i + 1}", Rv[i], units="1/N^2") for i in range(nu)]
    vs = list(vs)
    rd = [None if i < len(vs) and vs[i] is None else ocp.param(f"r{nu + i + 1}", Dv[i], units="1/N^2")
          for i in range(nu)]
    g1s = ocp.param("g1", g, units="1/N")
    e = [xi - ti for xi, ti in zip(xs, xt)]
    terms = cruise_errors(ocp, xs, xt, pairs, v_cruise=v_cruise, cruise_tau_s=cruise_tau_s,
                          huber_m=huber_m)
    L = sum(qi * terms.get(i, e[i] ** 2) for i, qi in enumerate(q))
    L += sum(ri * ui**2 for ri, ui in zip(r, us))
    L += sum(ri * vi**2 for ri, vi in zip(rd, vs) if vi is not None)
    L += g1s * sum(vi for vi in vs if vi is not None)
    ocp.stage_cost = sp.Rational(1, 2) * (L + extra)
    ocp.terminal_cost = sp.Rational(1, 2) * sum(si * ei**2 for si, ei in zip(sf, e))


def cruise_errors(ocp: OCP, xs, xt, pairs, *, v_cruise: float | None = None,
                  cruise_tau_s: float = 5.0, huber_m: float | None = None) -> dict[int, sp.Expr]:
    """Speed-limited tracking terms (issue 5): ``{state index: squared-error replacement}``.

    For each ``(ip, iv)`` in ``pairs`` (position and velocity indices of one body), with
    ``e = x_f[ip] - x[ip]`` the distance still to go:

    * ``v_cruise`` = ``vc`` (m/s) > 0: the velocity error becomes ``x[iv] - x_f[iv] - v_ref(e)``
      with the speed-limited reference ``v_ref(e) = vc tanh(e / (vc tau))``, ``tau =
      cruise_tau_s`` (s): about ``e / tau`` near the target (first-order arrival with time
      constant ``tau``), saturating at ``+-vc`` far away (cruise speed, i.e. impulse
      ``~ 2 m vc``);
    * ``huber_m`` = ``d`` (m) > 0: the position error ``e^2`` becomes the pseudo-Huber
      ``2 d (sqrt(d^2 + e^2) - d)``, equal to ``e^2`` near the target and growing only like
      ``2 d |e|`` far away, so the far-away pull is bounded.

    Both are smooth (derivatives come from SymPy). ``None`` or 0 adds nothing: no entry and no
    parameter. Parameters created otherwise: ``v_cruise`` (m/s) and ``cruise_tau`` (s);
    ``huber`` (m).
    """
    vc = 0.0 if v_cruise is None else scalar("v_cruise", v_cruise, nonneg=True)
    tau = scalar("cruise_tau_s", cruise_tau_s, positive=True)
    d = 0.0 if huber_m is None else scalar("huber_m", huber_m, nonneg=True)
    out: dict[int, sp.Expr] = {}
    if (vc > 0 or d > 0) and not pairs:
        raise ValueError("v_cruise/huber_m: the model has no (position, velocity) pairs")
    if vc > 0:
        vcs = ocp.param("v_cruise", vc, units="m/s")
        taus = ocp.param("cruise_tau", tau, units="s")
        for ip, iv in pairs:
            v_ref = vcs * sp.tanh((xt[ip] - xs[ip]) / (vcs * taus))
            out[iv] = (xs[iv] - xt[iv] - v_ref) ** 2
    if d > 0:
        ds = ocp.param("huber", d, units="m")
        for ip, _ in pairs:
            out[ip] = 2 * ds * (sp.sqrt(ds**2 + (xs[ip] - xt[ip]) ** 2) - ds)
    return out


def remedy_cost(ocp: OCP, us, *, w_opposing: float = 0.0, w_fuel: float = 0.0,
                fuel_eps_N: float = 1.0):
    """Optional anti-chatter / fuel terms added inside the 1/2 [...] of L (issue 5).

    * ``w_opposing * (-u1 u2)`` (1/N^2), >= 0 because ``u1 >= 0 >= u2``: penalises commanding
      the two opposing thrusters at once (only for exactly two inputs);
    * ``w_fuel * sum(sqrt(u_i^2 + eps^2) - eps)`` (1/N): a smooth ``|u|``, i.e. a fuel (impulse)
      cost, with ``eps = fuel_eps_N`` (N).

    A zero weight adds nothing (no term, no parameter), so the paper's problem is unchanged.
    Parameters ``w_opp``, ``w_fuel``, ``fuel_eps`` are created otherwise.
    """
    wo = scalar("w_opposing", w_opposing, nonneg=True)
    wf = scalar("w_fuel", w_fuel, nonneg=True)
    eps = scalar("fuel_eps_N", fuel_eps_N, positive=True)
    extra = sp.Integer(0)
    if wo > 0:
        if len(us) != 2:
            raise ValueError(f"w_opposing: needs exactly two opposing inputs, the model has {len(us)}")
        wos = ocp.param("w_opp", wo, units="1/N^2")
        extra += -wos * us[0] * us[1]
    if wf > 0:
        wfs = ocp.param("w_fuel", wf, units="1/N")
        es = ocp.param("fuel_eps", eps, units="N")
        extra += wfs * sum(sp.sqrt(u**2 + es**2) - es for u in us)
    return extra


def signed_thruster(ocp: OCP, u_min, u_max, units="N"):
    """One signed input ``u1`` in ``[u_min[1], u_max[0]]`` standing for a +x / -x thruster pair.

    Returns ``(inputs, dummies)`` like :func:`bounded_thrusters`, with one input.
    """
    lo = vector("u_min", u_min, 2)
    hi = vector("u_max", u_max, 2)
    a, b = lo[1], hi[0]
    if not a < 0 < b:
        raise ValueError(f"u_min/u_max: signed input needs u_min[1] < 0 < u_max[0], got {a} and {b} N")
    (u,) = ocp.inputs("u1", units=units)
    return [u], [ocp.bound_input(u, a, b)]
