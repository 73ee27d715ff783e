"""Reproduction of the paper's Section IV (the quadrotor), and beyond.

``hierflat reproduce quadrotor`` runs :func:`reproduce`, which writes to an
output folder:

* ``report.md`` and ``report.html`` (figures embedded).  Its first section,
  "Paper vs hierflat", lists every number and claim of Section IV with the
  value hierflat computes, the difference and a verdict; then the inputs of
  the study, the linearization, the simulation functions and the bound (7),
  Figs. 4 and 5 flown with the paper's design (printed K_b and R) and with
  hierflat's eq. (6) design beside them, the paper's claims run as
  experiments with stated physical limits, what goes beyond the paper, the
  errata (each with the computation that shows it) and the provenance;
* ``summary.json`` — all of it, machine readable; every number of the
  "Paper vs hierflat" table names the field it comes from;
* figures as PNG (200 dpi), PDF and SVG: the flights, their output error
  against the bound (7), the experiments' sweeps (drawn by
  :func:`hierflat.sweeps.plot_sweep`), the yaw maneuver and the planned
  trajectory;
* ``sweeps/`` — the runs of the experiments, one sweep file (CSV) per
  experiment and architecture, run with :func:`hierflat.sweeps.sweep`
  (``executor`` / ``scheduler`` choose where: this machine or a Dask
  cluster); ``hierflat plot`` draws them.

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
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import sympy as sp

from ..controllers import TwoLevelController
from ..linearization import feedback_linearize
from ..models import quadrotor
from ..simfunction import min_gamma_R_range
from ..simulation import simulate
from . import quadrotor_errata as errata
from .figures import error_bound_figure, flight_figure, save_figure
from .provenance import provenance
from .report import Document, fmt

__all__ = ["StudySettings", "reproduce", "update_readme"]

# The matrix the paper prints (Section IV) whose inverse maps u to (w1_dot, w2, w3);
# kept as text only to be *compared* with the derivation, never used for control.
_PAPER_MATRIX_TEXT = "[[s_th, w1 c_th, 0], [-s_th, 0, -w1 c_th], [c_th c_phi, -w1 s_th c_phi, -w1 c_th s_phi]]"
#: R as printed in Section IV-A (λ = 3) and IV-B (λ = 10), for comparison only (the scenarios hold it too).
_PAPER_R = {3.0: 119.868, 10.0: 2.88e3}
#: The paper's robustness claims (Section IV, last paragraphs), as stated.
_PAPER_CLAIMS = {
    "two-level": {"noise_lambda": 1.0, "noise_claim": 0.7, "lambda_claim": "cannot afford λ ≥ 5"},
    "three-level": {"noise_lambda": 20.0, "noise_claim": 0.4, "lambda_claim": "can allow λ > 20"},
}
#: The figure formats written (PNG at 200 dpi for the report, PDF and SVG for a paper).
_FORMATS = ("png", "pdf", "svg")


@dataclass(frozen=True)
class StudySettings:
    """What the experiments sweep, and the limits that define a run as stable (printed in the report).

    Attributes
    ----------
    lambdas : tuple of float
        Decay rates tried for "the largest λ each architecture affords".
    magnitudes : tuple of float
        Noise magnitudes tried for the noise-tolerance experiments.
    map_lambdas, map_magnitudes : tuple of float
        Grid of the λ × noise stability map (constant bias).
    attitude_limit : float
        Tilt limit (rad): a stable run keeps |θ| and |ψ| below it.  Default π/2: at a tilt of π/2 the thrust
        is horizontal (it cannot hold the vehicle up) and ψ = ±π/2 is the singular set of the design's input
        map (cos ψ = 0); beyond it the vehicle is upside down.
    thrust_limit : float
        Largest thrust per unit mass w1 (m/s²) a stable run may ask for.  Default 2g = 19.62: a thrust-to-weight
        ratio of 2, the usual minimum for a multirotor that must manoeuvre (hover takes w1 = g).  A thrust
        at or below zero is excluded by the model itself: w1 = 0 is the singular set of the input map, where
        a run stops with status ``singular``.
    error_fraction : float
        A stable run keeps ‖y − η‖ below this fraction of the length of the flight ‖z(tf) − z(t0)‖ (default
        0.25: for the paper's 8.12 m flight, 2.03 m; the nominal runs start 0.87 m off the plan).
    noise_rate : float
        Sample-and-hold rate of the sampled noise (Hz).
    seed : int
        Seed of the sampled noise where one seed is used.
    seeds : tuple of int
        Seeds of the sampled noise in the noise-tolerance experiment (stable = stable for all).
    yaw_reference : float
        Yaw set point of the maneuver beyond the paper (rad).
    """

    lambdas: tuple[float, ...] = (1, 2, 3, 4, 5, 6, 8, 10, 15, 20, 30, 40)
    magnitudes: tuple[float, ...] = tuple(np.round(np.arange(0.0, 1.51, 0.05), 2))
    map_lambdas: tuple[float, ...] = (1, 2, 3, 5, 10, 20)
    map_magnitudes: tuple[float, ...] = (0.0, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.7, 1.0)
    attitude_limit: float = math.pi / 2
    thrust_limit: float = 2 * 9.81
    error_fraction: float = 0.25
    noise_rate: float = 100.0
    seed: int = 0
    seeds: tuple[int, ...] = (0, 1, 2)
    yaw_reference: float = 0.8

    def __post_init__(self):
        for name in ("attitude_limit", "thrust_limit", "error_fraction", "noise_rate"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0 < v < math.inf):
                raise ValueError(f"StudySettings.{name} must be a positive number, got {v!r}")
        for name in ("lambdas", "magnitudes", "map_lambdas", "map_magnitudes", "seeds"):
            if len(getattr(self, name)) == 0:
                raise ValueError(f"StudySettings.{name} must not be empty")

    @classmethod
    def quick(cls) -> StudySettings:
        """Smaller grids (for ``--quick``): the same definitions."""
        return cls(
            lambdas=(1, 3, 4, 5, 10, 20),
            magnitudes=(0.0, 0.1, 0.2, 0.4, 0.7, 1.0),
            map_lambdas=(1, 3, 10, 20),
            map_magnitudes=(0.0, 0.1, 0.4, 0.7),
            seeds=(0,),
        )

    def error_limit(self, flight: float) -> float:
        """The error limit (m) for a flight of length ``flight`` (m)."""
        return self.error_fraction * flight

    def definition(self, flight: float) -> str:
        """The definition of a stable run, as the report prints it."""
        return (
            f"A run is **stable** (and a λ is **afforded**) when it reaches t = 20 s with status `ok` "
            f"(no divergence: |x| < 1e6 and finite; no singularity of the input map: w1 > 0, cos ψ ≠ 0), keeps "
            f"|θ| and |ψ| below {self.attitude_limit:.4g} rad (tilt limit), asks for a thrust w1 of at most "
            f"{self.thrust_limit:.4g} m/s² (thrust-to-weight ratio {self.thrust_limit / 9.81:.3g}), and keeps "
            f"‖y − η‖ below {self.error_fraction:g} of the flight's length ({self.error_limit(flight):.3g} m of "
            f"{flight:.3g} m)."
        )


@dataclass
class _Study:
    """What every section needs: the output folder, the scenarios, the settings, the shared design cache."""

    out: Path
    two: Any
    three: Any
    st: StudySettings
    flight: float
    cache: dict = field(default_factory=dict)
    executor: str = "batch"
    scheduler: Any = None


class _Progress:
    def __init__(self, stream, total: int):
        self.stream, self.total, self.k, self.t0 = stream, total, 0, time.perf_counter()

    def step(self, msg: str) -> None:
        self.k += 1
        if self.stream is not None:
            el = time.perf_counter() - self.t0
            print(f"[{self.k}/{self.total}] {msg}  ({el:.1f} s)", file=self.stream, flush=True)


def _verdict(status: str, tilt: float, thrust: float, err: float, st: StudySettings, flight: float):
    """Whether a run is stable (see :meth:`StudySettings.definition`), and why not: its status, ``attitude``,
    ``thrust`` or ``error`` (the first limit it breaks), else ``ok``."""
    if status != "ok":
        return False, status
    if not tilt <= st.attitude_limit:
        return False, "attitude"
    if not thrust <= st.thrust_limit:
        return False, "thrust"
    if not err <= st.error_limit(flight):
        return False, "error"
    return True, "ok"


def _limits_met(o: Mapping[str, Any], st: StudySettings, flight: float) -> dict:
    """Each limit on its own, for a run's record (status ok assumed separately)."""
    return {
        "attitude": bool(o["max_tilt"] <= st.attitude_limit),
        "thrust": bool(o["max_thrust"] <= st.thrust_limit),
        "error": bool(o["max_output_error"] <= st.error_limit(flight)),
    }


def _outcome(res, st: StudySettings, flight: float) -> dict:
    tilt = float(max(np.max(np.abs(res.state("theta"))), np.max(np.abs(res.state("psi"))))) if res.t.size else math.nan
    err = res.max_output_error
    thrust = float(np.nanmax(np.abs(res.w[:, 0]))) if res.w.size else math.nan
    stable, why = _verdict(res.status.value, tilt, thrust, err, st, flight)
    out = {
        "status": res.status.value,
        "t_stop": res.t_stop,
        "stable": stable,
        "why": why,
        "max_output_error": err,
        "final_output_error": res.final_output_error,
        "bound": res.bound,
        "bound_initial": res.bound_initial,
        "bound_gamma": res.bound_gamma,
        "bound_held": res.bound_held,
        "max_tilt": tilt,
        "max_thrust": thrust,
        "min_thrust": float(np.nanmin(res.w[:, 0])) if res.w.size else math.nan,
        "max_abs_yaw": float(np.max(np.abs(res.state("phi")))) if res.t.size else math.nan,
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


def _noise_text(kind: str, st: StudySettings) -> str:
    if kind == "constant":
        return (
            "constant bias +a added to every one of the 12 measured plant states "
            "(not the compensator states w1, w1_dot)"
        )
    return (
        f"uniform noise in [−a, a], independent per state, sampled and held at {st.noise_rate:g} Hz, "
        "on the 12 measured plant states"
    )


def _save(fig, s: _Study, stem: str) -> str:
    """Write a figure as PNG (200 dpi), PDF and SVG; returns the PNG's name (for the report)."""
    return save_figure(fig, s.out, stem, dpi=200, formats=_FORMATS)[0]


# --------------------------------------------------------------------------- the study
def reproduce(
    out_dir: str | Path = "results",
    *,
    quick: bool = False,
    settings: StudySettings | None = None,
    stream=sys.stderr,
    executor: str = "batch",
    scheduler=None,
    command: str | None = None,
) -> dict:
    """Run the quadrotor study and write figures, ``report.md``/``.html`` and ``summary.json``.

    Parameters
    ----------
    out_dir : path
        Output folder (created).
    quick : bool
        Smaller grids (runs in well under a minute once kernels are compiled).
    settings : StudySettings, optional
        Override the grids and the limits that define a stable run.
    stream : file or None
        Progress lines (``None``: silent).
    executor, scheduler
        Where the experiments' sweeps run (see :func:`hierflat.sweeps.sweep`): ``"batch"`` (default, this
        process, all cores), ``"process"``, or ``"dask"`` with a scheduler address (``tcp://host:8786``).
    command : str, optional
        The command line recorded in the provenance (default: this call).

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
    prog = _Progress(stream, 11)
    scen = load_scenarios("paper_quadrotor")
    two, three = scen["two_level"], scen["three_level"]
    plan = two.plan
    flight = float(np.linalg.norm(np.subtract(plan["zf"], plan["z0"], dtype=float)))
    s = _Study(out=out, two=two, three=three, st=st, flight=flight, executor=executor, scheduler=scheduler)
    summary: dict = {"settings": asdict(st), "quick": bool(quick), "flight_length": flight}
    doc = Document("hierflat: the quadrotor study of Section IV, reproduced")

    prog.step("inputs, and linearizing the small-yaw and full models")
    _inputs_section(doc, summary, s)
    _linearization_section(doc, summary, quick)

    prog.step("simulation functions: the paper's designs, eq. (6) and synthesized designs")
    _simfunction_section(doc, summary, s)

    prog.step("Figs. 4 and 5: the paper's design and hierflat's eq. (6) design")
    _figures_section(doc, summary, s)

    prog.step("claim: the largest λ each architecture affords")
    _lambda_section(doc, summary, s)

    prog.step("claim: the largest measurement noise each architecture stays stable under")
    _noise_section(doc, summary, s)

    prog.step("λ × noise stability map")
    _map_section(doc, summary, s)

    prog.step("claims: the same λ gives the same bound; three-level is more robust")
    _same_lambda_section(doc, summary, s)
    _robustness_section(doc, summary, s)

    prog.step("beyond the paper: a yaw maneuver on the exact model")
    _yaw_section(doc, summary, s)

    prog.step("beyond the paper: a planned trajectory within thrust and tilt limits")
    _planning_section(doc, summary, s)

    prog.step("errata")
    _errata_section(doc, summary, s)

    prog.step(f"writing the report to {out}/")
    seconds = time.perf_counter() - t_start
    summary["seconds"] = seconds
    cmd = command or ("hierflat reproduce quadrotor" + (" --quick" if quick else ""))
    summary["provenance"] = provenance(
        cmd,
        quick=bool(quick),
        seconds=round(seconds, 1),
        solver={k: two.solver[k] for k in ("method", "rtol", "atol")},
        sweep_executor=executor,
    )
    head = Document(doc.title)
    _paper_vs_hierflat_section(head, summary)
    doc.blocks = head.blocks + doc.blocks
    _provenance_section(doc, summary)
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
    if isinstance(obj, complex):
        return [obj.real, obj.imag]
    return obj


# --------------------------------------------------------------------------- sections
def _inputs_section(doc: Document, summary: dict, s: _Study) -> None:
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
        f"{fmt(two.solver['atol'])} (hierflat's compiled Dormand–Prince 5(4))."
    )


def _matrix_lines(M) -> str:
    return "\n".join("[" + ", ".join(sp.sstr(e) for e in M.row(i)) + "]" for i in range(M.shape[0]))


def _linearization_section(doc: Document, summary: dict, quick: bool) -> None:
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
        "paper_matrix": _PAPER_MATRIX_TEXT,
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
    for name, ours, paper in zip(names, [*xi0[:12], *xif[:12]], [*quadrotor.PAPER_XI0, *quadrotor.PAPER_XIF]):
        rows.append([name, fmt(paper), f"{ours:.4f}", f"{ours - paper:+.4f}"])
    for lab, ours, paper in (
        ("z(t0)", z0, [1, 2, 3]),
        ("z(tf)", zf, [5, 7, 8]),
        ("v (straight line, 20 s)", v, [0.2, 0.25, 0.25]),
    ):
        rows.append(
            [lab, fmt(paper), fmt([round(float(a), 4) for a in ours]), fmt(float(np.max(np.abs(ours - paper))))]
        )
    doc.p(
        "ξ = T(x) at the paper's x(t0) and x(tf), computed from the model, against the printed values (largest "
        f"differences {part['max_abs_diff_xi_t0']:.4f} and {part['max_abs_diff_xi_tf']:.4f}; the paper rounds to "
        "the digits it prints, with one exception, see the errata):"
    )
    doc.table(["quantity", "paper", "hierflat", "difference"], rows)


def _chain_gain(sf) -> np.ndarray:
    return np.asarray(sf.K[0, :4], dtype=float)


def _sigma1_start(b) -> tuple[np.ndarray, str]:
    """Where Σ1 starts in a run of ``b``: T(x_e(t0)) (two-level: Σ1 is the linearized plant) or ξ_d(t0) (three-level:
    Σ1 is the flat reference), and its name in the report."""
    n = b.simulation_function.system.n
    if b.scenario.architecture == "three-level":
        return np.asarray(b.controller.initial_state(np.asarray(b.x0, dtype=float)), dtype=float)[
            :n
        ], "ξ_d(t0) = T(x(t0))"
    return np.asarray(b.linearization.T(np.asarray(b.x0, dtype=float)), dtype=float)[:n], "T(x_e(t0))"


def _design_record(b, label: str, v_inf: float, v: np.ndarray) -> dict:
    sf = b.simulation_function
    z0 = np.asarray(b.plan.z(b.t_span[0]), dtype=float)
    xi0, start = _sigma1_start(b)
    return {
        "design": label,
        "architecture": b.scenario.architecture,
        "decay": sf.decay,
        "K_b": _chain_gain(sf),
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


def _designs(s: _Study) -> dict:
    """The scenarios of the designs the study flies: the paper's (printed K_b, R) and eq. (6) / zero-lag R."""
    return {
        "paper/3": s.two,
        "eq6/3": s.two.with_changes(R="min_gamma"),
        "zero_lag/3": s.two.with_changes(R="zero_lag"),
        "paper/10": s.three,
        "eq6/10": s.three.with_changes(R="min_gamma"),
        "zero_lag/10": s.three.with_changes(R="zero_lag"),
    }


_DESIGN_NAMES = {
    "paper": "the paper's (printed K_b and R)",
    "eq6": "eq. (6): the paper's K_b, R = (BᵀMB)⁻¹BᵀMPG for the M minimising γ",
    "zero_lag": "zero lag: the paper's K_b, R = −k₂ (no steady lag)",
}


def _simfunction_section(doc: Document, summary: dict, s: _Study) -> None:
    b2 = s.two.build(s.cache)
    v = np.asarray(b2.plan.v(b2.t_span[0]), dtype=float)
    v_inf = float(np.linalg.norm(v))
    data, rows = {}, []
    for key, sc in _designs(s).items():
        kind, lam = key.split("/")
        rec = _design_record(sc.build(s.cache), kind, v_inf, v)
        if kind == "paper":
            lo, hi = min_gamma_R_range(rec["K_b"], rec["decay"])
            rec.update({"R_paper": _PAPER_R[float(lam)], "R_range_eq6": [lo, hi]})
        data[key] = rec
        rows.append(
            [
                _DESIGN_NAMES[kind].split(":")[0],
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
            synth[f"{arch}/{lam:g}"] = rec = _design_record(b, "synthesized", v_inf, v)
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
        "the only bound this report calls (7); its decaying form e^(−λt)V(z0, ξ0) + (1 − e^(−λt))γ(‖v‖∞), which "
        "the figures draw, follows from the same certificate. "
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
        f"{fmt(_PAPER_R[3.0], 6)} and {fmt(_PAPER_R[10.0], 6)} lie "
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


def _ramp_lag_formula(K_b: np.ndarray, R: float, v: np.ndarray) -> float:
    """The steady lag behind a straight line for a 4-chain, by hand: with e = ξ − Πᵀz at rest (ė = 0) the chain
    has e₁ = v, e₂ = e₃ = 0 and u = Rv + k₁e₀ + k₂v = 0, so ‖e₀‖ = |R + k₂|/|k₁| ‖v‖ (K_b = [k₁ … k₄])."""
    return abs(R + K_b[1]) / abs(K_b[0]) * float(np.linalg.norm(v))


def _fly(b, s: _Study, stem: str, title: str, v_inf: float) -> tuple[dict, Any, list[str]]:
    """One run of a built scenario: its record, the result, and its two figures (flight; error against (7))."""
    res = b.run()
    o = _outcome(res, s.st, s.flight)
    sf = b.simulation_function
    z = np.asarray(b.plan.z(res.t), dtype=float)
    xi = res.xi if res.xi_d is None else res.xi_d
    n = sf.system.n
    xi0, start = _sigma1_start(b)
    envelope = sf.bound_over_time(res.t, z[0], xi0, v_inf, t0=float(res.t[0]))
    V = sf.value(z, xi[:, :n])
    o.update(
        {
            "R": float(sf.R[0, 0]),
            "R_rule": sf.R_rule,
            "K_b": _chain_gain(sf),
            "decay": sf.decay,
            "sigma1_start": start,
            "V0": float(V[0]),
            "envelope_final": float(envelope[-1]),
            "error_below_envelope": bool(
                np.all((res.output_error if res.xi_d is None else res.reference_error) <= envelope * (1 + 1e-9) + 1e-12)
            ),
        }
    )
    files = [_save(flight_figure(res, title=title), s, stem)]
    files.append(
        _save(
            error_bound_figure(res, bound=res.bound, envelope=envelope, V=V, title=title + ": error against (7)"),
            s,
            stem + "_error",
        )
    )
    return o, res, files


def _figures_section(doc: Document, summary: dict, s: _Study) -> None:
    designs = _designs(s)
    b2 = designs["paper/3"].build(s.cache)
    v = np.asarray(b2.plan.v(b2.t_span[0]), dtype=float)
    v_inf = float(np.linalg.norm(v))
    runs = {
        "fig4_two_level": (designs["paper/3"], "Fig. 4 — two-level, the paper's design (λ = 3, R = 119.868)"),
        "fig4_two_level_eq6": (designs["eq6/3"], "Fig. 4 — two-level, eq. (6) design (λ = 3, R = {R})"),
        "fig5_three_level": (designs["paper/10"], "Fig. 5 — three-level, the paper's design (λ = 10, R = 2880)"),
        "fig5_three_level_eq6": (designs["eq6/10"], "Fig. 5 — three-level, eq. (6) design (λ = 10, R = {R})"),
    }
    images, results = {}, {}
    for key, (sc, title) in runs.items():
        b = sc.build(s.cache)
        title = title.format(R=fmt(float(b.simulation_function.R[0, 0]), 5))
        o, res, files = _fly(b, s, key, title, v_inf)
        o["ramp_lag_formula"] = _ramp_lag_formula(o["K_b"], o["R"], v)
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
    xi_d0, _ = _sigma1_start(b3)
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
    summary["headline"] = _headline_rows(summary)
    o4, o4h, o5, o5h = (summary[k] for k in runs)
    tr = summary["fig5_transient"]
    slow = min(law.intended_roots, key=lambda r: -r.real)
    doc.h(1, "3. Figs. 4 and 5: the two hierarchies on the full model")
    doc.p(
        "Every run starts from the paper's x_e(t0) on the full model (13), with the small-yaw design model, the "
        "paper's K_b, the straight-line plan z(t) from (1, 2, 3) to (5, 7, 8) m over 20 s and the yaw PD loop "
        "[k_φ2 k_φ1] = [2 1] to φ_d = 0 (yaw stays 0, so the small-yaw design is exact in these runs). **Figs. 4 "
        "and 5 are flown with the paper's design** (its printed R); hierflat's eq. (6) design, the same K_b with "
        "R from eq. (6), is flown beside it. The three-level reference starts at ξ_d(t0) = T(x(t0)) (the paper's "
        "nominal start). For the two-level runs, (7) bounds ‖y − η‖; for the three-level runs it bounds "
        "‖y_d − η‖ only, and ‖y − η‖ and the tracking error ‖y − y_d‖ have no bound."
    )
    doc.table(
        ["run", "R", "status", "bound (7)", "bound covers", "held", "max ‖y−η‖", "final ‖y−η‖", "max ‖y_d−η‖",
         "max ‖y−y_d‖"],
        summary["headline"],
    )  # fmt: skip
    for files, title in images.values():
        doc.img(files[0], f"{title}: positions (actual, plan η dashed, reference y_d dotted), attitude and inputs")
        doc.img(files[1], f"{title}: output error, V(z(t), ξ(t)), the decaying bound and the bound (7)")
    doc.p(
        "**The final errors are ramp lags set by R.** Behind a straight line the error settles to "
        "|R + k₂|/|k₁|·‖v‖ per the chain's steady state (e₁ = v, e₂ = e₃ = 0, u = 0). With the paper's R this "
        f"predicts {o4['ramp_lag_formula']:.4g} m at λ = 3 (the run ends at {o4['final_output_error']:.4g}) and "
        f"{o5['ramp_lag_formula']:.4g} m at λ = 10 (the run: {o5['final_output_error']:.4g}); with eq. (6)'s R, "
        f"{o4h['ramp_lag_formula']:.4g} and {o5h['ramp_lag_formula']:.4g} (the runs: {o4h['final_output_error']:.4g} "
        f"and {o5h['final_output_error']:.4g}). Eq. (6) minimises the worst-case γ, not this lag; R = −k₂ "
        "(zero_lag) removes it."
    )
    doc.p(
        f"**The 1.5 m transient of the three-level runs.** The reference starts at ξ_d(t0) = T(x(t0)), whose "
        f"thrust w1 = 1 gives z̈_d(t0) = {tr['z_ddot_reference_start']:.3g} m/s², while the quadrotor starts at "
        f"x_e(t0) with w1 = 10 (z̈ = {tr['z_ddot_plant_start']:.3g}) and 0.5 m off in each position. The "
        "tracking loop (12) has to absorb this initial error e(t0) = T(x_e(t0)) − ξ_d(t0) through its own poles, "
        f"the roots of s⁴ + 12s³ + 50s² + 70s + 40, the slowest at {slow.real:.3g} ± {abs(slow.imag):.3g}j: the "
        "error dynamics e⁽⁴⁾ + 12e⁽³⁾ + 50ë + 70ė + 40e = 0 (exact at zero yaw) predict a peak ‖y − y_d‖ of "
        f"{tr['predicted_max_tracking_error']:.4g} m at t = {tr['predicted_at']:.3g} s; the simulated run peaks at "
        f"{tr['simulated_max_tracking_error']:.4g} m. λ does not enter this transient: it shapes the reference only."
    )


def _headline_rows(summary: dict) -> list:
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


# --------------------------------------------------------------------------- the experiments' sweeps
#: The folder of the results that holds the sweep files of the experiments.
SWEEP_FOLDER = "sweeps"


def _params_id(params: Mapping[str, Any]) -> str:
    """A run's parameters as a key (the plain values a sweep's grid holds: floats, words, noise mappings)."""
    return json.dumps(params, sort_keys=True)


def _swept(base, grid: Mapping[str, list], s: _Study, name: str):
    """Run one experiment: :func:`hierflat.sweeps.sweep` of ``base`` over ``grid``, written to
    ``<out>/sweeps/<name>.csv`` (on the study's executor: this process by default, or a Dask cluster).

    Returns the file (relative to the output folder) and the record of each run (see :func:`_row_outcome`) by
    :func:`_params_id` of its parameters.  The file is written anew (never resumed from an earlier run of the
    study); a run that raised (status ``error``) stops the study, naming it.
    """
    from ..sweeps import expand_grid, sweep
    from ..sweeps.store import read_rows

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
        table[_params_id(params)] = _row_outcome(row, s.st, s.flight)
    return f"{SWEEP_FOLDER}/{name}.csv", table


def _row_outcome(row: Mapping[str, str], st: StudySettings, flight: float) -> dict:
    """The record of a run from its row in a sweep file (the cells as written: exact decimal text)."""

    def num(col: str) -> float:
        cell = row.get(col, "")
        return float(cell) if cell != "" else math.nan

    tilt = max(num("peak_abs_theta"), num("peak_abs_psi"))
    err = num("max_error")
    thrust = num("peak_w1")
    stable, why = _verdict(row["status"], tilt, thrust, err, st, flight)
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


def _at_least(best: float | None, values: Sequence[float]) -> str:
    """A largest value as the report prints it: ``≥ top`` when it is the top of the grid (nothing failed)."""
    if best is None:
        return "none"
    return f"≥ {best:g} (grid top)" if best == max(values) else f"{best:g}"


#: The marks of the runs that break a limit, in the figures of the experiments (the same marker in every panel).
_LIMIT_MARKS = {"attitude": "tilt limit", "thrust": "thrust limit", "error": "error limit"}
_MARKS = tuple(_LIMIT_MARKS.values())


def _outcome_of(st: StudySettings, flight: float):
    """``outcome=`` of :func:`~hierflat.sweeps.plot_sweep`: ``ok`` for a stable run, else the limit it breaks."""
    marks = _LIMIT_MARKS

    def outcome(row) -> str:
        stable, why = _verdict(
            row["status"], max(row["peak_abs_theta"], row["peak_abs_psi"]), row["peak_w1"], row["max_error"], st,
            flight,
        )  # fmt: skip
        return "ok" if stable else marks.get(why, why)

    return outcome


def _sweep_figure(s: _Study, panels: Sequence[tuple[str, str]], stem: str, suptitle: str, *, x: str, y: str,
                  labels: Mapping[str, str], ncols: int = 2):  # fmt: skip
    """Maps of sweep files drawn by :func:`~hierflat.sweeps.plot_sweep` (one panel per file, a common colour
    scale), saved as PNG/PDF/SVG; returns the PNG's name."""
    import matplotlib.pyplot as plt

    from ..sweeps import load_sweep, plot_sweep

    outcome = _outcome_of(s.st, s.flight)
    vals = []
    for file, _ in panels:  # the colour scale of the runs that count (stable), the same in every panel
        df = load_sweep(s.out / file)
        counts = df.apply(lambda row: outcome(row) == "ok", axis=1).to_numpy(dtype=bool)
        col = df["max_error"].to_numpy(dtype=float)
        vals.append(col[counts & np.isfinite(col) & (col > 0)])
    finite = np.concatenate(vals) if vals else np.zeros(0)
    scale = {"vmin": float(finite.min()), "vmax": float(finite.max())} if finite.size else {}
    nrows = int(math.ceil(len(panels) / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(5.6 * ncols, 3.2 * nrows), squeeze=False)
    for ax, (file, title) in zip(axes.ravel(), panels):
        plot_sweep(s.out / file, x=x, y=y, color="max_error", ax=ax, annotate=True, outcome=outcome,
                   labels={**labels, "max_error": "max ‖y − η‖ (m)"}, title=title, marks=_MARKS, **scale)  # fmt: skip
    for ax in axes.ravel()[len(panels) :]:
        ax.set_visible(False)
    fig.suptitle(suptitle)
    fig.tight_layout()
    return _save(fig, s, stem)


def _lambda_section(doc: Document, summary: dict, s: _Study) -> None:
    st = s.st
    yaw0 = 0.3
    conditions = (("nominal (zero yaw)", 0.0), (f"initial yaw {yaw0} rad", yaw0))  # x0_offset.phi (yaw)
    lambdas = [float(lam) for lam in st.lambdas]
    data, rows, files = {}, [], []
    for label, base in (("two-level", s.two), ("three-level", s.three)):
        grid = {"decay": lambdas, "x0_offset.phi": [phi0 for _, phi0 in conditions]}
        file, table = _swept(base.with_changes(K="synthesize", R="min_gamma"), grid, s, f"lambda_{label}")
        files.append(file)
        for cond, phi0 in conditions:
            outs = [table[_params_id({"decay": lam, "x0_offset.phi": phi0})] for lam in lambdas]
            met = [_limits_met(o, st, s.flight) for o in outs]
            ok_status = [o["status"] == "ok" for o in outs]
            per_limit = {
                lim: _largest(st.lambdas, [a and m[lim] for a, m in zip(ok_status, met)])
                for lim in ("attitude", "thrust", "error")
            }
            best = _largest(st.lambdas, [o["stable"] for o in outs])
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
                    _at_least(best, st.lambdas),
                    _at_least(per_limit["attitude"], st.lambdas),
                    _at_least(per_limit["thrust"], st.lambdas),
                    _at_least(per_limit["error"], st.lambdas),
                    fails,
                ]
            )
    fig = _sweep_figure(
        s,
        [(files[0], "two-level"), (files[1], "three-level")],
        "lambda_sweep",
        "Largest λ afforded: max ‖y − η‖ (m) of each run; runs that break a limit are marked",
        x="decay",
        y="x0_offset.phi",
        labels={"decay": "λ", "x0_offset.phi": "initial yaw (rad)"},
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
        "the sweep files " + _files_text(files) + "."
    )
    doc.table(
        ["architecture", "condition", "largest λ afforded", "tilt limit only", "thrust limit only",
         "error limit only", "failures"],
        rows,
    )  # fmt: skip
    doc.img(fig, "Largest λ afforded: max ‖y − η‖ per run; marks for the runs that break a limit")
    d2, d3 = data["two-level/nominal (zero yaw)"], data["three-level/nominal (zero yaw)"]
    two_best, first = d2["largest_afforded"], d2["first_failure"]
    text = f"**Two-level**: the largest λ afforded is {_at_least(two_best, st.lambdas)}"
    if first is not None:
        o = d2["runs"][list(st.lambdas).index(first)]
        text += (
            f"; at λ = {first:g} the run breaks the {_LIMIT_MARKS.get(o['why'], o['why'])} "
            f"(tilt {o['max_tilt']:.3g} rad, thrust "
            f"{o['max_thrust']:.3g} m/s²)"
        )
    text += (
        " — "
        + ("the paper's claim holds" if first is not None and first <= 5 else "the paper's claim does not hold")
        + " with these limits. The cause is not the small-yaw simplification, which is exact at zero yaw: the "
        "interface gains grow like λ⁴ (K_b of a chain scales with λ^(r−j+1)), and correcting the initial error "
        "x_e(t0) − x(t0) that fast asks for large tilts and thrusts."
    )
    f3 = d3["first_failure"]
    text += f" **Three-level**: the largest λ afforded is {_at_least(d3['largest_afforded'], st.lambdas)}"
    if f3 is not None:
        o = d3["runs"][list(st.lambdas).index(f3)]
        text += (
            f"; at λ = {f3:g} the run breaks the {_LIMIT_MARKS.get(o['why'], o['why'])} "
            f"(tilt {o['max_tilt']:.3g} rad, thrust "
            f"{o['max_thrust']:.3g} m/s²)"
        )
    text += (
        ". In this architecture λ shapes only the flat reference Σ1^d; the tracking loop (12) has gains "
        "[40 70 50 12] that do not depend on λ, and its error dynamics do not either (section 3). λ reaches the "
        "quadrotor through the feed-forward y_d⁽⁴⁾ = u_v of the tracking law: the reference, started at "
        "ξ_d(t0) = T(x(t0)) with z̈_d = −8.8 m/s², is pulled onto the plan by gains that grow like λ⁴, and the "
        "quadrotor is asked to follow it. The tilt stays small at every λ; the thrust it asks for grows with λ "
        + (
            "and breaks the thrust limit."
            if f3 is not None and d3["runs"][list(st.lambdas).index(f3)]["why"] == "thrust"
            else "(see the table)."
        )
    )
    doc.p(text)


#: The noise experiments: (name, noise kind, scenario changes, the paper's reading?).
_NOISE_MODELS = (
    ("constant bias", "constant", {}, True),
    ("constant bias, compensator too", "constant", {"noise_on_compensator": True}, True),
    ("sampled uniform noise", "uniform", {}, False),
)


def _noise_section(doc: Document, summary: dict, s: _Study) -> None:
    st = s.st
    mags = [float(a) for a in st.magnitudes]
    data, rows, panels = {}, [], []
    for label, base in (("two-level", s.two), ("three-level", s.three)):
        lam = _PAPER_CLAIMS[label]["noise_lambda"]
        claim = _PAPER_CLAIMS[label]["noise_claim"]
        sc0 = base.with_changes(decay=lam, K="synthesize", R="min_gamma")
        for name, kind, extra, papers in _NOISE_MODELS:
            grid: dict = {"noise_kind": [kind], "noise_magnitude": mags}
            seeds = list(st.seeds) if kind == "uniform" else []
            if seeds:
                grid.update({"noise_rate": [st.noise_rate], "seed": seeds})
            tag = {"constant": "constant", "uniform": "sampled"}[kind] + ("_compensator" if extra else "")
            file, table = _swept(sc0.with_changes(**extra), grid, s, f"noise_{label}_{tag}")
            panels.append((file, f"{label} (λ = {lam:g}): {name}"))
            outs, ok = [], []
            for a in mags:
                if seeds:
                    per = [
                        table[_params_id({"noise_kind": kind, "noise_magnitude": a, "noise_rate": st.noise_rate,
                                          "seed": sd})]
                        for sd in seeds
                    ]  # fmt: skip
                    outs.append({"seeds": seeds, "runs": per})
                    ok.append(all(o["stable"] for o in per))
                else:
                    o = table[_params_id({"noise_kind": kind, "noise_magnitude": a})]
                    outs.append(o)
                    ok.append(o["stable"])
            best = _largest(mags, ok)
            first = next((a for a, good in zip(mags, ok) if not good), None)
            why = None
            if first is not None:
                o = outs[mags.index(first)]
                why = next(r["why"] for r in o["runs"] if not r["stable"]) if seeds else o["why"]
                why = _LIMIT_MARKS.get(why, why)
            if papers:
                verdict = "holds" if best is not None and best >= claim else "does not hold"
                if first == 0.0:
                    verdict += f": the noise-free run already breaks the {why}"
            else:
                verdict = "— (not the paper's noise)"
            data[f"{label}/{name}"] = {
                "decay": lam,
                "noise_model": _noise_text(kind, st)
                + ("; the compensator states w1, w1_dot are biased too" if extra else ""),
                "paper_reading": papers,
                "seeds": seeds,
                "magnitudes": st.magnitudes,
                "stable": ok,
                "runs": outs,
                "largest_stable": best,
                "first_unstable": first,
                "first_unstable_why": why,
                "largest_is_grid_top": best == max(mags),
                "paper_claim": claim,
                "verdict": verdict,
                "sweep_file": file,
            }  # fmt: skip
            rows.append([label, fmt(lam), name, "yes" if papers else "no", _at_least(best, mags),
                         "—" if first is None else f"{first:g} ({why})", fmt(claim), verdict])  # fmt: skip
    fig = _sweep_figure(
        s,
        panels,
        "noise_sweep",
        "Noise tolerance: max ‖y − η‖ (m) per run; runs that break a limit are marked",
        x="noise_magnitude",
        y="seed",
        labels={"noise_magnitude": "noise magnitude a", "seed": "seed"},
        ncols=3,
    )
    summary["noise_tolerance"] = data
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
            f"**constant bias** (the paper's reading): {_noise_text('constant', st)};",
            "**constant bias, compensator too** (the paper's reading, if 'all states' includes the prolongation): "
            "the same bias also on w1 and w1_dot, which live in the controller;",
            f"**sampled uniform noise** (not the paper's reading): {_noise_text('uniform', st)}; stable only if "
            f"stable for every seed in {list(st.seeds)}.",
        ]
    )
    doc.p(
        st.definition(s.flight)
        + " Magnitudes tried: "
        + ", ".join(f"{v:g}" for v in st.magnitudes)
        + ". Each run is a row of the sweep files "
        + _files_text([f for f, _ in panels])
        + "."
    )
    doc.table(["architecture", "λ", "noise", "the paper's reading", "largest stable magnitude",
               "first unstable (why)", "paper", "verdict"], rows)  # fmt: skip
    doc.img(fig, "Noise tolerance: max ‖y − η‖ per run and magnitude; marks for the runs that break a limit")
    doc.p(
        "The paper gives neither gains for λ = 1 and λ = 20 nor its stability criterion, so a verdict here is only "
        "as good as the stated design and limits; `summary.json` holds every run."
    )


def _map_section(doc: Document, summary: dict, s: _Study) -> None:
    st = s.st
    lambdas = [float(lam) for lam in st.map_lambdas]
    magnitudes = [float(a) for a in st.map_magnitudes]
    data, files = {}, {}
    for label, base in (("two-level", s.two), ("three-level", s.three)):
        grid = {"decay": lambdas, "noise_kind": ["constant"], "noise_magnitude": magnitudes}
        file, table = _swept(base.with_changes(K="synthesize", R="min_gamma"), grid, s, f"map_{label}")
        files[label] = file
        values = np.full((len(lambdas), len(magnitudes)), np.nan)
        whys = [["" for _ in magnitudes] for _ in lambdas]
        stable = [[False for _ in magnitudes] for _ in lambdas]
        for i, lam in enumerate(lambdas):
            for j, a in enumerate(magnitudes):
                o = table[_params_id({"decay": lam, "noise_kind": "constant", "noise_magnitude": a})]
                values[i, j] = o["max_output_error"] if o["stable"] else np.nan
                whys[i][j] = o["why"]
                stable[i][j] = o["stable"]
        data[label] = {
            "lambdas": st.map_lambdas,
            "magnitudes": st.map_magnitudes,
            "max_output_error": values,
            "why": whys,
            "stable": stable,
            "largest_stable_bias": [_largest(magnitudes, row) for row in stable],
            "sweep_file": file,
        }
    fig = _sweep_figure(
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
        f"Constant bias ({_noise_text('constant', s.st)}), synthesized designs, the paper's scenario. "
        + st.definition(s.flight)
        + " Each run is a row of the sweep files "
        + _files_text(list(files.values()))
        + " (`hierflat plot FILE --x noise_magnitude --y decay` draws one)."
    )
    doc.img(fig, "Stability map over λ and constant-bias magnitude; numbers are max ‖y − η‖ (m)")


def _same_lambda_section(doc: Document, summary: dict, s: _Study) -> None:
    """The claim "if λ is chosen to be the same, we would obtain the same bound … as well as similar performance"."""
    designs = _designs(s)
    data, rows = {}, []
    for lam, key in ((3.0, "paper/3"), (10.0, "paper/10")):
        d = designs[key]
        pair = {}
        for arch, sc in (
            ("two-level", s.two.with_changes(decay=d.decay, K=d.K, R=d.R)),
            ("three-level", s.three.with_changes(decay=d.decay, K=d.K, R=d.R)),
        ):
            res = sc.build(s.cache).run()
            pair[arch] = _outcome(res, s.st, s.flight)
        o2, o3 = pair["two-level"], pair["three-level"]
        same_bound = bool(math.isclose(o2["bound"], o3["bound"], rel_tol=0.01))
        both_ok = o2["status"] == o3["status"] == "ok"
        final_similar = bool(both_ok and math.isclose(o2["final_output_error"], o3["final_output_error"], rel_tol=0.2))
        max_similar = bool(both_ok and math.isclose(o2["max_output_error"], o3["max_output_error"], rel_tol=0.2))
        similar = final_similar and max_similar
        data[f"{lam:g}"] = {"two-level": o2, "three-level": o3, "same_bound": same_bound,
                            "similar_performance": similar, "final_similar": final_similar, "max_similar": max_similar,
                            "gamma_two_level": o2["bound_gamma"], "gamma_three_level": o3["bound_gamma"]}  # fmt: skip
        for arch, o in pair.items():
            rows.append([fmt(lam), arch, o["status"], fmt(o["bound_initial"]), fmt(o["bound_gamma"]),
                         fmt(o["bound"]), fmt(o["max_output_error"]), fmt(o["final_output_error"])])  # fmt: skip
    summary["same_lambda"] = data
    doc.h(1, "7. Claim: the same λ gives the same bound and similar performance")
    doc.p(
        'The paper: "If λ is chosen to be the same, we would obtain the same bound on the distance between the '
        "outputs … as well as similar system performance.\" Each architecture is flown with the paper's design of "
        "λ = 3 and of λ = 10 (its printed K_b and R). The **same bound** means bounds (7) within 1 %; **similar "
        "performance** means status ok for both and max and final ‖y − η‖ within 20 %."
    )
    doc.table(["λ", "architecture", "status", "V(z0, ξ0)", "γ(‖v‖∞)", "bound (7)", "max ‖y−η‖", "final ‖y−η‖"], rows)
    parts = []
    for lam, d in data.items():
        parts.append(
            f"λ = {lam}: same bound {'yes' if d['same_bound'] else 'no'}, similar performance "
            f"{'yes' if d['similar_performance'] else 'no'}"
        )
    doc.p(
        "; ".join(parts)
        + ". The design (M, K, R, λ), hence γ, is the same for both architectures; the bounds differ only through "
        "V(z0, ξ0), because Σ1 starts elsewhere: at T(x_e(t0)) in the two-level hierarchy (0.87 m off the plan, "
        "with thrust 10) and at the paper's nominal ξ_d(t0) = T(x(t0)) in the three-level one. Started from the "
        "same ξ0 the bounds would be equal by construction. The errors differ for the same reason, and because "
        "the three-level ‖y − η‖ adds the tracking loop's transient."
    )


def _robustness_section(doc: Document, summary: dict, s: _Study) -> None:
    """The claim that the three-level design is more robust, evaluated on the stability map (same λ, same bias)."""
    m = summary["stability_map"]
    lambdas = list(m["two-level"]["lambdas"])
    rows, per = [], []
    for i, lam in enumerate(lambdas):
        b2, b3 = m["two-level"]["largest_stable_bias"][i], m["three-level"]["largest_stable_bias"][i]
        n2 = sum(m["two-level"]["stable"][i])
        n3 = sum(m["three-level"]["stable"][i])
        more = n3 > n2
        per.append({"decay": lam, "two_level": b2, "three_level": b3, "stable_two_level": n2,
                    "stable_three_level": n3, "three_level_more_robust": more})  # fmt: skip
        rows.append([fmt(lam), _at_least(b2, m["two-level"]["magnitudes"]),
                     _at_least(b3, m["three-level"]["magnitudes"]),
                     f"{n2}/{len(m['two-level']['magnitudes'])}", f"{n3}/{len(m['three-level']['magnitudes'])}",
                     "yes" if more else "no"])  # fmt: skip
    holds = all(p["stable_three_level"] >= p["stable_two_level"] for p in per)
    summary["robustness"] = {"per_lambda": per, "three_level_never_less_robust": holds,
                             "three_level_more_robust_somewhere": any(p["three_level_more_robust"]
                                                                      for p in per)}  # fmt: skip
    doc.h(1, "8. Claim: the three-level design is more robust")
    doc.p(
        "The paper motivates the three-level design by robustness to the simplification of the model and reports "
        "that it affords larger λ. **More robust** here means: stable under more of the constant biases tried at the "
        "same λ (the stability map of section 6, same designs, same limits)."
    )
    doc.table(["λ", "largest stable bias, two-level", "largest stable bias, three-level", "stable runs, two-level",
               "stable runs, three-level", "three-level more robust"], rows)  # fmt: skip
    doc.p(
        (
            "The three-level design is stable under at least as many biases at every λ tried"
            if holds
            else "The three-level design is not stable under at least as many biases at every λ tried"
        )
        + " (in this architecture the biased measurements enter the tracking loop, whose gains do not depend on λ)."
        + " Against the small-yaw simplification itself, see the yaw maneuver (section 9)."
    )


def _yaw_section(doc: Document, summary: dict, s: _Study) -> None:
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
        o = _outcome(res, s.st, s.flight)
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
    png = _save(fig, s, "yaw_maneuver")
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


def _planning_section(doc: Document, summary: dict, s: _Study) -> None:
    import matplotlib.pyplot as plt

    from ..planning import bounds_constraint, check_plan, constrained, straight_line, tilt_constraint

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
        runs[label] = _outcome(res, s.st, s.flight)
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
    png = _save(fig, s, "planning")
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


def _errata_section(doc: Document, summary: dict, s: _Study) -> None:
    lin_part = summary["linearization"]
    names = [*(f"ξ(t0) {n}" for n in lin_part["xi_names"]), *(f"ξ(tf) {n}" for n in lin_part["xi_names"])]
    digits = errata.printed_digits(
        names, errata.PAPER_XI0_TEXT + errata.PAPER_XIF_TEXT, [*lin_part["xi_t0"], *lin_part["xi_tf"]]
    )
    law = errata.tracking_law_index(s.three.tracking_gains)
    g = float(s.two.model_params["g"])
    thrusts = [
        errata.thrust_below_gravity("x(t0)", quadrotor.PAPER_X0, lin_part["z_ddot_t0"], g),
        errata.thrust_below_gravity("x(tf)", quadrotor.PAPER_XF, lin_part["z_ddot_tf"], g),
    ]
    full = lin_part["auto_prolongation_full_model"]
    check = lin_part["full_model_check"]
    data = {
        "input_map": {"printed": _PAPER_MATRIX_TEXT, "derived": lin_part["decoupling_matrix_xyz"]},
        "printed_digits": {
            "deciding": [names[i] for i in digits.deciding],
            "rounded_only": [names[i] for i in digits.rounded_only],
            "truncated_only": [names[i] for i in digits.truncated_only],
            "neither": [names[i] for i in digits.neither],
        },
        "tracking_law": {
            "intended_roots": law.intended_roots,
            "printed_roots": law.printed_roots,
            "intended_stable": law.intended_stable,
            "printed_stable": law.printed_stable,
        },
        "thrust_below_gravity": [
            {"state": t.label, "w1": t.thrust, "g": t.gravity, "z_ddot": t.vertical_acceleration, "falling": t.falling}
            for t in thrusts
        ],
        "full_model_flat": {"prolongation": full, **check},
    }
    summary["errata"] = data
    doc.h(1, "11. Errata: what the paper prints that the model does not give")
    doc.h(2, "The input map")
    doc.p("The paper prints the matrix whose inverse gives (ẇ1, w2, w3) from u as")
    doc.code(_PAPER_MATRIX_TEXT)
    doc.p("Derived from the small-yaw model by hierflat (rows x, y, z; columns w1_ddot, w2, w3):")
    doc.code("\n".join("[" + ", ".join(r) + "]" for r in lin_part["decoupling_matrix_xyz"]))
    doc.p(
        "The printed matrix omits the arm length L, calls the roll angle φ (it is ψ in model (13); φ is yaw), and "
        "its entries differ from the derivation (the x row has no cos ψ factor, the y row is that of −sin ψ, not "
        "−sin θ). The paper also calls the prolonged input w' = [ẇ1, w2, w3, w4] while its state holds w1 and ẇ1, "
        "so the new input is ẅ1. hierflat never uses the printed formula: T, a and b are derived symbolically."
    )
    doc.h(2, "ξ(t0) and ξ(tf) are rounded, and one entry is not")
    ro, to = data["printed_digits"]["rounded_only"], data["printed_digits"]["truncated_only"]
    doc.p(
        f"Of the 24 printed components, {len(digits.deciding)} tell rounding from truncation (the two give "
        "different digits). "
        + (f"{len(ro)} of them agree with rounding only ({', '.join(ro)})" if ro else "None agrees with rounding")
        + (f"; {len(to)} with truncation only ({', '.join(to)})" if to else "; none with truncation only")
        + (f"; {len(digits.neither)} with neither" if digits.neither else "")
        + ". So the paper rounds."
    )
    for i in digits.truncated_only:
        doc.p(
            f"The exception, {names[i]}: computed {digits.computed[i]:.4f}, which rounds to "
            f"{digits.at_printed_digits(i, 'round')}, printed {digits.printed[i]} — a typo (or the one truncated "
            "entry)."
        )
    doc.h(2, "The tracking law u_2^F uses the x error")
    doc.p(
        "The paper prints u_2^F = y_d⁽⁴⁾ − k_21 e_1⁽³⁾ − k_22 ë_2 − k_23 ė_2 − k_24 e_2, with e_1 (the x error) in "
        "the third-derivative term. On the exactly linearized plant (y⁽⁴⁾ = u) that makes the y error obey "
        "e_2⁽⁴⁾ + k_22 ë_2 + k_23 ė_2 + k_24 e_2 = −k_21 e_1⁽³⁾: a cascade whose poles are those of the x chain and "
        "the roots of s⁴ + 50s² + 70s + 40, which are "
        + ", ".join(f"{r.real:.3g}{r.imag:+.3g}j" for r in law.printed_roots)
        + (" — unstable." if not law.printed_stable else ".")
        + " With e_2⁽³⁾ (as in u_1^F and u_3^F) the polynomial is s⁴ + 12s³ + 50s² + 70s + 40 with roots "
        + ", ".join(f"{r.real:.3g}{r.imag:+.3g}j" for r in law.intended_roots)
        + (" (stable)" if law.intended_stable else "")
        + ": the index is a typo, and hierflat uses e_2⁽³⁾."
    )
    doc.h(2, "The desired states x(t0) and x(tf) are falling")
    doc.p(
        " ".join(
            f"{t.label} has thrust w1 = {t.thrust:g} m/s² < g = {t.gravity:g}, so ξ = T(x) gives "
            f"z̈ = w1 cos θ cos ψ − g = {t.vertical_acceleration:.4g} m/s²."
            for t in thrusts
        )
        + " Neither is a state a quadrotor flies through at rest: the three-level reference, started at "
        "ξ_d(t0) = T(x(t0)), begins by accelerating downwards (section 3), and a plan that honours ξ(tf) literally "
        "must dive (section 10)."
    )
    doc.h(2, "The full model (13) is itself flat")
    doc.p(
        'The paper introduces the three-level design because of "the simplification that were made in the '
        'dynamics". But the full model (13), with yaw, is dynamically feedback linearizable by the same prolongation: '
        f"`prolong='auto'` finds {full} on it and the linearization "
        + (
            "was proved symbolically"
            if check["symbolic"]
            else f"was checked at {check['points']} random states (largest relative residual "
            f"{check['max_residual']:.1e})"
        )
        + ". A two-level design on the exact model needs no simplification (section 9 flies it); the three-level "
        "architecture is then a choice, not a necessity, for this vehicle."
    )


def _lookup(summary: Mapping[str, Any], path: Sequence[Any]):
    v: Any = summary
    for k in path:
        v = v[k]
    return v


def _paper_vs_hierflat_section(doc: Document, summary: dict) -> None:
    """The first section: every number and claim of Section IV, what hierflat computes, and a verdict.

    Each row names the fields of ``summary.json`` its hierflat value comes from (``fields``).
    """
    rows: list[dict] = []

    def row(quantity, paper, fields, verdict, digits=4, difference="—"):
        values = [_lookup(summary, f) for f in fields]
        rows.append({"quantity": quantity, "paper": paper, "fields": [list(f) for f in fields], "digits": digits,
                     "hierflat": " vs ".join(fmt(v, digits) for v in values), "difference": difference,
                     "verdict": verdict})  # fmt: skip

    lin = summary["linearization"]
    d = summary["simulation_functions"]["designs"]
    la, nt = summary["lambda_affordability"], summary["noise_tolerance"]
    sl, rb = summary["same_lambda"], summary["robustness"]
    st = summary["settings"]
    row(
        "relative degrees",
        "[4, 4, 4, 2]",
        [("linearization", "relative_degrees")],
        "reproduced" if lin["relative_degrees"] == [4, 4, 4, 2] else "differs",
    )
    for key, lab in (("xi_t0", "ξ(t0)"), ("xi_tf", "ξ(tf)")):
        row(
            f"{lab} = T(x): largest |difference| from the printed values",
            "12 printed values",
            [("linearization", f"max_abs_diff_{key}")],
            "reproduced to the printed digits (rounded; one typo, see errata)"
            if key == "xi_t0"
            else "reproduced to the printed digits (rounded)",
        )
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
    row(
        "Fig. 4 (two-level, the paper's design): final ‖y − η‖ (m) and the ramp lag |R + k₂|/|k₁|·‖v‖",
        "figure only",
        [("fig4_two_level", "final_output_error"), ("fig4_two_level", "ramp_lag_formula")],
        "reproduced: the flight follows the plan, bound (7) " + ("held" if f4["bound_held"] else "did NOT hold"),
        difference=f"{f4['final_output_error'] - f4['ramp_lag_formula']:+.2g}",
    )
    row(
        "Fig. 5 (three-level, the paper's design): final ‖y − η‖ (m) and the ramp lag of the reference",
        "figure only",
        [("fig5_three_level", "final_output_error"), ("fig5_three_level", "ramp_lag_formula")],
        "reproduced: the flight follows the plan after a 1.5 m transient (section 3); bound (7) on the reference "
        + ("held" if f5["bound_held"] else "did NOT hold"),
        difference=f"{f5['final_output_error'] - f5['ramp_lag_formula']:+.2g}",
    )
    final_ok = f4["final_output_error"] > f5["final_output_error"]
    max_ok = f4["max_output_error"] > f5["max_output_error"]
    row(
        "claim: the output distance in Fig. 4 is larger than in Fig. 5 — final ‖y − η‖ (Fig. 4 vs Fig. 5)",
        "Fig. 4 > Fig. 5",
        [("fig4_two_level", "final_output_error"), ("fig5_three_level", "final_output_error")],
        "holds" if final_ok else "does not hold",
    )
    row(
        "same claim — max ‖y − η‖ (Fig. 4 vs Fig. 5)",
        "Fig. 4 > Fig. 5",
        [("fig4_two_level", "max_output_error"), ("fig5_three_level", "max_output_error")],
        "holds"
        if max_ok
        else "does not hold: the three-level transient (section 3) is larger than the two-level initial offset",
    )
    for lam in ("3", "10"):
        row(
            f"claim: the same λ gives the same bound — bound (7) two- vs three-level, λ = {lam}",
            "equal",
            [("same_lambda", lam, "two-level", "bound"), ("same_lambda", lam, "three-level", "bound")],
            "holds" if sl[lam]["same_bound"] else "does not hold: the same γ, but Σ1 starts elsewhere (section 7)",
        )
        row(
            f"claim: … and similar performance — final ‖y − η‖ two- vs three-level, λ = {lam}",
            "similar",
            [
                ("same_lambda", lam, "two-level", "final_output_error"),
                ("same_lambda", lam, "three-level", "final_output_error"),
            ],
            "holds (max and final within 20 %)"
            if sl[lam]["similar_performance"]
            else "does not hold: final "
            + ("within" if sl[lam]["final_similar"] else "not within")
            + " 20 %, max "
            + ("within" if sl[lam]["max_similar"] else "not within")
            + " 20 % (the three-level transient, section 3)",
        )
    top = max(st["lambdas"])
    b2 = la["two-level/nominal (zero yaw)"]["largest_afforded"]
    f2 = la["two-level/nominal (zero yaw)"]["first_failure"]
    row(
        "claim: two-level cannot afford λ ≥ 5 — largest λ afforded",
        "< 5",
        [("lambda_affordability", "two-level/nominal (zero yaw)", "largest_afforded")],
        "holds (limits of section 4)" if f2 is not None and f2 <= 5 else "does not hold (limits of section 4)",
    )
    b3 = la["three-level/nominal (zero yaw)"]["largest_afforded"]
    row(
        "claim: three-level can allow λ > 20 — largest λ afforded",
        "> 20",
        [("lambda_affordability", "three-level/nominal (zero yaw)", "largest_afforded")],
        ("holds, by construction (λ shapes only the reference)" if b3 is not None and b3 > 20 else "does not hold")
        + (f"; ≥ {top:g} is the top of the grid" if b3 == top else ""),
    )
    for label, name in (("two-level", "constant bias"), ("three-level", "constant bias")):
        e = nt[f"{label}/{name}"]
        row(
            f"claim: {label} stable under constant noise up to {e['paper_claim']:g} (λ = {e['decay']:g}) — largest "
            "stable constant bias",
            fmt(e["paper_claim"]),
            [("noise_tolerance", f"{label}/{name}", "largest_stable")],
            e["verdict"] + (" (top of the grid)" if e["largest_is_grid_top"] else ""),
        )
    row(
        "claim: three-level more robust — at least as many stable biases at every λ of the map",
        "more robust",
        [("robustness", "three_level_never_less_robust")],
        "holds" if rb["three_level_never_less_robust"] else "does not hold (section 8)",
    )
    _ = b2  # (reported through the row's field)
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


def _provenance_section(doc: Document, summary: dict) -> None:
    p = summary["provenance"]
    doc.h(1, "How this was produced")
    libs = ", ".join(f"{k} {v}" for k, v in p["libraries"].items())
    doc.p(
        f"`{p['command']}` ({'quick' if p['quick'] else 'full'} grids) on {p['date_utc']} in {p['seconds']} s: "
        f"hierflat {p['hierflat']}, commit {p['commit']}; Python {p['python']} on {p['platform']}; {libs}. "
        f"Solver: {p['solver']['method']} (compiled Dormand–Prince 5(4)), rtol {p['solver']['rtol']:g}, atol "
        f"{p['solver']['atol']:g}; the experiments' sweeps ran on executor `{p['sweep_executor']}`. Scenarios: the "
        "shipped `paper_quadrotor.yaml` (`hierflat run paper_quadrotor` runs it; `hierflat run` runs a copy)."
    )


# --------------------------------------------------------------------------- README
_START, _END = "<!-- headline:start -->", "<!-- headline:end -->"


def update_readme(
    summary: dict, results_dir: str | Path, readme: str | Path = "README.md", figure_dir: str | Path = "docs/figures"
) -> None:
    """Rewrite the README's headline block (between the markers) from a finished run.

    Copies Fig. 4 (the paper's design) and its error figure into ``figure_dir`` and renders the headline
    table from ``summary`` (the run's own numbers).
    """
    import os

    readme = Path(readme)
    text = readme.read_text()
    if _START not in text or _END not in text:
        raise ValueError(f"{readme} has no {_START} ... {_END} block to update")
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
        lam = summary["settings"]["lambdas"]
        mags = summary["settings"]["magnitudes"]
        lines += [
            "",
            "Claims checked (limits and definitions in the report): largest λ afforded — two-level "
            f"{_at_least(la['two-level/nominal (zero yaw)']['largest_afforded'], lam)}, three-level "
            f"{_at_least(la['three-level/nominal (zero yaw)']['largest_afforded'], lam)} "
            "(paper: two-level < 5, three-level > 20); largest constant bias — two-level (λ = 1) "
            f"{_at_least(nl['two-level/constant bias']['largest_stable'], mags)}, three-level (λ = 20) "
            f"{_at_least(nl['three-level/constant bias']['largest_stable'], mags)} (paper: 0.7 and 0.4).",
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
