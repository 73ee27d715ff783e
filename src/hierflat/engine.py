"""The compiled closed-loop engine: generated kernels + a Dormand–Prince 5(4) integrator.

For a (design linearization, plant, layout) structure this module generates
one Python module containing

* scalar kernels for the plant's dynamics and outputs, and one kernel for the
  design's T(x) together with its input map ([det D, D, adj D, adj D·L_f^r h]),
  so that the trigonometry they share is computed once (common subexpressions
  shared by :func:`sympy.cse`);
* the closed loop of Figs. 1 and 2 (abstract system from a polynomial plan,
  interface (4), flat reference system and tracking loop (12), auxiliary
  loops, compensator of the prolongation, input map), written once in
  ``_LOOP`` below with the model's dimensions as constants and every
  per-run number (K, R, P, Q, plan coefficients, gains, disturbance, ...) in
  one flat parameter vector;
* an adaptive Dormand–Prince 5(4) integrator with error control and
  continuous (dense) output, which restarts at the sample instants of the
  measurement noise and never returns to Python inside a run; at every
  output time it evaluates the run's figures of merit on the fly
  (‖y − η‖, ‖y_d − η‖, ‖y − y_d‖, peak |w_j| and |x_i|);
* :func:`integrate_batch`, the same integrator run over many runs of one
  structure in one call, in parallel over runs (``numba.prange``).

The module is compiled with numba and written to a cache folder keyed on a
hash of its source (``$HIERFLAT_CACHE_DIR``, default ``~/.cache/hierflat``),
so compilation is paid once per model across processes.  The cache is
treated as code (:mod:`hierflat._cache`): its folders are private (0700,
owned by the user, else refused with a warning and an in-memory compile),
modules run from their verified source text, never from bytecode, numba's
files are checked before they are unpickled, and a corrupt entry is named,
removed and rebuilt.  The generated code
is deterministic: the cache never changes results, and a run gives the same
numbers alone, in a batch, or on another worker.

:func:`simulate_batch` is the public entry point for many runs;
:func:`hierflat.simulation.simulate` uses the same kernels for one run.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .codegen import kernel_source
from .controllers import ThreeLevelController, TwoLevelController
from .sim.memo import memoize_on
from .sim.run_inputs import check_hierarchy_inputs, output_times, stop_message, stretch, v_sup
from .status import ENGINE_CODES, MAX_STEPS, MEMORY_LIMIT, Status, bound_held, check_memory

__all__ = [
    "ClosedLoopKernels",
    "RunSpec",
    "BatchResult",
    "simulate_batch",
    "kernels_for",
    "structure_key",
    "cache_dir",
    "plan_polynomial",
    "run_single",
    "unsupported_reason",
    "SUPPORTED",
    "STATUS_CODES",
]

#: What the compiled engine handles; anything else runs on scipy.
SUPPORTED = (
    "polynomial plans (straight line, polynomial, constrained; held after their end with hold=True), constant "
    "auxiliary references, constant disturbances"
)

#: Integrator status codes and their meaning, as ``"status: what happened"`` (from the one table,
#: :data:`hierflat.status.ENGINE_CODES`).
STATUS_CODES = {code: (f"{st.value}: {what}" if what else st.value) for code, (st, what) in ENGINE_CODES.items()}


# indices of the per-run statistics vector written by the kernels
_S_MAXOUT, _S_LASTOUT, _S_MAXREF, _S_LASTREF, _S_MAXTRK, _S_LASTTRK, _S_NSING, _S_TLAST = range(8)
STATS_INFO = 8  # (index of the state that diverged, its value, step size at underflow or step count)
_S_PEAKS = 11


def cache_dir() -> Path:
    """Folder of the compiled-kernel cache: ``$HIERFLAT_CACHE_DIR/kernels`` (default ``~/.cache/hierflat/kernels``).

    What is checked before anything in it is used is described in :mod:`hierflat._cache`.
    """
    from ._cache import cache_dir as _cache_dir

    return _cache_dir()


_LOOP = r"""
# Everything a run touches in its hot loop lives in one private float64 buffer B (work areas at the
# B_* offsets, then the run's parameter vector at P_*), and the kernels take B plus integer offsets:
# no arrays are passed between functions in the hot path, so no reference counts are touched there
# and parallel runs share no cache lines.

@njit(cache=True, error_model="numpy")
def _plan(t, B):
    # z and dz/dt of the polynomial plan at t (centred basis sigma = (t - centre) / half-width); after
    # P_TEND (the end of a plan built with hold=True; +inf otherwise) z(t_end) is held with dz/dt = 0
    nc = int(B[P_NC])
    hw = B[P_HW]
    held = t > B[P_TEND]
    sig = ((B[P_TEND] if held else t) - B[P_TC]) / hw
    for j in range(PZ):
        base = P_COEF + j * nc
        acc = 0.0
        dacc = 0.0
        for k in range(nc - 1, -1, -1):
            c = B[base + k]
            acc = acc * sig + c
            if k > 0:
                dacc = dacc * sig + k * c
        B[W_Z + j] = acc
        B[W_ZD + j] = 0.0 if held else dacc / hw


# --- the law (generated) ---

@njit(cache=True, error_model="numpy")
def _norm(B, e0, a0, b0, rtol, atol, ns):
    acc = 0.0
    for i in range(ns):
        sc_ = atol + rtol * max(abs(B[a0 + i]), abs(B[b0 + i]))
        q = B[e0 + i] / sc_
        acc += q * q
    return math.sqrt(acc / ns)


@njit(cache=True, error_model="numpy", inline="always")
def _record(tq, nout, oseg, nseg, breaks, offsets, B, src, ns, store, Y, W, UV, TT, O, XI, sing):
    # observe the state at B[src:] at output time tq (with the offset of its noise segment) and
    # store it; returns the segment index in force at tq
    while oseg + 1 < nseg and breaks[oseg + 1] <= tq:
        oseg += 1
    noisy = False
    for i in range(N):
        B[B_OFFO + i] = offsets[oseg, i]
        if offsets[oseg, i] != 0.0:
            noisy = True
    code = _observe(tq, B, src, ns, sing)
    if store:
        TT[nout] = tq
        for i in range(ns):
            Y[nout, i] = B[src + i]
        for j in range(M):
            W[nout, j] = np.nan if code else B[W_WEXT + j]
        for j in range(MABS):
            UV[nout, j] = np.nan if code else B[W_UV + j]
        for j in range(NOBS):
            O[nout, j] = B[B_OBS + j]
        if noisy:  # xi = T(x) of the true state (the law saw the measured one)
            design_Tin(B, src, P_DESIGN, B_DV2)
            for i in range(N):
                XI[nout, i] = B[B_DV2 + i]
        else:
            for i in range(N):
                XI[nout, i] = B[B_DV + i]
    return oseg


@njit(cache=True, error_model="numpy")
def _det_at(B, s0):
    # det D of the design's input map at the measured state B[s0:] + B[B_OFF:]
    for i in range(N):
        B[B_XM + i] = B[s0 + i] + B[B_OFF + i]
    design_Tin(B, B_XM, P_DESIGN, B_DV)
    return B[B_DV + N]


