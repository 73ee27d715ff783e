"""What the quadrotor study finds wrong in the paper's Section IV, each item computed, not asserted.

Every function returns plain data (a frozen dataclass) that the study writes
into its report and ``summary.json``: the printed text, the value hierflat
derives, and the computation that decides between them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from decimal import ROUND_DOWN, ROUND_HALF_EVEN, Decimal

import numpy as np
import sympy as sp

from ...models import quadrotor
from ..report import Document, fmt
from ._common import PAPER_MATRIX_TEXT, Study

__all__ = [
    "MatrixEntry",
    "printed_input_map",
    "PrintedDigits",
    "printed_digits",
    "TrackingLawIndex",
    "tracking_law_index",
    "tracking_error_peak",
    "ThrustBelowGravity",
    "thrust_below_gravity",
]

#: ξ(t0) and ξ(tf) as Section IV prints them (the text, so that the number of printed digits is known).
PAPER_XI0_TEXT = ("1", "0.1", "0.02", "0.10", "2", "0.1", "-0.09", "-0.11", "3", "0.3", "-8.82", "0.09")
PAPER_XIF_TEXT = ("5", "0.02", "0.04", "0", "7", "0.03", "0", "-0.2", "8", "0.03", "-7.81", "0.1")


@dataclass(frozen=True)
class PrintedDigits:
    """How printed values relate to the values computed from the model: rounded, truncated, or neither.

    Attributes
    ----------
    names : tuple of str
        The quantities.
    printed : tuple of str
        The printed text.
    computed : tuple of float
        The values computed from the model.
    rounded, truncated : tuple of bool
        Whether the computed value, rounded (half to even) or truncated (toward zero) to the printed
        number of decimals, gives the printed text.
    """

    names: tuple[str, ...]
    printed: tuple[str, ...]
    computed: tuple[float, ...]
    rounded: tuple[bool, ...]
    truncated: tuple[bool, ...]

    @property
    def deciding(self) -> tuple[int, ...]:
        """Indices where rounding and truncation give different printed text (only these decide between them)."""
        return tuple(i for i, (r, t) in enumerate(zip(self.rounded, self.truncated)) if r != t)

    @property
    def rounded_only(self) -> tuple[int, ...]:
        return tuple(i for i in self.deciding if self.rounded[i])

    @property
    def truncated_only(self) -> tuple[int, ...]:
        return tuple(i for i in self.deciding if self.truncated[i])

    @property
    def neither(self) -> tuple[int, ...]:
        return tuple(i for i, (r, t) in enumerate(zip(self.rounded, self.truncated)) if not r and not t)

    def at_printed_digits(self, i: int, mode: str = "round") -> str:
        """The computed value ``i`` to the printed number of decimals (``mode``: ``round`` or ``truncate``)."""
        return _to_digits(self.computed[i], self.printed[i], mode)


def _decimals(text: str) -> int:
    return len(text.split(".", 1)[1]) if "." in text else 0


def _to_digits(value: float, text: str, mode: str) -> str:
    q = Decimal(1).scaleb(-_decimals(text))
    d = Decimal(repr(float(value))).quantize(q, rounding=ROUND_HALF_EVEN if mode == "round" else ROUND_DOWN)
    if d == 0:
        d = abs(d)  # "-0.00" prints as "0.00"
    return str(d)


def printed_digits(names: Sequence[str], printed: Sequence[str], computed: Sequence[float]) -> PrintedDigits:
    """Compare printed values with computed ones at the printed number of decimals.

    A printed value is "rounded" when the computed value rounded (half to even) to the decimals shown
    gives the printed text, and "truncated" when cutting the digits (toward zero) does.  Where both give
    the same text the entry does not tell the two apart.

    Parameters
    ----------
    names, printed, computed : sequence
        The quantities, their printed text (e.g. ``"-8.82"``) and the computed values.
    """
    if not (len(names) == len(printed) == len(computed)):
        raise ValueError("names, printed and computed must have the same length")
    comp = tuple(float(c) for c in computed)
    rounded, truncated = [], []
    for txt, c in zip(printed, comp):
        want = Decimal(txt)
        rounded.append(Decimal(_to_digits(c, txt, "round")) == want)
        truncated.append(Decimal(_to_digits(c, txt, "truncate")) == want)
    return PrintedDigits(tuple(names), tuple(printed), comp, tuple(rounded), tuple(truncated))


@dataclass(frozen=True)
class TrackingLawIndex:
    """The tracking law (12) of the three-level design as intended and as printed.

    Attributes
    ----------
    gains : tuple of float
        ``[k_i4, k_i3, k_i2, k_i1]`` as printed (constant term first).
    intended_poly, printed_poly : tuple of float
        Characteristic polynomials of the error ``e_2`` (highest power first): intended
        ``s⁴ + k_21 s³ + k_22 s² + k_23 s + k_24``; printed (``u_2^F`` uses ``e_1⁽³⁾`` instead of ``e_2⁽³⁾``, so
        the ``s³`` term of ``e_2`` is missing and ``e_2`` is driven by ``e_1``) ``s⁴ + k_22 s² + k_23 s + k_24``.
    intended_roots, printed_roots : tuple of complex
        Their roots.
    intended_stable, printed_stable : bool
        Whether every root has a negative real part.
    """

    gains: tuple[float, ...]
    intended_poly: tuple[float, ...]
    printed_poly: tuple[float, ...]
    intended_roots: tuple[complex, ...]
    printed_roots: tuple[complex, ...]
    intended_stable: bool
    printed_stable: bool


def tracking_law_index(gains: Sequence[float]) -> TrackingLawIndex:
    """Decide the chain index of the printed ``u_2^F``: the error dynamics it gives, and their stability.

    With ``u_i^F = y_i,d⁽⁴⁾ − k_i1 e_i⁽³⁾ − k_i2 ë_i − k_i3 ė_i − k_i4 e_i`` on the exactly linearized plant
    (``y_i⁽⁴⁾ = u_i``) the error obeys ``e_i⁽⁴⁾ + k_i1 e_i⁽³⁾ + k_i2 ë_i + k_i3 ė_i + k_i4 e_i = 0``.  The
    printed ``u_2^F`` has ``k_21 e_1⁽³⁾``: then ``e_2⁽⁴⁾ + k_22 ë_2 + k_23 ė_2 + k_24 e_2 = −k_21 e_1⁽³⁾``, a
    cascade whose poles are those of the x chain and the roots of ``s⁴ + k_22 s² + k_23 s + k_24``.

    Parameters
    ----------
    gains : sequence of 4 floats
        ``[k_i4, k_i3, k_i2, k_i1]`` (constant term first, as the paper lists them).
    """
    k4, k3, k2, k1 = (float(g) for g in gains)
    intended = (1.0, k1, k2, k3, k4)
    printed = (1.0, 0.0, k2, k3, k4)
    ri = tuple(complex(r) for r in np.roots(intended))
    rp = tuple(complex(r) for r in np.roots(printed))
    return TrackingLawIndex(
        gains=(k4, k3, k2, k1),
        intended_poly=intended,
        printed_poly=printed,
        intended_roots=ri,
        printed_roots=rp,
        intended_stable=all(r.real < 0 for r in ri),
        printed_stable=all(r.real < 0 for r in rp),
    )


def tracking_error_peak(gains: Sequence[float], e0: np.ndarray, t: np.ndarray) -> np.ndarray:
    """‖e(t)‖ of the linear tracking-error dynamics of the three-level design, from its initial error.

    Each chain's error ``e_i = (e_i, ė_i, ë_i, e_i⁽³⁾)`` obeys ``e_i⁽⁴⁾ = −k_i1 e_i⁽³⁾ − k_i2 ë_i − k_i3 ė_i −
    k_i4 e_i`` when the design model is exact (the quadrotor at zero yaw), whatever the reference does;
    ``e(t) = expm(A_e t) e(0)``.  This is an independent prediction of ``‖y − y_d‖(t)`` of the simulated run.

    Parameters
    ----------
    gains : sequence of 4 floats
        ``[k_i4, k_i3, k_i2, k_i1]`` (constant term first).
    e0 : (n_chains, 4) array
        The initial error of each chain (value and three derivatives): ``T(x_e(t0)) − ξ_d(t0)``.
    t : (n,) array
        Times from the start.

    Returns
    -------
    (n,) ndarray
        ``‖(e_1(t), …, e_n(t))‖`` (the position errors only).
    """
    from scipy.linalg import expm

    k4, k3, k2, k1 = (float(g) for g in gains)
    Ae = np.zeros((4, 4))
    Ae[0, 1] = Ae[1, 2] = Ae[2, 3] = 1.0
    Ae[3] = [-k4, -k3, -k2, -k1]
    e0 = np.atleast_2d(np.asarray(e0, dtype=float))
    t = np.asarray(t, dtype=float)
    pos = np.empty((t.size, e0.shape[0]))
    for j, tj in enumerate(t):
        pos[j] = (expm(Ae * tj) @ e0.T)[0]
    return np.linalg.norm(pos, axis=1)


@dataclass(frozen=True)
class ThrustBelowGravity:
    """A printed state whose thrust cannot hold the vehicle up.

    Attributes
    ----------
    label : str
        Which state (``x(t0)``, ``x(tf)``).
    thrust : float
        Its thrust w1 (per unit mass, m/s²).
    gravity : float
        g.
    vertical_acceleration : float
        ``z̈ = w1 cos θ cos ψ − g`` at that state (from the model).
    """

    label: str
    thrust: float
    gravity: float
    vertical_acceleration: float

    @property
    def falling(self) -> bool:
        return self.vertical_acceleration < 0 and not math.isclose(self.vertical_acceleration, 0.0, abs_tol=1e-9)


def thrust_below_gravity(label: str, x: Sequence[float], xi_z_ddot: float, gravity: float) -> ThrustBelowGravity:
    """Record the thrust of a printed state and the vertical acceleration ``z̈`` that ξ = T(x) gives it.

    Parameters
    ----------
    label : str
        Which state.
    x : sequence
        The 14 components (12 states, then w1, ẇ1).
    xi_z_ddot : float
        The ``z̈`` component of ``T(x)`` (computed by the linearization).
    gravity : float
        g of the model.
    """
    return ThrustBelowGravity(label, float(x[12]), float(gravity), float(xi_z_ddot))


@dataclass(frozen=True)
class MatrixEntry:
    """One entry of the printed input map against the derived one.

    Attributes
    ----------
    row, col : int
        Position (rows x, y, z; columns ẅ1, w2, w3).
    printed, derived : str
        The printed entry (read with s_th = sin θ, c_phi = cos φ, …) and the derived one.
    equal : bool
        Whether they are the same expression.
    equal_renamed : bool
        Whether they are the same once the printed φ is read as the roll ψ and L = 1 (the two naming slips).
    """

    row: int
    col: int
    printed: str
    derived: str
    equal: bool
    equal_renamed: bool


def printed_input_map(text: str, derived) -> tuple[MatrixEntry, ...]:
    """Compare the printed input map with the derived one, entry by entry (sympy, simplified differences).

    Parameters
    ----------
    text : str
        The printed matrix, rows in brackets, products written with spaces (``w1 c_th``), ``s_th`` for sin θ and
        ``c_phi`` for cos φ.
    derived : sympy Matrix (3 × 3)
        The derived decoupling matrix (rows x, y, z; columns ẅ1, w2, w3), in the model's symbols.
    """
    import sympy as sp
    from sympy.parsing.sympy_parser import implicit_multiplication_application, parse_expr, standard_transformations

    free = {str(x): x for x in derived.free_symbols}
    theta, phi, psi = (free.get(n, sp.Symbol(n, real=True)) for n in ("theta", "phi", "psi"))
    w1, L = free.get("w1", sp.Symbol("w1", real=True)), free.get("L", sp.Symbol("L", positive=True))
    names = {"s_th": sp.sin(theta), "c_th": sp.cos(theta), "s_phi": sp.sin(phi), "c_phi": sp.cos(phi), "w1": w1}
    rows = [r.strip(" []") for r in text.strip()[1:-1].split("],")]
    out = []
    for i, r in enumerate(rows):
        for j, cell in enumerate(c.strip() for c in r.split(",")):
            rules = standard_transformations + (implicit_multiplication_application,)
            pe = parse_expr(cell, local_dict=names, transformations=rules)
            de = sp.sympify(derived[i, j])
            equal = sp.simplify(pe - de) == 0
            renamed = sp.simplify(pe.subs(phi, psi) - de.subs(L, 1)) == 0
            out.append(MatrixEntry(i, j, sp.sstr(pe), sp.sstr(de), bool(equal), bool(renamed)))
    return tuple(out)


def errata_section(doc: Document, summary: dict, s: Study) -> None:
    lin_part = summary["linearization"]
    names = [*(f"ξ(t0) {n}" for n in lin_part["xi_names"]), *(f"ξ(tf) {n}" for n in lin_part["xi_names"])]
    digits = printed_digits(names, PAPER_XI0_TEXT + PAPER_XIF_TEXT, [*lin_part["xi_t0"], *lin_part["xi_tf"]])
    law = tracking_law_index(s.three.tracking_gains)
    g = float(s.two.model_params["g"])
    thrusts = [
        thrust_below_gravity("x(t0)", quadrotor.PAPER_X0, lin_part["z_ddot_t0"], g),
        thrust_below_gravity("x(tf)", quadrotor.PAPER_XF, lin_part["z_ddot_tf"], g),
    ]
    full = lin_part["auto_prolongation_full_model"]
    check = lin_part["full_model_check"]
    data = {
        "input_map": {"printed": PAPER_MATRIX_TEXT, "derived": lin_part["decoupling_matrix_xyz"]},
        "printed_digits": lin_part["printed_digits"],  # (section 1 computed them from the same values)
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
    doc.h(1, "12. Errata: what the paper prints that the model does not give")
    doc.h(2, "The input map")
    doc.p("The paper prints the matrix whose inverse gives (ẇ1, w2, w3) from u as")
    doc.code(PAPER_MATRIX_TEXT)
    doc.p("Derived from the small-yaw model by hierflat (rows x, y, z; columns w1_ddot, w2, w3):")
    doc.code("\n".join("[" + ", ".join(r) + "]" for r in lin_part["decoupling_matrix_xyz"]))
    # the matrix section 1 derived (its entries as text, read back: no second linearization)
    derived = sp.Matrix([[sp.sympify(e) for e in row] for row in lin_part["decoupling_matrix_xyz"]])
    entries = printed_input_map(PAPER_MATRIX_TEXT, derived)
    data["input_map"]["entries"] = [
        {"row": e.row, "col": e.col, "printed": e.printed, "derived": e.derived, "equal": e.equal,
         "equal_renamed": e.equal_renamed}
        for e in entries
    ]  # fmt: skip
    rows_xyz, cols = ("x", "y", "z"), ("ẅ1", "w2", "w3")
    doc.table(
        ["entry", "printed (φ as printed)", "derived", "equal", "equal with φ read as ψ and L = 1"],
        [[f"{rows_xyz[e.row]}, {cols[e.col]}", e.printed, e.derived, fmt(e.equal), fmt(e.equal_renamed)]
         for e in entries],
    )  # fmt: skip
    n_eq = sum(e.equal for e in entries)
    n_ren = sum(e.equal_renamed for e in entries)
    doc.p(
        f"{n_eq} of the 9 entries equal the derivation as printed and {n_ren} once the printed φ is read as the roll "
        "angle ψ (model (13) calls roll ψ and yaw φ) and the arm length L is dropped; the other "
        f"{9 - n_ren} differ in more than naming (see the table). The paper also calls the prolonged input "
        "w' = [ẇ1, w2, w3, w4] while its state holds w1 and ẇ1, so the new input is ẅ1. hierflat never uses the "
        "printed formula: T, a and b are derived symbolically."
    )
    doc.h(2, "ξ(t0) and ξ(tf) are rounded, and one entry is not")
    ro, to = data["printed_digits"]["rounded_only"], data["printed_digits"]["truncated_only"]
    doc.p(
        f"Of the 24 printed components, {len(digits.deciding)} tell rounding from truncation (the two give "
        "different digits). "
        + (f"{len(ro)} of them agree with rounding only ({', '.join(ro)})" if ro else "None agrees with rounding")
        + (f"; {len(to)} with truncation only ({', '.join(to)})" if to else "; none with truncation only")
        + (f"; {len(digits.neither)} with neither" if digits.neither else "")
        + (". So the paper rounds." if len(ro) > len(to) else ". The printed digits do not show one rule.")
    )
    for i in (*digits.truncated_only, *digits.neither):
        doc.p(
            f"The exception, {names[i]}: computed {digits.computed[i]:.4f}, which rounds to "
            f"{digits.at_printed_digits(i, 'round')}, printed {digits.printed[i]}. Every other entry that tells the "
            "two apart is rounded, so this one is a typo."
        )
    doc.h(2, "The tracking law u_2^F uses the x error")
    doc.p(
        "The paper prints u_2^F = y_d⁽⁴⁾ − k_21 e_1⁽³⁾ − k_22 ë_2 − k_23 ė_2 − k_24 e_2, with e_1 (the x error) in "
        "the third-derivative term. On the exactly linearized plant (y⁽⁴⁾ = u) that makes the y error obey "
        "e_2⁽⁴⁾ + k_22 ë_2 + k_23 ė_2 + k_24 e_2 = −k_21 e_1⁽³⁾: a cascade whose poles are those of the x chain and "
        f"the roots of {_poly(law.printed_poly)}, which are "
        + ", ".join(f"{r.real:.3g}{r.imag:+.3g}j" for r in law.printed_roots)
        + (" — unstable." if not law.printed_stable else ".")
        + f" With e_2⁽³⁾ (as in u_1^F and u_3^F) the polynomial is {_poly(law.intended_poly)} with roots "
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


def _poly(coefficients) -> str:
    """``s⁴ + 12s³ + 50s² + 70s + 40`` from its coefficients (highest power first; zero terms left out)."""
    sup = str.maketrans("0123456789", "⁰¹²³⁴⁵⁶⁷⁸⁹")
    n = len(coefficients) - 1
    terms = []
    for k, c in enumerate(coefficients):
        p = n - k
        if c == 0:
            continue
        coef = "" if (c == 1 and p > 0) else f"{c:g}"
        terms.append(coef + ("s" + (str(p).translate(sup) if p > 1 else "") if p > 0 else ""))
    return " + ".join(terms).replace("+ -", "− ")
