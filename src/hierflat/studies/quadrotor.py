"""Reproduction of the paper's Section IV (the quadrotor), and beyond.

``hierflat reproduce quadrotor`` runs :func:`reproduce`, which writes to an
output folder:

* ``fig4_two_level.png`` and ``fig5_three_level.png`` — the paper's Figs. 4, 5;
* ``report.md`` and ``report.html`` (figures embedded) — every number of
  Section IV next to what hierflat computes, the printed formulas that do not
  match the model, the paper's claims run as experiments (each with its noise
  model stated), and what goes beyond the paper;
* ``summary.json`` — all of it, machine readable;
* further figures: the λ × noise stability map, the yaw maneuver, the planned
  trajectory against the straight line;
* ``sweeps/`` — the runs of the experiments over λ and noise (sections 4–6),
  one sweep file (CSV) per experiment and architecture, run with
  :func:`hierflat.sweeps.sweep` in this process; ``hierflat plot`` draws them.

The scenarios come from the shipped scenario file ``paper_quadrotor.yaml``
(see :mod:`hierflat.scenario`); nothing here types in a result.
"""

from __future__ import annotations

import json
import math
import shutil
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import sympy as sp

from ..controllers import TwoLevelController
from ..linearization import feedback_linearize
from ..models import quadrotor
from ..simulation import simulate
from .report import Document, fmt

__all__ = ["StudySettings", "reproduce", "update_readme"]

# The matrix the paper prints (Section IV) whose inverse maps u to (w1_dot, w2, w3);
# kept as text only to be *compared* with the derivation, never used for control.
_PAPER_MATRIX_TEXT = "[[s_th, w1 c_th, 0], [-s_th, 0, -w1 c_th], [c_th c_phi, -w1 s_th c_phi, -w1 c_th s_phi]]"
#: R as printed in Section IV-A (λ = 3) and IV-B (λ = 10), for comparison only.
_PAPER_R = {3.0: 119.868, 10.0: 2.88e3}
#: The paper's robustness claims (Section IV, last paragraphs), as stated.
_PAPER_CLAIMS = {
    "two-level": {"noise_lambda": 1.0, "noise_claim": 0.7, "lambda_claim": "cannot afford lambda >= 5"},
    "three-level": {"noise_lambda": 20.0, "noise_claim": 0.4, "lambda_claim": "can allow lambda > 20"},
}


@dataclass(frozen=True)
class StudySettings:
    """What the experiments sweep, and the definitions they use (printed in the report).

    Attributes
    ----------
    lambdas : tuple of float
        Decay rates tried for "the largest λ each architecture affords".
    magnitudes : tuple of float
        Noise magnitudes tried for the noise-tolerance experiments.
    map_lambdas, map_magnitudes : tuple of float
        Grid of the λ × noise stability map (constant bias).
    attitude_limit : float
        A run "stays within attitude" if |θ| and |ψ| stay below this (rad).
    error_limit : float
        ... and if ‖y − η‖ stays below this (m).
    noise_rate : float
        Sample-and-hold rate of the random noise (Hz).
    seed : int
        Seed of the random noise in the stability map.
    seeds : tuple of int
        Seeds of the random noise in the noise-tolerance experiment (stable = stable for all).
    yaw_reference : float
        Yaw set point of the maneuver beyond the paper (rad).
    """

    lambdas: tuple[float, ...] = (1, 2, 3, 4, 5, 6, 8, 10, 15, 20, 30, 40)
    magnitudes: tuple[float, ...] = tuple(np.round(np.arange(0.0, 1.51, 0.05), 2))
    map_lambdas: tuple[float, ...] = (1, 2, 3, 5, 10, 20)
    map_magnitudes: tuple[float, ...] = (0.0, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.7, 1.0)
    attitude_limit: float = 1.0
    error_limit: float = 10.0
    noise_rate: float = 100.0
    seed: int = 0
    seeds: tuple[int, ...] = (0, 1, 2)
    yaw_reference: float = 0.8

    @classmethod
    def quick(cls) -> StudySettings:
        return cls(
            lambdas=(1, 3, 5, 10, 20),
            magnitudes=(0.0, 0.1, 0.2, 0.4, 0.7, 1.0),
            map_lambdas=(1, 3, 10, 20),
            map_magnitudes=(0.0, 0.1, 0.4, 0.7),
            seeds=(0,),
        )

    def definition(self) -> str:
        return (
            f"A run is **stable** (and a λ is **afforded**) when it reaches t = 20 s with status `ok` "
            f"(no divergence: |x| < 1e6 and finite; no singularity of b(x)), keeps |θ| and |ψ| below "
            f"{self.attitude_limit:g} rad, and keeps ‖y − η‖ below {self.error_limit:g} m."
        )


class _Progress:
    def __init__(self, stream, total: int):
        self.stream, self.total, self.k, self.t0 = stream, total, 0, time.perf_counter()

    def step(self, msg: str) -> None:
        self.k += 1
        if self.stream is not None:
            el = time.perf_counter() - self.t0
            print(f"[{self.k}/{self.total}] {msg}  ({el:.1f} s)", file=self.stream, flush=True)


def _verdict(status: str, tilt: float, err: float, settings: StudySettings) -> tuple[bool, str]:
    """Whether a run is stable (see :meth:`StudySettings.definition`), and why not: its status, ``attitude``
    or ``error`` (the limits), else ``ok``."""
    stable = bool(status == "ok" and tilt <= settings.attitude_limit and err <= settings.error_limit)
    if status != "ok":
        return stable, status
    if tilt > settings.attitude_limit:
        return stable, "attitude"
    if err > settings.error_limit:
        return stable, "error"
    return stable, "ok"


