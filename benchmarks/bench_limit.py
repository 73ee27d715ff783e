"""Benchmark: hierflat.simulate and simulate_batch against a minimal closed loop, in one process (the "limit").

The limit is the paper's two-level loop (λ = 3, printed K_b, R = 119.868, x_e(t0), 20 s, rtol 1e-8 / atol
1e-10), and its three-level loop (λ = 10, u^F gains [40 70 50 12]), each written as directly as numba allows:
the model's straight-line kernels (T, the input map and the plant, generated from the symbolic model with its
parameter values as literals), the law as straight-line code written from the hierarchy's description (its
affine operations in order) with the design's numbers as literals, its zeros skipped and its constant terms
folded, everything inlined, and a Dormand–Prince 5(4)
loop with scipy's step control (``solve_ivp``'s error norm and safety factor; no allocation inside the run), no
output grid, no observations, no singular-set tracking.  It is what a careful person would hand-write for
each loop; the ratios to it measure the engine on a machine whose speed varies.

Prints, for both loops, the limit's time per run and per right-hand-side evaluation, ``hierflat.simulate``
(end state only) and its compiled kernel alone on the same loop, their ratios, and the agreement of the final
states (the plant's and, three-level, ξ_d).  Then, on the two-level loop,
1,000-run batches (constant biases; 100 Hz sampled noise, the same samples for both): the limit loop over
the runs in the same threads, bare and computing the batch's figures at its 2001 output times (dense output,
the law at the measured state, max ‖y − η‖, peaks), beside ``simulate_batch`` with both pairs, with the
agreement of final states and largest errors.
Timings are printed, never asserted.  Run:  python benchmarks/bench_limit.py [--runs N] [--repeats K]
"""

from __future__ import annotations

import math
import os
import statistics
import time

import numpy as np


