"""Sweeps: one row per run, resumable, identical on a Dask cluster, failures recorded, bad grids refused."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from sweep_rows import rows_of  # run_key -> row (other sweep tests use it too)

from hierflat.noise import UniformNoise
from hierflat.scenario import load_scenarios
from hierflat.sweeps import check_sample, cli_plot, cli_sweep, expand_grid, load_sweep, parse_grid, plot_sweep, sweep

#: The paper's two-level scenario over 5 s (the plan follows t_span), 101 output times.
BASE_CHANGES = dict(t_span=[0.0, 5.0], solver={"method": "auto", "rtol": 1e-8, "atol": 1e-10, "t_eval": 101})
GRID = {
    "decay": [1.0, 3.0],
    "noise_kind": ["constant", "uniform"],
    "noise_magnitude": [0.0, 0.1],
    "seed": [0, 1],
    "x0_offset.z": [0.0, 0.2],
}


@pytest.fixture(scope="module")
def base():
    return load_scenarios("paper_quadrotor")["two_level"].with_changes(**BASE_CHANGES)


@pytest.fixture(scope="module")
def cache():
    return {}


def test_one_row_per_run_with_the_numbers_of_a_single_run(tmp_path, base, cache):
    out = tmp_path / "sweep.csv"
    res = sweep(base, GRID, out=out, executor="batch", progress=False, cache=cache)
    assert res.runs == res.computed == 32 and res.skipped == 0 and res.failed == 0
    rows = rows_of(out)
    assert len(rows) == 32
    df = load_sweep(out)
    for col in ("status", "final_error", "max_error", "bound", "bound_held", "peak_w1", "peak_abs_psi", "wall_time"):
        assert col in df.columns
    assert set(df["status"]) == {"ok"} and df["bound_held"].all()
    # one row against a run of the scenario built by hand: the parameters mean what they say
    row = df[(df["decay"] == 3.0) & (df["noise_kind"] == "uniform") & (df["noise_magnitude"] == 0.1)
             & (df["seed"] == 1) & (df["x0_offset.z"] == 0.2)].iloc[0]  # fmt: skip
    built = base.with_changes(decay=3.0).build(cache)
    x0 = np.array(built.x0)
    x0[2] += 0.2
    ref = built.run(x0=x0, noise=UniformNoise(0.1, rate=100.0, seed=1))
    assert row["status"] == ref.status.value
    assert row["max_error"] == pytest.approx(ref.max_output_error, abs=1e-12)
    assert row["final_error"] == pytest.approx(ref.final_output_error, abs=1e-12)
    assert row["bound"] == pytest.approx(ref.bound, rel=1e-12)
    assert row["peak_w1"] == pytest.approx(np.max(np.abs(ref.w[:, 0])), rel=1e-12)
    assert row["peak_abs_theta"] == pytest.approx(np.max(np.abs(ref.state("theta"))), abs=1e-12)
    # re-running a finished sweep does no work and leaves the file as it is
    before = out.read_bytes()
    again = sweep(base, GRID, out=out, executor="batch", progress=False, cache=cache)
    assert again.computed == 0 and again.skipped == 32
    assert out.read_bytes() == before


def test_dask_cluster_and_processes_give_identical_rows(tmp_path, base, cache):
    distributed = pytest.importorskip("distributed")
    grid = {"decay": [1.0, 3.0], "noise_kind": ["uniform"], "noise_magnitude": [0.05, 0.3], "seed": [0, 1, 2]}
    local = sweep(base, grid, out=tmp_path / "local.csv", executor="batch", progress=False, cache=cache)
    assert local.computed == 12
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:  # fmt: skip
        remote = sweep(base, grid, out=tmp_path / "dask.csv", scheduler=cluster.scheduler_address, chunk_size=3,
                       progress=False)  # fmt: skip
    assert remote.executor == "dask" and remote.computed == 12
    procs = sweep(base, grid, out=tmp_path / "procs.csv", executor="processes", workers=2, chunk_size=4,
                  progress=False)  # fmt: skip
    assert procs.executor == "processes"
    ref = rows_of(tmp_path / "local.csv")
    assert rows_of(tmp_path / "dask.csv") == ref
    assert rows_of(tmp_path / "procs.csv") == ref


_KILL_SCRIPT = """
import sys
from hierflat.scenario import load_scenarios
from hierflat.sweeps import sweep
base = load_scenarios("paper_quadrotor")["two_level"].with_changes(
    t_span=[0.0, 2.0], solver={"method": "RK45", "rtol": 1e-6, "atol": 1e-8, "t_eval": 21})
