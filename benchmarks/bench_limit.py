"""Benchmark: hierflat.simulate against a minimal closed loop, in one process (issue 10's "limit").

The limit is the paper's two-level loop (λ = 3, printed K_b, R = 119.868, x_e(t0), 20 s, rtol 1e-8 / atol
1e-10) written as directly as numba allows: the model's straight-line kernels (T, the input map and the
plant, generated from the symbolic model with its parameter values as literals), the law as straight-line
code with the design's numbers as literals and its zeros skipped, everything inlined, and a Dormand–Prince 5(4)
loop with scipy's step control (``solve_ivp``'s error norm and safety factor; no allocation inside the run), no
output grid, no observations, no singular-set tracking.  It is what a careful person would hand-write for
this one loop; the ratios to it are the measure of issue 10's targets on a machine whose speed varies.

Prints the limit's time per run and per right-hand-side evaluation, ``hierflat.simulate`` (end state only)
and its compiled kernel alone on the same loop, their ratios, and the agreement of the final states.
Timings are printed, never asserted.  Run:  python benchmarks/bench_limit.py
"""

from __future__ import annotations

import math
import statistics
import time

import numpy as np


def _build():
    from numba import njit

    from hierflat.codegen import kernel_source
    from hierflat.scenario import load_scenarios

    b = load_scenarios("paper_quadrotor")["two_level"].build()
    ctl, plant = b.controller, b.plant
    lin = ctl.linearization
    ext = lin.extended_system
    n, m = lin.n, lin.m
    tin_src, _ = kernel_source(list(lin.T_expr) + list(lin._input_exprs), [ext.states], name="tin",
                               subs=dict(ext.params))  # fmt: skip
    pf_src, _ = kernel_source(plant.rhs, [plant.states, plant.inputs], name="pf", subs=dict(plant.params))
    assert tuple(plant.input_names) == ("w1", "w2", "w3", "w4") and dict(lin.prolongation) == {"w1": 2}
    ns = {"math": math}
    exec(tin_src, ns)
    exec(pf_src, ns)
    tin, pf = njit(ns["tin"], inline="always"), njit(ns["pf"], inline="always")
    d = ctl.describe()
    M = {k: np.ascontiguousarray(v) for k, v in d.matrices.items()}
    K, mP, Mz, Mzd, Su, Gaux, aux0 = (M[k] for k in ("K", "mP", "Mz", "Mzd", "Su", "Gaux", "aux0"))
    xi_abs = np.asarray(ctl.layout.abstract_xi)
    plan = ctl.plan
    z0, zf = np.asarray(plan.z(plan.t0), dtype=float), np.asarray(plan.z(plan.tf), dtype=float)
    t0p, tfp = float(plan.t0), float(plan.tf)
    zd = (zf - z0) / (tfp - t0p)
    nabs, mabs, pz = xi_abs.size, K.shape[0], z0.size
    n0 = plant.n

    # the law as straight-line text: every matrix entry a literal, zeros skipped (what a hand-writer unrolls)
    def lin_comb(terms):
        parts = [f"{float(v)!r} * {src}" for v, src in terms if v != 0.0]
        return " + ".join(parts) if parts else "0.0"

    L = ["def rhs(t, y, out, tv):", "    tin(y, tv)"]
    L += [f"    z{j} = {float(z0[j])!r} + {float(zd[j])!r} * (t - {t0p!r})" for j in range(pz)]
    for i in range(nabs):
        L.append(f"    e{i} = tv[{int(xi_abs[i])}] + " + lin_comb([(mP[i, j], f"z{j}") for j in range(pz)]))
    for i in range(mabs):
        const = float(sum(Mzd[i, j] * zd[j] for j in range(pz)))
        L.append(f"    uv{i} = {const!r} + " + lin_comb([(K[i, j], f"e{j}") for j in range(nabs)]
                                                 + [(Mz[i, j], f"z{j}") for j in range(pz)]))  # fmt: skip
    for i in range(m):
        L.append(f"    u{i} = {float(aux0[i, 0])!r} + " + lin_comb([(Su[i, j], f"uv{j}") for j in range(mabs)]
                                                     + [(Gaux[i, j], f"tv[{j}]") for j in range(n)]))  # fmt: skip
    for i in range(m):
        adj = " + ".join(f"tv[{n + 1 + m * m + i * m + j}] * u{j}" for j in range(m))
        L.append(f"    w{i} = ({adj} - tv[{n + 1 + 2 * m * m + i}]) / tv[{n}]")
    L.append(f"    pf(y, (y[{n0}], w1, w2, w3), out)")
    L += [f"    out[{n0}] = y[{n0 + 1}]", f"    out[{n0 + 1}] = w0", "    return 0"]
    ns["tin"], ns["pf"] = tin, pf
    exec("\n".join(L), ns)
    rhs = njit(ns["rhs"], inline="always")

    A = np.array([[0, 0, 0, 0, 0, 0], [1 / 5, 0, 0, 0, 0, 0], [3 / 40, 9 / 40, 0, 0, 0, 0],
                  [44 / 45, -56 / 15, 32 / 9, 0, 0, 0], [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729, 0, 0],
                  [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656, 0]])  # fmt: skip
    Bw = np.array([35 / 384, 0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84])
    C = np.array([0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1])
    E = np.array([-71 / 57600, 0, 71 / 16695, -71 / 1920, 17253 / 339200, -22 / 525, 1 / 40])

    @njit(nogil=True)
    def run(y0, t0, tf, rtol, atol, h0):
        ns_ = y0.size
        y, yn, ks = y0.copy(), np.empty(ns_), np.empty((7, ns_))
        tmp = np.empty(ns_)
        tv = np.empty(n + 1 + 2 * m * m + m)
        t, h, nfev = t0, h0, 0
        rhs(t, y, ks[0], tv)
        nfev += 1
        while t < tf:
            if t + h > tf:
                h = tf - t
            while True:
                for s in range(1, 6):
                    for i in range(ns_):
                        acc = y[i]
                        for r in range(s):
                            acc += h * A[s, r] * ks[r, i]
                        tmp[i] = acc
                    rhs(t + C[s] * h, tmp, ks[s], tv)
                for i in range(ns_):
                    acc = y[i]
                    for r in range(6):
                        acc += h * Bw[r] * ks[r, i]
                    yn[i] = acc
                rhs(t + h, yn, ks[6], tv)
                nfev += 6
                err = 0.0
                for i in range(ns_):
                    acc = 0.0
                    for r in range(7):
                        acc += E[r] * ks[r, i]
                    sc = atol + rtol * max(abs(y[i]), abs(yn[i]))
                    err += (h * acc / sc) ** 2
                err = math.sqrt(err / ns_)
                if err < 1.0:
                    fac = 10.0 if err == 0.0 else min(10.0, 0.9 * err**-0.2)
                    t += h
                    h *= fac
                    for i in range(ns_):
                        y[i] = yn[i]
                        ks[0, i] = ks[6, i]
                    break
                h *= max(0.2, 0.9 * err**-0.2)
        return y, nfev

    return b, run


