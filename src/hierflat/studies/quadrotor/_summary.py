"""The first section of the quadrotor study (Paper vs hierflat), its provenance, and the README block."""

from __future__ import annotations

import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ..report import Document, fmt
from ._common import at_least


def lookup(summary: Mapping[str, Any], path: Sequence[Any]):
    v: Any = summary
    for k in path:
        v = v[k]
    return v


def paper_vs_hierflat_section(doc: Document, summary: dict) -> None:
    """The first section: every number and claim of Section IV, what hierflat computes, and a verdict.

    Each row names the fields of ``summary.json`` its hierflat value comes from (``fields``).
    """
    rows: list[dict] = []

    def row(quantity, paper, fields, verdict, digits=4, difference="—"):
        values = [lookup(summary, f) for f in fields]
        rows.append({"quantity": quantity, "paper": paper, "fields": [list(f) for f in fields], "digits": digits,
                     "hierflat": " vs ".join(fmt(v, digits) for v in values), "difference": difference,
                     "verdict": verdict})  # fmt: skip

    lin = summary["linearization"]
    d = summary["simulation_functions"]["designs"]
    la, nt = summary["lambda_affordability"], summary["noise_tolerance"]
    sl, rb = summary["same_lambda"], summary["robustness"]
    row(
        "relative degrees",
        "[4, 4, 4, 2]",
        [("linearization", "relative_degrees")],
        "reproduced" if lin["relative_degrees"] == [4, 4, 4, 2] else "differs",
    )
    for key, lab in (("t0", "ξ(t0)"), ("tf", "ξ(tf)")):
        n, odd = lin[f"xi_{key}_entries"], lin[f"xi_{key}_not_rounded"]
        row(
            f"{lab} = T(x({key})): entries that round to the printed digits",
            f"{n} printed values",
            [("linearization", f"xi_{key}_rounded")],
            ("reproduced: every entry rounds to the printed digits" if not odd
             else "reproduced except " + ", ".join(odd) + " (a typo, see errata)"),
            difference=f"largest {lin[f'max_abs_diff_xi_{key}']:.2g}",
        )  # fmt: skip
    for key, lab, paper in (
        ("z_t0", "z(t0)", "[1, 2, 3]"),
        ("z_tf", "z(tf)", "[5, 7, 8]"),
        ("v", "v of the straight line", "[0.2, 0.25, 0.25]"),
    ):
        diff_key = f"max_abs_diff_{key}"
        row(
            f"{lab}: largest |difference|",
            paper,
            [("linearization", diff_key)],
            "reproduced" if lin[diff_key] < 5e-3 else "differs",
        )
    for lam in ("3", "10"):
        p, e = d[f"paper/{lam}"], d[f"eq6/{lam}"]
        row(
            f"K_b (λ = {lam}) certifies the decay: certified decay",
            f"λ = {lam}",
            [("simulation_functions", "designs", f"paper/{lam}", "certified_decay")],
            "reproduced (Lemma 1 re-checked with numpy)" if p["certificate"] else "differs: the certificate fails",
        )
        lo, hi = p["R_range_eq6"]
        row(
            f"R (λ = {lam}): eq. (6) with the γ-minimising M",
            fmt(p["R_paper"], 6),
            [("simulation_functions", "designs", f"eq6/{lam}", "R")],
            f"not reproducible: eq. (6) depends on M, which the paper does not give; over every valid M it spans "
            f"[{lo:.5g}, {hi:.5g}], "
            + (
                "which holds the printed value" if lo <= p["R_paper"] <= hi else "which does not hold the printed value"
            ),
            digits=6,
            difference=f"{e['R'] - p['R_paper']:+.6g}",
        )
    f4, f5 = summary["fig4_two_level"], summary["fig5_three_level"]
    for k, fig, what in (
        ("fig4_two_level", "Fig. 4 (two-level", "‖y − η‖"),
        ("fig5_three_level", "Fig. 5 (three-level", "‖y_d − η‖ (reference)"),
    ):
        o = summary[k]
        lag_ok = abs(o["final_output_error"] - o["ramp_lag_formula"]) <= 1e-3 * max(o["ramp_lag_formula"], 1e-12)
        good = o["status"] == "ok" and o["stable"] and o["bound_held"] and o["error_below_envelope"] and lag_ok
        fields = [(k, "final_output_error"), (k, "ramp_lag_formula")]
        row(
            f"{fig}, the paper's design): final ‖y − η‖ (m) and the predicted ramp lag |R + k₂|/|k₁|·‖v‖",
            "figure only",
            fields,
            ("reproduced: " if good else "differs: ")
            + f"status {o['status']}, {'stable' if o['stable'] else 'not stable'}, final error "
            + ("equal to" if lag_ok else "not equal to")
            + f" the predicted lag, {what} below the bound (7) "
            + ("and its envelope throughout" if o["bound_held"] and o["error_below_envelope"] else "NOT throughout"),
            difference=f"{o['final_output_error'] - o['ramp_lag_formula']:+.2g}",
        )
    final_ok = f4["final_output_error"] > f5["final_output_error"]
    max_ok = f4["max_output_error"] > f5["max_output_error"]
    row(
        "claim: the output distance in Fig. 4 is larger than in Fig. 5 — final ‖y − η‖ (Fig. 4 vs Fig. 5)",
        "Fig. 4 > Fig. 5",
        [("fig4_two_level", "final_output_error"), ("fig5_three_level", "final_output_error")],
        "holds" if final_ok else "does not hold",
    )
    tr = summary["fig5_transient"]
    row(
        "same claim — max ‖y − η‖ (Fig. 4 vs Fig. 5)",
        "Fig. 4 > Fig. 5",
        [("fig4_two_level", "max_output_error"), ("fig5_three_level", "max_output_error")],
        "holds"
        if max_ok
        else "does not hold: the three-level tracking transient (peak ‖y − y_d‖ "
        f"{tr['simulated_max_tracking_error']:.3g} m, section 3) exceeds the two-level initial offset",
    )
    for lam in ("3", "10"):
        row(
            f"claim: the same λ gives the same bound — bound (7) two- vs three-level, λ = {lam}",
            "equal",
            [("same_lambda", lam, "two-level", "bound"), ("same_lambda", lam, "three-level", "bound")],
            "holds"
            if sl[lam]["same_bound"]
            else "does not hold: the same γ, but the bounds cover different quantities and Σ1 starts elsewhere "
            "(section 7)",
        )
        row(
            f"claim: … and similar performance — final ‖y − η‖ two- vs three-level, λ = {lam}",
            "similar",
            [
                ("same_lambda", lam, "two-level", "final_output_error"),
                ("same_lambda", lam, "three-level", "final_output_error"),
            ],
            ("holds: " if sl[lam]["similar_performance"] else "does not hold: ") + sl[lam]["performance_reason"],
        )
    for key, claim, paper in (("two-level", "cannot afford λ ≥ 5", "< 5"), ("three-level", "can allow λ > 20", "> 20")):
        c = la[f"{key}/nominal (zero yaw)"]["claim"]
        row(
            f"claim: {key} {claim} — largest λ afforded",
            paper,
            [("lambda_affordability", f"{key}/nominal (zero yaw)", "largest_afforded")],
            f"{c['verdict']}: {c['detail']}; with one limit at a time: {c['per_limit_text']}",
        )
    for label in ("two-level", "three-level"):
        e = nt[f"{label}/constant bias"]
        row(
            f"claim: {label} stable under constant noise up to {e['paper_claim']:g} (λ = {e['decay']:g}) — largest "
            "stable constant bias (simulated) vs largest certified noise bound (hierflat.robust, section 5)",
            fmt(e["paper_claim"]),
            [
                ("noise_tolerance", f"{label}/constant bias", "largest_stable"),
                ("noise_tolerance", f"{label}/constant bias", "largest_certified"),
            ],  # fmt: skip
            e["verdict"] + (" (top of the grid)" if e["largest_is_grid_top"] else ""),
        )
    row(
        "claim: three-level more robust (a) to measurement bias at the same λ",
        "more robust",
        [("robustness", "bias_more_robust")],
        rb["bias_verdict"] + " (section 8)",
    )
    row(
        "claim: three-level more robust (b) to the small-yaw simplification — late error it adds, two- vs three-level",
        "more robust",
        [("robustness", "simplification_cost_two_level"), ("robustness", "simplification_cost_three_level")],
        ("holds" if rb["simplification_more_robust"] else "does not hold") + " (sections 8, 9)",
    )
    summary["paper_vs_hierflat"] = rows
    doc.h(1, "Paper vs hierflat")
    doc.p(
        "Every number and claim of Section IV against what hierflat computes from the model (the sections below "
        "give the details; each hierflat value is a field of `summary.json`, named in its `paper_vs_hierflat` "
        "list). A claim's verdict uses the definition stated in its section; **Figs. 4 and 5 are flown with the "
        "paper's design** (printed K_b and R); the README's headline shows that design."
    )
    doc.table(["quantity", "paper", "hierflat", "difference", "verdict"],
              [[r["quantity"], r["paper"], r["hierflat"], r["difference"], r["verdict"]] for r in rows])  # fmt: skip