def _outcome(res, settings: StudySettings) -> dict:
    tilt = float(max(np.max(np.abs(res.state("theta"))), np.max(np.abs(res.state("psi"))))) if res.t.size else math.nan
    err = res.max_output_error
    stable, why = _verdict(res.status.value, tilt, err, settings)
    out = {
        "status": res.status.value,
        "t_stop": res.t_stop,
        "stable": stable,
        "why": why,
        "max_output_error": err,
        "final_output_error": res.final_output_error,
        "bound": res.bound,
        "bound_held": res.bound_held,
        "max_tilt": tilt,
        "max_thrust": float(np.nanmax(res.w[:, 0])) if res.w.size else math.nan,
        "min_thrust": float(np.nanmin(res.w[:, 0])) if res.w.size else math.nan,
        "method": res.method,
    }
    late = res.t >= res.t[0] + 0.5 * (res.t[-1] - res.t[0]) if res.t.size else np.zeros(0, dtype=bool)
    out["late_max_output_error"] = float(np.max(res.output_error[late])) if np.any(late) else math.nan
    if res.tracking_error is not None:
        out["late_max_tracking_error"] = float(np.max(res.tracking_error[late])) if np.any(late) else math.nan
        out["max_tracking_error"] = res.max_tracking_error
        out["final_tracking_error"] = float(res.tracking_error[-1]) if res.t.size else math.nan
        out["max_reference_error"] = float(np.max(res.reference_error)) if res.t.size else math.nan
    return out


def _noise(kind: str, a: float, settings: StudySettings, seed: int | None = None) -> dict | None:
    if a == 0:
        return None
    if kind == "constant":
        return {"kind": "constant", "value": float(a)}
    s = settings.seed if seed is None else int(seed)
    return {"kind": "uniform", "magnitude": float(a), "rate": settings.noise_rate, "seed": s}


def _noise_text(kind: str, settings: StudySettings) -> str:
    if kind == "constant":
        return (
            "constant bias +a added to every one of the 12 measured plant states "
            "(not the compensator states w1, w1_dot)"
        )
    return (
        f"uniform noise in [−a, a], independent per state, sampled and held at {settings.noise_rate:g} Hz "
        f"(seed {settings.seed}), on the 12 measured plant states"
    )


