"""Sections 4-8 of the quadrotor study: the paper's claims run as experiments (sweeps)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..report import Document, fmt
from ._common import (
    LIMIT_MARKS,
    MARKS,
    PAPER_CLAIMS,
    Study,
    StudySettings,
    at_least,
    files_text,
    largest_passing,
    limits_met,
    noise_text,
    params_id,
    run_record,
    save_figures,
    stability_verdict,
    sweep_outcome,
    violation,
)
from ._designs import designs_of

# --------------------------------------------------------------------------- the experiments' sweeps
#: The folder of the results that holds the sweep files of the experiments.
SWEEP_FOLDER = "sweeps"


def swept(base, grid: Mapping[str, list], s: Study, name: str):
    """Run one experiment: :func:`hierflat.sweeps.sweep` of ``base`` over ``grid``, written to
    ``<out>/sweeps/<name>.csv`` (on the study's executor: this process by default, or a Dask cluster).

    Returns the file (relative to the output folder) and the record of each run (see :func:`row_record`) by
    :func:`params_id` of its parameters.  The file is written anew (never resumed from an earlier run of the
    study); a run that raised (status ``error``) stops the study, naming it.
    """
    from ...sweeps import expand_grid, sweep
    from ...sweeps.store import read_rows

    path = s.out / SWEEP_FOLDER / f"{name}.csv"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.unlink(missing_ok=True)
    sweep(base, grid, out=path, executor=s.executor, scheduler=s.scheduler, progress=False, cache=s.cache)
    rows = {r["run_key"]: r for r in read_rows(path)}
    table = {}
    for key, params in expand_grid(base, grid):
        row = rows[key]
        if row["status"] == "error":
            raise RuntimeError(f"a run of the study failed ({params} in {path}): {row['message']}")
        table[params_id(params)] = row_record(row, s.st, s.flight)
    return f"{SWEEP_FOLDER}/{name}.csv", table


def row_record(row: Mapping[str, str], st: StudySettings, flight: float) -> dict:
    """The record of a run from its row in a sweep file (the cells as written: exact decimal text)."""

    def num(col: str) -> float:
        cell = row.get(col, "")
        return float(cell) if cell != "" else math.nan

    tilt = max(num("peak_abs_theta"), num("peak_abs_psi"))
    err = num("max_error")
    thrust = num("peak_w1")
    stable, why = stability_verdict(row["status"], tilt, thrust, err, st, flight)
    out = {
        "status": row["status"],
        "t_stop": num("t_stop"),
        "stable": stable,
        "why": why,
        "max_output_error": err,
        "final_output_error": num("final_error"),
        "bound": num("bound"),
        "bound_held": row["bound_held"] == "True",
        "max_tilt": tilt,
        "max_thrust": thrust,
    }
    if math.isfinite(num("max_tracking_error")):  # a three-level run
        out["max_tracking_error"] = num("max_tracking_error")
        out["final_tracking_error"] = num("final_tracking_error")
    return out


def sweep_figure(s: Study, panels: Sequence[tuple[str, str]], stem: str, suptitle: str, *, x: str, y: str,
                  labels: Mapping[str, str], ncols: int = 2, color: str = "max_error",
                  panel_size: tuple[float, float] = (5.6, 3.2)):  # fmt: skip
    """Maps of sweep files drawn by :func:`~hierflat.sweeps.plot_sweep` (one panel per file, a common colour
    scale), saved as PNG/PDF/SVG; returns the PNG's name."""
    import matplotlib.pyplot as plt

    from ...sweeps import load_sweep, plot_sweep

    outcome = sweep_outcome(s.st, s.flight)
    vals = []
    for file, _ in panels:  # the colour scale of the runs that count (stable), the same in every panel
        df = load_sweep(s.out / file)
        counts = df.apply(lambda row: outcome(row) == "ok", axis=1).to_numpy(dtype=bool)
        col = df[color].to_numpy(dtype=float)
        vals.append(col[counts & np.isfinite(col) & (col > 0)])
    finite = np.concatenate(vals) if vals else np.zeros(0)
    scale = {"vmin": float(finite.min()), "vmax": float(finite.max())} if finite.size else {}
    nrows = int(math.ceil(len(panels) / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(panel_size[0] * ncols, panel_size[1] * nrows), squeeze=False)
    for ax, (file, title) in zip(axes.ravel(), panels):
        plot_sweep(s.out / file, x=x, y=y, color=color, ax=ax, annotate=True, outcome=outcome,
                   labels={"max_error": "max ‖y − η‖ (m)", **labels}, title=title, marks=MARKS, **scale)  # fmt: skip
    for ax in axes.ravel()[len(panels) :]:
        ax.set_visible(False)
    # one legend for the figure: the failure marks of every panel (the same marker means the same failure)
    handles: dict = {}
    for ax in axes.ravel():
        leg = ax.get_legend()
        if leg is not None:
            for h, t in zip(leg.legend_handles, leg.get_texts()):
                handles.setdefault(t.get_text(), h)
            leg.remove()
    fig.suptitle(suptitle)
    fig.tight_layout(rect=(0, 0.07 if handles else 0, 1, 1))
    if handles:
        fig.legend(list(handles.values()), list(handles), loc="lower center", ncol=len(handles), fontsize=9,
                   title="a run in the cell failed", title_fontsize=9, frameon=False)  # fmt: skip
    return save_figures(fig, s, stem)


def lambda_section(doc: Document, summary: dict, s: Study) -> None:
    st = s.st
    yaw0 = 0.3
    conditions = (("nominal (zero yaw)", 0.0), (f"initial yaw {yaw0} rad", yaw0))  # x0_offset.phi (yaw)
    lambdas = [float(lam) for lam in st.lambdas]
    data, rows, files = {}, [], []
    for label, base in (("two-level", s.two), ("three-level", s.three)):
        grid = {"decay": lambdas, "x0_offset.phi": [phi0 for _, phi0 in conditions]}
        file, table = swept(base.with_changes(K="synthesize", R="min_gamma"), grid, s, f"lambda_{label}")
        files.append(file)
        for cond, phi0 in conditions:
            outs = [table[params_id({"decay": lam, "x0_offset.phi": phi0})] for lam in lambdas]
            met = [limits_met(o, st, s.flight) for o in outs]
            ok_status = [o["status"] == "ok" for o in outs]
            per_limit = {
                lim: largest_passing(st.lambdas, [a and m[lim] for a, m in zip(ok_status, met)])
                for lim in ("attitude", "thrust", "error")
            }
            best = largest_passing(st.lambdas, [o["stable"] for o in outs])
            first_fail = next((lam for lam, o in zip(st.lambdas, outs) if not o["stable"]), None)
            data[f"{label}/{cond}"] = {
                "lambdas": st.lambdas, "runs": outs, "largest_afforded": best, "first_failure": first_fail,
                "largest_afforded_per_limit": per_limit, "grid_top": max(st.lambdas),
                "largest_is_grid_top": best == max(st.lambdas), "sweep_file": file,
            }  # fmt: skip
            fails = (
                ", ".join(
                    f"λ={lam:g}: {o['why']} (tilt {o['max_tilt']:.2f} rad, thrust {o['max_thrust']:.3g} m/s²)"
                    for lam, o in zip(st.lambdas, outs)
                    if not o["stable"]
                )
                or "none"
            )
            rows.append(
                [
                    label,
                    cond,
                    at_least(best, st.lambdas),
                    at_least(per_limit["attitude"], st.lambdas),
                    at_least(per_limit["thrust"], st.lambdas),
                    at_least(per_limit["error"], st.lambdas),
                    fails,
                ]
            )
    fig = sweep_figure(
        s,
        [(files[0], "two-level"), (files[1], "three-level")],
        "lambda_sweep",
        "Largest λ afforded: the peak thrust w1 (m/s²) of each stable run; runs that break a limit are marked",
        x="decay",
        y="x0_offset.phi",
        labels={"decay": "λ", "x0_offset.phi": "initial yaw (rad)", "peak_w1": "peak thrust w1 (m/s²)"},
        color="peak_w1",
    )
    summary["lambda_affordability"] = data
    doc.h(1, "4. Claim: the largest λ each architecture affords")
    doc.p(
        'The paper: "two-level hierarchical control design cannot afford λ ≥ 5, while the three-level hierarchical '
        'control design can allow λ > 20". It gives gains for λ = 3 and 10 only, so each λ here uses the '
        "synthesized design (LMIs of Lemma 1, disk centre −3λ, radius 2λ, R of eq. (6)). "
        + st.definition(s.flight)
        + " Tried λ: "
        + ", ".join(f"{v:g}" for v in st.lambdas)
        + ". No measurement noise. The table also gives the largest λ under each limit alone (status ok and that "
        "limit); a value at the top of the grid is written ≥ (nothing failed up to there). Each run is a row of "
        "the sweep files " + files_text(files) + "."
    )
    doc.table(
        ["architecture", "condition", "largest λ afforded", "tilt limit only", "thrust limit only",
         "error limit only", "failures"],
        rows,
    )  # fmt: skip
    doc.img(fig, "Largest λ afforded: the peak thrust of each stable run; marks for the runs that break a limit")
    d2, d3 = data["two-level/nominal (zero yaw)"], data["three-level/nominal (zero yaw)"]
    for d, kind in ((d2, "two"), (d3, "three")):
        d["claim"] = lambda_claim(d, st, s.flight, kind)
    c2, c3 = d2["claim"], d3["claim"]
    doc.p(
        f"**Two-level** (paper: cannot afford λ ≥ 5): the largest λ afforded is "
        f"{at_least(d2['largest_afforded'], st.lambdas)}; the claim **{c2['verdict']}** — {c2['detail']}. "
        f"With one limit at a time: {c2['per_limit_text']}. The cause is not the small-yaw simplification, which "
        "is exact at zero yaw: the interface gains grow like λ⁴ (K_b of a chain scales with λ^(r−j+1)), and "
        "correcting the initial error x_e(t0) − x(t0) that fast asks for large tilts and thrusts."
    )
    gains = " ".join(f"{g:g}" for g in s.three.tracking_gains)
    doc.p(
        f"**Three-level** (paper: can allow λ > 20): the largest λ afforded is "
        f"{at_least(d3['largest_afforded'], st.lambdas)}; the claim **{c3['verdict']}** — {c3['detail']}. "
        f"With one limit at a time: {c3['per_limit_text']}. In this architecture λ shapes only the flat reference "
        f"Σ1^d; the tracking loop (12) has gains [{gains}] that do not depend on λ, and its error dynamics do not "
        "either (section 3). λ reaches the quadrotor through the feed-forward y_d⁽⁴⁾ = u_v of the tracking law: "
        "the reference starts at ξ_d(t0) = T(x(t0)), off the plan in its derivatives, and is pulled onto the plan "
        "by gains that grow like λ⁴; the quadrotor is asked to follow it, with a thrust that grows with λ."
    )


def _claim_ok(o: Mapping[str, Any], st: StudySettings, flight: float, lim: str | None) -> bool:
    """Stable (``lim`` None) or status ok and within that one limit."""
    if lim is None:
        return bool(o["stable"])
    return o["status"] == "ok" and limits_met(o, st, flight)[lim]


def lambda_claim(d: Mapping[str, Any], st: StudySettings, flight: float, kind: str) -> dict:
    """The verdict on the paper's λ claim from the runs: "cannot afford λ ≥ 5" (two-level: every λ ≥ 5 tried
    fails) or "can allow λ > 20" (three-level: some λ > 20 tried is stable); "not decided by this grid" when
    the grid holds no λ on that side.  Also the verdict under each limit alone, and the margin of the run
    nearest the threshold."""
    lams, runs = list(d["lambdas"]), d["runs"]
    if kind == "two":
        side = [i for i, lam in enumerate(lams) if lam >= 5]

        def holds(lim):
            return all(not _claim_ok(runs[i], st, flight, lim) for i in side)
    else:
        side = [i for i, lam in enumerate(lams) if lam > 20]

        def holds(lim):
            return any(_claim_ok(runs[i], st, flight, lim) for i in side)

    if not side:
        top = max(lams)
        return {"verdict": "is not decided by this grid", "holds": None,
                "detail": f"no λ {'≥ 5' if kind == 'two' else '> 20'} was tried (the grid stops at {top:g})",
                "per_limit": {}, "per_limit_text": "—"}  # fmt: skip
    ok = holds(None)
    i0 = side[0]
    o = runs[i0]
    if kind == "two":
        detail = (
            f"at λ = {lams[i0]:g}, {violation(o, st, flight)}"
            if ok
            else "afforded at λ = " + ", ".join(f"{lams[i]:g}" for i in side if runs[i]["stable"])
        )
    else:
        good = [lams[i] for i in side if runs[i]["stable"]]
        detail = (
            "afforded at λ = " + ", ".join(f"{v:g}" for v in good)
            if ok
            else f"every λ > 20 tried fails; at λ = {lams[i0]:g}, {violation(o, st, flight)}"
        )
    per = {lim: bool(holds(lim)) for lim in ("attitude", "thrust", "error")}
    names = {"attitude": "tilt", "thrust": "thrust", "error": "error"}
    per_text = ", ".join(f"{names[k]} limit alone: {'holds' if v else 'does not hold'}" for k, v in per.items())
    return {"verdict": "holds" if ok else "does not hold", "holds": ok, "detail": detail, "per_limit": per,
            "per_limit_text": per_text}  # fmt: skip


#: The noise experiments: (name, noise kind, scenario changes, the paper's reading?).
NOISE_MODELS = (
    ("constant bias", "constant", {}, True),
    ("constant bias, compensator too", "constant", {"noise_on_compensator": True}, True),
    ("sampled uniform noise", "uniform", {}, False),
)


#: The region a certified noise bound holds over: the box the noise-free run's states sweep, widened by this share
#: of each state's span and by CERTIFIED_PAD (absolute: what a bias moves the regulated yaw by).
CERTIFIED_WIDEN = 0.25
CERTIFIED_PAD = 0.01


def certified_noise(sc, s: Study) -> dict:
    """The largest measurement noise :mod:`hierflat.robust` certifies for the design of ``sc`` on its plant.

    The plant is the study's (the full model, the yaw loop inside the certified loop), the region the box
    the noise-free run sweeps widened by :data:`CERTIFIED_WIDEN`; the certificate covers every noise with
    ``|n_i| ≤ ε`` on the 12 measured states (a constant bias or a sampled one; not the compensator states,
    which are the controller's own).  At half the certified ε, a constant bias of that size is flown and
    checked against its bound.
    """
    import time

    from ...noise import ConstantBias
    from ...robust import Region, mismatch_bound

    t0 = time.perf_counter()
    built = sc.build(s.cache)
    res = built.run()
    if not res.ok:
        return {"largest_certified": None, "why": f"the noise-free run ended {res.status.value}"}
    region = Region.around(res, widen=CERTIFIED_WIDEN, pad=CERTIFIED_PAD)
    try:
        mb = mismatch_bound(built.controller, built.plant, region)
    except ValueError as exc:
        return {"largest_certified": None, "why": str(exc)}
    eps = mb.largest_noise(rtol=0.1)
    rec = {"largest_certified": eps, "region": region.describe(), "widen": CERTIFIED_WIDEN, "pad": CERTIFIED_PAD,
           "why": None}  # fmt: skip
    if 0 < eps < math.inf:
        half = mb.with_noise(0.5 * eps)
        rb = half.bound(built.x0, built.t_span)
        n = int(math.ceil((built.t_span[1] - built.t_span[0]) / rb.max_step)) + 1
        chk = rb.check(built.run(noise=ConstantBias(0.5 * eps), t_eval=max(n, 2001)))
        rec.update(half=0.5 * eps, bound_at_half=rb.value, decay_at_half=half.rate, held_at_half=chk.held,
                   region_held_at_half=chk.region_held, max_error_at_half=chk.max_error)  # fmt: skip
    rec["seconds"] = time.perf_counter() - t0
    return rec


def noise_section(doc: Document, summary: dict, s: Study) -> None:
    st = s.st
    mags = [float(a) for a in st.magnitudes]
    data, rows, panels = {}, [], []
    certified = {}
    for label, base in (("two-level", s.two), ("three-level", s.three)):
        lam = PAPER_CLAIMS[label]["noise_lambda"]
        claim = PAPER_CLAIMS[label]["noise_claim"]
        sc0 = base.with_changes(decay=lam, K="synthesize", R="min_gamma")
        certified[label] = cert = certified_noise(sc0, s)
        for name, kind, extra, papers in NOISE_MODELS:
            grid: dict = {"noise_kind": [kind], "noise_magnitude": mags}
            seeds = list(st.seeds) if kind == "uniform" else []
            if seeds:
                grid.update({"noise_rate": [st.noise_rate], "seed": seeds})
            tag = {"constant": "constant", "uniform": "sampled"}[kind] + ("_compensator" if extra else "")
            file, table = swept(sc0.with_changes(**extra), grid, s, f"noise_{label}_{tag}")
            panels.append((file, f"{label} (λ = {lam:g}): {name}"))
            outs, ok = [], []
            for a in mags:
                if seeds:
                    per = [
                        table[params_id({"noise_kind": kind, "noise_magnitude": a, "noise_rate": st.noise_rate,
                                          "seed": sd})]
                        for sd in seeds
                    ]  # fmt: skip
                    outs.append({"seeds": seeds, "runs": per})
                    ok.append(all(o["stable"] for o in per))
                else:
                    o = table[params_id({"noise_kind": kind, "noise_magnitude": a})]
                    outs.append(o)
                    ok.append(o["stable"])
            best = largest_passing(mags, ok)
            first = next((a for a, good in zip(mags, ok) if not good), None)
            why = margin = None
            if first is not None:
                o = outs[mags.index(first)]
                bad = next(r for r in o["runs"] if not r["stable"]) if seeds else o
                why = LIMIT_MARKS.get(bad["why"], bad["why"])
                margin = violation(bad, st, s.flight)
            if papers:
                if best is not None and best >= claim:
                    verdict = "holds"
                elif first is None and max(mags) < claim:
                    verdict = f"is not decided by this grid (it stops at {max(mags):g})"
                else:
                    verdict = "does not hold: " + (
                        f"the noise-free run already fails ({margin})"
                        if first == 0.0
                        else f"at a = {first:g}, {margin}"
                    )
            else:
                verdict = "— (not the paper's noise)"
            data[f"{label}/{name}"] = {
                "decay": lam,
                "noise_model": noise_text(kind, st)
                + ("; the compensator states w1, w1_dot are biased too" if extra else ""),
                "paper_reading": papers,
                "seeds": seeds,
                "magnitudes": st.magnitudes,
                "stable": ok,
                "runs": outs,
                "largest_stable": best,
                "first_unstable": first,
                "first_unstable_why": why,
                "first_unstable_margin": margin,
                "largest_is_grid_top": best == max(mags),
                "paper_claim": claim,
                "verdict": verdict,
                "sweep_file": file,
            }  # fmt: skip
            data[f"{label}/{name}"]["largest_certified"] = None if extra else cert["largest_certified"]
            rows.append([label, fmt(lam), name, "yes" if papers else "no", at_least(best, mags),
                         "—" if first is None else f"{first:g} ({why})",
                         "— (not covered)" if extra else fmt(cert["largest_certified"]), fmt(claim),
                         verdict])  # fmt: skip
    fig = sweep_figure(
        s,
        panels,
        "noise_sweep",
        "Noise tolerance: max ‖y − η‖ (m) per run; runs that break a limit are marked",
        x="noise_magnitude",
        y="seed",
        labels={"noise_magnitude": "noise magnitude a", "seed": "seed"},
        ncols=3,
        panel_size=(4.3, 2.7),
    )
    summary["noise_tolerance"] = data
    summary["noise_certified"] = certified
    doc.h(1, "5. Claim: the largest measurement noise each architecture stays stable under")
    doc.p(
        'The paper: "We performed simulations to study the sensitivity of the controllers with respect to constant '
        'noise … the system remains stable with noise of magnitude up to 0.7 in all states with λ = 1.0" (two-level) '
        'and "up to 0.4 in all states with λ = 20" (three-level). **The paper\'s reading is a constant bias**; a '
        "sampled random noise is run too, labelled as another reading and given no verdict. Each on the paper's "
        "scenario with the synthesized design for that λ:"
    )
    doc.ul(
        [
            f"**constant bias** (the paper's reading): {noise_text('constant', st)};",
            "**constant bias, compensator too** (the paper's reading, if 'all states' includes the prolongation): "
            "the same bias also on w1 and w1_dot, which live in the controller;",
            f"**sampled uniform noise** (not the paper's reading): {noise_text('uniform', st)}; stable only if "
            f"stable for every seed in {list(st.seeds)}.",
        ]
    )
    doc.p(
        st.definition(s.flight)
        + " Magnitudes tried: "
        + ", ".join(f"{v:g}" for v in st.magnitudes)
        + ". Each run is a row of the sweep files "
        + files_text([f for f, _ in panels])
        + "."
    )
    doc.table(["architecture", "λ", "noise", "the paper's reading", "largest stable magnitude",
               "first unstable (why)", "largest certified", "paper", "verdict"], rows)  # fmt: skip
    doc.img(fig, "Noise tolerance: max ‖y − η‖ per run and magnitude; marks for the runs that break a limit")
    lines = []
    for label, c in certified.items():
        if c["largest_certified"] is None:
            lines.append(f"**{label}**: no certificate ({c['why']})")
            continue
        line = f"**{label}**: certified up to |n_i| ≤ {fmt(c['largest_certified'])}"
        if "half" in c:
            line += (
                f"; at half of it ({fmt(c['half'])}) the bound on the full model is {fmt(c['bound_at_half'])} m "
                f"(decay {fmt(c['decay_at_half'])}; the stability definition's error limit is "
                f"{fmt(st.error_limit(s.flight))} m), and a constant bias of that size flown and checked: "
                + ("held" if c["held_at_half"] else "NOT held")
                + f" (max ‖y − η‖ {fmt(c['max_error_at_half'])} m"
                + ("" if c["region_held_at_half"] else ", but the run left the region")
                + ")"
            )
        lines.append(line + f" ({c['seconds']:.1f} s)")
    doc.p(
        "**Certified, not only simulated.** The column *largest certified* is the largest bound ε on the noise of "
        "the 12 measured states (any noise with |n_i| ≤ ε, a constant bias or a sampled one) for which hierflat "
        "proves a bound on ‖y − η‖ for the quadrotor flown (the full model (13), the yaw loop included), over the "
        "box the noise-free run's states sweep widened by "
        f"{100 * CERTIFIED_WIDEN:g} % of its span and {CERTIFIED_PAD:g} (`hierflat.robust.mismatch_bound` with "
        "`noise`, `largest_noise`; the noise "
        "enters through T, a and b of the design, bounded by interval arithmetic over the region). The bound "
        "holds while the state stays in that box, which each checked run reports. It does not cover noise on "
        "the compensator states w1, w1_dot (the controller's own). The simulated magnitudes are observations "
        "of single runs; the certified ones are guarantees, and far smaller:"
    )
    doc.ul(lines)
    doc.p(
        "The paper gives neither gains for λ = 1 and λ = 20 nor its stability criterion, so a verdict here is only "
        "as good as the stated design and limits; `summary.json` holds every run."
    )


def map_section(doc: Document, summary: dict, s: Study) -> None:
    st = s.st
    lambdas = [float(lam) for lam in st.map_lambdas]
    magnitudes = [float(a) for a in st.map_magnitudes]
    data, files = {}, {}
    for label, base in (("two-level", s.two), ("three-level", s.three)):
        grid = {"decay": lambdas, "noise_kind": ["constant"], "noise_magnitude": magnitudes}
        file, table = swept(base.with_changes(K="synthesize", R="min_gamma"), grid, s, f"map_{label}")
        files[label] = file
        values = np.full((len(lambdas), len(magnitudes)), np.nan)
        whys = [["" for _ in magnitudes] for _ in lambdas]
        stable = [[False for _ in magnitudes] for _ in lambdas]
        for i, lam in enumerate(lambdas):
            for j, a in enumerate(magnitudes):
                o = table[params_id({"decay": lam, "noise_kind": "constant", "noise_magnitude": a})]
                values[i, j] = o["max_output_error"] if o["stable"] else np.nan
                whys[i][j] = o["why"]
                stable[i][j] = o["stable"]
        data[label] = {
            "lambdas": st.map_lambdas,
            "magnitudes": st.map_magnitudes,
            "max_output_error": values,
            "why": whys,
            "stable": stable,
            "largest_stable_bias": [largest_passing(magnitudes, row) for row in stable],
            "sweep_file": file,
        }
    fig = sweep_figure(
        s,
        [(files["two-level"], "two-level"), (files["three-level"], "three-level")],
        "stability_map",
        "Stability map (constant bias): max ‖y − η‖ (m); runs that break a limit are marked",
        x="noise_magnitude",
        y="decay",
        labels={"noise_magnitude": "constant bias magnitude a", "decay": "λ"},
    )
    summary["stability_map"] = data
    doc.h(1, "6. λ × noise stability map")
    doc.p(
        f"Constant bias ({noise_text('constant', s.st)}), synthesized designs, the paper's scenario. "
        + st.definition(s.flight)
        + " Each run is a row of the sweep files "
        + files_text(list(files.values()))
        + " (`hierflat plot FILE --x noise_magnitude --y decay` draws one)."
    )
    doc.img(fig, "Stability map over λ and constant-bias magnitude; numbers are max ‖y − η‖ (m)")


def same_lambda_section(doc: Document, summary: dict, s: Study) -> None:
    """The claim "if λ is chosen to be the same, we would obtain the same bound … as well as similar performance"."""
    designs = designs_of(s)
    data, rows = {}, []
    for lam, key in ((3.0, "paper/3"), (10.0, "paper/10")):
        d = designs[key]
        pair = {}
        for arch, sc in (
            ("two-level", s.two.with_changes(decay=d.decay, K=d.K, R=d.R)),
            ("three-level", s.three.with_changes(decay=d.decay, K=d.K, R=d.R)),
        ):
            res = sc.build(s.cache).run()
            pair[arch] = run_record(res, s.st, s.flight)
        o2, o3 = pair["two-level"], pair["three-level"]
        same_bound = bool(math.isclose(o2["bound"], o3["bound"], rel_tol=0.01))
        both = o2["stable"] and o3["stable"]
        final_similar = bool(both and math.isclose(o2["final_output_error"], o3["final_output_error"], rel_tol=0.2))
        max_similar = bool(both and math.isclose(o2["max_output_error"], o3["max_output_error"], rel_tol=0.2))
        if not both:
            bad = [a for a, o in pair.items() if not o["stable"]]
            why = "; ".join(f"the {a} run is not stable ({violation(pair[a], s.st, s.flight)})" for a in bad)
        else:
            why = ", ".join(
                f"{what} ‖y − η‖ {o2[k]:.4g} vs {o3[k]:.4g} ({'within' if ok else 'not within'} 20 %)"
                for what, k, ok in (("final", "final_output_error", final_similar),
                                    ("max", "max_output_error", max_similar))
            )  # fmt: skip
        data[f"{lam:g}"] = {"two-level": o2, "three-level": o3, "same_bound": same_bound,
                            "similar_performance": final_similar and max_similar, "final_similar": final_similar,
                            "max_similar": max_similar, "both_stable": both, "performance_reason": why,
                            "gamma_two_level": o2["bound_gamma"], "gamma_three_level": o3["bound_gamma"]}  # fmt: skip
        for arch, o in pair.items():
            covers = "‖y − η‖" if arch == "two-level" else "‖y_d − η‖ (reference only)"
            rows.append([fmt(lam), arch, o["status"], "yes" if o["stable"] else f"no ({violation(o, s.st, s.flight)})",
                         fmt(o["bound_initial"]), fmt(o["bound_gamma"]), fmt(o["bound"]), covers,
                         fmt(o["max_output_error"]), fmt(o["final_output_error"])])  # fmt: skip
    summary["same_lambda"] = data
    x_e = np.asarray(s.two.x0, dtype=float)
    doc.h(1, "7. Claim: the same λ gives the same bound and similar performance")
    doc.p(
        'The paper: "If λ is chosen to be the same, we would obtain the same bound on the distance between the '
        "outputs … as well as similar system performance.\" Each architecture is flown with the paper's design of "
        "λ = 3 and of λ = 10 (its printed K_b and R). The **same bound** means bounds (7) within 1 %; **similar "
        "performance** means both runs stable (section 4's definition) and their max and final ‖y − η‖ within "
        "20 %."
    )
    doc.table(["λ", "architecture", "status", "stable", "V(z0, ξ0)", "γ(‖v‖∞)", "bound (7)", "bound covers",
               "max ‖y−η‖", "final ‖y−η‖"], rows)  # fmt: skip
    parts = []
    for lam, d in data.items():
        parts.append(
            f"λ = {lam}: same bound {'yes' if d['same_bound'] else 'no'}; similar performance "
            f"{'yes' if d['similar_performance'] else 'no'} ({d['performance_reason']})"
        )
    doc.p(
        "; ".join(parts)
        + ". The design (M, K, R, λ), hence γ, is the same in both architectures, but the two bounds are not bounds "
        "on the same quantity: the two-level bound covers ‖y − η‖ of the quadrotor, the three-level bound only "
        "‖y_d − η‖ of the reference, which is why a three-level ‖y − η‖ may exceed it. They also differ through "
        "V(z0, ξ0): Σ1 starts at T(x_e(t0)) in the two-level hierarchy (the quadrotor's actual start, "
        f"{np.linalg.norm(x_e[:3] - np.asarray(s.two.plan['z0'], dtype=float)):.3g} m off the plan, thrust "
        f"w1 = {x_e[12]:g}) and at ξ_d(t0) = T(x(t0)) in the three-level one; started from the same ξ0 they "
        "would be equal by construction."
    )


def robustness_section(doc: Document, summary: dict, s: Study) -> None:
    """The claim that the three-level design is more robust: to measurement bias at the same λ (the stability
    map), and to the small-yaw simplification (the yaw maneuver)."""
    m = summary["stability_map"]
    lambdas = list(m["two-level"]["lambdas"])
    rows, per = [], []
    for i, lam in enumerate(lambdas):
        s2, s3 = m["two-level"]["stable"][i], m["three-level"]["stable"][i]
        both_nominal = bool(s2[0] and s3[0]) if m["two-level"]["magnitudes"][0] == 0 else False
        n2, n3 = sum(s2), sum(s3)
        per.append({"decay": lam, "both_afford_without_noise": both_nominal, "stable_two_level": n2,
                    "stable_three_level": n3, "largest_two_level": m["two-level"]["largest_stable_bias"][i],
                    "largest_three_level": m["three-level"]["largest_stable_bias"][i]})  # fmt: skip
        rows.append([fmt(lam), "yes" if both_nominal else "no",
                     at_least(per[-1]["largest_two_level"], m["two-level"]["magnitudes"]),
                     at_least(per[-1]["largest_three_level"], m["three-level"]["magnitudes"]),
                     f"{n2}/{len(s2)}", f"{n3}/{len(s3)}"])  # fmt: skip
    fair = [p for p in per if p["both_afford_without_noise"]]
    if not fair:
        bias_verdict = "is not decided: no λ of the map is afforded by both designs without noise"
        bias_holds = None
    else:
        bias_holds = all(p["stable_three_level"] >= p["stable_two_level"] for p in fair) and any(
            p["stable_three_level"] > p["stable_two_level"] for p in fair
        )
        bias_verdict = "holds" if bias_holds else "does not hold"
    yaw = summary["yaw_maneuver"]["runs"]
    d2 = yaw["two-level, small-yaw design (paper)"]["late_max_output_error"] - yaw[
        "two-level, exact design (full model)"]["late_max_output_error"]  # fmt: skip
    d3 = yaw["three-level, small-yaw design (paper)"]["late_max_output_error"] - yaw[
        "three-level, exact design (full model)"]["late_max_output_error"]  # fmt: skip
    yaw_holds = bool(d3 < d2)
    summary["robustness"] = {
        "per_lambda": per, "bias_verdict": bias_verdict, "bias_more_robust": bias_holds,
        "lambdas_compared": [p["decay"] for p in fair],
        "simplification_cost_two_level": d2, "simplification_cost_three_level": d3,
        "simplification_more_robust": yaw_holds,
    }  # fmt: skip
    doc.h(1, "8. Claim: the three-level design is more robust")
    doc.p(
        "The paper builds the three-level design to be robust to the simplification of the model. Two readings are "
        "evaluated. **(a) Measurement bias**: at each λ of the stability map (section 6) that both designs afford "
        "without noise, the three-level design is stable under at least as many of the biases tried, and under "
        "more at one λ at least. **(b) The small-yaw simplification**: during the yaw maneuver (section 9), the "
        "simplification raises the late max ‖y − η‖ (second half of the flight, small-yaw design minus exact "
        "design) less for the three-level design than for the two-level one."
    )
    doc.table(["λ", "both afford it without noise", "largest stable bias, two-level",
               "largest stable bias, three-level", "stable runs, two-level", "stable runs, three-level"],
              rows)  # fmt: skip
    doc.p(
        f"(a) {bias_verdict}"
        + (
            f" (compared at λ = {', '.join(f'{p:g}' for p in summary['robustness']['lambdas_compared'])})"
            if fair
            else ""
        )
        + f". (b) {'holds' if yaw_holds else 'does not hold'}: the simplification adds {d2:.3g} m to the two-level "
        f"late error and {d3:.3g} m to the three-level one."
    )