def _certified(entry: Mapping[str, Any]) -> str:
    """``; certified: ε`` of a noise-tolerance entry (the largest noise bound hierflat.robust proves), if any."""
    eps = entry.get("largest_certified")
    return "" if eps is None else f"; certified: {fmt(eps)}"


def provenance_section(doc: Document, summary: dict) -> None:
    p = summary["provenance"]
    doc.h(1, "How this was produced")
    libs = ", ".join(f"{k} {v}" for k, v in p["libraries"].items())
    doc.p(
        f"`{p['command']}` ({'quick' if p['quick'] else 'full'} grids) on {p['date_utc']} in {p['seconds']} s: "
        f"hierflat {p['hierflat']}, commit {p['commit']}; Python {p['python']} on {p['platform']}; {libs}. "
        f"Solver: {p['solver']['method']} ({p['integrator']}), rtol {p['solver']['rtol']:g}, atol "
        f"{p['solver']['atol']:g}; the experiments' sweeps ran on executor `{p['sweep_executor']}`. Scenarios: the "
        "shipped `paper_quadrotor.yaml` (`hierflat run paper_quadrotor` runs it; `hierflat run` runs a copy)."
    )


# --------------------------------------------------------------------------- README
_START, _END = "<!-- headline:start -->", "<!-- headline:end -->"


