"""Certified planning among obstacles: a unicycle through a 2-D maze, a quadrotor through a window and a forest.

The plant's planned outputs stay within the bound (7) of the plan, and the bound decays from V(z0, ξ0) to
γ(‖v‖∞), so :func:`hierflat.planning.reach_avoid` keeps every obstacle farther from the plan than that
margin at every time, and returns the plan with its verified clearance.  Each plan is then flown on the
plant by the two-level hierarchy and its closest approach printed next to the certified clearance.

Run:  python examples/reach_avoid.py [output folder]     (writes PNG figures and an interactive HTML view)
"""

import sys
import time
from pathlib import Path

import numpy as np

import hierflat as hf
from hierflat.planning import Ball, Box, InfeasiblePlanError, Via, Workspace, constant_margin, reach_avoid
from hierflat.scenario import load_scenarios


def unicycle_maze(out: Path) -> None:
    b = load_scenarios("unicycle")["two_level"].with_changes(decay=3.0).build()
    ctl0, x0 = b.controller, np.array(b.x0)
    sf = ctl0.simulation_function
    # two walls; the second leaves a gap 1.2 m wide at y = 4, met about 12 s into the run
    ws = Workspace([-2, -4], [12, 8], names=("x", "y"),
                   obstacles=[Box([3, -4], [4, 3]), Box([7, -4], [8, 3.4]), Box([7, 4.6], [8, 8]),
                              Ball([10, -1], 0.8)])  # fmt: skip
    v0 = x0[3] * np.array([np.cos(x0[2]), np.sin(x0[2])])  # the unicycle starts moving (v = 0 is singular)
    level = 0.9  # certified for every start with V(z0, xi0) <= 0.9, not only this one
    tic = time.perf_counter()
    r = reach_avoid(ws, x0[:2], [10, 5], 0.0, 20.0, bound=sf, start_value=level, start_velocity=v0,
                    goal_velocity=v0)  # fmt: skip
    print(f"unicycle maze: planned in {time.perf_counter() - tic:.2f} s\n  {r.summary()}")
    ctl = ctl0.with_plan(r)
    res = hf.simulate(b.plant, ctl, x0, (0.0, 20.0), t_eval=4001)
    print(f"  flown ({res.status.value}): {r.check(res).summary()}")
    # the same certificate as a constant tube: the bound (7) itself, max{V0, γ(v)}
    tube = max(r.margin_start, r.margin.limit(r.speed_limit))
    try:
        rc = reach_avoid(ws, x0[:2], [10, 5], 0.0, 20.0, bound=constant_margin(tube), start_velocity=v0,
                         goal_velocity=v0)  # fmt: skip
        print(f"  a constant tube {tube:.3g} of the same certificate: certified clearance {rc.certified_clearance:.3g}")
    except InfeasiblePlanError as exc:
        rc = None
        print(f"  a constant tube {tube:.3g} of the same certificate finds no plan: {str(exc)[:60]}...")
    fig = r.plot([res], constant=rc)
    fig.savefig(out / "reach_avoid_unicycle.png", dpi=110)


def quadrotor_forest(out: Path) -> None:
    sc = load_scenarios("paper_quadrotor")["two_level"].with_changes(K=None, R="min_gamma", decay=6.0)
    b = sc.build()
    ctl0 = b.controller
    sf = ctl0.simulation_function
    rng = np.random.default_rng(4)
    # a forest of 20 columns between x = 9 and 18: a 5 x 4 grid, each column moved at random by up to 0.4 m
    grid = np.stack(np.meshgrid(np.linspace(9.0, 18.0, 5), np.linspace(1.5, 8.5, 4)), axis=-1).reshape(-1, 2)
    columns = grid + rng.uniform(-0.4, 0.4, grid.shape)
    wall = [Box([5.0, 0.0, 0.0], [5.4, 10.0, 1.2]), Box([5.0, 0.0, 3.0], [5.4, 10.0, 5.0]),
            Box([5.0, 0.0, 1.2], [5.4, 4.0, 3.0]), Box([5.0, 6.0, 1.2], [5.4, 10.0, 3.0])]  # a 2 m window  # fmt: skip
    trees = [Box([c[0] - 0.25, c[1] - 0.25, 0.0], [c[0] + 0.25, c[1] + 0.25, 5.0]) for c in columns]
    ws = Workspace([0, 0, 0], [20, 10, 5], obstacles=wall + trees, names=("x", "y", "z"))
    start, goal = np.array([0.5, 2.0, 1.0]), np.array([19.5, 5.0, 2.5])
    x0 = np.r_[start, np.zeros(9), 9.81, 0.0]  # hovering at the plan's start (yaw 0: the full model = the design)
    tic = time.perf_counter()
    window = Via(Box([4.5, 4.2, 1.4], [5.9, 5.8, 2.8]), window=(5.0, 15.0))  # through the window
    r = reach_avoid(ws, start, goal, 0.0, 40.0, bound=sf, xi0=ctl0.bound_start(x0), via=[window])
    print(f"quadrotor window + forest: planned in {time.perf_counter() - tic:.2f} s\n  {r.summary()}")
    ctl = ctl0.with_plan(r)  # the yaw PD loop kept
    res = hf.simulate(b.plant, ctl, x0, (0.0, 40.0), t_eval=4001)
    print(f"  flown on the full model ({res.status.value}): {r.check(res).summary()}")
    r.plot([res]).savefig(out / "reach_avoid_quadrotor.png", dpi=110)
    print(f"  interactive view: {r.to_html(out / 'reach_avoid_quadrotor.html', [res])}")


def main() -> None:
    out = Path(sys.argv[1] if len(sys.argv) > 1 else ".")
    out.mkdir(parents=True, exist_ok=True)
    unicycle_maze(out)
    quadrotor_forest(out)
    print(f"figures in {out.resolve()}")


if __name__ == "__main__":
    main()
