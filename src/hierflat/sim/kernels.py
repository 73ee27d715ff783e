"""The compiled closed loop's kernels: generated from the design and the law's description, compiled once.

For a (design linearization, plant, law structure, integrator) this module generates one Python module:
the model's kernels (:mod:`hierflat.codegen`, with the models' parameter values as run-time data), the
law (:mod:`hierflat.sim.emit_numba`, from the hierarchy's :class:`~hierflat.sim.description.LawDescription`),
the Runge–Kutta pair (:mod:`hierflat.sim.emit_integrator`, from a :class:`~hierflat.sim.tableau.ButcherTableau`)
and the run loop of ``_LOOP`` below (segments of sampled noise, step control, singular-set crossings,
figures of merit at the output times).  The module is built by the C compiler where there is one
(:mod:`hierflat.sim.native`: its text translated to C, equal to numba's build to the bit) and compiled
with numba otherwise, through the verified cache (:mod:`hierflat._cache`).  :func:`kernels_for` returns
it with the layout of its run buffer.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._provenance import import_digest
from ..codegen import kernel_source
from ..controllers import ThreeLevelController, TwoLevelController
from ..planning.plans import values_at
from ..status import ENGINE_CODES, MAX_STEPS
from .memo import memoize_on
from .run_inputs import finite_numbers
from .stepsize import H_MIN_ABS, H_MIN_REL
from .tableau import TABLEAUS

#: The digest of this file as imported (part of the kernel cache's key: :mod:`hierflat._provenance`).
SOURCE_DIGEST = import_digest(__file__)

__all__ = [
    "ClosedLoopKernels",
    "kernels_for",
    "structure_key",
    "cache_dir",
    "plan_polynomial",
    "plan_pieces",
    "run_single",
    "unsupported_reason",
    "check_integrator",
    "split_at_plan_end",
    "model_parameters",
    "SUPPORTED",
    "STATUS_CODES",
    "COMPILED_INTEGRATORS",
    "DEFAULT_INTEGRATOR",
    "INTEGRATOR_NAMES",
    "STATS_INFO",
]


SUPPORTED = (
    "polynomial and piecewise-polynomial plans (straight line, polynomial, constrained, reach_avoid; held after "
    "their end with hold=True), constant auxiliary references, constant disturbances"
)

#: Integrator status codes and their meaning, as ``"status: what happened"`` (from the one table,
#: :data:`hierflat.status.ENGINE_CODES`).
STATUS_CODES = {code: (f"{st.value}: {what}" if what else st.value) for code, (st, what) in ENGINE_CODES.items()}


# indices of the per-run statistics vector written by the kernels
S_MAXOUT, S_LASTOUT, S_MAXREF, S_LASTREF, S_MAXTRK, S_LASTTRK, S_NSING, S_TLAST = range(8)
STATS_INFO = 8  # (index of the state that diverged, its value, step size at underflow or step count)
S_PEAKS = 11


def stop_offset(m: int, n: int) -> int:
    """Where the statistics hold the state where the run stopped: after the peaks of the m inputs and n states."""
    return S_PEAKS + m + n


def stopped_state(st: np.ndarray, sizes) -> np.ndarray:
    """The extended plant state where a run's integration stopped, from its statistics ``st`` (the last
    accepted step's end, or a located crossing; the last output time may lie well before it)."""
    start = stop_offset(sizes.m, sizes.n)
    return st[..., start : start + sizes.n]


def cache_dir() -> Path:
    """Folder of the compiled-kernel cache: ``$HIERFLAT_CACHE_DIR/kernels`` (default ``~/.cache/hierflat/kernels``).

    What is checked before anything in it is used is described in :mod:`hierflat._cache`.
    """
    from .._cache import cache_dir as _cache_dir

    return _cache_dir()


