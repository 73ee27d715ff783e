"""The numba emitter of a hierarchy's closed loop: straight-line code from its :class:`LawDescription`.

It writes three functions of the compiled engine's run buffer ``B`` (see
:mod:`hierflat.engine` for the buffer's regions and the integrator around them):

* ``_command(t, B, s0, o0)`` — the law: measured state, the design's T and input
  map (``design_Tin``, generated from the model), the singular-set test, every
  affine operation of the description unrolled over the nonzero entries of its
  matrices (parameter matrices read their values from the run's parameter
  vector; structural ones are literal), and ``w = adj D (u − L_f^r h) / det D``;
* ``_rhs(t, B, s0, out0)`` — the closed loop's derivative: plant inputs (the
  prolongation's integrators, the disturbance), ``plant_f``, the compensator
  chains, the controller's ``dc``;
* ``_observe(t, B, ns, sing)`` — the figures of merit at an output time for
  the state in ``B[B_YT:]`` measured with the offset ``B[B_OFF:]`` (the
  description's figures, peak |w| and |x|) and the observation vector (y, η,
  y_d, the figures) that a stored run keeps.  It evaluates the law through the
  very ``_command(t, B, B_YT, B_OFF)`` the stages call, so the law is compiled
  once.

Nothing here knows which hierarchy it emits: the description says it all.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._provenance import import_digest
from ..linearization import TRANSFORM_TOL
from .description import FIGURES, LawDescription

#: The digest of this file as imported (part of the kernel cache's key: :mod:`hierflat._provenance`).
SOURCE_DIGEST = import_digest(__file__)

__all__ = ["LawLayout", "law_layout", "law_source"]


@dataclass(frozen=True)
class LawLayout:
    """Where a description's numbers live: parameter offsets per matrix entry, and work sizes."""

    n_params: int
    offsets: dict  # (matrix, row, col) -> offset in the parameter vector
    n_states: int
    n_observe: int  # length of the observation vector: y (p), eta, yd (mabs each), figures (3)
    mabs: int


def law_layout(desc: LawDescription, p: int) -> LawLayout:
    """The parameter offsets of ``desc`` (in :meth:`LawDescription.parameter_entries` order)."""
    entries = desc.parameter_entries()
    offsets = {e: k for k, e in enumerate(entries)}
    mabs = desc.matrices["H"].shape[0] if "H" in desc.matrices else 0
    return LawLayout(len(entries), offsets, desc.n_states, p + 2 * mabs + len(FIGURES), mabs)


def _num(v: float) -> str:
    return repr(float(v))


class _Emitter:
    def __init__(self, desc: LawDescription, lay: LawLayout, n: int, m: int):
        self.desc, self.lay, self.n, self.m = desc, lay, n, m
        self.local: dict[str, int] = {}  # vectors held in local variables, by name -> size

    def src(self, name: str, j: int) -> str:
        if name == "xi":
            return f"B[B_DV + {j}]"
        if name == "c":
            return f"B[s0 + {self.n + j}]"
        if name == "z":
            return f"B[W_Z + {j}]"
        if name == "zd":
            return f"B[W_ZD + {j}]"
        if name == "y":
            return f"B[B_HO + {j}]"
        return f"_{name}_{j}"

    def op_lines(self, op) -> list[str]:
        out = []
        for i in range(op.size):
            terms = []
            for mname, sname in op.terms:
                a = self.desc.matrices[mname]
                for j in np.flatnonzero(self.desc.patterns[mname][i]):
                    val = a[i, j]
                    s = self.src(sname, int(j))
                    if mname in self.desc.structural:
                        if val == 1.0:
                            terms.append(("+", s))
                        elif val == -1.0:
                            terms.append(("-", s))
                        else:
                            terms.append(("+", f"{_num(val)} * {s}"))
                    else:
                        terms.append(("+", f"B[P_BASE + {self.lay.offsets[(mname, i, int(j))]}] * {s}"))
            if op.const is not None:
                a = self.desc.matrices[op.const]
                if self.desc.patterns[op.const][i, 0]:
                    if op.const in self.desc.structural:
                        terms.append(("+", _num(a[i, 0])))
                    else:
                        terms.append(("+", f"B[P_BASE + {self.lay.offsets[(op.const, i, 0)]}]"))
            if not terms:
                expr = "0.0"
            else:
                sign, first = terms[0]
                expr = ("-" if sign == "-" else "") + first
                for sign, t in terms[1:]:
                    expr += f" {sign} {t}"
            out.append(f"    _{op.dst}_{i} = {expr}")
        return out


