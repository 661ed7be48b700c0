"""Tests of spacempc.sim.result: metrics on hand-made trajectories, CSV layout, atomic save, plots."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from spacempc.sim.result import Result, Task, to_jsonable


def make_result(x, u_profile, dt=1.0, x_final=None, residual=None, update_time_s=None,
                iterations=None, u_mpc=None, meta=None, state_units=None):
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    n = x.shape[0]
    prof = np.asarray(u_profile, dtype=float)
    nu = prof.shape[1]
    s = prof.shape[0] // n
    u = prof.reshape(n, s, nu).mean(axis=1)
    return Result(
        t=dt * np.arange(n), x=x, u_mpc=u if u_mpc is None else u_mpc, u=u, u_profile=prof,
        residual=np.zeros(n) if residual is None else residual,
        iterations=np.full(n, 5) if iterations is None else iterations,
        update_time_s=np.full(n, 1e-4) if update_time_s is None else update_time_s,
        state_names=[f"x{i + 1}" for i in range(x.shape[1])], input_names=[f"u{i + 1}" for i in range(nu)],
        state_units=state_units or ["m", "m/s"][: x.shape[1]] * (x.shape[1] // 2 or 1),
        input_units=["N"] * nu, dt=dt, x_final=x_final, meta=meta or {},
    )


def rigid_like():
    # position overshoots 10 m by 0.5 m and settles; velocity column is arbitrary
    pos = [0.0, 5.0, 9.0, 10.5, 10.1, 10.05, 10.0]
    x = np.column_stack([pos, np.linspace(1.0, 0.0, len(pos))])
    # two thrusters, 2 substeps per sample (dt = 1 s -> 0.5 s per row), 14 rows
    on1 = [1, 1, 1, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0]
    on2 = [0, 0, 1, 1, 0, 0, 0, 0, 1, 1, 0, 0, 0, 1]
    prof = np.column_stack([50.0 * np.array(on1), -50.0 * np.array(on2)])
    return make_result(x, prof, dt=1.0, x_final=[10.0, 0.0],
                       residual=[1e-12, 0.3, np.nan, 2.0, 0.1, 0.1, 0.1],
                       update_time_s=[5e-3, 1e-4, 2e-4, 1e-4, 3e-4, 1e-4, 1e-4])


def test_metrics_known_answers():
    r = rigid_like()
    m = r.metrics(Task(passive_index=0, target_m=10.0, start_m=0.0, band=0.02))
    assert m["final_error_m"] == pytest.approx(0.0)
    # band 0.2 m: outside at t = 3 s (0.5 m), inside from t = 4 s on (incl. x_final at 7 s)
    assert m["settling_time_s"] == pytest.approx(4.0)
    assert m["overshoot_m"] == pytest.approx(0.5)
    assert m["final_speed_mps"] == pytest.approx(0.0)
    # on rows: thruster 1: 4, thruster 2: 5; each row 0.5 s at 50 N
    assert m["impulse_Ns"] == pytest.approx(9 * 0.5 * 50.0)
    assert m["on_time_s"] == pytest.approx([2.0, 2.5])
    # OFF->ON: thruster 1 at rows 0 and 8; thruster 2 at rows 2, 8, 13
    assert m["firings_per_thruster"] == [2, 3]
    assert m["firings"] == 5
    # complete pulses: 3, 1 rows (thr 1); 2, 2 rows (thr 2); the last one is still on at the end
    assert m["shortest_pulse_s"] == pytest.approx(0.5)
    # both on: rows 2 and 8
    assert m["time_both_on_s"] == pytest.approx(1.0)
    assert "max_gap_error_m" not in m
    assert m["max_residual"] == pytest.approx(2.0)
    assert m["median_residual"] == pytest.approx(0.1)
    assert m["update_time_max_s"] == pytest.approx(5e-3)
    assert m["update_time_median_s"] == pytest.approx(1e-4)
    assert m["iterations_mean"] == pytest.approx(5.0)
    assert m["n_samples"] == 7 and m["duration_s"] == pytest.approx(7.0)


def test_metrics_keywords_and_inference():
    r = rigid_like()
    by_kw = r.metrics(passive_index=0, target_m=10.0, start_m=0.0)
    assert by_kw["settling_time_s"] == pytest.approx(4.0)
    # inferred: nx = 2 -> index 0; target from meta["x_target"]; start from x[0]
    r.meta["x_target"] = [10.0, 0.0]
    assert r.metrics() == by_kw
    # without a target, position metrics are None but the rest is there
    r.meta.pop("x_target")
    m = r.metrics()
    assert m["final_error_m"] is None and m["settling_time_s"] is None and m["firings"] == 5


def test_settling_never_and_undershoot():
    pos = [0.0, 2.0, 4.0, 6.0]
    r = make_result(np.column_stack([pos, np.ones(4)]), np.zeros((4, 2)), dt=0.5, x_final=[8.0, 1.0])
    m = r.metrics(Task(passive_index=0, target_m=10.0))
    assert m["settling_time_s"] is None
    assert m["final_error_m"] == pytest.approx(2.0)
    assert m["overshoot_m"] == 0.0
    assert m["firings"] == 0 and m["shortest_pulse_s"] is None and m["impulse_Ns"] == 0.0
    # negative move: overshoot is measured below the target
    r2 = make_result(np.column_stack([[0.0, -6.0, -5.0], np.zeros(3)]), np.zeros((3, 2)), x_final=[-5.0, 0.0])
    m2 = r2.metrics(Task(passive_index=0, target_m=-5.0, start_m=0.0))
    assert m2["overshoot_m"] == pytest.approx(1.0)
    assert m2["settling_time_s"] == pytest.approx(2.0)


def test_gap_metric_chain():
    # chain: x1, x3, x5 positions; gaps x1 - x3 and x3 - x5 nominal 1.5 m
    n = 4
    x = np.zeros((n, 6))
    x[:, 2] = [0.0, 1.0, 2.0, 3.0]
    x[:, 0] = x[:, 2] + [1.5, 1.7, 1.5, 1.4]      # errors 0, 0.2, 0, 0.1
    x[:, 4] = x[:, 2] - [1.5, 1.5, 1.2, 1.5]      # errors 0, 0, 0.3, 0
    xf = np.array([4.5, 0, 3.0, 0, 1.5, 0])        # final gaps 1.5 and 1.5
    r = make_result(x, np.zeros((n, 2)), x_final=xf, state_units=["m", "m/s"] * 3)
    m = r.metrics(Task(passive_index=2, target_m=3.0, gaps=[(0, 2), (2, 4)], nominal_gap_m=1.5))
    assert m["max_gap_error_m"] == pytest.approx(0.3)
    assert m["final_error_m"] == pytest.approx(0.0)
    # per-pair nominal
    m2 = r.metrics(Task(passive_index=2, target_m=3.0, gaps=[(0, 2, 1.4)]))
    assert m2["max_gap_error_m"] == pytest.approx(0.3)
    # the objective of the result's model (its spec: tracked body x3, gap pairs), never guessed
    # from the state size
    r.meta["x_target"] = [4.5, 0, 3.0, 0, 1.5, 0]
    assert "max_gap_error_m" not in r.metrics()  # no model named: no gaps
    r.meta["model"] = "chain"
    assert r.metrics()["max_gap_error_m"] == pytest.approx(0.3)


@pytest.mark.parametrize(
    "kwargs, name",
    [({"passive_index": -1}, "passive_index"), ({"target_m": float("nan")}, "target_m"),
     ({"band": 0.0}, "band"), ({"gaps": [(0,)]}, "gaps")],
)
def test_task_bad_arguments(kwargs, name):
    with pytest.raises(ValueError, match=name):
        Task(**kwargs)


def test_metrics_index_out_of_range():
    with pytest.raises(ValueError, match="passive_index"):
        rigid_like().metrics(Task(passive_index=5, target_m=1.0))
    with pytest.raises(ValueError, match="gaps"):
        rigid_like().metrics(Task(passive_index=0, target_m=1.0, gaps=[(0, 9)]))


def test_dataframe_columns_and_csv(tmp_path):
    r = rigid_like()
    df = r.to_dataframe()
    expected = ["t", "x1", "x2", "u1_mpc", "u2_mpc", "u1", "u2", "residual", "update_time_s", "iterations",
                "status"]
    assert list(df.columns) == expected
    assert df.attrs["units"]["x1"] == "m" and df.attrs["units"]["t"] == "s"
    np.testing.assert_allclose(df["u1"], [50.0, 25.0, 0.0, 0.0, 25.0, 0.0, 0.0])
    out = r.save(tmp_path / "run")
    import pandas as pd

    back = pd.read_csv(out / "trajectory.csv")
    assert list(back.columns) == expected
    np.testing.assert_allclose(back["x1"], r.x[:, 0], rtol=0, atol=0)  # %.17g round-trips
    assert math.isnan(back["residual"][2])  # NaN is an empty field
    fin = pd.read_csv(out / "final_state.csv")
    assert list(fin.columns) == ["t", "x1", "x2"] and fin["t"][0] == pytest.approx(7.0)
    assert (out / "u_profile.csv").exists()  # substeps = 2


def _strict_json(path):
    def bad(c):
        raise AssertionError(f"non-JSON constant {c} in {path}")
    return json.loads(Path(path).read_text(), parse_constant=bad)


def test_save_files_and_json_never_nan(tmp_path):
    r = rigid_like()
    r.meta["weird"] = float("nan")
    out = r.save(tmp_path / "run", task=Task(passive_index=0, target_m=99.0),
                 extra_files={"note.txt": "hello", "blob.bin": b"\x00\x01",
                              "sub/cb.txt": lambda p: p.write_text("cb")})
    names = sorted(p.name for p in out.rglob("*") if p.is_file())
    assert names == sorted(["trajectory.csv", "final_state.csv", "u_profile.csv", "metrics.json",
                            "meta.json", "note.txt", "blob.bin", "cb.txt"])
    metrics = _strict_json(out / "metrics.json")
    assert metrics["settling_time_s"] is None  # never reached 99 m: null, not NaN
    meta = _strict_json(out / "meta.json")
    assert meta["meta"]["weird"] is None and meta["task"]["target_m"] == 99.0
    assert meta["columns"]["update_time_s"] == "s"
    assert (out / "blob.bin").read_bytes() == b"\x00\x01"
    # no temporary directories left behind
    assert [p.name for p in tmp_path.iterdir()] == ["run"]


def test_save_is_atomic_for_a_new_dir(tmp_path):
    def boom(path):
        raise RuntimeError("disk on fire")

    with pytest.raises(RuntimeError, match="disk on fire"):
        rigid_like().save(tmp_path / "run", extra_files={"x.txt": boom})
    assert list(tmp_path.iterdir()) == []


def test_save_is_atomic_for_an_existing_dir(tmp_path):
    out = rigid_like().save(tmp_path / "run")
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    r = rigid_like()
    r.x[0, 0] = 123.0
    with pytest.raises(RuntimeError):
        r.save(out, extra_files={"x.txt": lambda p: (_ for _ in ()).throw(RuntimeError("fail"))})
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert [p.name for p in tmp_path.iterdir()] == ["run"]
    # a successful save replaces it
    r.save(out)
    assert "123" in (out / "trajectory.csv").read_text().splitlines()[1]
    with pytest.raises(FileExistsError, match="out_dir"):
        r.save(out, overwrite=False)
    with pytest.raises(ValueError, match="extra_files"):
        r.save(out, extra_files={"../escape.txt": "no"})
    assert not (tmp_path / "escape.txt").exists()


def test_to_jsonable():
    assert to_jsonable({"a": np.float64("inf"), "b": (np.int64(2), np.bool_(True)), "c": [np.nan]}) == {
        "a": None, "b": [2, True], "c": [None]}


def test_result_shape_checks():
    with pytest.raises(ValueError, match="dt"):
        make_result(np.zeros((2, 2)), np.zeros((2, 2)), dt=0.0)
    with pytest.raises(ValueError, match="u_profile"):
        Result(t=[0, 1], x=np.zeros((2, 2)), u_mpc=np.zeros((2, 2)), u=np.zeros((2, 2)),
               u_profile=np.zeros((3, 2)), residual=[0, 0], iterations=[0, 0], update_time_s=[0, 0],
               state_names=None, input_names=None, state_units=None, input_units=None, dt=1.0)


def test_plots_and_save_figures(tmp_path):
    import matplotlib

    from spacempc import plotting

    backend = matplotlib.get_backend()
    r = rigid_like()
    r.meta.update({"x_target": [10.0, 0.0], "deadband_N": 5.0, "scenario": "hand-made"})
    figs = r.plot()
    assert list(figs) == list(plotting.FIGURES)
    ax = figs["positions"].axes[0]
    assert ax.get_xlabel() == "time t (s)" and ax.get_ylabel() == "position (m)"
    assert figs["velocities"].axes[0].get_ylabel() == "velocity (m/s)"
    assert figs["actuator"].axes[0].get_ylabel() == "u1 (N)" and len(figs["actuator"].axes) == 2
    paths = r.plot(tmp_path / "figs", prefix="hm_")
    assert [p.name for p in paths] == [f"hm_{n}.png" for n in plotting.FIGURES]
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in paths)
    with pytest.raises(ValueError, match="which"):
        r.plot(which=["nope"])
    out = r.save(tmp_path / "run", figures=True)
    assert (out / "positions.png").exists()
    assert matplotlib.get_backend() == backend  # no global backend switch


def test_save_figures_in_two_processes_writes_the_same_bytes(tmp_path, monkeypatch):
    """``save_figures(workers=2)``: a forked child draws every other figure; the files are the
    bytes that one process writes. A child that fails leaves its figures to this process. With
    another thread running there is no fork (the suite may hold idle threads of earlier tests:
    the fork path is tested with the count pinned, the guard with a thread of its own)."""
    import os
    import threading

    import spacempc.io
    from spacempc import plotting

    r = rigid_like()
    r.meta.update({"x_target": [10.0, 0.0], "deadband_N": 5.0, "scenario": "hand-made"})
    FIGS = ["positions", "velocities", "residual"]  # three: the child draws one, this process two
    one = plotting.save_figures(r, tmp_path / "one", which=FIGS, workers=1)
    forks, real_fork = [], os.fork

    def fork():
        pid = real_fork()
        if pid:
            forks.append(pid)
        return pid

    monkeypatch.setattr(os, "fork", fork)
    stop = threading.Event()
    other = threading.Thread(target=stop.wait, daemon=True)
    other.start()
    try:
        alone = plotting.save_figures(r, tmp_path / "guarded", which=FIGS, workers=2)
    finally:
        stop.set()
        other.join()
    assert forks == [] and [p.read_bytes() for p in alone] == [p.read_bytes() for p in one]
    monkeypatch.setattr(plotting.threading, "active_count", lambda: 1)
    two = plotting.save_figures(r, tmp_path / "two", which=FIGS, workers=2)
    assert len(forks) == 1  # the child drew its share
    assert [p.name for p in two] == [p.name for p in one]
    assert [p.read_bytes() for p in two] == [p.read_bytes() for p in one]
    parent, real_write = os.getpid(), spacempc.io.atomic_write

    def fails_in_the_child(path, data, **kw):
        if os.getpid() != parent:
            raise RuntimeError("the child fails")
        return real_write(path, data, **kw)

    monkeypatch.setattr(spacempc.io, "atomic_write", fails_in_the_child)
    three = plotting.save_figures(r, tmp_path / "three", which=FIGS, workers=2)
    assert len(forks) == 2
    assert [p.read_bytes() for p in three] == [p.read_bytes() for p in one]
    assert sorted(q.name for q in (tmp_path / "three").iterdir()) == sorted(p.name for p in one)  # no leftovers
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="workers"):
            plotting.save_figures(r, tmp_path / "bad", workers=bad)


def test_plotting_never_imports_pyplot(tmp_path):
    import subprocess
    import sys

    code = (
        "import sys, numpy as np\n"
        "from spacempc.sim.result import Result\n"
        "r = Result(t=[0.0, 1.0], x=np.zeros((2, 2)), u_mpc=np.zeros((2, 2)), u=np.zeros((2, 2)),\n"
        "           u_profile=np.zeros((2, 2)), residual=[1.0, 0.5], iterations=[1, 1],\n"
        "           update_time_s=[0.0, 0.0], state_names=None, input_names=None,\n"
        "           state_units=['m', 'm/s'], input_units=None, dt=1.0, x_final=[0.0, 0.0])\n"
        f"r.plot({str(tmp_path)!r})\n"
        "assert 'matplotlib.pyplot' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_save_load_round_trip(tmp_path):
    r = rigid_like()
    r.meta.update({"x_target": [10.0, 0.0], "scenario": "hm"})
    back = Result.load(r.save(tmp_path / "run"))
    for name in ("t", "x", "u_mpc", "u", "u_profile", "residual", "iterations", "update_time_s", "x_final"):
        np.testing.assert_array_equal(getattr(back, name), getattr(r, name), err_msg=name)
    assert back.dt == r.dt and back.state_units == r.state_units and back.meta["scenario"] == "hm"
    assert back.metrics() == r.metrics()
    with pytest.raises(FileNotFoundError, match="out_dir"):
        Result.load(tmp_path / "nothing")