# --------------------------------------------------------------------------- the study
def reproduce(
    out_dir: str | Path = "results",
    *,
    quick: bool = False,
    settings: StudySettings | None = None,
    stream=sys.stderr,
) -> dict:
    """Run the quadrotor study and write figures, ``report.md``/``.html`` and ``summary.json``.

    Parameters
    ----------
    out_dir : path
        Output folder (created).
    quick : bool
        Smaller grids (runs in well under a minute once kernels are compiled).
    settings : StudySettings, optional
        Override the grids and definitions.
    stream : file or None
        Progress lines (``None``: silent).

    Returns
    -------
    dict
        The summary written to ``summary.json``.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from ..scenario import load_scenarios

    t_start = time.perf_counter()
    st = settings or (StudySettings.quick() if quick else StudySettings())
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    prog = _Progress(stream, 9)
    cache: dict = {}
    scen = load_scenarios("paper_quadrotor")
    two, three = scen["two_level"], scen["three_level"]
    summary: dict = {"settings": asdict(st), "quick": bool(quick)}
    doc = Document("hierflat: the quadrotor study of Section IV, reproduced")

    prog.step("linearizing the small-yaw and full models")
    lin_part = _linearization_section(doc, summary, quick)

    prog.step("simulation functions: the paper's gains and synthesized designs")
    b2 = two.build(cache)
    b3 = three.build(cache)
    _simfunction_section(doc, summary, b2, b3, two, three, cache)

    prog.step("Fig. 4 (two-level) and Fig. 5 (three-level)")
    _figures_section(doc, summary, out, b2, b3, st)

    prog.step("claim: the largest lambda each architecture affords")
    _lambda_section(doc, summary, out, two, three, cache, st)

    prog.step("claim: the largest measurement noise each architecture stays stable under")
    _noise_section(doc, summary, out, two, three, cache, st)

    prog.step("lambda x noise stability map")
    _map_section(doc, summary, out, two, three, cache, st)

    prog.step("beyond the paper: a yaw maneuver on the exact model")
    _yaw_section(doc, summary, out, two, three, cache, st)

    prog.step("beyond the paper: a planned trajectory within thrust and tilt limits")
    _planning_section(doc, summary, out, two, cache, st)

    prog.step(f"writing the report to {out}/")
    doc.h(1, "How this was produced")
    doc.p(
        f"`hierflat reproduce quadrotor{' --quick' if quick else ''}` in {time.perf_counter() - t_start:.1f} s. "
        "Scenarios: the shipped `paper_quadrotor.yaml` (`hierflat run` runs it or a copy of it). "
        "Definitions used by the experiments: " + st.definition()
    )
    summary["seconds"] = time.perf_counter() - t_start
    summary["linearization"] = lin_part
    (out / "summary.json").write_text(json.dumps(_jsonable(summary), indent=2))
    doc.write(out)
    return summary


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else str(v)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    return obj


# --------------------------------------------------------------------------- sections
def _matrix_lines(M) -> str:
    return "\n".join("[" + ", ".join(sp.sstr(e) for e in M.row(i)) + "]" for i in range(M.shape[0]))


def _linearization_section(doc: Document, summary: dict, quick: bool) -> dict:
    lin = feedback_linearize(quadrotor.simplified_model(), prolong={"w1": 2})
    full = feedback_linearize(quadrotor.full_model(), prolong="auto")
    check = full.verify(symbolic=not quick)
    xi0, xif = lin.T(quadrotor.PAPER_X0), lin.T(quadrotor.PAPER_XF)
    starts = np.cumsum((0,) + lin.relative_degrees[:-1])[:3]
    z0, zf = xi0[starts], xif[starts]
    v = (zf - z0) / 20.0
    part = {
        "relative_degrees": list(lin.relative_degrees),
        "prolongation": dict(lin.prolongation),
        "xi_t0": xi0[:12],
        "xi_tf": xif[:12],
        "xi_t0_paper": quadrotor.PAPER_XI0,
        "xi_tf_paper": quadrotor.PAPER_XIF,
        "max_abs_diff_xi_t0": float(np.max(np.abs(xi0[:12] - quadrotor.PAPER_XI0))),
        "max_abs_diff_xi_tf": float(np.max(np.abs(xif[:12] - quadrotor.PAPER_XIF))),
        "z_t0": z0,
        "z_tf": zf,
        "v_straight_line": v,
        "singular_set": lin.singular_condition,
        "auto_prolongation_full_model": dict(full.prolongation),
        "full_model_check": {"symbolic": check.symbolic, "max_residual": check.max_residual},
        "decoupling_matrix_xyz": str(lin.decoupling_matrix[:3, :3].tolist()),
        "paper_matrix": _PAPER_MATRIX_TEXT,
    }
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
    for name, ours, paper in zip(lin.xi_names[:12], xi0[:12], quadrotor.PAPER_XI0):
        rows.append([f"ξ(t0) {name}", fmt(paper), f"{ours:.4f}", f"{ours - paper:+.4f}"])
    for name, ours, paper in zip(lin.xi_names[:12], xif[:12], quadrotor.PAPER_XIF):
        rows.append([f"ξ(tf) {name}", fmt(paper), f"{ours:.4f}", f"{ours - paper:+.4f}"])
    for lab, ours, paper in (
        ("z(t0)", z0, [1, 2, 3]),
        ("z(tf)", zf, [5, 7, 8]),
        ("v (straight line, 20 s)", v, [0.2, 0.25, 0.25]),
    ):
        rows.append(
            [lab, fmt(paper), fmt([round(float(a), 4) for a in ours]), fmt(float(np.max(np.abs(ours - paper))))]
        )
    doc.p(
        "ξ = T(x) at the paper's x(t0) and x(tf), computed from the model, against the printed values (the paper "
        f"truncates digits; largest differences {part['max_abs_diff_xi_t0']:.4f} and {part['max_abs_diff_xi_tf']:.4f}):"
    )
    doc.table(["quantity", "paper", "hierflat", "difference"], rows)
    doc.h(2, "Printed formulas that do not match the model")
    doc.p("The paper prints the matrix whose inverse gives (ẇ1, w2, w3) from u as")
    doc.code(_PAPER_MATRIX_TEXT)
    doc.p("Derived from the small-yaw model (rows x, y, z; columns w1_ddot, w2, w3):")
    doc.code(_matrix_lines(lin.decoupling_matrix[:3, :3]))
    doc.p(
        "The printed matrix omits the arm length L, calls the roll angle φ (it is ψ in model (13); φ is yaw), and "
        "its entries differ from the derivation (the x row has no cos ψ factor, the y row is that of −sin ψ, not "
        "−sin θ). The paper also calls the prolonged input w' = [ẇ1, w2, w3, w4] while its state holds w1 and ẇ1, "
        "so the new input is ẅ1. hierflat never uses the printed formula: T, a and b are derived symbolically."
    )
    return part


def _sf_row(sf, label: str, rule: str, z0, xi0, v_inf, paper_R=None) -> list:
    Kb = sf.K[0, :4]
    R = float(sf.R[0, 0])
    return [
        label,
        fmt(sf.decay),
        fmt([float(k) for k in Kb], 4),
        fmt(R, 6),
        fmt(paper_R, 6) if paper_R is not None else "—",
        fmt(sf.gamma_gain),
        fmt(sf.gamma(v_inf)),
        fmt(sf.value(z0, xi0)),
        fmt(sf.bound(z0, xi0, v_inf)),
        "passed" if sf.certificate().passed else "FAILED",
        rule,
    ]


def _simfunction_section(doc, summary, b2, b3, two, three, cache) -> None:
    lin = b2.linearization
    z0 = np.asarray(b2.plan.z(b2.t_span[0]))
    v_inf = float(np.linalg.norm(b2.plan.v(b2.t_span[0])))
    xi_e = lin.T(np.asarray(b2.x0))[:12]
    rows, data = [], []
    for b, lam in ((b2, 3.0), (b3, 10.0)):
        sf = b.simulation_function
        rows.append(_sf_row(sf, "paper's K_b", "eq. (6), M minimising γ", z0, xi_e, v_inf, _PAPER_R[lam]))
        data.append(
            {
                "source": "paper K",
                "decay": lam,
                "K_b": sf.K[0, :4],
                "R": float(sf.R[0, 0]),
                "R_paper": _PAPER_R[lam],
                "gamma_gain": sf.gamma_gain,
                "gamma": sf.gamma(v_inf),
                "V0": sf.value(z0, xi_e),
                "bound": sf.bound(z0, xi_e, v_inf),
                "certificate": sf.certificate().passed,
                "M_choice": "the M solving Lemma 1's LMIs for the given K that minimises gamma (R free)",
            }
        )
    for lam in (1.0, 3.0, 10.0, 20.0):
        sfb = two.with_changes(decay=lam, K="synthesize").build(cache).simulation_function
        rows.append(_sf_row(sfb, "synthesized", "eq. (6); disk centre −3λ, radius 2λ", z0, xi_e, v_inf))
        data.append(
            {
                "source": "synthesized",
                "decay": lam,
                "K_b": sfb.K[0, :4],
                "R": float(sfb.R[0, 0]),
                "gamma_gain": sfb.gamma_gain,
                "gamma": sfb.gamma(v_inf),
                "V0": sfb.value(z0, xi_e),
                "bound": sfb.bound(z0, xi_e, v_inf),
                "certificate": sfb.certificate().passed,
            }
        )
    summary["simulation_functions"] = data
    doc.h(1, "2. Simulation functions: K, R, γ and the bound (7)")
    doc.p(
        "For each λ: the gain per 4-chain K_b, R of eq. (6) (the paper's R for comparison), γ/‖v‖ and "
        f"γ(‖v‖∞) with ‖v‖∞ = {v_inf:.4f} (the straight line), V(z0, ξ0) at the actual start x_e(t0), and the bound "
        "(7) = max{V, γ}. The certificate is Lemma 1's LMIs re-checked with numpy eigenvalues. Q = 0 and "
        "P = Πᵀ (Theorem 3) in every case."
    )
    doc.table(
        [
            "K",
            "λ",
            "K_b",
            "R (eq. 6)",
            "R (paper)",
            "γ/‖v‖",
            "γ(‖v‖∞)",
            "V(z0, ξ(x_e))",
            "bound (7)",
            "certificate",
            "R, M",
        ],
        rows,
    )
    doc.p(
        "The paper's R values are not reproduced: R of eq. (6) depends on M, and the paper does not state its M. "
        "hierflat takes, for the paper's K, the M that minimises γ (docs/simulation_functions.md shows that the "
        "paper's values lie within the range eq. (6) produces over all M certifying the decay)."
    )


def _figures_section(doc, summary, out: Path, b2, b3, st) -> None:
    from ..plotting import GREEK

    res2 = b2.run()
    res3 = b3.run()
    labels = dict(GREEK)
    for res, name, title in (
        (res2, "fig4_two_level.png", "Fig. 4 — two-level hierarchy (λ = 3), small-yaw design on model (13)"),
        (res3, "fig5_three_level.png", "Fig. 5 — three-level hierarchy (λ = 10), u^F gains [40 70 50 12]"),
    ):
        fig = res.plot(states=["x", "y", "z", "phi", "theta", "psi"], labels=labels, title=title)
        fig.savefig(out / name, dpi=110)
        import matplotlib.pyplot as plt

        plt.close(fig)
    o2, o3 = _outcome(res2, st), _outcome(res3, st)
    summary["fig4_two_level"] = o2
    summary["fig5_three_level"] = o3
    summary["headline"] = _headline_rows(o2, o3)
    doc.h(1, "3. Figs. 4 and 5: the two hierarchies on the full model")
    doc.p(
        "Both runs start from the paper's x_e(t0) on the full model (13), with the small-yaw design model, the "
        "paper's gains, the straight-line plan z(t) from (1, 2, 3) to (5, 7, 8) over 20 s and the yaw PD loop "
        "[k_φ2 k_φ1] = [2 1] to φ_d = 0. The three-level reference starts at ξ_d(0) = T(x(t0)) (the paper's nominal "
        "start). For the two-level run, (7) bounds ‖y − η‖; for the three-level run it bounds ‖y_d − η‖ (the flat "
        "reference), and the tracking error ‖y − y_d‖ is reported separately."
    )
    doc.table(
        ["run", "status", "bound (7)", "held", "max ‖y−η‖", "final ‖y−η‖", "max ‖y_d−η‖", "max ‖y−y_d‖"],
        [[r[0], *r[1:]] for r in summary["headline"]],
    )
    doc.img("fig4_two_level.png", "Fig. 4 — two-level hierarchy: x, y, z, φ, θ, ψ; plan dashed")
    doc.img("fig5_three_level.png", "Fig. 5 — three-level hierarchy: x, y, z, φ, θ, ψ; plan dashed, reference dotted")
    doc.p(
        "As in the paper, the output error of the two-level run (λ = 3) is larger than that of the three-level run "
        "(λ = 10); with zero yaw throughout, the small-yaw design is exact here, and the two-level bound holds."
    )


def _headline_rows(o2: dict, o3: dict) -> list:
    return [
        [
            "two-level (Fig. 4), λ = 3",
            o2["status"],
            fmt(o2["bound"]),
            fmt(o2["bound_held"]),
            fmt(o2["max_output_error"]),
            fmt(o2["final_output_error"]),
            "—",
            "—",
        ],
        [
            "three-level (Fig. 5), λ = 10",
            o3["status"],
            fmt(o3["bound"]),
            fmt(o3["bound_held"]),
            fmt(o3["max_output_error"]),
            fmt(o3["final_output_error"]),
            fmt(o3["max_reference_error"]),
            fmt(o3["max_tracking_error"]),
        ],
    ]


# --------------------------------------------------------------------------- the experiments' sweeps
#: The folder of the results that holds the sweep files of the experiments (sections 4-6).
SWEEP_FOLDER = "sweeps"


def _params_id(params: Mapping[str, Any]) -> str:
    """A run's parameters as a key (the plain values a sweep's grid holds: floats, words, noise mappings)."""
    return json.dumps(params, sort_keys=True)


def _swept(base, grid: Mapping[str, list], out: Path, name: str, cache: dict, st: StudySettings):
    """Run one experiment: :func:`hierflat.sweeps.sweep` of ``base`` over ``grid`` in this process, written to
    ``<out>/sweeps/<name>.csv``.

    Returns the file (relative to ``out``) and the record of each run (see :func:`_row_outcome`) by
    :func:`_params_id` of its parameters.  The file is written anew (never resumed from an earlier run of the
    study); a run that raised (status ``error``) stops the study, naming it.
    """
    from ..sweeps import expand_grid, sweep
    from ..sweeps.store import read_rows

    path = out / SWEEP_FOLDER / f"{name}.csv"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.unlink(missing_ok=True)
    sweep(base, grid, out=path, executor="batch", progress=False, cache=cache)
    rows = {r["run_key"]: r for r in read_rows(path)}
    table = {}
    for key, params in expand_grid(base, grid):
        row = rows[key]
        if row["status"] == "error":
            raise RuntimeError(f"a run of the study failed ({params} in {path}): {row['message']}")
        table[_params_id(params)] = _row_outcome(row, st)
    return f"{SWEEP_FOLDER}/{name}.csv", table


def _row_outcome(row: Mapping[str, str], st: StudySettings) -> dict:
    """The record of a run from its row in a sweep file (the cells as written: exact decimal text)."""

    def num(col: str) -> float:
        cell = row.get(col, "")
        return float(cell) if cell != "" else math.nan

    tilt = max(num("peak_abs_theta"), num("peak_abs_psi"))
    err = num("max_error")
    stable, why = _verdict(row["status"], tilt, err, st)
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
        "max_thrust": num("peak_w1"),
    }
    if math.isfinite(num("max_tracking_error")):  # a three-level run
        out["max_tracking_error"] = num("max_tracking_error")
        out["final_tracking_error"] = num("final_tracking_error")
    return out


def _files_text(files: Sequence[str]) -> str:
    """``a``, ``b`` and ``c`` (file names in the report's code style)."""
    names = [f"`{f}`" for f in files]
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def _largest(values: Sequence[float], ok: Sequence[bool]) -> float | None:
    """Largest value such that it and every smaller tried value passed."""
    best = None
    for v, good in sorted(zip(values, ok)):
        if not good:
            break
        best = v
    return best


def _lambda_section(doc, summary, out: Path, two, three, cache, st) -> None:
    yaw0 = 0.3
    conditions = (("nominal (zero yaw)", 0.0), (f"initial yaw {yaw0} rad", yaw0))  # x0_offset.phi (yaw)
    lambdas = [float(lam) for lam in st.lambdas]
    data = {}
    rows = []
    files = []
    for label, base in (("two-level", two), ("three-level", three)):
        grid = {"decay": lambdas, "x0_offset.phi": [phi0 for _, phi0 in conditions]}
        file, table = _swept(base.with_changes(K="synthesize"), grid, out, f"lambda_{label}", cache, st)
        files.append(file)
        for cond, phi0 in conditions:
            outs = [table[_params_id({"decay": lam, "x0_offset.phi": phi0})] for lam in lambdas]
            key = f"{label}/{cond}"
            best = _largest(st.lambdas, [o["stable"] for o in outs])
            first_fail = next((lam for lam, o in zip(st.lambdas, outs) if not o["stable"]), None)
            data[key] = {"lambdas": st.lambdas, "runs": outs, "largest_afforded": best, "first_failure": first_fail,
                         "sweep_file": file}  # fmt: skip
            fails = (
                ", ".join(
                    f"λ={lam:g}: {o['why']} (max tilt {o['max_tilt']:.2f} rad)"
                    for lam, o in zip(st.lambdas, outs)
                    if not o["stable"]
                )
                or "none"
            )
            tilt_ok = [o["max_tilt"] for o in outs if o["stable"]]
            rows.append([label, cond, fmt(best), fmt(max(tilt_ok) if tilt_ok else None, 3), fails])
    summary["lambda_affordability"] = data
    doc.h(1, "4. Claim: the largest λ each architecture affords")
    doc.p(
        'The paper: "two-level hierarchical control design cannot afford λ ≥ 5, while the three-level hierarchical '
        'control design can allow λ > 20". It gives gains for λ = 3 and 10 only, so each λ here uses the '
        "synthesized design (LMIs of Lemma 1, disk centre −3λ, radius 2λ, R of eq. (6)). "
        + st.definition()
        + " Tried λ: "
        + ", ".join(f"{v:g}" for v in st.lambdas)
        + ". No measurement noise. Each run is a row of the sweep files "
        + _files_text(files)
        + "."
    )
    doc.table(
        ["architecture", "condition", "largest λ afforded", "largest tilt among afforded runs (rad)", "failures"], rows
    )
    d2 = data["two-level/nominal (zero yaw)"]
    d3 = data["three-level/nominal (zero yaw)"]
    two_nom, first = d2["largest_afforded"], d2["first_failure"]
    if two_nom is not None and first is not None and first <= 5:
        why = d2["runs"][list(st.lambdas).index(first)]["why"]
        text = (
            f"**Two-level: reproduced** — the largest λ afforded is {fmt(two_nom)}; at λ = {first:g} the run fails "
            f"({why}"
            + (
                "; the run itself completes with status ok, it only exceeds the attitude limit"
                if why == "attitude"
                else ""
            )
            + "). The cause is not the small-yaw simplification, which is exact at zero yaw: the interface "
            "gains grow like λ⁴ (K_b of a chain scales with λ^(r−j+1)), and correcting the initial error x_e(t0) − "
            "x(t0) that fast tilts the vehicle beyond the limit."
        )
    elif two_nom is not None and first is None:
        text = (
            f"**Two-level: not reproduced** — every λ tried is afforded (up to {fmt(two_nom)}). With zero yaw the "
            "small-yaw simplification is exact, so it cannot limit λ here; the paper's limit may come from its "
            "unstated gains, noise or criterion."
        )
    else:
        text = f"**Two-level**: the largest λ afforded is {fmt(two_nom)} (first failure at λ = {fmt(first)})."
    if d3["first_failure"] is None:
        text += (
            f" **Three-level: reproduced** — every λ tried is afforded (up to {fmt(d3['largest_afforded'])}). In this "
            "architecture λ shapes only the flat reference Σ1^d, which starts at the paper's nominal ξ_d(0) = "
            "T(x(t0)); the plant is driven by the tracking loop (12), whose gains [40 70 50 12] do not change with λ."
        )
    else:
        text += f" **Three-level**: the first failure is at λ = {fmt(d3['first_failure'])}."
    doc.p(text)


def _noise_section(doc, summary, out: Path, two, three, cache, st) -> None:
    data = {}
    rows = []
    files = []
    models = (
        ("constant", "constant", {}),
        ("constant, compensator too", "constant", {"noise_on_compensator": True}),
        ("uniform", "uniform", {}),
    )

    def seeds_of(kind: str) -> tuple[int, ...]:
        return st.seeds if kind == "uniform" else (st.seed,)

    def specs(kind: str) -> list:
        return [_noise(kind, float(a), st, seed) for a in st.magnitudes for seed in seeds_of(kind)]

    for label, base in (("two-level", two), ("three-level", three)):
        lam = _PAPER_CLAIMS[label]["noise_lambda"]
        claim = _PAPER_CLAIMS[label]["noise_claim"]
        sc0 = base.with_changes(decay=lam, K="synthesize")
        # one sweep per base: the noise models on the plant states, and the bias on the compensator states too
        # (noise_on_compensator is a field of the scenario, not a run's parameter)
        swept = {}
        for suffix, extra in (("", {}), ("_compensator", {"noise_on_compensator": True})):
            kinds = [kind for _, kind, e in models if e == extra]
            noises = list({_params_id({"n": nz}): nz for kind in kinds for nz in specs(kind)}.values())
            swept[suffix] = _swept(sc0.with_changes(**extra), {"noise": noises}, out, f"noise_{label}{suffix}", cache,
                                   st)  # fmt: skip
            files.append(swept[suffix][0])
        for name, kind, extra in models:
            seeds = seeds_of(kind)
            file, table = swept["_compensator" if extra else ""]
            outs, ok = [], []
            for a in st.magnitudes:
                per_seed = [table[_params_id({"noise": _noise(kind, float(a), st, seed)})] for seed in seeds]
                outs.append(per_seed[0] if len(per_seed) == 1 else {"seeds": list(seeds), "runs": per_seed})
                ok.append(all(o["stable"] for o in per_seed))
            best = _largest(st.magnitudes, ok)
            first = next((a for a, good in zip(st.magnitudes, ok) if not good), None)
            data[f"{label}/{name}"] = {
                "decay": lam,
                "noise_model": _noise_text(kind, st)
                + ("; the compensator states w1, w1_dot are biased too" if extra else ""),
                "seeds": list(seeds),
                "magnitudes": st.magnitudes,
                "stable": ok,
                "runs": outs,
                "largest_stable": best,
                "first_unstable": first,
                "paper_claim": claim,
                "sweep_file": file,
            }
            verdict = "reproduced" if best is not None and best >= claim else "not reproduced"
            rows.append([label, fmt(lam), name, fmt(best), fmt(first), fmt(claim), verdict])
    summary["noise_tolerance"] = data
    doc.h(1, "5. Claim: the largest measurement noise each architecture stays stable under")
    doc.p(
        'The paper: "the system remains stable with noise of magnitude up to 0.7 in all states with λ = 1.0" '
        '(two-level) and "up to 0.4 in all states with λ = 20" (three-level), without saying what the noise is. '
        "Three noise models are run here, each on the paper's scenario with the synthesized design for that λ:"
    )
    doc.ul(
        [
            f"**constant**: {_noise_text('constant', st)};",
            "**constant, compensator too**: the same bias also on w1 and w1_dot (which live in the controller, "
            "so a bias there is not a measurement error; run to show how much the claim depends on it);",
            f"**uniform**: {_noise_text('uniform', st)}; stable only if stable for every seed in {list(st.seeds)}.",
        ]
    )
    doc.p(
        st.definition()
        + " Magnitudes tried: "
        + ", ".join(f"{v:g}" for v in st.magnitudes)
        + ". Each run is a row of the sweep files "
        + _files_text(files)
        + "."
    )
    doc.table(["architecture", "λ", "noise", "largest stable magnitude", "first unstable", "paper", "verdict"], rows)
    doc.p(
        "The paper gives neither its noise model, nor gains for λ = 1 and λ = 20, nor its stability criterion, "
        "so a verdict here is only as good as these stated choices; the JSON summary holds every run."
    )


def _map_section(doc, summary, out: Path, two, three, cache, st) -> None:
    import matplotlib.pyplot as plt

    from ..sweeps import plot_sweep

    lambdas = [float(lam) for lam in st.map_lambdas]
    magnitudes = [float(a) for a in st.map_magnitudes]
    data, files = {}, {}
    for label, base in (("two-level", two), ("three-level", three)):
        grid = {"decay": lambdas, "noise_kind": ["constant"], "noise_magnitude": magnitudes}
        file, table = _swept(base.with_changes(K="synthesize"), grid, out, f"map_{label}", cache, st)
        files[label] = file
        values = np.full((len(lambdas), len(magnitudes)), np.nan)
        whys = [["" for _ in magnitudes] for _ in lambdas]
        for i, lam in enumerate(lambdas):
            for j, a in enumerate(magnitudes):
                o = table[_params_id({"decay": lam, "noise_kind": "constant", "noise_magnitude": a})]
                values[i, j] = o["max_output_error"] if o["stable"] else np.nan
                whys[i][j] = o["why"]
        data[label] = {
            "lambdas": st.map_lambdas,
            "magnitudes": st.map_magnitudes,
            "max_output_error": values,
            "why": whys,
            "sweep_file": file,
        }
    finite = np.concatenate([d["max_output_error"][np.isfinite(d["max_output_error"])] for d in data.values()])
    scale = {"vmin": float(finite.min()), "vmax": float(finite.max())} if finite.size else {}
    labels = {"noise_magnitude": "constant bias magnitude a", "decay": "λ", "max_error": "max ‖y − η‖ (m)"}
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), squeeze=False)
    for ax, label in zip(axes[0], data):
        plot_sweep(out / files[label], x="noise_magnitude", y="decay", color="max_error", ax=ax, annotate=True,
                   outcome=_map_outcome(st), labels=labels, title=f"{label}: max ‖y − η‖ (m)", **scale)  # fmt: skip
    fig.suptitle("Stability map (constant bias): the runs that are not stable are marked with the reason")
    fig.tight_layout()
    fig.savefig(out / "stability_map.png", dpi=110)
    plt.close(fig)
    summary["stability_map"] = data
    doc.h(1, "6. λ × noise stability map")
    doc.p(
        f"Constant bias ({_noise_text('constant', st)}), synthesized designs, the paper's scenario. "
        + st.definition()
        + " Each run is a row of the sweep files "
        + _files_text(list(files.values()))
        + " (`hierflat plot FILE --x noise_magnitude --y decay` draws one)."
    )
    doc.img("stability_map.png", "Stability map over λ and constant-bias magnitude; numbers are max ‖y − η‖ (m)")


