"""Certified reach-avoid planning: clearance checked independently, infeasible requests, the plant flies it."""

import numpy as np
import pytest

import hierflat as hf
from hierflat.planning import (
    Ball,
    Box,
    InfeasiblePlanError,
    Via,
    Workspace,
    constant_margin,
    design_margin,
    reach_avoid,
)
from hierflat.scenario import load_scenarios


def _dense_check(r, n=60_001):
    """Clearance minus margin on a dense grid, and the sampled speed against the certified bound."""
    t = np.linspace(r.plan.t0, r.plan.tf, n)
    z = r.plan.z(t)
    gap = r.workspace.clearance(z) - r.margin_at(t)
    speed = np.linalg.norm(r.plan.v(t), axis=1)
    return float(np.min(gap)), float(np.max(speed))


def _field(seed, n, dim):
    rng = np.random.default_rng(seed)
    obs = []
    while len(obs) < n:
        c = rng.uniform([2.0, 1.0], [18.0, 9.0])
        if all(np.linalg.norm(c - o[0]) > 1.7 for o in obs):
            r = rng.uniform(0.2, 0.45)
            obs.append((c, r))
    if dim == 2:
        shapes = [Ball(c, r) if k % 2 else Box(c - r, c + r) for k, (c, r) in enumerate(obs)]
        return Workspace([0, 0], [20, 10], obstacles=shapes)
    return Workspace([0, 0, 0], [20, 10, 4], obstacles=[Box([*(c - r), 0.0], [*(c + r), 4.0]) for c, r in obs])


@pytest.mark.parametrize("seed", [11, 12, 13])
def test_plans_on_unseen_random_fields_keep_their_certified_clearance(seed):
    ws = _field(seed, 14, 2)
    r = reach_avoid(ws, [0.5, 5.0], [19.5, 5.0], 0.0, 25.0, bound=0.3)
    assert r.certified_clearance >= 0.0
    gap, vmax = _dense_check(r)
    assert gap >= r.certified_clearance - 1e-9  # the certificate is a lower bound on the dense minimum
    assert gap >= 0.0
    assert vmax <= r.speed_bound <= r.speed_limit * (1 + 1e-6)
    assert np.allclose(r.plan.z(0.0), [0.5, 5.0]) and np.allclose(r.plan.z(25.0), [19.5, 5.0])
    assert np.allclose(r.plan.v(0.0), 0.0, atol=1e-7) and np.allclose(r.plan.v(25.0), 0.0, atol=1e-7)
    assert r.plan.continuity >= 3


def test_a_forest_of_columns_in_3d_is_crossed_with_the_margin():
    ws = _field(5, 20, 3)
    r = reach_avoid(ws, [0.5, 5.0, 1.5], [19.5, 5.0, 2.0], 0.0, 20.0, bound=0.35)
    gap, vmax = _dense_check(r)
    assert r.certified_clearance >= 0.0 and gap >= r.certified_clearance - 1e-9
    assert vmax <= r.speed_bound


def test_a_decaying_bound_plans_where_a_constant_tube_of_the_same_certificate_cannot():
    # a gap 1.0 wide near the goal: the bound (7) starts at V0 = 0.8 (too wide for it) and decays to γ ≈ 0.36
    sf = hf.simulation_function(hf.LinearSystem.brunovsky([2, 2]), decay=5.0)
    ws = Workspace([0, 0], [20, 6], obstacles=[Box([15, 0], [16, 2.5]), Box([15, 3.5], [16, 6])])
    m = design_margin(sf, start_value=0.8)
    r = reach_avoid(ws, [1.0, 3.0], [19.0, 3.0], 0.0, 20.0, bound=m, max_speed=1.6)
    assert r.margin_start == pytest.approx(0.8, rel=1e-6) and r.margin_end < 0.5
    assert _dense_check(r)[0] >= 0.0
    sup = max(0.8, float(m.limit(r.speed_limit)))  # the constant bound (7): max{V0, γ}
    with pytest.raises(InfeasiblePlanError, match="no path"):
        reach_avoid(ws, [1.0, 3.0], [19.0, 3.0], 0.0, 20.0, bound=constant_margin(sup), max_speed=1.6)


