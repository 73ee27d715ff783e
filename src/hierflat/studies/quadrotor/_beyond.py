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
    gains = list(s.two.auxiliary["phi"]["gains"])
    aux = {"phi": {"gains": gains, "reference": yaw}}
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
        o["bound_term"] = "V(z0, ξ0)" if o["bound_initial"] >= o["bound_gamma"] else "γ(‖v‖∞)"
        results[label] = res
        data[label] = o
        rows.append(
            [
                label,
                o["status"],
                fmt(o["bound"]),
                o["bound_term"],
                "‖y_d − η‖ (reference only)" if label.startswith("three") else "‖y − η‖",
                fmt(o["bound_held"]),
                fmt(o["max_output_error"]),
                fmt(o["late_max_output_error"]),
                fmt(o.get("max_tracking_error")),
                fmt(o.get("late_max_tracking_error")),
            ]
        )
    phis = [r.state("phi") for r in results.values()]
    t_ref = next(iter(results.values())).t
    # the same yaw in every run, to the solver's accuracy
    same_yaw = all(p.shape == phis[0].shape and float(np.max(np.abs(p - phis[0]))) < 1e-6 for p in phis)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8), layout="constrained")
    for label, res in results.items():
        exact = "exact" in label
        style = {"ls": "-" if exact else "--", "color": "tab:green" if exact else "tab:purple"}
        if label.startswith("two"):
            axes[0].semilogy(res.t, np.maximum(res.output_error, 1e-12), label=label.split(", ", 1)[1], **style)
        else:
            axes[1].semilogy(res.t, np.maximum(res.tracking_error, 1e-12), **style)
    b2 = data["two-level, small-yaw design (paper)"]["bound"]
    axes[0].axhline(b2, color="tab:red", lw=1.6, label=f"bound (7) = {b2:.3g} m (both designs)", gid="bound7")
    axes[0].set_title("two-level: ‖y − η‖ against the bound (7)", fontsize=9)
    axes[1].set_title("three-level: ‖y − y_d‖ (no bound covers it)", fontsize=9)
    if same_yaw:
        axes[2].plot(t_ref, phis[0], color="k")
    else:  # the designs steer the yaw differently: every run's yaw
        for (label, res), c in zip(results.items(), ("tab:purple", "tab:green", "tab:purple", "tab:green")):
            axes[2].plot(res.t, res.state("phi"), color=c, ls="--" if "small-yaw" in label else "-",
                         lw=1.0 if label.startswith("two") else 2.0, alpha=0.9)  # fmt: skip
        axes[2].text(0.98, 0.05, "thin: two-level, thick: three-level", transform=axes[2].transAxes, ha="right",
                     fontsize=7)  # fmt: skip
    axes[2].set_title("yaw φ" + (" (the same in all four runs)" if same_yaw else ""), fontsize=9)
    for a, yl in zip(axes, ("‖y − η‖ (m)", "‖y − y_d‖ (m)", "φ (yaw) (rad)")):
        a.set_xlabel("t (s)")
        a.set_ylabel(yl)
        a.grid(alpha=0.3)
    fig.legend(loc="outside lower center", ncols=3, fontsize=8)
    fig.suptitle(f"Yaw step to φ_d = {yaw:g} rad during the paper's flight (the paper's gains)")
    png = save_figures(fig, s, "yaw_maneuver")
    summary["yaw_maneuver"] = {"yaw_reference": yaw, "yaw_gains": gains, "same_yaw_in_every_run": same_yaw,
                               "runs": data}  # fmt: skip
    doc.h(1, "9. Beyond the paper: a yaw maneuver, where the simplification matters")
    e2s, e2x, e3s, e3x = (data[k] for k in cases)
    t0, tf = s.two.t_span
    doc.p(
        f"The paper's x_e(t0) has zero yaw and its yaw loop holds φ_d = 0, so the small-yaw model is exact in its "
        f"runs. Here the yaw loop (gains {fmt(gains)}) steps to φ_d = {yaw:g} rad during the same flight, and each "
        "hierarchy runs with the paper's design on the small-yaw model and with the same gains on the exact "
        "dynamic linearization of the full model (13), which the paper does not use. Late errors are the largest "
        f"over the second half of the flight (t ≥ {t0 + 0.5 * (tf - t0):g} s), after the initial transient."
    )
    doc.table(
        ["run", "status", "bound (7)", "set by", "bound covers", "held", "max ‖y−η‖", "late max ‖y−η‖", "max ‖y−y_d‖",
         "late max ‖y−y_d‖"],
        rows,
    )  # fmt: skip
    doc.p(
        f"With the exact design the two-level error settles to its ramp lag ({fmt(e2x['late_max_output_error'])}) and "
        f"the three-level tracking error vanishes ({fmt(e3x['late_max_tracking_error'])}); with the small-yaw design "
        "the yaw rotates the thrust direction in a way the controller does not model, which leaves a persistent "
        f"oscillation: late ‖y − η‖ up to {fmt(e2s['late_max_output_error'])} (two-level) and late ‖y − y_d‖ up to "
        f"{fmt(e3s['late_max_tracking_error'])} (three-level). The two-level bound (7) is set by "
        f"{e2s['bound_term']} and "
        + ("held in both two-level runs" if e2s["bound_held"] and e2x["bound_held"] else "did not hold in every run")
        + "; it is a guarantee only with the exact design, where the linearization is exact during the maneuver. "
        f"The three-level bound is set by {e3s['bound_term']} and covers the reference ‖y_d − η‖ only: it holds "
        "with either design model because the reference is the linear system Σ1^d, and no certificate covers the "
        "tracking error ‖y − y_d‖ of either design."
    )
    doc.img(png, "The yaw maneuver: two-level error against the bound (7), three-level tracking error, yaw")


