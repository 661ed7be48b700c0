"""The paper's figures from a :class:`spacempc.sim.result.Result`.

Figures (names in :data:`FIGURES`):

``positions``
    Positions over time (paper Fig. 3 rigid, Fig. 7 chain), targets dashed.
``velocities``
    Velocities over time (Fig. 4 / Fig. 8).
``u_mpc``
    The MPC's continuous output u_opt (Fig. 5 / Fig. 9).
``actuator``
    The ON-OFF actuator response, the force profile actually applied, one panel per thruster
    (Fig. 6 / Fig. 10).
``residual``
    The optimality residual ||F|| of C/GMRES over time (log scale).

Every figure is a standalone :class:`matplotlib.figure.Figure` on an Agg canvas: ``pyplot`` is
never imported, so no global figure state is created or leaked.

Examples
--------
>>> from spacempc.plotting import save_figures
>>> paths = save_figures(result, "out/direct", prefix="direct_")   # doctest: +SKIP
"""

from __future__ import annotations

import os
import threading
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = ["FIGURES", "make_figures", "save_figures", "plot_positions", "plot_velocities",
           "plot_actuator_comparison", "plot_firings_impulse",
           "plot_u_mpc", "plot_actuator", "plot_residual"]

FIGURES = ("positions", "velocities", "u_mpc", "actuator", "residual")



def _spec(result):
    """The model spec named by ``result.meta["model"]`` when its sizes match, else None."""
    from spacempc.models.spec import spec_of

    spec = spec_of(result.meta.get("model"))
    return spec if spec is not None and spec.nx == result.nx else None


def _new_figure(nrows: int = 1, figsize=(7.0, 4.0)):
    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, 1, sharex=True, squeeze=False)[:, 0]
    return fig, axes


def _split_states(result) -> tuple[list[int], list[int]]:
    """Indices of positions (units m) and velocities (m/s); by parity if units are unknown."""
    units = [u.strip() for u in result.state_units]
    pos = [i for i, u in enumerate(units) if u == "m"]
    vel = [i for i, u in enumerate(units) if u in ("m/s", "m s^-1", "m s-1")]
    if not pos and not vel:
        pos = list(range(0, result.nx, 2))
        vel = list(range(1, result.nx, 2))
    return pos, vel


def _state_label(result, i: int) -> str:
    spec = _spec(result)
    name = result.state_names[i]
    return f"{name} ({spec.state_labels()[i]})" if spec is not None else name


def _input_label(result, i: int) -> str:
    spec = _spec(result)
    labels = spec.input_labels if spec is not None and spec.nu == result.nu else None
    name = result.input_names[i]
    return f"{name} ({labels[i]})" if labels else name


def _unit(u: str, default: str) -> str:
    return u if u else default


def _title(result, what: str) -> str:
    name = result.meta.get("scenario") or result.meta.get("name")
    return f"{name}: {what}" if name else what


def _plot_states(result, idx: Sequence[int], ylabel: str, what: str, default_unit: str) -> Figure:
    fig, (ax,) = _new_figure()
    tt, xx = result.x_with_final()
    target = result.meta.get("x_target")
    for i in idx:
        (line,) = ax.plot(tt, xx[:, i], label=_state_label(result, i))
        if target is not None and target[i] is not None:
            ax.axhline(target[i], color=line.get_color(), ls="--", lw=0.8, alpha=0.7)
    unit = _unit(result.state_units[idx[0]], default_unit) if idx else default_unit
    ax.set_xlabel("time t (s)")
    ax.set_ylabel(f"{ylabel} ({unit})")
    ax.set_title(_title(result, what))
    ax.grid(True, alpha=0.3)
    if idx:
        ax.legend(loc="best", fontsize="small")
    return fig


def plot_positions(result) -> Figure:
    """Positions over time (paper Fig. 3 / Fig. 7); dashed lines are the targets if known."""
    pos, _ = _split_states(result)
    return _plot_states(result, pos, "position", "positions", "m")


def plot_velocities(result) -> Figure:
    """Velocities over time (paper Fig. 4 / Fig. 8)."""
    _, vel = _split_states(result)
    return _plot_states(result, vel, "velocity", "velocities", "m/s")