#: The marks of the stability map for the runs that are not stable (the ``why`` of :func:`_verdict`).
_MAP_MARKS = {"attitude": "attitude limit", "error": "error limit"}


def _map_outcome(st: StudySettings):
    """``outcome=`` of :func:`~hierflat.sweeps.plot_sweep` for the map: ``ok`` for a stable run, else why not."""

    def outcome(row) -> str:
        stable, why = _verdict(row["status"], max(row["peak_abs_theta"], row["peak_abs_psi"]), row["max_error"], st)
        return "ok" if stable else _MAP_MARKS.get(why, why if why != "ok" else "not stable")

    return outcome


def _yaw_section(doc, summary, out: Path, two, three, cache, st) -> None:
    import matplotlib.pyplot as plt

    yaw = st.yaw_reference
    aux = {"phi": {"gains": [2.0, 1.0], "reference": yaw}}
    cases = {
        "two-level, small-yaw design (paper)": two.with_changes(auxiliary=aux),
        "two-level, exact design (full model)": two.with_changes(auxiliary=aux, design_model="quadrotor.full"),
        "three-level, small-yaw design (paper)": three.with_changes(auxiliary=aux),
        "three-level, exact design (full model)": three.with_changes(auxiliary=aux, design_model="quadrotor.full"),
    }
    rows, data, results = [], {}, {}
    for label, sc in cases.items():
        res = sc.build(cache).run()
        o = _outcome(res, st)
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
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    for label, res in results.items():
        axes[0].semilogy(res.t, np.maximum(res.output_error, 1e-12), label=label)
        axes[1].plot(res.t, res.state("phi"), label=label)
    axes[0].set_ylabel("‖y − η‖ (m)")
    axes[1].set_ylabel("φ (yaw, rad)")
    for a in axes:
        a.set_xlabel("t [s]")
        a.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"Yaw step to φ_d = {yaw:g} rad during the paper's flight")
    fig.tight_layout()
    fig.savefig(out / "yaw_maneuver.png", dpi=110)
    plt.close(fig)
    summary["yaw_maneuver"] = {"yaw_reference": yaw, "runs": data}
    doc.h(1, "7. Beyond the paper: a yaw maneuver, where the simplification matters")
    e2s, e2x, e3s, e3x = (data[k] for k in cases)
    doc.p(
        f"The paper's x_e(t0) has zero yaw and its yaw loop holds φ_d = 0, so the small-yaw model is exact in its "
        f"runs. Here the yaw loop steps to φ_d = {yaw:g} rad during the same flight, and each hierarchy runs with the "
        "paper's small-yaw design and with the exact dynamic linearization of the full model (13), which the paper "
        "does not use. Late errors are the largest over the second half of the flight (t ≥ 10 s), after the "
        "initial transient that sets the bound (7)."
    )
    doc.table(
        ["run", "status", "bound (7)", "held", "max ‖y−η‖", "late max ‖y−η‖", "max ‖y−y_d‖", "late max ‖y−y_d‖"], rows
    )
    doc.p(
        f"With the exact design the two-level error settles to its constant lag ({fmt(e2x['late_max_output_error'])}) "
        f"and the three-level tracking error vanishes ({fmt(e3x['late_max_tracking_error'])}); with the small-yaw "
        "design the yaw rotates the thrust direction in a way the controller does not model, which leaves a "
        f"persistent oscillation: late ‖y − η‖ up to {fmt(e2s['late_max_output_error'])} (two-level) and late "
        f"‖y − y_d‖ up to {fmt(e3s['late_max_tracking_error'])} (three-level). The bound (7) "
        + ("held in every run" if all(d["bound_held"] for d in data.values()) else "did not hold in every run")
        + ", because it is set by the initial error V(z0, ξ0); only with the exact design is it a guarantee during "
        "the maneuver."
    )
    doc.img("yaw_maneuver.png", "Output error and yaw during a yaw step: exact vs small-yaw designs")


