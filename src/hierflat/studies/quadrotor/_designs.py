"""Sections 1-3 of the quadrotor study: inputs, linearization, simulation functions, Figs. 4 and 5."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import sympy as sp

from ...linearization import feedback_linearize
from ...models import quadrotor
from ...simfunction import min_gamma_R_range
from ..figures import error_bound_figure, flight_figure
from ..report import Document, fmt
from . import errata
from ._common import PAPER_MATRIX_TEXT, PAPER_R, Study, run_record, save_figures


# --------------------------------------------------------------------------- sections
def inputs_section(doc: Document, summary: dict, s: Study) -> None:
    two, three = s.two, s.three
    names = ["x", "y", "z", "φ", "θ", "ψ", "ẋ", "ẏ", "ż", "φ̇", "θ̇", "ψ̇", "w1", "ẇ1"]
    part = {
        "x_t0": quadrotor.PAPER_X0,
        "x_tf": quadrotor.PAPER_XF,
        "x_e_t0": np.asarray(two.x0, dtype=float),
        "model_params": dict(two.model_params),
        "t_span": list(two.t_span),
        "plan": {"kind": two.plan["kind"], "z0": list(two.plan["z0"]), "zf": list(two.plan["zf"])},
        "solver": dict(two.solver),
        "tracking_gains": list(three.tracking_gains),
        "yaw_gains": list(two.auxiliary["phi"]["gains"]),
    }
    summary["inputs"] = part
    doc.h(1, "Inputs of the study")
    doc.p(
        "Everything below is computed from these inputs, typed from Section IV into the shipped scenario file "
        "`paper_quadrotor.yaml` (states in the paper's order; ψ is roll, θ pitch, φ yaw; the last two components "
        "are the prolongation states w1 and ẇ1; w1 is the thrust per unit mass, m/s²):"
    )
    doc.table(
        ["quantity", *names],
        [
            ["x(t0), desired start", *[fmt(v) for v in quadrotor.PAPER_X0]],
            ["x(tf), desired end", *[fmt(v) for v in quadrotor.PAPER_XF]],
            ["x_e(t0), actual start", *[fmt(v) for v in part["x_e_t0"]]],
        ],
    )
    L, g = part["model_params"].get("L"), part["model_params"].get("g")
    doc.p(
        f"L = {fmt(L)} m, g = {fmt(g)} m/s²; t0 = {fmt(two.t_span[0])} s, tf = {fmt(two.t_span[1])} s; the plan of "
        f"Σ2 is a straight line z(t) from {fmt(part['plan']['z0'])} to {fmt(part['plan']['zf'])} (m); yaw PD gains "
        f"[k_φ2 k_φ1] = {fmt(part['yaw_gains'])} to φ_d = 0; three-level tracking gains [k_i4 k_i3 k_i2 k_i1] = "
        f"{fmt(part['tracking_gains'])}. Every run is integrated with rtol = {fmt(two.solver['rtol'])}, atol = "
        f"{fmt(two.solver['atol'])}, method `{two.solver['method']}` (the compiled engine; the integrator each run "
        "used is recorded in `summary.json` and in the provenance)."
    )


def matrix_lines(M) -> str:
    return "\n".join("[" + ", ".join(sp.sstr(e) for e in M.row(i)) + "]" for i in range(M.shape[0]))


def linearization_section(doc: Document, summary: dict, quick: bool) -> None:
    lin = feedback_linearize(quadrotor.simplified_model(), prolong={"w1": 2})
    full = feedback_linearize(quadrotor.full_model(), prolong="auto")
    check = full.verify(symbolic=not quick)
    xi0, xif = lin.T(quadrotor.PAPER_X0), lin.T(quadrotor.PAPER_XF)
    starts = np.cumsum((0,) + lin.relative_degrees[:-1])[:3]
    z0, zf = xi0[starts], xif[starts]
    v = (zf - z0) / 20.0
    names = [*(f"ξ(t0) {n}" for n in lin.xi_names[:12]), *(f"ξ(tf) {n}" for n in lin.xi_names[:12])]
    digits = errata.printed_digits(names, errata.PAPER_XI0_TEXT + errata.PAPER_XIF_TEXT, [*xi0[:12], *xif[:12]])
    part = {
        "relative_degrees": list(lin.relative_degrees),
        "prolongation": dict(lin.prolongation),
        "xi_names": list(lin.xi_names[:12]),
        "xi_t0": xi0[:12],
        "xi_tf": xif[:12],
        "xi_t0_paper": quadrotor.PAPER_XI0,
        "xi_tf_paper": quadrotor.PAPER_XIF,
        "max_abs_diff_xi_t0": float(np.max(np.abs(xi0[:12] - quadrotor.PAPER_XI0))),
        "max_abs_diff_xi_tf": float(np.max(np.abs(xif[:12] - quadrotor.PAPER_XIF))),
        "xi_t0_entries": 12,
        "xi_tf_entries": 12,
        "xi_t0_rounded": int(sum(digits.rounded[:12])),
        "xi_tf_rounded": int(sum(digits.rounded[12:])),
        "xi_t0_not_rounded": [names[i] for i in range(12) if not digits.rounded[i]],
        "xi_tf_not_rounded": [names[i] for i in range(12, 24) if not digits.rounded[i]],
        "printed_digits": {
            "deciding": [names[i] for i in digits.deciding],
            "rounded_only": [names[i] for i in digits.rounded_only],
            "truncated_only": [names[i] for i in digits.truncated_only],
            "neither": [names[i] for i in digits.neither],
        },
        "z_t0": z0,
        "z_tf": zf,
        "v_straight_line": v,
        "max_abs_diff_z_t0": float(np.max(np.abs(z0 - [1, 2, 3]))),
        "max_abs_diff_z_tf": float(np.max(np.abs(zf - [5, 7, 8]))),
        "max_abs_diff_v": float(np.max(np.abs(v - [0.2, 0.25, 0.25]))),
        "singular_set": lin.singular_condition,
        "auto_prolongation_full_model": dict(full.prolongation),
        "full_model_check": {"symbolic": check.symbolic, "max_residual": check.max_residual, "points": check.points},
        "decoupling_matrix_xyz": [[sp.sstr(e) for e in lin.decoupling_matrix[:3, :3].row(i)] for i in range(3)],
        "paper_matrix": PAPER_MATRIX_TEXT,
        "z_ddot_t0": float(xi0[10]),
        "z_ddot_tf": float(xif[10]),
    }
    summary["linearization"] = part
    doc.h(1, "1. Model and feedback linearization")
    doc.p(
        f"The small-yaw model, prolonged by {part['prolongation']} (states w1, w1_dot appended, new input "
        f"w1_ddot), has relative degrees {tuple(lin.relative_degrees)} (paper: (4, 4, 4, 2)); the input map is "
        f"singular where {lin.singular_condition}. The full model (13) is linearized exactly too: "
        f"`prolong='auto'` finds {part['auto_prolongation_full_model']}, and ξ̇ = Aξ + Bu under w = a(x) + b(x)u "
        + (
            "was proved symbolically."
            if check.symbolic
            else f"was checked at {check.points} random states (largest relative residual {check.max_residual:.1e})."
        )
    )
    rows = []
    printed = errata.PAPER_XI0_TEXT + errata.PAPER_XIF_TEXT
    for i, (name, ours, paper) in enumerate(
        zip(names, [*xi0[:12], *xif[:12]], [*quadrotor.PAPER_XI0, *quadrotor.PAPER_XIF])
    ):
        rows.append([name, printed[i], f"{ours:.4f}", digits.at_printed_digits(i, "round"), f"{ours - paper:+.4f}",
                     "yes" if digits.rounded[i] else "**no**"])  # fmt: skip
    for lab, ours, paper in (
        ("z(t0)", z0, [1, 2, 3]),
        ("z(tf)", zf, [5, 7, 8]),
        ("v (straight line, 20 s)", v, [0.2, 0.25, 0.25]),
    ):
        rows.append(
            [lab, fmt(paper), fmt([round(float(a), 4) for a in ours]), "—", fmt(float(np.max(np.abs(ours - paper)))),
             "—"]
        )  # fmt: skip
    odd = part["xi_t0_not_rounded"] + part["xi_tf_not_rounded"]
    doc.p(
        "ξ = T(x) at the paper's x(t0) and x(tf), computed from the model, against the printed text (largest "
        f"differences {part['max_abs_diff_xi_t0']:.4f} and {part['max_abs_diff_xi_tf']:.4f}); the computed value "
        "rounded to the printed number of decimals, and whether that gives the printed text. "
        + (
            f"Every entry but {', '.join(odd)} rounds to the printed digits (see the errata)."
            if odd
            else "Every entry rounds to the printed digits."
        )
    )
    doc.table(["quantity", "paper (printed)", "hierflat", "hierflat, rounded as printed", "difference",
               "rounds to the print"], rows)  # fmt: skip


def chain_gain(sf) -> np.ndarray:
    return np.asarray(sf.K[0, :4], dtype=float)


def sigma1_start(b) -> tuple[np.ndarray, str]:
    """Where Σ1 starts in a run of ``b``: T(x_e(t0)) (two-level: Σ1 is the linearized plant) or ξ_d(t0) (three-level:
    Σ1 is the flat reference), and its name in the report."""
    n = b.simulation_function.system.n
    if b.scenario.architecture == "three-level":
        return np.asarray(b.controller.initial_state(np.asarray(b.x0, dtype=float)), dtype=float)[
            :n
        ], "ξ_d(t0) = T(x(t0))"
    return np.asarray(b.linearization.T(np.asarray(b.x0, dtype=float)), dtype=float)[:n], "T(x_e(t0))"


def design_record(b, label: str, v_inf: float, v: np.ndarray) -> dict:
    sf = b.simulation_function
    z0 = np.asarray(b.plan.z(b.t_span[0]), dtype=float)
    xi0, start = sigma1_start(b)
    return {
        "design": label,
        "architecture": b.scenario.architecture,
        "decay": sf.decay,
        "K_b": chain_gain(sf),
        "R": float(sf.R[0, 0]),
        "R_rule": sf.R_rule,
        "gamma_gain": sf.gamma_gain,
        "gamma": sf.gamma(v_inf),
        "sigma1_start": start,
        "V0": sf.value(z0, xi0),
        "bound": sf.bound(z0, xi0, v_inf),
        "steady_lag": float(np.linalg.norm(sf.steady_output_error(v))),
        "certificate": sf.certificate().passed,
        "certified_decay": sf.certificate().certified_decay,
    }


def designs_of(s: Study) -> dict:
    """The scenarios of the designs the study flies: the paper's (printed K_b, R) and eq. (6) / zero-lag R."""
    return {
        "paper/3": s.two,
        "eq6/3": s.two.with_changes(R="min_gamma"),
        "zero_lag/3": s.two.with_changes(R="zero_lag"),
        "paper/10": s.three,
        "eq6/10": s.three.with_changes(R="min_gamma"),
        "zero_lag/10": s.three.with_changes(R="zero_lag"),
    }


