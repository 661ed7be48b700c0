"""The closed loop: controller -> actuator -> plant, recorded sample by sample.

Numerics only: this module never imports matplotlib and never touches files.
"""

from __future__ import annotations

import math
import time

import numpy as np

from spacempc.protocols import Actuator, Controller, HasEvents, Measuring, Plant, Resettable, require
from spacempc.sim.result import Result

__all__ = ["simulate"]


def _names(objs, attr: str, n: int, default):
    for o in objs:
        v = getattr(o, attr, None)
        if v is not None and len(v) == n:
            return [str(s) for s in v]
    return default


def _stat(stats, name: str, default):
    if stats is None:
        return default
    if isinstance(stats, dict):
        v = stats.get(name, default)
    else:
        v = getattr(stats, name, default)
    return default if v is None else v


def _prediction_check(controller, x0, t0: float) -> dict:
    """``prediction_euler_growth`` (and ``prediction_dtau_limit_s`` when the check fails) for
    the metrics: the horizon's Euler step against the model's modes at the start
    (:func:`spacempc.solver.discretisation.check_controller`); empty for a user's controller."""
    from spacempc.solver.discretisation import check_controller

    chk = check_controller(controller, x0, t0)
    if chk is None:
        return {}
    found = {"prediction_euler_growth": chk.growth}
    if not chk.ok:
        found["prediction_dtau_limit_s"] = chk.dtau_limit_s
    return found


