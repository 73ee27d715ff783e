"""The numba emitter of an explicit Runge–Kutta pair: stages, error estimate and dense output from its tableau.

From a :class:`~hierflat.sim.tableau.ButcherTableau` (FSAL, with the RMS error norm:
Dormand–Prince 5(4) and Tsitouras 5(4)) it writes three functions of the compiled
engine's run buffer ``B`` (:mod:`hierflat.engine`):

* ``_stages(t, h, B, ns)`` — stages 2..s of a step from ``B_Y`` with the first stage
  in ``B_K`` (FSAL: the last stage of the previous step), each stage's combination
  unrolled over the tableau's nonzero coefficients; returns the number of stages
  that met the singular set.  The last stage is evaluated at the new solution,
  which it leaves in ``B_YT``;
* ``_error(h, B, ns)`` — the embedded error estimate ``h Σ_i (b_i − b̂_i) k_i``
  into ``B_ERR``;
* ``_dense(B, t, h, th, ns, dst)`` — the continuous output at ``t + th·h`` into
  ``B[dst:]``, with the tableau's interpolation polynomials evaluated by Horner.

The step-size controller's exponent ``−1/(q + 1)`` (q the error order) is ``TAB_EXP``.
"""

from __future__ import annotations

import numpy as np

from .._provenance import import_digest
from .tableau import ButcherTableau

#: The digest of this file as imported (part of the kernel cache's key: :mod:`hierflat._provenance`).
SOURCE_DIGEST = import_digest(__file__)

__all__ = ["integrator_source"]


def _lin(coef, stage_ref) -> str:
    terms = [f"{float(c)!r} * {stage_ref(j)}" for j, c in enumerate(coef) if c != 0.0]
    return " + ".join(terms) if terms else "0.0"


def integrator_source(tab: ButcherTableau) -> str:
    """The numba source of ``_stages``, ``_error`` and ``_dense`` for ``tab`` (see the module documentation).

    Raises
    ------
    ValueError
        For a tableau the engine cannot run: not FSAL, extra dense-output stages, or a
        combined error norm (DOP853 runs on the scipy backend, ``method="DOP853"``).
    """
    if not tab.fsal or tab.dense_stages != tab.stages or tab.error_combination != "rms":
        raise ValueError(
            f"the compiled engine runs FSAL pairs with an RMS error norm and no extra dense stages "
            f"(dopri5, tsit5); {tab.name} is not one: use simulate(..., method='DOP853') for it"
        )
    s = tab.stages

    def k(j):
        return f"B[B_K + {j * 1} * NSM + i]" if j else "B[B_K + i]"

    L = [f"TAB_S = {s}", f"TAB_EXP = {-1.0 / (tab.error_order + 1)!r}", "", ""]
    L += ['@njit(cache=True, error_model="numpy")', "def _stages(t, h, B, ns):"]
    L.append(f"    # the {s - 1} new stages of {tab.name} (FSAL: stage 1 is the last of the previous step)")
    # one call site of _rhs (in a loop over the stages), so that the closed loop's code is compiled once;
    # each stage's combination is unrolled over the tableau's nonzero coefficients
    L.append("    st_ = 0")
    L.append(f"    for sg in range(1, {s}):")
    L.append("        ct = 1.0")
    for sg in range(1, s):
        L.append(f"        {'if' if sg == 1 else 'elif'} sg == {sg}:")
        L.append(f"            ct = {float(tab.c[sg])!r}")
        L.append("            for i in range(ns):")
        L.append(f"                B[B_YT + i] = B[B_Y + i] + h * ({_lin(tab.a[sg, :sg], k)})")
    L.append("        st_ += _rhs(t + ct * h, B, B_YT, B_K + sg * NSM)")
    L.append("    return st_")
    L += ["", "", '@njit(cache=True, error_model="numpy")', "def _error(h, B, ns):"]
    L.append("    for i in range(ns):")
    L.append(f"        B[B_ERR + i] = h * ({_lin(tab.b_error, k)})")
    L += ["", "", '@njit(cache=True, error_model="numpy")', "def _dense(B, t, h, th, ns, dst):"]
    L.append(f"    # continuous output of the step (t, t + h) at t + th h (interpolant of order {tab.dense_order})")
    P = np.asarray(tab.dense)
    used = []
    for i in range(P.shape[0]):
        if not np.any(P[i] != 0.0):
            continue
        horner = "0.0"
        for j in range(P.shape[1] - 1, -1, -1):
            horner = f"({float(P[i, j])!r} + th * {horner})" if horner != "0.0" else f"{float(P[i, j])!r}"
        L.append(f"    w{i} = th * {horner}")
        used.append(i)
    comb = " + ".join(f"w{i} * {k(i)}" for i in used) or "0.0"
    L.append("    for i in range(ns):")
    L.append(f"        B[dst + i] = B[B_Y + i] + h * ({comb})")
    L.append("")
    return "\n".join(L) + "\n"