@njit(cache=True, error_model="numpy")
def _crossing(B, t, h, ns, g0, g1):
    # the singular-set crossing inside the accepted step (t, t + h), where det D changed sign from g0
    # (at t) to g1 (at t + h): Illinois (modified regula falsi) on det D along the dense output, to
    # a bracket of a few ulps of t.  Returns th in [0, 1]: the end of the final bracket on the
    # side of g0, so the kept trajectory never passes the crossing.
    a = 0.0
    b = 1.0
    ga = g0
    gb = g1
    side = 0
    tol = 4.0 * 2.220446049250313e-16 * max(1.0, abs(t) + h) / h
    for _ in range(200):
        if b - a <= tol:
            break
        c = b - gb * (b - a) / (gb - ga) if gb != ga else 0.5 * (a + b)
        if not (a < c < b):
            c = 0.5 * (a + b)
        _dense(B, t, h, c, ns, B_YT)
        gc = _det_at(B, B_YT)
        if gc == 0.0:
            return c
        if (gc > 0.0) == (ga > 0.0):
            a = c
            ga = gc
            if side == -1:
                gb *= 0.5
            side = -1
        else:
            b = c
            gb = gc
            if side == 1:
                ga *= 0.5
            side = 1
    return a


@njit(cache=True, error_model="numpy")
def _run(ns, y0, breaks, nseg, offsets, t_out, rtol, atol, max_step, div_limit, prm, Y, W, UV, TT, O, XI, store, st,
         xl):
    # Dormand-Prince 5(4) with dense output over the noise segments of one run.
    # Returns (status, t_reached, outputs_written, rhs_evaluations) with the status codes of
    # hierflat.status.ENGINE_CODES: 0 ok, 1 a stage on the singular set, 2 diverged, 3 step size
    # underflow, 4 the singular set was crossed (located; the last output is the crossing),
    # 5 too many steps.  st[S_INFO:] holds (state index, its value, step size or step count).
    B = np.zeros(P_BASE + prm.size + 16)  # 16: padding, as B_PAD
    for i in range(prm.size):
        B[P_BASE + i] = prm[i]
    for i in range(ns):
        B[B_Y + i] = y0[i]
    B[B_ST + S_INFO] = -1.0
    B[B_ST + S_INFO + 1] = np.nan
    B[B_ST + S_INFO + 2] = np.nan
    nfev = 0
    nout = 0
    t = breaks[0]
    nt = t_out.size
    t_rec = -np.inf  # time of the last output written
    oseg = 0  # segment of the offset in force at the next output time: last break <= t_out
    while nout < nt and t_out[nout] <= t:
        oseg = _record(t_out[nout], nout, oseg, nseg, breaks, offsets, B, B_Y, ns, store, Y, W, UV, TT, O, XI, False)
        t_rec = t_out[nout]
        nout += 1
    h = 0.0
    det_prev = 0.0  # sign of det D along the accepted steps: a change means the singular set was crossed
    status = 0
    for seg in range(nseg):
        tb = breaks[seg + 1]
        for i in range(N):
            B[B_OFF + i] = offsets[seg, i]
        if _rhs(t, B, B_Y, B_K):
            status = 1
            break
        nfev += 1
        det_seg = B[B_DV + N]
        if det_prev != 0.0 and det_seg * det_prev < 0.0:
            # the measured state jumped across the singular set at this noise sample instant
            if t_rec < t:
                oseg = _record(t, nout, oseg, nseg, breaks, offsets, B, B_Y, ns, store, Y, W, UV, TT, O, XI, True)
                nout += 1
            status = 4
            break
        det_prev = det_seg
        if h <= 0.0:  # initial step (Hairer & Wanner, II.4)
            d0 = _norm(B, B_Y, B_Y, B_Y, rtol, atol, ns)
            d1 = _norm(B, B_K, B_Y, B_Y, rtol, atol, ns)
            h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5 or not (d0 < np.inf and d1 < np.inf)) else 0.01 * d0 / d1
            h0 = min(h0, tb - t)
            for i in range(ns):
                B[B_YT + i] = B[B_Y + i] + h0 * B[B_K + i]
            if _rhs(t + h0, B, B_YT, B_K + NSM):
                status = 1
                break
            nfev += 1
            for i in range(ns):
                B[B_ERR + i] = (B[B_K + NSM + i] - B[B_K + i]) / h0
            d2 = _norm(B, B_ERR, B_Y, B_Y, rtol, atol, ns)
            mx = max(d1, d2)
            h1 = max(1e-6, h0 * 1e-3) if (mx <= 1e-15 or not (mx < np.inf)) else (0.01 / mx) ** 0.2
            h = min(100.0 * h0, h1)
        steps = 0
        while t < tb:
            steps += 1
            if steps > MAX_STEPS:
                status = 5
                B[B_ST + S_INFO + 2] = steps - 1
                break
            h = min(h, max_step)
            h_prop = h
            last = False
            if t + h >= tb - 1e-12 * max(1.0, abs(tb)):
                h = tb - t
                last = True
            # the new stages of the pair (FSAL: the first is the last stage of the previous step); the
            # last one is evaluated at the new solution, which it leaves in B_YT
            st_ = _stages(t, h, B, ns)
            for i in range(ns):
                B[B_YN + i] = B[B_YT + i]
            nfev += TAB_S - 1
            if st_ > 0:
                # a stage hit the singular set: retry smaller, give up below a tiny step
                if h < 1e-10 * max(1.0, abs(t)):
                    status = 1
                    break
                h *= 0.25
                continue
            det_new = B[B_DV + N]  # the last stage was evaluated at (t + h, ynew)
            _error(h, B, ns)
            en = _norm(B, B_ERR, B_Y, B_YN, rtol, atol, ns)
            if not (en == en):  # NaN: some stage or the new state is not finite
                # a trial stage may leave the model's domain (sqrt, log, cbrt of a negative number) although the
                # solution does not: retry smaller, and call it divergence only when a tiny step still fails
                if h >= 1e-10 * max(1.0, abs(t)):
                    h *= 0.25
                    continue
                status = 2
                for i in range(ns):
                    if not (abs(B[B_YN + i]) < np.inf):
                        B[B_ST + S_INFO] = i
                        B[B_ST + S_INFO + 1] = B[B_YN + i]
                        break
                break
            if en <= 1.0:
                tnew = tb if last else t + h
                bad = -1
                for i in range(ns):
                    if not (abs(B[B_YN + i]) < div_limit):
                        bad = i
                        break
                tend = tnew
                cross = bad < 0 and det_new * det_prev < 0.0
                if cross:  # locate the crossing on the dense output; the run ends there
                    th = _crossing(B, t, h, ns, det_prev, det_new)
                    tend = t + th * h
                    if tend > tnew:
                        tend = tnew
                # dense output (Hairer's contd5) for the requested times in (t, tend]
                while nout < nt and (t_out[nout] < tend or (not cross and t_out[nout] <= tend)):
                    tq = t_out[nout]
                    _dense(B, t, h, (tq - t) / h, ns, B_YT)
                    oseg = _record(tq, nout, oseg, nseg, breaks, offsets, B, B_YT, ns, store, Y, W, UV, TT,
                                   O, XI, False)
                    t_rec = tq
                    nout += 1
                if cross:
                    _dense(B, t, h, (tend - t) / h, ns, B_YT)
                    if tend > t_rec:  # (a crossing at the step's start: that output is the crossing)
                        oseg = _record(tend, nout, oseg, nseg, breaks, offsets, B, B_YT, ns, store, Y, W, UV, TT,
                                       O, XI, True)
                        nout += 1
                    for i in range(ns):
                        B[B_Y + i] = B[B_YT + i]
                    t = tend
                    status = 4
                    break
                for i in range(ns):
                    B[B_Y + i] = B[B_YN + i]
                    B[B_K + i] = B[B_K + (TAB_S - 1) * NSM + i]
                t = tnew
                if bad >= 0:
                    status = 2
                    B[B_ST + S_INFO] = bad
                    B[B_ST + S_INFO + 1] = B[B_YN + bad]
                    break
                det_prev = det_new
                fac = 0.9 * en**TAB_EXP if en > 0.0 else 10.0
                h = h * min(10.0, max(0.2, fac))
                if last:  # the step was cut to land on the segment end: keep the proposal
                    h = max(h, h_prop)
            else:
                h = h * max(0.2, 0.9 * en**TAB_EXP)
                if h < 1e-14 * max(1.0, abs(t)):
                    status = 3
                    B[B_ST + S_INFO + 2] = h
                    break
        if status:
            break
    for i in range(st.size):
        st[i] = B[B_ST + i]
    for i in range(ns):
        xl[i] = B[B_XL + i]
    return status, t, nout, nfev