def test_via_regions_are_visited_inside_their_windows_with_the_margin():
    ws = Workspace([0, 0], [20, 10], obstacles=[Box([9, 0], [11, 6])])
    region = Ball([15.0, 8.0], 1.2)
    r = reach_avoid(ws, [1, 1], [19, 1], 0.0, 30.0, bound=0.3, via=[Via(region, window=(12.0, 18.0))])
    t = np.linspace(12.0, 18.0, 6001)
    depth = -region.clearance(r.plan.z(t)) - r.margin_at(t)  # inside the region by at least the margin
    assert np.max(depth) >= 0.0
    assert _dense_check(r)[0] >= 0.0


def test_infeasible_requests_say_why_and_what_would_help():
    ws = Workspace([0, 0], [10, 10], obstacles=[Box([4, 0], [5, 10])])  # a wall across the workspace
    with pytest.raises(InfeasiblePlanError, match="no path .* keeps the margin.*To fix"):
        reach_avoid(ws, [1, 5], [9, 5], 0, 10, bound=0.2)
    ws2 = Workspace([0, 0], [10, 10], obstacles=[Ball([5, 5], 1.0)])
    with pytest.raises(InfeasiblePlanError, match="start .* is inside"):
        reach_avoid(ws2, [5, 5.5], [9, 9], 0, 10, bound=0.2)
    with pytest.raises(InfeasiblePlanError, match="goal .* closer than the margin 0.5"):
        reach_avoid(ws2, [1, 1], [5, 6.3], 0, 10, bound=0.5)
    with pytest.raises(InfeasiblePlanError, match="speed limit"):
        reach_avoid(ws2, [1, 1], [9, 9], 0, 1.0, bound=0.2, max_speed=2.0)
    with pytest.raises(InfeasiblePlanError, match="window"):
        reach_avoid(ws2, [1, 1], [9, 9], 0, 10, bound=0.2, via=[Via(Ball([8, 2], 1.0), window=(20.0, 30.0))])
    with pytest.raises(TypeError, match="bound must be"):
        reach_avoid(ws2, [1, 1], [9, 9], 0, 10, bound="big")
    with pytest.raises(ValueError, match="xi0"):
        reach_avoid(
            ws2, [1, 1], [9, 9], 0, 10, bound=hf.simulation_function(hf.LinearSystem.brunovsky([1, 1]), decay=1.0)
        )
    with pytest.raises(ValueError, match="2 finite numbers"):
        reach_avoid(ws2, [1, 1, 1], [9, 9], 0, 10, bound=0.2)


@pytest.fixture(scope="module")
def unicycle_maze():
    b = load_scenarios("unicycle")["two_level"].with_changes(decay=3.0).build()
    ctl, x0 = b.controller, np.array(b.x0)
    ws = Workspace([-2, -4], [12, 8], obstacles=[Box([3, -4], [4, 3]), Box([7, 1], [8, 8]), Ball([10, -1], 0.8)],
                   names=("x", "y"))  # fmt: skip
    v0 = 0.5 * np.array([np.cos(0.2), np.sin(0.2)])
    r = reach_avoid(ws, x0[:2], [10, 5], 0.0, 20.0, bound=ctl.simulation_function, xi0=ctl.bound_start(x0),
                    start_velocity=v0, goal_velocity=v0)  # fmt: skip
    return b, r


def test_the_unicycle_flies_its_maze_plan_compiled_within_the_margin(unicycle_maze):
    b, r = unicycle_maze
    ctl = hf.TwoLevelController(b.controller.linearization, b.controller.simulation_function, r.plan)
    x0 = np.array(b.x0)
    res = hf.simulate(b.plant, ctl, x0, (0.0, 20.0), t_eval=4001)
    assert res.ok and res.method.startswith("compiled")
    chk = r.check(res)
    assert chk.within_margin and not chk.touched
    assert chk.min_distance > 0.0
    # the compiled plan (pieces as run-time data) against scipy's DOP853 on the plan's Python evaluation, over
    # its first pieces (the scipy loop is slow)
    assert r.plan.breaks[3] < 6.0
    short = hf.simulate(b.plant, ctl, x0, (0.0, 6.0), t_eval=601)
    ref = hf.simulate(b.plant, ctl, x0, (0.0, 6.0), t_eval=601, method="DOP853", rtol=1e-10, atol=1e-11)
    assert np.max(np.abs(short.x - ref.x)) < 1e-6


