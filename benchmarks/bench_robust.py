"""Benchmark: robust certified bounds for mismatched plants (hierflat.robust), 1,000 runs each.

Three cases flown by the ε = 0, g = 1 design of the planar VTOL (two-level, λ = 1, 10 s straight line):

* the PVTOL with ε = 0.05 (the rolling moment couples into the translation);
* the PVTOL with g = 1.2 (a gravity mismatch);
* the PVTOL itself with a constant bias |n_i| ≤ 1e-3 on every measured state (random per run);

and the paper's quadrotor: its two-level design on the small-yaw model (λ = 3, the paper's K_b and R, the yaw
PD loop inside the certified loop) flown on the full model (13) with a constant bias |n_i| ≤ 1e-4 on every
measured state, from random starts around the paper's x_e(t0) (scenario ``quadrotor_robust``).

Each run starts at a random state near the plan's start.  For each run the certified bound of
:func:`hierflat.robust.mismatch_bound` is computed and checked against the run: whether the run stayed in
the region (the bound's assumption), whether it then stayed under the bound (it must, every time), the
ratio of its largest error to the bound, and the ratio of its deviation from the design's own error to the
robust part of the bound.  Printed, never asserted.

Run:  python benchmarks/bench_robust.py [--runs N] [--only pvtol|quadrotor]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import hierflat as hf
from hierflat.noise import ConstantBias
from hierflat.robust import mismatch_bound

REGION = {"theta": (-0.7, 0.7), "theta_dot": (-2.5, 2.5), "u1": (0.8, 1.6), "u1_dot": (-1.5, 1.5)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--only", choices=("pvtol", "quadrotor"))
    args = ap.parse_args()
    if args.only != "quadrotor":
        pvtol(args.runs)
    if args.only != "pvtol":
        quadrotor(args.runs)


def report(label, region, mb, build, runs, inside, held, ratios, shares, t_bound, t_run) -> None:
    print(f"{label}; region {region}")
    print(f"  certificate: {build:.2f} s (decay {mb.rate:.3g}, {len(mb.vertices)} vertices, sup |sqrt(M) delta0| "
          f"<= {mb.w0.upper:.4g}, sampled {mb.w0.lower:.4g})")  # fmt: skip
    print(f"  per run: bound {1e3 * t_bound / runs:.1f} ms, simulate {1e3 * t_run / runs:.2f} ms")
    print(
        f"  runs that stayed in the region: {inside}/{runs} ({100 * inside / runs:.1f} %); "
        f"of those under their bound: {held}/{inside}"
    )
    if ratios:
        print(f"  median max error / bound: {np.median(ratios):.3g} (min {np.min(ratios):.3g}, "
              f"max {np.max(ratios):.3g})")  # fmt: skip
    if shares:
        print(f"  median deviation from the design's own error / robust part of the bound: {np.median(shares):.3g}")


def tally(rb, res, ratios, shares) -> None:
    ratios.append(res.max_output_error / rb.value)
    nominal = rb._nominal(res.t)
    robust = float(np.max(rb.over_time(res.t) - nominal))
    if robust > 0:
        shares.append(float(np.max(np.abs(res.output_error - nominal))) / robust)


def fly_many(label, ctl, plant, region, eps, runs, start, t_span, t_eval=None) -> None:
    """Certify once, then fly ``runs`` runs from ``start(rng)`` (with a random bias |n_i| <= eps on the measured
    states when eps is given), check each against its bound and print the tallies."""
    t = time.perf_counter()
    mb = mismatch_bound(ctl, plant, region, noise=eps)
    build = time.perf_counter() - t
    rng = np.random.default_rng(0)
    inside = held = 0
    ratios, shares, t_bound, t_run = [], [], 0.0, 0.0
    for _ in range(runs):
        x0 = start(rng)
        t = time.perf_counter()
        try:
            rb = mb.bound(x0, t_span)
        except ValueError:  # a start outside the region: no bound, and not a run inside it
            continue
        t_bound += time.perf_counter() - t
        t = time.perf_counter()
        bias = None if eps is None else ConstantBias(rng.uniform(-eps, eps, plant.n))
        res = hf.simulate(plant, ctl, x0, t_span, noise=bias, t_eval=t_eval)
        t_run += time.perf_counter() - t
        chk = rb.check(res)
        if chk.region_held:
            inside += 1
            held += chk.held
            tally(rb, res, ratios, shares)
    report(label, region, mb, build, runs, inside, held, ratios, shares, t_bound, t_run)


def pvtol(runs: int) -> None:
    lin = hf.feedback_linearize(hf.models.pvtol(0.0), prolong="auto")
    sf = hf.simulation_function(lin.linear_system, hf.abstract(lin.linear_system), decay=1.0)
    ctl = hf.TwoLevelController(lin, sf, hf.straight_line([0, 0], [2, 1], 0.0, 10.0))
    full = dict(REGION, x=(-1.0, 3.0), y=(-1.0, 2.0), x_dot=(-1.0, 1.0), y_dot=(-1.0, 1.0))
    cases = (
        ("epsilon = 0.05", hf.models.pvtol(0.05), REGION, None),
        ("gravity = 1.2", hf.models.pvtol(0.0, gravity=1.2), REGION, None),
        ("epsilon = 0 with constant biases |n_i| <= 1e-3", hf.models.pvtol(0.0), full, 1e-3),
    )

    def start(rng):
        return np.array([*rng.uniform(-0.3, 0.3, 2), rng.uniform(-0.2, 0.2), *rng.uniform(-0.3, 0.3, 3),
                         rng.uniform(0.85, 1.15), rng.uniform(-0.3, 0.3)])  # fmt: skip

    for label, plant, region, eps in cases:
        fly_many(f"PVTOL {label}, flown by the epsilon = 0, g = 1 design", ctl, plant, region, eps, runs, start,
                 (0.0, 10.0))  # fmt: skip


def quadrotor(runs: int, eps: float = 1e-4) -> None:
    from hierflat.robust.mismatch import _check_step
    from hierflat.scenario import load_scenarios

    built = load_scenarios("quadrotor_robust")["paper_start"].build()
    ctl, plant, region = built.controller, built.plant, dict(built.scenario.robust["region"])
    xe0 = np.asarray(built.x0, dtype=float)
    t_span = built.t_span
    n_eval = int(np.ceil((t_span[1] - t_span[0]) / _check_step(ctl))) + 1

    def start(rng):
        # around x_e(t0): positions ±0.3 m, tilts ±0.02 rad, yaw ±0.005 rad, rates ±0.05, thrust ±0.5
        return xe0 + np.concatenate([rng.uniform(-0.3, 0.3, 3), [rng.uniform(-0.005, 0.005)],
                                     rng.uniform(-0.02, 0.02, 2), rng.uniform(-0.05, 0.05, 3),
                                     [rng.uniform(-0.005, 0.005)], rng.uniform(-0.05, 0.05, 2),
                                     [rng.uniform(-0.5, 0.5), rng.uniform(-0.05, 0.05)]])  # fmt: skip

    label = f"quadrotor, the paper's small-yaw design (lambda = 3) on the full model, constant biases |n_i| <= {eps:g}"
    fly_many(label, ctl, plant, region, eps, runs, start, t_span, n_eval)


if __name__ == "__main__":
    main()