@njit(cache=True, error_model="numpy")
def integrate(ns, y0, breaks, offsets, t_out, rtol, atol, max_step, div_limit, prm, Y, W, UV, TT, O, XI, st, xl):
    # one run, trajectory stored: (status, t_reached, outputs_written, rhs_evaluations); Y, W, UV
    # and the output times TT have room for one sample more than t_out (a located crossing)
    store = Y.shape[0] > 0  # a run-time flag, so that one compiled _run serves both entry points
    return _run(ns, y0, breaks, offsets.shape[0], offsets, t_out, rtol, atol, max_step, div_limit, prm,
                Y, W, UV, TT, O, XI, store, st, xl)


@njit(cache=True, parallel=True, error_model="numpy")
def integrate_batch(NS, Y0, BRK, NSEG, OFFS, t_out, rtol, atol, max_step, div_limit, PRM, CODE, TSTOP, NOUT,
                    NFEV, ST, XL):
    # many runs of this structure, in parallel over runs; only the statistics are kept
    for r in prange(Y0.shape[0]):
        Yd = np.empty((0, Y0.shape[1]))
        Wd = np.empty((0, M))
        Ud = np.empty((0, MABS))
        Td = np.empty(0)
        Od = np.empty((0, NOBS))
        Xd = np.empty((0, N))
        c, tr, no, nf = _run(NS[r], Y0[r], BRK[r], NSEG[r], OFFS[r], t_out, rtol, atol, max_step, div_limit,
                             PRM[r], Yd, Wd, Ud, Td, Od, Xd, Yd.shape[0] > 0, ST[r], XL[r])
        CODE[r] = c
        TSTOP[r] = tr
        NOUT[r] = no
        NFEV[r] = nf
"""


def _array_literal(a) -> str:
    return "np.array([" + ", ".join(str(int(v)) for v in a) + "], dtype=np.int64)"


_ARG_RE = re.compile(r"\b_x(\d+)\[(\d+)\]")
_OUT_RE = re.compile(r"^(\s+)out\[(\d+)\] = ", re.MULTILINE)


def _buffer_kernel(source: str) -> str:
    """Rewrite a :func:`~hierflat.codegen.kernel_source` kernel to read and write the run buffer ``B``.

    ``def f(_x0, _x1, out)`` with ``_x0[i]`` and ``out[k] = ...`` becomes
    ``def f(B, _x0, _x1, out)`` with ``B[_x0 + i]`` and ``B[out + k] = ...``:
    the arguments are offsets into ``B``.
    """
    head, body = source.split("\n", 1)
    if not head.startswith("def ") or "(" not in head:
        raise ValueError(f"unexpected kernel source header {head!r}")
    name, args = head[4:].split("(", 1)
    head = f"def {name}(B, {args}"
    body = _ARG_RE.sub(lambda mo: f"B[_x{mo.group(1)} + {mo.group(2)}]", body)
    body = _OUT_RE.sub(lambda mo: f"{mo.group(1)}B[out + {mo.group(2)}] = ", body)
    if re.search(r"\bout\[|\b_x\d+\[", body):
        raise ValueError(f"kernel {name}: unexpected use of its arguments; cannot place it in the run buffer")
    return head + "\n" + body


@dataclass(frozen=True)
class _Layout:
    """Sizes of the structure and the offsets of the parameter vector and the run buffer."""

    n: int
    m: int
    nabs: int  # controller states (xi_d of the three-level hierarchy)
    mabs: int
    pz: int
    ny: int
    prm: dict  # name -> offset in the parameter vector
    buf: dict  # name -> offset in the run buffer (P_BASE: where the parameter vector starts)
    nprm: int  # parameters before the plan coefficients
    nstats: int
    nobs: int  # the observation vector: y, eta, y_d, figures
    law: object  # the description's LawLayout


def _layout(n, m, nc, mabs, pz, ny, law, stages: int = 7, n_plant: int = 0, n_design: int = 0) -> _Layout:
    sizes = [("LAW", law.n_params), ("PLANT", n_plant), ("DESIGN", n_design), ("DIST", m), ("TC", 1), ("HW", 1),
             ("STOL", 1), ("TEND", 1), ("NC", 1)]  # fmt: skip
    prm, k = {}, 0
    for name, size in sizes:
        prm[name] = k
        k += size
    prm["COEF"] = k
    nvals = 1 + 2 * m * m + m
    ns = n + nc
    nstats = _S_PEAKS + m + n
    regions = [
        ("B_PAD", 16),  # keeps the hot start of a run's buffer off the cache lines of its neighbours
        ("B_XM", n), ("B_DV", n + nvals), ("B_DV2", n + nvals), ("B_WP", m), ("B_HO", ny),
        ("W_Z", pz), ("W_ZD", pz), ("W_UV", mabs), ("W_WEXT", m), ("W_DC", nc), ("B_OBS", law.n_observe),
        ("B_OFF", n), ("B_OFFO", n), ("B_Y", ns), ("B_YN", ns), ("B_YT", ns),
        ("B_K", stages * ns),
        ("B_ERR", ns), ("B_ST", nstats), ("B_XL", ns),
    ]  # fmt: skip
    buf, w = {}, 0
    for name, size in regions:
        buf[name] = w
        w += size
    buf["P_BASE"] = w
    buf["NSM"] = ns
    return _Layout(n, m, nc, mabs, pz, ny, prm, buf, k, nstats, law.n_observe, law)


def split_at_plan_end(breaks: np.ndarray, offsets: np.ndarray, plan) -> tuple[np.ndarray, np.ndarray]:
    """The segments of a run, with one more break where a held plan ends inside it.

    A plan built with ``hold=True`` keeps z(tf) after tf: its derivative jumps there, so the
    integrator restarts at tf (as it does at a noise sample) instead of stepping over the corner.
    """
    tend = float(plan.tf)
    if not getattr(plan, "hold", False) or not (breaks[0] < tend < breaks[-1]) or np.any(breaks == tend):
        return breaks, offsets
    k = int(np.searchsorted(breaks, tend))  # breaks[k - 1] < tend < breaks[k]: inside segment k - 1
    return np.insert(breaks, k, tend), np.insert(offsets, k, offsets[k - 1], axis=0)


def model_parameters(system) -> list:
    """A model's parameter symbols in a fixed order (by name): the order of their values at run time."""
    return sorted(system.params, key=str)