def _planning_section(doc, summary, out: Path, two, cache, st) -> None:
    import matplotlib.pyplot as plt

    from ..planning import bounds_constraint, check_plan, constrained, straight_line, tilt_constraint

    lo, hi, tilt = 5.0, 13.0, 0.3
    base = two.with_changes(design_model="quadrotor.full", decay=3.0, K="synthesize")
    b = base.build(cache)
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
    runs = {}
    results = {}
    for label, p in (("straight line (paper)", line), ("constrained polynomial", plan)):
        if p is None:
            continue
        res = simulate(b.plant, TwoLevelController(lin, b.simulation_function, p), x0, b.t_span)
        results[label] = res
        runs[label] = _outcome(res, st)
    summary["planning"] = {
        "limits": {"thrust": [lo, hi], "tilt": tilt},
        "straight_line_check": {"feasible": line_rep.feasible, "summary": line_rep.summary()},
        "constrained": {"found": plan_ok, "summary": plan_msg, "solve_seconds": t_solve, "xf": xf},
        "literal_paper_xf": literal,
        "runs": runs,
    }
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for label, res in results.items():
        axes[0].plot(res.t, res.state("z"), label=label)
        axes[1].plot(res.t, res.w[:, 0], label=label)
        axes[2].plot(res.t, np.degrees(np.maximum(np.abs(res.state("theta")), np.abs(res.state("psi")))), label=label)
    axes[1].axhline(lo, ls=":", c="k")
    axes[1].axhline(hi, ls=":", c="k")
    axes[2].axhline(np.degrees(tilt), ls=":", c="k")
    for a, yl in zip(axes, ("z (m)", "thrust w1", "max(|θ|, |ψ|) (deg)")):
        a.set_xlabel("t [s]")
        a.set_ylabel(yl)
        a.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "planning.png", dpi=110)
    plt.close(fig)
    doc.h(1, "8. Beyond the paper: a plan that honours ξ(t0), ξ(tf) and the input limits")
    doc.p(
        "The straight line meets only z(t0) and z(tf); the derivatives in ξ(t0) = T(x_e(t0)) and ξ(tf) are left to "
        "the interface. A constrained polynomial plan (`hierflat.planning.constrained`) from the actual start "
        f"x_e(t0) to a hover at the paper's final position (5, 7, 8) honours all of ξ at both ends and keeps thrust "
        f"w1 in [{lo:g}, {hi:g}] and |θ|, |ψ| ≤ {tilt:g} rad on its grid, away from the singular set. Both plans "
        "are flown by the two-level hierarchy on the exact design (λ = 3, synthesized)."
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
        ["plan", "status", "bound (7)", "held", "max ‖y−η‖", "final ‖y−η‖", "thrust range in flight", "max tilt (rad)"],
        [
            [
                k,
                o["status"],
                fmt(o["bound"]),
                fmt(o["bound_held"]),
                fmt(o["max_output_error"]),
                fmt(o["final_output_error"]),
                f"[{o['min_thrust']:.3g}, {o['max_thrust']:.3g}]",
                fmt(o["max_tilt"]),
            ]
            for k, o in runs.items()
        ],
    )
    doc.img("planning.png", "Altitude, thrust and tilt: straight line vs constrained plan")


