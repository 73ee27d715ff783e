"""What a run of a scenario file writes: the JSON record of each scenario and ``report.md``."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..controllers import ThreeLevelController
from ..simulation import Result
from .builder import BuiltScenario
from .fields import _pole_data
from .schema import Scenario


def _num(x) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def clearance_record(built: BuiltScenario, res: Result) -> dict:
    """The run's closest approach to the scenario's obstacles, next to the plan's certified clearance."""
    from ..planning.reach_avoid import planned_outputs

    ws = built.workspace
    rap = built.reach_avoid
    if rap is not None:
        chk = rap.check(res)
        return {"min_distance": _num(chk.min_distance), "at_time": chk.at_time, "nearest": chk.nearest,
                "within_margin": chk.within_margin, "touched": chk.touched,
                "certified_clearance": _num(chk.certified_clearance), "margin_start": _num(rap.margin_start),
                "margin_end": _num(rap.margin_end), "speed_bound": _num(rap.speed_bound),
                "planning_s": sum(v for k, v in rap.timings.items() if k != "cell"),
                "summary": chk.summary()}  # fmt: skip
    y = planned_outputs(res, built.plan, None)
    c = ws.clearance(y)
    k = int(np.argmin(c))
    return {"min_distance": _num(c[k]), "at_time": float(res.t[k]), "nearest": ws.nearest(y[k]),
            "touched": bool(c[k] < 0), "certified_clearance": None,
            "summary": f"closest approach {c[k]:.4g} at t = {res.t[k]:.3g} s ({ws.nearest(y[k])}); the plan is not "
                       f"certified against the obstacles (plan kind {built.scenario.plan['kind']!r})"}  # fmt: skip


def robust_record(sc: Scenario, built: BuiltScenario, res: Result, *, x0=None, noise=False,
                  certificates: dict | None = None) -> dict:  # fmt: skip
    """The robust bound of a scenario's run (its ``robust`` field; see :mod:`hierflat.robust`), as data.

    The noise bound is the field's ``noise_bound``, else the run's noise model's own bound (a constant
    bias or uniform noise; a Gaussian has none).  Anything that stops the bound (a start outside the region,
    no certificate) is recorded as its ``error``, with the run's other results kept.

    ``x0`` and ``noise`` are the run's when they are not the scenario's (a sweep's runs); ``certificates``, a
    dict kept across the runs of one design, holds each noise bound's certificate (the part that costs
    seconds), so that a run only adds its own bound.
    """
    from ..robust import mismatch_bound

    spec = sc.robust
    x0 = built.x0 if x0 is None else x0
    noise = built.simulate_kwargs.get("noise") if noise is False else noise
    t0 = time.perf_counter()
    try:
        dist = None if sc.disturbance is None else [abs(float(d)) for d in sc.disturbance]  # (constant: its size)
        if noise is not None and built.simulate_kwargs.get("noise_on_compensator"):
            raise ValueError("the robust bound assumes exact compensator states; drop noise_on_compensator")
        eps = spec["noise_bound"]
        own = None if noise is None else noise.bound(built.plant.n)
        if eps is None and noise is not None:
            eps = own
            if eps is None:
                raise ValueError(f"the noise ({noise.describe()}) has no bound: give robust.noise_bound")
        elif eps is not None and own is not None and np.any(np.asarray(own, dtype=float) > float(eps)):
            raise ValueError(
                f"robust.noise_bound {eps:g} is below the run's own noise ({noise.describe()}, bound "
                f"{float(np.max(own)):g}): the bound would not cover it; raise noise_bound or drop it"
            )
        key = None if eps is None else tuple(float(e) for e in np.atleast_1d(eps))
        store = {} if certificates is None else certificates
        if key not in store:
            try:
                store[key] = mismatch_bound(built.controller, built.plant, dict(spec["region"]), noise=eps,
                                            disturbance=dist)  # fmt: skip
            except (ValueError, NotImplementedError, ArithmeticError) as exc:
                store[key] = exc
        mb = store[key]
        if isinstance(mb, Exception):
            raise mb
        rb = mb.bound(x0, built.t_span)
        chk = rb.check(res)
        return {
            "bound": _num(rb.value),
            "held": chk.held,
            "region_held": chk.region_held,
            "exit": None if chk.exit is None else {"t": chk.exit[0], "state": chk.exit[1], "value": chk.exit[2]},
            "max_error_share_of_envelope": _num(chk.max_ratio),
            "decay": _num(mb.rate),
            "noise_bound": None if eps is None else [float(e) for e in np.atleast_1d(eps)],
            "summary": chk.summary(),
            "seconds": time.perf_counter() - t0,
            "error": None,
        }
    except (ValueError, NotImplementedError, ArithmeticError) as exc:
        return {"bound": None, "held": False, "region_held": None, "error": str(exc)}