def test_random_starts_inside_the_certified_set_never_touch_an_obstacle(unicycle_maze):
    b, _ = unicycle_maze
    ctl0, x_nom = b.controller, np.array(b.x0)
    sf = ctl0.simulation_function
    level = 0.25
    ws = Workspace([-2, -4], [12, 8], obstacles=[Box([3, -4], [4, 3]), Box([7, 1], [8, 8]), Ball([10, -1], 0.8)],
                   names=("x", "y"))  # fmt: skip
    v0 = 0.5 * np.array([np.cos(0.2), np.sin(0.2)])
    r = reach_avoid(ws, x_nom[:2], [10, 5], 0.0, 20.0, bound=sf, start_value=level, start_velocity=v0,
                    goal_velocity=v0)  # fmt: skip
    ctl = hf.TwoLevelController(ctl0.linearization, sf, r.plan)
    rng = np.random.default_rng(7)
    flown = 0
    for _ in range(200):
        x0 = x_nom + rng.uniform(-1, 1, x_nom.size) * [0.15, 0.15, 0.15, 0.1]
        if sf.value(r.plan.z(0.0), ctl.bound_start(x0)) > level:
            continue  # outside the certified set of starts
        res = hf.simulate(b.plant, ctl, x0, (0.0, 20.0), t_eval=2001)
        chk = r.check(res)
        assert res.ok and chk.within_margin and not chk.touched, chk.summary()
        flown += 1
    assert flown >= 30


def test_the_shipped_maze_scenario_plans_flies_and_records_its_clearance(tmp_path):
    import json

    from hierflat.scenario import run_file

    run_file("unicycle_maze", out_dir=tmp_path, names=["two_level"])
    rec = json.loads((tmp_path / "two_level.json").read_text())
    obs = rec["obstacles"]
    assert rec["result"]["status"] == "ok"
    assert obs["certified_clearance"] >= 0.0 and obs["within_margin"] and not obs["touched"]
    assert obs["min_distance"] > obs["margin_end"] > 0.0
    assert "closest approach" in obs["summary"]


def test_obstacles_of_a_straight_line_plan_are_reported_not_certified():
    base = load_scenarios("unicycle")["two_level"]
    sc = base.with_changes(obstacles=[{"ball": {"center": [5.0, 2.5], "radius": 0.5}}])  # on the line's way
    b = sc.build()
    res = b.run()
    from hierflat.scenario.report import clearance_record

    rec = clearance_record(b, res)
    assert rec["certified_clearance"] is None and rec["touched"], rec


@pytest.mark.parametrize(
    "obstacles, match",
    [
        ([{"box": {"lower": [0, 0], "upper": [1]}}], "2 numbers|1 numbers|as lower"),
        ([{"ball": {"center": [0, 0], "radius": -1}}], "positive"),
        ([{"cone": {"apex": [0, 0]}}], "obstacle kind"),
        ([{"polytope": {"A": [[1, 0], [0, 1], [1, 1]], "b": [1, 1, 1]}}], "bounded"),
        ([{"ball": {"center": [0, 0, 0], "radius": 1}}], "3-D"),
        ({"box": {}}, "a list of obstacles"),
    ],
)
def test_bad_obstacles_in_a_scenario_name_the_field(obstacles, match):
    from hierflat.scenario import ScenarioError

    base = load_scenarios("unicycle")["two_level"]
    with pytest.raises(ScenarioError, match=match) as info:
        base.with_changes(obstacles=obstacles).build()
    assert "obstacles" in str(info.value)