grid = {"decay": [1.0, 2.0, 3.0, 4.0], "noise_kind": ["constant"], "noise_magnitude": [0.0, 0.05, 0.1, 0.15]}
sweep(base, grid, out=sys.argv[1], executor="batch", chunk_size=1, progress=False)
"""


def test_killed_sweep_resumes_with_every_row_exactly_once(tmp_path):
    """A sweep killed midway (SIGKILL, a torn last line) completes on re-run; no row is lost or repeated."""
    out = tmp_path / "killed.csv"
    script = tmp_path / "run_sweep.py"
    script.write_text(_KILL_SCRIPT)
    proc = subprocess.Popen([sys.executable, str(script), str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if out.exists() and out.read_text().count("\n") >= 3:  # header and two rows
                break
            time.sleep(0.02)
        assert proc.poll() is None, f"the sweep ended before it could be killed: {proc.stderr.read().decode()[-2000:]}"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    n_before = out.read_text().count("\n") - 1
    assert 2 <= n_before < 16
    with open(out, "a") as fh:  # a write cut off by the kill
        fh.write("0123456789abcdef,two_level,2.0,const")
    exec_globals: dict = {}
    exec(_KILL_SCRIPT.replace("sweep(base", "res = sweep(base").replace("sys.argv[1]", repr(str(out))), exec_globals)
    res = exec_globals["res"]
    assert res.runs == 16 and res.skipped == n_before and res.computed == 16 - n_before
    resumed = rows_of(out)
    assert len(resumed) == 16
    # the same sweep uninterrupted gives the same rows
    exec(_KILL_SCRIPT.replace("sys.argv[1]", repr(str(tmp_path / "whole.csv"))), {})
    assert rows_of(tmp_path / "whole.csv") == resumed


def test_truncated_file_is_repaired_and_completed(tmp_path, base, cache):
    out = tmp_path / "sweep.csv"
    grid = {"decay": [1.0, 3.0, 5.0], "noise_kind": ["constant"], "noise_magnitude": [0.0, 0.1, 0.2]}
    sweep(base, grid, out=out, progress=False, cache=cache)
    whole = rows_of(out)
    lines = out.read_text().splitlines(keepends=True)
    out.write_text("".join(lines[:5]) + lines[5][: len(lines[5]) // 2])  # 4 rows, then half a row
    res = sweep(base, grid, out=out, progress=False, cache=cache)
    assert res.skipped == 4 and res.computed == 5
    assert rows_of(out) == whole


def test_failing_runs_are_recorded_and_the_sweep_goes_on(tmp_path, base, cache):
    grid = {"decay": [3.0, 60.0], "noise_kind": ["constant"], "noise_magnitude": [0.0, 1.5],
            "x0_offset.w1": [0.0, -10.0]}  # fmt: skip
    res = sweep(base, grid, out=tmp_path / "f.csv", progress=False, cache=cache)
    assert res.computed == 8 and res.failed == 7
    df = load_sweep(tmp_path / "f.csv")

    def status(decay, a, w1):
        r = df[(df["decay"] == decay) & (df["noise_magnitude"] == a) & (df["x0_offset.w1"] == w1)]
        assert len(r) == 1
        return r.iloc[0]

    assert status(3.0, 0.0, 0.0)["status"] == "ok"
    assert status(3.0, 1.5, 0.0)["status"] == "diverged"  # the bias is too large for the paper's gains
    assert status(3.0, 0.0, -10.0)["status"] == "singular"  # thrust w1 = 0 at the start
    infeasible = status(60.0, 0.0, 0.0)  # the paper's K cannot certify λ = 60: Lemma 1 is infeasible
    assert infeasible["status"] == "error" and infeasible["error_type"] == "InfeasibleLMIError"
    assert "decay" in infeasible["message"]


@pytest.mark.parametrize(
    "grid, match",
    [
        ({"decya": [1.0]}, "grid parameter 'decya' is not a sweep parameter; did you mean 'decay'"),
        ({"decay": []}, "grid parameter 'decay': the list of values is empty"),
        ({"decay": [1.0, -2.0]}, "grid parameter 'decay': values must be positive"),
        ({"decay": 3.0}, "grid parameter 'decay': expected a list of values"),
        ({"noise_kind": ["white"]}, "grid parameter 'noise_kind': values must be one of none, constant"),
        ({"noise_magnitude": [-0.1]}, "grid parameter 'noise_magnitude': values must be numbers >= 0"),
        ({"seed": [0.5]}, "grid parameter 'seed': values must be integers >= 0"),
        ({"K": [[1.0, 2.0]]}, "grid parameter 'K': value"),
        ({"x0_offset.q": [0.1]}, "grid parameter 'x0_offset.q': two_level has no state 'q'"),
        ({"name": ["a"]}, "grid parameter 'name' cannot be swept"),
        ({"decay": {"uniform": [1, 2]}}, "grid parameter 'decay': a distribution .* needs samples=N"),
        ({"noise_magnitude": [0.1]}, r"grid parameters \['noise_magnitude'\]: the base scenario has no noise"),
    ],
)
def test_bad_grids_name_the_parameter(tmp_path, base, cache, grid, match):
    with pytest.raises(ValueError, match=match):
        sweep(base, grid, out=tmp_path / "bad.csv", progress=False, cache=cache)
    assert not (tmp_path / "bad.csv").exists()


def test_a_file_from_another_sweep_is_not_mixed_in(tmp_path, base, cache):
    out = tmp_path / "s.csv"
    sweep(base, {"decay": [1.0]}, out=out, progress=False, cache=cache)
    with pytest.raises(ValueError, match="holds another sweep"):
        sweep(base, {"noise_magnitude": [0.1], "noise_kind": ["constant"]}, out=out, progress=False, cache=cache)


def test_architecture_is_a_sweep_parameter(tmp_path, base, cache):
    grid = {"architecture": ["two_level", "three-level"], "tracking_gains": [[40, 70, 50, 12]], "decay": [3.0]}
    out = tmp_path / "arch.csv"
    res = sweep(base, grid, out=out, progress=False, cache=cache)
    assert res.computed == 2 and res.failed == 0
    df = load_sweep(out).set_index("architecture")
    assert list(load_sweep(out).columns).count("architecture") == 1
    assert sorted(df.index) == ["three-level", "two-level"]
    assert np.isnan(df.loc["two-level", "max_tracking_error"]) and df.loc["three-level", "max_tracking_error"] > 0
    assert check_sample(base, out, n=1, keys=[df.loc["two-level", "run_key"]]).passed


@pytest.mark.parametrize(
    "start, grid",
    [
        ("three_level", {"architecture": ["two-level", "three-level"]}),  # the scenario's tracking_poles
        ("two_level", {"architecture": ["two-level", "three-level"], "tracking_poles": [[-2, -2]]}),
        ("three_level", {"architecture": ["two-level", "three-level"], "tracking_gains": [[4, 4]]}),
    ],
)
def test_architecture_sweeps_with_tracking_poles(tmp_path, cache, start, grid):
    # the two-level runs dropped the swept gains and xi_d0 but not tracking_poles: every two-level row of a
    # sweep over a scenario with poles (every gallery scenario) was an error; swept gains clashed with poles
    sc = load_scenarios("unicycle")[start].with_changes(t_span=[0.0, 2.0])
    res = sweep(sc, grid, out=tmp_path / "arch.csv", progress=False, cache=cache)
    df = load_sweep(tmp_path / "arch.csv")
    assert res.failed == 0 and sorted(df["architecture"]) == ["three-level", "two-level"], df["message"].tolist()
    assert (df["status"] == "ok").all()


def test_two_sweeps_never_write_one_file_at_once(tmp_path, base, cache):
    from hierflat.sweeps import _Sheet

    holder = _Sheet(tmp_path / "busy.csv")
    holder.open()  # as a running sweep holds it
    try:
        with pytest.raises(RuntimeError, match="another sweep is writing"):
            sweep(base, {"decay": [1.0]}, out=tmp_path / "busy.csv", progress=False, cache=cache)
    finally:
        holder.close()
    assert sweep(base, {"decay": [1.0]}, out=tmp_path / "busy.csv", progress=False, cache=cache).computed == 1


def test_sweep_results_match_a_tight_reference_solution(tmp_path, base, cache):
    """The sweep's integrator (the compiled batch) against scipy DOP853 at rtol 1e-11, on a sample of rows."""
    grid = {"decay": [1.0, 3.0], "K": ["synthesize"], "noise_kind": ["uniform"], "noise_magnitude": [0.0, 0.2],
            "noise_rate": [10.0], "seed": [4], "x0_perturbation": [0.1], "x0_seed": [7]}  # fmt: skip
    out = tmp_path / "acc.csv"
    sweep(base, grid, out=out, progress=False, cache=cache)
    check = check_sample(base, out, n=3, seed=1)
    assert len(check.run_keys) == 3
    assert check.passed, str(check)
    assert check.max_final_error_deviation < 1e-6 and check.max_max_error_deviation < 1e-6