def _build(name: str = "two_level"):
    from numba import njit

    from hierflat.codegen import kernel_source
    from hierflat.scenario import load_scenarios

    b = load_scenarios("paper_quadrotor")[name].build()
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
    M = {k: np.asarray(v, dtype=float) for k, v in d.matrices.items()}
    xi_abs = np.asarray(ctl.layout.abstract_xi)
    plan = ctl.plan
    z0, zf = np.asarray(plan.z(plan.t0), dtype=float), np.asarray(plan.z(plan.tf), dtype=float)
    t0p, tfp = float(plan.t0), float(plan.tf)
    zd = (zf - z0) / (tfp - t0p)
    nabs, mabs, pz = xi_abs.size, M["K"].shape[0], z0.size
    n0 = plant.n
    nc = d.n_states  # the controller's states (ξ_d of the three-level hierarchy), after the plant's in y

    # the law as straight-line text, written from the hierarchy's description (its affine operations in order)
    # with every matrix entry a literal, zeros skipped and the constant terms folded (what a hand-writer
    # unrolls).  _law(t, xm, tv, wv): the commands at the measured state xm into wv; rhs(t, y, out, tv): the
    # closed loop measured exactly (the single runs); rhs_o(t, y, out, tv, off, xm, wv): measured as y + off
    # (the batches, two-level)
    def lin_comb(terms):
        parts = [f"{float(v)!r} * {src}" for v, src in terms if v != 0.0]
        return " + ".join(parts) if parts else "0.0"

    def law(meas):
        L = [f"    tin({meas}, tv)"]
        L += [f"    z{j} = {float(z0[j])!r} + {float(zd[j])!r} * (t - {t0p!r})" for j in range(pz)]
        source = {"xi": lambda j: f"tv[{j}]", "c": lambda j: f"{meas}[{n + j}]", "z": lambda j: f"z{j}"}
        for op in d.ops:
            if op.observe:  # (the figures: not the law)
                continue
            for i in range(op.size):
                const, terms = (float(M[op.const][i, 0]) if op.const else 0.0), []
                for mat, src in op.terms:
                    for j, v in enumerate(M[mat][i]):
                        if v == 0.0:
                            continue
                        if src == "zd":  # the plan's constant velocity: folded into the constant
                            const += float(v) * float(zd[j])
                        else:
                            terms.append((v, source[src](j) if src in source else f"{src}{j}"))
                head = f"{const!r} + " if const != 0.0 else ""
                L.append(f"    {op.dst}{i} = {head}{lin_comb(terms)}")
        for i in range(m):
            adj = " + ".join(f"tv[{n + 1 + m * m + i * m + j}] * u{j}" for j in range(m))
            L.append(f"    w{i} = ({adj} - tv[{n + 1 + 2 * m * m + i}]) / tv[{n}]")
        return L

    assert nabs == M["K"].shape[1] and mabs == pz
    tail = [f"    pf(y, (y[{n0}], w1, w2, w3), out)", f"    out[{n0}] = y[{n0 + 1}]", f"    out[{n0 + 1}] = w0",
            *[f"    out[{n + i}] = dc{i}" for i in range(nc)], "    return 0"]  # fmt: skip
    L = ["def rhs(t, y, out, tv):", *law("y"), *tail]
    L += ["def _law(t, xm, tv, wv):", *law("xm"), *[f"    wv[{i}] = w{i}" for i in range(m)], "    return 0"]
    L += ["def rhs_o(t, y, out, tv, off, xm, wv):", "    for i in range(off.size):", "        xm[i] = y[i] + off[i]",
          "    _law(t, xm, tv, wv)", *[f"    w{i} = wv[{i}]" for i in range(m)], *tail]  # fmt: skip
    # the batch's figures at an output time: ||y_abs - eta|| (the plan's z; H and Sy are selections here)
    H, Sy = M["H"], M["Sy"]
    assert np.array_equal(H, np.eye(pz)) and np.array_equal(Sy, np.eye(pz, Sy.shape[1]))
    L += ["def _error(t, y):"]
    L += [f"    z{j} = {float(z0[j])!r} + {float(zd[j])!r} * (t - {t0p!r})" for j in range(pz)]
    L.append("    return math.sqrt(" + " + ".join(f"(y[{j}] - z{j}) ** 2" for j in range(pz)) + ")")
    ns["tin"], ns["pf"] = tin, pf
    exec("\n".join(L), ns)
    rhs = njit(ns["rhs"], inline="always")
    ns["_law"] = njit(ns["_law"], inline="always")
    rhs_o = njit(ns["rhs_o"], inline="always")
    error = njit(ns["_error"], inline="always")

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

    from hierflat.sim.tableau import TABLEAUS

    P = np.ascontiguousarray(TABLEAUS["DOPRI5"].dense)  # Hairer's dense output of the pair (7 stages, degree 4)
    n_w, n_x = m, n

    @njit(nogil=True)
    def run_batch(y0, breaks, offsets, t_out, rtol, atol, h0, observe, st):
        # the same loop over noise segments (the offset of each held; the first stage re-evaluated at each
        # break, the step size kept, as the engine does), with the batch's figures at the output times when
        # observe: dense output there, the law at the measured state, max ||y_abs - eta||, peaks |w| and |x|
        ns_ = y0.size
        y, yn, ks = y0.copy(), np.empty(ns_), np.empty((7, ns_))
        tmp, yq, xm, wv = np.empty(ns_), np.empty(ns_), np.empty(ns_), np.empty(n_w)
        tv = np.empty(n + 1 + 2 * m * m + m)
        for i in range(st.size):
            st[i] = 0.0
        t, h, nfev, iout, nt = breaks[0], h0, 0, 0, t_out.size
        nseg = breaks.size - 1
        if observe:
            while iout < nt and t_out[iout] <= t:
                yq[:] = y
                _observe(t_out[iout], yq, offsets[0], xm, tv, wv, st)
                iout += 1
        for seg in range(nseg):
            tb = breaks[seg + 1]
            off = offsets[seg]
            rhs_o(t, y, ks[0], tv, off, xm, wv)
            nfev += 1
            while t < tb:
                h_prop = h
                last = t + h >= tb - 1e-12 * max(1.0, abs(tb))
                if last:
                    h = tb - t
                for s in range(1, 6):
                    for i in range(ns_):
                        acc = y[i]
                        for r in range(s):
                            acc += h * A[s, r] * ks[r, i]
                        tmp[i] = acc
                    rhs_o(t + C[s] * h, tmp, ks[s], tv, off, xm, wv)
                for i in range(ns_):
                    acc = y[i]
                    for r in range(6):
                        acc += h * Bw[r] * ks[r, i]
                    yn[i] = acc
                rhs_o(t + h, yn, ks[6], tv, off, xm, wv)
                nfev += 6
                err = 0.0
                for i in range(ns_):
                    acc = 0.0
                    for r in range(7):
                        acc += E[r] * ks[r, i]
                    sc = atol + rtol * max(abs(y[i]), abs(yn[i]))
                    err += (h * acc / sc) ** 2
                err = math.sqrt(err / ns_)
                if err <= 1.0:
                    tnew = tb if last else t + h
                    if observe:
                        while iout < nt and t_out[iout] <= tnew:
                            th = (t_out[iout] - t) / h
                            for i in range(ns_):
                                acc = 0.0
                                for r in range(7):
                                    wr = 0.0
                                    for j in range(P.shape[1] - 1, -1, -1):
                                        wr = wr * th + P[r, j]
                                    acc += th * wr * ks[r, i]
                                yq[i] = y[i] + h * acc
                            oq = offsets[seg + 1] if (t_out[iout] >= tb and seg + 1 < nseg) else off
                            _observe(t_out[iout], yq, oq, xm, tv, wv, st)
                            iout += 1
                    fac = 10.0 if err == 0.0 else min(10.0, 0.9 * err**-0.2)
                    t = tnew
                    h *= fac
                    if last:
                        h = max(h, h_prop)
                    for i in range(ns_):
                        y[i] = yn[i]
                        ks[0, i] = ks[6, i]
                else:
                    h *= max(0.2, 0.9 * err**-0.2)
        return y, nfev

    @njit(inline="always")
    def _observe(t, yq, off, xm, tv, wv, st):
        # st: [max error, peaks |w| (plant inputs: the prolonged w1 is a state), peaks |x|]
        for i in range(off.size):
            xm[i] = yq[i] + off[i]
        _law_o(t, xm, tv, wv)
        e = error(t, yq)
        if e > st[0]:
            st[0] = e
        a = abs(yq[n0])
        if a > st[1]:
            st[1] = a
        for j in range(1, n_w):
            a = abs(wv[j])
            if a > st[1 + j]:
                st[1 + j] = a
        for i in range(n_x):
            a = abs(yq[i])
            if a > st[1 + n_w + i]:
                st[1 + n_w + i] = a

    _law_o = ns["_law"]
    return b, run, run_batch