def simulate(controller, plant, actuator, x0, duration_s: float, t0: float = 0.0, x_target=None,
             meta: dict | None = None, stop_on_failure: bool = True, *, initialise: bool = True,
             z0=None, init_solve: bool | None = None, record_every: int = 1, objective=None,
             chunk: int = 65536) -> Result:
    """Run the closed loop for ``duration_s`` seconds and record every sample.

    The sample time is ``controller.dt``. The loop first calls ``actuator.reset()`` and, unless
    ``initialise=False``, ``controller.init(t0, x0, z0=z0, solve=init_solve)`` (``z0`` and
    ``solve`` are passed only when given), then for each sample ``k = 0 .. n-1`` with
    ``t_k = t0 + k dt``:

    0. (once) ``plant.reset()`` if the plant has one (clears fault memories such as delay lines
       and noise generators, :mod:`spacempc.sim.faults`);
    1. ``y = plant.measure(t_k, x_k)`` if the plant has ``measure`` (sensor hook), else ``x_k``;
    2. ``u_mpc = controller.update(t_k, y)``, then ``controller.stats`` is read
       (``residual``, ``iterations``, ``update_time_s``; missing ones are recorded as NaN / -1 /
       the wall time measured here; ``status`` goes to ``result.status``, "unknown" if absent);
    3. ``profile = actuator.apply(t_k, u_mpc, dt)``;
    4. ``x_{k+1} = plant.step(t_k, x_k, profile, dt)``.

    ``n = round(duration_s / dt)`` samples are recorded, each with the state at its *start*;
    the state at ``t0 + n dt`` is ``result.x_final``.

    Parameters
    ----------
    controller : spacempc.protocols.Controller
        ``init(t, x)``, ``update(t, x) -> (nu,)``, ``stats``, ``nx``, ``nu``, ``dt`` (s),
        e.g. :class:`spacempc.solver.CGMRES`.
    plant : spacempc.protocols.Plant
        ``step(t, x, profile, dt) -> x_next`` (e.g. :class:`spacempc.sim.plant.RK4Plant`).
    actuator : spacempc.protocols.Actuator
        Maps ``u_mpc`` to the applied force profile.
    x0 : array_like, shape (nx,)
        Initial state.
    duration_s : float
        Simulated time (s), at least one sample.
    t0 : float, default 0.0
        Start time (s).
    x_target : array_like, shape (nx,), optional
        Target state, stored in ``result.meta["x_target"]`` (used by metrics and plots).
    meta : dict, optional
        Copied into ``result.meta`` (scenario name, settings, ...). ``simulate`` adds ``t0``,
        ``duration_s``, ``n_requested``, ``completed``, ``status``, ``x_target``, and (unless
        given) ``controller``, ``actuator``, ``plant`` descriptions and the actuator's
        ``deadband_N`` if it has one.
    initialise : bool, default True
        Initialise the controller at ``(t0, x0)`` first. ``False`` runs the controller as it is:
        set its initial guess yourself beforehand (``controller.init(t0, x0, z0=..., solve=...)``
        or :meth:`spacempc.solver.CGMRES.set_solution`); a controller that reports
        ``initialised = False`` is refused.
    z0 : array_like, shape (nuc,), optional
        Starting stage ``(u, v, mu)`` of the controller's zero-horizon Newton initialisation
        (default: the controller's own, the box centres).
    init_solve : bool, optional
        Also converge the full-horizon problem at ``(t0, x0)`` in ``init`` (default: the
        controller's own choice; CGMRES solves only when the horizon is not zero at ``t0``).
    record_every : int, default 1
        Keep every ``record_every``-th sample in the result (samples ``0, k, 2k, ...``; their
        ``u_profile`` rows too); the loop then holds ``chunk`` full-resolution samples at a time,
        so a long run needs memory for ``n / record_every`` samples only. The metrics still see
        every sample: they are computed on the fly (:class:`spacempc.sim.metrics.Accumulator`,
        needs ``objective``) and stored in ``result.meta["metrics"]``, which
        :meth:`Result.metrics` returns (the medians are over the kept samples).
    objective : spacempc.sim.metrics.Objective, optional
        What the metrics measure; required when ``record_every > 1``.
    chunk : int, default 65536
        Samples per full-resolution buffer when ``record_every > 1``.
    stop_on_failure : bool, default True
        If the controller returns a non-finite input or the plant state becomes non-finite, stop
        and return the samples so far with ``meta["completed"] = False`` and ``meta["status"]``
        saying why; ``meta["solver_status_counts"]`` counts ``controller.stats.status`` values
        when the controller reports them (a non-finite input is not recorded; ``x_final`` is the last finite state; a
        non-finite plant state is kept as ``x_final``). If False, raise FloatingPointError.

    Returns
    -------
    spacempc.sim.result.Result

    Raises
    ------
    ValueError
        For a bad ``x0``, ``duration_s``, ``t0`` or inconsistent sizes/sample times.

    Examples
    --------
    >>> result = simulate(ctrl, RK4Plant(problem), OnOffDeadband(), x0=[0.0, 0.0],
    ...                   duration_s=30.0, x_target=[25.0, 0.0])          # doctest: +SKIP
    >>> result.metrics()["final_error_m"]                                 # doctest: +SKIP
    """
    require(controller, Controller, "controller")
    require(plant, Plant, "plant")
    require(actuator, Actuator, "actuator")
    dt = float(controller.dt)
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"controller: expected an attribute dt > 0 (sampling period, s), got {dt!r}")
    try:
        duration_s = float(duration_s)
        t0 = float(t0)
    except (TypeError, ValueError):
        raise ValueError(f"duration_s, t0: expected numbers (s), got {duration_s!r}, {t0!r}") from None
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"duration_s: expected a finite duration > 0 s, got {duration_s!r}")
    if not math.isfinite(t0):
        raise ValueError(f"t0: expected a finite start time (s), got {t0!r}")
    n = int(round(duration_s / dt))
    if n < 1:
        raise ValueError(f"duration_s: expected at least one sample of dt = {dt} s, got {duration_s} s")
    x = np.array(x0, dtype=float, copy=True)
    nx = int(controller.nx)
    if x.shape != (nx,):
        raise ValueError(f"x0: expected a state of shape ({nx},), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"x0: expected finite values, got {x!r}")
    x_start = x.copy()
    if plant.nx != nx:
        raise ValueError(f"plant: expected nx = {nx} like the controller, got {plant.nx}")
    nu = int(controller.nu)
    if nu < 1:
        raise ValueError(f"controller: expected an attribute nu >= 1, got {nu!r}")
    if plant.nu != nu:
        raise ValueError(f"plant: expected nu = {nu} like the controller, got {plant.nu}")
    if x_target is not None:
        x_target = np.asarray(x_target, dtype=float)
        if x_target.shape != (nx,):
            raise ValueError(f"x_target: expected shape ({nx},), got {x_target.shape}")

    if isinstance(record_every, bool) or not isinstance(record_every, (int, np.integer)) or record_every < 1:
        raise ValueError(f"record_every: expected an integer >= 1, got {record_every!r}")
    record_every = int(record_every)
    decimate = record_every > 1
    if decimate and objective is None:
        raise ValueError("objective: record_every > 1 computes the metrics on the fly and needs the "
                         "Objective (spacempc.sim.metrics.Objective)")
    cap = max(1, min(n, int(chunk))) if decimate else n  # full-resolution buffer length
    X = np.full((cap, nx), np.nan)
    U_mpc = np.full((cap, nu), np.nan)
    U = np.full((cap, nu), np.nan)
    res = np.full(cap, np.nan)
    its = np.full(cap, -1, dtype=int)
    upd = np.full(cap, np.nan)
    sts = np.full(cap, "unknown", dtype=object)
    substeps = int(getattr(actuator, "substeps", 1) or 1)
    prof = np.full((cap * substeps, nu), np.nan)
    kept: list[tuple] = []  # (first global index, decimated rows of each array) per flushed chunk
    acc = None
    if decimate:
        from spacempc.sim.metrics import Accumulator

        acc = Accumulator(objective, nx, nu, substeps, dt, t0)

    def flush(base: int, m: int) -> None:
        """Hand samples base .. base+m-1 (buffer rows 0 .. m-1) on: all of them to the
        accumulator, every record_every-th to the result."""
        if m == 0:
            return
        if acc is None:
            kept.append((X[:m], U_mpc[:m], U[:m], prof[: m * substeps], res[:m], its[:m], upd[:m], sts[:m]))
            return
        acc.add(X[:m], prof[: m * substeps], res[:m], upd[:m], its[:m], sts[:m])
        first = (-base) % record_every
        rows = np.arange(first, m, record_every)
        prow = (rows[:, None] * substeps + np.arange(substeps)[None, :]).reshape(-1)
        kept.append((X[rows].copy(), U_mpc[rows].copy(), U[rows].copy(), prof[prow].copy(), res[rows].copy(),
                     its[rows].copy(), upd[rows].copy(), sts[rows].copy()))

    measure = plant.measure if isinstance(plant, Measuring) else None
    status, completed = "ok", True
    status_counts: dict[str, int] = {}

    if isinstance(actuator, Resettable):
        actuator.reset()
    if isinstance(plant, Resettable):
        plant.reset()  # fault memories: delay lines, noise generators
    if initialise:
        kwargs = {}
        if z0 is not None:
            kwargs["z0"] = z0
        if init_solve is not None:
            kwargs["solve"] = bool(init_solve)
        controller.init(t0, x.copy(), **kwargs)
    elif getattr(controller, "initialised", True) is False:
        raise ValueError("controller: initialise=False needs an initialised controller "
                         "(call controller.init(t0, x0, ...) or controller.set_solution(...) first)")
    k_done = 0
    base = 0  # global index of buffer row 0
    for k in range(n):
        t = t0 + dt * k  # = (t0 + dt * np.arange(n))[k], without the n floats
        j = k - base
        if j == cap:
            flush(base, cap)
            base, j = k, 0
        X[j] = x
        y = measure(t, x) if measure is not None else x.copy()
        w0 = time.perf_counter()
        u_mpc = np.asarray(controller.update(t, y), dtype=float).reshape(-1)
        wall = time.perf_counter() - w0
        if u_mpc.shape != (nu,):
            raise ValueError(f"controller.update: expected an input of shape ({nu},), got {u_mpc.shape}")
        if not np.all(np.isfinite(u_mpc)):
            status, completed = f"non-finite controller input at t = {t:.6g} s: {u_mpc.tolist()}", False
            if not stop_on_failure:
                raise FloatingPointError(status)
            break
        stats = getattr(controller, "stats", None)
        U_mpc[j] = u_mpc
        res[j] = float(_stat(stats, "residual", np.nan))
        its[j] = int(_stat(stats, "iterations", -1))
        upd[j] = float(_stat(stats, "update_time_s", wall))
        st = _stat(stats, "status", None)
        if st is not None:
            status_counts[str(st)] = status_counts.get(str(st), 0) + 1
            sts[j] = str(st)
        profile = np.asarray(actuator.apply(t, u_mpc, dt), dtype=float).reshape(-1, nu)
        if profile.shape[0] != substeps:
            raise ValueError(f"actuator.apply: expected a profile of {substeps} rows (actuator.substeps), "
                             f"got {profile.shape[0]}")
        prof[j * substeps:(j + 1) * substeps] = profile
        U[j] = profile.mean(axis=0)
        x = np.asarray(plant.step(t, x, profile, dt), dtype=float)
        k_done = k + 1
        if not np.all(np.isfinite(x)):
            status, completed = f"non-finite plant state at t = {t + dt:.6g} s", False
            if not stop_on_failure:
                raise FloatingPointError(status)
            break
    flush(base, k_done - base)

    info = dict(meta or {})
    info.setdefault("controller", type(controller).__name__)
    info.setdefault("actuator", repr(actuator))
    info.setdefault("plant", repr(plant))
    deadband = getattr(actuator, "deadband", None)
    if deadband is not None:
        info.setdefault("deadband_N", np.asarray(deadband, dtype=float).tolist())
    info.update({"t0": t0, "duration_s": duration_s, "n_requested": n, "completed": completed,
                 "status": status})
    if status_counts:
        info["solver_status_counts"] = status_counts
    events = controller.events if isinstance(controller, HasEvents) else None  # the Supervisor
    if isinstance(events, list) and events:
        info["solver_events"] = [list(e) for e in events[:50]]
        info["solver_events_total"] = len(events)
    if x_target is not None:
        info["x_target"] = x_target.tolist()
    state_names = _names((controller, plant), "state_names", nx, None)
    input_names = _names((controller, plant), "input_names", nu, None)
    state_units = _names((controller, plant, getattr(plant, "problem", None)), "state_units", nx, None)
    input_units = _names((controller, plant, getattr(plant, "problem", None)), "input_units", nu, None)
    cols = list(kept[0]) if len(kept) == 1 else [np.concatenate([c[i] for c in kept]) for i in range(8)]
    if not kept:
        cols = [np.empty((0, nx)), np.empty((0, nu)), np.empty((0, nu)), np.empty((0, nu)), np.empty(0),
                np.empty(0, dtype=int), np.empty(0), np.empty(0, dtype=object)]
    kx, kumpc, ku, kprof, kres, kits, kupd, ksts = cols
    kt = t0 + dt * np.arange(0, k_done, record_every)
    found = _prediction_check(controller, x_start, t0)
    info.update(found)
    if decimate:
        info["record_every"] = record_every
        info["t_final"] = float((t0 + dt * (k_done - 1)) + dt) if k_done else t0
        info["metrics"] = acc.finish(x, completed=completed, kept_residual=kres, kept_update_time_s=kupd,
                                     isp_s=info.get("isp_s")).to_dict()
        info["metrics"].update(found)
    return Result(t=kt, x=kx, u_mpc=kumpc, u=ku, u_profile=kprof, residual=kres,
                  iterations=kits, update_time_s=kupd, state_names=state_names,
                  input_names=input_names, state_units=state_units, input_units=input_units, dt=dt,
                  x_final=x, meta=info, status=ksts)
