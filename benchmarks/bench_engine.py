"""Benchmark: the compiled engine on the paper's two-level scenario (one run, and batches of 1,000).

Prints, on this machine:

1. cold compile (fresh kernel cache, ``$HIERFLAT_CACHE_DIR`` in a new process)
   and warm start (a new process with the cache populated), medians of 3, for
   the loop built by the C compiler and by numba (``$HIERFLAT_JIT``);
2. one 20 s run: python-control's ``input_output_response`` on the identical
   closed loop (hierflat's ``closed_loop_iosystem``), the engine's single-run
   kernel (prepared inputs), and ``hierflat.simulate`` end to end; ratios and
   the agreement of the final states (also against DOP853 at rtol 1e-12);
3. 1,000 twenty-second runs in one batch (``simulate_batch``, all cores):
   with constant measurement biases, and with 100 Hz sampled uniform noise;
   wall time including preparation and the kernel time alone, medians of 3;
4. the sampled accuracy check: a few runs of each batch against scipy's
   DOP853 at rtol 1e-11.

Timings are printed, never asserted.  Run:  python benchmarks/bench_engine.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from collections import Counter
from pathlib import Path

import numpy as np

_PROBE = textwrap.dedent(
    """
    import json, time
    t0 = time.perf_counter()
    from hierflat.engine import RunSpec, kernels_for, simulate_batch
    from hierflat.scenario import load_scenarios
    b = load_scenarios("paper_quadrotor")["two_level"].build()
    import sys
    t1 = time.perf_counter()
    kern = kernels_for(b.controller, b.plant)                          # (numba imported on first use)
    t2 = time.perf_counter()
    b.run()                                                            # single-run kernel
    t3 = time.perf_counter()
    simulate_batch(b.plant, [RunSpec(b.controller, b.x0)], b.t_span)   # batch kernel
    t4 = time.perf_counter()
    print(json.dumps({"setup": t1 - t0, "codegen": t2 - t1, "single": t3 - t2, "batch": t4 - t3,
                      "numba_imported": "numba" in sys.modules, "build": type(kern.module).__name__}))
    """
)


# numba's own fixed cost of a warm start: the first call of any cached function in a new process (numba
# initializes its typing and target registries then), whatever the function; the floor under ours
_FLOOR_MODULE = "from numba import njit\n\n\n@njit(cache=True)\ndef f(x):\n    return x + 1.0\n"
_FLOOR = textwrap.dedent(
    """
    import json, sys, time
    import numba
    sys.path.insert(0, sys.argv[1])
    t0 = time.perf_counter()
    from hf_floor import f
    f(1.0)
    print(json.dumps({"floor": time.perf_counter() - t0}))
    """
)


def _probe(cache: str, script: str = _PROBE, jit: str = "auto") -> dict:
    env = dict(os.environ, HIERFLAT_CACHE_DIR=cache, NUMBA_CACHE_DIR=str(Path(cache) / "floor"), HIERFLAT_JIT=jit)
    out = subprocess.run([sys.executable, "-c", script, cache], env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def median_time(fn, repeats: int):
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def compile_times(repeats: int) -> None:
    print("1. compilation (paper two-level structure; each probe is a new process)")
    for jit, label in (("c", "built by the C compiler"), ("numba", "compiled by numba")):
        cold, warm = [], []
        for _ in range(repeats):
            with tempfile.TemporaryDirectory() as d:
                cold.append(_probe(d, jit=jit))
                warm.append(_probe(d, jit=jit))
        print(f"   {label} (HIERFLAT_JIT={jit}; the module loaded was a {cold[0]['build']}):")
        for what, rec in (("cold (empty cache)", cold), ("warm (cache populated)", warm)):
            tot = [r["codegen"] + r["single"] + r["batch"] for r in rec]
            med = {k: statistics.median(r[k] for r in rec) for k in ("setup", "codegen", "single", "batch")}
            print(
                f"      {what:24s}: {statistics.median(tot):6.2f} s  (code generation or loading "
                f"{med['codegen']:.2f} s, first single run {med['single']:.3f} s, first batch {med['batch']:.3f} s; "
                f"numba imported: {rec[0]['numba_imported']}; before that, imports and the scenario build "
                f"{med['setup']:.2f} s)"
            )
    floor = []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as d:
            Path(d, "hf_floor.py").write_text(_FLOOR_MODULE)
            _probe(d, _FLOOR)  # compiles and caches it
            floor.append(_probe(d, _FLOOR)["floor"])
    print(
        f"   numba's floor under a warm start: {statistics.median(floor):.2f} s (the first call of a one-line cached "
        "function in a new process, numba imported: numba loads its typing and target registries then)"
    )


def single_run(repeats: int) -> None:
    for name in ("two_level", "three_level"):
        _one_loop(name, repeats)


def _one_loop(name: str, repeats: int) -> None:
    import control as ct

    from hierflat.interop import closed_loop_iosystem
    from hierflat.scenario import load_scenarios
    from hierflat.simulation import simulate

    b = load_scenarios("paper_quadrotor")[name].build()
    plant, ctl, x0 = b.plant, b.controller, np.array(b.x0)
    T = np.linspace(0.0, 20.0, 2001)
    tol = dict(rtol=1e-8, atol=1e-10)
    print(f"\n2. one 20 s run of the paper's {name.replace('_', '-')} loop (rtol 1e-8, atol 1e-10)")
    cl = closed_loop_iosystem(plant, ctl)
    y0 = np.concatenate([x0, ctl.initial_state(x0)])
    few = max(3, repeats // 10)
    t_pc, resp = median_time(
        lambda: ct.input_output_response(cl, T, 0, y0, solve_ivp_method="RK45", solve_ivp_kwargs=tol), few
    )
    t_sp, sp_res = median_time(lambda: simulate(plant, ctl, x0, (0.0, 20.0), t_eval=T, method="RK45", **tol), few)
    ref = simulate(plant, ctl, x0, (0.0, 20.0), t_eval=T, method="DOP853", rtol=1e-12, atol=1e-13)
    x_pc = resp.states[: x0.size, -1]
    print(f"   python-control input_output_response (scipy RK45) : {t_pc * 1e3:9.2f} ms")
    print(f"   hierflat.simulate(method='RK45') (scipy backend)  : {t_sp * 1e3:9.2f} ms")
    for integ in ("tsit5", "dopri5"):
        for nt in (2001, 2):
            x_k = _one_engine(plant, ctl, x0, y0, integ, nt, repeats, t_pc)
        print(
            f"      final state vs python-control {np.max(np.abs(x_k - x_pc)):.1e}, vs the scipy backend "
            f"{np.max(np.abs(x_k - sp_res.x[-1])):.1e}, vs DOP853 at 1e-12 {np.max(np.abs(x_k - ref.x[-1])):.1e}"
        )


def _one_engine(plant, ctl, x0, y0, integ: str, nt: int, repeats: int, t_pc: float) -> np.ndarray:
    from hierflat.engine import kernels_for, run_single
    from hierflat.simulation import simulate

    kern = kernels_for(ctl, plant, integ)
    prm = kern.parameters(ctl)
    br, off, tt = np.array([0.0, 20.0]), np.zeros((1, x0.size)), np.linspace(0.0, 20.0, nt)
    t_k, out = median_time(lambda: run_single(kern, prm, y0, br, off, tt, 1e-8, 1e-10, np.inf, 1e6), repeats * 5)
    kw = dict(t_eval=nt, integrator=integ, rtol=1e-8, atol=1e-10)
    t_sim, _ = median_time(lambda: simulate(plant, ctl, x0, (0.0, 20.0), **kw), repeats * 5)
    nfev = out[2]
    label = "2001 output times" if nt > 2 else "end state only"
    print(
        f"   {integ:6s} {label:17s}: simulate {t_sim * 1e3:6.3f} ms ({t_pc / t_sim:5.0f}x python-control), "
        f"kernel {t_k * 1e3:6.3f} ms, outside the kernel {(t_sim - t_k) * 1e6:5.0f} us; {nfev} rhs "
        f"evaluations, {t_k / nfev * 1e9:4.0f} ns each incl. step control" + (" and outputs" if nt > 2 else "")
    )
    return out[4][-1][: x0.size]


def batch_cases(ctl, plant, x0, n_runs: int) -> dict:
    """The two 1,000-run batches of the benchmarks (constant biases; 100 Hz sampled noise), by label."""
    from hierflat.engine import RunSpec
    from hierflat.noise import ConstantBias, UniformNoise

    rng = np.random.default_rng(0)
    return {
        "constant biases (each run: a bias vector, uniform in [-0.2, 0.2] per state)": [
            RunSpec(ctl, x0, noise=ConstantBias(rng.uniform(-0.2, 0.2, plant.n))) for _ in range(n_runs)
        ],
        "100 Hz sampled uniform noise (magnitude 0 to 0.2, one seed per run)": [
            RunSpec(ctl, x0, noise=UniformNoise(float(a), rate=100.0, seed=i))
            for i, a in enumerate(np.linspace(0.0, 0.2, n_runs))
        ],
    }


def batches(n_runs: int, repeats: int, n_check: int) -> None:
    from hierflat.engine import simulate_batch
    from hierflat.scenario import load_scenarios
    from hierflat.simulation import simulate

    b = load_scenarios("paper_quadrotor")["two_level"].build()
    plant, ctl, x0 = b.plant, b.controller, np.array(b.x0)
    cases = batch_cases(ctl, plant, x0, n_runs)
    nthreads = os.cpu_count()
    print(f"\n3. {n_runs} twenty-second runs in one batch (simulate_batch, {nthreads} threads; medians of {repeats})")
    simulate_batch(plant, cases[next(iter(cases))][:2], (0.0, 20.0))  # warm
    checks = []
    for label, runs in cases.items():
        walls, kern = [], []
        out = None
        for _ in range(repeats):
            out = simulate_batch(plant, runs, (0.0, 20.0))
            walls.append(out.wall_time)
            kern.append(out.integration_time)
        one = simulate_batch(plant, runs[: max(1, n_runs // 10)], (0.0, 20.0), threads=1)
        st = Counter(s.value for s in out.status)
        print(f"   {label}")
        print(
            f"      wall {statistics.median(walls):6.3f} s (kernel {statistics.median(kern):6.3f} s), "
            f"{n_runs / statistics.median(walls):7.0f} runs/s; {np.mean(out.rhs_evaluations):.0f} rhs evaluations "
            f"per run; statuses {dict(st)}; bound held {int(np.sum(out.bound_held))}/{n_runs}"
        )
        print(
            f"      one thread, {len(one)} runs: kernel {one.integration_time:.3f} s "
            f"({one.integration_time / len(one) * 1e3:.2f} ms per run)"
        )
        checks.append((label, runs, out))
    print(f"\n4. sampled accuracy check: {n_check} runs of each batch against scipy DOP853 (rtol 1e-11, atol 1e-13)")
    pick = np.random.default_rng(1)
    for label, runs, out in checks:
        idx = sorted(pick.choice(len(runs), size=n_check, replace=False))
        dx = de = 0.0
        agree = True
        t0 = time.perf_counter()
        for i in idx:
            r = runs[i]
            ref = simulate(plant, ctl, r.x0, (0.0, 20.0), noise=r.noise, method="DOP853", rtol=1e-11, atol=1e-13)
            agree &= ref.status is out.status[i]
            if ref.ok:
                dx = max(dx, float(np.max(np.abs(ref.x[-1] - out.x_final[i]))))
                de = max(de, abs(ref.max_output_error - out.max_output_error[i]))
        ok = agree and dx < 1e-6 and de < 1e-6
        print(
            f"   {label.split(' (')[0]}: runs {list(map(int, idx))}: statuses agree {agree}, "
            f"max |x_final - ref| = {dx:.2e}, max |max error - ref| = {de:.2e} -> {'passed' if ok else 'FAILED'} "
            f"({time.perf_counter() - t0:.1f} s)"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats and 200-run batches")
    args = ap.parse_args()
    print(f"machine: {os.cpu_count()} CPUs; load average {os.getloadavg()[0]:.2f} at start")
    compile_times(1 if args.quick else 3)
    single_run(5 if args.quick else 20)
    batches(200 if args.quick else 1000, 1 if args.quick else 3, 2 if args.quick else 4)
    print(f"\nload average {os.getloadavg()[0]:.2f} at the end (other processes on the machine skew timings)")


if __name__ == "__main__":
    main()
