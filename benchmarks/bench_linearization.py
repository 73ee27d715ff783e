"""Benchmark: building the quadrotor linearization, and evaluating T, a, b.

Prints
* the cold build time (fresh interpreter: import hierflat, derive symbolically,
  generate and compile T, a, b), median of several fresh processes;
* the warm build time in this process;
* the per-call cost of T(x) and (a(x), b(x)) from Python, for one state, and
  per state in a batch of 1,000.

Run:  python benchmarks/bench_linearization.py
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time
import timeit

import numpy as np

COLD = r"""
import time
t0 = time.perf_counter()
import hierflat
from hierflat.models import quadrotor
lin = hierflat.feedback_linearize(quadrotor.{model}(), prolong={{"w1": 2}})
lin.T(quadrotor.PAPER_XE0); lin.input_map(quadrotor.PAPER_XE0)
print(time.perf_counter() - t0)
"""


def cold(model: str, repeats: int = 3) -> float:
    times = []
    for _ in range(repeats):
        out = subprocess.run(
            [sys.executable, "-c", COLD.format(model=model)], capture_output=True, text=True, check=True
        )
        times.append(float(out.stdout.strip().splitlines()[-1]))
    return statistics.median(times)


def per_call(fn, number: int = 5000, repeat: int = 5) -> float:
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number


def main() -> None:
    import hierflat
    from hierflat.models import quadrotor

    print("hierflat linearization benchmark (quadrotor, prolong w1 twice)")
    for model in ("simplified_model", "full_model"):
        print(f"  cold build, {model:17s}: {cold(model):6.2f} s  (fresh process incl. import; target < 5 s)")
    t0 = time.perf_counter()
    lin = hierflat.feedback_linearize(quadrotor.full_model(), prolong={"w1": 2})
    print(f"  warm build, full_model       : {time.perf_counter() - t0:6.2f} s")
    x = quadrotor.PAPER_XE0
    X = x + 0.01 * np.random.default_rng(0).normal(size=(1000, x.size))
    print(f"  T(x), one state              : {per_call(lambda: lin.T(x)) * 1e6:7.2f} us")
    print(f"  a(x), b(x), one state        : {per_call(lambda: lin.input_map(x)) * 1e6:7.2f} us")
    raw = lin.kernels["input"].scalar_kernel
    print(f"  raw input kernel, one state  : {per_call(lambda: raw(x)) * 1e6:7.2f} us")
    print(f"  T(X), per state, batch 1000  : {per_call(lambda: lin.T(X), number=50) / 1000 * 1e6:7.3f} us")
    print(f"  a, b (X), per state, batch   : {per_call(lambda: lin.input_map(X), number=50) / 1000 * 1e6:7.3f} us")
    gallery()


def gallery() -> None:
    """Every shipped model: prolong="auto" (with an input transformation where one is needed) and the symbolic
    proof of ξ̇ = Aξ + Bu, timed (goal: under 10 s each)."""
    from hierflat.linearization import feedback_linearize
    from hierflat.models import SHIPPED_MODELS, get_model

    print("\nshipped models: linearization (prolong='auto') and verify(symbolic=True), seconds")
    for name in SHIPPED_MODELS:
        t0 = time.perf_counter()
        lin = feedback_linearize(get_model(name)(), prolong="auto")
        t1 = time.perf_counter()
        check = lin.verify(symbolic=True)
        t2 = time.perf_counter()
        how = dict(lin.prolongation) or "static"
        if lin.input_transform is not None:
            how = f"{how} after {lin.input_transform.kind}"
        proof = (
            "proved" if check.symbolic else f"not proved symbolically (holds numerically to {check.max_residual:.1e})"
        )

        print(f"  {name:22s} linearize {t1 - t0:5.2f}  verify {t2 - t1:5.2f}  {proof}; {how}")


if __name__ == "__main__":
    main()