def planning_section(doc: Document, summary: dict, s: Study) -> None:
    import matplotlib.pyplot as plt

    from ...planning import bounds_constraint, check_plan, constrained, straight_line, tilt_constraint
    from ...planning.errors import InfeasiblePlanError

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
    except InfeasiblePlanError as exc:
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
    except InfeasiblePlanError as exc:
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
    for label, res in results.items():  # what the plan asks for, beside what the flight does
        zi = list(res.abstracted_outputs).index("z")
        speed = np.linalg.norm(np.gradient(res.eta, res.t, axis=0), axis=1)
        k = int(np.argmax(res.output_error))
        runs[label].update({"plan_max_altitude": float(np.max(res.eta[:, zi])), "plan_max_speed": float(speed.max()),
                            "max_error_at": float(res.t[k])})  # fmt: skip
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8), layout="constrained")
    colors = dict(zip(results, ("tab:blue", "tab:orange", "tab:green")))
    for label, res in results.items():
        c = colors[label]
        zi = list(res.abstracted_outputs).index("z")
        axes[0].plot(res.t, res.state("z"), color=c, label=f"{label}: flight")
        axes[0].plot(res.t, res.eta[:, zi], color=c, ls="--", lw=1.0, label=f"{label}: plan")
        axes[1].plot(res.t, res.w[:, 0], color=c)
        axes[2].plot(res.t, np.maximum(np.abs(res.state("theta")), np.abs(res.state("psi"))), color=c)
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
    names = list(lin.xi_names)
    units = {0: "m", 1: "m/s", 2: "m/s²", 3: "m/s³"}

    def worst(err) -> tuple[float, str]:
        e = np.abs(np.asarray(err, dtype=float))
        i = int(np.argmax(e))
        name = names[i] if i < len(names) else f"component {i}"
        return float(e[i]), f"{e[i]:.3g} {units.get(name.count(chr(39)), '')} in {name}".replace("  ", " ")

    (be0, t0_text), (bef, tf_text) = worst(line_rep.boundary_error_t0), worst(line_rep.boundary_error_tf)
    summary["planning"]["straight_line_check"].update({"boundary_error_t0": be0, "boundary_error_tf": bef})
    doc.p(
        f"The straight line misses ξ(t0) by up to {t0_text} and ξ(tf) by up to {tf_text}; along "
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
        ["plan", "R", "status", "bound (7)", "held", "max ‖y−η‖ (at t)", "final ‖y−η‖", "plan: max z (m)",
         "plan: max speed (m/s)", "thrust range in flight (m/s²)", "max tilt (rad)"],
        [
            [k, fmt(o["R"], 6), o["status"], fmt(o["bound"]), fmt(o["bound_held"]),
             f"{o['max_output_error']:.4g} ({o['max_error_at']:.3g} s)", fmt(o["final_output_error"]),
             fmt(o["plan_max_altitude"]), fmt(o["plan_max_speed"]), f"[{o['min_thrust']:.3g}, {o['max_thrust']:.3g}]",
             fmt(o["max_tilt"])]
            for k, o in runs.items()
        ],
    )  # fmt: skip
    cp = runs.get("constrained polynomial, eq. (6) R")
    doc.p(
        "Compare the final errors with care: the straight line still moves at v at tf, so its final error with "
        "eq. (6)'s R is the ramp lag that R leaves (section 3), which the zero-lag R removes; the constrained plan "
        "ends at rest, where no R leaves a lag. What the constrained plan buys is the smaller thrust range and "
        "tilt in flight"
        + (
            f"; what it costs: it overshoots to z = {cp['plan_max_altitude']:.3g} m (goal "
            f"{quadrotor.PAPER_XF[2]:g} m) and moves at up to {cp['plan_max_speed']:.3g} m/s, and since the interface "
            "feeds forward only v, the flight lags it by up to "
            f"{cp['max_output_error']:.3g} m (at t = {cp['max_error_at']:.3g} s): honouring ξ at the ends does not "
            "remove the lag in between."
            if cp is not None
            else "."
        )
    )
    doc.img(png, "Altitude (flight solid, plan dashed), thrust and tilt: straight line vs constrained plan")
