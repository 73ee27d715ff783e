"""Reproduction of the paper's Section IV (quadrotor).

This module grows with the project.  What it reproduces now is the modelling
and linearization step of Section IV: the relative degrees, ξ = T(x) at the
paper's x(t0) and x(tf), z = Πξ, the singular set of the input map, and the
decoupling matrix derived from model (13) next to the one the paper prints.
The closed-loop hierarchy (Figs. 4, 5), the simulation-function numbers and
the robustness claims are added by later work; the report says so.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import sympy as sp

from ..linearization import feedback_linearize
from ..models import quadrotor

__all__ = ["QuadrotorReproduction", "reproduce"]

# The matrix the paper prints (Section IV) whose inverse maps u to (w1_dot, w2, w3);
# typed in only to be *compared* with the derivation, never used for control.
_PAPER_MATRIX_TEXT = "[[s_th, w1 c_th, 0], [-s_th, 0, -w1 c_th], [c_th c_phi, -w1 s_th c_phi, -w1 c_th s_phi]]"


@dataclass(frozen=True)
class QuadrotorReproduction:
    """Numbers of the reproduction (also written to ``summary.json``)."""

    relative_degrees: list[int]
    prolongation: dict[str, int]
    xi_t0: list[float]
    xi_tf: list[float]
    xi_t0_paper: list[float]
    xi_tf_paper: list[float]
    max_abs_diff_xi_t0: float
    max_abs_diff_xi_tf: float
    z_t0: list[float]
    z_tf: list[float]
    v_straight_line: list[float]
    singular_set: str
    decoupling_matrix_xyz: str
    paper_matrix: str
    symbolic_check_full_model: bool
    auto_prolongation_full_model: dict[str, int]
    seconds: float


def _progress(msg: str, step: int, total: int, stream) -> None:
    if stream is not None:
        print(f"[{step}/{total}] {msg}", file=stream, flush=True)


def reproduce(
    out_dir: str | Path = "results",
    *,
    quick: bool = False,
    progress: Callable | None = None,
    stream=sys.stderr,
) -> QuadrotorReproduction:
    """Run the reproduction and write ``report.md``, ``report.html`` and ``summary.json``.

    Parameters
    ----------
    out_dir : path
        Output folder (created).
    quick : bool
        Skip the slower symbolic proof on the full model.
    stream : file or None
        Where progress lines go (``None`` for silence).
    """
    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    total = 4
    _progress("linearizing the small-yaw model with prolong={'w1': 2}", 1, total, stream)
    lin = feedback_linearize(quadrotor.simplified_model(), prolong={"w1": 2})
    xi0 = lin.T(quadrotor.PAPER_X0)
    xif = lin.T(quadrotor.PAPER_XF)
    # z = Π ξ: the first state of each chain (x, y, z); yaw has its own loop.
    starts = np.cumsum((0,) + lin.relative_degrees[:-1])[:3]
    z0, zf = xi0[starts], xif[starts]
    t0, tf = 0.0, 20.0
    v = (zf - z0) / (tf - t0)

    _progress("linearizing the full model (13) with prolong='auto'", 2, total, stream)
    full = feedback_linearize(quadrotor.full_model(), prolong="auto")
    _progress(
        "checking xi' = A xi + B u for the full model" + (" (numerically; --quick)" if quick else " (symbolic proof)"),
        3,
        total,
        stream,
    )
    check = full.verify(symbolic=not quick)
    sym_ok = bool(check.symbolic) if check.symbolic is not None else check.max_residual < 1e-8

    _progress(f"writing the report to {out}/", 4, total, stream)
    D = lin.decoupling_matrix[:3, :3]
    result = QuadrotorReproduction(
        relative_degrees=list(lin.relative_degrees),
        prolongation=dict(lin.prolongation),
        xi_t0=[float(v_) for v_ in xi0[:12]],
        xi_tf=[float(v_) for v_ in xif[:12]],
        xi_t0_paper=quadrotor.PAPER_XI0.tolist(),
        xi_tf_paper=quadrotor.PAPER_XIF.tolist(),
        max_abs_diff_xi_t0=float(np.max(np.abs(xi0[:12] - quadrotor.PAPER_XI0))),
        max_abs_diff_xi_tf=float(np.max(np.abs(xif[:12] - quadrotor.PAPER_XIF))),
        z_t0=z0.tolist(),
        z_tf=zf.tolist(),
        v_straight_line=v.tolist(),
        singular_set=lin.singular_condition,
        decoupling_matrix_xyz=str(D.tolist()),
        paper_matrix=_PAPER_MATRIX_TEXT,
        symbolic_check_full_model=sym_ok,
        auto_prolongation_full_model=dict(full.prolongation),
        seconds=time.perf_counter() - t_start,
    )
    (out / "summary.json").write_text(json.dumps(asdict(result), indent=2))
    md = _markdown(result, lin, check, quick)
    (out / "report.md").write_text(md)
    (out / "report.html").write_text(_html(md))
    return result


def _fmt(xs, digits=3) -> str:
    return "[" + ", ".join(f"{x:.{digits}f}" for x in xs) + "]"


def _markdown(r: QuadrotorReproduction, lin, check, quick: bool) -> str:
    rows = []
    for name, ours, paper in zip(lin.xi_names[:12], r.xi_t0, r.xi_t0_paper):
        rows.append(f"| ξ(t0) {name} | {paper:g} | {ours:.4f} | {ours - paper:+.4f} |")
    for name, ours, paper in zip(lin.xi_names[:12], r.xi_tf, r.xi_tf_paper):
        rows.append(f"| ξ(tf) {name} | {paper:g} | {ours:.4f} | {ours - paper:+.4f} |")
    D = lin.decoupling_matrix[:3, :3]
    check_text = (
        "proved symbolically (sympy, trig identities included)"
        if check.symbolic
        else f"checked numerically at {check.points} random states (max relative residual {check.max_residual:.1e})"
    )
    return f"""# hierflat: reproduction of the quadrotor study (Section IV)