def _median(fn, n):
    ts, out = [], None
    for _ in range(n):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), out


def main() -> None:
    from hierflat.engine import kernels_for, run_single
    from hierflat.simulation import simulate

    b, run = _build()
    ctl, plant, x0 = b.controller, b.plant, np.array(b.x0, dtype=float)
    h0 = 1e-3
    run(x0, 0.0, 20.0, 1e-8, 1e-10, h0)  # compile
    t_lim, (y_lim, nfev) = _median(lambda: run(x0, 0.0, 20.0, 1e-8, 1e-10, h0), 50)
    for integ in ("dopri5", "tsit5"):
        kern = kernels_for(ctl, plant, integ)
        prm = kern.parameters(ctl)
        br, off, tt = np.array([0.0, 20.0]), np.zeros((1, x0.size)), np.linspace(0.0, 20.0, 2)
        t_k, out = _median(
            lambda k=kern, p=prm, a=(br, off, tt): run_single(k, p, x0, *a, 1e-8, 1e-10, np.inf, 1e6), 50
        )
        kw = dict(t_eval=2, integrator=integ, rtol=1e-8, atol=1e-10)
        t_s, res = _median(lambda kw=kw: simulate(plant, ctl, x0, (0.0, 20.0), **kw), 50)
        print(f"{integ}: simulate {t_s * 1e3:.3f} ms ({t_s / t_lim:.2f}x the limit), its kernel {t_k * 1e3:.3f} ms "
              f"({t_k / t_lim:.2f}x; {out[2]} evaluations, {t_k / out[2] * 1e9:.0f} ns each); final states differ "
              f"from the limit's by {np.max(np.abs(res.x[-1] - y_lim)):.1e}")  # fmt: skip
    print(
        f"limit (hand-written DP5 loop): {t_lim * 1e3:.3f} ms per run, {nfev} evaluations, "
        f"{t_lim / nfev * 1e9:.0f} ns each including step control"
    )


if __name__ == "__main__":
    main()
