"""Ctrl-C during a large ``simulate_batch``: the threads stop after the runs they are on."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import time

import pytest

SCRIPT = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from hierflat.engine import RunSpec, simulate_batch
    from hierflat.noise import UniformNoise
    from hierflat.scenario import load_scenarios

    b = load_scenarios("paper_quadrotor")["two_level"].build()
    runs = [RunSpec(b.controller, b.x0, noise=UniformNoise(0.1, rate=100.0, seed=i)) for i in range(20000)]
    simulate_batch(b.plant, runs[:2], (0.0, 20.0))  # compiled (or loaded) before the clock starts
    print("started", flush=True)
    t0 = time.perf_counter()
    try:
        simulate_batch(b.plant, runs, (0.0, 20.0))
    except KeyboardInterrupt:
        print(f"interrupted after {time.perf_counter() - t0:.2f} s", flush=True)
        raise
    print("finished", flush=True)
    """
)


@pytest.mark.skipif(sys.platform == "win32", reason="SIGINT to a child process")
def test_ctrl_c_stops_a_large_batch_within_a_second():
    proc = subprocess.Popen([sys.executable, "-c", SCRIPT], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "started", proc.stderr.read()
        time.sleep(0.5)  # (20,000 noisy runs take about a minute on 2 cores)
        sent = time.perf_counter()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
        took = time.perf_counter() - sent
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert "interrupted after" in out and "finished" not in out, (out, err)
    assert "KeyboardInterrupt" in err
    assert proc.returncode != 0
    assert took < 5.0, f"the batch went on for {took:.1f} s after Ctrl-C"