**Scope of this run.** This reproduces the modelling and feedback-linearization
step of Section IV. The hierarchy in closed loop (Figs. 4 and 5), the
simulation-function numbers (R, K, γ, bound (7)) and the robustness claims are
not yet part of the reproduction: they are being built (issues 3-5).

## Linearization of the small-yaw model

- Prolongation: {r.prolongation} (states w1, w1_dot appended; new input w1_ddot), as in the paper.
- Relative degrees: {tuple(r.relative_degrees)} (paper: (4, 4, 4, 2)); sum {sum(r.relative_degrees)} = 14 states.
- Singular set of the input map b(x): {r.singular_set}.
- z(t0) = Πξ(t0) = {_fmt(r.z_t0)} (paper: [1, 2, 3]); z(tf) = {_fmt(r.z_tf)} (paper: [5, 7, 8]).
- Straight-line plan over 20 s: v = {_fmt(r.v_straight_line, 4)} (paper: [0.2, 0.25, 0.25]).

ξ = T(x) at the paper's x(t0) and x(tf), computed from the model, against the
printed values (the paper truncates digits; largest differences
{r.max_abs_diff_xi_t0:.4f} and {r.max_abs_diff_xi_tf:.4f}):

| quantity | paper | hierflat | difference |
|---|---|---|---|
{chr(10).join(rows)}

## The full model (13)

`prolong="auto"` found {r.auto_prolongation_full_model} for the full model with
outputs (x, y, z, φ) — no small-yaw assumption needed. ξ̇ = Aξ + Bu under
w = a(x) + b(x)u was {check_text}.

## Printed formulas that do not match the model

The paper prints the matrix whose inverse gives (ẇ1, w2, w3) from u as

    {r.paper_matrix}

Derived from the small-yaw model (columns w1_ddot, w2, w3; rows x, y, z):

{_matrix_block(D)}

The printed matrix omits the arm length L, uses the name φ for the roll angle
(ψ in the model), and its entries do not match the derivation (for example
the x row has no cos ψ factor). hierflat never uses the printed matrix: T, a and
b are derived symbolically from the model.
"""


def _matrix_block(M) -> str:
    return "\n".join("    [" + ", ".join(sp.sstr(e) for e in M.row(i)) + "]" for i in range(M.shape[0]))


def _html(md: str) -> str:
    import html

    body = html.escape(md)
    return (
        "<!doctype html><html><head><meta charset='utf-8'><title>hierflat quadrotor reproduction</title>"
        "<style>body{font-family:sans-serif;max-width:60em;margin:2em auto}pre{white-space:pre-wrap}</style>"
        f"</head><body><pre>{body}</pre></body></html>\n"
    )