DESIGN_NAMES = {
    "paper": "the paper's (printed K_b and R)",
    "eq6": "eq. (6): the paper's K_b, R = (BᵀMB)⁻¹BᵀMPG for the M minimising γ",
    "zero_lag": "zero lag: the paper's K_b, R = −k₂ (no steady lag)",
}


def simfunction_section(doc: Document, summary: dict, s: Study) -> None:
    b2 = s.two.build(s.cache)
    v = np.asarray(b2.plan.v(b2.t_span[0]), dtype=float)
    v_inf = float(np.linalg.norm(v))
    data, rows = {}, []
    for key, sc in designs_of(s).items():
        kind, lam = key.split("/")
        rec = design_record(sc.build(s.cache), kind, v_inf, v)
        if kind == "paper":
            lo, hi = min_gamma_R_range(rec["K_b"], rec["decay"])
            rec.update({"R_paper": PAPER_R[float(lam)], "R_range_eq6": [lo, hi]})
        data[key] = rec
        rows.append(
            [
                DESIGN_NAMES[kind].split(":")[0],
                fmt(rec["decay"]),
                rec["architecture"],
                fmt(list(rec["K_b"]), 4),
                fmt(rec["R"], 6),
                fmt(rec["gamma_gain"]),
                fmt(rec["gamma"]),
                rec["sigma1_start"],
                fmt(rec["V0"]),
                fmt(rec["bound"]),
                fmt(rec["steady_lag"]),
                "passed" if rec["certificate"] else "FAILED",
            ]
        )
    synth, srows = {}, []
    for lam in (1.0, 3.0, 10.0, 20.0):
        for arch, base in (("two-level", s.two), ("three-level", s.three)):
            b = base.with_changes(decay=lam, K="synthesize", R="min_gamma").build(s.cache)
            synth[f"{arch}/{lam:g}"] = rec = design_record(b, "synthesized", v_inf, v)
        r2, r3 = synth[f"two-level/{lam:g}"], synth[f"three-level/{lam:g}"]
        srows.append(
            [
                fmt(lam),
                fmt(list(r2["K_b"]), 4),
                fmt(r2["R"], 6),
                fmt(r2["gamma_gain"]),
                fmt(r2["bound"]),
                fmt(r3["bound"]),
                fmt(r2["steady_lag"]),
                "passed" if r2["certificate"] and r3["certificate"] else "FAILED",
            ]
        )
    summary["simulation_functions"] = {"designs": data, "synthesized": synth, "v_inf": v_inf}
    doc.h(1, "2. Simulation functions: K, R, γ and the bound (7)")
    doc.p(
        "**The bound (7) of a run** is max{V(z(t0), ξ(t0)), γ(‖v‖∞)} with ξ(t0) the state Σ1 starts from in that "
        "run: T(x_e(t0)) in the two-level hierarchy, where Σ1 is the linearized quadrotor, and ξ_d(t0) = T(x(t0)) "
        "in the three-level hierarchy, where Σ1 is the flat reference system (the paper's nominal start). This is "
        "the only bound this report calls (7). Its envelope e^(−λt)V(z0, ξ0) + (1 − e^(−λt))γ(‖v‖∞), which the "
        "figures draw, follows from the same certificate; it goes from V(z0, ξ0) to γ (down, or up when "
        "V(z0, ξ0) < γ) and never exceeds (7). "
        f"‖v‖∞ = {v_inf:.4f} (the straight line). In the three-level hierarchy (7) bounds ‖y_d − η‖, the "
        "reference against the plan, not the quadrotor: no certificate covers the tracking loop."
    )
    doc.p(
        "The designs flown in Figs. 4 and 5 (M is the solution of Lemma 1's LMIs for the given K and R that "
        "minimises γ; the certificate is Lemma 1 re-checked with numpy eigenvalues; Q = 0 and P = Πᵀ, Theorem 3; "
        "the steady lag is ‖y − η‖ behind the straight line once the transient has decayed, "
        "‖C(A+BK)⁻¹(BR − PG)v‖):"
    )
    doc.table(
        ["design", "λ", "flown in", "K_b", "R", "γ/‖v‖", "γ(‖v‖∞)", "Σ1 starts at", "V(z0, ξ0)", "bound (7)",
         "steady lag (m)", "certificate"],
        rows,
    )  # fmt: skip
    p3, p10 = data["paper/3"], data["paper/10"]
    doc.p(
        "The paper's R values are not what eq. (6) gives for the M minimising γ, and the paper does not state its "
        "M. R of eq. (6) depends on M: over every M that certifies the decay for the paper's K_b it ranges over "
        f"[{p3['R_range_eq6'][0]:.5g}, {p3['R_range_eq6'][1]:.5g}] at λ = 3 and [{p10['R_range_eq6'][0]:.5g}, "
        f"{p10['R_range_eq6'][1]:.5g}] at λ = 10 (two semidefinite programs, re-checked with numpy). The printed "
        f"{fmt(PAPER_R[3.0], 6)} and {fmt(PAPER_R[10.0], 6)} lie "
        + (
            "inside these ranges, so each is eq. (6) for *some* valid M — which one cannot be recovered."
            if all(d["R_range_eq6"][0] <= d["R_paper"] <= d["R_range_eq6"][1] for d in (p3, p10))
            else "outside at least one range, so eq. (6) with a valid M cannot give them."
        )
    )
    doc.p(
        "Synthesized designs (K free: the LMIs of Lemma 1 with the closed-loop poles in the disk of centre −3λ "
        "and radius 2λ, R of eq. (6)), used by the claim experiments; the bound (7) with the two-level start "
        "T(x_e(t0)) and with the three-level start ξ_d(t0):"
    )
    doc.table(
        ["λ", "K_b", "R (eq. 6)", "γ/‖v‖", "bound (7), two-level", "bound (7), three-level", "steady lag (m)",
         "certificate"],
        srows,
    )  # fmt: skip


