"""Benchmark: the exported C controller of the paper's quadrotor (two- and three-level), on this machine.

Prints, for each hierarchy:

1. nanoseconds per ``NAME_output`` and per ``NAME_step`` call in double and in float, timed in C by a driver
   compiled with the export's flags (``-O2``; medians of 5 runs of 200,000 calls over 64 different states,
   so that nothing is hoisted out of the loop), beside the Python controller's ``output`` on the same states
   in this process (the ratio);
2. the size of the compiled object (``size``: text, data, bss);
3. the float build's largest relative error against double (the export's check, at 64 random states), and the
   double build's against the Python controller.

Timings are printed, never asserted.  Run:  python benchmarks/bench_export_c.py
"""

from __future__ import annotations

import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

DRIVER = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <time.h>
#include "NAME.h"
#include "states.h"

static double now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

int main(void)
{
    REAL w[NAME_UP_NW], c[NAME_UP_NC + 1];
    REAL acc = 0;
    long k, calls = 200000;
    int r, bad = 0;
    double t0, t1;
    for (r = 0; r < 5; ++r) {
        t0 = now();
        for (k = 0; k < calls; ++k) {
            const int s = (int)(k & 63);
            bad += NAME_output((REAL)(0.0003 * (k % 50000)), X[s], C[s], w);
            acc += w[0];
        }
        t1 = now();
        printf("output %.3f\n", 1e9 * (t1 - t0) / calls);
        t0 = now();
        for (k = 0; k < calls; ++k) {
            const int s = (int)(k & 63);
            int j;
            for (j = 0; j < NAME_UP_NC; ++j)
                c[j] = C[s][j];
            bad += NAME_step((REAL)(0.0003 * (k % 50000)), (REAL)0.002, X[s], c, w);
            acc += w[0];
        }
        t1 = now();
        printf("step %.3f\n", 1e9 * (t1 - t0) / calls);
    }
    printf("sum %g bad %d\n", (double)acc, bad);
    return 0;
}
"""


def _states(b, n: int, seed: int = 0):
    lin = b.controller.linearization
    x0 = np.asarray(b.x0, dtype=float)
    n0 = lin.system.n
    rng = np.random.default_rng(seed)
    X = x0[:n0] + 0.02 * (1 + np.abs(x0[:n0])) * rng.standard_normal((n, n0))
    c0 = np.concatenate([x0[n0:], b.controller.initial_state(x0)])
    C = c0 + 0.02 * (1 + np.abs(c0)) * rng.standard_normal((n, c0.size))
    return X, C


def _time_c(exp, X, C, work: Path) -> dict:
    from hierflat.export import C_FLAGS, find_compiler

    real = "double" if exp.precision == "double" else "float"
    rows = lambda A: ",\n".join("{" + ", ".join(repr(float(v)) for v in r) + "}" for r in A)  # noqa: E731
    nc = max(C.shape[1], 1)
    Cp = np.zeros((C.shape[0], nc))
    Cp[:, : C.shape[1]] = C
    (work / "states.h").write_text(
        f"typedef {real} REAL;\nstatic const REAL X[64][{X.shape[1]}] = {{{rows(X)}}};\n"
        f"static const REAL C[64][{nc}] = {{{rows(Cp)}}};\n"
    )
    src = DRIVER.replace("NAME_UP", exp.name.upper()).replace("NAME", exp.name)
    (work / "driver.c").write_text(src)
    exe = work / "driver"
    subprocess.run([find_compiler(), *C_FLAGS, f"-I{exp.directory}", "-Wno-unused-variable", str(work / "driver.c"),
                    str(exp.directory / f"{exp.name}.c"), "-o", str(exe), "-lm"], check=True)  # fmt: skip
    out = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.split("\n")
    res = {"output": [], "step": []}
    for line in out:
        parts = line.split()
        if parts and parts[0] in res:
            res[parts[0]].append(float(parts[1]))
    obj = work / f"{exp.name}.o"
    subprocess.run([find_compiler(), *C_FLAGS, "-c", str(exp.directory / f"{exp.name}.c"), "-o", str(obj)],
                   check=True)  # fmt: skip
    size = subprocess.run(["size", str(obj)], capture_output=True, text=True, check=True).stdout.splitlines()[1]
    text, data, bss = (int(v) for v in size.split()[:3])
    return {"output": statistics.median(res["output"]), "step": statistics.median(res["step"]),
            "text": text, "data": data, "bss": bss}  # fmt: skip


def _time_python(b, X, C) -> float:
    ctl = b.controller
    n_prol = ctl.linearization.n - X.shape[1]
    args = [(0.0003 * k, np.concatenate([X[k % 64], C[k % 64, :n_prol]]), C[k % 64, n_prol:]) for k in range(2000)]
    best = []
    for _ in range(3):
        t0 = time.perf_counter()
        for t, xe, c in args:
            ctl.output(t, xe, c)
        best.append((time.perf_counter() - t0) / len(args))
    return statistics.median(best) * 1e9


def main() -> None:
    from hierflat import export_c
    from hierflat.scenario import load_scenarios

    print("exported C controller of the paper's quadrotor (gcc -O2, strict C99); medians")
    for name in ("two_level", "three_level"):
        b = load_scenarios("paper_quadrotor")[name].build()
        X, C = _states(b, 64)
        py_ns = _time_python(b, X, C)
        print(f"\n{name.replace('_', '-')} hierarchy")
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            for prec in ("double", "float"):
                d = tmp / prec
                exp = export_c(b.controller, d, name="quad", x0=b.x0, precision=prec)
                work = tmp / f"work_{prec}"
                work.mkdir()
                r = _time_c(exp, X, C, work)
                chk = exp.check
                err = (f"float error vs double {chk.float_error:.1e}" if prec == "float" else
                       f"error vs Python {chk.output_error:.1e}")  # fmt: skip
                print(
                    f"   {prec:6s}: quad_output {r['output']:6.1f} ns/call ({py_ns / r['output']:5.0f}x faster than "
                    f"the Python controller's output, {py_ns / 1e3:.1f} us), quad_step {r['step']:6.1f} ns/call; "
                    f"object text {r['text']} B, data {r['data']} B, bss {r['bss']} B; {err}"
                )


if __name__ == "__main__":
    main()