def test_a_thin_polytope_spike_is_passed_with_a_certificate_that_agrees_with_the_corridor():
    from hierflat.planning import Polytope

    def triangle(P):
        P = np.asarray(P, float)
        A, b = [], []
        for i in range(3):
            p, q, r = P[i], P[(i + 1) % 3], P[(i + 2) % 3]
            n = np.array([q[1] - p[1], p[0] - q[0]])
            n = -n if n @ (r - p) > 0 else n  # (outward)
            A.append(n)
            b.append(n @ p)
        return Polytope(np.array(A), np.array(b))

    for apex in (4.5, 5.0, 5.5):  # a thin spike whose tip the plan passes just above or beside
        ws = Workspace([0, 0], [10, 10], obstacles=[triangle([[4.6, 0.5], [5.4, 0.5], [5.0, apex]])])
        r = reach_avoid(ws, [1, 5], [9, 5], 0.0, 10.0, bound=0.3)
        assert r.certified_clearance >= 0.0 and _dense_check(r)[0] >= 0.0


def test_the_speed_bound_is_tight_and_a_rest_to_rest_plan_fits_under_a_modest_limit():
    ws = Workspace([0, 0], [12, 4])
    r = reach_avoid(ws, [1, 2], [11, 2], 0.0, 10.0, bound=0.1, max_speed=3.0)
    _, peak = _dense_check(r)
    assert peak <= r.speed_bound <= 1.01 * peak  # (one piece's own velocity control points say 7/2.19 x more)


def test_a_margin_built_for_another_start_time_or_point_is_refused():
    sf = hf.simulation_function(hf.LinearSystem.brunovsky([2, 2]), decay=1.0)
    ws = Workspace([0, 0], [10, 10])
    with pytest.raises(ValueError, match="t0 = 10"):
        reach_avoid(ws, [1, 1], [9, 9], 10.0, 40.0, bound=design_margin(sf, start_value=2.0))
    m = design_margin(sf, xi0=[1.0, 0.0, 1.0, 0.0], z0=[1.0, 1.0])
    with pytest.raises(ValueError, match="plan start"):
        reach_avoid(ws, [2, 2], [9, 9], 0.0, 30.0, bound=m)
    with pytest.raises(ValueError, match="go with bound=SimulationFunction"):
        reach_avoid(ws, [1, 1], [9, 9], 0.0, 30.0, bound=0.3, start_value=1.0)


def test_a_mismatched_plant_gets_a_margin_that_covers_the_robust_bound_of_its_own_plan():
    from hierflat.robust import Region, mismatch_bound

    sc = load_scenarios("pvtol_robust")["mismatch"].with_changes(model_params={"epsilon": 0.0, "gravity": 1.05})
    b = sc.build()
    mb = mismatch_bound(b.controller, b.plant, Region.box(dict(sc.robust["region"])))
    ws = Workspace([-3, -3], [5, 4], obstacles=[Ball([1.0, 0.0], 0.2)], names=("x", "y"))
    r = reach_avoid(ws, [0, 0], [2, 1], 0.0, 10.0, bound=mb, x0=b.x0)
    assert r.robust is not None and r.robust.value <= r.margin_start  # the plan's own robust bound is covered
    assert r.certified_clearance >= 0.0
    res = hf.simulate(b.plant, b.controller.with_plan(r), np.array(b.x0), (0.0, 10.0), t_eval=2001)
    rc = r.robust.check(res)
    assert rc.held and rc.region_held
    chk = r.check(res)
    assert chk.within_margin and not chk.touched
    with pytest.raises(ValueError, match="x0="):
        reach_avoid(ws, [0, 0], [2, 1], 0.0, 10.0, bound=mb)


def test_a_sweep_of_the_maze_records_each_runs_closest_approach(tmp_path):
    import csv

    from hierflat.sweeps import sweep

    out = tmp_path / "maze.csv"
    sweep("unicycle_maze", {"x0_offset.x": {"uniform": [-0.1, 0.1]}, "x0_offset.y": {"uniform": [-0.1, 0.1]}},
          samples=12, out=out, scenario="certified_set", executor="batch", progress=False)  # fmt: skip
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 12
    for r in rows:
        assert r["status"] == "ok", r
        assert float(r["certified_clearance"]) >= 0.0 and r["touched"] == "False"
        assert float(r["min_distance"]) > 0.0 and r["within_margin"] == "True"
