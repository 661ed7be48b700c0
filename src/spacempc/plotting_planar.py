"""Figures and animation of the planar multibody scenarios (issue 12).

Figures (names registered in :data:`spacempc.plotting` beside the paper's):

``planar_path``
    The x-y path of the passive body's centre and of each servicer, with the outlines of every
    body (arms included) drawn every few seconds.
``planar_angles``
    Attitudes (passive body, servicer bases) and, for the arms, joint angles against time (deg).
``planar_firings``
    Thruster firing raster (one row per thruster, a bar where it is on) and the continuous
    torques (joint motors, wheels) below.
``planar_commands``
    The MPC commands of every input, thrusters (N) and torques (N m) in separate panels.

:func:`animate` writes a GIF (matplotlib's Pillow writer) of the bodies moving.

The outlines come from :func:`spacempc.models.planar.outlines` (numeric forward kinematics of
the scenario's ``[model]`` values, saved in ``meta["model_values"]``); nothing here computes
dynamics.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = ["plot_path", "plot_angles", "plot_firings", "plot_commands", "animate", "FIGURES"]

FIGURES = ("planar_path", "planar_angles", "planar_firings", "planar_commands")


def _kind(result) -> str:
    kind = result.meta.get("model")
    if kind not in ("planar_direct", "planar_cooperative"):
        raise ValueError(f"result: expected a planar model's result (meta['model'] planar_direct or "
                         f"planar_cooperative), got {kind!r}")
    return kind


def _outlines(result, x):
    from spacempc.models.planar import outlines

    return outlines(_kind(result), x, result.meta.get("model_values") or {})


def _title(result, what: str) -> str:
    name = result.meta.get("scenario")
    return f"{name}: {what}" if name else what


def _fig(nrows=1, figsize=(7.0, 4.0), sharex=True):
    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, 1, sharex=sharex, squeeze=False)[:, 0]
    return fig, axes


_COLOURS = {"body": "C0", "s1": "C1", "s2": "C2"}


def _colour(name: str) -> str:
    return _COLOURS.get(name.split("_")[0], "C3")


def _draw(ax, shapes: dict, k: int, alpha: float, lw: float = 1.0):
    artists = []
    for name, poly in shapes.items():
        (ln,) = ax.plot(poly[k, :, 0], poly[k, :, 1], color=_colour(name), alpha=alpha,
                        lw=lw * (2.0 if "_l" in name else 1.0))
        artists.append(ln)
    return artists


def plot_path(result, every_s: float | None = None) -> Figure:
    """The x-y path with the bodies' outlines every ``every_s`` seconds (default: ~8 poses)."""
    tt, xx = result.x_with_final()
    fig, (ax,) = _fig(figsize=(7.5, 5.5))
    shapes = _outlines(result, xx)
    span = float(tt[-1] - tt[0]) if tt.size else 0.0
    every = every_s if every_s else max(span / 8.0, result.dt)
    picks = sorted(set(np.searchsorted(tt, np.arange(tt[0], tt[-1] + 1e-9, every)).tolist() + [tt.size - 1]))
    for j, k in enumerate(picks):
        _draw(ax, shapes, k, alpha=0.25 + 0.75 * (j + 1) / len(picks))
    ax.plot(xx[:, 0], xx[:, 1], color="C0", lw=1.2, label="passive body centre")
    for name in ("s1", "s2"):
        c = shapes[name].mean(axis=1)
        ax.plot(c[:, 0], c[:, 1], color=_colour(name), lw=0.8, ls="--", label=f"servicer {name[1]} centre")
    xt = result.meta.get("x_target")
    if xt is not None and xt[0] is not None:
        ax.plot([xt[0]], [xt[1]], "k+", ms=12, label="target")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(_title(result, f"path, outlines every {every:.3g} s"))
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    return fig


def _deg_label(name: str) -> str:
    """``body_theta_rad`` -> ``body_theta (deg)``: the legend of a curve drawn in degrees."""
    return (name[: -len("_rad")] if name.endswith("_rad") else name) + " (deg)"


