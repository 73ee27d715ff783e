"""The compiled closed-loop engine: generated kernels + a Dormand–Prince 5(4) integrator.

For a (design linearization, plant) pair this module generates one Python
module containing

* scalar kernels for the plant's dynamics, the design's T(x) and its input
  map ([det D, D, adj D, adj D·L_f^r h]), with common subexpressions shared;
* the closed loop of Figs. 1 and 2 (abstract system from a polynomial plan,
  interface (4), flat reference system and tracking loop (12), auxiliary
  loops, compensator of the prolongation, input map), written once in
  ``_LOOP`` below with the model's structure as constants;
* an adaptive Dormand–Prince 5(4) integrator with error control and
  continuous (dense) output, which restarts at the sample instants of the
  measurement noise and never returns to Python inside a run.

The module is compiled with numba and written to a cache folder keyed on a
hash of its source (``$HIERFLAT_CACHE_DIR``, default ``~/.cache/hierflat``),
so compilation is paid once per model across processes.  The generated code
is deterministic: the cache never changes results.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .codegen import kernel_source

__all__ = ["ClosedLoopKernels", "kernels_for", "cache_dir", "plan_polynomial", "SUPPORTED"]

#: What the compiled engine handles; anything else runs on scipy.
SUPPORTED = "polynomial plans (straight line, polynomial, constrained), constant auxiliary references, constant disturbances"

_LOCK = threading.Lock()
_LOADED: dict[str, object] = {}  # module cache of this process (keyed by source hash; results do not depend on it)


def cache_dir() -> Path:
    """Folder of the compiled-kernel cache (``$HIERFLAT_CACHE_DIR`` or ``~/.cache/hierflat``)."""
    env = os.environ.get("HIERFLAT_CACHE_DIR")
    base = Path(env) if env else Path.home() / ".cache" / "hierflat"
    return base / "kernels"


_LOOP = r'''
@njit(cache=True)
def _command(t, s, off, mats, sc, w_ext, uv, xm, xi, vals, u, z, zd, v, xa):
    """Commands w_ext (and the interface output uv) at (t, s); returns 1 if singular."""
    Rm, Qm, Km, Pm, Gp, Fm, plan_c, aux_g, aux_ref, trk_g, Ad, Bd, dist = mats
    three = sc[2] > 0.5
    for i in range(N):
        xm[i] = s[i] + off[i]
    design_T(xm, xi)
    design_in(xm, vals)
    det = vals[0]
    scale = 1.0
    for i in range(M):
        acc = 0.0
        for j in range(M):
            d = vals[1 + i * M + j]
            acc += d * d
        scale *= math.sqrt(acc)
    if not (abs(det) > sc[1] * scale):
        return 1
    # abstract system: z and dz/dt of the polynomial plan in sigma = (t - centre)/half-width,
    # then v = G+(dz/dt - F z)
    sig = (t - sc[0]) / sc[3]
    ncoef = plan_c.shape[1]
    for j in range(PZ):
        acc = 0.0
        dacc = 0.0
        for k in range(ncoef - 1, -1, -1):
            acc = acc * sig + plan_c[j, k]
            if k > 0:
                dacc = dacc * sig + k * plan_c[j, k]
        z[j] = acc
        zd[j] = dacc / sc[3]
    for j in range(PZ):
        acc = zd[j]
        for k in range(PZ):
            acc -= Fm[j, k] * z[k]
        xa[j] = acc  # temporary
    for i in range(KV):
        acc = 0.0
        for j in range(PZ):
            acc += Gp[i, j] * xa[j]
        v[i] = acc
    # the interface (4) acts on xi_d (three-level) or on the measured xi (two-level)
    for i in range(NABS):
        xa[i] = s[N + i] if three else xi[ABS_XI[i]]
    for i in range(MABS):
        acc = 0.0
        for j in range(KV):
            acc += Rm[i, j] * v[j]
        for j in range(PZ):
            acc += Qm[i, j] * z[j]
        for j in range(NABS):
            pz = 0.0
            for k in range(PZ):
                pz += Pm[j, k] * z[k]
            acc += Km[i, j] * (xa[j] - pz)
        uv[i] = acc
    for i in range(MABS):
        ui = uv[i]
        if three:  # tracking loop (12): u^F = y_d^(r) - sum_k k_k e^(k)
            o = CH_OFF[i]
            for k in range(CH_R[i]):
                ui -= trk_g[i, k] * (xi[ABS_XI[o + k]] - xa[o + k])
        u[ABS_U[i]] = ui
    for i in range(NAUX):
        o = AUX_OFF[i]
        r = AUX_R[i]
        ui = aux_ref[i, r]
        for k in range(r):
            ui -= aux_g[i, k] * (xi[o + k] - aux_ref[i, k])
        u[AUX_U[i]] = ui
    # input map w = a + b u = (adj D (u - L_f^r h)) / det
    for i in range(M):
        acc = -vals[1 + 2 * M * M + i]
        for j in range(M):
            acc += vals[1 + M * M + i * M + j] * u[j]
        w_ext[i] = acc / det
    return 0


@njit(cache=True)
def _rhs(t, s, off, mats, sc, out, wk):
    w_ext, uv, xm, xi, vals, u, z, zd, v, xa, wp = wk
    if _command(t, s, off, mats, sc, w_ext, uv, xm, xi, vals, u, z, zd, v, xa):
        return 1
    dist = mats[12]
    for j in range(M):
        wp[j] = (s[SRC[j]] if SRC[j] >= 0 else w_ext[j]) + dist[0, j]
    plant_f(s, wp, out)
    for j in range(M):
        if SRC[j] >= 0:
            for k in range(SRC[j], ENDS[j]):
                out[k] = s[k + 1]
            out[ENDS[j]] = w_ext[j]
    if sc[2] > 0.5:
        Ad = mats[10]
        Bd = mats[11]
        for i in range(NABS):
            acc = 0.0
            for j in range(NABS):
                acc += Ad[i, j] * s[N + j]
            for j in range(MABS):
                acc += Bd[i, j] * uv[j]
            out[N + i] = acc
    return 0


@njit(cache=True)
def _work(ns):
    return (np.empty(M), np.empty(MABS), np.empty(N), np.empty(N), np.empty(NVALS), np.empty(M),
            np.empty(PZ), np.empty(PZ), np.empty(KV), np.empty(max(NABS, PZ)), np.empty(M))


@njit(cache=True)
def _norm(e, y0, y1, rtol, atol, ns):
    acc = 0.0
    for i in range(ns):
        sc_ = atol + rtol * max(abs(y0[i]), abs(y1[i]))
        q = e[i] / sc_
        acc += q * q
    return math.sqrt(acc / ns)


@njit(cache=True)
def integrate(y0, breaks, offsets, t_out, rtol, atol, max_step, div_limit, mats, sc, Y):
    """Dormand-Prince 5(4) with dense output over the noise segments.

    Returns (status, t_reached, outputs_written, rhs_evaluations):
    status 0 ok, 1 singular, 2 diverged, 3 step size underflow, 4 det D changed sign (singular set crossed).
    """
    ns = y0.size
    wk = _work(ns)
    y = y0.copy()
    ynew = np.empty(ns)
    yt = np.empty(ns)
    k1 = np.empty(ns); k2 = np.empty(ns); k3 = np.empty(ns); k4 = np.empty(ns)
    k5 = np.empty(ns); k6 = np.empty(ns); k7 = np.empty(ns); err = np.empty(ns)
    nfev = 0
    nout = 0
    t = breaks[0]
    nt = t_out.size
    while nout < nt and t_out[nout] <= t:
        for i in range(ns):
            Y[nout, i] = y[i]
        nout += 1
    h = 0.0
    det_prev = 0.0  # sign of det D along the accepted steps: a change means the singular set was crossed
    for seg in range(breaks.size - 1):
        tb = breaks[seg + 1]
        off = offsets[seg]
        if _rhs(t, y, off, mats, sc, k1, wk):
            return 1, t, nout, nfev
        nfev += 1
        if det_prev == 0.0:
            det_prev = wk[4][0]
        if h <= 0.0:  # initial step (Hairer & Wanner, II.4)
            d0 = _norm(y, y, y, rtol, atol, ns)
            d1 = _norm(k1, y, y, rtol, atol, ns)
            h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
            h0 = min(h0, tb - t)
            for i in range(ns):
                yt[i] = y[i] + h0 * k1[i]
            if _rhs(t + h0, yt, off, mats, sc, k2, wk):
                return 1, t, nout, nfev
            nfev += 1
            for i in range(ns):
                err[i] = (k2[i] - k1[i]) / h0
            d2 = _norm(err, y, y, rtol, atol, ns)
            mx = max(d1, d2)
            h1 = max(1e-6, h0 * 1e-3) if mx <= 1e-15 else (0.01 / mx) ** 0.2
            h = min(100.0 * h0, h1)
        steps = 0
        while t < tb:
            steps += 1
            if steps > 1000000:
                return 3, t, nout, nfev
            h = min(h, max_step)
            h_prop = h
            last = False
            if t + h >= tb - 1e-12 * max(1.0, abs(tb)):
                h = tb - t
                last = True
            for i in range(ns):
                yt[i] = y[i] + h * (0.2 * k1[i])
            st = _rhs(t + 0.2 * h, yt, off, mats, sc, k2, wk)
            for i in range(ns):
                yt[i] = y[i] + h * (3.0 / 40.0 * k1[i] + 9.0 / 40.0 * k2[i])
            st += _rhs(t + 0.3 * h, yt, off, mats, sc, k3, wk)
            for i in range(ns):
                yt[i] = y[i] + h * (44.0 / 45.0 * k1[i] - 56.0 / 15.0 * k2[i] + 32.0 / 9.0 * k3[i])
            st += _rhs(t + 0.8 * h, yt, off, mats, sc, k4, wk)
            for i in range(ns):
                yt[i] = y[i] + h * (19372.0 / 6561.0 * k1[i] - 25360.0 / 2187.0 * k2[i]
                                    + 64448.0 / 6561.0 * k3[i] - 212.0 / 729.0 * k4[i])
            st += _rhs(t + 8.0 / 9.0 * h, yt, off, mats, sc, k5, wk)
            for i in range(ns):
                yt[i] = y[i] + h * (9017.0 / 3168.0 * k1[i] - 355.0 / 33.0 * k2[i] + 46732.0 / 5247.0 * k3[i]
                                    + 49.0 / 176.0 * k4[i] - 5103.0 / 18656.0 * k5[i])
            st += _rhs(t + h, yt, off, mats, sc, k6, wk)
            for i in range(ns):
                ynew[i] = y[i] + h * (35.0 / 384.0 * k1[i] + 500.0 / 1113.0 * k3[i] + 125.0 / 192.0 * k4[i]
                                      - 2187.0 / 6784.0 * k5[i] + 11.0 / 84.0 * k6[i])
            st += _rhs(t + h, ynew, off, mats, sc, k7, wk)
            nfev += 6
            if st > 0:
                # a stage hit the singular set: retry smaller, give up below a tiny step
                if h < 1e-10 * max(1.0, abs(t)):
                    return 1, t, nout, nfev
                h *= 0.25
                continue
            for i in range(ns):
                err[i] = h * (71.0 / 57600.0 * k1[i] - 71.0 / 16695.0 * k3[i] + 71.0 / 1920.0 * k4[i]
                              - 17253.0 / 339200.0 * k5[i] + 22.0 / 525.0 * k6[i] - 1.0 / 40.0 * k7[i])
            en = _norm(err, y, ynew, rtol, atol, ns)
            if not (en == en):  # NaN
                return 2, t, nout, nfev
            if en <= 1.0:
                tnew = tb if last else t + h
                # dense output (Hairer's contd5) for the requested times in (t, tnew]
                while nout < nt and t_out[nout] <= tnew:
                    th = (t_out[nout] - t) / h
                    th1 = 1.0 - th
                    for i in range(ns):
                        ydiff = ynew[i] - y[i]
                        bspl = h * k1[i] - ydiff
                        r5 = h * (-12715105075.0 / 11282082432.0 * k1[i] + 87487479700.0 / 32700410799.0 * k3[i]
                                  - 10690763975.0 / 1880347072.0 * k4[i] + 701980252875.0 / 199316789632.0 * k5[i]
                                  - 1453857185.0 / 822651844.0 * k6[i] + 69997945.0 / 29380423.0 * k7[i])
                        Y[nout, i] = y[i] + th * (ydiff + th1 * (bspl + th * (ydiff - h * k7[i] - bspl + th1 * r5)))
                    nout += 1
                bad = False
                for i in range(ns):
                    y[i] = ynew[i]
                    k1[i] = k7[i]
                    if not (abs(ynew[i]) < div_limit):
                        bad = True
                t = tnew
                if bad:
                    return 2, t, nout, nfev
                det_new = wk[4][0]  # the last stage was evaluated at (t, y)
                if det_new * det_prev < 0.0:
                    return 4, t, nout, nfev
                det_prev = det_new
                fac = 0.9 * en ** -0.2 if en > 0.0 else 10.0
                h = h * min(10.0, max(0.2, fac))
                if last:  # the step was cut to land on the segment end: keep the proposal
                    h = max(h, h_prop)
            else:
                h = h * max(0.2, 0.9 * en ** -0.2)
                if h < 1e-14 * max(1.0, abs(t)):
                    return 3, t, nout, nfev
    return 0, t, nout, nfev


@njit(cache=True)
def commands(T, S, seg, offsets, mats, sc, W, UV):
    """w_ext (and u_v) at output times; NaN where singular."""
    wk = _work(S.shape[1])
    w_ext, uv, xm, xi, vals, u, z, zd, v, xa, wp = wk
    for k in range(T.size):
        if _command(T[k], S[k], offsets[seg[k]], mats, sc, w_ext, uv, xm, xi, vals, u, z, zd, v, xa):
            for j in range(M):
                W[k, j] = np.nan
            for j in range(MABS):
                UV[k, j] = np.nan
        else:
            for j in range(M):
                W[k, j] = w_ext[j]
            for j in range(MABS):
                UV[k, j] = uv[j]
'''


def _array_literal(a) -> str:
    return "np.array([" + ", ".join(str(int(v)) for v in a) + "], dtype=np.int64)"


def _module_source(lin, plant, layout) -> str:
    from .linearization import prolong

    ext_plant = prolong(plant, dict(lin.prolongation))
    ext = lin.extended_system
    n, n0, m = ext.n, plant.n, ext.m
    plant_src, _ = kernel_source(plant.rhs, [plant.states, plant.inputs], name="plant_f", subs=dict(plant.params))
    T_src, _ = kernel_source(lin.T_expr, [ext.states], name="design_T", subs=dict(ext.params))
    in_src, _ = kernel_source(list(lin._input_exprs), [ext.states], name="design_in", subs=dict(ext.params))
    src = np.full(m, -1)
    ends = np.full(m, -1)
    k = n0
    for j, w in enumerate(plant.input_names):
        kj = dict(lin.prolongation).get(w, 0)
        if kj:
            src[j], ends[j] = k, k + kj - 1
            k += kj
    assert k == ext_plant.n == n
    offs = layout.offsets
    abs_xi = layout.abstract_xi
    ch_r = [layout.degrees[i] for i in layout.abstracted]
    ch_off = np.cumsum([0] + ch_r[:-1])
    aux = list(layout.auxiliary)
    consts = {
        "N": n,
        "N0": n0,
        "M": m,
        "NVALS": 1 + 2 * m * m + m,
        "NABS": int(abs_xi.size),
        "MABS": len(layout.abstracted),
        "NAUX": len(aux),
    }
    lines = [
        "# generated by hierflat.engine: closed-loop kernels for",
        f"#   design: {lin.system.name} {dict(lin.prolongation)}; plant: {plant.name}",
        "import math",
        "import numpy as np",
        "from numba import njit",
        "",
    ]
    lines += [f"{k_} = {v_}" for k_, v_ in consts.items()]
    lines += [
        "PZ = __PZ__",
        "KV = __KV__",
        f"ABS_XI = {_array_literal(abs_xi)}",
        f"ABS_U = {_array_literal(layout.abstracted)}",
        f"CH_OFF = {_array_literal(ch_off)}",
        f"CH_R = {_array_literal(ch_r)}",
        f"AUX_U = {_array_literal(aux)}",
        f"AUX_OFF = {_array_literal([offs[i] for i in aux])}",
        f"AUX_R = {_array_literal([layout.degrees[i] for i in aux])}",
        f"SRC = {_array_literal(src)}",
        f"ENDS = {_array_literal(ends)}",
        "",
    ]
    for ksrc in (plant_src, T_src, in_src):
        lines.append("@njit(cache=True)")
        lines.append(ksrc)
    return "\n".join(lines) + _LOOP


def _load(source: str):
    key = hashlib.sha256(source.encode()).hexdigest()[:24]
    with _LOCK:
        mod = _LOADED.get(key)
        if mod is not None:
            return mod
        folder = cache_dir()
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"hf_{key}.py"
        if not path.exists() or path.read_text() != source:
            tmp = path.with_suffix(f".tmp{os.getpid()}")
            tmp.write_text(source)
            os.replace(tmp, path)
        name = f"hierflat_kernels_{key}"
        spec = importlib.util.spec_from_file_location(name, path)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
        _LOADED[key] = mod
        return mod


def plan_polynomial(plan, max_degree: int = 40):
    """A polynomial plan as ``(centre, half_width, coefficients)``, or None if it is not polynomial.

    ``z(t) = Σ_k c_k σ^k`` with ``σ = (t − centre) / half_width`` on the plan's
    interval (well conditioned for high degrees).  The coefficients come from
    the plan's exact derivatives at the centre and are checked against
    ``plan.z`` and ``plan.v`` at several times.
    """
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
    for t in t0 + (tf - t0) * np.array([0.0, 0.13, 0.37, 0.5, 0.71, 0.94, 1.0]):
        sig = (t - tc) / hw
        ref = np.atleast_1d(np.asarray(plan.z(t), dtype=float))
        if not np.allclose(P.polyval(sig, coef.T), ref, rtol=1e-9, atol=1e-9 * (1 + np.max(np.abs(ref)))):
            return None
        dref = np.atleast_1d(np.asarray(plan.v(t), dtype=float))
        dval = P.polyval(sig, P.polyder(coef.T)) / hw if coef.shape[1] > 1 else 0 * dref
        if not np.allclose(dval, dref, rtol=1e-8, atol=1e-8 * (1 + np.max(np.abs(dref)))):
            return None
    return tc, hw, np.ascontiguousarray(coef)


@dataclass(frozen=True, eq=False)
class ClosedLoopKernels:
    """The compiled module for one (design, plant, layout) and how to feed it."""

    module: object
    source: str

    def mats(self, controller, dist) -> tuple:
        sf = controller.simulation_function
        ab = sf.abstraction
        lay = controller.layout
        m = controller.linearization.m
        tc, hw, coef = plan_polynomial(controller.plan)
        aux = list(lay.auxiliary)
        rmax = max([lay.degrees[i] for i in range(len(lay.degrees))] + [1])
        aux_g = np.zeros((max(len(aux), 1), rmax))
        aux_ref = np.zeros((max(len(aux), 1), rmax + 1))
        for k, i in enumerate(aux):
            loop = controller.auxiliary[i]
            aux_g[k, : loop.order] = loop.gains
            aux_ref[k, : loop.order + 1] = loop.reference_derivatives(0.0)
        trk = np.zeros((max(len(lay.abstracted), 1), rmax))
        gains = getattr(controller, "tracking_gains", None)
        if gains is not None:
            for k, g in enumerate(gains):
                trk[k, : g.size] = g
        rs = ab.system
        d = np.zeros((1, m)) if dist is None else np.asarray(dist, dtype=float).reshape(1, m)
        c = np.ascontiguousarray
        return (
            c(sf.R, dtype=float), c(ab.Q, dtype=float), c(sf.K, dtype=float), c(ab.P, dtype=float),
            c(np.linalg.pinv(ab.G)), c(ab.F, dtype=float), c(coef), aux_g, aux_ref, trk,
            c(rs.A, dtype=float), c(rs.B, dtype=float), d,
        ), (tc, hw)


def kernels_for(controller, plant) -> ClosedLoopKernels:
    """Generate (or fetch from the cache) the compiled closed loop for ``controller`` on ``plant``."""
    ab = controller.simulation_function.abstraction
    lin = controller.linearization
    key = (plant.fingerprint, controller.layout, ab.p, ab.k)
    hit = lin._engine_memo.get(key)
    if hit is not None:
        return hit
    source = _module_source(lin, plant, controller.layout)
    source = source.replace("__PZ__", str(ab.p)).replace("__KV__", str(ab.k))
    kern = ClosedLoopKernels(_load(source), source)
    lin._engine_memo[key] = kern
    return kern


def unsupported_reason(controller, disturbance, t_end: float | None = None) -> str | None:
    """Why the compiled engine cannot run this scenario (None if it can)."""
    if disturbance is not None and callable(disturbance):
        return "a time-varying (callable) disturbance"
    for loop in controller.auxiliary.values():
        if callable(loop.reference):
            return "a time-varying auxiliary reference"
    if t_end is not None and t_end > float(controller.plan.tf):
        return "a plan held beyond its end time"
    if plan_polynomial(controller.plan) is None:
        return "a plan that is not polynomial"
    try:
        import numba  # noqa: F401
    except ImportError:  # pragma: no cover - numba is a dependency
        return "numba is not installed"
    return None
