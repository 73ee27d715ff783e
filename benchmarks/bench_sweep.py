"""Benchmark: robustness sweeps of the paper's two-level scenario through hierflat.sweeps.sweep.

Two 1,000-run sweeps (20 s each) of the paper's two-level scenario with K
synthesized for each λ:

* λ ∈ {1, 2, 3, 4, 5} × constant bias magnitude (200 values in [0, 1]);
* λ ∈ {1, 2, 3, 4, 5} × 100 Hz uniform noise magnitude (8 values in
  [0, 0.7]) × 25 seeds;

each run in this process (``executor="batch"``), on 2 local worker processes
(``"processes"``) and on a local Dask cluster with 2 worker processes
(``scheduler=...``).  Prints the wall time of each (design synthesis, kernel
loading and CSV writing included), whether the three files hold identical
rows, the time to re-run a finished sweep (no work), the sampled accuracy
check against scipy's DOP853 at rtol 1e-11, and writes the stability maps.

Timings are printed, never asserted.  Run:  python benchmarks/bench_sweep.py [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
import csv
import os
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np


def _rows(path):
    with open(path, newline="") as fh:
        return {r["run_key"]: {k: v for k, v in r.items() if k != "wall_time"} for r in csv.DictReader(fh)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="200-run sweeps, no Dask")
    ap.add_argument("--out", default=None, help="folder for the sweep files and maps (default: a temporary one)")
    args = ap.parse_args()

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hierflat.scenario import load_scenarios
    from hierflat.sweeps import check_sample, load_sweep, plot_sweep, sweep

    base = load_scenarios("paper_quadrotor")["two_level"]
    nb = 40 if args.quick else 200
    ns = 5 if args.quick else 25
    grids = {
        "constant bias": {"decay": [1.0, 2.0, 3.0, 4.0, 5.0], "K": ["synthesize"], "noise_kind": ["constant"],
                          "noise_magnitude": [float(a) for a in np.linspace(0.0, 1.0, nb)]},
        "100 Hz uniform noise": {"decay": [1.0, 2.0, 3.0, 4.0, 5.0], "K": ["synthesize"], "noise_kind": ["uniform"],
                                 "noise_magnitude": [float(a) for a in np.linspace(0.0, 0.7, 8)],
                                 "noise_rate": [100.0], "seed": list(range(ns))},
    }  # fmt: skip
    tmp = tempfile.TemporaryDirectory()
    folder = Path(args.out or tmp.name)
    folder.mkdir(parents=True, exist_ok=True)
    print(f"machine: {os.cpu_count()} CPUs; load average {os.getloadavg()[0]:.2f} at start; files in {folder}")
    cluster = None
    if not args.quick:
        try:
            from distributed import LocalCluster

            t0 = time.perf_counter()
            cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                   dashboard_address=None)  # fmt: skip
            print(f"local Dask cluster: 2 worker processes at {cluster.scheduler_address} "
                  f"(started in {time.perf_counter() - t0:.1f} s)")  # fmt: skip
        except ImportError:
            print("distributed is not installed: no Dask run (pip install 'dask[distributed]')")
    cache: dict = {}
    base.build(cache)  # the linearization, shared by the in-process runs (as a long session would)
    try:
        for label, grid in grids.items():
            n = int(np.prod([len(v) for v in grid.values()]))
            print(f"\n{label}: {n} runs of 20 s")
            files = {}
            for ex in ("batch", "processes", "dask"):
                if ex == "dask" and cluster is None:
                    continue
                out = folder / f"{label.replace(' ', '_')}_{ex}.csv"
                out.unlink(missing_ok=True)
                kw = dict(scheduler=cluster.scheduler_address) if ex == "dask" else dict(executor=ex)
                if ex == "processes":
                    kw["workers"] = 2
                t0 = time.perf_counter()
                res = sweep(base, grid, out=out, progress=False, cache=cache if ex == "batch" else None, **kw)
                wall = time.perf_counter() - t0
                st = Counter(load_sweep(out)["status"])
                print(f"   {ex:9s}: {wall:6.2f} s, {res.computed / wall:7.0f} runs/s; statuses {dict(st)}")
                files[ex] = out
            ref = _rows(files["batch"])
            same = {ex: _rows(p) == ref for ex, p in files.items() if ex != "batch"}
            print(f"   identical rows (wall time aside) to the in-process sweep: {same}")
            t0 = time.perf_counter()
            again = sweep(base, grid, out=files["batch"], progress=False, cache=cache)
            print(
                f"   re-running the finished sweep: {again.computed} runs computed in {time.perf_counter() - t0:.2f} s"
            )
            t0 = time.perf_counter()
            chk = check_sample(base, files["batch"], n=3, seed=2)
            print(f"   {chk} [{time.perf_counter() - t0:.1f} s]")
            png = files["batch"].with_suffix(".png")
            y = "noise_magnitude"
            fig = plot_sweep(files["batch"], png, x="decay", y=y, title=f"paper two-level scenario, {label}")
            plt.close(fig)
            print(f"   stability map: {png}")
    finally:
        if cluster is not None:
            cluster.close()
    print(f"\nload average {os.getloadavg()[0]:.2f} at the end (other processes on the machine skew timings)")
    if args.out is None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