_LOOP = r"""
# Everything a run touches in its hot loop lives in one private float64 buffer B (work areas at the
# B_* offsets, then the run's parameter vector at P_*), and the kernels take B plus integer offsets.
# B (and every array _record writes) is passed as a view without a reference count (_unowned), so a
# call touches no reference count, and parallel runs share no cache lines.

@njit(cache=True, error_model="numpy")
def _plan(t, B):
    # z and dz/dt of the piecewise-polynomial plan at t: P_NPC pieces, each a record (start time, centre,
    # half-width, then PZ rows of P_NC coefficients in sigma = (t - centre) / half-width); the piece is
    # the last one starting at or before t (bisection).  After P_TEND (the end of a plan built with
    # hold=True; +inf otherwise) z(t_end) is held with dz/dt = 0
    nc = int(B[P_NC])
    npc = int(B[P_NPC])
    rec = 3 + PZ * nc
    held = t > B[P_TEND]
    tq = B[P_TEND] if held else t
    lo = 0
    hi = npc - 1
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if B[P_COEF + mid * rec] <= tq:
            lo = mid
        else:
            hi = mid - 1
    base0 = P_COEF + lo * rec
    hw = B[base0 + 2]
    sig = (tq - B[base0 + 1]) / hw
    for j in range(PZ):
        base = base0 + 3 + j * nc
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


@njit(cache=True, error_model="numpy")
def _record(tq, nout, oseg, nseg, breaks, offsets, B, src, ns, store, Y, W, UV, TT, O, XI, sing, iseg):
    # observe the state at B[src:] at output time tq (with the offset of its noise segment) and
    # store it; returns the segment index in force at tq.  The state is observed in B_YT with the
    # offset in B_OFF, where the stages evaluate the law: one compiled law serves both.  B_OFF holds
    # the offset of segment iseg (the integrating one; -1: none yet): when another segment's is in
    # force at tq, B_OFF is swapped for it meanwhile (and kept in B_OFFO)
    while oseg + 1 < nseg and breaks[oseg + 1] <= tq:
        oseg += 1
    if src != B_YT:
        for i in range(ns):
            B[B_YT + i] = B[src + i]
    swap = oseg != iseg
    if swap:
        for i in range(N):
            B[B_OFFO + i] = B[B_OFF + i]
            B[B_OFF + i] = offsets[oseg, i]
    code = _observe(tq, B, ns, sing)
    if store:
        noisy = False
        for i in range(N):
            if offsets[oseg, i] != 0.0:
                noisy = True
        TT[nout] = tq
        for i in range(ns):
            Y[nout, i] = B[B_YT + i]
        for j in range(M):
            W[nout, j] = np.nan if code else B[W_WEXT + j]
        for j in range(MABS):
            UV[nout, j] = np.nan if code else B[W_UV + j]
        for j in range(NOBS):
            O[nout, j] = B[B_OBS + j]
        if noisy:  # xi = T(x) of the true state (the law saw the measured one)
            for i in range(N):
                B[B_XM + i] = B[B_YT + i]
            design_Tin(B, B_XM, P_DESIGN, B_DV)
        for i in range(N):
            XI[nout, i] = B[B_DV + i]
    if swap:
        for i in range(N):
            B[B_OFF + i] = B[B_OFFO + i]
    return oseg



@njit(cache=True, error_model="numpy")
def _det_at(B, s0, k):
    # guard k (a factor of the singular set) at the measured state B[s0:] + B[B_OFF:]
    for i in range(N):
        B[B_XM + i] = B[s0 + i] + B[B_OFF + i]
    design_Tin(B, B_XM, P_DESIGN, B_DV)
    return B[B_DV + GUARD + k]


@njit(cache=True, error_model="numpy")
def _guard_changed(B):
    # the first guard whose sign differs between the last accepted point (B[B_GP:]) and the newest
    # evaluation (B[B_DV + GUARD:]), or -1.  Each factor of the singular set is followed on its own: two
    # that cross zero together leave their product's sign unchanged.
    for k in range(NG):
        if B[B_GP + k] * B[B_DV + GUARD + k] < 0.0:
            return k
    return -1


@njit(cache=True, error_model="numpy")
def _keep_guard(B):
    for k in range(NG):
        B[B_GP + k] = B[B_DV + GUARD + k]


@njit(cache=True, error_model="numpy")
def _crossing(B, t, h, ns, g0, g1, k):
    # the singular-set crossing inside the accepted step (t, t + h), where guard k changed sign from g0
    # (at t) to g1 (at t + h): Illinois (modified regula falsi) on it along the dense output, to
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
        gc = _det_at(B, B_YT, k)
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


@intrinsic
def _unowned(typingctx, arr):
    # a view of arr without its reference count (meminfo NULL): passing it to a function that is not
    # inlined then costs no atomic increment and decrement (they were a fifth of a run's time).  The
    # caller keeps arr itself alive, and uses it last, for as long as the view is used.
    def codegen(context, builder, signature, args):
        aty = signature.args[0]
        src = context.make_array(aty)(context, builder, value=args[0])
        out = context.make_array(aty)(context, builder)
        out.meminfo = cgutils.get_null_value(out.meminfo.type)
        out.parent = cgutils.get_null_value(out.parent.type)
        out.nitems = src.nitems
        out.itemsize = src.itemsize
        out.data = src.data
        out.shape = src.shape
        out.strides = src.strides
        return out._getvalue()

    return arr(arr), codegen


@njit(cache=True, nogil=True, error_model="numpy")
def _run(ns, y0, breaks, nseg, offsets, t_out, rtol, atol, max_step, div_limit, prm, Y, W, UV, TT, O, XI, store, st,
         xl):
    # One run of the Runge-Kutta pair with dense output over the noise segments of the run.
    # Returns (status, t_reached, outputs_written, rhs_evaluations) with the status codes of
    # hierflat.status.ENGINE_CODES: 0 ok, 1 a stage on the singular set, 2 diverged, 3 step size
    # underflow, 4 the singular set was crossed (located; the last output is the crossing),
    # 5 too many steps.  st[S_INFO:] holds (state index, its value, step size or step count).
    B_own = np.zeros(P_BASE + prm.size + 16)  # 16: padding, as B_PAD
    B = _unowned(B_own)  # (B_own is read last at the end, so it outlives every use of B)
    # the arrays passed to _record at every output time, as views without reference counts too
    # (their caller holds them for the whole call)
    breaks, offsets, Y, W, UV, TT, O, XI = (_unowned(breaks), _unowned(offsets), _unowned(Y), _unowned(W),
                                            _unowned(UV), _unowned(TT), _unowned(O), _unowned(XI))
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
        oseg = _record(t_out[nout], nout, oseg, nseg, breaks, offsets, B, B_Y, ns, store, Y, W, UV, TT, O, XI, False,
                       -1)
        t_rec = t_out[nout]
        nout += 1
    h = 0.0
    for k in range(NG):  # the guards at the last accepted point: a change of sign means the set was crossed
        B[B_GP + k] = 0.0
    status = 0
    for seg in range(nseg):
        tb = breaks[seg + 1]
        for i in range(N):
            B[B_OFF + i] = offsets[seg, i]
        for i in range(ns):
            B[B_YT + i] = B[B_Y + i]
        if _rhs(t, B, B_YT, B_K + 0 * NSM):  # (as the stages call it: one compiled _rhs serves all)
            status = 1
            break
        nfev += 1
        if _guard_changed(B) >= 0:
            # the measured state jumped across the singular set at this noise sample instant
            if t_rec < t:
                oseg = _record(t, nout, oseg, nseg, breaks, offsets, B, B_Y, ns, store, Y, W, UV, TT, O, XI, True,
                               seg)
                nout += 1
            status = 4
            break
        _keep_guard(B)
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
            kg = _guard_changed(B)  # (the last stage was evaluated at (t + h, ynew))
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
                cross = bad < 0 and kg >= 0
                if not cross:  # (now: the outputs below evaluate the input map elsewhere, over B[B_DV:])
                    _keep_guard(B)
                if cross:  # locate the crossing on the dense output; the run ends there
                    th = _crossing(B, t, h, ns, B[B_GP + kg], B[B_DV + GUARD + kg], kg)
                    tend = t + th * h
                    if tend > tnew:
                        tend = tnew
                # dense output (Hairer's contd5) for the requested times in (t, tend]
                while nout < nt and (t_out[nout] < tend or (not cross and t_out[nout] <= tend)):
                    tq = t_out[nout]
                    _dense(B, t, h, (tq - t) / h, ns, B_YT)
                    oseg = _record(tq, nout, oseg, nseg, breaks, offsets, B, B_YT, ns, store, Y, W, UV, TT, O, XI,
                                   False, seg)
                    t_rec = tq
                    nout += 1
                if cross:
                    _dense(B, t, h, (tend - t) / h, ns, B_YT)
                    if tend > t_rec:  # (a crossing at the step's start: that output is the crossing)
                        oseg = _record(tend, nout, oseg, nseg, breaks, offsets, B, B_YT, ns, store, Y, W, UV, TT,
                                       O, XI, True, seg)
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
                fac = 0.9 * en**TAB_EXP if en > 0.0 else 10.0
                h = h * min(10.0, max(0.2, fac))
                if last:  # the step was cut to land on the segment end: keep the proposal
                    h = max(h, h_prop)
            else:
                h = h * max(0.2, 0.9 * en**TAB_EXP)
                if h < max(H_MIN_REL * abs(t), H_MIN_ABS):  # (StepSizeController.underflow)
                    status = 3
                    B[B_ST + S_INFO + 2] = h
                    break
        if status:
            break
    for i in range(N):  # the extended plant state where the integration stopped (stopped_state)
        B[B_ST + S_STOP + i] = B[B_Y + i]
    for i in range(st.size):
        st[i] = B_own[B_ST + i]
    for i in range(ns):
        xl[i] = B_own[B_XL + i]
    return status, t, nout, nfev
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


def _layout(n, m, nc, mabs, pz, ny, law, stages: int = 7, n_plant: int = 0, n_design: int = 0,
            n_guard: int = 1) -> _Layout:  # fmt: skip
    sizes = [("LAW", law.n_params), ("PLANT", n_plant), ("DESIGN", n_design), ("DIST", m), ("NPC", 1),
             ("STOL", 1), ("TEND", 1), ("NC", 1)]  # fmt: skip
    prm, k = {}, 0
    for name, size in sizes:
        prm[name] = k
        k += size
    prm["COEF"] = k
    nvals = 1 + 2 * m * m + m + n_guard  # det, D, adj D, adj D L_f^r h, then the guard and transform factors
    ns = n + nc
    nstats = stop_offset(m, n) + n  # (the state where the run stopped last: stopped_state)
    regions = [
        ("B_PAD", 16),  # keeps the hot start of a run's buffer off the cache lines of its neighbours
        ("B_XM", n), ("B_DV", n + nvals), ("B_GP", n_guard), ("B_WP", m), ("B_HO", ny),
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


_A1, _A2 = "float64[::1]", "float64[:, ::1]"

#: The one signature of each helper off the hot path of the generated module (run-buffer offsets are
#: int64) and of the run loop ``_run``, which Python calls directly (and, with the GIL released, from
#: several threads for a batch).  numba types a constant argument as a literal and compiles a function
#: once per combination of literal values its call sites pass: without these signatures the paper's loop
#: held four copies of the law and seven of the design's input map, and its cold compile took three
#: times as long.
_HELPER_SIGNATURES = {
    "plant_h": f"int64({_A1}, int64, int64, int64)",
    "_observe": f"int64(float64, {_A1}, int64, boolean)",
    "_stages": f"int64(float64, float64, {_A1}, int64)",
    "_error": f"void(float64, {_A1}, int64)",
    "_dense": f"void({_A1}, float64, float64, float64, int64, int64)",
    "_norm": f"float64({_A1}, int64, int64, int64, float64, float64, int64)",
    "_record": f"int64(float64, int64, int64, int64, {_A1}, {_A2}, {_A1}, int64, int64, boolean, "
    f"{_A2}, {_A2}, {_A2}, {_A1}, {_A2}, {_A2}, boolean, int64)",
    "_det_at": f"float64({_A1}, int64, int64)",
    "_guard_changed": f"int64({_A1})",
    "_keep_guard": f"void({_A1})",
    "_crossing": f"float64({_A1}, float64, float64, int64, float64, float64, int64)",
    # (status, t reached, outputs written, right-hand-side evaluations)
    "_run": f"Tuple((int64, float64, int64, int64))(int64, {_A1}, {_A1}, int64, {_A2}, {_A1}, float64, float64, "
    f"float64, float64, {_A1}, {_A2}, {_A2}, {_A2}, {_A1}, {_A2}, {_A2}, boolean, {_A1}, {_A1})",
}
#: The hot path, compiled for the constant offsets of its call sites so that they fold into its
#: addresses: the stages call ``_rhs`` at one set of offsets (and the initial step, the observations
#: and the crossing search at the same), so each of these is compiled once.
_SPECIALIZED = ("plant_f", "design_Tin", "_plan", "_command", "_rhs")
#: Of those, the ones with one call site, inlined there by numba (a call less per evaluation, no copy more).
_INLINED = ("plant_f", "_plan")
#: Inlined by LLVM into their callers (``forceinline``: the function's LLVM code is marked ``alwaysinline``,
#: so numba types and lowers it once and only the optimizer sees the copies): the law, the stages and the
#: error norm on the hot path of every step.  Measured on the paper's two-level loop: about -23 % per
#: evaluation (241 -> 185 ns) for about +1 s of cold compile, where numba's own inlining of the same
#: functions (``inline="always"``, typed again at every call site) cost +8 to +10 s for the same gain;
#: inlining ``design_Tin``, the dense output or the observation as well was slower (205 ns).  And the
#: recording of an output (a call passing eight arrays cost about a sixth of an observation): numba's
#: inlining of it at the output times' call site was slower to compile and to run (-4 %, -0.2 s).
_FORCE_INLINED = ("_command", "_rhs", "_stages", "_error", "_norm", "_record")

_DECORATOR_RE = re.compile(r'^@njit\(cache=True, (nogil=True, )?error_model="numpy"\)\ndef (\w+)\(', re.MULTILINE)


def _typed(source: str) -> str:
    """Give each helper of :data:`_HELPER_SIGNATURES` its signature in its decorator; refuse one not classified."""
    seen = set()

    def sign(mo: re.Match) -> str:
        name = mo.group(2)
        force = ", forceinline=True" if name in _FORCE_INLINED else ""
        if name in _INLINED:
            return f'@njit(cache=True, error_model="numpy", inline="always")\ndef {name}('
        if name in _SPECIALIZED:
            return f'@njit(cache=True, {mo.group(1) or ""}error_model="numpy"{force})\ndef {name}('
        if name not in _HELPER_SIGNATURES:
            raise ValueError(f"generated kernel {name} is in neither _HELPER_SIGNATURES nor _SPECIALIZED; add it")
        seen.add(name)
        sig = _HELPER_SIGNATURES[name]
        return f'@njit("{sig}", cache=True, {mo.group(1) or ""}error_model="numpy"{force})\ndef {name}('

    out = _DECORATOR_RE.sub(sign, source)
    missing = set(_HELPER_SIGNATURES) - seen
    if missing:
        raise ValueError(f"_HELPER_SIGNATURES names kernels the module does not define: {sorted(missing)}")
    return out


def _module_layout(lin, plant, desc, pz: int, tableau) -> _Layout:
    """The layout of the module :func:`_module_source` generates (without generating it)."""
    from .emit_numba import law_layout

    ext = lin.extended_system
    law = law_layout(desc, plant.p)
    n_pp, n_dp = len(model_parameters(plant)), len(model_parameters(ext))
    n_guard = len(lin.guard_exprs)
    return _layout(ext.n, ext.m, desc.n_states, law.mabs, pz, plant.p, law, tableau.stages, n_pp, n_dp, n_guard)


@functools.cache
def _generator_digest() -> str:
    """SHA-256 of the code that writes a module (and of the versions of what it uses): part of every source key."""
    from importlib.metadata import version

    import sympy

    from .. import codegen
    from . import description, emit_integrator, emit_numba, tableau

    # (numba's version from its metadata: a closed loop built as C never imports numba)
    h = hashlib.sha256(f"{sys.version} numba {version('numba')} sympy {sympy.__version__}".encode())
    # the files as they were when imported (hierflat._provenance), not as they are on disk now: a process
    # that outlives an upgrade must not file its old generator's text under the new one's key
    for mod in (codegen, description, emit_integrator, emit_numba, tableau):
        h.update(mod.SOURCE_DIGEST.encode())
    h.update(SOURCE_DIGEST.encode())
    return h.hexdigest()


def _source_key(lin, plant, desc, pz: int, tableau) -> str:
    """A hash of everything the generated text depends on (the models' equations, not their parameter values)."""
    ext = lin.extended_system
    parts = [
        _generator_digest(),
        str(lin.system.name), sorted(dict(lin.prolongation).items()),
        str(plant.name), plant.state_names, plant.input_names, plant.output_names, str(plant.rhs), str(plant.outputs),
        [str(s) for s in model_parameters(plant)],
        ext.state_names, ext.input_names, [str(s) for s in model_parameters(ext)],
        str(list(lin.T_expr)), str(list(lin._input_exprs)), str(list(lin.guard_exprs)), lin.transform_guards,
        desc.structure(), int(pz), tableau.name,
    ]  # fmt: skip
    return hashlib.sha256(repr(parts).encode()).hexdigest()


def _module_source(lin, plant, desc, pz: int, tableau=None) -> tuple[str, _Layout]:
    from .emit_integrator import integrator_source
    from .emit_numba import law_source
    from .tableau import DOPRI5

    tableau = DOPRI5 if tableau is None else tableau

    ext = lin.extended_system
    n, m = ext.n, ext.m
    # the models' parameter values are run-time data (P_PLANT, P_DESIGN): changing one never recompiles
    pp, dp = model_parameters(plant), model_parameters(ext)
    plant_src, _ = kernel_source(plant.rhs, [plant.states, plant.inputs, pp], name="plant_f")
    h_src, _ = kernel_source(list(plant.outputs), [plant.states, pp], name="plant_h")
    tin = list(lin.T_expr) + list(lin._input_exprs) + list(lin.guard_exprs)
    tin_src, _ = kernel_source(tin, [ext.states, dp], name="design_Tin")
    src, ends = _plant_feed(lin, plant)
    lay = _module_layout(lin, plant, desc, pz, tableau)
    law = lay.law
    consts = {
        "N": n,
        "M": m,
        "GUARD": n + 1 + 2 * m * m + m,  # B[B_DV + GUARD + k]: guard k (Linearization.guard_exprs)
        "NG": len(lin.guard_exprs),
        "MABS": lay.mabs,
        "PZ": pz,
        "NOBS": lay.nobs,
        "S_INFO": STATS_INFO,
        "S_PEAKS": S_PEAKS,
        "S_STOP": stop_offset(m, n),
        "MAX_STEPS": MAX_STEPS,
        "H_MIN_REL": H_MIN_REL,
        "H_MIN_ABS": H_MIN_ABS,
    }
    lines = [
        "# generated by hierflat.engine: closed-loop kernels for",
        # names are user text: ascii() escapes newlines (and everything else), so they stay one comment line
        f"#   design: {ascii(str(lin.system.name))} {ascii(dict(lin.prolongation))}; plant: {ascii(str(plant.name))}",
        "import math",
        "import numpy as np",
        "from numba import njit",
        "from numba.core import cgutils",
        "from numba.extending import intrinsic",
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
    law_text = law_source(desc, law, n=n, m=m, src=src, ends=ends, transform_guards=lin.transform_guards)
    offsets = {k_: int(v_) for k_, v_ in {**consts, **lay.buf}.items() if isinstance(v_, (int, np.integer))}
    offsets.update({f"P_{k_}": offsets["P_BASE"] + int(v_) for k_, v_ in lay.prm.items()})
    body = _fold_offsets(head + law_text + integrator_source(tableau) + tail, offsets)
    return _typed("\n".join(lines) + body), lay


def _fold_offsets(text: str, offsets: dict) -> str:
    """Buffer indices made of the module's integer constants only (``B[B_DV + 14]``) written as their value.

    numba types every ``+`` of a constant index as a call (about a third of a millisecond each): folding
    the 250-odd such indices of a module took 3 to 6 % off its cold compile (the compiled loop runs as
    fast, with the same results to the bit).  An index with anything else in it (a variable, a product,
    parentheses) is left as written.
    """
    names = "|".join(sorted(map(re.escape, offsets), key=len, reverse=True))
    atom = rf"(?:\b(?:{names})\b|\d+)"

    def value(mo: re.Match) -> str:
        return "[" + str(sum(offsets[a] if a in offsets else int(a) for a in mo.group(1).split(" + "))) + "]"

    return re.sub(rf"\[({atom}(?: \+ {atom})+)\]", value, text)


def _load(source: str):
    """The compiled module generated as ``source``, through the verified kernel cache (:mod:`hierflat._cache`).

    The module is executed from ``source`` itself (never from a bytecode file), numba caches its kernels
    in a private folder it checks file by file, and an unusable cache means an in-memory compile with a
    :class:`~hierflat._cache.CacheWarning`, never an error.
    """
    from .._cache import load_module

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
    refs, drefs = values_at(plan.z, ts, p, "plan.z"), values_at(plan.v, ts, p, "plan.v")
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


def plan_pieces(plan) -> list | None:
    """A plan as pieces ``(start time, centre, half_width, coefficients (dim, degree + 1))``, or None.

    A piecewise-polynomial plan gives its own pieces; any other plan is one piece
    (:func:`plan_polynomial`) or None when it is not polynomial.
    """
    from ..planning.piecewise import PiecewisePolynomialPlan

    if isinstance(plan, PiecewisePolynomialPlan):
        out = []
        for j in range(plan.pieces):
            tc, hw, c = plan.piece_polynomial(j)
            out.append((float(plan.breaks[j]), tc, hw, np.ascontiguousarray(np.asarray(c, dtype=float).T)))
        return out
    poly = _plan_polynomial(plan)
    if poly is None:
        return None
    tc, hw, coef = poly
    return [(float(plan.t0), tc, hw, coef)]


def _controller_plan(controller):
    """plan_pieces of a controller's plan, memoized on its linearization while the plan lives."""
    plan = controller.plan
    return memoize_on(controller.linearization, "plan_pieces", plan, lambda: plan_pieces(plan))


# --------------------------------------------------------------------------- kernels
@dataclass(frozen=True, eq=False)
class ClosedLoopKernels:
    """The compiled module for one (design, plant, layout) structure and how to feed it.

    Attributes
    ----------
    module : module
        The generated module, compiled (its run loop ``_run``): numba's, or the C compiler's build
        (:class:`~hierflat.sim.native.NativeModule`), which is called the same way.
    source : str
        Its source (what the cache is keyed on).
    sizes : _Layout
        Dimensions and the offsets of the parameter vector.
    """

    module: object
    source: str
    sizes: _Layout
    model_values: np.ndarray = None  # the plant's, then the design's parameter values (model_parameters order)

    @functools.cached_property
    def _no_outputs(self) -> tuple:
        """Empty output arrays for a run that keeps only its statistics (never written; shared by threads)."""
        lay = self.sizes
        return (np.empty((0, lay.n + lay.nabs)), np.empty((0, lay.m)), np.empty((0, lay.mabs)), np.empty(0),
                np.empty((0, lay.nobs)), np.empty((0, lay.n)))  # fmt: skip

    def run(self, prm, y0, breaks, offsets, times, rtol, atol, max_step, div_limit, st, xl, outputs=None) -> tuple:
        """One run of the compiled loop ``_run`` (GIL released): ``(status code, t reached, outputs, rhs evaluations)``.

        ``outputs`` is ``(Y, W, UV, TT, O, XI)`` to store the trajectory in (see
        :func:`run_single`), or None to keep only the statistics ``st`` and the
        last state ``xl`` (a batch run).  Arrays are made contiguous float64.
        """
        offsets = np.ascontiguousarray(offsets, dtype=float)
        y0 = np.ascontiguousarray(y0, dtype=float)
        return self.module._run(
            y0.size, y0, np.ascontiguousarray(breaks, dtype=float), offsets.shape[0], offsets,
            np.ascontiguousarray(times, dtype=float), float(rtol), float(atol), float(min(max_step, 1e300)),
            float(div_limit), prm, *(self._no_outputs if outputs is None else outputs), outputs is not None, st, xl,
        )  # fmt: skip

    def parameters(self, controller, disturbance=None) -> np.ndarray:
        """The flat parameter vector of one run: the law's numbers, disturbance, plan (see :func:`_layout`)."""
        lay = self.sizes
        desc = _description(controller)
        pieces = _controller_plan(controller)
        if pieces is None:
            raise ValueError(
                "the compiled engine needs a polynomial or piecewise-polynomial plan (straight line, polynomial, "
                "constrained, reach_avoid); use simulate(..., method='RK45') for this plan"
            )
        nc = max(c.shape[1] for _, _, _, c in pieces)
        prm = np.zeros(lay.nprm + len(pieces) * (3 + lay.pz * nc))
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
                raise ValueError(f"disturbance must be {finite_numbers(lay.m)} (one per plant input)")
            prm[o["DIST"] : o["DIST"] + lay.m] = d
        prm[o["NPC"]] = len(pieces)
        prm[o["STOL"]] = controller.linearization.singular_tol
        plan = controller.plan
        prm[o["TEND"]] = float(plan.tf) if getattr(plan, "hold", False) else np.inf
        prm[o["NC"]] = nc
        rec = 3 + lay.pz * nc
        for k, (ts, tc, hw, coef) in enumerate(pieces):
            base = o["COEF"] + k * rec
            prm[base : base + 3] = ts, tc, hw
            block = np.zeros((lay.pz, nc))
            block[:, : coef.shape[1]] = coef
            prm[base + 3 : base + rec] = block.ravel()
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
    from .native import jit_choice, native_module

    jit = jit_choice()
    key = ("kernels", plant.fingerprint, desc.structure(), ab.p, tableau.name, jit)
    hit = lin._engine_memo.get(key)
    if hit is not None:
        return hit
    from .._cache import generated_source

    # the text is generated once per structure and kept in the cache (it is the same for any parameter values)
    key_text = _source_key(lin, plant, desc, ab.p, tableau)
    source = generated_source(key_text, lambda: _module_source(lin, plant, desc, ab.p, tableau)[0])
    lay = _module_layout(lin, plant, desc, ab.p, tableau)
    ext = lin.extended_system
    values = [float(plant.params[s]) for s in model_parameters(plant)] + [
        float(ext.params[s]) for s in model_parameters(ext)
    ]
    # the C compiler's build of the same module where it can (a second to build, no numba in the process),
    # numba's otherwise
    module = native_module(source)  # (None with HIERFLAT_JIT=numba, or without a compiler that builds it)
    if module is not None:
        from .._cache import keep_source

        keep_source(source)  # (where generated_source finds this structure's text next time)
    kern = ClosedLoopKernels(_load(source) if module is None else module, source, lay, np.array(values, dtype=float))
    lin._engine_memo[key] = kern
    return kern


@functools.cache
def _numba_installed() -> bool:
    """Whether numba can be imported (found once: a search of sys.path took 150 us a run in a batch)."""
    return importlib.util.find_spec("numba") is not None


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
    if not _numba_installed():  # pragma: no cover - numba is a dependency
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
    code, t_stop, nout, nfev = kern.run(prm, y0, breaks, offsets, times, rtol, atol, max_step, div_limit, st, xl,
                                        (Y, W, UV, TT, O, XI))  # fmt: skip
    for a in (Y, W, UV, TT, O, XI):  # what a Result views: nothing writes to it any more
        a.setflags(write=False)
    return int(code), float(t_stop), int(nfev), TT[:nout], Y[:nout], W[:nout], UV[:nout], st, O[:nout], XI[:nout]
