"""A controller of the user's own through a sweep: ``sweep(..., controller=factory)``, in this process and in
worker processes, row for row what ``hierflat.simulate`` gives for the same controller."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import yaml

import hierflat
from hierflat.noise import ConstantBias
from hierflat.scenario import Scenario
from hierflat.sweeps import SweepFileError, cli_sweep, expand_grid, load_sweep, sweep

#: The shipped flexible joint (Spong 1987) moving its link from 0 to 0.5 rad over 4 s.
JOINT = {
    "model": "flexible_joint",
    "architecture": "two-level",
    "decay": 1.0,
    "x0": [0.0, 0.0, 0.0, 0.0],
    "t_span": [0.0, 4.0],
    "plan": {"kind": "straight_line", "z0": [0.0], "zf": [0.5]},
    "solver": {"method": "auto", "rtol": 1e-6, "atol": 1e-8, "t_eval": 41},
}
GRID = {
    "model_params": [{"stiffness": 10.0}, {"stiffness": 20.0}],
    "x0_offset.q1": [0.0, 0.1],
    "noise_kind": ["constant"],
    "noise_magnitude": [0.0, 0.01],
}


class JointPID:
    """A PID written as a user would: proportional and derivative action on the motor (collocated), integral
    action on the link angle's error, so the link settles at ``target``."""

    n_states = 1

    def __init__(self, target: float, kp: float = 10.0, kd: float = 4.0, ki: float = 3.0):
        self.target, self.kp, self.kd, self.ki = target, kp, kd, ki

    def initial_state(self, x):
        return np.zeros(1)

    def output(self, t, x, c):
        return np.array([-self.kp * (x[2] - self.target) - self.kd * x[3] - self.ki * c[0]])

    def derivative(self, t, x, c):
        return np.array([x[0] - self.target])

    def reference(self, t):
        return np.array([self.target])


def pid(built):
    """The sweep's factory: a PID to the end point of the design's plan."""
    return JointPID(target=float(built.scenario.plan["zf"][0]))


@pytest.fixture(scope="module")
def base():
    return Scenario.from_dict("joint", JOINT)


@pytest.fixture(scope="module")
def cache():
    return {}


@pytest.fixture(scope="module")
def here(base, cache, tmp_path_factory):
    """The grid swept in this process with the PID."""
    out = tmp_path_factory.mktemp("here") / "pid.csv"
    res = sweep(base, GRID, out=out, controller=pid, executor="batch", progress=False, cache=cache)
    assert res.runs == res.computed == 8 and res.failed == 0
    return out