def test_random_samples_are_reproducible(base):
    grid = {"decay": {"uniform": [1.0, 5.0]}, "noise_kind": ["constant", "uniform"],
            "noise_magnitude": {"loguniform": [1e-3, 0.5]}, "seed": {"randint": [0, 3]}}  # fmt: skip
    a = expand_grid(base, grid, samples=20, seed=5)
    b = expand_grid(base, grid, samples=20, seed=5)
    c = expand_grid(base, grid, samples=20, seed=6)
    assert a == b and a != c and len(a) == 20
    assert all(1.0 <= p["decay"] <= 5.0 and 1e-3 <= p["noise_magnitude"] <= 0.5 for _, p in a)
    assert len(expand_grid(base, {"noise_kind": ["constant", "uniform"]}, samples=30)) == 2  # repeats collapse
    with pytest.raises(ValueError, match="samples needs a grid"):
        expand_grid(base, None, samples=3)


def test_cli_and_plot(tmp_path, capsys):
    out = tmp_path / "cli.csv"
    argv = ["paper_quadrotor", "--scenario", "two_level", "--grid", "t_span=[[0, 3]]", "--grid", "decay=1,3",
            "--grid", "noise_kind=constant", "--grid", "noise_magnitude=0:0.2:3", "--out", str(out),
            "--quiet"]  # fmt: skip
    assert cli_sweep(argv) == 0
    assert "6 runs" in capsys.readouterr().out
    assert len(load_sweep(out)) == 6
    png = tmp_path / "map.png"
    assert cli_plot([str(out), "--out", str(png)]) == 0
    assert png.stat().st_size > 1000
    fig = plot_sweep(out, x="decay", y="noise_magnitude")
    assert len(fig.axes) >= 2
    assert cli_sweep(["paper_quadrotor", "--grid", "decay=1"]) == 2  # two scenarios in the file: say which
    assert "holds 2 scenarios" in capsys.readouterr().err
    capsys.readouterr()
    assert cli_plot([str(tmp_path / "missing.csv")]) == 2
    err = capsys.readouterr().err
    assert "missing.csv" in err and "\n  fix: check that the sweep file" in err
    assert cli_plot([str(out), "--out", str(tmp_path / "no" / "such" / "folder.png")]) == 2
    err = capsys.readouterr().err
    assert "folder.png" in err and "fix: write the figure into a folder that exists" in err
    assert cli_plot([str(out), "--x", "nonexistent"]) == 2
    assert "no column 'nonexistent'" in capsys.readouterr().err
    assert parse_grid(["decay=1,3", "noise_magnitude=0:0.2:3", "noise_kind=uniform"]) == {
        "decay": [1, 3], "noise_magnitude": [0.0, 0.1, 0.2], "noise_kind": ["uniform"]}  # fmt: skip
    with pytest.raises(ValueError, match="expected KEY=V1,V2"):
        parse_grid(["decay"])
    assert Path(out).exists()


def test_sweep_help_lists_every_grid_key_and_each_is_accepted(capsys):
    from hierflat.cli import main
    from hierflat.sweeps.grid import _check_param, grid_keys

    with pytest.raises(SystemExit):
        main(["sweep", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    keys = grid_keys()
    assert {"decay", "K", "noise_magnitude", "x0_offset.<state>", "tracking_gains", "plan"} <= set(keys)
    for k in keys:
        assert k in text
        _check_param(k.replace("<state>", "theta"), None)  # (a listed key is a key)
    with pytest.raises(ValueError, match="cannot be swept"):
        _check_param("model", None)