def plot_u_mpc(result) -> Figure:
    """The MPC's continuous output u_opt, held over each sample (paper Fig. 5 / Fig. 9).

    If ``result.meta["deadband_N"]`` is given (scalar or per input), the trigger levels
    ``+-f_t`` are drawn dotted.
    """
    fig, (ax,) = _new_figure()
    tt = np.append(result.t, result.t_final) if result.n else result.t
    for i in range(result.nu):
        y = np.append(result.u_mpc[:, i], result.u_mpc[-1, i]) if result.n else result.u_mpc[:, i]
        ax.step(tt, y, where="post", label=_input_label(result, i))
    db = result.meta.get("deadband_N")
    if db is not None:
        for level in sorted(set(np.atleast_1d(np.abs(np.asarray(db, dtype=float))).tolist())):
            for s in (1, -1):
                ax.axhline(s * level, color="grey", ls=":", lw=0.8)
    ax.set_xlabel("time t (s)")
    ax.set_ylabel(f"MPC output u_opt ({_unit(result.input_units[0], 'N')})")
    ax.set_title(_title(result, "MPC output"))
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    return fig


def _thrust_panel(ax, result, tt, i, lw):
    """Thruster ``i``'s applied force as a filled step trace over the times ``tt`` (s)."""
    y = result.u_profile[:, i]
    y = np.append(y, y[-1]) if y.size else y
    ax.step(tt, y, where="post", color=f"C{i}", lw=lw)
    ax.fill_between(tt, y, step="post", color=f"C{i}", alpha=0.25)
    ax.set_ylabel(f"{result.input_names[i]} ({_unit(result.input_units[i], 'N')})")


def plot_actuator(result) -> Figure:
    """Forces actually applied (ON-OFF actuator response), one panel per thruster (Fig. 6 / 10)."""
    fig, axes = _new_figure(result.nu, figsize=(7.0, 1.2 + 1.8 * result.nu))
    tp = result.t_profile
    tt = np.append(tp, result.t_final) if tp.size else tp
    for i, ax in enumerate(axes):
        _thrust_panel(ax, result, tt, i, lw=0.9)
        ax.grid(True, alpha=0.3)
        ax.set_title(_input_label(result, i), fontsize="small", loc="left")
    axes[-1].set_xlabel("time t (s)")
    fig.suptitle(_title(result, "applied thrust (actuator response)"))
    return fig


