"""Sections 9-10 of the quadrotor study: beyond the paper (a yaw maneuver, a constrained plan)."""

from __future__ import annotations

import time

import numpy as np
import sympy as sp

from ...controllers import TwoLevelController
from ...models import quadrotor
from ...simulation import simulate
from ..report import Document, fmt
from ._common import Study, run_record, save_figures


def yaw_section(doc: Document, summary: dict, s: Study) -> None:
    import matplotlib.pyplot as plt

    yaw = s.st.yaw_reference
    aux = {"phi": {"gains": [2.0, 1.0], "reference": yaw}}
    cases = {
        "two-level, small-yaw design (paper)": s.two.with_changes(auxiliary=aux),
        "two-level, exact design (full model)": s.two.with_changes(auxiliary=aux, design_model="quadrotor.full"),
        "three-level, small-yaw design (paper)": s.three.with_changes(auxiliary=aux),
        "three-level, exact design (full model)": s.three.with_changes(auxiliary=aux, design_model="quadrotor.full"),
    }
    rows, data, results = [], {}, {}
    for label, sc in cases.items():
        res = sc.build(s.cache).run()
        o = run_record(res, s.st, s.flight)
        results[label] = res
        data[label] = o
        rows.append(
            [
                label,
                o["status"],
                fmt(o["bound"]),
                fmt(o["bound_held"]),
                fmt(o["max_output_error"]),
                fmt(o["late_max_output_error"]),
                fmt(o.get("max_tracking_error")),
                fmt(o.get("late_max_tracking_error")),
            ]
        )
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), layout="constrained")
    styles = ("-", "--", "-", "--")
    colors = ("tab:blue", "tab:blue", "tab:orange", "tab:orange")
    for (label, res), ls, c in zip(results.items(), styles, colors):
        axes[0].semilogy(res.t, np.maximum(res.output_error, 1e-12), ls=ls, color=c, label=label)
        axes[1].plot(res.t, res.state("phi"), ls=ls, color=c)
    axes[0].set_ylabel("‖y − η‖ (m)")
    axes[1].set_ylabel("φ (yaw) (rad)")
    for a in axes:
        a.set_xlabel("t (s)")
        a.grid(alpha=0.3)
    fig.legend(loc="outside lower center", ncols=2, fontsize=8)
    fig.suptitle(f"Yaw step to φ_d = {yaw:g} rad during the paper's flight (the paper's gains)")
    png = save_figures(fig, s, "yaw_maneuver")
    summary["yaw_maneuver"] = {"yaw_reference": yaw, "runs": data}
    doc.h(1, "9. Beyond the paper: a yaw maneuver, where the simplification matters")
    e2s, e2x, e3s, e3x = (data[k] for k in cases)
    doc.p(
        f"The paper's x_e(t0) has zero yaw and its yaw loop holds φ_d = 0, so the small-yaw model is exact in its "
        f"runs. Here the yaw loop steps to φ_d = {yaw:g} rad during the same flight, and each hierarchy runs with the "
        "paper's design on the small-yaw model and with the same gains on the exact dynamic linearization of the "
        "full model (13), which the paper does not use. Late errors are the largest over the second half of the "
        "flight (t ≥ 10 s), after the initial transient."
    )
    doc.table(
        ["run", "status", "bound (7)", "held", "max ‖y−η‖", "late max ‖y−η‖", "max ‖y−y_d‖", "late max ‖y−y_d‖"], rows
    )
    doc.p(
        f"With the exact design the two-level error settles to its ramp lag ({fmt(e2x['late_max_output_error'])}) and "
        f"the three-level tracking error vanishes ({fmt(e3x['late_max_tracking_error'])}); with the small-yaw design "
        "the yaw rotates the thrust direction in a way the controller does not model, which leaves a persistent "
        f"oscillation: late ‖y − η‖ up to {fmt(e2s['late_max_output_error'])} (two-level) and late ‖y − y_d‖ up to "
        f"{fmt(e3s['late_max_tracking_error'])} (three-level). The bound (7) "
        + ("held in every run" if all(d["bound_held"] for d in data.values()) else "did not hold in every run")
        + ", because it is set by the initial error V(z0, ξ0); only with the exact design is it a guarantee during "
        "the maneuver (for the three-level runs, of the reference only)."
    )
    doc.img(png, "Output error and yaw during a yaw step: exact vs small-yaw designs")


