"""Monte Carlo campaigns: reproducible draws, resume after interruption, crashes, Dask = local."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from spacempc.studies import campaign as cp
from spacempc import cli
from spacempc.scenario import OutputError

TINY = """
[campaign]
name = "tiny"
scenario = "direct"
seed = 11
runs = 6
set = ["simulation.duration_s=0.2", "faults.noise_std=[0.01, 0.0]"]

[criteria]
final_error_m_max = 30.0
require_clean = false

[[dispersion]]
key = "faults.mass_scale[0]"
dist = "uniform"
low = 0.9
high = 1.1

[[dispersion]]
key = "faults.thrust_scale"
dist = "choice"
values = [[0.9, 1.0], [1.0, 0.9]]

[[dispersion]]
key = "actuator.deadband_N"
dist = "normal"
mean = 5.0
std = 1.0
low = 0.0
high = 10.0
"""


@pytest.fixture
def tiny():
    return cp.loads_spec(TINY, source="tiny.toml")


def _rows(path):
    df = pd.read_parquet(path / "runs.parquet")
    return df.drop(columns=["wall_s"])


# ----------------------------------------------------------------------------------------------
# Spec and draws
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["direct", "cooperative"])
def test_shipped_campaigns_load_and_build(name):
    assert name in cp.list_builtin()
    spec = cp.load_spec(name)
    assert spec.runs == 200 and spec.dispersions
    from spacempc import scenario as sc

    b = sc.build(sc.from_dict(spec.base, spec.run_overrides(0)))
    assert b.scenario.faults.active


def test_draws_are_reproducible_and_order_independent(tiny):
    again = cp.loads_spec(TINY)
    forward = [tiny.run_overrides(i) for i in range(6)]
    backward = [again.run_overrides(i) for i in reversed(range(6))][::-1]
    assert forward == backward
    assert len({json.dumps(o) for o in forward}) == 6  # runs differ
    other = cp.loads_spec(TINY.replace("seed = 11", "seed = 12"))
    assert other.run_overrides(0) != tiny.run_overrides(0)
    d = tiny.draws(3)
    assert 0.9 <= d["faults.mass_scale"][0] <= 1.1
    assert d["faults.thrust_scale"] in ([0.9, 1.0], [1.0, 0.9])
    assert 0.0 <= d["actuator.deadband_N"] <= 10.0
    assert tiny.run_seed(3) != tiny.run_seed(4)


def test_vector_key_gets_independent_draws():
    spec = cp.load_spec("cooperative")
    ms = spec.draws(0)["faults.mass_scale"]
    assert len(ms) == 3 and len(set(ms)) == 3 and all(0.9 <= m <= 1.1 for m in ms)


# ----------------------------------------------------------------------------------------------
# Running
# ----------------------------------------------------------------------------------------------


def test_tiny_campaign_writes_rows_summary_and_figures(tiny, tmp_path):
    out = tmp_path / "c"
    s = cp.run_campaign(tiny, out, workers=1, progress=False)
    df = pd.read_parquet(out / "runs.parquet")
    assert list(df["run_id"]) == list(range(6)) and (df["status"] == "done").all()
    assert {"final_error_m", "impulse_Ns", "firings", "settling_time_s", "success", "seed", "overrides",
            "set:faults.mass_scale[0]", "set:actuator.deadband_N"} <= set(df.columns)
    assert s["runs"] == 6 and s["n_success"] == 6 and s["success_rate"] == 1.0
    assert s["criteria"]["final_error_m_max"] == 30.0
    assert {"p5", "p50", "p95", "max"} <= set(s["percentiles"]["final_error_m"])
    w = s["worst"][0]
    assert w["seed"] == tiny.run_seed(w["run_id"]) and w["reproduce"].startswith("spacempc run direct")
    assert json.loads((out / "summary.json").read_text())["runs"] == 6
    for m in ("final_error_m", "impulse_Ns", "firings"):
        assert (out / f"hist_{m}.png").stat().st_size > 0
    assert not list(out.glob(".*tmp"))  # no temporary leftovers


def test_a_rows_overrides_reproduce_the_run(tiny, tmp_path):
    from spacempc import scenario as sc

    cp.run_campaign(tiny, tmp_path / "c", runs=2, workers=1, progress=False, figures=False)
    row = pd.read_parquet(tmp_path / "c" / "runs.parquet").iloc[1]
    b = sc.build(sc.load("direct", list(tiny.overrides) + json.loads(row["overrides"])))
    m = b.simulate().metrics(b.task)
    assert m["final_error_m"] == row["final_error_m"] and m["firings"] == row["firings"]


def test_interrupted_campaign_resumes_each_run_once(tiny, tmp_path, monkeypatch):
    executed = []
    real = cp.run_one

    def counting(base, overrides, run_id, seed, source=None):
        executed.append(run_id)
        return real(base, overrides, run_id, seed, source)

    monkeypatch.setattr(cp, "run_one", counting)
    out = tmp_path / "c"
    seen = []

    def hook(row):
        seen.append(row["run_id"])
        if len(seen) == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        cp.run_campaign(tiny, out, workers=1, progress=False, on_row=hook)
    assert len(list((out / "runs").glob("run-*.json"))) == 3
    assert not (out / "runs.parquet").exists()
    s = cp.run_campaign(tiny, out, workers=1, progress=False, figures=False)
    assert sorted(executed) == list(range(6))  # every run executed exactly once overall
    df = pd.read_parquet(out / "runs.parquet")
    assert len(df) == 6 and sorted(df["run_id"]) == list(range(6))
    assert s["executed_now"] == 3
    # a third call has nothing left to do, and gives the same rows
    s3 = cp.run_campaign(tiny, out, workers=1, progress=False, figures=False)
    assert s3["executed_now"] == 0 and sorted(executed) == list(range(6))
    # and more runs only adds the new ids
    cp.run_campaign(tiny, out, runs=8, workers=1, progress=False, figures=False)
    assert sorted(executed) == list(range(8))
    assert len(pd.read_parquet(out / "runs.parquet")) == 8


def test_crashing_run_is_recorded_and_the_campaign_goes_on(tiny, tmp_path, monkeypatch):
    real = cp.build  # the campaign's runner builds each run (spacempc.factories.build)
    bad_seed = tiny.run_seed(2)

    def flaky(s):
        if s.faults.noise_seed == bad_seed:
            raise ZeroDivisionError("boom")
        return real(s)

    monkeypatch.setattr(cp, "build", flaky)
    s = cp.run_campaign(tiny, tmp_path / "c", workers=1, progress=False, figures=False)
    df = pd.read_parquet(tmp_path / "c" / "runs.parquet")
    assert len(df) == 6
    bad = df[df["run_id"] == 2].iloc[0]
    assert bad["status"] == "error" and "ZeroDivisionError: boom" in bad["error"] and not bad["success"]
    assert s["n_errors"] == 1 and s["n_success"] == 5
    assert s["worst"][0]["run_id"] == 2 and s["errors"][0]["run_id"] == 2
    # --retry-failed runs it again (now fixed)
    monkeypatch.setattr(cp, "build", real)
    s2 = cp.run_campaign(tiny, tmp_path / "c", workers=1, progress=False, figures=False, retry_failed=True)
    assert s2["executed_now"] == 1 and s2["n_errors"] == 0


def test_process_pool_gives_the_same_rows(tiny, tmp_path):
    cp.run_campaign(tiny, tmp_path / "serial", runs=4, workers=1, progress=False, figures=False)
    cp.run_campaign(tiny, tmp_path / "pool", runs=4, workers=2, progress=False, figures=False)
    pd.testing.assert_frame_equal(_rows(tmp_path / "serial"), _rows(tmp_path / "pool"))


def test_dask_local_cluster_gives_the_same_rows(tiny, tmp_path):
    import distributed
    cp.run_campaign(tiny, tmp_path / "local", runs=4, workers=1, progress=False, figures=False)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, host="127.0.0.1",
                                  protocol="tcp", dashboard_address=None) as cluster:
        cp.run_campaign(tiny, tmp_path / "dask", runs=4, scheduler=cluster.scheduler_address, progress=False,
                        figures=False)
    pd.testing.assert_frame_equal(_rows(tmp_path / "local"), _rows(tmp_path / "dask"))


# ----------------------------------------------------------------------------------------------
# Output folder safety
# ----------------------------------------------------------------------------------------------


def test_resume_refuses_a_different_campaign(tiny, tmp_path):
    cp.run_campaign(tiny, tmp_path / "c", runs=1, workers=1, progress=False, figures=False)
    other = cp.loads_spec(TINY.replace("seed = 11", "seed = 99"))
    with pytest.raises(OutputError, match="different campaign"):
        cp.run_campaign(other, tmp_path / "c", runs=1, workers=1, progress=False)


def test_refuses_a_foreign_folder(tiny, tmp_path):
    (tmp_path / "f").mkdir()
    (tmp_path / "f" / "precious.txt").write_text("keep")
    with pytest.raises(OutputError, match="not a spacempc campaign"):
        cp.run_campaign(tiny, tmp_path / "f", runs=1, workers=1, progress=False)
    assert (tmp_path / "f" / "precious.txt").read_text() == "keep"


# ----------------------------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------------------------


def test_cli_campaign(tmp_path, capsys):
    spec = tmp_path / "tiny.toml"
    spec.write_text(TINY)
    rc = cli.main(["campaign", str(spec), "--runs", "2", "--out", str(tmp_path / "c"), "--workers", "1",
                   "--no-progress", "--no-figures"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert "2/2 runs succeeded" in out
    assert len(pd.read_parquet(tmp_path / "c" / "runs.parquet")) == 2


def test_cli_campaign_progress_bar_goes_to_stderr(tmp_path, capsys):
    spec = tmp_path / "tiny.toml"
    spec.write_text(TINY)
    rc = cli.main(["campaign", str(spec), "--runs", "1", "--out", str(tmp_path / "c"), "--workers", "1",
                   "--no-figures"])
    out, err = capsys.readouterr()
    # stderr is not a terminal here: the bar stays silent (issue 10), and never goes to stdout
    assert rc == 0 and "1/1" not in err and "|" not in out


def test_progress_bar_on_a_terminal_goes_to_stderr(capsys):
    from spacempc.progress import progress

    for _ in progress(range(3), desc="tiny", unit="run", enabled=True):
        pass
    out, err = capsys.readouterr()
    assert "tiny:" in err and "3/3" in err and out == ""


def test_cli_bad_scheduler_is_one_line(tmp_path, capsys):
    spec = tmp_path / "tiny.toml"
    spec.write_text(TINY)
    rc = cli.main(["campaign", str(spec), "--runs", "1", "--out", str(tmp_path / "c"),
                   "--scheduler", "tcp://127.0.0.1:1", "--no-progress"])
    _, err = capsys.readouterr()
    assert rc == 2 and err.count("\n") == 1 and "--scheduler" in err and "Traceback" not in err


def test_numbers_are_finite_in_the_summary(tiny, tmp_path):
    cp.run_campaign(tiny, tmp_path / "c", runs=2, workers=1, progress=False, figures=False)
    text = (tmp_path / "c" / "summary.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert np.isfinite(json.loads(text)["percentiles"]["impulse_Ns"]["p50"])


# ----------------------------------------------------------------------------------------------
# Issue 9: infrastructure, resources, addresses
# ----------------------------------------------------------------------------------------------


def test_dask_futures_are_released_as_runs_complete(tiny, tmp_path):
    """A committed run holds no future on the cluster any more (a lost worker cannot make the
    scheduler recompute it)."""
    import distributed

    held = []
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, host="127.0.0.1",
                                  protocol="tcp", dashboard_address=None) as cluster, \
            distributed.Client(cluster, set_as_default=False) as client:
        cp.run_campaign(tiny, tmp_path / "c", runs=4, scheduler=client, progress=False, figures=False,
                        on_row=lambda row: held.append(len(client.futures)))
    # the release is asynchronous (one event-loop round trip): allow one future of lag; keeping
    # them all (the old behaviour) holds 4 at every row
    assert len(held) == 4 and held[-1] <= 2 and held[-2] <= 3, held


@pytest.mark.parametrize("address", ["foo", "http://127.0.0.1:8786", "", "tcp://127.0.0.1", "tcp://h:99999",
                                     "127.0.0.1:8786 x"])
def test_malformed_scheduler_address_is_refused_before_anything(tmp_path, capsys, address):
    spec = tmp_path / "tiny.toml"
    spec.write_text(TINY)
    import time as _t
    tic = _t.monotonic()
    rc = cli.main(["campaign", str(spec), "--runs", "1", "--out", str(tmp_path / "c"),
                   "--scheduler", address, "--no-progress"])
    _, err = capsys.readouterr()
    assert rc == 2 and err.count("\n") == 1 and "--scheduler" in err and "expected an address" in err, err
    assert _t.monotonic() - tic < 5 and not (tmp_path / "c").exists()


def test_unreachable_scheduler_creates_no_out(tmp_path, capsys):
    spec = tmp_path / "tiny.toml"
    spec.write_text(TINY)
    rc = cli.main(["campaign", str(spec), "--runs", "1", "--out", str(tmp_path / "c"),
                   "--scheduler", "tcp://127.0.0.1:1", "--no-progress"])
    _, err = capsys.readouterr()
    assert rc == 2 and "cannot connect" in err and not (tmp_path / "c").exists()


def test_a_full_disk_is_one_line_exit_2_and_resumable(tiny, tmp_path, monkeypatch, capsys):
    import errno

    real = cp._commit
    calls = []

    def commit(runs_dir, row):
        calls.append(row["run_id"])
        if len(calls) == 3:
            raise OSError(errno.ENOSPC, "No space left on device")
        real(runs_dir, row)

    spec = tmp_path / "tiny.toml"
    spec.write_text(TINY)
    argv = ["campaign", str(spec), "--runs", "4", "--out", str(tmp_path / "c"), "--workers", "1",
            "--no-progress", "--no-figures"]
    monkeypatch.setattr(cp, "_commit", commit)
    rc = cli.main(argv)
    _, err = capsys.readouterr()
    assert rc == 2 and err.count("\n") == 1 and "No space left on device" in err and "2 of 4 runs remain" in err, err
    monkeypatch.setattr(cp, "_commit", real)
    assert cli.main(argv) == 0
    assert len(pd.read_parquet(tmp_path / "c" / "runs.parquet")) == 4


def test_a_criteria_change_updates_spec_and_manifest(tiny, tmp_path):
    out = tmp_path / "c"
    cp.run_campaign(tiny, out, runs=1, workers=1, progress=False, figures=False)
    stricter = TINY.replace("final_error_m_max = 30.0", "final_error_m_max = 0.001")
    s = cp.run_campaign(cp.loads_spec(stricter), out, runs=1, workers=1, progress=False, figures=False)
    assert s["n_success"] == 0 and s["executed_now"] == 0
    assert (out / "spec.toml").read_text() == stricter
    assert json.loads((out / "campaign.json").read_text())["criteria"]["final_error_m_max"] == 0.001


def test_a_spec_with_a_utf8_bom_is_read(tmp_path):
    p = tmp_path / "bom.toml"
    p.write_text(TINY, encoding="utf-8-sig")
    assert cp.load_spec(p) == cp.loads_spec(TINY)


@pytest.mark.parametrize("where", ["set", "scenario", "spec", "dotted"])
def test_deep_nesting_is_one_line(tmp_path, capsys, where):
    deep = "[" * 400 + "1" + "]" * 400
    argv = ["show", "direct"]
    if where == "set":
        argv += ["--set", f"faults.mass_scale={deep}"]
    elif where == "dotted":
        argv += ["--set", "faults." + ".".join(["a"] * 400) + "=1"]
    elif where == "scenario":
        (tmp_path / "s.toml").write_text("[scenario]\na = " + "{b = " * 400 + "1" + "}" * 400 + "\n")
        argv = ["show", str(tmp_path / "s.toml")]
    else:
        (tmp_path / "c.toml").write_text(TINY.replace("low = 0.9", f"low = {deep}"))
        argv = ["campaign", str(tmp_path / "c.toml"), "--out", str(tmp_path / "c")]
    rc = cli.main(argv)
    _, err = capsys.readouterr()
    assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err, err[:500]


def test_a_scenario_with_a_utf8_bom_is_read(tmp_path):
    from importlib import resources

    from spacempc import config

    p = tmp_path / "s.toml"
    p.write_text(resources.files("spacempc").joinpath("scenarios/direct.toml").read_text(encoding="utf-8"),
                 encoding="utf-8-sig")
    assert p.read_bytes().startswith(b"\xef\xbb\xbf")
    assert config.load(p).to_dict() == config.load("direct").to_dict()


@pytest.mark.parametrize("seed", [11, 12, 13, 14])
def test_every_choice_is_checked_whatever_the_seed(seed):
    bad = TINY.replace("seed = 11", f"seed = {seed}") + (
        '\n[[dispersion]]\nkey = "faults.stuck_index"\ndist = "choice"\nvalues = [0, 1, 7]\n')
    with pytest.raises(cp.CampaignError, match=r"faults.stuck_index: choice 7 is not a valid value"):
        cp.loads_spec(bad)


def test_an_untruncated_normal_on_a_positive_key_is_refused():
    spec = TINY.replace('key = "faults.mass_scale[0]"\ndist = "uniform"\nlow = 0.9\nhigh = 1.1',
                        'key = "faults.mass_scale[0]"\ndist = "normal"\nmean = 1.0\nstd = 0.1')
    with pytest.raises(cp.CampaignError, match=r"untruncated normal's low tail.*add low/high"):
        cp.loads_spec(spec)
    ok = spec.replace("std = 0.1", "std = 0.1\nlow = 0.5\nhigh = 1.5")
    assert cp.loads_spec(ok).dispersions[0].low == 0.5


def test_a_uniform_reaching_outside_the_range_is_refused():
    spec = TINY.replace("low = 0.9\nhigh = 1.1", "low = -0.1\nhigh = 1.1")
    with pytest.raises(cp.CampaignError, match=r"faults.mass_scale\[0\]: low is not a valid value"):
        cp.loads_spec(spec)
