"""Sweeps lose nothing: infrastructure failures are never rows, the file is checked first, Ctrl-C keeps rows.

Regression tests of issue 9 ("sweep results lost or corrupted"): a killed worker, Ctrl-C and a killed parent
under ``--executor processes``; a PermissionError or OSError inside a run; rows of older files that recorded
such failures; a non-sweep output file; malformed middle rows; two sweeps on one file.
"""

import concurrent.futures as cf
import csv
import errno
import json
import multiprocessing
import os
import pickle
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import pytest
from sweep_rows import rows_of  # run_key -> row (without the wall time); every run key exactly once

import hierflat.engine
from hierflat import sweeps
from hierflat.errors import InfeasibleLMIError, SingularityError
from hierflat.scenario import ScenarioError, load_scenarios
from hierflat.sweeps import (
    SweepFileError,
    SweepInfrastructureError,
    SweepLockedError,
    cli_sweep,
    load_sweep,
    sweep,
)

#: Cheap runs: the paper's two-level scenario over 2 s, 21 output times.
SHORT = dict(t_span=[0.0, 2.0], solver={"method": "auto", "rtol": 1e-6, "atol": 1e-8, "t_eval": 21})
SMALL_GRID = {"decay": [1.0, 3.0], "noise_kind": ["constant"], "noise_magnitude": [0.0, 0.05, 0.1]}


@pytest.fixture(scope="module")
def base():
    return load_scenarios("paper_quadrotor")["two_level"].with_changes(**SHORT)


@pytest.fixture(scope="module")
def cache():
    return {}


@pytest.fixture(scope="module")
def reference(tmp_path_factory, base, cache):
    """The small grid, uninterrupted: its file's bytes and rows."""
    out = tmp_path_factory.mktemp("ref") / "ref.csv"
    sweep(base, SMALL_GRID, out=out, executor="batch", progress=False, cache=cache)
    return out.read_bytes(), rows_of(out)


def data_lines(path) -> int:
    return max(Path(path).read_bytes().count(b"\n") - 1, 0)


def children_of(pid: int) -> list[int]:
    """Live child processes of ``pid`` (Linux /proc)."""
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = Path(f"/proc/{d}/stat").read_text()
            except OSError:
                continue
            fields = stat.rsplit(")", 1)[1].split()
            if int(fields[1]) == pid and fields[0] != "Z":
                out.append(int(d))
    return out


def is_worker(pid: int) -> bool:
    """Whether ``pid`` is a multiprocessing worker (not its resource tracker)."""
    try:
        return b"multiprocessing.spawn" in Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False


def running(pid: int) -> bool:
    """Whether ``pid`` is a live process (a zombie waiting to be reaped is not)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def wait_gone(pids, timeout=10.0) -> list[int]:
    """The pids still running after waiting up to ``timeout`` for them to go."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        left = [p for p in pids if running(p)]
        if not left:
            return []
        time.sleep(0.05)
    return [p for p in pids if running(p)]


linux_only = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads processes from /proc (Linux)")


# =========================================================================== classification
@pytest.mark.parametrize(
    "exc",
    [
        OSError("disk"),
        PermissionError(errno.EACCES, "Permission denied", "/cache/hf.py"),
        OSError(errno.ENOSPC, "No space left on device"),
        MemoryError(),
        KeyboardInterrupt(),
        EOFError("Ran out of input"),
        pickle.UnpicklingError("truncated"),
        BrokenProcessPool("A process in the process pool was terminated abruptly"),
        cf.CancelledError(),
        type("KilledWorker", (Exception,), {})("worker lost"),  # Dask's, recognised by name
    ],
    ids=lambda e: type(e).__name__,
)
def test_infrastructure_failures_are_recognised(exc):
    assert sweeps._is_infrastructure(exc)
    assert type(exc).__name__ in sweeps.INFRASTRUCTURE_ERRORS


