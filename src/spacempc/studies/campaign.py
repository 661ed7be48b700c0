"""Monte Carlo campaigns: many closed loops with dispersed parameters and faults, in parallel.

A campaign spec (TOML) names a scenario, the overrides every run shares, the dispersed keys and
their distributions, and the criteria a run must meet to count as a success::

    [campaign]
    name = "direct"
    scenario = "direct"                  # built-in name, or a path relative to this file
    seed = 2017                          # one seed makes the whole campaign reproducible
    runs = 200                           # default for --runs
    set = ["faults.noise_std=[0.01, 0.0]"]   # --set overrides applied to every run

    [criteria]                           # a run succeeds when every stated criterion holds
    final_error_m_max = 0.5
    settling_time_s_max = 30.0
    require_clean = true

    [[dispersion]]
    key = "faults.mass_scale"            # any scenario key; "key[i]" disperses one element
    dist = "uniform"                     # uniform (low, high) | normal (mean, std[, low, high])
    low = 0.9                            # | choice (values)
    high = 1.1

Reproducibility: run ``i`` draws its values from ``numpy.random.default_rng(SeedSequence(seed,
spawn_key=(i, 0)))`` and gets the measurement-noise seed ``faults.noise_seed`` from
``SeedSequence(seed, spawn_key=(i, 1))``, so run ``i`` is the same whatever the order, the number
of workers or the scheduler. Every row keeps the run's ``overrides`` (the ``--set`` list that
reproduces it with ``spacempc run``).

Output folder (``--out DIR``)
----------------------------
``campaign.json``
    The manifest (name, seed, hash of everything that determines the runs).
``spec.toml``
    A copy of the spec.
``runs/run-NNNNNN.json``
    One committed row per finished run (written atomically as soon as the run ends): the
    campaign resumes from these, skipping run ids already done; a run that raised is recorded
    with ``status = "error"`` and its message (``--retry-failed`` runs those again).
``runs.parquet``
    All rows, merged at the end (one row of metrics per run).
``summary.json``
    Success rate against the criteria, percentiles, worst cases with their seeds and overrides.
``hist_<metric>.png``
    Histograms of final error, impulse, firings and settling time.

Every file is written to a temporary name and renamed into place, so an interrupted campaign
never leaves a half-written file.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from spacempc import config
from spacempc.config.render import toml_literal
from spacempc.factories import build
from spacempc.io import OutputError, atomic_write, write_json
from spacempc.progress import progress as progress_bar
from spacempc.studies.campaign_report import METRIC_COLUMNS, flat_draws, frame, plot_campaign, summarize
from spacempc.studies.campaign_spec import (DISTRIBUTIONS, CampaignError, CampaignSpec, Criteria,
                                            Dispersion, _err, list_builtin, load_spec, loads_spec,
                                            scenario_with)

__all__ = ["CampaignError", "InfrastructureError", "check_scheduler_address", "CampaignSpec", "Dispersion", "Criteria", "load_spec", "loads_spec",
           "list_builtin", "run_campaign", "run_one", "finalize", "summarize", "plot_campaign",
           "METRIC_COLUMNS", "DISTRIBUTIONS", "scenario_with"]

log = logging.getLogger("spacempc")

# ----------------------------------------------------------------------------------------------
# One run (executed in a worker)
# ----------------------------------------------------------------------------------------------


def run_one(base: Mapping, overrides: Mapping[str, Any] | Sequence[str], run_id: int, seed: int,
            source: str | None = None) -> dict:
    """Run one closed loop of a campaign and return its row (never raises for a failed run).

    Parameters
    ----------
    base : mapping
        Resolved scenario dict (:attr:`CampaignSpec.base`).
    overrides : mapping or sequence of str
        The run's typed values (:meth:`CampaignSpec.run_values`), or its ``--set`` list
        (:meth:`CampaignSpec.run_overrides`).
    run_id, seed : int
        Stored in the row.

    Returns
    -------
    dict
        ``run_id, seed, status ("done" | "error"), error, wall_s, overrides`` (JSON text of the
        ``--set`` list that reproduces the run) and the :data:`METRIC_COLUMNS`.
    """
    tic = time.perf_counter()
    typed = isinstance(overrides, Mapping)
    strings = ([f"{k}={toml_literal(v)}" for k, v in overrides.items()] if typed else list(overrides))
    row: dict[str, Any] = {"run_id": int(run_id), "seed": int(seed), "status": "done", "error": "",
                           "overrides": json.dumps(strings)}
    try:
        s = (scenario_with(base, overrides, source) if typed
             else config.from_dict(base, strings, source=source))
        built = build(s)
        result = built.simulate()
        m = result.metrics(built.task)
        for k in METRIC_COLUMNS:
            row[k] = getattr(m, k)
    except Exception as e:  # a crashing run is recorded, it does not stop the campaign
        row.update({k: None for k in METRIC_COLUMNS})
        row["status"] = "error"
        row["error"] = " ".join(f"{type(e).__name__}: {e}".split())[:2000]
    row["wall_s"] = time.perf_counter() - tic
    return row


def _strings(values: Mapping[str, Any]) -> list[str]:
    return [f"{k}={toml_literal(v)}" for k, v in values.items()]


def _run_task(payload: tuple) -> dict:
    base, overrides, run_id, seed, source = payload
    return run_one(base, overrides, run_id, seed, source)


# ----------------------------------------------------------------------------------------------
# The campaign folder
# ----------------------------------------------------------------------------------------------


def _run_file(runs_dir: Path, run_id: int) -> Path:
    return runs_dir / f"run-{run_id:06d}.json"


def _prepare_out(out: Path, spec: CampaignSpec) -> Path:
    """Create or reopen the campaign folder; refuse a foreign or different campaign's folder."""
    out = Path(out).expanduser().absolute()
    manifest = out / "campaign.json"
    want = {"name": spec.name, "scenario": spec.scenario_ref, "seed": spec.seed,
            "fingerprint": spec.fingerprint(), "format": 1}
    try:
        if out.exists():
            if not out.is_dir():
                raise OutputError(f"--out {out}: exists and is not a directory")
            if manifest.is_file():
                try:
                    have = json.loads(manifest.read_text(encoding="utf-8"))
                except (ValueError, OSError) as e:
                    raise OutputError(f"--out {out}: unreadable campaign.json ({e}); choose a new folder") from None
                if have.get("fingerprint") != want["fingerprint"]:
                    raise OutputError(
                        f"--out {out}: holds a different campaign (name {have.get('name')!r}, seed "
                        f"{have.get('seed')}, fingerprint {have.get('fingerprint')} != {want['fingerprint']}); "
                        "resume only with the same spec and seed, or choose a new folder")
            elif any(out.iterdir()):
                raise OutputError(f"--out {out}: is a non-empty directory that is not a spacempc campaign; "
                                  "refusing to write there (choose a new or empty directory)")
        (out / "runs").mkdir(parents=True, exist_ok=True)
        # the same runs, but the criteria (or the default --runs) may have changed: the folder
        # describes the spec it was last run with
        want["criteria"] = spec.criteria.describe()
        text = json.dumps(want, indent=2) + "\n"
        if not manifest.is_file() or manifest.read_text(encoding="utf-8") != text:
            atomic_write(manifest, text)
        spec_file = out / "spec.toml"
        if not spec_file.is_file() or spec_file.read_text(encoding="utf-8") != (spec.text or ""):
            atomic_write(spec_file, spec.text or "")
        probe = tempfile.mkstemp(prefix=".probe-", dir=out / "runs")
        os.close(probe[0])
        os.unlink(probe[1])
    except OutputError:
        raise
    except PermissionError:
        raise OutputError(f"--out {out}: not writable") from None
    except OSError as e:
        raise OutputError(f"--out {out}: cannot write: {e.strerror or e}") from None
    return out