def plot_angles(result) -> Figure:
    """Attitudes and joint angles (deg) against time; the dashed line is the body's target."""
    tt, xx = result.x_with_final()
    names = result.state_names
    att = [i for i, n in enumerate(names) if n.endswith("_theta_rad")]
    joints = [i for i, n in enumerate(names) if n.endswith("_rad") and "_q" in n]
    fig, axes = _fig(2 if joints else 1, figsize=(7.0, 6.0 if joints else 3.5))
    for i in att:  # plotted in deg: the legend names the coordinate, not the column's rad
        axes[0].plot(tt, np.degrees(xx[:, i]), label=_deg_label(names[i]))
    xt = result.meta.get("x_target")
    if xt is not None and xt[2] is not None:
        axes[0].axhline(np.degrees(xt[2]), color="C0", ls="--", lw=0.8)
    axes[0].set_ylabel("attitude (deg)")
    axes[0].set_title(_title(result, "attitudes" + (" and joint angles" if joints else "")))
    for i in joints:
        axes[-1].plot(tt, np.degrees(xx[:, i]), label=_deg_label(names[i]))
    if joints:
        axes[-1].set_ylabel("joint angle from the elbow pose (deg)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize="small")
    axes[-1].set_xlabel("time t (s)")
    return fig


def _thrusters(result):
    return [i for i, n in enumerate(result.input_names) if n.startswith("thr")]


def plot_firings(result) -> Figure:
    """Thruster firing raster (a bar where a thruster is on) and the applied torques."""
    thr = _thrusters(result)
    torques = [i for i in range(result.nu) if i not in thr]
    fig, axes = _fig(2 if torques else 1, figsize=(7.0, 6.0 if torques else 3.5))
    tp = result.t_profile
    h = result.dt / result.substeps
    for row, i in enumerate(thr):
        on = np.abs(result.u_profile[:, i]) > 1e-9
        d = np.diff(np.concatenate(([0], on.astype(np.int8), [0])))
        starts, stops = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
        bars = [(tp[a], (b - a) * h) for a, b in zip(starts, stops)]
        axes[0].broken_barh(bars, (row - 0.4, 0.8), color=f"C{row % 10}")
    axes[0].set_yticks(range(len(thr)), [result.input_names[i] for i in thr])
    axes[0].set_ylim(-0.6, len(thr) - 0.4)
    axes[0].set_title(_title(result, "thruster firings" + (" and torques" if torques else "")))
    for i in torques:
        axes[-1].step(tp, result.u_profile[:, i], where="post", lw=0.8, label=result.input_names[i])
    if torques:
        axes[-1].set_ylabel("applied torque (N m)")
        axes[-1].legend(loc="best", fontsize="small", ncol=2)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time t (s)")
    return fig


def plot_commands(result) -> Figure:
    """The MPC's continuous commands: thrusters (N) and torques (N m)."""
    thr = _thrusters(result)
    torques = [i for i in range(result.nu) if i not in thr]
    fig, axes = _fig(2 if torques else 1, figsize=(7.0, 6.0 if torques else 3.5))
    for i in thr:
        axes[0].step(result.t, result.u_mpc[:, i], where="post", lw=0.8, label=result.input_names[i])
    db = result.meta.get("deadband_N")
    if db is not None:
        axes[0].axhline(float(np.max(np.abs(db))), color="grey", ls=":", lw=0.8)
    axes[0].set_ylabel("thrust command (N)")
    axes[0].set_title(_title(result, "MPC commands"))
    for i in torques:
        axes[-1].step(result.t, result.u_mpc[:, i], where="post", lw=0.8, label=result.input_names[i])
    if torques:
        axes[-1].set_ylabel("torque command (N m)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize="x-small", ncol=4)
    axes[-1].set_xlabel("time t (s)")
    return fig


def animate(result, path, *, fps: int = 10, speedup: float | None = None, dpi: int = 80) -> Path:
    """Write a GIF of the bodies moving (``speedup`` x real time at ``fps`` frames per second;
    default: at least 5 x, and a GIF of at most about 15 s), with the path so far; returns the
    path.

    The axes, grid, labels and target are drawn once; each frame restores that background and
    draws only what moves (the outlines, the path so far, the title's time): a full redraw of
    every frame spent nearly all its time on the unchanged ticks and labels.

    Raises
    ------
    ValueError
        For a non-planar result or non-positive ``fps`` / ``speedup``.
    """
    from PIL import Image

    tt, xx = result.x_with_final()
    if speedup is None:
        speedup = max(5.0, float(tt[-1] - tt[0]) / 15.0) if tt.size else 5.0
    if not (int(fps) > 0 and float(speedup) > 0):
        raise ValueError(f"fps, speedup: expected values > 0, got {fps!r}, {speedup!r}")
    shapes = _outlines(result, xx)
    step = max(1, int(round(float(speedup) / int(fps) / result.dt)))
    frames = list(range(0, tt.size, step))
    if frames[-1] != tt.size - 1:
        frames.append(tt.size - 1)
    allpts = np.concatenate([p.reshape(-1, 2) for p in shapes.values()])
    lo, hi = allpts.min(axis=0) - 1.0, allpts.max(axis=0) + 1.0
    fig = Figure(figsize=(6.4, 6.4 * (hi[1] - lo[1]) / max(hi[0] - lo[0], 1e-9) + 0.6), dpi=dpi,
                 layout="constrained")
    canvas = FigureCanvasAgg(fig)
    ax = fig.subplots()
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    xt = result.meta.get("x_target")
    if xt is not None and xt[0] is not None:
        ax.plot([xt[0]], [xt[1]], "k+", ms=12)
    title = ax.set_title(_title(result, f"t = {tt[frames[-1]]:6.1f} s"))
    canvas.draw()  # the layout, with room for the title, once
    fig.set_layout_engine("none")  # then kept: every frame has the same axes
    where = title.get_position()
    title.set_visible(False)
    canvas.draw()  # the background (a hidden title is moved off the axes by the draw: put back)
    background = canvas.copy_from_bbox(fig.bbox)
    title.set_visible(True)
    title.set_position(where)
    size = canvas.get_width_height()
    images = []
    for k in frames:
        canvas.restore_region(background)
        moving = _draw(ax, shapes, k, alpha=1.0, lw=1.5)
        moving += ax.plot(xx[: k + 1, 0], xx[: k + 1, 1], color="C0", lw=0.8)
        title.set_text(_title(result, f"t = {tt[k]:6.1f} s"))
        for a in [*moving, title]:
            ax.draw_artist(a)
        images.append(Image.frombuffer("RGBA", size, bytes(canvas.buffer_rgba()), "raw", "RGBA", 0, 1))
        for a in moving:
            a.remove()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    images[0].save(out, format="GIF", save_all=True, append_images=images[1:], duration=int(1000 / int(fps)),
                   loop=0)
    return out