@pytest.mark.parametrize(
    "exc",
    [
        InfeasibleLMIError("Lemma 1 infeasible for decay 60"),
        SingularityError("det D = 0"),
        ValueError("noise magnitude must be >= 0"),
        ZeroDivisionError("division by zero"),
        ScenarioError("scenarios.a.decay: expected a positive number"),
        RuntimeError("the LMI solver failed"),
    ],
    ids=lambda e: type(e).__name__,
)
def test_results_of_a_run_are_not_infrastructure(exc):
    assert not sweeps._is_infrastructure(exc)


def test_an_error_raised_inside_the_kernel_cache_is_infrastructure():
    ns = {"__name__": "hierflat._cache"}
    exec(compile("def load():\n    raise ValueError('index file is corrupt')\n", "<cache>", "exec"), ns)
    try:
        ns["load"]()
    except ValueError as exc:
        assert sweeps._is_infrastructure(exc)
    try:
        raise ValueError("index file is corrupt")  # the same error from elsewhere is a result
    except ValueError as exc:
        assert not sweeps._is_infrastructure(exc)


# =========================================================================== failures inside a run
def test_permission_and_os_errors_are_retried_not_written(tmp_path, base, cache, reference, monkeypatch):
    real = hierflat.engine.simulate_batch
    calls = {"n": 0}

    def flaky(*a, **kw):  # the cache folder is briefly unwritable: the first attempt fails
        calls["n"] += 1
        if calls["n"] == 1:
            raise PermissionError(errno.EACCES, "Permission denied", "/home/u/.cache/hierflat/kernels")
        return real(*a, **kw)

    monkeypatch.setattr(hierflat.engine, "simulate_batch", flaky)
    out = tmp_path / "flaky.csv"
    res = sweep(base, SMALL_GRID, out=out, executor="batch", chunk_size=3, progress=False, cache=cache)
    assert res.computed == 6 and res.failed == 0 and res.retried == 3
    assert rows_of(out) == reference[1]

    def broken_after_first(*a, **kw):  # then the disk fills up for good
        calls["n"] += 1
        if calls["n"] > 3:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(*a, **kw)

    calls["n"] = 2
    out = tmp_path / "full.csv"
    monkeypatch.setattr(hierflat.engine, "simulate_batch", broken_after_first)
    with pytest.raises(SweepInfrastructureError, match="No space left on device") as info:
        sweep(base, SMALL_GRID, out=out, executor="batch", chunk_size=3, progress=False, cache=cache, retries=2)
    assert info.value.done == 3 and info.value.attempts == 3
    assert "run the same sweep again to resume" in str(info.value)
    kept = rows_of(out)
    assert len(kept) == 3 and all(r["status"] == "ok" for r in kept.values())  # no error row was written
    assert kept == {k: v for k, v in reference[1].items() if k in kept}
    monkeypatch.setattr(hierflat.engine, "simulate_batch", real)  # the disk has room again: resume
    res = sweep(base, SMALL_GRID, out=out, executor="batch", progress=False, cache=cache)
    assert res.skipped == 3 and res.computed == 3
    assert rows_of(out) == reference[1]


def test_rows_of_older_files_that_recorded_infrastructure_errors_are_run_again(tmp_path, base, cache, reference):
    """Files written before: a BrokenProcessPool and a PermissionError stored as the status of finished runs."""
    out = tmp_path / "old.csv"
    out.write_bytes(reference[0])
    with open(out, newline="") as fh:
        rows = list(csv.reader(fh))
    header = rows[0]
    i_status = header.index("status")
    old = [("BrokenProcessPool", "BrokenProcessPool: A process in the process pool was terminated abruptly"),
           ("PermissionError", "PermissionError: [Errno 13] Permission denied: '/x/hf_1.py'")]  # fmt: skip
    for row, (etype, msg) in zip((rows[2], rows[5]), old):
        row[i_status : i_status + 3] = ["error", etype, msg]
        for j in range(i_status + 3, len(row) - 1):
            row[j] = ""
    with open(out, "w", newline="") as fh:
        csv.writer(fh, lineterminator="\n").writerows(rows)
    res = sweep(base, SMALL_GRID, out=out, executor="batch", progress=False, cache=cache)
    assert res.replaced == 2 and res.computed == 2 and res.skipped == 4
    assert rows_of(out) == reference[1]
    assert data_lines(out) == 6