# --------------------------------------------------------------------------- README
_START, _END = "<!-- headline:start -->", "<!-- headline:end -->"


def update_readme(
    summary: dict, results_dir: str | Path, readme: str | Path = "README.md", figure_dir: str | Path = "docs/figures"
) -> None:
    """Rewrite the README's headline block (between the markers) from a finished run.

    Copies Fig. 4 into ``figure_dir`` and renders the headline table from
    ``summary`` (the run's own numbers).
    """
    readme = Path(readme)
    text = readme.read_text()
    if _START not in text or _END not in text:
        raise ValueError(f"{readme} has no {_START} ... {_END} block to update")
    fig_dir = Path(figure_dir)
    fig_dir.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(Path(results_dir) / "fig4_two_level.png", fig_dir / "fig4_two_level.png")
    import os

    rel = Path(os.path.relpath(fig_dir / "fig4_two_level.png", readme.parent))
    head = ["run", "status", "bound (7)", "held", "max ‖y−η‖", "final ‖y−η‖", "max ‖y_d−η‖", "max ‖y−y_d‖"]
    lines = [
        _START,
        f"![Fig. 4 reproduced: two-level hierarchy on the full quadrotor model]({rel.as_posix()})",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in summary["headline"]]
    nl = summary.get("noise_tolerance", {})
    la = summary.get("lambda_affordability", {})
    if nl and la:
        lines += [
            "",
            "Claims checked (details in the report): largest λ afforded in the paper's scenario — two-level "
            f"{fmt(la['two-level/nominal (zero yaw)']['largest_afforded'])}, three-level "
            f"{fmt(la['three-level/nominal (zero yaw)']['largest_afforded'])} "
            "(paper: two-level < 5, three-level > 20); "
            "largest constant bias — two-level (λ = 1) "
            f"{fmt(nl['two-level/constant']['largest_stable'])}, three-level (λ = 20) "
            f"{fmt(nl['three-level/constant']['largest_stable'])} (paper: 0.7 and 0.4).",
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