def check_readme(readme: str | Path) -> str:
    """The text of a README that has a headline block to update; ``ValueError`` saying what to add if not."""
    readme = Path(readme)
    text = readme.read_text(encoding="utf-8")
    if _START not in text or _END not in text or text.index(_START) > text.index(_END):
        raise ValueError(
            f"{readme} has no headline block to update: add the lines {_START} and {_END} (in that order) where "
            "the study's headline should go"
        )
    return text


def update_readme(
    summary: dict, results_dir: str | Path, readme: str | Path = "README.md", figure_dir: str | Path = "docs/figures"
) -> None:
    """Rewrite the README's headline block (between the markers) from a finished run.

    Copies Fig. 4 (the paper's design) and its error figure into ``figure_dir`` and renders the headline
    table from ``summary`` (the run's own numbers).
    """
    import os

    readme = Path(readme)
    text = check_readme(readme)
    fig_dir = Path(figure_dir)
    fig_dir.mkdir(parents=True, exist_ok=True)
    rels = []
    for name in ("fig4_two_level.png", "fig4_two_level_error.png"):
        shutil.copyfile(Path(results_dir) / name, fig_dir / name)
        rels.append(Path(os.path.relpath(fig_dir / name, readme.parent)).as_posix())
    head = ["run", "R", "status", "bound (7)", "bound covers", "held", "max ‖y−η‖", "final ‖y−η‖", "max ‖y_d−η‖",
            "max ‖y−y_d‖"]  # fmt: skip
    lines = [
        _START,
        "Fig. 4 reproduced with **the paper's design** (two-level, λ = 3, the printed K_b and R = 119.868), on the "
        "full quadrotor model; below it, the output error against the bound (7):",
        "",
        f"![Fig. 4, the paper's design: two-level hierarchy on the full quadrotor model]({rels[0]})",
        "",
        f"![Fig. 4, the paper's design: output error against the bound (7)]({rels[1]})",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in summary["headline"]]
    la, nl = summary.get("lambda_affordability", {}), summary.get("noise_tolerance", {})
    if la and nl:
        st = summary["settings"]
        lam, mags = st["lambdas"], st["magnitudes"]
        c2, c3 = (la[f"{a}/nominal (zero yaw)"] for a in ("two-level", "three-level"))
        n2, n3 = (nl[f"{a}/constant bias"] for a in ("two-level", "three-level"))
        lines += [
            "",
            f"The paper's claims, run with a tilt limit of {st['attitude_limit']:.4g} rad, a thrust limit of "
            f"{st['thrust_limit']:.4g} m/s² and ‖y − η‖ within {st['error_fraction']:g} of the flight (definitions "
            f"and margins in the report): two-level cannot afford λ ≥ 5 — {c2['claim']['verdict']} (largest λ "
            f"afforded {at_least(c2['largest_afforded'], lam)}); three-level can allow λ > 20 — "
            f"{c3['claim']['verdict']} (largest {at_least(c3['largest_afforded'], lam)}); stable under a constant "
            f"bias of 0.7 (two-level, λ = 1) — {n2['verdict'].split(':')[0]} (largest "
            f"{at_least(n2['largest_stable'], mags)}{_certified(n2)}); of 0.4 (three-level, λ = 20) — "
            f"{n3['verdict'].split(':')[0]} (largest {at_least(n3['largest_stable'], mags)}{_certified(n3)}).",
        ]
    lines += [
        "",
        f"_Rendered from `hierflat reproduce quadrotor{' --quick' if summary.get('quick') else ''}` "
        "by `hierflat reproduce quadrotor --readme README.md`._",
        _END,
    ]
    a, rest = text.split(_START, 1)
    _, b = rest.split(_END, 1)
    readme.write_text(a + "\n".join(lines) + b)