def ramp_lag_formula(K_b: np.ndarray, R: float, v: np.ndarray) -> float:
    """The steady lag behind a straight line for a 4-chain, by hand: with e = ξ − Πᵀz at rest (ė = 0) the chain
    has e₁ = v, e₂ = e₃ = 0 and u = Rv + k₁e₀ + k₂v = 0, so ‖e₀‖ = |R + k₂|/|k₁| ‖v‖ (K_b = [k₁ … k₄])."""
    return abs(R + K_b[1]) / abs(K_b[0]) * float(np.linalg.norm(v))


def fly(b, s: Study, stem: str, title: str, v_inf: float) -> tuple[dict, Any, list[str]]:
    """One run of a built scenario: its record, the result, and its two figures (flight; error against (7))."""
    res = b.run()
    o = run_record(res, s.st, s.flight)
    sf = b.simulation_function
    z = np.asarray(b.plan.z(res.t), dtype=float)
    xi = res.xi if res.xi_d is None else res.xi_d
    n = sf.system.n
    xi0, start = sigma1_start(b)
    envelope = sf.bound_over_time(res.t, z[0], xi0, v_inf, t0=float(res.t[0]))
    V = sf.value(z, xi[:, :n])
    o.update(
        {
            "R": float(sf.R[0, 0]),
            "R_rule": sf.R_rule,
            "K_b": chain_gain(sf),
            "decay": sf.decay,
            "sigma1_start": start,
            "V0": float(V[0]),
            "envelope_final": float(envelope[-1]),
            "error_below_envelope": bool(
                np.all((res.output_error if res.xi_d is None else res.reference_error) <= envelope * (1 + 1e-9) + 1e-12)
            ),
        }
    )
    files = [save_figures(flight_figure(res, title=title), s, stem)]
    files.append(
        save_figures(
            error_bound_figure(res, bound=res.bound, envelope=envelope, V=V, title=title + ": error against (7)"),
            s,
            stem + "_error",
        )
    )
    return o, res, files


