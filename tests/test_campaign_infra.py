"""Issue 9: campaigns that survive infrastructure failures, in real subprocesses (no mocks).

A killed pool worker, a lost Dask scheduler and a SIGKILL on the campaign process itself: the
runs the infrastructure lost are not stored, the command exits 3 with one line saying how many
runs remain, and a plain rerun completes the campaign with the rows of an uninterrupted one.
"""

from __future__ import annotations

import json
import re
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import psutil
import pytest

from spacempc.studies import campaign as cp

SPEC = """
[campaign]
name = "infra"
scenario = "direct"
seed = 5
runs = 12
set = ["simulation.duration_s=3.0"]

[criteria]
final_error_m_max = 30.0

[[dispersion]]
key = "faults.mass_scale[0]"
dist = "uniform"
low = 0.9
high = 1.1
"""

RUNS = 12


def _env():
    env = dict(os.environ)
    src = str(Path(cp.__file__).resolve().parents[2])
    env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("MPLBACKEND", "Agg")
    env.pop("SPACEMPC_DEBUG", None)
    return env


def _campaign(spec: Path, out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "spacempc", "campaign", str(spec), "--out", str(out),
                             "--no-progress", "--no-figures", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env())


def _wait_for_rows(out: Path, k: int, proc: subprocess.Popen, timeout_s: float = 120.0) -> int:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        n = len(list((out / "runs").glob("run-*.json"))) if (out / "runs").is_dir() else 0
        if n >= k:
            return n
        if proc.poll() is not None:
            pytest.fail(f"the campaign ended before {k} rows: {proc.communicate()}")
        time.sleep(0.02)
    proc.kill()
    pytest.fail(f"no {k} rows within {timeout_s} s")


def _rows(out: Path) -> pd.DataFrame:
    return pd.read_parquet(out / "runs.parquet").drop(columns=["wall_s"])


def _stored(out: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted((out / "runs").glob("run-*.json"))]


@pytest.fixture(scope="module")
def spec_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("infra")
    p = d / "spec.toml"
    p.write_text(SPEC)
    return p


@pytest.fixture(scope="module")
def reference(spec_file, tmp_path_factory):
    """The uninterrupted campaign (in this process, one worker)."""
    out = tmp_path_factory.mktemp("ref") / "c"
    cp.run_campaign(str(spec_file), out, runs=RUNS, workers=1, progress=False, figures=False)
    return _rows(out)


def _check_stopped(proc, out, timeout_s=120):
    try:
        stdout, stderr = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail("the campaign did not stop after the infrastructure failure")
    assert proc.returncode == 3, (stdout, stderr)
    assert stderr.count("\n") == 1 and "Traceback" not in stderr, stderr
    assert "runs remain" in stderr and "rerun the same command" in stderr, stderr
    stored = _stored(out)
    assert all(r["status"] == "done" for r in stored), [r["error"] for r in stored]
    remain = int(re.search(r"(\d+) of (\d+) runs remain", stderr).group(1))
    assert remain == RUNS - len(stored) and remain > 0
    assert not (out / "summary.json").exists()
    return stderr


def test_a_killed_pool_worker_is_not_a_failed_run(spec_file, reference, tmp_path):
    out = tmp_path / "c"
    proc = _campaign(spec_file, out, "--workers", "2")
    try:
        _wait_for_rows(out, 1, proc)
        server = [c for c in psutil.Process(proc.pid).children() if "forkserver" in " ".join(c.cmdline())]
        workers = server[0].children() if server else []
        assert workers, "no pool worker found"
        os.kill(workers[0].pid, signal.SIGKILL)
        err = _check_stopped(proc, out)
        assert "worker process died" in err
    finally:
        if proc.poll() is None:
            proc.kill()
    again = _campaign(spec_file, out, "--workers", "2")
    stdout, stderr = again.communicate(timeout=300)
    assert again.returncode == 0, stderr
    assert f"{RUNS}/{RUNS} runs succeeded" in stdout
    pd.testing.assert_frame_equal(_rows(out), reference)


def _start_cluster(tmp: Path):
    sched_file = tmp / "scheduler.json"
    cmd = [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0",
           "--no-dashboard", "--scheduler-file", str(sched_file)]
    sched = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=_env())
    deadline = time.monotonic() + 60
    while not sched_file.is_file() and time.monotonic() < deadline:
        time.sleep(0.1)
    address = json.loads(sched_file.read_text())["address"]
    worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1",
                               "--nworkers", "1", "--no-dashboard"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=_env())
    import distributed

    with distributed.Client(address, timeout=60, set_as_default=False) as c:
        c.wait_for_workers(1, timeout=60)
    return sched, worker, address


def _stop(*procs):
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.wait(timeout=30)


def test_a_lost_dask_scheduler_is_one_line_and_resumable(spec_file, reference, tmp_path):
    (tmp_path / "c1").mkdir()
    sched, worker, address = _start_cluster(tmp_path / "c1")
    out = tmp_path / "c"
    proc = _campaign(spec_file, out, "--scheduler", address)
    try:
        _wait_for_rows(out, 2, proc)
        sched.kill()
        err = _check_stopped(proc, out)
        assert "Dask scheduler was lost" in err
    finally:
        _stop(proc, sched, worker)
    (tmp_path / "c2").mkdir()
    sched, worker, address = _start_cluster(tmp_path / "c2")
    try:
        again = _campaign(spec_file, out, "--scheduler", address)
        stdout, stderr = again.communicate(timeout=300)
    finally:
        _stop(sched, worker)
    assert again.returncode == 0, stderr
    assert f"{RUNS}/{RUNS} runs succeeded" in stdout
    pd.testing.assert_frame_equal(_rows(out), reference)


def test_sigkill_on_the_campaign_leaves_no_worker_behind(spec_file, tmp_path):
    out = tmp_path / "c"
    proc = _campaign(spec_file, out, "--workers", "2")
    try:
        _wait_for_rows(out, 1, proc)
        family = psutil.Process(proc.pid).children(recursive=True)
        assert len(family) >= 3, family  # forkserver, two workers (and the resource tracker)
        proc.kill()
        proc.wait(timeout=30)
        gone, alive = psutil.wait_procs(family, timeout=15)
        assert not alive, [p.pid for p in alive]
    finally:
        if proc.poll() is None:
            proc.kill()
