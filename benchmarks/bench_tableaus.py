"""Benchmark: DOPRI5, TSIT5 and DOP853 on the paper's two-level loop — evaluations against accuracy.

The closed loop of the paper's two-level scenario (``paper_quadrotor`` /
``two_level``: λ = 3, the printed K_b, R = "min_gamma", 20 s from x_e(t0)) is
integrated by :func:`hierflat.sim.reference.integrate` with each tableau and
the engine's step size rules, on the compiled engine's own right-hand side
(:func:`hierflat.sim.reference.compiled_closed_loop_rhs`), at rtol 1e-8 and
1e-10 (atol = rtol/100).  It prints, for each: right-hand-side evaluations,
accepted steps, and the final-state error against scipy's DOP853 at rtol
1e-13 (atol 1e-15) on the same right-hand side; also hierflat.simulate's
evaluation count (it must equal DOPRI5's) and a work–precision sweep with
the evaluations each tableau needs for a given final-state error (log–log
interpolation), which says which needs fewer evaluations at equal accuracy.

Below rtol ≈ 3e-11 the final-state errors stop improving (about 5e-14, the
reference's and the rounding's level) and the counts grow faster than the
orders predict: that part of the sweep measures rounding, not the pairs.

Timings are printed, never asserted.  Run:  python benchmarks/bench_tableaus.py
"""

from __future__ import annotations

import time

import numpy as np


def main() -> None:
    from scipy.integrate import solve_ivp

    import hierflat
    from hierflat.scenario import load_scenarios
    from hierflat.sim.reference import compiled_closed_loop_rhs, integrate
    from hierflat.sim.tableau import TABLEAUS

    built = load_scenarios("paper_quadrotor")["two_level"].build()
    plant, ctl, x0, (t0, tf) = built.plant, built.controller, built.x0, built.t_span
    rhs = compiled_closed_loop_rhs(ctl, plant)
    T = np.linspace(t0, tf, 201)

    w0 = time.perf_counter()
    ref = solve_ivp(rhs, (t0, tf), x0, method="DOP853", rtol=1e-13, atol=1e-15, t_eval=T)
    print(
        f"reference: scipy DOP853 rtol 1e-13 atol 1e-15, nfev {ref.nfev}, {time.perf_counter() - w0:.2f} s, "
        f"status {ref.status}"
    )
    X_ref = ref.y.T
    scale = float(np.abs(X_ref[-1]).max())

    def run(tb, rtol):
        # on the output grid (for the trajectory error), and with only the end time (no dense output:
        # DOP853's interpolant costs 3 extra evaluations in each step that holds an output time)
        w = time.perf_counter()
        sol = integrate(rhs, t0, x0, T, tableau=tb, rtol=rtol, atol=rtol / 100)
        wall = time.perf_counter() - w
        end = integrate(rhs, t0, x0, T[[0, -1]], tableau=tb, rtol=rtol, atol=rtol / 100)
        final = float(np.abs(end.y[-1] - X_ref[-1]).max())
        traj = float(np.abs(sol.y - X_ref).max())
        return sol, final, traj, wall, end.nfev

    print(
        f"\nthe paper's two-level loop, {tf - t0:g} s; final: max_i |x_i(tf) - x_ref,i(tf)| (max |x_ref(tf)| = "
        f"{scale:.4g}); trajectory: the same, max over {T.size} output times (dense output)"
    )
    print("nfev end: with the end time as the only output; nfev grid: with the 201 output times")
    head = f"{'rtol':>7} {'tableau':>7} {'nfev end':>8} {'nfev grid':>9} {'steps':>6} {'final':>10} {'trajectory':>10}"
    print(head + f" {'wall s':>7}")
    for rtol in (1e-8, 1e-10):
        for tb in TABLEAUS.values():
            sol, final, traj, wall, n_end = run(tb, rtol)
            print(
                f"{rtol:7.0e} {tb.name:>7} {n_end:8d} {sol.nfev:9d} {sol.n_steps:6d} {final:10.3e} {traj:10.3e} "
                f"{wall:7.3f}"
            )
        res = hierflat.simulate(plant, ctl, x0, (t0, tf), t_eval=T, rtol=rtol, atol=rtol / 100)
        final = float(np.abs(res.x[-1] - X_ref[-1]).max())
        traj = float(np.abs(res.x - X_ref).max())
        print(f"{rtol:7.0e} {'engine':>7} {'':>8} {res.rhs_evaluations:9d} {'':>6} {final:10.3e} {traj:10.3e}")

    # work-precision: evaluations against error over a sweep of tolerances
    rtols = [10.0**-k for k in np.arange(6.0, 12.51, 0.5)]
    curves = {}
    for tb in TABLEAUS.values():
        curves[tb.name] = [(rtol, *run(tb, rtol)) for rtol in rtols]
    print("\nwork-precision sweep (atol = rtol/100): rtol, nfev end, final error, nfev grid, trajectory error")
    for name, pts in curves.items():
        print(f"  {name}")
        for rtol, sol, final, traj, _, n_end in pts:
            print(f"    {rtol:8.1e} {n_end:7d} {final:10.2e} {sol.nfev:7d} {traj:10.2e}")

    def fewest(pts, which, target):
        # the fewest evaluations of a sweep run whose error is at most the target
        ok = [(p[5] if which == 2 else p[1].nfev) for p in pts if p[which] <= target]
        return min(ok) if ok else None

    for which, label, targets in (
        (3, "trajectory (grid runs)", (1e-7, 1e-9, 1e-11)),
        (2, "final-state (end-only runs)", (1e-9, 1e-11, 1e-13)),
    ):
        print(f"\nfewest evaluations (over the sweep) for a {label} error <= target:")
        print(f"  {'target':>8} " + " ".join(f"{name:>8}" for name in curves))
        for target in targets:
            vals = [fewest(pts, which, target) for pts in curves.values()]
            cells = " ".join(f"{v:8d}" if v is not None else f"{'-':>8}" for v in vals)
            got = [(v, name) for v, name in zip(vals, curves) if v is not None]
            print(f"  {target:8.0e} {cells}   fewest: {min(got)[1] if got else '-'}")


if __name__ == "__main__":
    main()