def _read_rows(runs_dir: Path) -> dict[int, dict]:
    rows = {}
    for p in sorted(runs_dir.glob("run-*.json")):
        try:
            row = json.loads(p.read_text(encoding="utf-8"))
            rows[int(row["run_id"])] = row
        except (ValueError, KeyError, OSError):
            continue  # never committed completely (cannot happen with atomic writes): redo it
    return rows


def _infrastructure_row(row: Mapping) -> bool:
    """A row that an earlier version stored for a dead worker or a lost scheduler: not a run's
    result, so a plain rerun does it again."""
    err = str(row.get("error") or "")
    return row.get("status") == "error" and err.startswith(("worker process died", "dask task failed"))


def _commit(runs_dir: Path, row: dict) -> None:
    write_json(_run_file(runs_dir, row["run_id"]), row, indent=None, sort_keys=True)


# ----------------------------------------------------------------------------------------------
# Execution back-ends
# ----------------------------------------------------------------------------------------------
#
# A run never raises (run_one records its own failure), so an exception out of a future is the
# infrastructure's: a killed worker, a lost scheduler. Such runs are not stored; the back-ends
# return how many were lost and why, and run_campaign raises InfrastructureError (a plain rerun
# does them).


class InfrastructureError(RuntimeError):
    """The workers or the scheduler failed (not a run): the runs lost are not recorded, and a
    plain rerun of the same campaign into the same folder does them. ``str(err)`` is one line."""


