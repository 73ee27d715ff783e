"""Section 11 of the quadrotor study: beyond the paper, certified planning through a window and a forest."""

from __future__ import annotations

import numpy as np

from ...planning import Box, InfeasiblePlanError, Via, Workspace, constant_margin, reach_avoid
from ...simulation import simulate
from ..report import Document, fmt
from ._common import Study, save_figures

#: The scene: a wall with a 2 m x 1.8 m window at x = 5 m, then 20 columns (0.5 m square) on a jittered grid.
START, GOAL, HORIZON, START_LEVEL = (0.5, 2.0, 1.0), (19.5, 5.0, 2.5), 40.0, 0.1


def scene(seed: int = 4) -> Workspace:
    rng = np.random.default_rng(seed)
    grid = np.stack(np.meshgrid(np.linspace(9.0, 18.0, 5), np.linspace(1.5, 8.5, 4)), axis=-1).reshape(-1, 2)
    cols = grid + rng.uniform(-0.4, 0.4, grid.shape)
    wall = [Box([5.0, 0.0, 0.0], [5.4, 10.0, 1.2]), Box([5.0, 0.0, 3.0], [5.4, 10.0, 5.0]),
            Box([5.0, 0.0, 1.2], [5.4, 4.0, 3.0]), Box([5.0, 6.0, 1.2], [5.4, 10.0, 3.0])]  # fmt: skip
    trees = [Box([c[0] - 0.25, c[1] - 0.25, 0.0], [c[0] + 0.25, c[1] + 0.25, 5.0]) for c in cols]
    return Workspace([0, 0, 0], [20, 10, 5], obstacles=wall + trees, names=("x", "y", "z"))


def obstacles_section(doc: Document, summary: dict, s: Study) -> None:
    """Plan through the scene with the bound (7) as a margin, fly it on the full model, compare a constant tube."""
    import matplotlib.pyplot as plt

    built = s.two.with_changes(K=None, R="min_gamma", decay=6.0).build(s.cache)
    ctl = built.controller
    sf = ctl.simulation_function
    ws = scene()
    window = Via(Box([4.5, 4.2, 1.4], [5.9, 5.8, 2.8]), window=(5.0, 15.0))
    rap = reach_avoid(ws, START, GOAL, 0.0, HORIZON, bound=sf, start_value=START_LEVEL, via=[window])
    x0 = np.r_[START, np.zeros(9), 9.81, 0.0]  # hover at the plan's start with zero yaw (full model = design)
    res = simulate(built.plant, ctl.with_plan(rap), x0, (0.0, HORIZON), t_eval=4001)
    chk = rap.check(res)
    tube = max(START_LEVEL, rap.margin.limit(rap.speed_limit))
    try:
        const = reach_avoid(ws, START, GOAL, 0.0, HORIZON, bound=constant_margin(tube), via=[window],
                            max_speed=rap.speed_limit)  # fmt: skip
        const_txt = f"certified clearance {const.certified_clearance:.3g}, {const.plan.pieces} pieces"
    except InfeasiblePlanError as exc:
        const, const_txt = None, f"no plan ({str(exc).split(';')[0]})"
    plan_s = sum(v for k, v in rap.timings.items() if k != "cell")
    summary["obstacles"] = {
        "design": {"decay": sf.decay, "gamma_gain": sf.gamma_gain, "K": "synthesized", "R": "min_gamma"},
        "obstacles": len(ws.obstacles), "planning_seconds": plan_s, "pieces": rap.plan.pieces,
        "speed_limit": rap.speed_limit, "speed_bound": rap.speed_bound, "margin_start": rap.margin_start,
        "margin_end": rap.margin_end, "certified_clearance": rap.certified_clearance,
        "flight": {"status": res.status.value, "min_distance": chk.min_distance, "max_error": chk.max_error,
                   "within_margin": chk.within_margin, "touched": chk.touched},
        "constant_tube": {"radius": tube, "result": const_txt},
    }  # fmt: skip
    doc.h(1, "11. Beyond the paper: certified planning through a window and a forest")
    doc.p(
        "The bound (7) is a distance the plant's position never exceeds from the plan, so a plan that keeps every "
        "obstacle farther than it keeps the vehicle off them. `hierflat.planning.reach_avoid` plans in the "
        "abstraction with that margin — the bound's decaying form, here for every start with V(z0, ξ0) ≤ "
        f"{START_LEVEL:g}, under a speed limit that fixes γ(‖v‖∞) — through a wall's window (a via region, "
        "between 5 and 15 s) and a forest of 20 columns, and returns the plan with its clearance verified (a "
        "sound lower bound between grid points). The design is hierflat's (λ = 6, K synthesized, eq. (6)'s R: "
        f"γ = {sf.gamma_gain:.3g} ‖v‖); the flight is on the full model from hover with zero yaw, where it equals "
        "the design model, so the bound (7) covers it."
    )
    doc.table(
        ["planning (s)", "pieces", "speed bound (m/s)", "margin start → end (m)", "certified clearance (m)",
         "flight: closest approach (m)", "max ‖y − η‖ (m)", "within the margin", "touched"],
        [[fmt(plan_s), rap.plan.pieces, fmt(rap.speed_bound), f"{rap.margin_start:.3g} → {rap.margin_end:.3g}",
          fmt(rap.certified_clearance), fmt(chk.min_distance), fmt(chk.max_error), fmt(chk.within_margin),
          fmt(chk.touched)]],
    )  # fmt: skip
    doc.p(
        f"A constant tube of the same certificate (the bound (7) itself, {tube:.3g} m, the same speed limit): "
        f"{const_txt}. `python benchmarks/bench_reach_avoid.py` flies 1,000 random certified starts through this "
        "scene and 20 unseen random forests."
    )
    fig = rap.plot([res])
    png = save_figures(fig, s, "reach_avoid")
    plt.close(fig)
    html = rap.to_html(s.out / "reach_avoid.html", [res])
    doc.img(png, "The plan through the window and the forest, its certified tube (rings) and the flight")
    doc.p(f"Interactive 3-D view (plotly, rotate and zoom): `{html.split('/')[-1]}`, beside this report.")
