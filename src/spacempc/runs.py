"""Running scenarios and writing their results: ``spacempc run`` and ``spacempc reproduce``.

Every folder is written through :mod:`spacempc.io` (built next to its destination, swapped in
only once complete).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable, Sequence
from typing import Any

from spacempc.config.loading import load
from spacempc.config.scenario import Scenario
from spacempc.factories import Built, build, check_memory
from spacempc.io import OutputError, atomic_dir, check_output_dir, umask, write_json
from spacempc.progress import progress

__all__ = ["run_scenario", "save_run", "run_to_dir", "reproduce", "PAPER_SCENARIOS", "PLANAR_SCENARIOS",
           "ALL_SCENARIOS"]

#: ``spacempc reproduce``: the paper's two scenarios.
PAPER_SCENARIOS = ("direct", "cooperative")
#: The planar cooperative-manipulation scenarios (issue 12), added by ``reproduce --all``.
PLANAR_SCENARIOS = ("planar_direct", "planar_cooperative", "planar_cooperative_free")
ALL_SCENARIOS = PAPER_SCENARIOS + PLANAR_SCENARIOS

log = logging.getLogger("spacempc")


def _as_scenario(s: Scenario | str | os.PathLike, overrides: Iterable[str] = ()) -> Scenario:
    if isinstance(s, Scenario):
        return s.with_overrides(overrides) if overrides else s
    return load(s, overrides)


def run_scenario(scenario: Scenario | str | os.PathLike, overrides: Iterable[str] = ()):
    """Build and run one closed loop; return the :class:`~spacempc.sim.result.Result`
    (``result.metrics(build_task(s))`` gives the task's figures of merit)."""
    return build(_as_scenario(scenario, overrides)).simulate()


def save_run(result, built: Built, out_dir: str | os.PathLike, *, figures: bool = True,
             animate: bool = False):
    """Write one run atomically into ``out_dir`` -- ``trajectory.csv``, ``metrics.json``,
    ``meta.json``, the resolved ``scenario.toml``, (``figures``) the model's figures and
    ``||F||``, and (``animate``, planar models) ``animation.gif`` -- and return its
    :class:`~spacempc.sim.metrics.Metrics`. A failure leaves ``out_dir`` as it was."""
    out = check_output_dir(out_dir)
    extra = {"scenario.toml": built.scenario.to_toml()}
    if animate:
        if not built.scenario.spec.planar:
            raise ValueError(f"animate: only the planar models have an animation, not "
                             f"model.kind = {built.scenario.model.kind!r}")
        from spacempc.plotting_planar import animate as _animate

        extra["animation.gif"] = lambda p: _animate(result, p)
    try:
        result.save(out, task=built.task, extra_files=extra, figures=figures, overwrite=True)
    except OSError as e:
        raise OutputError(f"--out {out_dir}: cannot write the result: {e.strerror or e}") from None
    try:
        os.chmod(out, 0o777 & ~umask())
    except OSError:  # pragma: no cover
        pass
    log.debug("wrote %s", out)
    return result.metrics(built.task)


def run_to_dir(scenario: Scenario | str | os.PathLike, out_dir: str | os.PathLike,
               overrides: Iterable[str] = (), *, figures: bool = True, animate: bool = False):
    """``spacempc run``: load, run, and write the result atomically into ``out_dir`` (see
    :func:`save_run`; ``animate``: also ``animation.gif``, planar models). Returns the metrics."""
    s = _as_scenario(scenario, overrides)
    if animate and not s.spec.planar:
        from spacempc.config.errors import ScenarioError

        raise ScenarioError(f"--animate: only the planar models have an animation, got model.kind = "
                            f"{s.model.kind!r}", key="model.kind", source=s.source)
    check_output_dir(out_dir)  # fail before minutes of simulation
    check_memory(s)  # and before compiling: a run that cannot fit is refused in one line
    built = build(s)
    log.debug("running %s (%g s simulated)", s.name, s.simulation.duration_s)
    result = built.simulate()
    return save_run(result, built, out_dir, figures=figures, animate=animate)


def reproduce(out_dir: str | os.PathLike, overrides: Iterable[str] = (), *,
              scenarios: Sequence[str] = PAPER_SCENARIOS, figures: bool = True,
              show_progress: bool | None = None, animate: bool = False) -> dict[str, dict[str, Any]]:
    """``spacempc reproduce``: run the paper's scenarios into ``out_dir/<name>/`` (figures 3-6
    for ``direct``, 7-10 for ``cooperative``, plus ``||F||``) and write ``out_dir/summary.json``;
    the whole ``out_dir`` is replaced atomically. ``overrides`` apply to every scenario.
    ``scenarios=ALL_SCENARIOS`` (``spacempc reproduce --all``) adds the planar ones, with
    ``animate`` their ``animation.gif``. Returns ``{name: metrics}`` (plain dicts)."""
    overrides = list(overrides)
    loaded = [load(name, overrides) for name in scenarios]  # validate all before running any
    summary: dict[str, dict[str, Any]] = {}
    with atomic_dir(out_dir) as tmp:
        for s in progress(loaded, desc="reproduce", unit="scenario", enabled=show_progress):
            built = build(s)
            log.debug("running %s", s.name)
            result = built.simulate()
            summary[s.name] = dict(save_run(result, built, tmp / s.name, figures=figures,
                                            animate=animate and s.spec.planar))
        write_json(tmp / "summary.json", summary, sort_keys=True)
    return summary