def _execute_serial(payloads, on_row):
    for p in payloads:
        on_row(_run_task(p))
    return 0, ""


def _watch_parent(pid: int, period_s: float = 0.5) -> None:
    """Pool-worker initializer: exit as soon as the campaign process ``pid`` is gone (a SIGKILL
    on it must not leave the workers behind, blocked on their queue forever)."""
    import threading

    def watch():
        while True:
            time.sleep(period_s)
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                os._exit(1)
            except PermissionError:  # pragma: no cover - the pid was reused by another user
                os._exit(1)

    threading.Thread(target=watch, name="spacempc-parent-watch", daemon=True).start()


def _execute_processes(payloads, on_row, workers: int):
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    # forkserver: workers fork from a clean server process (no inherited threads, Dask clients or
    # numba state of this process) and, unlike spawn, work when __main__ is not a file (stdin, REPL)
    # (a __main__ read from stdin cannot be re-imported by either: fall back to fork there)
    main_file = getattr(sys.modules.get("__main__"), "__file__", None)
    if main_file is not None and not os.path.isfile(main_file):
        ctx = multiprocessing.get_context("fork")
    else:
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["spacempc.studies.campaign"])
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_watch_parent,
                               initargs=(os.getpid(),))
    got_one, lost = False, 0
    try:
        futures = {pool.submit(_run_task, p): p for p in payloads}
        for fut in as_completed(futures):
            try:
                row = fut.result()
                got_one = True
            except BrokenProcessPool:  # a worker died (killed, out of memory, segfault)
                lost += 1
                continue
            finally:
                del futures[fut]
            on_row(row)
    except BaseException:
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)
    if lost and not got_one:
        return lost, ("the worker processes died before finishing any run (killed or out of memory? "
                      "running from a script? put the call under `if __name__ == \"__main__\":`; "
                      "or use workers=1)")
    return lost, "a worker process died (killed, out of memory or crashed)"


#: Scheduler addresses accepted by --scheduler: [protocol://]host:port.
_ADDRESS_RE = __import__("re").compile(
    r"(?:(tcp|tls|ucx|ws|wss|inproc)://)?(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9](?:[A-Za-z0-9.\-]*[A-Za-z0-9])?)"
    r":([0-9]{1,5})")

#: Seconds to wait for the Dask scheduler before giving up.
CONNECT_TIMEOUT_S = 10.0


def check_scheduler_address(address: str) -> str:
    """``address`` if it reads ``[tcp|tls|ucx|ws|wss]://host:port`` (or ``host:port``), else a
    one-line :class:`CampaignError` naming ``--scheduler`` (before anything connects)."""
    if not isinstance(address, str):
        raise _err(f"expected an address like tcp://127.0.0.1:8786, got {address!r}", key="--scheduler")
    m = _ADDRESS_RE.fullmatch(address.strip())
    if not m or not 0 < int(m.group(3)) < 65536:
        raise _err(f"expected an address like tcp://127.0.0.1:8786 (protocol tcp, tls, ucx, ws or wss; "
                   f"a host; a port 1..65535), got {address!r}", key="--scheduler")
    return address.strip()