def _plant_feed(lin, plant) -> tuple[np.ndarray, np.ndarray]:
    """For each plant input: -1 (the command reaches it) or its prolongation chain's first and last states."""
    src = np.full(plant.m, -1)
    ends = np.full(plant.m, -1)
    k = plant.n
    for j, w in enumerate(plant.input_names):
        kj = dict(lin.prolongation).get(w, 0)
        if kj:
            src[j], ends[j] = k, k + kj - 1
            k += kj
    if k != lin.n:
        raise ValueError(f"the plant prolonged as the design has {k} states, the design {lin.n}")
    return src, ends


def _module_source(lin, plant, desc, pz: int, tableau=None) -> tuple[str, _Layout]:
    from .sim.emit_integrator import integrator_source
    from .sim.emit_numba import law_layout, law_source
    from .sim.tableau import DOPRI5

    tableau = DOPRI5 if tableau is None else tableau

    ext = lin.extended_system
    n, m = ext.n, ext.m
    # the models' parameter values are run-time data (P_PLANT, P_DESIGN): changing one never recompiles
    pp, dp = model_parameters(plant), model_parameters(ext)
    plant_src, _ = kernel_source(plant.rhs, [plant.states, plant.inputs, pp], name="plant_f")
    h_src, _ = kernel_source(list(plant.outputs), [plant.states, pp], name="plant_h")
    tin_src, _ = kernel_source(list(lin.T_expr) + list(lin._input_exprs), [ext.states, dp], name="design_Tin")
    src, ends = _plant_feed(lin, plant)
    law = law_layout(desc, plant.p)
    lay = _layout(n, m, desc.n_states, law.mabs, pz, plant.p, law, tableau.stages, len(pp), len(dp))
    consts = {
        "N": n,
        "M": m,
        "MABS": lay.mabs,
        "PZ": pz,
        "NOBS": lay.nobs,
        "S_INFO": STATS_INFO,
        "S_PEAKS": _S_PEAKS,
        "MAX_STEPS": MAX_STEPS,
    }
    lines = [
        "# generated by hierflat.engine: closed-loop kernels for",
        # names are user text: ascii() escapes newlines (and everything else), so they stay one comment line
        f"#   design: {ascii(str(lin.system.name))} {ascii(dict(lin.prolongation))}; plant: {ascii(str(plant.name))}",
        "import math",
        "import numpy as np",
        "from numba import njit, prange",
        "",
    ]
    lines += [f"{k_} = {v_}" for k_, v_ in consts.items()]
    lines += [f"{k_} = {v_}" for k_, v_ in lay.buf.items()]
    lines += [f"P_{k_} = P_BASE + {v_}" for k_, v_ in lay.prm.items()]
    lines.append("")
    for ksrc in (plant_src, h_src, tin_src):
        lines.append('@njit(cache=True, error_model="numpy")')
        lines.append(_buffer_kernel(ksrc))
    head, tail = _LOOP.split("# --- the law (generated) ---\n")
    law_text = law_source(desc, law, n=n, m=m, src=src, ends=ends)
    return "\n".join(lines) + head + law_text + integrator_source(tableau) + tail, lay


def _load(source: str):
    """The compiled module generated as ``source``, through the verified kernel cache (:mod:`hierflat._cache`).

    The module is executed from ``source`` itself (never from a bytecode file), numba caches its kernels
    in a private folder it checks file by file, and an unusable cache means an in-memory compile with a
    :class:`~hierflat._cache.CacheWarning`, never an error.
    """
    from ._cache import load_module

    return load_module(source)


# --------------------------------------------------------------------------- plans
def _plan_polynomial(plan, max_degree: int = 40):
    t0, tf = float(plan.t0), float(plan.tf)
    tc, hw = 0.5 * (t0 + tf), 0.5 * (tf - t0)
    z0 = np.atleast_1d(np.asarray(plan.z(tc), dtype=float))
    p = z0.size
    coef = None
    deriv = getattr(plan, "derivatives", None)
    if deriv is not None:
        try:
            d = np.asarray(deriv(tc, max_degree), dtype=float).reshape(max_degree + 1, p)
        except (TypeError, ValueError):  # a plan without high-order derivatives
            d = None
        if d is not None:
            k = np.arange(max_degree + 1)
            fact = np.cumprod(np.concatenate([[1.0], np.arange(1, max_degree + 1)]))
            coef = (d * (hw**k / fact)[:, None]).T
            nz = np.nonzero(np.any(np.abs(coef) > 0, axis=0))[0]
            coef = coef[:, : (nz[-1] + 1 if nz.size else 1)]
    if coef is None:
        coef = np.stack([z0, np.atleast_1d(np.asarray(plan.v(tc), dtype=float)) * hw], axis=1)
    P = np.polynomial.polynomial
    ts = t0 + (tf - t0) * np.array([0.0, 0.13, 0.37, 0.5, 0.71, 0.94, 1.0])
    try:
        refs = np.asarray(plan.z(ts), dtype=float).reshape(ts.size, p)
        drefs = np.asarray(plan.v(ts), dtype=float).reshape(ts.size, p)
    except (TypeError, ValueError):
        refs = np.array([np.atleast_1d(np.asarray(plan.z(t), dtype=float)) for t in ts])
        drefs = np.array([np.atleast_1d(np.asarray(plan.v(t), dtype=float)) for t in ts])
    sig = (ts - tc) / hw
    vals = P.polyval(sig, coef.T).T  # (len(ts), p)
    dvals = (P.polyval(sig, P.polyder(coef.T)).T / hw) if coef.shape[1] > 1 else np.zeros_like(drefs)
    for ref, val, dref, dval in zip(refs, vals, drefs, dvals):
        if not np.allclose(val, ref, rtol=1e-9, atol=1e-9 * (1 + np.max(np.abs(ref)))):
            return None
        if not np.allclose(dval, dref, rtol=1e-8, atol=1e-8 * (1 + np.max(np.abs(dref)))):
            return None
    coef = np.ascontiguousarray(coef)
    coef.setflags(write=False)
    return tc, hw, coef


def plan_polynomial(plan, max_degree: int = 40):
    """A polynomial plan as ``(centre, half_width, coefficients)``, or None if it is not polynomial.

    ``z(t) = Σ_k c_k σ^k`` with ``σ = (t − centre) / half_width`` on the plan's
    interval (well conditioned for high degrees).  The coefficients come from
    the plan's exact derivatives at the centre and are checked against
    ``plan.z`` and ``plan.v`` at several times.

    Examples
    --------
    >>> from hierflat.planning import straight_line
    >>> tc, hw, c = plan_polynomial(straight_line([0.0], [2.0], 0.0, 2.0))
    >>> tc, hw, c.tolist()
    (1.0, 1.0, [[1.0, 1.0]])
    """
    return _plan_polynomial(plan, max_degree)