# =========================================================================== the output file
@pytest.mark.parametrize(
    "content",
    [
        b"name,score\nada,3\nbob,4",  # a user's CSV without a final newline: its last line used to be deleted
        b"x,y\n1,2\n",
        b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR",
        b"just one line",
    ],
    ids=["csv-no-newline", "csv", "binary", "one-line"],
)
def test_a_non_sweep_file_is_refused_and_left_byte_identical(tmp_path, base, cache, capsys, content):
    out = tmp_path / "mine.csv"
    out.write_bytes(content)
    with pytest.raises(SweepFileError, match="is not a sweep file"):
        sweep(base, SMALL_GRID, out=out, progress=False, cache=cache)
    assert out.read_bytes() == content
    argv = ["paper_quadrotor", "-s", "two_level", "--grid", "decay=1", "-o", str(out), "--quiet"]
    assert cli_sweep(argv) == 2
    err = capsys.readouterr().err
    assert "is not a sweep file" in err and str(out) in err and "Traceback" not in err
    assert out.read_bytes() == content


def test_another_sweeps_file_with_a_torn_line_is_left_byte_identical(tmp_path, base, cache, reference):
    out = tmp_path / "other.csv"
    content = reference[0] + b"0123456789abcdef,two_level,1.0,cons"
    out.write_bytes(content)
    with pytest.raises(SweepFileError, match="holds another sweep"):
        sweep(base, {"decay": [1.0]}, out=out, progress=False, cache=cache)
    assert out.read_bytes() == content


def test_a_file_of_another_base_scenario_is_not_mixed_in(tmp_path, base, cache, reference):
    out = tmp_path / "other_base.csv"
    out.write_bytes(reference[0])
    other = base.with_changes(t_span=[0.0, 1.5])  # same parameters, another scenario: other run keys
    with pytest.raises(SweepFileError, match="holds a sweep of another base scenario"):
        sweep(other, SMALL_GRID, out=out, progress=False, cache=cache)
    assert out.read_bytes() == reference[0]


def test_malformed_middle_rows_are_reported_by_line_and_never_duplicated(tmp_path, base, cache, reference):
    out = tmp_path / "bad.csv"
    lines = reference[0].decode().splitlines(keepends=True)
    lines[2] = lines[2].replace(",ok,", ",ok,,", 1)  # line 3: an extra cell
    lines[5] = lines[5].rsplit(",", 1)[0] + "\n"  # line 6: a missing cell
    lines.append(lines[3])  # line 8: a second row for the run of line 4
    content = "".join(lines).encode()
    out.write_bytes(content)
    with pytest.raises(SweepFileError) as info:
        sweep(base, SMALL_GRID, out=out, progress=False, cache=cache)
    msg = str(info.value)
    assert info.value.lines == (3, 6, 8)
    assert "line 3: " in msg and "extra cell" in msg and "line 6: " in msg and "missing cell" in msg
    assert "line 8: a second row for run" in msg and "first on line 4" in msg
    assert "repair" in msg
    assert out.read_bytes() == content  # refused: nothing written, nothing run
    with pytest.raises(SweepFileError, match="line 3"):
        load_sweep(out)
    res = sweep(base, SMALL_GRID, out=out, progress=False, cache=cache, repair=True)
    assert res.replaced == 3 and res.computed == 2 and res.skipped == 4
    assert rows_of(out) == reference[1]
    assert data_lines(out) == 6
    assert len(load_sweep(out)) == 6
    assert not list(tmp_path.glob(".bad.csv.*"))  # the atomic rewrite left no temporary file