def rows_of(path, drop=("wall_time",)):
    """run_key -> row (without the wall time); every key once."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len({r["run_key"] for r in rows}) == len(rows)
    return {r["run_key"]: {k: v for k, v in r.items() if k not in drop} for r in rows}


def test_each_row_is_what_simulate_gives_for_the_same_controller(base, cache, here):
    df = load_sweep(here)
    assert len(df) == 8 and set(df["status"]) == {"ok"}
    assert set(df["architecture"]) == {"JointPID"}
    assert df["bound"].isna().all() and not df["bound_held"].any()
    assert df["max_tracking_error"].isna().all()
    for _, row in df.iterrows():
        params = json.loads(row["model_params"]) if isinstance(row["model_params"], str) else row["model_params"]
        built = base.with_changes(model_params=params).build(cache)
        x0 = np.array(built.x0[: built.plant.n])
        x0[0] += row["x0_offset.q1"]
        kw = {**built.simulate_kwargs, "noise": ConstantBias(row["noise_magnitude"])}
        ref = hierflat.simulate(built.plant, pid(built), x0, built.t_span, **kw)
        assert ref.ok and row["status"] == ref.status.value
        assert row["final_error"] == ref.final_output_error and row["max_error"] == ref.max_output_error
        assert row["t_stop"] == ref.t_stop and row["rhs_evaluations"] == ref.rhs_evaluations
        assert row["peak_u"] == np.max(np.abs(ref.w[:, 0]))
        for i, nm in enumerate(built.plant.state_names):
            assert row[f"peak_abs_{nm}"] == np.max(np.abs(ref.x[:, i]))
    # the runs differ: the stiffness, the start offset and the bias each change the numbers
    assert df["final_error"].nunique() == 8
    # the error is |q1 - 0.5|: at least its start value, and the PID brings the link close to the end point
    assert (df["max_error"] >= 0.5 - df["x0_offset.q1"] - 1e-12).all()
    assert (df["final_error"] < 0.3 * df["max_error"]).all()


def test_worker_processes_give_the_same_rows(base, here, tmp_path):
    there = tmp_path / "there.csv"
    res = sweep(base, GRID, out=there, controller=pid, executor="processes", workers=2, chunk_size=2,
                progress=False)  # fmt: skip
    assert res.computed == 8 and res.failed == 0 and res.executor == "processes"
    assert rows_of(there) == rows_of(here)
    # a finished sweep resumes with nothing to do
    again = sweep(base, GRID, out=there, controller=pid, executor="processes", progress=False)
    assert again.skipped == 8 and again.computed == 0


def test_the_run_keys_name_the_controller(base, here, tmp_path):
    mine = [k for k, _ in expand_grid(base, GRID, controller=pid)]
    theirs = [k for k, _ in expand_grid(base, GRID)]
    assert mine == list(rows_of(here)) and not set(mine) & set(theirs)
    # a file of the hierarchy's rows is not resumed as the PID's (nor the PID's as the hierarchy's)
    hier = tmp_path / "hierarchy.csv"
    sweep(base, {"x0_offset.q1": [0.0]}, out=hier, executor="batch", progress=False)
    before = hier.read_bytes()
    with pytest.raises(SweepFileError, match="another controller"):
        sweep(base, {"x0_offset.q1": [0.0]}, out=hier, controller=pid, executor="batch", progress=False)
    assert hier.read_bytes() == before
    with pytest.raises(SweepFileError, match="another controller"):
        sweep(base, GRID, out=here, executor="batch", progress=False)


def test_a_lambda_or_a_closure_is_refused_before_any_run(base, tmp_path):
    out = tmp_path / "never.csv"
    with pytest.raises(TypeError, match="got a lambda .* cannot be pickled for the sweep's worker processes"):
        sweep(base, GRID, out=out, controller=lambda built: JointPID(0.5), progress=False)

    def local(built):
        return JointPID(0.5)

    with pytest.raises(TypeError, match="defined inside a function"):
        sweep(base, GRID, out=out, controller=local, executor="processes", progress=False)
    import functools

    with pytest.raises(TypeError, match="module-level function or class"):
        sweep(base, GRID, out=out, controller=functools.partial(JointPID, 0.5), progress=False)
    assert not out.exists()
    with pytest.raises(ValueError, match="solver.method: compiled"):
        compiled = base.with_changes(solver={**JOINT["solver"], "method": "compiled"})
        sweep(compiled, GRID, out=out, controller=pid, progress=False)
    assert not out.exists()


def no_gains(built):
    """A factory that cannot make a controller for a design."""
    raise ValueError(f"no PID gains for the stiffness {built.scenario.model_params['stiffness']}")


def test_a_factory_that_fails_gives_error_rows(base, cache, tmp_path):
    out = tmp_path / "failing.csv"
    res = sweep(base, {"model_params": GRID["model_params"], "x0_offset.q1": [0.0, 0.1]}, out=out,
                controller=no_gains, executor="batch", progress=False, cache=cache)  # fmt: skip
    assert res.computed == 4 and res.failed == 4
    df = load_sweep(out)
    assert set(df["status"]) == {"error"} and set(df["error_type"]) == {"ValueError"}
    assert sorted(set(df["message"])) == ["ValueError: no PID gains for the stiffness 10.0",
                                          "ValueError: no PID gains for the stiffness 20.0"]  # fmt: skip
    # a class is a factory as well: JointPID(built) makes a PID whose target is no number, so its runs fail
    out2 = tmp_path / "class.csv"
    res2 = sweep(base, {"x0_offset.q1": [0.0]}, out=out2, controller=JointPID, executor="batch", progress=False,
                 cache=cache)  # fmt: skip
    assert res2.failed == 1 and load_sweep(out2)["status"].tolist() == ["error"]


def test_the_command_line_takes_the_controller_behind_allow_import(base, here, tmp_path, capsys):
    path = tmp_path / "joint.yaml"
    path.write_text(yaml.safe_dump({"scenarios": {"joint": JOINT}}), encoding="utf-8")
    out = tmp_path / "cli.csv"
    args = [str(path), "-o", str(out), "--quiet"]
    for k, v in GRID.items():
        args += ["--grid", f"{k}={json.dumps(v)}"]
    assert cli_sweep([*args, "--controller", f"{__name__}:pid"]) == 2
    assert "add --allow-import" in capsys.readouterr().err and not out.exists()
    assert cli_sweep([*args, "--controller", "os:system", "--allow-import"]) == 2
    assert "standard library" in capsys.readouterr().err and not out.exists()
    assert cli_sweep([*args, "--controller", f"{__name__}:nothing", "--allow-import"]) == 2
    assert "has nothing named 'nothing'" in capsys.readouterr().err and not out.exists()
    assert cli_sweep([*args, "--controller", f"{__name__}:pid", "--allow-import"]) == 0
    assert rows_of(out) == rows_of(here)


def test_a_dask_cluster_gives_the_same_rows(base, here, tmp_path):
    distributed = pytest.importorskip("distributed")
    out = tmp_path / "dask.csv"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:  # fmt: skip
        res = sweep(base, GRID, out=out, controller=pid, scheduler=cluster.scheduler_address, chunk_size=2,
                    progress=False)  # fmt: skip
    assert res.executor == "dask" and res.computed == 8 and res.failed == 0
    assert rows_of(out) == rows_of(here)