def _median(fn, n):
    ts, out = [], None
    for _ in range(n):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), out


def _limit_batch(run_batch, x0, schedules, times, observe, threads):
    """The limit loop over many runs in ``threads`` threads (GIL released): wall, final states, figures, evaluations."""
    from concurrent.futures import ThreadPoolExecutor

    R = len(schedules)
    XF, NF = np.empty((R, x0.size)), np.zeros(R, dtype=np.int64)
    ST = np.zeros((R, 1 + 4 + x0.size))

    def one(i):
        br, off = schedules[i]
        XF[i], NF[i] = run_batch(x0, br, off, times, 1e-8, 1e-10, 1e-3, observe, ST[i])

    t0 = time.perf_counter()
    with ThreadPoolExecutor(threads) as pool:
        list(pool.map(one, range(R)))
    return time.perf_counter() - t0, XF, ST, NF


def batches(b, run_batch, n_runs: int, repeats: int) -> None:
    """1,000-run batches against the limit loop over the same runs (same biases, same noise samples)."""
    from bench_engine import batch_cases  # (this folder: the runs bench_engine.py times)

    from hierflat.engine import simulate_batch
    from hierflat.noise import noise_schedule

    plant, ctl, x0 = b.plant, b.controller, np.array(b.x0, dtype=float)
    n = x0.size
    mask = np.zeros(n, dtype=bool)
    mask[: plant.n] = True  # (noise on the plant's states, not the compensator's: the batch's default)
    cases = batch_cases(ctl, plant, x0, n_runs)  # (the same runs as bench_engine.py's)
    threads = os.cpu_count() or 1
    times = np.linspace(0.0, 20.0, 2001)  # (the batch's default output grid: 100 per unit time)
    print(f"\n{n_runs} runs in one batch, {threads} threads, medians of {repeats} (simulate_batch against the limit "
          f"loop over the same runs, in the same threads)")  # fmt: skip
    for integ in ("dopri5", "tsit5"):  # (warm)
        simulate_batch(plant, cases[next(iter(cases))][:2], (0.0, 20.0), integrator=integ)
    for label, runs in cases.items():
        sched = [noise_schedule(r.noise, n, 0.0, 20.0, mask) for r in runs]
        _limit_batch(run_batch, x0, sched[:2], times, True, threads)  # compile
        # interleaved (limit bare, limit with figures, dopri5, tsit5; repeated), so that a drift of the machine's
        # speed during the benchmark (a host that throttles under load) falls on all four alike
        bare, full, batch = [], [], {"dopri5": [], "tsit5": []}
        for _ in range(repeats):
            bare.append(_limit_batch(run_batch, x0, sched, times, False, threads))
            full.append(_limit_batch(run_batch, x0, sched, times, True, threads))
            for integ, outs in batch.items():
                outs.append(simulate_batch(plant, runs, (0.0, 20.0), integrator=integ))
        t_bare, t_full = statistics.median(r[0] for r in bare), statistics.median(r[0] for r in full)
        _, XF, ST, NF = full[-1]
        print(f"   {label}")
        print(f"      limit, no figures            : {t_bare:6.3f} s ({np.mean(NF):.0f} evaluations per run)")
        print(f"      limit, the batch's figures   : {t_full:6.3f} s (at the {times.size} output times: dense "
              f"output, the law, max ||y - eta||, peaks)")  # fmt: skip
        for integ, outs in batch.items():
            wall = statistics.median(o.wall_time for o in outs)
            kern = statistics.median(o.integration_time for o in outs)
            o = outs[-1]
            same = ""
            if integ == "dopri5":
                same = (f"; vs the limit: final states {np.max(np.abs(o.x_final - XF)):.1e}, max errors "
                        f"{np.max(np.abs(o.max_output_error - ST[:, 0])):.1e}")  # fmt: skip
            print(f"      simulate_batch ({integ}) : {wall:6.3f} s = {wall / t_bare:.2f}x the bare limit, "
                  f"{wall / t_full:.2f}x the limit with figures (kernel {kern:.3f} s; "
                  f"{np.mean(o.rhs_evaluations):.0f} evaluations per run{same})")  # fmt: skip