def plot_residual(result) -> Figure:
    """Optimality residual ||F|| over time, log scale."""
    fig, (ax,) = _new_figure()
    r = np.asarray(result.residual, dtype=float)
    ok = np.isfinite(r) & (r > 0)
    if ok.any():
        ax.semilogy(result.t[ok], r[ok], lw=0.9)
    else:
        ax.text(0.5, 0.5, "no residual recorded", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("time t (s)")
    ax.set_ylabel("optimality residual ||F|| (-)")
    ax.set_title(_title(result, "C/GMRES residual"))
    ax.grid(True, which="both", alpha=0.3)
    return fig


def _planar(name: str):
    """A maker of :mod:`spacempc.plotting_planar` (imported when first drawn)."""
    def make(result):
        from spacempc import plotting_planar as pp

        return {"planar_path": pp.plot_path, "planar_angles": pp.plot_angles,
                "planar_firings": pp.plot_firings, "planar_commands": pp.plot_commands}[name](result)

    make.__name__ = f"plot_{name}"
    return make


_MAKERS = {
    "positions": plot_positions,
    "velocities": plot_velocities,
    "u_mpc": plot_u_mpc,
    "actuator": plot_actuator,
    "residual": plot_residual,
    # the planar multibody scenarios (issue 12)
    **{n: _planar(n) for n in ("planar_path", "planar_angles", "planar_firings", "planar_commands")},
}


def _which(which) -> list[str]:
    names = list(FIGURES) if which is None else [which] if isinstance(which, str) else list(which)
    bad = [w for w in names if w not in _MAKERS]
    if bad:
        raise ValueError(f"which: expected names from {list(_MAKERS)}, got {bad}")
    return names


def make_figures(result, which: Sequence[str] | None = None) -> dict[str, Figure]:
    """Build the figures (default: those the result's model spec wants, else :data:`FIGURES`);
    returns ``{name: Figure}`` in the order of :data:`FIGURES`."""
    if which is None and _spec(result) is not None:
        which = _spec(result).figures
    return {name: _MAKERS[name](result) for name in _which(which)}


def save_figures(result, out_dir, prefix: str = "", which: Sequence[str] | None = None,
                 dpi: int = 150, workers: int | None = None) -> list[Path]:
    """Draw and save one PNG per figure: ``out_dir/<prefix><name>.png``.

    Parameters
    ----------
    result : spacempc.sim.result.Result
    out_dir : str or os.PathLike
        Created if missing.
    prefix : str
        File-name prefix.
    which : sequence of str, optional
        Subset of :data:`FIGURES`.
    dpi : int
        Resolution (dots per inch).
    workers : int, optional
        Processes that draw (default: 2 where the machine has two cores or more, else 1).
        Drawing is most of the time a run spends on its figures (matplotlib's layout and text,
        in Python); with 2, a forked child draws every other figure while this process draws
        the rest. The files are the same bytes either way. The child is used only on POSIX
        and only while this process runs no other thread (a fork is safe then); if it fails,
        this process draws its figures itself.

    Returns
    -------
    list of pathlib.Path
        The files written, in the order of :data:`FIGURES`.
    """
    from spacempc.io import atomic_write

    if workers is None:
        workers = 2 if (os.cpu_count() or 1) >= 2 else 1
    elif isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers: expected a positive integer, got {workers!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(out / f"{prefix}{name}.png", fig) for name, fig in make_figures(result, which).items()]

    def draw(share):
        for path, fig in share:
            atomic_write(path, lambda p, f=fig: f.savefig(p, dpi=dpi))

    mine, theirs = jobs, []
    pid = None
    if workers >= 2 and len(jobs) >= 2 and hasattr(os, "fork") and threading.active_count() == 1:
        mine, theirs = jobs[0::2], jobs[1::2]
        try:
            pid = os.fork()
        except OSError:  # pragma: no cover - no process to spare: draw everything here
            mine, theirs, pid = jobs, [], None
        if pid == 0:  # the child: draw its share, leave without running this process's exit code
            code = 1
            try:
                draw(theirs)
                code = 0
            finally:
                os._exit(code)
    draw(mine)
    if pid is not None:
        os.waitpid(pid, 0)
        # what a failed child left (its files are whole or absent)
        draw([(p, f) for p, f in theirs if not p.is_file()])
    return [p for p, _ in jobs]


# ----------------------------------------------------------------------------------------------
# Comparison figures (spacempc compare, issue 5)
# ----------------------------------------------------------------------------------------------


def plot_actuator_comparison(result_a, result_b, labels=("paper deadband", "remedy")) -> Figure:
    """Actuator response of two runs side by side: one column per run, one row per thruster.

    Parameters
    ----------
    result_a, result_b : spacempc.sim.result.Result
        E.g. the paper's deadband and the best remedy, with the same thrusters.
    labels : (str, str)
        Column titles.
    """
    nu = max(result_a.nu, result_b.nu)
    fig = Figure(figsize=(11.0, 1.4 + 1.9 * nu), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nu, 2, sharex=True, sharey="row", squeeze=False)
    for col, (res, label) in enumerate(zip((result_a, result_b), labels)):
        tp = res.t_profile
        tt = np.append(tp, res.t_final) if tp.size else tp
        m = None
        try:
            m = res.metrics()
        except (ValueError, TypeError):  # pragma: no cover - metrics need a known layout
            pass
        extra = f" ({m['firings']} firings, {m['impulse_Ns']:.0f} N s)" if m else ""
        for i in range(nu):
            ax = axes[i, col]
            if i < res.nu:
                _thrust_panel(ax, res, tt, i, lw=0.7)
            ax.grid(True, alpha=0.3)
            if i == 0:
                ax.set_title(label + extra, fontsize="small")
        axes[-1, col].set_xlabel("time t (s)")
    fig.suptitle(_title(result_a, "applied thrust: paper vs remedy"))
    return fig


def plot_firings_impulse(rows, title: str = "firings and impulse") -> Figure:
    """Bar chart of the number of firings and the impulse (N s) of each variant.

    Parameters
    ----------
    rows : sequence of dict
        Rows of :class:`spacempc.studies.compare.ComparisonTable` (keys ``variant``, ``firings``,
        ``impulse_Ns``) for one scenario.
    title : str
    """
    fig, axes = _new_figure(2, figsize=(8.0, 5.5))
    names = [r["variant"] for r in rows]
    x = np.arange(len(names))
    from spacempc.sim.metrics import label as metric_label

    for ax, key, label, color in ((axes[0], "firings", metric_label("firings"), "C0"),
                                  (axes[1], "impulse_Ns", metric_label("impulse_Ns"), "C1")):
        vals = [float(r.get(key) or 0.0) for r in rows]
        bars = ax.bar(x, vals, color=color, alpha=0.8)
        ax.bar_label(bars, fmt="%.0f", fontsize="x-small")
        ax.set_ylabel(label)
        ax.grid(True, axis="y", alpha=0.3)
        if rows and vals[0] > 0:
            ax.axhline(vals[0], color="grey", ls="--", lw=0.8)
        positive = [v for v in vals if v > 0]
        if key == "firings" and positive and max(positive) > 20 * min(positive):
            ax.set_yscale("log")  # counts spanning decades (a PWM fires every sample)
            ax.set_ylabel(label + ", log scale")
    axes[-1].set_xticks(x, names, rotation=25, ha="right")
    axes[0].set_title(title)
    return fig