@contextlib.contextmanager
def _quiet_distributed():
    """distributed logs a traceback for each lost connection (on its own loggers, some with their
    own levels); the campaign says it in one line."""
    prefixes = ("distributed", "tornado", "asyncio")
    loggers = [logging.getLogger(n) for n in prefixes]
    loggers += [logging.getLogger(n) for n in list(logging.root.manager.loggerDict)
                if n.startswith(tuple(p + "." for p in prefixes))]
    levels = [(lg, lg.level) for lg in loggers]
    try:
        for lg, _ in levels:
            lg.setLevel(logging.CRITICAL + 1)
        yield
    finally:
        for lg, lv in levels:
            lg.setLevel(lv)


def _connect(scheduler):
    """A distributed Client for ``scheduler`` (an address, checked, or a Client), and whether we own it."""
    try:
        from distributed import Client
    except ImportError:  # pragma: no cover - an optional dependency
        raise _err("running on a Dask scheduler needs dask[distributed]: pip install 'spacempc[dask]'",
                   key="--scheduler") from None
    if isinstance(scheduler, Client):
        return scheduler, False
    address = check_scheduler_address(scheduler)
    try:
        with _quiet_distributed():
            client = Client(address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as e:
        raise _err(f"cannot connect to the Dask scheduler {address!r} within {CONNECT_TIMEOUT_S:g} s: "
                   f"{' '.join(str(e).split())[:300]}", key="--scheduler") from None
    return client, True


def _execute_dask(payloads, on_row, client):
    from distributed import as_completed

    stamp = f"{os.getpid()}-{time.time_ns()}"
    pending = {}
    lost, why = 0, ""
    with _quiet_distributed():
        try:
            for p in payloads:
                fut = client.submit(_run_task, p, pure=False, key=f"spacempc-run-{p[2]}-{stamp}")
                pending[fut.key] = fut
            # results as they complete; each future is released at once, so a lost worker never
            # makes the scheduler recompute a run that is already committed here
            for fut in as_completed(list(pending.values()), loop=client.loop):
                try:
                    row = fut.result()
                except Exception as e:  # the task was lost: worker killed too often, scheduler gone
                    lost += 1
                    why = why or _dask_reason(e)
                    continue
                finally:
                    pending.pop(fut.key, None)
                    with contextlib.suppress(Exception):
                        fut.release()
                    del fut
                on_row(row)
        except BaseException:
            with contextlib.suppress(Exception):
                client.cancel(list(pending.values()))
            raise
    return lost, why


def _dask_reason(e: BaseException) -> str:
    text = " ".join(f"{type(e).__name__} {e}".split())
    if "scheduler-connection-lost" in text or "CommClosed" in text or "connection" in text.lower():
        return "the connection to the Dask scheduler was lost"
    if "KilledWorker" in text:
        return "Dask workers died while running a task (KilledWorker)"
    return f"a Dask task was lost ({text[:200]})"


# ----------------------------------------------------------------------------------------------
# The campaign
# ----------------------------------------------------------------------------------------------


def run_campaign(spec: CampaignSpec | str | os.PathLike, out_dir: str | os.PathLike, *,
                 runs: int | None = None, workers: int | None = None, scheduler=None,
                 progress: bool = True, figures: bool = True, retry_failed: bool = False,
                 on_row: Callable[[dict], None] | None = None) -> dict:
    """Run (or resume) a Monte Carlo campaign into ``out_dir``; return the summary.

    Parameters
    ----------
    spec : CampaignSpec, str or os.PathLike
        A spec, a built-in campaign name or a spec file.
    out_dir : str or os.PathLike
        Campaign folder (see the module docstring). Runs already committed there are skipped.
    runs : int, optional
        Number of runs (run ids ``0 .. runs-1``); default ``spec.runs``.
    workers : int, optional
        Local worker processes; default ``os.cpu_count()``. 1 runs in this process.
    scheduler : str or distributed.Client, optional
        Address of a Dask distributed scheduler (``"tcp://host:8786"``) or a Client: the runs go
        there instead of local processes.
    progress : bool, default True
        Show a tqdm progress bar on stderr.
    figures : bool, default True
        Write the histograms.
    retry_failed : bool, default False
        Run again the runs recorded with ``status = "error"``.
    on_row : callable, optional
        Called with each row right after it is committed (a hook for progress or tests; an
        exception it raises, KeyboardInterrupt included, stops the campaign, which can be resumed).

    Returns
    -------
    dict
        The summary (also in ``summary.json``).
    """
    if not isinstance(spec, CampaignSpec):
        spec = load_spec(spec)
    n = spec.runs if runs is None else runs
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= n <= 10**7:
        raise _err(f"expected an integer number of runs in 1..10000000, got {n!r}", key="--runs")
    n = int(n)
    if workers is None:
        workers = max(1, os.cpu_count() or 1)
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise _err(f"expected an integer number of worker processes >= 1, got {workers!r}", key="--workers")
    if scheduler is None:
        return _run(spec, out_dir, n, workers, None, progress, figures, retry_failed, on_row)
    client, own = _connect(scheduler)  # before --out is created
    with _quiet_distributed():
        try:
            return _run(spec, out_dir, n, workers, client, progress, figures, retry_failed, on_row)
        finally:
            if own:
                with contextlib.suppress(Exception):
                    client.close(timeout=2)


def _run(spec, out_dir, n, workers, client, progress, figures, retry_failed, on_row) -> dict:
    out = _prepare_out(Path(out_dir), spec)
    runs_dir = out / "runs"
    done = _read_rows(runs_dir)
    skip = {i for i, r in done.items()
            if i < n and (r.get("status") == "done" or not (retry_failed or _infrastructure_row(r)))}
    todo = [i for i in range(n) if i not in skip]
    payloads = [(spec.base, spec.run_values(i), i, spec.run_seed(i), spec.scenario_ref) for i in todo]
    log.debug("campaign %s: %d runs to do, %d already done", spec.name, len(todo), n - len(todo))

    tic = time.perf_counter()
    bar = progress_bar(desc=spec.name, total=n, unit="run", enabled=None if progress else False)
    bar.update(n - len(todo))
    committed = [0]

    def commit(row):
        _commit(runs_dir, row)
        committed[0] += 1
        bar.update(1)
        if on_row is not None:
            on_row(row)

    lost, why = 0, ""
    try:
        if todo:
            if client is not None:
                lost, why = _execute_dask(payloads, commit, client)
            elif workers == 1 or len(todo) == 1:
                lost, why = _execute_serial(payloads, commit)
            else:
                lost, why = _execute_processes(payloads, commit, min(workers, len(todo)))
    except OSError as e:  # a full disk, a folder gone: the rows committed so far stay valid
        if isinstance(e, OutputError):
            raise
        remaining = len(todo) - committed[0]
        raise OutputError(f"--out {out}: cannot write: {e.strerror or e}; {remaining} of {n} runs remain "
                          "(the rows written are kept): free space, then rerun the same command") from None
    finally:
        bar.close()
    if lost:
        remaining = len(todo) - committed[0]
        raise InfrastructureError(
            f"campaign {spec.name!r} stopped: {why}; {remaining} of {n} runs remain (not recorded; "
            f"{n - remaining} are in {out}): rerun the same command to finish them")
    wall = time.perf_counter() - tic
    return finalize(spec, out, n, figures=figures, wall_s=wall, executed=len(todo))


def finalize(spec: CampaignSpec, out_dir: str | os.PathLike, runs: int, *, figures: bool = True,
             wall_s: float | None = None, executed: int | None = None) -> dict:
    """Merge the committed rows of ``out_dir`` into ``runs.parquet``, write ``summary.json`` and
    the histograms; return the summary. Only run ids ``< runs`` are merged."""
    out = Path(out_dir)
    rows = [r for i, r in sorted(_read_rows(out / "runs").items()) if i < runs]
    for r in rows:
        ok, why = spec.criteria.check(r)
        r["success"] = ok
        r["reasons"] = "; ".join(why)
        r.update(flat_draws(spec.run_values(int(r["run_id"]))))
    df = frame(rows)
    atomic_write(out / "runs.parquet", lambda p: df.to_parquet(p, index=False))
    summary = summarize(df, spec, runs)
    if wall_s is not None:
        summary["wall_s"] = wall_s
        summary["executed_now"] = executed
    write_json(out / "summary.json", summary)
    if figures and len(df):
        plot_campaign(df, out)
    return summary