def main() -> None:
    import argparse

    from hierflat.engine import kernels_for, run_single
    from hierflat.simulation import simulate

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1000, help="runs per batch (default 1000; 0: single runs only)")
    ap.add_argument("--repeats", type=int, default=3, help="batch timings are medians of this many (default 3)")
    args = ap.parse_args()
    for name in ("two_level", "three_level"):
        b, run, run_batch = _build(name)
        if name == "two_level":
            two = (b, run_batch)
        ctl, plant, x0 = b.controller, b.plant, np.array(b.x0, dtype=float)
        y0 = np.concatenate([x0, ctl.initial_state(x0)])  # (the three-level hierarchy's ξ_d after the plant)
        run(y0, 0.0, 20.0, 1e-8, 1e-10, 1e-3)  # compile
        t_lim, (y_lim, nfev) = _median(lambda r=run, y=y0: r(y, 0.0, 20.0, 1e-8, 1e-10, 1e-3), 50)
        print(
            f"{name.replace('_', '-')} loop: limit (hand-written DP5 loop): {t_lim * 1e3:.3f} ms per run, {nfev} "
            f"evaluations, {t_lim / nfev * 1e9:.0f} ns each including step control"
        )
        for integ in ("dopri5", "tsit5"):
            kern = kernels_for(ctl, plant, integ)
            prm = kern.parameters(ctl)
            br, off, tt = np.array([0.0, 20.0]), np.zeros((1, y0.size)), np.linspace(0.0, 20.0, 2)
            t_k, out = _median(
                lambda k=kern, p=prm, a=(br, off, tt), y=y0: run_single(k, p, y, *a, 1e-8, 1e-10, np.inf, 1e6), 50
            )
            kw = dict(t_eval=2, integrator=integ, rtol=1e-8, atol=1e-10)
            t_s, res = _median(lambda kw=kw, c=ctl, p=plant, x=x0: simulate(p, c, x, (0.0, 20.0), **kw), 50)
            end = np.concatenate([res.x[-1], res.xi_d[-1] if res.xi_d is not None else []])
            print(f"   {integ}: simulate {t_s * 1e3:.3f} ms ({t_s / t_lim:.2f}x the limit), its kernel "
                  f"{t_k * 1e3:.3f} ms ({t_k / t_lim:.2f}x; {out[2]} evaluations, {t_k / out[2] * 1e9:.0f} ns each = "
                  f"{t_k / out[2] / (t_lim / nfev):.2f}x the limit's), outside the kernel {(t_s - t_k) * 1e6:.0f} us "
                  f"({(t_s - t_k) / t_lim:.2f}x the limit); final states differ from the limit's by "
                  f"{np.max(np.abs(end - y_lim)):.1e}")  # fmt: skip
    if args.runs > 0:
        batches(*two, args.runs, args.repeats)


if __name__ == "__main__":
    main()
