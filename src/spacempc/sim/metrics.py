"""Figures of merit of a closed-loop run: what to measure (:class:`Objective`), the values
(:class:`Metrics`, frozen; every field declared once with its unit, label and the reports that
show it) and how they are computed (:func:`compute`).

The CLI's summary, the campaign's columns, percentiles and histograms, the comparison table and
the benchmark read the names from :class:`Metrics` (:func:`names`), never from their own lists.

    >>> names("summary")[:3]
    ('completed', 'target_reached', 'final_error_m')
    >>> label("impulse_Ns")
    'impulse (N s)'
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

__all__ = ["Objective", "Metrics", "compute", "Accumulator", "names", "label", "unit", "kind", "objective_for"]


# ------------------------------------------------------------------------------------------------
# What the closed loop must achieve
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Objective:
    """What the closed loop must achieve, for :func:`compute`.

    Parameters
    ----------
    passive_index : int
        Index in the state vector of the tracked body's position (0 for the rigid model's
        ``x1``, 2 for the chain's ``x3``).
    target_m : float or None
        Target position of the tracked body (m); ``None``: no position metrics.
    start_m : float, default 0.0
        Start position (m); the move is ``|target_m - start_m|``.
    gaps : sequence of (i, j) or (i, j, nominal_m), default ()
        Position index pairs whose gap ``x[i] - x[j]`` should stay at a nominal value (m);
        a pair without its own nominal uses ``nominal_gap_m``. Empty for a rigid system.
    nominal_gap_m : float, default 1.5
        Nominal gap (m) for pairs given without one.
    band : float, default 0.02
        Settling band as a fraction of the move (2 %).
    velocity_index : int or None
        Index of the tracked body's velocity (m/s); ``None``: ``passive_index + 1`` when that is
        a valid index (the paper's position-then-velocity ordering).
    opposing : sequence of (i, j), default ((0, 1),)
        Input index pairs of opposing thrusters, for ``time_both_on_s``. Pairs outside the input
        range are ignored.
    on_threshold_N : float, default 1e-9
        A thruster counts as on when ``|force| > on_threshold_N`` (N).
    planar : bool, default False
        A planar model (:mod:`spacempc.models.planar`): the tracked body's ``x, y, theta`` are
        states ``passive_index, passive_index + 1, passive_index + 2`` and their rates
        ``nx / 2`` later; ``target_m``/``start_m`` are its x, ``target_y_m``/``start_y_m`` its y,
        ``target_attitude_rad`` its angle. Then ``final_error_m`` is the planar distance, the
        settling band is ``tolerance_m`` and ``tolerance_deg`` together, and ``target_reached``
        also needs the body at rest (``rest_speed_mps``, ``rest_rate_deg_s``) at the end.
    target_y_m, start_y_m, target_attitude_rad : float
        Planar target and start (m, m, rad).
    tolerance_m, tolerance_deg, rest_speed_mps, rest_rate_deg_s : float
        Planar settling band (m, deg) and at-rest limits (m/s, deg/s).
    thrusters : sequence of int, optional
        Inputs that are thrusters (impulse, firings, on-time); None: every input.
    separations : sequence of (ix_a, iy_a, ix_b, iy_b), default ()
        State index quadruples of two points whose distance gives ``min_separation_m``.

    Examples
    --------
    >>> rigid = Objective(passive_index=0, target_m=25.0)
    >>> chain = Objective(passive_index=2, target_m=25.0, gaps=[(0, 2), (2, 4)], nominal_gap_m=1.5)
    """

    passive_index: int = 0
    target_m: float | None = None
    start_m: float = 0.0
    gaps: Sequence = ()
    nominal_gap_m: float = 1.5
    band: float = 0.02
    velocity_index: int | None = None
    opposing: Sequence = ((0, 1),)
    on_threshold_N: float = 1e-9
    planar: bool = False
    target_y_m: float = 0.0
    start_y_m: float = 0.0
    target_attitude_rad: float = 0.0
    tolerance_m: float = 0.1
    tolerance_deg: float = 1.0
    rest_speed_mps: float = 0.01
    rest_rate_deg_s: float = 0.1
    thrusters: Sequence | None = None
    separations: Sequence = ()

    def __post_init__(self):
        if isinstance(self.passive_index, bool) or not isinstance(self.passive_index, (int, np.integer)) \
                or self.passive_index < 0:
            raise ValueError(f"passive_index: expected a state index >= 0, got {self.passive_index!r}")
        if self.target_m is not None and not math.isfinite(float(self.target_m)):
            raise ValueError(f"target_m: expected a finite position (m) or None, got {self.target_m!r}")
        if not math.isfinite(float(self.start_m)):
            raise ValueError(f"start_m: expected a finite position (m), got {self.start_m!r}")
        if not (0.0 < float(self.band) < 1.0):
            raise ValueError(f"band: expected a fraction of the move in (0, 1), got {self.band!r}")
        if not (float(self.on_threshold_N) >= 0.0):
            raise ValueError(f"on_threshold_N: expected a force >= 0 N, got {self.on_threshold_N!r}")
        gaps = []
        for g in self.gaps or ():
            g = tuple(g)
            if len(g) not in (2, 3):
                raise ValueError(f"gaps: expected (i, j) or (i, j, nominal_m) entries, got {g!r}")
            nominal = float(g[2]) if len(g) == 3 else float(self.nominal_gap_m)
            gaps.append((int(g[0]), int(g[1]), nominal))
        object.__setattr__(self, "gaps", tuple(gaps))
        object.__setattr__(self, "opposing", tuple(tuple(int(i) for i in pr) for pr in (self.opposing or ())))
        for name in ("target_y_m", "start_y_m", "target_attitude_rad"):
            if not math.isfinite(float(getattr(self, name))):
                raise ValueError(f"{name}: expected a finite number, got {getattr(self, name)!r}")
        for name in ("tolerance_m", "tolerance_deg", "rest_speed_mps", "rest_rate_deg_s"):
            if not float(getattr(self, name)) > 0.0:
                raise ValueError(f"{name}: expected a value > 0, got {getattr(self, name)!r}")
        if self.thrusters is not None:
            object.__setattr__(self, "thrusters", tuple(int(i) for i in self.thrusters))
        seps = tuple(tuple(int(i) for i in q) for q in (self.separations or ()))
        if any(len(q) != 4 for q in seps):
            raise ValueError(f"separations: expected (ix_a, iy_a, ix_b, iy_b) entries, got {self.separations!r}")
        object.__setattr__(self, "separations", seps)


def objective_for(result) -> Objective:
    """The objective a result's own description implies: the model spec named by
    ``meta["model"]`` (tracked body, gap pairs), the target ``meta["x_target"]``, the start
    ``x[0]``; a result of an unknown model tracks state 0 and watches no gaps."""
    from spacempc.models.spec import spec_of

    spec = spec_of(result.meta.get("model"))
    nx = result.x.shape[1]
    if spec is not None and spec.nx == nx:
        pi, gaps = spec.tracked_position_index, spec.gap_pairs
    else:
        pi, gaps = 0, ()
    target = None
    xt = result.meta.get("x_target")
    if xt is not None and len(xt) == nx and xt[pi] is not None:
        target = float(xt[pi])
    x0 = result.x[0, pi] if len(result.t) else 0.0
    if spec is not None and spec.nx == nx and spec.planar:
        xt = xt if xt is not None and len(xt) == nx else [None] * nx
        y0 = result.x[0, pi + 1] if len(result.t) else 0.0
        return Objective(passive_index=pi, target_m=target, start_m=float(x0), planar=True,
                         target_y_m=float(xt[pi + 1] or 0.0), start_y_m=float(y0),
                         target_attitude_rad=float(xt[pi + 2] or 0.0),
                         thrusters=spec.thruster_inputs if spec.nu == result.nu else None,
                         separations=spec.separation_pairs, opposing=())
    nominal = float(result.meta.get("nominal_gap_m", Objective.nominal_gap_m))
    return Objective(passive_index=pi, target_m=target, start_m=float(x0), gaps=gaps,
                     nominal_gap_m=nominal)


# ------------------------------------------------------------------------------------------------
# The figures of merit, declared once
# ------------------------------------------------------------------------------------------------
def _m(text: str, unit: str = "-", *, rank: int, show: tuple[str, ...] = (), optional: bool = False):
    """One metric: its label, unit, its place in reports (``rank``; ``metrics.json`` keeps the
    field order), the reports that show it, and whether it is left out of ``metrics.json`` when
    it does not apply (``None``)."""
    return field(default=None, metadata={"label": text, "unit": unit, "show": show, "rank": rank,
                                         "optional": optional})


_S, _C, _P, _H, _T = "summary", "campaign", "percentile", "histogram", "compare"


@dataclass(frozen=True)
class Metrics(Mapping):
    """The figures of merit of one run (values float, int, bool, list or ``None`` where not
    applicable or never reached). Read like a mapping (``m["impulse_Ns"]``, ``dict(m)``): the
    keys are the fields that apply (``propellant_kg`` without an Isp and ``max_gap_error_m``
    without gaps are left out), in the order of ``metrics.json``.

    Fields (SI units in the names):

    ``n_samples``, ``duration_s``, ``completed``; ``n_ok``, ``n_degraded``, ``n_failed`` (updates
    per controller status); ``clean`` (completed, no degraded or failed update);
    ``target_reached`` (the mission's verdict, beside the solver's ``clean``: the run completed
    and ends settled, inside the band around the target; ``None`` without a target);
    ``final_error_m`` (``|x_final[passive] - target|``); ``settling_time_s`` (from ``t[0]`` to
    the last entry into the band ``band * |target - start|``; ``None`` if it ends outside);
    ``overshoot_m`` (largest excursion beyond the target in the direction of the move);
    ``final_speed_mps``; ``impulse_Ns`` (``sum |u_profile| * dt / substeps``, a fuel proxy);
    ``firings`` and ``firings_per_thruster`` (OFF->ON switches); ``on_time_s`` (per thruster);
    ``shortest_pulse_s`` (shortest complete ON run); ``time_both_on_s`` (both thrusters of an
    opposing pair on); ``propellant_kg`` (``impulse_Ns / (Isp g0)``, with ``meta["isp_s"]``);
    ``max_gap_error_m`` (``max |x[i] - x[j] - nominal|``); ``max_residual``, ``final_residual``,
    ``median_residual`` (of ``||F||``); ``update_time_median_s``, ``update_time_max_s``;
    ``iterations_mean`` (GMRES). Planar models add (see :class:`Objective`)
    ``final_attitude_error_deg``, ``final_rate_deg_s``, ``impulse_per_thruster_Ns``,
    ``min_separation_m`` (closest approach of the watched point pairs), and, from
    ``result.meta`` (evaluated by :meth:`spacempc.factories.Built.simulate` on the OCP):
    ``max_constraint_violation`` (largest value of a general inequality ``g > 0`` over the run,
    0 when never violated; any OCP with inequalities), ``max_joint_torque_Nm``,
    ``max_grasp_force_N`` and ``max_grasp_torque_Nm`` (the grasp springs' and dampers' load).
    Closed loops of a spacempc controller (:func:`~spacempc.sim.simulate.simulate`) add
    ``prediction_euler_growth`` (how much the horizon's forward Euler step amplifies the worst
    decaying mode of ``f_x`` at ``x0`` over the final horizon; 1 when none grows) and, when it
    exceeds
    :data:`spacempc.solver.discretisation.GROWTH_LIMIT`, ``prediction_dtau_limit_s`` (the step
    below which those modes decay in the prediction); see
    :func:`spacempc.solver.discretisation.check_euler_step`.
    """

    n_samples: int | None = _m("samples", rank=21, show=(_C,))
    duration_s: float | None = _m("duration", "s", rank=22)
    completed: bool | None = _m("completed", rank=0, show=(_S, _C, _T))
    n_ok: int | None = _m("updates ok", rank=18, show=(_C,))
    n_degraded: int | None = _m("updates degraded", rank=19, show=(_C,))
    n_failed: int | None = _m("updates failed", rank=20, show=(_C,))
    clean: bool | None = _m("clean", rank=1, show=(_C,))
    target_reached: bool | None = _m("target reached", rank=1, show=(_S, _C))
    final_error_m: float | None = _m("final error", "m", rank=2, show=(_S, _C, _P, _H, _T))
    settling_time_s: float | None = _m("settling time", "s", rank=3, show=(_S, _C, _P, _H, _T))
    overshoot_m: float | None = _m("overshoot", "m", rank=4, show=(_S, _C))
    final_speed_mps: float | None = _m("final speed", "m/s", rank=5, show=(_S, _C, _P))
    impulse_Ns: float | None = _m("impulse", "N s", rank=7, show=(_S, _C, _P, _H, _T))
    firings: int | None = _m("firings", rank=9, show=(_S, _C, _P, _H, _T))
    firings_per_thruster: list | None = _m("firings per thruster", rank=23)
    on_time_s: list | None = _m("on-time per thruster", "s", rank=24)
    shortest_pulse_s: float | None = _m("shortest pulse", "s", rank=10, show=(_T,))
    time_both_on_s: float | None = _m("both opposing on", "s", rank=11, show=(_S, _C, _T))
    propellant_kg: float | None = _m("propellant", "kg", rank=8, show=(_T,), optional=True)
    max_gap_error_m: float | None = _m("max gap error", "m", rank=6, show=(_S, _C, _P, _T), optional=True)
    max_residual: float | None = _m("max ||F||", rank=12, show=(_S, _C, _P))
    final_residual: float | None = _m("final ||F||", rank=13, show=(_S,))
    median_residual: float | None = _m("median ||F||", rank=14, show=(_C,))
    update_time_median_s: float | None = _m("median update time", "s", rank=15, show=(_S,))
    update_time_max_s: float | None = _m("max update time", "s", rank=16)
    iterations_mean: float | None = _m("mean GMRES iterations", rank=17)
    # planar models (issue 12): left out of metrics.json for the 1-D ones
    final_attitude_error_deg: float | None = _m("final attitude error", "deg", rank=2, show=(_S, _C, _P, _T),
                                                optional=True)
    final_rate_deg_s: float | None = _m("final turn rate", "deg/s", rank=5, show=(_S,), optional=True)
    impulse_per_thruster_Ns: list | None = _m("impulse per thruster", "N s", rank=25, optional=True)
    min_separation_m: float | None = _m("min separation", "m", rank=6, show=(_S, _C, _P), optional=True)
    max_constraint_violation: float | None = _m("max constraint violation", rank=6, show=(_S, _C),
                                                optional=True)
    max_joint_torque_Nm: float | None = _m("max joint torque", "N m", rank=26, show=(_S,), optional=True)
    max_grasp_force_N: float | None = _m("max grasp force", "N", rank=26, show=(_S, _C), optional=True)
    max_grasp_torque_Nm: float | None = _m("max grasp torque", "N m", rank=27, optional=True)
    # the horizon's Euler step against the model's modes at x0 (spacempc.solver.discretisation)
    prediction_euler_growth: float | None = _m("prediction growth", rank=28, optional=True)
    prediction_dtau_limit_s: float | None = _m("stable prediction step", "s", rank=29, optional=True)

    # -- the mapping view -----------------------------------------------------------------------
    def _present(self) -> list[str]:
        return [f.name for f in fields(self)
                if not (f.metadata["optional"] and getattr(self, f.name) is None)]

    def __getitem__(self, key: str) -> Any:
        if key not in self._present():
            raise KeyError(key)
        return getattr(self, key)

    def __iter__(self) -> Iterator[str]:
        return iter(self._present())

    def __len__(self) -> int:
        return len(self._present())

    def __eq__(self, other) -> bool:
        if isinstance(other, Mapping):
            return dict(self) == dict(other)
        return NotImplemented

    __hash__ = None  # lists inside

    def to_dict(self) -> dict[str, Any]:
        """The ``metrics.json`` content."""
        return dict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "Metrics":
        """Back from :meth:`to_dict` (unknown keys are refused)."""
        unknown = set(data) - set(names())
        if unknown:
            raise KeyError(f"Metrics: unknown names {sorted(unknown)}")
        return cls(**data)


def names(report: str | None = None) -> tuple[str, ...]:
    """Metric names in the order of ``metrics.json``; ``report``: only those shown by ``"summary"`` (CLI), ``"campaign"``
    (the campaign's columns), ``"percentile"``, ``"histogram"`` or ``"compare"``, in report order."""
    if report is None:
        return tuple(f.name for f in fields(Metrics))
    shown = [f for f in fields(Metrics) if report in f.metadata["show"]]
    return tuple(f.name for f in sorted(shown, key=lambda f: f.metadata["rank"]))


def _field(name: str):
    for f in fields(Metrics):
        if f.name == name:
            return f
    raise KeyError(f"no metric {name!r}; metrics: {', '.join(names())}")


def kind(name: str) -> str:
    """Python type of a metric's values: ``"bool"``, ``"int"``, ``"float"`` or ``"list"``."""
    return str(_field(name).type).split("|")[0].strip()


def unit(name: str) -> str:
    """SI unit of a metric (``"-"``: a number)."""
    return _field(name).metadata["unit"]


def label(name: str) -> str:
    """``"label (unit)"`` of a metric, for table headers and axes."""
    f = _field(name)
    if str(f.type).startswith("bool"):
        return f.metadata["label"]
    return f"{f.metadata['label']} ({f.metadata['unit']})"


# ------------------------------------------------------------------------------------------------
# Computing them
# ------------------------------------------------------------------------------------------------
def _runs(on: np.ndarray):
    """(start, stop) index pairs of the True runs in a 1-D boolean array."""
    if on.size == 0:
        return np.empty(0, int), np.empty(0, int)
    d = np.diff(np.concatenate(([0], on.astype(np.int8), [0])))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def _nan_stat(fn, a) -> float | None:
    a = np.asarray(a, dtype=float)
    a = a[np.isfinite(a)]
    return float(fn(a)) if a.size else None


def _reached(m: dict, task: Objective) -> bool | None:
    """The verdict: completed and settled in the band at the end (None without a target)."""
    if task.target_m is None or m.get("final_error_m") is None:
        return None
    return bool(m["completed"] and m["settling_time_s"] is not None)


def _planar(m: dict, task: Objective, tt, xx, xf, nx: int) -> None:
    """The position, attitude and rest metrics of a planar model (see :class:`Objective`)."""
    i = task.passive_index
    nq = nx // 2
    tx, ty, ta = float(task.target_m or 0.0), float(task.target_y_m), float(task.target_attitude_rad)
    err = np.hypot(xx[:, i] - tx, xx[:, i + 1] - ty)
    att = np.degrees(np.abs(xx[:, i + 2] - ta))
    inside = (err <= task.tolerance_m) & (att <= task.tolerance_deg)
    m["final_error_m"] = float(np.hypot(xf[i] - tx, xf[i + 1] - ty))
    m["final_attitude_error_deg"] = float(np.degrees(abs(xf[i + 2] - ta)))
    if not (np.all(np.isfinite(err)) and np.all(np.isfinite(att))) or not inside[-1]:
        m["settling_time_s"] = None
    else:
        outside = np.flatnonzero(~inside)
        k = 0 if outside.size == 0 else int(outside[-1]) + 1
        m["settling_time_s"] = float(tt[k] - tt[0])
    move = np.array([tx - float(task.start_m), ty - float(task.start_y_m)])
    norm = float(np.hypot(*move))
    if norm > 0:
        along = ((xx[:, i] - tx) * move[0] + (xx[:, i + 1] - ty) * move[1]) / norm
        m["overshoot_m"] = max(0.0, float(np.nanmax(along))) if np.isfinite(along).any() else None
    else:
        m["overshoot_m"] = float(np.nanmax(err)) if np.isfinite(err).any() else None
    m["final_speed_mps"] = float(np.hypot(xf[nq + i], xf[nq + i + 1]))
    m["final_rate_deg_s"] = float(np.degrees(abs(xf[nq + i + 2])))
    m["target_reached"] = bool(m["completed"] and m["settling_time_s"] is not None
                               and m["final_speed_mps"] <= task.rest_speed_mps
                               and m["final_rate_deg_s"] <= task.rest_rate_deg_s)


def compute(result, task: Objective) -> Metrics:
    """The :class:`Metrics` of ``result`` for ``task``."""
    from spacempc.sim.result import to_jsonable

    nx, nu, n = result.nx, result.nu, result.n
    pi = task.passive_index
    if pi >= nx:
        raise ValueError(f"passive_index: expected a state index < {nx}, got {pi}")
    for i, j, _ in task.gaps:
        if not (0 <= i < nx and 0 <= j < nx):
            raise ValueError(f"gaps: expected state indices in [0, {nx}), got ({i}, {j})")
    vi = task.velocity_index
    if vi is None and pi + 1 < nx:
        vi = pi + 1
    m: dict = {"n_samples": n, "duration_s": n * result.dt,
               "completed": bool(result.meta.get("completed", True))}
    st = result.status
    m["n_ok"] = int(np.sum(st == "ok"))
    m["n_degraded"] = int(np.sum(st == "degraded"))
    m["n_failed"] = int(np.sum(st == "failed"))
    m["clean"] = bool(m["completed"] and m["n_degraded"] == 0 and m["n_failed"] == 0)
    tt, xx = result.x_with_final()
    xf = result.x_final if result.x_final is not None else (result.x[-1] if n else None)

    # position metrics
    if task.planar and xf is not None and tt.size:
        _planar(m, task, tt, xx, xf, nx)
    elif task.target_m is not None and xf is not None and tt.size:
        target, start = float(task.target_m), float(task.start_m)
        pos = xx[:, pi]
        m["final_error_m"] = abs(float(xf[pi]) - target)
        move = target - start
        band = task.band * abs(move) if move != 0 else task.band
        inside = np.abs(pos - target) <= band
        if not np.all(np.isfinite(pos)) or not inside[-1]:
            m["settling_time_s"] = None
        else:
            outside = np.flatnonzero(~inside)
            k = 0 if outside.size == 0 else int(outside[-1]) + 1
            m["settling_time_s"] = float(tt[k] - tt[0])
        sgn = np.sign(move)
        excess = (pos - target) * sgn if sgn != 0 else np.abs(pos - target)
        m["overshoot_m"] = max(0.0, float(np.nanmax(excess))) if np.isfinite(excess).any() else None
    else:
        m["final_error_m"] = m["settling_time_s"] = m["overshoot_m"] = None
    if not task.planar:
        m["final_speed_mps"] = abs(float(xf[vi])) if (vi is not None and xf is not None) else None
        m["target_reached"] = _reached(m, task)

    # actuator metrics from the fine profile
    h = result.dt / result.substeps
    thr = list(range(nu)) if task.thrusters is None else [i for i in task.thrusters if 0 <= i < nu]
    prof = result.u_profile[:, thr]
    on = np.abs(prof) > task.on_threshold_N
    m["impulse_Ns"] = float(np.sum(np.abs(prof)) * h)
    if task.planar:
        m["impulse_per_thruster_Ns"] = [float(v) for v in np.sum(np.abs(prof), axis=0) * h]
    firings, on_time, pulses = [], [], []
    for i in range(len(thr)):
        starts, stops = _runs(on[:, i])
        firings.append(int(starts.size))
        on_time.append(float(on[:, i].sum() * h))
        complete = stops < on.shape[0]
        pulses.extend(((stops - starts)[complete] * h).tolist())
    m["firings"] = int(sum(firings))
    m["firings_per_thruster"] = firings
    m["on_time_s"] = on_time
    m["shortest_pulse_s"] = float(min(pulses)) if pulses else None
    pairs = [(a, b) for a, b in task.opposing if 0 <= a < len(thr) and 0 <= b < len(thr) and a != b]
    m["time_both_on_s"] = float(sum(np.sum(on[:, a] & on[:, b]) for a, b in pairs) * h) if pairs else None
    if task.separations and tt.size:
        d = [np.hypot(xx[:, a] - xx[:, c], xx[:, b] - xx[:, e]) for a, b, c, e in task.separations]
        m["min_separation_m"] = _nan_stat(np.min, np.concatenate(d))
    for key in ("max_constraint_violation", "max_joint_torque_Nm", "max_grasp_force_N", "max_grasp_torque_Nm",
                "prediction_euler_growth", "prediction_dtau_limit_s"):
        if result.meta.get(key) is not None:
            m[key] = float(result.meta[key])
    isp = result.meta.get("isp_s")
    if isp is not None and np.isfinite(float(isp)) and float(isp) > 0:
        from spacempc.sim.actuators import propellant_kg

        m["propellant_kg"] = propellant_kg(m["impulse_Ns"], float(isp))

    # gaps
    if task.gaps:
        errs = [np.abs(xx[:, i] - xx[:, j] - nom) for i, j, nom in task.gaps]
        m["max_gap_error_m"] = _nan_stat(np.max, np.concatenate(errs)) if errs[0].size else None

    # solver
    m["max_residual"] = _nan_stat(np.max, result.residual)
    m["final_residual"] = float(result.residual[-1]) if n and math.isfinite(result.residual[-1]) else None
    m["median_residual"] = _nan_stat(np.median, result.residual)
    m["update_time_median_s"] = _nan_stat(np.median, result.update_time_s)
    m["update_time_max_s"] = _nan_stat(np.max, result.update_time_s)
    it = result.iterations[result.iterations >= 0]
    m["iterations_mean"] = float(it.mean()) if it.size else None
    return Metrics(**to_jsonable(m))


# ------------------------------------------------------------------------------------------------
# The same figures, chunk by chunk (long runs recorded with simulation.record_every > 1)
# ------------------------------------------------------------------------------------------------
class Accumulator:
    """:func:`compute` fed chunk by chunk, in bounded memory: :func:`spacempc.sim.simulate.simulate`
    feeds every sample at full resolution while the result keeps only every ``record_every``-th
    one. Every metric equals :func:`compute`'s on the full run (sums up to rounding), except the
    medians (``median_residual``, ``update_time_median_s``), taken over the kept samples.

    Parameters
    ----------
    task : Objective
    nx, nu, substeps : int
    dt : float
        Sampling period (s).
    t0 : float
        Time of the first sample (s).
    """

    def __init__(self, task: Objective, nx: int, nu: int, substeps: int, dt: float, t0: float):
        if task.passive_index >= nx:
            raise ValueError(f"passive_index: expected a state index < {nx}, got {task.passive_index}")
        if task.planar:
            raise ValueError("task: a planar objective's metrics need every sample; record every "
                             "sample (simulation.record_every = 1)")
        self.task, self.nx, self.nu, self.substeps, self.dt, self.t0 = task, nx, nu, substeps, dt, t0
        self.vi = task.velocity_index if task.velocity_index is not None else (
            task.passive_index + 1 if task.passive_index + 1 < nx else None)
        self.n = 0
        self.counts = {"ok": 0, "degraded": 0, "failed": 0}
        self.last_outside = -1  # global index of the last sample outside the settling band
        self.pos_finite = True
        self.overshoot = -np.inf
        self.gap_max = -np.inf
        self.impulse = 0.0
        self.firings = np.zeros(nu, dtype=np.int64)
        self.on_rows = np.zeros(nu, dtype=np.int64)
        self.run_len = np.zeros(nu, dtype=np.int64)  # current ON run (profile rows)
        self.prev_on = np.zeros(nu, dtype=bool)
        self.shortest = None
        self.both_rows = 0
        self.res_max = -np.inf
        self.res_last = np.nan
        self.upd_max = -np.inf
        self.it_sum, self.it_n = 0, 0
        self.start = None

    def _band(self):
        t = self.task
        move = float(t.target_m) - float(t.start_m)
        return t.band * abs(move) if move != 0 else t.band, np.sign(move)

    def _positions(self, xx: np.ndarray, first_index: int) -> None:
        t = self.task
        if t.target_m is not None and xx.shape[0]:
            pos = xx[:, t.passive_index]
            target = float(t.target_m)
            band, sgn = self._band()
            if not np.all(np.isfinite(pos)):
                self.pos_finite = False
            outside = np.flatnonzero(~(np.abs(pos - target) <= band))
            if outside.size:
                self.last_outside = first_index + int(outside[-1])
            excess = (pos - target) * sgn if sgn != 0 else np.abs(pos - target)
            if np.isfinite(excess).any():
                self.overshoot = max(self.overshoot, float(np.nanmax(excess)))
        for i, j, nom in t.gaps:
            e = np.abs(xx[:, i] - xx[:, j] - nom)
            e = e[np.isfinite(e)]
            if e.size:
                self.gap_max = max(self.gap_max, float(e.max()))

    def add(self, x, u_profile, residual, update_time_s, iterations, status) -> None:
        """One chunk of consecutive samples (time-major, full resolution)."""
        k = int(x.shape[0])
        if k == 0:
            return
        for s in ("ok", "degraded", "failed"):
            self.counts[s] += int(np.sum(status == s))
        self._positions(x, self.n)
        h = self.dt / self.substeps
        on = np.abs(u_profile) > self.task.on_threshold_N
        self.impulse += float(np.sum(np.abs(u_profile)) * h)
        self.on_rows += on.sum(axis=0)
        for i in range(self.nu):
            col = on[:, i]
            prev = np.concatenate(([self.prev_on[i]], col[:-1]))
            starts = np.flatnonzero(col & ~prev)
            stops = np.flatnonzero(~col & prev)  # the first OFF row after a run
            self.firings[i] += starts.size
            # complete runs: each stop closes the run begun at the latest start before it
            run_starts = np.concatenate(([-self.run_len[i]] if self.prev_on[i] else [], starts)).astype(np.int64)
            for stop in stops:
                begun = run_starts[run_starts < stop].max()
                length = (stop - begun) * h
                self.shortest = length if self.shortest is None else min(self.shortest, length)
            if col[-1]:
                last_start = run_starts.max()
                self.run_len[i] = on.shape[0] - last_start
            else:
                self.run_len[i] = 0
            self.prev_on[i] = col[-1]
        for a, b in self.task.opposing:
            if 0 <= a < self.nu and 0 <= b < self.nu and a != b:
                self.both_rows += int(np.sum(on[:, a] & on[:, b]))
        r = residual[np.isfinite(residual)]
        if r.size:
            self.res_max = max(self.res_max, float(r.max()))
        self.res_last = float(residual[-1])
        u = update_time_s[np.isfinite(update_time_s)]
        if u.size:
            self.upd_max = max(self.upd_max, float(u.max()))
        it = iterations[iterations >= 0]
        self.it_sum += int(it.sum())
        self.it_n += int(it.size)
        self.n += k

    def finish(self, x_final, *, completed: bool, kept_residual, kept_update_time_s,
               isp_s: float | None = None) -> Metrics:
        """The :class:`Metrics` once every sample was added (``x_final``: state after the last)."""
        from spacempc.sim.result import to_jsonable

        t, n, h = self.task, self.n, self.dt / self.substeps
        m: dict = {"n_samples": n, "duration_s": n * self.dt, "completed": bool(completed),
                   "n_ok": self.counts["ok"], "n_degraded": self.counts["degraded"],
                   "n_failed": self.counts["failed"]}
        m["clean"] = bool(completed and m["n_degraded"] == 0 and m["n_failed"] == 0)
        xf = None if x_final is None else np.asarray(x_final, dtype=float)
        if xf is not None:
            self._positions(xf[None, :], n)
        if t.target_m is not None and xf is not None:
            target = float(t.target_m)
            band, _ = self._band()
            m["final_error_m"] = abs(float(xf[t.passive_index]) - target)
            if not self.pos_finite or not abs(float(xf[t.passive_index]) - target) <= band:
                m["settling_time_s"] = None
            else:
                k = self.last_outside + 1
                tk = (self.t0 + self.dt * k) if k < n else (self.t0 + self.dt * (n - 1) + self.dt)
                m["settling_time_s"] = float(tk - self.t0)
            m["overshoot_m"] = max(0.0, self.overshoot) if math.isfinite(self.overshoot) else None
        else:
            m["final_error_m"] = m["settling_time_s"] = m["overshoot_m"] = None
        m["final_speed_mps"] = abs(float(xf[self.vi])) if (self.vi is not None and xf is not None) else None
        m["target_reached"] = _reached(m, t)
        m["impulse_Ns"] = self.impulse
        m["firings"] = int(self.firings.sum())
        m["firings_per_thruster"] = [int(v) for v in self.firings]
        m["on_time_s"] = [float(v * h) for v in self.on_rows]
        m["shortest_pulse_s"] = None if self.shortest is None else float(self.shortest)
        pairs = [(a, b) for a, b in t.opposing if 0 <= a < self.nu and 0 <= b < self.nu and a != b]
        m["time_both_on_s"] = float(self.both_rows * h) if pairs else None
        if isp_s is not None and np.isfinite(float(isp_s)) and float(isp_s) > 0:
            from spacempc.sim.actuators import propellant_kg
            m["propellant_kg"] = propellant_kg(m["impulse_Ns"], float(isp_s))
        if t.gaps:
            m["max_gap_error_m"] = self.gap_max if math.isfinite(self.gap_max) else None
        m["max_residual"] = self.res_max if math.isfinite(self.res_max) else None
        m["final_residual"] = self.res_last if (n and math.isfinite(self.res_last)) else None
        m["median_residual"] = _nan_stat(np.median, kept_residual)
        m["update_time_median_s"] = _nan_stat(np.median, kept_update_time_s)
        m["update_time_max_s"] = self.upd_max if math.isfinite(self.upd_max) else None
        m["iterations_mean"] = self.it_sum / self.it_n if self.it_n else None
        return Metrics(**to_jsonable(m))