def figures_section(doc: Document, summary: dict, s: Study) -> None:
    designs = designs_of(s)
    b2 = designs["paper/3"].build(s.cache)
    v = np.asarray(b2.plan.v(b2.t_span[0]), dtype=float)
    v_inf = float(np.linalg.norm(v))
    runs = {
        "fig4_two_level": (designs["paper/3"], "Fig. 4 — two-level, the paper's design (λ = {lam}, R = {R})"),
        "fig4_two_level_eq6": (designs["eq6/3"], "Fig. 4 — two-level, eq. (6) design (λ = {lam}, R = {R})"),
        "fig5_three_level": (designs["paper/10"], "Fig. 5 — three-level, the paper's design (λ = {lam}, R = {R})"),
        "fig5_three_level_eq6": (designs["eq6/10"], "Fig. 5 — three-level, eq. (6) design (λ = {lam}, R = {R})"),
    }
    images, results = {}, {}
    for key, (sc, title) in runs.items():
        b = sc.build(s.cache)
        title = title.format(lam=fmt(b.simulation_function.decay), R=fmt(float(b.simulation_function.R[0, 0]), 6))
        o, res, files = fly(b, s, key, title, v_inf)
        o["ramp_lag_formula"] = ramp_lag_formula(o["K_b"], o["R"], v)
        o["ramp_lag_library"] = float(np.linalg.norm(b.simulation_function.steady_output_error(v)))
        o["design"] = key.endswith("_eq6") and "eq6" or "paper"
        o["title"] = title
        o["figures"] = files
        summary[key] = o
        images[key], results[key] = (files, title), (b, res)
    # the three-level transient: the linear tracking-error dynamics from the initial error, independently of the run
    b3, r3 = results["fig5_three_level"]
    gains = list(s.three.tracking_gains)
    xi_e = np.asarray(b3.linearization.T(np.asarray(b3.x0, dtype=float)), dtype=float)[:12]
    xi_d0, _ = sigma1_start(b3)
    e0 = (xi_e - xi_d0).reshape(3, 4)
    predicted = errata.tracking_error_peak(gains, e0, r3.t - r3.t[0])
    law = errata.tracking_law_index(gains)
    summary["fig5_transient"] = {
        "initial_error": e0,
        "predicted_max_tracking_error": float(predicted.max()),
        "predicted_at": float(r3.t[int(np.argmax(predicted))]),
        "simulated_max_tracking_error": summary["fig5_three_level"]["max_tracking_error"],
        "tracking_poles": law.intended_roots,
        "z_ddot_reference_start": float(xi_d0[10]),
        "z_ddot_plant_start": float(xi_e[10]),
    }
    summary["headline"] = headline_rows(summary)
    o4, o4h, o5, o5h = (summary[k] for k in runs)
    tr = summary["fig5_transient"]
    slow = min(law.intended_roots, key=lambda r: -r.real)
    doc.h(1, "3. Figs. 4 and 5: the two hierarchies on the full model")
    two = s.two
    t0, tf = two.t_span
    yaw_gains = " ".join(f"{g:g}" for g in two.auxiliary["phi"]["gains"])
    max_yaw = max(o4["max_abs_yaw"], o5["max_abs_yaw"])
    doc.p(
        "Every run starts from the paper's x_e(t0) on the full model (13), with the small-yaw design model, the "
        f"paper's K_b, the straight-line plan z(t) from {fmt(list(two.plan['z0']))} to {fmt(list(two.plan['zf']))} m "
        f"over {tf - t0:g} s and the yaw PD loop [k_φ2 k_φ1] = [{yaw_gains}] to φ_d = 0 (max |φ| = {max_yaw:.3g} "
        "rad in the paper's runs"
        + (", so the small-yaw design is exact in them" if max_yaw == 0 else "")
        + "). **Figs. 4 and 5 are flown with the paper's design** (its printed R); hierflat's eq. (6) design, the "
        "same K_b with R from eq. (6), is flown beside it. The three-level reference starts at ξ_d(t0) = T(x(t0)) "
        "(the paper's nominal start). For the two-level runs, (7) bounds ‖y − η‖; for the three-level runs it "
        "bounds ‖y_d − η‖ only, and ‖y − η‖ and the tracking error ‖y − y_d‖ have no bound."
    )
    doc.table(
        ["run", "R", "status", "bound (7)", "bound covers", "held", "max ‖y−η‖", "final ‖y−η‖", "max ‖y_d−η‖",
         "max ‖y−y_d‖"],
        summary["headline"],
    )  # fmt: skip
    for key, (files, title) in images.items():
        curves = "actual, plan η dashed" + (", reference y_d dotted" if key.startswith("fig5") else "")
        doc.img(files[0], f"{title}: positions ({curves}), attitude and inputs")
        doc.img(files[1], f"{title}: output error, V(z(t), ξ(t)), the envelope and the bound (7)")
    lam4, lam5 = fmt(o4["decay"]), fmt(o5["decay"])
    doc.p(
        "**The final errors are ramp lags set by R.** Behind a straight line the error settles to "
        "|R + k₂|/|k₁|·‖v‖ per the chain's steady state (e₁ = v, e₂ = e₃ = 0, u = 0). With the paper's R this "
        f"predicts {o4['ramp_lag_formula']:.4g} m at λ = {lam4} (the run ends at {o4['final_output_error']:.4g}) and "
        f"{o5['ramp_lag_formula']:.4g} m at λ = {lam5} (the run: {o5['final_output_error']:.4g}); with eq. (6)'s R, "
        f"{o4h['ramp_lag_formula']:.4g} and {o5h['ramp_lag_formula']:.4g} (the runs: {o4h['final_output_error']:.4g} "
        f"and {o5h['final_output_error']:.4g}). Eq. (6) minimises the worst-case γ, not this lag; R = −k₂ "
        "(zero_lag) removes it."
    )
    k4, k3, k2, k1 = (f"{g:g}" for g in gains)
    x_d0 = np.asarray(s.three.xi_d0["T_of"], dtype=float) if isinstance(s.three.xi_d0, Mapping) else None
    x_e = np.asarray(b3.x0, dtype=float)
    off = np.abs(x_e[:3] - x_d0[:3]) if x_d0 is not None else np.full(3, np.nan)
    doc.p(
        f"**The {tr['simulated_max_tracking_error']:.2g} m transient of the three-level runs.** The reference starts "
        "at ξ_d(t0) = T(x(t0))"
        + (f", whose thrust w1 = {x_d0[12]:g}" if x_d0 is not None else "")
        + f" gives z̈_d(t0) = {tr['z_ddot_reference_start']:.3g} m/s², while the quadrotor starts at x_e(t0) with "
        f"w1 = {x_e[12]:g} (z̈ = {tr['z_ddot_plant_start']:.3g} m/s²) and {fmt([float(v) for v in off], 3)} m off in "
        "position. The tracking loop (12) has to absorb this initial error e(t0) = T(x_e(t0)) − ξ_d(t0) through its "
        f"own poles, the roots of s⁴ + {k1}s³ + {k2}s² + {k3}s + {k4}, the slowest at {slow.real:.3g} ± "
        f"{abs(slow.imag):.3g}j: the error dynamics e⁽⁴⁾ + {k1}e⁽³⁾ + {k2}ë + {k3}ė + {k4}e = 0 (exact at zero yaw) "
        f"predict a peak ‖y − y_d‖ of {tr['predicted_max_tracking_error']:.4g} m at t = {tr['predicted_at']:.3g} s; "
        f"the simulated run peaks at {tr['simulated_max_tracking_error']:.4g} m. λ does not enter this transient: "
        "it shapes the reference only."
    )


def headline_rows(summary: dict) -> list:
    rows = []
    for key, label in (
        ("fig4_two_level", "two-level (Fig. 4), λ = 3, the paper's design"),
        ("fig4_two_level_eq6", "two-level, λ = 3, eq. (6) design"),
        ("fig5_three_level", "three-level (Fig. 5), λ = 10, the paper's design"),
        ("fig5_three_level_eq6", "three-level, λ = 10, eq. (6) design"),
    ):
        o = summary[key]
        three = "max_reference_error" in o
        rows.append(
            [
                label,
                fmt(o["R"], 6),
                o["status"],
                fmt(o["bound"]),
                "‖y_d − η‖ (reference only)" if three else "‖y − η‖",
                fmt(o["bound_held"]),
                fmt(o["max_output_error"]),
                fmt(o["final_output_error"]),
                fmt(o["max_reference_error"]) if three else "—",
                fmt(o["max_tracking_error"]) if three else "—",
            ]
        )
    return rows
