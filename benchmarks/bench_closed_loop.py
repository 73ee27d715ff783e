"""Benchmark: the paper's two-level scenario, hierflat vs python-control, in one process.

The same closed loop (plant (13) prolonged, the two-level hierarchy with
λ = 3 and the paper's gains, straight-line plan, 20 s from x_e(t0)) is run

* by python-control's ``input_output_response`` on hierflat's
  ``closed_loop_iosystem`` (solve_ivp RK45, rtol 1e-8, atol 1e-10),
* by ``hierflat.simulate`` with the compiled engine (Dormand-Prince 5(4),
  same tolerances), whole call including post-processing,
* by ``hierflat.simulate(method="RK45")`` (the Python reference loop),

and prints medians, the time ratios and the agreement of the final states.
Run:  python benchmarks/bench_closed_loop.py
"""

from __future__ import annotations

import statistics
import time

import numpy as np


def median_time(fn, repeats: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def main() -> None:
    import control as ct

    from hierflat.abstraction import abstract
    from hierflat.controllers import ThreeLevelController, TwoLevelController
    from hierflat.interop import closed_loop_iosystem
    from hierflat.linearization import feedback_linearize
    from hierflat.models import quadrotor
    from hierflat.planning import straight_line
    from hierflat.simfunction import simulation_function
    from hierflat.simulation import simulate
    from hierflat.systems import LinearSystem

    lin = feedback_linearize(quadrotor.simplified_model(), prolong={"w1": 2})
    plant = quadrotor.full_model()
    sys12 = LinearSystem.brunovsky([4, 4, 4])
    ab = abstract(sys12)
    plan = straight_line([1, 2, 3], [5, 7, 8], 0.0, 20.0)
    kb3 = 1e3 * np.array([-3.129, -1.678, -0.3294, -0.025])
    kb10 = 1e5 * np.array([-2.13, -0.41, -0.0281, -0.0007])
    scenarios = {
        "two-level, lambda=3": TwoLevelController(
            lin, simulation_function(sys12, ab, decay=3.0, K=np.kron(np.eye(3), kb3[None, :]), R="min_gamma"), plan
        ),
        "three-level, lambda=10": ThreeLevelController(
            lin,
            simulation_function(sys12, ab, decay=10.0, K=np.kron(np.eye(3), kb10[None, :]), R="min_gamma"),
            plan,
            [40, 70, 50, 12],
        ),
    }
    T = np.linspace(0.0, 20.0, 2001)
    tol = dict(rtol=1e-8, atol=1e-10)
    print("closed-loop benchmark: the paper's quadrotor, 20 s, rtol 1e-8, atol 1e-10, 2001 output times")
    for label, ctl in scenarios.items():
        x0 = quadrotor.PAPER_XE0
        X0 = np.concatenate([x0, ctl.initial_state(x0)])
        t0 = time.perf_counter()
        simulate(plant, ctl, x0, (0.0, 20.0), t_eval=T, **tol)
        first = time.perf_counter() - t0
        cl = closed_loop_iosystem(plant, ctl)
        t_pc, resp = median_time(
            lambda cl=cl, X0=X0: ct.input_output_response(cl, T, 0, X0, solve_ivp_method="RK45", solve_ivp_kwargs=tol),
            3,
        )
        t_hf, res = median_time(lambda ctl=ctl, x0=x0: simulate(plant, ctl, x0, (0.0, 20.0), t_eval=T, **tol), 20)
        t_py, res_py = median_time(
            lambda ctl=ctl, x0=x0: simulate(plant, ctl, x0, (0.0, 20.0), t_eval=T, method="RK45", **tol), 3
        )
        ref = simulate(plant, ctl, x0, (0.0, 20.0), t_eval=T, method="DOP853", rtol=1e-12, atol=1e-13)
        x_pc = resp.states[: ref.x.shape[1], -1]
        print(f"\n  {label}")
        print(f"    python-control input_output_response : {t_pc * 1e3:9.2f} ms")
        print(
            f"    hierflat simulate, compiled engine    : {t_hf * 1e3:9.2f} ms  "
            f"(first call incl. kernel load/compile: {first:.2f} s; {res.rhs_evaluations} rhs evaluations)"
        )
        print(f"    hierflat simulate, scipy RK45 loop    : {t_py * 1e3:9.2f} ms")
        print(f"    speed-up vs python-control            : {t_pc / t_hf:9.1f} x")
        print(f"    final state |hierflat - python-control| : {np.max(np.abs(res.x[-1] - x_pc)):.2e}")
        print(f"    final state |hierflat - DOP853 1e-12|   : {np.max(np.abs(res.x[-1] - ref.x[-1])):.2e}")
        print(f"    final state |python-control - DOP853|   : {np.max(np.abs(x_pc - ref.x[-1])):.2e}")


if __name__ == "__main__":
    main()