def _controller_plan(controller):
    """plan_polynomial of a controller's plan, memoized on its linearization while the plan lives."""
    plan = controller.plan
    return memoize_on(controller.linearization, "plan_polynomial", plan, lambda: _plan_polynomial(plan))


# --------------------------------------------------------------------------- kernels
@dataclass(frozen=True, eq=False)
class ClosedLoopKernels:
    """The compiled module for one (design, plant, layout) structure and how to feed it.

    Attributes
    ----------
    module : module
        The generated, numba-compiled module (``integrate``, ``integrate_batch``).
    source : str
        Its source (what the cache is keyed on).
    sizes : _Layout
        Dimensions and the offsets of the parameter vector.
    """

    module: object
    source: str
    sizes: _Layout
    model_values: np.ndarray = None  # the plant's, then the design's parameter values (model_parameters order)

    def parameters(self, controller, disturbance=None) -> np.ndarray:
        """The flat parameter vector of one run: the law's numbers, disturbance, plan (see :func:`_layout`)."""
        lay = self.sizes
        desc = _description(controller)
        poly = _controller_plan(controller)
        if poly is None:
            raise ValueError(
                "the compiled engine needs a polynomial plan (straight line, polynomial, constrained); "
                "use simulate(..., method='RK45') for this plan"
            )
        tc, hw, coef = poly
        nc = coef.shape[1]
        prm = np.zeros(lay.nprm + lay.pz * nc)
        o = lay.prm
        law = desc.parameters()
        if law.size != lay.law.n_params:
            raise ValueError(f"engine: the law has {law.size} parameters, the kernels {lay.law.n_params}")
        prm[o["LAW"] : o["LAW"] + law.size] = law
        if self.model_values is not None and self.model_values.size:
            prm[o["PLANT"] : o["PLANT"] + self.model_values.size] = self.model_values
        if disturbance is not None:
            d = np.asarray(disturbance, dtype=float).ravel()
            if d.shape != (lay.m,) or not np.all(np.isfinite(d)):
                raise ValueError(f"disturbance must be {lay.m} finite numbers (one per plant input)")
            prm[o["DIST"] : o["DIST"] + lay.m] = d
        prm[o["TC"]] = tc
        prm[o["HW"]] = hw
        prm[o["STOL"]] = controller.linearization.singular_tol
        plan = controller.plan
        prm[o["TEND"]] = float(plan.tf) if getattr(plan, "hold", False) else np.inf
        prm[o["NC"]] = nc
        prm[o["COEF"] :] = coef.ravel()
        return prm

    @property
    def n_stats(self) -> int:
        return self.sizes.nstats


#: The Runge–Kutta pairs the compiled engine runs (lower-case names of :data:`hierflat.sim.tableau.TABLEAUS`).
COMPILED_INTEGRATORS = ("dopri5", "tsit5")

INTEGRATOR_NAMES = {"dopri5": "Dormand-Prince 5(4)", "tsit5": "Tsitouras 5(4)"}

#: The compiled engine's default pair.
DEFAULT_INTEGRATOR = "tsit5"


def check_integrator(name):
    """The :class:`~hierflat.sim.tableau.ButcherTableau` of a compiled integrator's name (else a ValueError)."""
    from .sim.tableau import TABLEAUS

    if not isinstance(name, str) or name.lower() not in COMPILED_INTEGRATORS:
        raise ValueError(
            f"integrator must be one of {list(COMPILED_INTEGRATORS)} (the compiled engine's Runge-Kutta pairs), "
            f"got {name!r}; for DOP853 or an implicit method use simulate(..., method='DOP853' or 'Radau')"
        )
    return TABLEAUS[name.upper()]


def _description(controller):
    """``controller.describe()``, memoized on its linearization while the controller lives."""
    return memoize_on(controller.linearization, "description", controller, controller.describe)


def structure_key(controller, plant) -> tuple:
    """What decides the generated code: runs with equal keys share one compiled batch."""
    ab = controller.simulation_function.abstraction
    lin = controller.linearization
    return (id(lin), plant.fingerprint, _description(controller).structure(), ab.p)


def kernels_for(controller, plant, integrator: str = DEFAULT_INTEGRATOR) -> ClosedLoopKernels:
    """Generate (or fetch from the cache) the compiled closed loop for ``controller`` on ``plant``.

    The code depends on the structure only (the model, the law's operations and the
    zero patterns of its matrices) and on the integrator (a name of
    :data:`COMPILED_INTEGRATORS`); gains, λ, plan and disturbance are run-time data.

    Examples
    --------
    >>> kern = kernels_for(controller, plant)               # doctest: +SKIP
    >>> kern.parameters(controller).shape                   # doctest: +SKIP
    (33,)
    """
    ab = controller.simulation_function.abstraction
    lin = controller.linearization
    desc = _description(controller)
    tableau = check_integrator(integrator)
    key = ("kernels", plant.fingerprint, desc.structure(), ab.p, tableau.name)
    hit = lin._engine_memo.get(key)
    if hit is not None:
        return hit
    source, lay = _module_source(lin, plant, desc, ab.p, tableau)
    ext = lin.extended_system
    values = [float(plant.params[s]) for s in model_parameters(plant)] + [
        float(ext.params[s]) for s in model_parameters(ext)
    ]
    kern = ClosedLoopKernels(_load(source), source, lay, np.array(values, dtype=float))
    lin._engine_memo[key] = kern
    return kern


def unsupported_reason(controller, disturbance, t_end: float | None = None) -> str | None:
    """Why the compiled engine cannot run this scenario (None if it can)."""
    if not isinstance(controller, (TwoLevelController, ThreeLevelController)):
        return f"a controller of class {type(controller).__name__} (it runs the two hierarchies of Figs. 1 and 2)"
    if disturbance is not None and callable(disturbance):
        return "a time-varying (callable) disturbance"
    for loop in controller.auxiliary.values():
        if callable(loop.reference):
            return "a time-varying auxiliary reference"
    if t_end is not None and t_end > float(controller.plan.tf) and not getattr(controller.plan, "hold", False):
        return "a plan evaluated beyond its end time"
    if _controller_plan(controller) is None:
        return "a plan that is not polynomial"
    try:
        import numba  # noqa: F401
    except ImportError:  # pragma: no cover - numba is a dependency
        return "numba is not installed"
    if controller.simulation_function.abstraction.H.shape[0] != len(controller.layout.abstracted):
        return "an abstraction whose output η does not match the abstracted outputs one to one"
    return None


