"""Benchmark: certified reach-avoid planning (times, certificates on unseen fields, 1,000 flights).

Prints, on this machine:

1. planning times (median of 5): the quadrotor through a window and a forest of 20 columns (3-D), the
   unicycle maze (2-D), and random 2-D fields; each with its certified clearance;
2. unseen random obstacle fields for the unicycle (2-D) and the quadrotor (3-D forests): how many are
   planned, and the smallest certified clearance (every returned plan must have one >= 0);
3. 1,000 flights per system from random starts inside the certified set (V(z0, T(x0)) <= the level the
   margin covers), on the plant with the compiled engine: how many stayed within the margin, how many
   touched an obstacle, and the closest approach.

Timings are printed, never asserted.  Run:  python benchmarks/bench_reach_avoid.py [--runs N] [--quick]
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import time
from pathlib import Path

import numpy as np

import hierflat as hf
from hierflat.planning import Box, InfeasiblePlanError, Workspace, reach_avoid
from hierflat.scenario import load_scenarios

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "reach_avoid.py"


def _example():
    spec = importlib.util.spec_from_file_location("reach_avoid_example", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def timed(fn, repeats):
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def quad_setup(seed=4, columns=20, jitter=0.4):
    sc = load_scenarios("paper_quadrotor")["two_level"].with_changes(K=None, R="min_gamma", decay=6.0)
    b = sc.build()
    rng = np.random.default_rng(seed)
    nx = 5
    ny = columns // nx
    grid = np.stack(np.meshgrid(np.linspace(9.0, 18.0, nx), np.linspace(1.5, 8.5, ny)), axis=-1).reshape(-1, 2)
    cols = grid + rng.uniform(-jitter, jitter, grid.shape)
    wall = [Box([5.0, 0.0, 0.0], [5.4, 10.0, 1.2]), Box([5.0, 0.0, 3.0], [5.4, 10.0, 5.0]),
            Box([5.0, 0.0, 1.2], [5.4, 4.0, 3.0]), Box([5.0, 6.0, 1.2], [5.4, 10.0, 3.0])]  # fmt: skip
    trees = [Box([c[0] - 0.25, c[1] - 0.25, 0.0], [c[0] + 0.25, c[1] + 0.25, 5.0]) for c in cols]
    return b, Workspace([0, 0, 0], [20, 10, 5], obstacles=wall + trees, names=("x", "y", "z"))


def unicycle_setup():
    b = load_scenarios("unicycle")["two_level"].with_changes(decay=3.0).build()
    ws = Workspace([-2, -4], [12, 8], names=("x", "y"),
                   obstacles=[Box([3, -4], [4, 3]), Box([7, -4], [8, 3.4]), Box([7, 4.6], [8, 8]),
                              hf.planning.Ball([10, -1], 0.8)])  # fmt: skip
    return b, ws


def planning_times(repeats: int) -> None:
    print(f"1. planning times (median of {repeats})")
    b, ws = quad_setup()
    ctl = b.controller
    from hierflat.planning import Via

    window = Via(Box([4.5, 4.2, 1.4], [5.9, 5.8, 2.8]), window=(5.0, 15.0))
    start, goal = np.array([0.5, 2.0, 1.0]), np.array([19.5, 5.0, 2.5])
    t, r = timed(lambda: reach_avoid(ws, start, goal, 0.0, 40.0, bound=ctl.simulation_function, start_value=0.1,
                                     via=[window]), repeats)  # fmt: skip
    print(f"   quadrotor, window + forest of 20 columns (3-D): {t:.2f} s; {r.summary()}")
    t, r = timed(lambda: reach_avoid(ws, start, goal, 0.0, 40.0, bound=ctl.simulation_function, start_value=0.1),
                 repeats)  # fmt: skip
    print(f"   quadrotor, forest only (no via): {t:.2f} s; certified clearance {r.certified_clearance:.3g}")
    bu, wsu = unicycle_setup()
    x0 = np.array(bu.x0)
    v0 = x0[3] * np.array([np.cos(x0[2]), np.sin(x0[2])])
    t, r = timed(lambda: reach_avoid(wsu, x0[:2], [10, 5], 0.0, 20.0, bound=bu.controller.simulation_function,
                                     start_value=0.9, start_velocity=v0, goal_velocity=v0), repeats)  # fmt: skip
    print(f"   unicycle maze (2-D): {t:.2f} s; {r.summary()}")


def _random_field_2d(rng, n):
    obs = []
    while len(obs) < n:
        c = rng.uniform([1.5, -3.0], [9.5, 7.0])
        if all(np.linalg.norm(c - o) > 1.6 for o in obs) and np.linalg.norm(c - [0.3, -0.2]) > 1.5 and \
                np.linalg.norm(c - [10, 5]) > 1.5:  # fmt: skip
            obs.append(c)
    return [Box(c - 0.35, c + 0.35) if k % 2 else hf.planning.Ball(c, 0.35) for k, c in enumerate(obs)]


def unseen_fields(n_fields: int) -> None:
    print(f"\n2. unseen random fields ({n_fields} per system)")
    bu, _ = unicycle_setup()
    x0 = np.array(bu.x0)
    v0 = x0[3] * np.array([np.cos(x0[2]), np.sin(x0[2])])
    sf = bu.controller.simulation_function
    rng = np.random.default_rng(2026)
    got, cl, refused, times = 0, [], 0, []
    for _ in range(n_fields):
        ws = Workspace([-2, -4], [12, 8], obstacles=_random_field_2d(rng, 12), names=("x", "y"))
        t0 = time.perf_counter()
        try:
            r = reach_avoid(ws, x0[:2], [10, 5], 0.0, 20.0, bound=sf, start_value=0.3, start_velocity=v0,
                            goal_velocity=v0)  # fmt: skip
            got += 1
            cl.append(r.certified_clearance)
        except InfeasiblePlanError:
            refused += 1
        times.append(time.perf_counter() - t0)
    print(
        f"   unicycle, 12 obstacles each: {got} planned, {refused} refused (InfeasiblePlanError); smallest "
        f"certified clearance {min(cl):.3g} (>= 0: {min(cl) >= 0}); median time {statistics.median(times):.2f} s"
    )
    got, cl, refused, times = 0, [], 0, []
    for seed in range(n_fields):
        b, ws = quad_setup(seed=100 + seed, jitter=0.6)
        t0 = time.perf_counter()
        try:
            r = reach_avoid(ws, [0.5, 2.0, 1.0], [19.5, 5.0, 2.5], 0.0, 40.0, bound=b.controller.simulation_function,
                            start_value=0.1)  # fmt: skip
            got += 1
            cl.append(r.certified_clearance)
        except InfeasiblePlanError:
            refused += 1
        times.append(time.perf_counter() - t0)
    print(
        f"   quadrotor, window wall + 20 columns each: {got} planned, {refused} refused; smallest certified "
        f"clearance {min(cl):.3g} (>= 0: {min(cl) >= 0}); median time {statistics.median(times):.2f} s"
    )


def _fly_many(label, plant, ctl, plan, sample, level, runs, t_span, rng):
    sf = ctl.simulation_function
    z0 = plan.plan.z(plan.plan.t0)
    flown = within = touched = tried = 0
    closest = np.inf
    t0 = time.perf_counter()
    while flown < runs:
        tried += 1
        x0 = sample(rng)
        if sf.value(z0, ctl.bound_start(x0)) > level:
            continue
        res = hf.simulate(plant, ctl, x0, t_span, t_eval=int(100 * (t_span[1] - t_span[0])) + 1)
        chk = plan.check(res)
        flown += 1
        within += chk.within_margin and res.ok
        touched += chk.touched
        closest = min(closest, chk.min_distance)
    print(
        f"   {label}: {flown} flights ({tried - flown} sampled starts outside V <= {level:g} skipped) in "
        f"{time.perf_counter() - t0:.1f} s: {within}/{flown} within the margin, {touched} touched an obstacle; "
        f"closest approach {closest:.3g} (certified clearance beyond the margin {plan.certified_clearance:.3g})"
    )


def flights(runs: int) -> None:
    print(f"\n3. {runs} flights per system from random starts inside the certified set (compiled engine)")
    rng = np.random.default_rng(7)
    bu, wsu = unicycle_setup()
    x0 = np.array(bu.x0)
    v0 = x0[3] * np.array([np.cos(x0[2]), np.sin(x0[2])])
    level = 0.3
    ru = reach_avoid(wsu, x0[:2], [10, 5], 0.0, 20.0, bound=bu.controller.simulation_function, start_value=level,
                     start_velocity=v0, goal_velocity=v0)  # fmt: skip
    spread_u = np.array([0.3, 0.3, 0.3, 0.2])
    _fly_many("unicycle maze", bu.plant, bu.controller.with_plan(ru), ru,
              lambda g: x0 + g.uniform(-1, 1, x0.size) * spread_u, level, runs, (0.0, 20.0), rng)  # fmt: skip
    b, ws = quad_setup()
    level = 0.1
    start, goal = np.array([0.5, 2.0, 1.0]), np.array([19.5, 5.0, 2.5])
    rq = reach_avoid(ws, start, goal, 0.0, 40.0, bound=b.controller.simulation_function, start_value=level)
    hover = np.r_[start, np.zeros(9), 9.81, 0.0]
    # perturb everything but the yaw (phi, phi_dot stay 0: there the full model (13) equals the design model)
    spread = np.array([0.1, 0.1, 0.1, 0.0, 0.02, 0.02, 0.05, 0.05, 0.05, 0.0, 0.05, 0.05, 0.3, 0.3])
    _fly_many("quadrotor window + forest (full model)", b.plant, b.controller.with_plan(rq), rq,
              lambda g: hover + g.uniform(-1, 1, hover.size) * spread, level, runs, (0.0, 40.0), rng)  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=1000, help="flights per system (default 1000)")
    ap.add_argument("--quick", action="store_true", help="fewer repeats, fields and flights")
    args = ap.parse_args()
    planning_times(2 if args.quick else 5)
    unseen_fields(3 if args.quick else 20)
    flights(50 if args.quick else args.runs)


if __name__ == "__main__":
    main()