def _peak(value: str, slot: int, indent: str) -> list[str]:
    """Lines that raise the running peak ``B[B_ST + S_PEAKS + slot]`` to ``|value|``."""
    return [
        f"{indent}_a = abs({value})",
        f"{indent}if _a > B[B_ST + S_PEAKS + {slot}]:",
        f"{indent}    B[B_ST + S_PEAKS + {slot}] = _a",
    ]


def law_source(
    desc: LawDescription,
    lay: LawLayout,
    *,
    n: int,
    m: int,
    src: np.ndarray,
    ends: np.ndarray,
    transform_guards: tuple[int, ...] = (),
) -> str:
    """The numba source of ``_command``, ``_rhs`` and ``_observe`` for ``desc`` (see the module documentation).

    ``src[j]``: for each plant input, -1 (the command reaches it) or the index of the
    prolongation's first integrator state; ``ends[j]``: the last state of that chain.
    ``transform_guards``: the guards (``Linearization.guard_exprs``) that are the input transformation's factors.
    """
    em = _Emitter(desc, lay, n, m)
    law = [op for op in desc.ops if not op.observe]
    obs = [op for op in desc.ops if op.observe]
    dsts = {op.dst for op in law}
    if "u" not in dsts or (desc.n_states and "dc" not in dsts):
        raise ValueError("a law description must compute u (and dc when it has states)")
    L = ['@njit(cache=True, error_model="numpy")', "def _command(t, B, s0, o0):"]
    L.append("    # the law at (t, s = B[s0:]) with the measurement offset B[o0:]; returns 1 if singular")
    L.append("    _plan(t, B)")
    L += [f"    B[B_XM + {i}] = B[s0 + {i}] + B[o0 + {i}]" for i in range(n)]
    L.append("    design_Tin(B, B_XM, P_DESIGN, B_DV)")
    L.append(f"    det = B[B_DV + {n}]")
    # singular where |det D| <= tol * prod_i ||row_i D|| (compared squared: no square roots)
    rows = []
    for i in range(m):
        sq = " + ".join(f"B[B_DV + {n + 1 + i * m + j}] * B[B_DV + {n + 1 + i * m + j}]" for j in range(m))
        L.append(f"    _r{i} = {sq}")
        rows.append(f"_r{i}")
    L.append(f"    if not (det * det > B[P_STOL] * B[P_STOL] * {' * '.join(rows)}):")
    L.append("        return 1")
    # where a factor of the input transformation vanishes the transformed plant is undefined
    for k in transform_guards:
        L.append(f"    if not (abs(B[B_DV + GUARD + {int(k)}]) > {TRANSFORM_TOL!r}):")
        L.append("        return 1")
    for op in law:
        L += em.op_lines(op)
    for i in range(m):  # w = adj D (u - L_f^r h) / det D, with the last m values adj D L_f^r h
        adj = " + ".join(f"B[B_DV + {n + 1 + m * m + i * m + j}] * _u_{j}" for j in range(m))
        L.append(f"    B[W_WEXT + {i}] = ({adj} - B[B_DV + {n + 1 + 2 * m * m + i}]) / det")
    for i in range(lay.mabs):
        L.append(f"    B[W_UV + {i}] = _uv_{i}")
    for i in range(desc.n_states):
        L.append(f"    B[W_DC + {i}] = _dc_{i}")
    L.append("    return 0")
    L.append("")
    L += ['@njit(cache=True, error_model="numpy")', "def _rhs(t, B, s0, out0):"]
    L.append("    # closed-loop derivative at (t, B[s0:]) into B[out0:], with the offset B[B_OFF:]; 1 if singular")
    L.append("    if _command(t, B, s0, B_OFF):")
    L.append("        return 1")
    for j in range(m):
        feed = f"B[s0 + {int(src[j])}]" if src[j] >= 0 else f"B[W_WEXT + {j}]"
        L.append(f"    B[B_WP + {j}] = {feed} + B[P_DIST + {j}]")
    L.append("    plant_f(B, s0, B_WP, P_PLANT, out0)")
    for j in range(m):
        if src[j] >= 0:
            for k in range(int(src[j]), int(ends[j])):
                L.append(f"    B[out0 + {k}] = B[s0 + {k + 1}]")
            L.append(f"    B[out0 + {int(ends[j])}] = B[W_WEXT + {j}]")
    for i in range(desc.n_states):
        L.append(f"    B[out0 + {n + i}] = B[W_DC + {i}]")
    L.append("    return 0")
    L.append("")
    L += ['@njit(cache=True, error_model="numpy")', "def _observe(t, B, ns, sing):"]
    L.append("    # figures of merit at an output time (state B[B_YT:], offset B[B_OFF:]); the observation vector")
    L.append("    # [y, eta, y_d, figures] into B[B_OBS:]; the state into B[B_XL:].  sing: the sample lies on the")
    L.append("    # singular set (a located crossing), so its commands are undefined")
    L.append("    s0 = B_YT  # (where the operations read the state)")
    L.append("    code = _command(t, B, B_YT, B_OFF)")
    L.append("    if sing:")
    L.append("        code = 1")
    L.append("    plant_h(B, B_YT, P_PLANT, B_HO)")
    for op in obs:
        L += em.op_lines(op)
    p = lay.n_observe - 2 * lay.mabs - len(FIGURES)
    L += [f"    B[B_OBS + {j}] = B[B_HO + {j}]" for j in range(p)]
    have = {op.dst for op in obs}
    for base, name in ((p, "eta"), (p + lay.mabs, "yd")):
        for i in range(lay.mabs):
            L.append(f"    B[B_OBS + {base + i}] = " + (f"_{name}_{i}" if name in have else "np.nan"))
    fig_at = p + 2 * lay.mabs
    for k, fig in enumerate(FIGURES):
        spec = [(a, b) for f, a, b in desc.figures if f == fig]
        if not spec:
            L.append(f"    B[B_OBS + {fig_at + k}] = np.nan")
            continue
        a, b = spec[0]
        size = next(op.size for op in obs + law if op.dst == a)
        sq = " + ".join(f"(_{a}_{i} - _{b}_{i}) * (_{a}_{i} - _{b}_{i})" for i in range(size)) or "0.0"
        L.append(f"    _f{k} = math.sqrt({sq})")
        L.append(f"    B[B_OBS + {fig_at + k}] = _f{k}")
        L.append(f"    B[B_ST + {2 * k + 1}] = _f{k}")
        L.append(f"    if _f{k} > B[B_ST + {2 * k}] or not (_f{k} == _f{k}):")
        L.append(f"        B[B_ST + {2 * k}] = _f{k}")
    L.append("    if code:")
    L.append("        B[B_ST + 6] += 1.0")
    L.append("    B[B_ST + 7] = t")
    # peaks |w_j| of the plant's inputs (a command only where it is defined) and |x_i| of the state
    for j in range(m):
        if src[j] >= 0:
            L += _peak(f"B[B_YT + {int(src[j])}] + B[P_DIST + {j}]", j, "    ")
        else:
            L.append("    if code == 0:")
            L += _peak(f"B[W_WEXT + {j}] + B[P_DIST + {j}]", j, "        ")
    for i in range(n):
        L += _peak(f"B[B_YT + {i}]", m + i, "    ")
    L.append("    for i in range(ns):")
    L.append("        B[B_XL + i] = B[B_YT + i]")
    L.append("    return code")
    L.append("")
    return "\n".join(L) + "\n"