def planning_section(doc: Document, summary: dict, s: Study) -> None:
    import matplotlib.pyplot as plt

    from ...planning import bounds_constraint, check_plan, constrained, straight_line, tilt_constraint

    lo, hi, tilt = 5.0, 13.0, 0.3
    base = s.two.with_changes(design_model="quadrotor.full", decay=3.0, K="synthesize", R="min_gamma")
    b = base.build(s.cache)
    bz = base.with_changes(R="zero_lag").build(s.cache)
    lin = b.linearization
    x0 = np.asarray(b.x0, dtype=float)
    t0, tf = b.t_span
    # The paper's x(tf) is not a rest state: thrust w1 = 2 < g, so z'' = -7.81 (falling). Honouring it
    # literally forces a plan that dives and climbs back; the plan below ends hovering at the paper's
    # final position instead, and the literal one is reported for the record.
    g = float(quadrotor.full_model().params[sp.Symbol("g", positive=True)])
    xf = np.zeros(14)
    xf[:3] = quadrotor.PAPER_XF[:3]
    xf[12] = g
    fixed = {"phi": 0.0}
    outs = ["x", "y", "z"]
    cons = [bounds_constraint("w1", lo, hi), tilt_constraint(tilt)]
    line = straight_line(np.asarray(b.plan.z(t0)), np.asarray(b.plan.z(tf)), t0, tf)
    line_rep = check_plan(lin, line, cons, x0=x0, xf=xf, outputs=outs, fixed=fixed)
    t_solve = time.perf_counter()
    try:
        plan = constrained(lin, x0, xf, t0, tf, outputs=outs, fixed=fixed, constraints=cons)
        plan_ok, plan_msg = True, plan.report.summary()
    except ValueError as exc:  # InfeasiblePlanError
        plan, plan_ok, plan_msg = None, False, str(exc)
    t_solve = time.perf_counter() - t_solve
    literal = {}
    try:
        lit = constrained(
            lin,
            x0,
            quadrotor.PAPER_XF,
            t0,
            tf,
            outputs=outs,
            fixed=fixed,
            constraints=[bounds_constraint("w1", 1.5, hi), tilt_constraint(tilt)],
        )
        zs = lit.z(np.linspace(t0, tf, 401))[:, 2]
        literal = {"found": True, "min_altitude": float(zs.min())}
    except ValueError as exc:
        literal = {"found": False, "message": str(exc)}
    runs, results = {}, {}
    for label, p, built in (
        ("straight line, eq. (6) R", line, b),
        ("straight line, zero-lag R", line, bz),
        ("constrained polynomial, eq. (6) R", plan, b),
    ):
        if p is None:
            continue
        res = simulate(b.plant, TwoLevelController(lin, built.simulation_function, p), x0, b.t_span)
        results[label] = res
        runs[label] = run_record(res, s.st, s.flight)
        runs[label]["R"] = float(built.simulation_function.R[0, 0])
    summary["planning"] = {
        "limits": {"thrust": [lo, hi], "tilt": tilt},
        "straight_line_check": {"feasible": line_rep.feasible, "summary": line_rep.summary()},
        "constrained": {"found": plan_ok, "summary": plan_msg, "solve_seconds": t_solve, "xf": xf},
        "literal_paper_xf": literal,
        "runs": runs,
    }
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8), layout="constrained")
    for label, res in results.items():
        axes[0].plot(res.t, res.state("z"), label=label)
        axes[1].plot(res.t, res.w[:, 0])
        axes[2].plot(res.t, np.maximum(np.abs(res.state("theta")), np.abs(res.state("psi"))))
    axes[1].axhline(lo, ls=":", c="k")
    axes[1].axhline(hi, ls=":", c="k")
    axes[2].axhline(tilt, ls=":", c="k")
    for a, yl in zip(axes, ("z (m)", "thrust w1 (m/s²)", "max(|θ|, |ψ|) (rad)")):
        a.set_xlabel("t (s)")
        a.set_ylabel(yl)
        a.grid(alpha=0.3)
    fig.legend(loc="outside lower center", ncols=3, fontsize=8)
    fig.suptitle("Altitude, thrust and tilt: the straight line against the constrained plan (dotted: the limits)")
    png = save_figures(fig, s, "planning")
    doc.h(1, "10. Beyond the paper: a plan that honours ξ(t0), ξ(tf) and the input limits")
    doc.p(
        "The straight line meets only z(t0) and z(tf); the derivatives in ξ(t0) = T(x_e(t0)) and ξ(tf) are left to "
        "the interface. A constrained polynomial plan (`hierflat.planning.constrained`) from the actual start "
        f"x_e(t0) to a hover at the paper's final position (5, 7, 8) honours all of ξ at both ends and keeps thrust "
        f"w1 in [{lo:g}, {hi:g}] m/s² and |θ|, |ψ| ≤ {tilt:g} rad on its grid, away from the singular set. The plans "
        "are flown by the two-level hierarchy on the exact design (λ = 3, synthesized K)."
    )
    doc.p(
        "Why a hover and not the paper's x(tf): its thrust is w1 = 2 < g, so ξ(tf) has z'' = −7.81 — the vehicle "
        "is falling at tf. Honouring that literally "
        + (
            f"gives a plan that dives to z = {literal['min_altitude']:.1f} m before climbing back to 8 m."
            if literal.get("found")
            else f"finds no plan within the limits ({literal.get('message', '')})."
        )
    )
    be0, bef = float(np.max(np.abs(line_rep.boundary_error_t0))), float(np.max(np.abs(line_rep.boundary_error_tf)))
    summary["planning"]["straight_line_check"].update({"boundary_error_t0": be0, "boundary_error_tf": bef})
    doc.p(
        f"The straight line misses ξ(t0) by up to {be0:.3g} and ξ(tf) by up to {bef:.3g} (largest component); along "
        "the plan itself (x = T⁻¹(ξ_plan)) it is within the limits, but the flight need not be (table below): the "
        "interface has to absorb the boundary mismatch."
    )
    doc.p(
        f"Constrained plan ({t_solve:.1f} s to solve): "
        + (plan_msg.splitlines()[0] if plan_ok else plan_msg)
        + (
            f"; boundary errors {float(np.max(np.abs(plan.report.boundary_error_t0))):.1e} at t0 and "
            f"{float(np.max(np.abs(plan.report.boundary_error_tf))):.1e} at tf."
            if plan_ok
            else ""
        )
    )
    doc.table(
        ["plan", "R", "status", "bound (7)", "held", "max ‖y−η‖", "final ‖y−η‖", "thrust range in flight (m/s²)",
         "max tilt (rad)"],
        [
            [k, fmt(o["R"], 6), o["status"], fmt(o["bound"]), fmt(o["bound_held"]), fmt(o["max_output_error"]),
             fmt(o["final_output_error"]), f"[{o['min_thrust']:.3g}, {o['max_thrust']:.3g}]", fmt(o["max_tilt"])]
            for k, o in runs.items()
        ],
    )  # fmt: skip
    doc.p(
        "Compare the final errors with care: the straight line still moves at v at tf, so its final error with "
        "eq. (6)'s R is the ramp lag that R leaves (section 3), which the zero-lag R removes; the constrained plan "
        "ends at rest, where no R leaves a lag. What the constrained plan buys is the smaller thrust range and "
        "tilt in flight."
    )
    doc.img(png, "Altitude, thrust and tilt: straight line vs constrained plan")