# --------------------------------------------------------------------------- one run (used by simulate)
def run_single(kern: ClosedLoopKernels, prm, y0, breaks, offsets, times, rtol, atol, max_step, div_limit):
    """Integrate one run and keep its trajectory: ``(code, t_stop, nfev, T, S, W, UV, stats, O, XI)``.

    ``code`` is one of :data:`hierflat.status.ENGINE_CODES`.  ``T`` holds the
    output times reached: those of ``times`` up to ``t_stop`` and, when the
    run crossed the singular set (code 4), the located crossing as its last
    entry (equal to ``t_stop``).  ``S`` holds the integrator state there
    (extended plant state, then ξ_d for the three-level hierarchy); ``W`` the
    commands (NaN where singular, and at a crossing), ``UV`` the interface
    output; ``O`` the observation vector (y, η, y_d, the three figures of
    merit; NaN where a figure does not apply) and ``XI`` ξ = T(x) of the true
    state.
    """
    lay = kern.sizes
    y0 = np.ascontiguousarray(y0, dtype=float)
    ns = y0.size
    nt = times.size + 1  # room for a located crossing
    Y = np.empty((nt, ns))
    W = np.empty((nt, lay.m))
    UV = np.empty((nt, lay.mabs))
    TT = np.empty(nt)
    O = np.empty((nt, lay.nobs))
    XI = np.empty((nt, lay.n))
    st = np.zeros(kern.n_stats)
    xl = np.zeros(ns)
    code, t_stop, nout, nfev = kern.module.integrate(
        ns,
        y0,
        np.ascontiguousarray(breaks, dtype=float),
        np.ascontiguousarray(offsets, dtype=float),
        np.ascontiguousarray(times, dtype=float),
        float(rtol),
        float(atol),
        float(min(max_step, 1e300)),
        float(div_limit),
        prm,
        Y,
        W,
        UV,
        TT,
        O,
        XI,
        st,
        xl,
    )
    for a in (Y, W, UV, TT, O, XI):  # what a Result views: nothing writes to it any more
        a.setflags(write=False)
    return int(code), float(t_stop), int(nfev), TT[:nout], Y[:nout], W[:nout], UV[:nout], st, O[:nout], XI[:nout]


# --------------------------------------------------------------------------- batches
@dataclass(frozen=True, eq=False)
class RunSpec:
    """One run of a batch: a controller, a start state and what disturbs it.

    Parameters
    ----------
    controller : TwoLevelController or ThreeLevelController
        All runs of a batch must share one model structure (the same design
        linearization, plant and abstracted outputs); gains, λ, plan and
        architecture may differ.
    x0 : array_like
        Extended start state (plant states, then compensator states).
    noise : ConstantBias, UniformNoise, GaussianNoise or None
    disturbance : array (m,) or None
        Constant input disturbance.

    Examples
    --------
    >>> runs = [RunSpec(ctl, x0, noise=ConstantBias(a)) for a in (0.0, 0.1)]   # doctest: +SKIP
    """

    controller: object
    x0: object
    noise: object = None
    disturbance: object = None


def _ro(a):
    arr = np.array(a)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class BatchResult:
    """Outcome of :func:`simulate_batch`: one entry per run, in the order given.

    The figures of merit are those of :class:`~hierflat.simulation.Result`,
    evaluated inside the compiled kernel at the same output times (default
    100 per unit time): ``max_output_error[i]`` equals
    ``simulate(...).max_output_error`` of run ``i``, and so on.  Arrays are
    read-only; NaN where a quantity does not apply (three-level errors of a
    two-level run) or where a run stopped before its first output.

    Attributes
    ----------
    status : tuple of Status
    message : tuple of str
    t_stop : (R,) ndarray
        Time the integration reached.
    t_final : (R,) ndarray
        The last output time reached (``Result.t[-1]``).
    x_final : (R, n) ndarray
        Extended plant state at ``t_final`` (``Result.x[-1]``).
    xi_d_final : (R, n_abs) ndarray
        ξ_d at ``t_final`` (three-level; NaN otherwise).
    max_output_error, final_output_error : (R,) ndarray
        ‖y − η‖ over the abstracted outputs.
    max_reference_error, max_tracking_error, final_tracking_error : (R,) ndarray
        Three-level: ‖y_d − η‖ and ‖y − y_d‖.
    bound : (R,) ndarray
        Bound (7) of each run, as computed by :func:`~hierflat.simulation.simulate`.
    bound_held : (R,) bool ndarray
        As ``Result.bound_held`` (the one rule, :func:`hierflat.status.bound_held`):
        True only for a run that finished (status ``ok``) with the bounded error
        below the bound at every output time.
    peak_inputs : (R, m) ndarray
        max |w_j| of the inputs reaching the plant, over the output times.
    peak_states : (R, n) ndarray
        max |x_i| of the extended plant state, over the output times.
    singular_outputs : (R,) ndarray of int
        Output times at which the input map was singular (commands NaN there).
    rhs_evaluations : (R,) ndarray of int
    architecture : tuple of str
    state_names, input_names : tuple of str
    method : str
    wall_time : float
        Seconds for the whole call (preparation included).
    integration_time : float
        Seconds spent in the compiled kernels.
    bound_initial, bound_gamma : (R,) ndarray
        The two terms of bound (7): V(z0, ξ0) and γ(‖v‖∞) (as in ``Result``).
    """

    status: tuple
    message: tuple
    t_stop: np.ndarray
    t_final: np.ndarray
    x_final: np.ndarray
    xi_d_final: np.ndarray
    max_output_error: np.ndarray
    final_output_error: np.ndarray
    max_reference_error: np.ndarray
    max_tracking_error: np.ndarray
    final_tracking_error: np.ndarray
    bound: np.ndarray
    bound_held: np.ndarray
    peak_inputs: np.ndarray
    peak_states: np.ndarray
    singular_outputs: np.ndarray
    rhs_evaluations: np.ndarray
    architecture: tuple
    state_names: tuple
    input_names: tuple
    method: str
    wall_time: float = 0.0
    integration_time: float = 0.0
    bound_initial: np.ndarray | None = None
    bound_gamma: np.ndarray | None = None

    def __post_init__(self):
        for k in ("t_stop", "t_final", "x_final", "xi_d_final", "max_output_error", "final_output_error",
                  "max_reference_error", "max_tracking_error", "final_tracking_error", "bound", "bound_held",
                  "peak_inputs", "peak_states", "singular_outputs", "rhs_evaluations"):  # fmt: skip
            object.__setattr__(self, k, _ro(getattr(self, k)))
        for k in ("bound_initial", "bound_gamma"):
            v = getattr(self, k)
            object.__setattr__(self, k, _ro(np.full(len(self.status), np.nan) if v is None else np.asarray(v, float)))

    def __len__(self) -> int:
        return len(self.status)

    @property
    def ok(self) -> np.ndarray:
        """True for the runs that reached the end of t_span."""
        return np.array([s is Status.OK for s in self.status], dtype=bool)

    def to_pandas(self):
        """A ``pandas.DataFrame`` with one row per run."""
        import pandas as pd

        cols = {
            "status": [s.value for s in self.status],
            "message": list(self.message),
            "architecture": list(self.architecture),
            "t_stop": self.t_stop,
            "max_output_error": self.max_output_error,
            "final_output_error": self.final_output_error,
            "max_reference_error": self.max_reference_error,
            "max_tracking_error": self.max_tracking_error,
            "bound": self.bound,
            "bound_held": self.bound_held,
            "bound_initial": self.bound_initial,
            "bound_gamma": self.bound_gamma,
            "rhs_evaluations": self.rhs_evaluations,
        }
        for j, nm in enumerate(self.input_names):
            cols[f"peak_{nm}"] = self.peak_inputs[:, j]
        for i, nm in enumerate(self.state_names):
            cols[f"peak_abs_{nm}"] = self.peak_states[:, i]
        return pd.DataFrame(cols)


