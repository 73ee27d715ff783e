"""Robust bounds from scenario files: the ``robust`` field (hierflat.robust through hierflat.scenario)."""

from __future__ import annotations

import json

import pytest

from hierflat.scenario import ScenarioError, load_scenarios, run_file


def test_the_shipped_robust_scenarios_are_certified_on_their_plants(tmp_path):
    run_file("pvtol_robust", tmp_path, stream=None)
    for name in ("mismatch", "bias", "three_level_gravity"):
        rec = json.loads((tmp_path / f"{name}.json").read_text())
        rob = rec["robust"]
        assert rob["error"] is None and rob["held"] and rob["region_held"], (name, rob)
        assert rec["result"]["max_output_error"] <= rob["bound"]
    assert json.loads((tmp_path / "bias.json").read_text())["robust"]["noise_bound"] == [0.001] * 6
    report = (tmp_path / "report.md").read_text()
    assert report.count("robust bound") == 3 and "the run stayed in the region" in report


def test_the_quadrotor_small_yaw_design_is_certified_on_the_full_model(tmp_path):
    """The paper's pair (full plant, small-yaw design), its yaw PD loop inside the certified loop."""
    run_file("quadrotor_robust", tmp_path, stream=None)
    rob = {n: json.loads((tmp_path / f"{n}.json").read_text())["robust"] for n in ("paper_start", "yaw_offset", "bias")}
    for name, r in rob.items():
        assert r["error"] is None and r["held"] and r["region_held"], (name, r)
        assert 0 < r["decay"] <= 0.5  # the yaw PD (poles -0.5 ± 1.32j) is the slowest chain of the loop
    assert rob["bias"]["noise_bound"] == [1e-4] * 12 and rob["bias"]["bound"] > rob["paper_start"]["bound"]
    assert rob["bias"]["decay"] < rob["paper_start"]["decay"]  # the noise costs decay (N1 K)


def _one(tmp_path, **changes):
    sc = load_scenarios("pvtol_robust")["mismatch"].with_changes(**changes)
    run_file({"scenarios": {"s": sc.to_dict()}}, tmp_path, stream=None)
    return json.loads((tmp_path / "s.json").read_text())["robust"]


def test_a_scenario_disturbance_produces_its_robust_bound(tmp_path):
    rob = _one(tmp_path, disturbance=[0.01, -0.01])
    assert rob["error"] is None and rob["held"] and rob["region_held"], rob
    assert rob["bound"] > _one(tmp_path)["bound"]  # the disturbance's share is in it


def test_what_stops_a_robust_bound_is_recorded_with_the_run(tmp_path):
    rob = _one(tmp_path, noise={"kind": "gaussian", "std": 0.001})
    assert not rob["held"] and "has no bound: give robust.noise_bound" in rob["error"]
    rob = _one(tmp_path, x0=[0.1, -0.1, 0.9, 0.0, 0.0, 0.0, 1.0, 0.0])
    assert not rob["held"] and "the start is outside the region: theta = 0.9" in rob["error"]


@pytest.mark.parametrize(
    "robust, match",
    [
        ({"noise_bound": 0.1}, r"robust\.region: missing required field"),
        ({"region": {"theta": [0.5, -0.5]}}, r"robust\.region\.theta: expected a pair \[lower, upper\]"),
        ({"region": {"theta": [-0.5, 0.5]}, "noise_bound": -1}, r"robust\.noise_bound: expected a number >= 0"),
        ({"region": {"theta": [-0.5, 0.5]}, "margin": 1}, r"robust\.margin: unknown field"),
    ],
)
def test_a_bad_robust_field_is_refused_at_its_path(robust, match):
    with pytest.raises(ScenarioError, match=match):
        load_scenarios("pvtol_robust")["mismatch"].with_changes(robust=robust)


def test_a_sweep_of_a_robust_scenario_has_a_column_per_bound_and_its_assumption(tmp_path):
    from hierflat.sweeps import load_sweep, sweep

    sc = load_scenarios("pvtol_robust")["bias"]
    grid = {"noise_magnitude": [0.001, 0.05], "x0_offset.theta": [0.0, 0.7]}
    sweep(sc, grid, out=tmp_path / "s.csv", progress=False)
    df = load_sweep(tmp_path / "s.csv").set_index(["noise_magnitude", "x0_offset.theta"])
    assert {"robust_bound", "robust_held", "robust_region_held", "robust_error"} <= set(df.columns)
    ok = df.loc[(0.001, 0.0)]
    assert ok["robust_held"] and ok["robust_region_held"] and ok["max_error"] <= ok["robust_bound"]
    outside = df.loc[(0.001, 0.7)]  # a start outside the region: no bound, and the row says which state
    assert not outside["robust_held"] and "theta = 0.75 is 0.05 beyond [-0.7, 0.7]" in outside["robust_error"]
    loud = df.loc[(0.05, 0.0)]  # a noise too large to certify: by how much
    assert not loud["robust_held"] and "(|n_i| <= 0.05) lowers the decay" in loud["robust_error"]
    assert "times this noise would be certified" in loud["robust_error"]
    assert (df["status"] == "ok").all()  # the runs themselves ran: the bound's failures are its own columns
