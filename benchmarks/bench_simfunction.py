"""Timings of the certified simulation-function synthesis (Lemma 1 / Theorem 2).

Prints medians of several runs of

* one 4-chain synthesis (ẋ⁽⁴⁾ = u, y = x) at λ ∈ {1, 3, 10, 20};
* the 12-state quadrotor design (three 4-chains, Brunovsky (4, 4, 4)):
  block-split (the default; identical blocks are solved once), three distinct
  4-state solves (the Theorem 1 abstraction makes the three blocks differ in
  sign), and one monolithic 12-state LMI (split_blocks=False);
* the paper's gains (K given, M found) at λ = 3 and λ = 10;

and, as a peer measured in the same run, python-control's ``lqr`` on the same
4-chain (a classical design with no certificate, to show what the LMI costs).
Every timed call includes building the cvxpy problem, solving it with
Clarabel, and the numpy certificate.

Run:  python benchmarks/bench_simfunction.py [--repeat N]
"""

from __future__ import annotations

import argparse
import statistics
import time

import control
import numpy as np

from hierflat.abstraction import abstract
from hierflat.simfunction import simulation_function
from hierflat.systems import LinearSystem

KB_PAPER = {
    3.0: 1e3 * np.array([-3.129, -1.678, -0.3294, -0.025]),
    10.0: 1e5 * np.array([-2.13, -0.41, -0.0281, -0.0007]),
}


def median_time(fn, repeat: int) -> tuple[float, object]:
    out = None
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def main(repeat: int = 15) -> None:
    chain = LinearSystem.brunovsky([4])
    quad = LinearSystem.brunovsky([4, 4, 4])
    ab_chain = abstract(chain)
    ab_quad = abstract(quad)
    ab_quad_t1 = abstract(quad, form="theorem1")
    simulation_function(chain, ab_chain, decay=1.0)  # warm-up: imports cvxpy, first compile

    print(f"hierflat simulation_function timings (median of {repeat} runs, Clarabel via cvxpy)")
    print(f"{'case':<52s} {'median [ms]':>12s} {'gamma/|v|':>12s} {'cert':>5s}")
    t_chain = {}
    for lam in (1.0, 3.0, 10.0, 20.0):
        t, sf = median_time(lambda lam=lam: simulation_function(chain, ab_chain, decay=lam, R="min_gamma"), repeat)
        t_chain[lam] = t
        print(
            f"{f'4-chain synthesis, lambda={lam:g}':<52s} {1e3 * t:12.1f} {sf.gamma_gain:12.5g} "
            f"{str(sf.certificate().passed):>5s}"
        )
    t_ab, _ = median_time(lambda: abstract(quad), repeat)
    print(f"{'abstract(): Theorem 3, 12 states':<52s} {1e3 * t_ab:12.2f}")
    for lam in (3.0, 10.0):
        t_split, sf = median_time(lambda lam=lam: simulation_function(quad, ab_quad, decay=lam, R="min_gamma"), repeat)
        print(
            f"{f'12-state quadrotor, split, lambda={lam:g}':<52s} {1e3 * t_split:12.1f} "
            f"{sf.gamma_gain:12.5g} {str(sf.certificate().passed):>5s}"
        )
        t_three, sf3 = median_time(
            lambda lam=lam: simulation_function(quad, ab_quad_t1, decay=lam, R="min_gamma"), repeat
        )
        print(
            f"{f'12-state, 3 distinct 4-state blocks, lambda={lam:g}':<52s} {1e3 * t_three:12.1f} "
            f"{sf3.gamma_gain:12.5g} {str(sf3.certificate().passed):>5s}"
        )
        t_whole, sfw = median_time(
            lambda lam=lam: simulation_function(quad, ab_quad, decay=lam, R="min_gamma", split_blocks=False),
            max(3, repeat // 3),
        )
        print(
            f"{f'12-state, one monolithic LMI, lambda={lam:g}':<52s} {1e3 * t_whole:12.1f} "
            f"{sfw.gamma_gain:12.5g} {str(sfw.certificate().passed):>5s}"
        )
        print(
            f"    ratios: 3 distinct blocks / one 4-chain = {t_three / t_chain[lam]:.2f}, "
            f"monolithic / split = {t_whole / t_split:.2f}"
        )
    for lam, kb in KB_PAPER.items():
        K = np.kron(np.eye(3), kb[None, :])
        t, sf = median_time(
            lambda lam=lam, K=K: simulation_function(quad, ab_quad, decay=lam, R="min_gamma", K=K), repeat
        )
        print(
            f"{f'12-state, paper K_b given (find M), lambda={lam:g}':<52s} {1e3 * t:12.1f} "
            f"{sf.gamma_gain:12.5g} {str(sf.certificate().passed):>5s}"
        )
    t_lqr, _ = median_time(lambda: control.lqr(chain.A, chain.B, np.eye(4), np.eye(1)), repeat)
    print(f"{'peer: python-control lqr, 4-chain (no certificate)':<52s} {1e3 * t_lqr:12.2f}")
    print(f"    ratio: 4-chain LMI synthesis (lambda=3) / lqr = {t_chain[3.0] / t_lqr:.0f}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=15)
    main(parser.parse_args().repeat)