def _output_times(t_eval, t0: float, tf: float, memory_limit: float | None = None) -> np.ndarray:
    return output_times(t_eval, t0, tf, 8.0, memory_limit)


def simulate_batch(
    plant,
    runs: Sequence[RunSpec],
    t_span: tuple[float, float],
    *,
    t_eval=None,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    noise_on_compensator: bool = False,
    divergence_limit: float = 1e6,
    max_step: float | None = math.inf,
    threads: int | None = None,
    chunk_size: int | None = None,
    memory_limit: float = MEMORY_LIMIT,
    integrator: str = DEFAULT_INTEGRATOR,
) -> BatchResult:
    """Integrate many runs of one model structure in one compiled, parallel call.

    Every run is integrated by the same Dormand–Prince 5(4) as
    :func:`~hierflat.simulation.simulate` (method ``"compiled"``), so run
    ``i`` gives the numbers ``simulate(plant, runs[i].controller, runs[i].x0,
    t_span, noise=..., ...)`` gives, without the trajectories: errors, bound
    (7), peaks and status are evaluated inside the kernel at the output times.

    Parameters
    ----------
    plant : ControlAffineSystem
        The true plant, shared by all runs.
    runs : sequence of RunSpec
        The runs; their controllers must share one design linearization and
        layout (see :func:`structure_key`).  Gains, λ, plan, architecture,
        start state, noise and disturbance may differ.
    t_span : (t0, tf)
    t_eval : int or array, optional
        Output times at which errors and peaks are evaluated (as for
        :func:`~hierflat.simulation.simulate`; default 100 per unit time).
    rtol, atol, noise_on_compensator, divergence_limit, max_step
        As for :func:`~hierflat.simulation.simulate` (checked the same way,
        :func:`hierflat.status.check_solver_options`).
    threads : int, optional
        Number of threads (default: numba's, usually all cores).
    integrator : str
        The Runge–Kutta pair, one of :data:`COMPILED_INTEGRATORS` (as for
        :func:`~hierflat.simulation.simulate`).
    chunk_size : int, optional
        Runs per kernel call (default: sized so the noise offsets of a chunk
        take at most about 32 MB).
    memory_limit : float
        Bytes the noise schedules of all runs together may take (default
        :data:`hierflat.status.MEMORY_LIMIT`, 2 GiB); more is refused with the
        number needed.

    Returns
    -------
    BatchResult
        Statuses as for :func:`~hierflat.simulation.simulate`:
        :class:`hierflat.status.Status`.

    Raises
    ------
    ValueError
        Runs of different structures, a scenario the compiled engine does not
        support (see :data:`SUPPORTED`), bad dimensions, bad solver options, or
        noise schedules above ``memory_limit``.

    Examples
    --------
    >>> from hierflat.noise import ConstantBias
    >>> runs = [RunSpec(ctl, x0, noise=ConstantBias(a)) for a in np.linspace(0, 0.5, 100)]  # doctest: +SKIP
    >>> out = simulate_batch(plant, runs, (0.0, 20.0))                                       # doctest: +SKIP
    >>> out.max_output_error.shape                                                             # doctest: +SKIP
    (100,)
    """
    wall0 = time.perf_counter()
    from .noise import noise_schedule, schedule_bytes
    from .status import SolverOptions, check_solver_options, check_step_budget

    runs = list(runs)
    if not runs:
        raise ValueError("runs is empty; give at least one RunSpec")
    for i, r in enumerate(runs):
        if not isinstance(r, RunSpec):
            raise TypeError(
                f"runs[{i}] must be a RunSpec(controller, x0, noise=None, disturbance=None), got {type(r).__name__}"
            )
    opts = check_solver_options(rtol, atol, max_step, divergence_limit)
    first = runs[0].controller
    lin = first.linearization
    x0s, t0, tf = [], None, None
    skey = None
    for i, r in enumerate(runs):
        try:
            x0, t0, tf = check_hierarchy_inputs(r.controller, r.x0, t_span, opts.divergence_limit)
        except ValueError as exc:
            raise ValueError(f"runs[{i}]: {exc}") from None
        x0s.append(x0)
        reason = unsupported_reason(r.controller, r.disturbance, tf)
        if reason is not None:
            raise ValueError(f"runs[{i}]: the compiled engine does not support {reason} (it handles {SUPPORTED})")
        ab = r.controller.simulation_function.abstraction
        key = (id(r.controller.linearization), plant.fingerprint, ab.p)
        skey = key if skey is None else skey
        if key != skey:
            raise ValueError(
                f"runs[{i}] has a different model structure (design linearization, plant or abstraction) from "
                f"runs[0]; split the runs into batches of one model (hierflat.sweeps does)"
            )
    # runs whose laws differ in structure (architecture, zero patterns) run on their own kernels
    check_integrator(integrator)
    kern_of = [kernels_for(r.controller, plant, integrator) for r in runs]
    lay = kern_of[0].sizes
    n = lin.n
    times = _output_times(t_eval, t0, tf, memory_limit)
    need = sum(schedule_bytes(r.noise, n, t0, tf) for r in runs)
    check_memory(
        need,
        f"the noise schedules of {len(runs)} runs over [{t0:g}, {tf:g}]",
        "lower the noise rate, shorten t_span or split the runs into smaller batches",
        memory_limit,
    )
    mask = np.ones(n, dtype=bool)
    if not noise_on_compensator:
        mask[plant.n :] = False
    R = len(runs)

    # per controller: parameters, z0, sup ||v|| (shared by the runs of one controller)
    per_ctl: dict[int, tuple] = {}

    def ctl_info(ctl, kern):
        hit = per_ctl.get(id(ctl))
        if hit is None:
            prm = kern.parameters(ctl, None)
            hit = (ctl, prm, np.asarray(ctl.abstract_state(t0), dtype=float), v_sup(ctl, t0, tf, times))
            per_ctl[id(ctl)] = hit
        return hit

    nabs = max(k.sizes.nabs for k in kern_of)
    NS = np.empty(R, dtype=np.int64)
    bounds = np.empty(R)
    b_init = np.empty(R)
    b_gamma = np.empty(R)
    arch = []
    on_reference = []  # runs whose bound (7) covers a flat reference system (y_d), not the plant's output
    status = [None] * R
    message = [""] * R
    sched = []
    prms = []
    y0s = []
    for i, r in enumerate(runs):
        ctl = r.controller
        arch.append(ctl.architecture)
        _, prm0, z0, v_inf = ctl_info(ctl, kern_of[i])
        prm = prm0
        if r.disturbance is not None:
            prm = prm0.copy()
            d = np.asarray(r.disturbance, dtype=float).ravel()
            if d.shape != (lay.m,) or not np.all(np.isfinite(d)):
                raise ValueError(f"runs[{i}]: disturbance must be {lay.m} finite numbers (one per plant input)")
            prm[lay.prm["DIST"] : lay.prm["DIST"] + lay.m] = d
        try:
            breaks, offsets = noise_schedule(r.noise, n, t0, tf, mask, memory_limit=memory_limit)
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"runs[{i}]: {exc}") from None
        breaks, offsets = split_at_plan_end(breaks, offsets, ctl.plan)
        try:
            check_step_budget(float(np.max(np.diff(breaks))), opts.max_step, stretch(breaks))
        except ValueError as exc:
            raise ValueError(f"runs[{i}]: {exc}") from None
        x0 = x0s[i]
        sf = ctl.simulation_function
        c0 = np.asarray(ctl.initial_state(x0 + offsets[0]), dtype=float)
        y0 = np.concatenate([x0, c0])
        xi0 = ctl.bound_start(x0, c0)
        on_reference.append(ctl.flat_reference(c0[None, :]) is not None)
        bounds[i] = sf.bound(z0, xi0, v_inf)
        b_init[i] = sf.value(z0, xi0)
        b_gamma[i] = sf.gamma(v_inf)
        NS[i] = y0.size
        sched.append((breaks, offsets))
        prms.append(prm)
        y0s.append(y0)

    nsmax = n + nabs
    nst = lay.nstats
    CODE = np.zeros(R, dtype=np.int64)
    TSTOP = np.zeros(R)
    NOUT = np.zeros(R, dtype=np.int64)
    NFEV = np.zeros(R, dtype=np.int64)
    ST = np.zeros((R, nst))
    XL = np.full((R, nsmax), np.nan)
    kmax_all = max(b.size - 1 for b, _ in sched)
    if chunk_size is None:
        chunk_size = max(8, int(32e6 // (8 * max(kmax_all, 1) * n)))
    chunk_size = max(1, int(chunk_size))
    t_int = 0.0
    groups: dict[int, list[int]] = {}
    for i, k in enumerate(kern_of):
        groups.setdefault(id(k), []).append(i)
    import numba

    old_threads = numba.get_num_threads()
    if threads is not None:
        numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))
    try:
        for members, a in ((g, a) for g in groups.values() for a in range(0, len(g), chunk_size)):
            idx = members[a : a + chunk_size]
            kern = kern_of[idx[0]]
            nprm = max(prms[i].size for i in idx)
            c = len(idx)
            kmax = max(sched[i][0].size - 1 for i in idx)
            Y0 = np.zeros((c, kern.sizes.n + kern.sizes.nabs))
            BRK = np.empty((c, kmax + 1))
            NSEG = np.empty(c, dtype=np.int64)
            OFFS = np.zeros((c, kmax, n))
            PRM = np.zeros((c, nprm))
            for k, i in enumerate(idx):
                br, off = sched[i]
                BRK[k, : br.size] = br
                BRK[k, br.size :] = br[-1]
                NSEG[k] = br.size - 1
                OFFS[k, : off.shape[0]] = off
                Y0[k, : y0s[i].size] = y0s[i]
                PRM[k, : prms[i].size] = prms[i]
            sl = np.asarray(idx)
            CODE_c, TSTOP_c, NOUT_c, NFEV_c = CODE[sl], TSTOP[sl], NOUT[sl], NFEV[sl]
            ST_c, XL_c = ST[sl], np.full((c, kern.sizes.n + kern.sizes.nabs), np.nan)
            ti = time.perf_counter()
            with numba.parallel_chunksize(1):
                kern.module.integrate_batch(
                    NS[sl].copy(),
                    Y0,
                    BRK,
                    NSEG,
                    OFFS,
                    np.ascontiguousarray(times, dtype=float),
                    opts.rtol,
                    opts.atol,
                    float(min(opts.max_step, 1e300)),
                    opts.divergence_limit,
                    PRM,
                    CODE_c,
                    TSTOP_c,
                    NOUT_c,
                    NFEV_c,
                    ST_c,
                    XL_c,
                )
            t_int += time.perf_counter() - ti
            CODE[sl], TSTOP[sl], NOUT[sl], NFEV[sl], ST[sl] = CODE_c, TSTOP_c, NOUT_c, NFEV_c, ST_c
            XL[sl, : XL_c.shape[1]] = XL_c
    finally:
        if threads is not None:
            numba.set_num_threads(old_threads)

    m = lay.m
    none = NOUT == 0
    three_mask = np.array(on_reference, dtype=bool)
    nan = np.nan
    max_out = np.where(none, nan, ST[:, _S_MAXOUT])
    fin_out = np.where(none, nan, ST[:, _S_LASTOUT])
    max_ref = np.where(none | ~three_mask, nan, ST[:, _S_MAXREF])
    max_trk = np.where(none | ~three_mask, nan, ST[:, _S_MAXTRK])
    fin_trk = np.where(none | ~three_mask, nan, ST[:, _S_LASTTRK])
    bounded = np.where(three_mask, ST[:, _S_MAXREF], ST[:, _S_MAXOUT])
    peak_w = np.where(none[:, None], nan, ST[:, _S_PEAKS : _S_PEAKS + m])
    peak_x = np.where(none[:, None], nan, ST[:, _S_PEAKS + m : _S_PEAKS + m + n])
    ext = _names(plant, lin)
    so = SolverOptions(*opts)
    for i in range(R):
        code = int(CODE[i])
        status[i] = ENGINE_CODES[code][0]
        if code:
            message[i] = stop_message(
                code,
                float(TSTOP[i]),
                index=int(ST[i, STATS_INFO]),
                value=float(ST[i, STATS_INFO + 1]),
                aux=float(ST[i, STATS_INFO + 2]),
                names=ext[0],
                opts=so,
                condition=lin.singular_condition,
                t0=t0,
            )
    held = bound_held(status, np.where(none, nan, bounded), bounds)
    xi_d = np.full((R, nabs), nan)
    if np.any(three_mask):
        xi_d[three_mask] = XL[three_mask, n : n + nabs]
    xi_d[none] = nan
    x_fin = XL[:, :n].copy()
    x_fin[none] = nan
    return BatchResult(
        status=tuple(status),
        message=tuple(message),
        t_stop=TSTOP,
        t_final=np.where(none, nan, ST[:, _S_TLAST]),
        x_final=x_fin,
        xi_d_final=xi_d,
        max_output_error=max_out,
        final_output_error=fin_out,
        max_reference_error=max_ref,
        max_tracking_error=max_trk,
        final_tracking_error=fin_trk,
        bound=bounds,
        bound_held=held,
        peak_inputs=peak_w,
        peak_states=peak_x,
        singular_outputs=ST[:, _S_NSING].astype(np.int64),
        rhs_evaluations=NFEV,
        architecture=tuple(arch),
        state_names=ext[0],
        input_names=ext[1],
        method=f"compiled ({INTEGRATOR_NAMES[integrator.lower()]}, batch)",
        wall_time=time.perf_counter() - wall0,
        integration_time=t_int,
        bound_initial=b_init,
        bound_gamma=b_gamma,
    )


def _names(plant, lin) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(extended state names, plant input names) of a structure (memoized with the kernels)."""
    key = ("names", plant.fingerprint)
    hit = lin._engine_memo.get(key)
    if hit is None:
        hit = (tuple(plant.state_names) + tuple(lin.compensator_states), tuple(plant.input_names))
        lin._engine_memo[key] = hit
    return hit