def _record(sc: Scenario, built: BuiltScenario | None, res: Result | None, error: str | None, timing: dict) -> dict:
    rec: dict[str, Any] = {"name": sc.name, "source": sc.source, "scenario": sc.to_dict()}
    if built is not None:
        sf = built.simulation_function
        rec["design"] = {
            "abstracted_outputs": [built.layout.names[i] for i in built.layout.abstracted],
            "relative_degrees": list(built.linearization.relative_degrees),
            "prolongation": dict(built.linearization.prolongation),
            "input_transform": (
                None if built.linearization.input_transform is None else built.linearization.input_transform.describe()
            ),
            "singular_set": built.linearization.singular_condition,
            "decay": sf.decay,
            "gamma_gain": sf.gamma_gain,
            "R_rule": sf.R_rule,
            "K_given": sf.K_given,
            "K": sf.K.tolist(),
            "R": sf.R.tolist(),
        }
        ctl = built.controller
        if isinstance(ctl, ThreeLevelController):
            names = [built.layout.names[i] for i in built.layout.abstracted]
            rec["design"]["tracking_gains"] = {n: g.tolist() for n, g in zip(names, ctl.tracking_gains)}
            rec["design"]["tracking_poles"] = {n: [_pole_data(complex(z)) for z in p]
                                               for n, p in zip(names, ctl.tracking_poles)}  # fmt: skip
    if res is not None:
        rec["result"] = {
            "status": res.status.value,
            "message": res.message,
            "architecture": res.architecture,
            "bound": _num(res.bound),
            "bound_held": res.bound_held,
            "max_output_error": _num(res.max_output_error),
            "final_output_error": _num(res.final_output_error),
            "max_tracking_error": _num(res.max_tracking_error),
            "final_tracking_error": None if res.tracking_error is None else _num(res.tracking_error[-1]),
            "t_stop": res.t_stop,
            "final_state": [_num(v) for v in res.x[-1]] if res.x.shape[0] else [],
            "state_names": list(res.state_names),
            "noise": res.noise,
            "method": res.method,
            "wall_time": res.wall_time,
            "rhs_evaluations": res.rhs_evaluations,
        }
        if sc.robust is not None and built is not None:
            rec["robust"] = robust_record(sc, built, res)
        if built is not None and built.workspace is not None:
            rec["obstacles"] = clearance_record(built, res)
    else:
        rec["result"] = {"status": "error", "message": error}
    rec["timing"] = timing
    return rec


def _fmt(x, spec=".4g") -> str:
    return "–" if x is None else format(x, spec)


def _show_pole_list(poles) -> str:
    out = []
    for z in (complex(str(p).replace(" ", "")) if isinstance(p, str) else complex(p) for p in poles):
        out.append(f"{z.real:.4g}" if abs(z.imag) < 1e-3 * abs(z) else f"{z.real:.4g}{z.imag:+.4g}j")
    return "[" + ", ".join(out) + "]"


def _report(path: Path, label: str, records: list[dict], total: float) -> None:
    lines = [
        f"# Scenarios of `{label}`",
        "",
        "| scenario | architecture | status | bound (7) | held | max ‖y − η‖ | final ‖y − η‖ | max ‖y − y_d‖ "
        "| run [ms] | method |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    notes = []
    for r in records:
        res = r["result"]
        sc = r["scenario"]
        if res["status"] == "error":
            lines.append(f"| {r['name']} | {sc['architecture']} | **error** | – | – | – | – | – | – | – |")
            notes.append(f"- **{r['name']}**: {res['message']}")
            continue
        lines.append(
            f"| [{r['name']}]({r['name']}.png) | {res['architecture']} | {res['status']} | {_fmt(res['bound'])} "
            f"| {'yes' if res['bound_held'] else '**no**'} | {_fmt(res['max_output_error'])} "
            f"| {_fmt(res['final_output_error'])} | {_fmt(res['max_tracking_error'])} "
            f"| {res['wall_time'] * 1e3:.1f} | {res['method']} |"
        )
        if res["message"]:
            notes.append(f"- **{r['name']}**: {res['message']}")
        design = r.get("design") or {}
        if design.get("input_transform"):
            notes.append(
                f"- {r['name']}: linearized after the input transformation {design['input_transform']}, then "
                f"prolonged {design.get('prolongation')}; the inputs reported are the new ones; singular where "
                f"{design.get('singular_set')}"
            )
        poles = design.get("tracking_poles")
        if poles:
            per = "; ".join(f"{n}: {_show_pole_list(p)}" for n, p in poles.items())
            notes.append(f"- {r['name']}: tracking loops (eq. 12) place the poles {per}")
        rob = r.get("robust")
        if rob is not None:
            if rob.get("error"):
                notes.append(f"- {r['name']}: no robust bound: {rob['error']}")
            else:
                notes.append(f"- {r['name']}: {rob['summary']} (hierflat.robust; decay {rob['decay']:.3g})")
        if sc.get("description"):
            notes.append(f"- {r['name']}: {sc['description']}")
    lines += [
        "",
        "Bound (7) is max{V(z0, ξ0), γ(‖v‖∞)} (paper, Section II-A). For two-level runs it bounds ‖y − η‖; "
        "for three-level runs it bounds the flat reference, ‖y_d − η‖, and the plant's tracking error "
        "‖y − y_d‖ is reported beside it. Run times are those of the simulation alone (not the linearization "
        "or the LMIs); the first run of a model in a process also loads, or compiles, its kernels.",
        "",
    ]
    if notes:
        lines += ["## Notes", "", *notes, ""]
    lines += [f"{len(records)} scenario(s) in {total:.1f} s; one `<name>.json` per scenario holds the numbers.", ""]
    path.write_text("\n".join(lines), encoding="utf-8")