def test_a_torn_last_line_is_run_again_once(tmp_path, base, cache, reference):
    out = tmp_path / "torn.csv"
    lines = reference[0].splitlines(keepends=True)
    out.write_bytes(b"".join(lines[:4]) + lines[4][: len(lines[4]) // 2])  # a crash in the middle of a write
    assert len(load_sweep(out)) == 3  # the torn line is not a row
    res = sweep(base, SMALL_GRID, out=out, progress=False, cache=cache)
    assert res.skipped == 3 and res.computed == 3
    assert rows_of(out) == reference[1] and data_lines(out) == 6


_HOLD_LOCK = """
import fcntl, sys, time
fh = open(sys.argv[1], "a")
fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
print("locked", flush=True)
time.sleep(120)
"""


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX file locks")
def test_a_second_sweep_on_a_busy_file_gets_a_clear_error(tmp_path, base, cache, reference, capsys):
    out = tmp_path / "busy.csv"
    out.write_bytes(reference[0])
    holder = subprocess.Popen([sys.executable, "-c", _HOLD_LOCK, str(out)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(SweepLockedError, match="another sweep is writing") as info:
            sweep(base, SMALL_GRID, out=out, progress=False, cache=cache)
        if Path("/proc/locks").exists():
            assert info.value.pid == holder.pid
        argv = ["paper_quadrotor", "-s", "two_level", "--grid", "decay=1", "-o", str(out), "--quiet"]
        assert cli_sweep(argv) == 1
        err = capsys.readouterr().err
        assert "another sweep is writing" in err and str(out) in err and "Traceback" not in err
        if Path("/proc/locks").exists():
            assert f"process {holder.pid}" in err
    finally:
        holder.kill()
        holder.wait(timeout=30)
    assert out.read_bytes() == reference[0]


# =========================================================================== worker processes
#: 1,000 cheap runs in one design: uniform noise, 10 magnitudes x 100 seeds.
KILL_GRID = {"noise_kind": ["uniform"], "noise_magnitude": [0.01 * i for i in range(10)], "seed": list(range(100))}


def test_a_killed_worker_loses_no_run(tmp_path, base, cache):
    """1,000 runs on two processes, one worker SIGKILLed midway: every row once, as in an uninterrupted sweep."""
    ref = tmp_path / "whole.csv"
    sweep(base, KILL_GRID, out=ref, executor="batch", progress=False, cache=cache)
    out = tmp_path / "killed.csv"
    seen: dict = {}

    def kill_a_worker():
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and not seen:
            if out.exists() and data_lines(out) >= 1:
                workers = multiprocessing.active_children()
                if workers:
                    seen["rows"], seen["pid"] = data_lines(out), workers[0].pid
                    os.kill(workers[0].pid, signal.SIGKILL)
                    return
            time.sleep(0.002)

    killer = threading.Thread(target=kill_a_worker, daemon=True)
    killer.start()
    res = sweep(base, KILL_GRID, out=out, executor="processes", workers=2, chunk_size=25, progress=False)
    killer.join(timeout=5)
    assert seen and seen["rows"] < 1000, "the worker was not killed while the sweep ran"
    assert res.retried >= 25  # the runs in flight on the dead pool were run again
    assert res.computed == 1000 and res.failed == 0
    assert data_lines(out) == 1000
    assert rows_of(out) == rows_of(ref)  # every row exactly once, identical to the uninterrupted sweep
    assert not multiprocessing.active_children()  # the replacement pool is gone too
    assert not running(seen["pid"])


def _cli(out: Path, grid: dict, *extra: str) -> list[str]:
    argv = [sys.executable, "-m", "hierflat", "sweep", "paper_quadrotor", "-s", "two_level"]
    for k, v in grid.items():
        argv += ["--grid", f"{k}={json.dumps(v)}"]
    return argv + ["-o", str(out), "--quiet", *extra]


def _wait_for_rows(proc, out: Path, n: int, timeout: float = 240.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if out.exists() and data_lines(out) >= n:
            return
        time.sleep(0.01)
    err = proc.stderr.read().decode()[-3000:] if proc.poll() is not None else ""
    pytest.fail(f"no {n} rows in {out} while the sweep ran (exit {proc.poll()}): {err}")


#: 300 runs of 20 s at 1 kHz noise, one per task: about 6 s of queue on two workers of an idle 2-core machine,
#: twice the time the workers may take to go after Ctrl-C (and longer on a busy one).
N_CTRL_C = 300
CTRL_C_GRID = {"noise_kind": ["uniform"], "noise_magnitude": [0.05], "noise_rate": [1000.0],
               "seed": list(range(N_CTRL_C))}  # fmt: skip


@linux_only
def test_ctrl_c_cancels_pending_runs_keeps_finished_rows_and_stops_the_workers(tmp_path, cache):
    out = tmp_path / "ctrl_c.csv"
    proc = subprocess.Popen(_cli(out, CTRL_C_GRID, "--executor", "processes", "--workers", "2", "--chunk-size", "1"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)  # fmt: skip
    try:
        _wait_for_rows(proc, out, 2)
        children = children_of(proc.pid)
        workers = [c for c in children if is_worker(c)]
        assert len(workers) == 2
        proc.send_signal(signal.SIGINT)
        # the old behaviour ran the whole queue on its workers before exiting
        assert wait_gone(workers, timeout=3.0) == [], "workers still running 3 s after Ctrl-C: work not cancelled"
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pytest.fail("the sweep did not exit within seconds of Ctrl-C")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = proc.stderr.read().decode()
    assert proc.returncode == 130, err
    assert "interrupted" in err and "run the same sweep again to resume" in err and "Traceback" not in err
    assert wait_gone(children) == []  # nothing left behind (the resource tracker neither)
    done = rows_of(out)
    assert 2 <= len(done) < N_CTRL_C
    assert all(r["status"] == "ok" for r in done.values())
    assert len(load_sweep(out)) == len(done)
    # the resume completes the rest, no run twice
    base = load_scenarios("paper_quadrotor")["two_level"]
    res = sweep(base, CTRL_C_GRID, out=out, executor="batch", progress=False, cache=cache)
    assert res.skipped == len(done) and res.computed == N_CTRL_C - len(done)
    whole = rows_of(out)
    assert len(whole) == N_CTRL_C and all(whole[k] == v for k, v in done.items())


@linux_only
def test_workers_exit_when_the_sweep_process_is_killed(tmp_path):
    out = tmp_path / "orphans.csv"
    grid = {"noise_kind": ["uniform"], "noise_magnitude": [0.05], "noise_rate": [1000.0], "seed": list(range(60))}
    proc = subprocess.Popen(_cli(out, grid, "--executor", "processes", "--workers", "2", "--chunk-size", "1"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)  # fmt: skip
    try:
        _wait_for_rows(proc, out, 1)
        workers = children_of(proc.pid)
        assert sum(is_worker(c) for c in workers) == 2
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert wait_gone(workers) == []  # ~300 MB each used to stay behind, running the queue
    n = data_lines(out)
    assert 1 <= n < 60 and len(load_sweep(out)) == n  # complete rows only; a torn line would not count


# =========================================================================== command line
_MODEL_MODULE = """
import sympy as sp
import hierflat as hf

def double_integrator():
    p, v, u = sp.symbols("p v u", real=True)
    return hf.ControlAffineSystem(states=[p, v], inputs=[u], f=[v, 0], g=[[0], [1]], outputs=[p],
                                  name="sweep test double integrator")
"""

_IMPORTING_SCENARIO = """
scenarios:
  di:
    model: "sweep_test_models_hierflat:double_integrator"
    architecture: two-level
    decay: 1.0
    x0: [0.1, 0.0]
    t_span: [0.0, 1.0]
    plan: {kind: straight_line, z0: [0], zf: [1]}
    solver: {method: RK45, rtol: 1.0e-6, atol: 1.0e-8, t_eval: 11}
"""


def test_cli_passes_allow_import_repair_and_retries(tmp_path, monkeypatch, capsys):
    (tmp_path / "sweep_test_models_hierflat.py").write_text(_MODEL_MODULE)
    monkeypatch.syspath_prepend(str(tmp_path))
    scen = tmp_path / "di.yaml"
    scen.write_text(_IMPORTING_SCENARIO)
    out = tmp_path / "di.csv"
    argv = [str(scen), "--grid", "decay=1,2", "-o", str(out), "--quiet", "--executor", "batch"]
    assert cli_sweep(argv) == 2  # a file naming 'module:function' is refused without the opt-in
    err = capsys.readouterr().err
    assert "--allow-import" in err and "Traceback" not in err and not out.exists()
    assert cli_sweep([*argv, "--allow-import", "--retries", "0"]) == 0
    assert "2 runs" in capsys.readouterr().out
    rows = rows_of(out)
    assert len(rows) == 2 and {r["status"] for r in rows.values()} == {"ok"}
    content = out.read_bytes()
    lines = content.splitlines(keepends=True)
    out.write_bytes(lines[0] + lines[1].replace(b",ok,", b",ok,,", 1) + lines[2])  # line 2: an extra cell
    assert cli_sweep([*argv, "--allow-import"]) == 2
    err = capsys.readouterr().err
    assert "line 2: " in err and "--repair" in err and "Traceback" not in err
    assert cli_sweep([*argv, "--allow-import", "--repair"]) == 0
    assert rows_of(out) == rows
    assert cli_sweep([*argv, "--allow-import", "--retries", "-1"]) == 2
    assert "retries must be an integer >= 0" in capsys.readouterr().err


# ------------------------------------------------------------------ bounded inputs, precise messages
@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="needs /dev/zero")
def test_device_output_refused_before_reading(base, tmp_path, monkeypatch):
    """-o /dev/zero (or /dev/full) yields bytes forever: refused by its file type, not read."""

    def no_read(*a, **k):  # any read of the output would be a bug
        raise AssertionError("the output file was read")

    monkeypatch.setattr(sweeps.store, "_read_header", no_read)
    with pytest.raises(SweepFileError, match="character device, not a regular file") as err:
        sweep(base, {"decay": [1.0]}, out="/dev/zero", executor="batch", progress=False)
    assert err.value.path == Path("/dev/zero")
    with pytest.raises(SweepFileError, match="not a regular file"):
        load_sweep("/dev/zero")


def test_fifo_output_refused(base, tmp_path):
    if not hasattr(os, "mkfifo"):
        pytest.skip("no FIFOs here")
    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)
    with pytest.raises(SweepFileError, match="FIFO"):
        sweep(base, {"decay": [1.0]}, out=fifo, executor="batch", progress=False)


def test_cli_device_output_message(capsys):
    code = cli_sweep(["paper_quadrotor", "-s", "two_level", "-g", "decay=1", "-o", "/dev/zero", "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "/dev/zero is a character device" in err and "Traceback" not in err


def test_header_sniff_is_bounded(tmp_path, monkeypatch):
    """A big file without a newline is refused after reading at most the header limit."""
    monkeypatch.setattr(sweeps.store, "_HEADER_LIMIT", 4096)
    big = tmp_path / "blob.csv"
    big.write_bytes(b"x" * 100_000)
    reads = []
    real = sweeps.store.os.read

    def counting_read(fd, n):
        b = real(fd, n)
        reads.append(len(b))
        return b

    sheet = sweeps._Sheet(big)
    sheet.open()
    try:
        monkeypatch.setattr(sweeps.store.os, "read", counting_read)
        with pytest.raises(SweepFileError, match="first line is longer than 4,096 bytes"):
            sheet.scan(["decay"], "f" * 16)
    finally:
        monkeypatch.setattr(sweeps.store.os, "read", real)
        sheet.close()
    assert sum(reads) <= 4096
    assert big.read_bytes() == b"x" * 100_000  # unchanged
    with pytest.raises(SweepFileError, match="longer than 4,096 bytes"):
        load_sweep(big)


def test_header_sniff_rejects_a_non_sweep_first_line_before_the_rest(tmp_path, monkeypatch):
    monkeypatch.setattr(sweeps.store, "_HEADER_LIMIT", 64)
    f = tmp_path / "notes.csv"
    f.write_bytes(b"a,b,c\n" + b"y" * 10_000)
    calls = []
    real = sweeps.store._scan
    monkeypatch.setattr(
        sweeps.store, "_scan", lambda path, raw, *a, **k: (calls.append(len(raw)), real(path, raw, *a, **k))[1]
    )
    with pytest.raises(SweepFileError, match="not the header of a sweep file"):
        load_sweep(f)
    assert calls == [len(b"a,b,c\n")]  # only the header line was checked: the rest never read into a scan


def test_huge_range_refused_while_parsing(monkeypatch):
    def no_linspace(*a, **k):
        raise AssertionError("the range was built")

    monkeypatch.setattr(sweeps.command_line.np, "linspace", no_linspace)
    with pytest.raises(ValueError, match=r"N = 1,000,000,000 values, more than the 1,000,000 runs") as err:
        sweeps.parse_grid(["noise_magnitude=0:1:1000000000"])
    assert "1000 sweeps" in str(err.value) and "--max-runs" in str(err.value)
    with pytest.raises(ValueError, match="more than the 10 runs"):
        sweeps.parse_grid(["decay=1:2:11"], max_runs=10)


def test_grid_size_refused_before_building(base, tmp_path, monkeypatch):
    """The product of the axes is checked before a value is checked or a run key made."""

    def no_key(*a, **k):
        raise AssertionError("a run was built")

    monkeypatch.setattr(sweeps.grid, "run_key", no_key)
    grid = {"decay": range(1, 1001), "seed": range(1001)}  # 1,001,000 runs, never made lists
    with pytest.raises(ValueError, match=r"1,001,000 runs, more than max_runs=1,000,000") as err:
        sweeps.expand_grid(base, grid)
    assert "decay: 1,000 x seed: 1,001" in str(err.value) and "Split the sweep" in str(err.value)
    with pytest.raises(ValueError, match="more than max_runs=5"):
        sweep(base, {"decay": [1.0, 2.0, 3.0], "seed": [0, 1]}, out=tmp_path / "s.csv", max_runs=5, progress=False)
    assert not (tmp_path / "s.csv").exists()
    with pytest.raises(ValueError, match="samples=10 has 10 runs"):
        sweeps.expand_grid(base, {"decay": [1.0, 2.0]}, samples=10, max_runs=5)
    with pytest.raises(ValueError, match="10,000,000,000 values"):
        sweeps.expand_grid(base, {"decay": range(10**10)}, samples=3)
    with pytest.raises(ValueError, match="max_runs must be a positive integer"):
        sweeps.expand_grid(base, {"decay": [1.0]}, max_runs=0)


def test_grid_within_max_runs_runs(base):
    monkey_runs = sweeps.expand_grid(base, {"decay": [1.0, 2.0, 3.0], "seed": [0, 1]}, max_runs=6)
    assert len(monkey_runs) == 6
    assert len(sweeps.expand_grid(base, {"decay": [1.0, 2.0, 3.0], "seed": [0, 1]}, max_runs=None)) == 6


def test_cli_max_runs_flag(tmp_path, capsys):
    out = tmp_path / "s.csv"
    code = cli_sweep(["paper_quadrotor", "-s", "two_level", "-g", "decay=1,2,3", "-g", "seed=0,1", "--max-runs",
                      "4", "-o", str(out), "--quiet"])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and "6 runs, more than max_runs=4" in err and not out.exists()


def test_cli_grid_file_missing_names_the_grid_file(tmp_path, capsys):
    missing = tmp_path / "nonexist.yaml"
    code = cli_sweep(["paper_quadrotor", "-s", "two_level", "--grid-file", str(missing), "-o",
                      str(tmp_path / "s.csv"), "--quiet"])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2
    assert f"cannot read the grid file {missing}" in err and "No such file" in err
    assert "names the sweep file" not in err
    bad = tmp_path / "bad.yaml"
    bad.write_text("decay: [1, 2\n")
    code = cli_sweep(["paper_quadrotor", "-s", "two_level", "--grid-file", str(bad), "-o", str(tmp_path / "s.csv")])
    err = capsys.readouterr().err
    assert code == 2 and f"the grid file {bad}" in err and "not valid YAML" in err


def test_scheduler_unreachable_message(base, tmp_path, monkeypatch, capsys):
    distributed = pytest.importorskip("distributed")

    def refuse(address, *a, **k):  # what distributed.Client raises for a port nobody listens on
        raise OSError(f"Timed out trying to connect to {address} after 30 s")

    monkeypatch.setattr(distributed, "Client", refuse)
    out = tmp_path / "s.csv"
    with pytest.raises(sweeps.SweepSchedulerError) as err:
        sweep(base, {"decay": [1.0]}, out=out, scheduler="tcp://127.0.0.1:1", progress=False)
    msg = str(err.value)
    assert "could not reach the Dask scheduler at tcp://127.0.0.1:1" in msg and "dask scheduler" in msg
    assert "Timed out" in msg and "names the sweep file" not in msg and "permissions" not in msg
    assert isinstance(err.value, ConnectionError) and not out.exists()
    assert str(pickle.loads(pickle.dumps(err.value))) == msg
    code = cli_sweep(["paper_quadrotor", "-s", "two_level", "-g", "decay=1", "--scheduler", "tcp://127.0.0.1:1",
                      "-o", str(out), "--quiet"])  # fmt: skip
    cli_err = capsys.readouterr().err
    assert code == 1 and "could not reach the Dask scheduler at tcp://127.0.0.1:1" in cli_err
    assert "names the sweep file" not in cli_err and not out.exists()


def test_oserror_hint_only_for_the_sweep_file(tmp_path):
    out = tmp_path / "d" / "s.csv"
    own = PermissionError(13, "Permission denied", str(out))
    assert "(-o names the sweep file)" in sweeps._oserror_message(own, out)
    parent = PermissionError(13, "Permission denied", str(out.parent))
    assert "cannot write the sweep file" in sweeps._oserror_message(parent, out)
    other = FileNotFoundError(2, "No such file or directory", str(tmp_path / "kernels" / "k.so"))
    text = sweeps._oserror_message(other, out)
    assert "names the sweep file" not in text and "k.so" in text


_UNGUARDED = """
import hierflat
from hierflat.scenario import load_scenarios
base = load_scenarios("paper_quadrotor")["two_level"].with_changes(t_span=[0.0, 2.0])
hierflat.sweep(base, {"decay": [1.0, 3.0]}, out=OUT, executor="processes", workers=2, retries=0, progress=False)
"""


def test_a_script_without_the_main_guard_is_told_to_add_it(tmp_path):
    # each spawned worker imports the script: unguarded, the sweep starts again in every worker and they
    # die before any run finishes; the error named permissions and disk space, not the guard
    script = tmp_path / "my_sweep.py"
    script.write_text(f"OUT = {str(tmp_path / 'out.csv')!r}\n" + _UNGUARDED)
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode != 0
    last = proc.stderr.strip().splitlines()[-1]
    assert "SweepInfrastructureError" in last and "before any run finished" in last, last
    assert "my_sweep.py" in last and "if __name__ ==" in last, last
    assert data_lines(tmp_path / "out.csv") == 0
