"""The exceptions of a sweep: interrupted, infrastructure failure, unusable file, locked file, unreachable scheduler.

They are defined here and re-exported by :mod:`hierflat.sweeps`, the module their ``__module__`` names (so
messages, pickles and documentation keep saying ``hierflat.sweeps.SweepFileError``).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

__all__ = [
    "SweepInterrupted",
    "SweepInfrastructureError",
    "SweepFileError",
    "SweepLockedError",
    "SweepSchedulerError",
]


class SweepInterrupted(KeyboardInterrupt):
    """A sweep stopped by Ctrl-C (``KeyboardInterrupt``); the rows that finished are in the file.

    Pending runs were cancelled and worker processes terminated.  Running the
    same sweep again resumes where it stopped.

    Attributes
    ----------
    path : Path
        The sweep file.
    done : int
        Runs in the file (earlier calls and this one).
    runs : int
        Runs in the sweep.
    """

    def __init__(self, path: Path, done: int, runs: int):
        super().__init__(
            f"sweep interrupted: {done} of {runs} runs are in {path}; run the same sweep again to resume "
            f"(finished runs are kept and not run again)"
        )
        self.path = Path(path)
        self.done = done
        self.runs = runs

    def __str__(self) -> str:
        return str(self.args[0])

    def __reduce__(self):
        return (type(self), (self.path, self.done, self.runs))


class SweepInfrastructureError(RuntimeError):
    """A sweep stopped because runs kept failing for a reason outside them, after the retries.

    A dead worker process, an ``OSError`` (permissions, a full disk, ...), a
    ``MemoryError`` or a broken kernel cache is not a result of a run: it is
    not written as a row.  The rows that finished are in the file; fix the
    cause and run the same sweep again to resume.

    Attributes
    ----------
    path : Path
        The sweep file.
    done, runs : int
        Runs in the file, and in the sweep.
    cause : str
        The last failure, as ``"Type: message"``.
    """

    def __init__(self, path: Path, done: int, runs: int, cause: str, attempts: int):
        super().__init__(
            f"sweep stopped: a batch of runs failed {attempts} time{'s' if attempts != 1 else ''} for a reason outside "
            f"the runs ({cause}); "
            f"{done} of {runs} runs are in {path} and no failed attempt was written as a row. Fix the cause "
            f"(permissions, free disk space or memory, the kernel cache folder) and run the same sweep again to "
            f"resume"
        )
        self.path = Path(path)
        self.done = done
        self.runs = runs
        self.cause = cause
        self.attempts = attempts

    def __reduce__(self):
        return (type(self), (self.path, self.done, self.runs, self.cause, self.attempts))


class SweepFileError(ValueError):
    """The output file cannot take this sweep's rows: not a sweep file, another sweep, or malformed rows.

    Nothing was written: the file is as it was.

    Attributes
    ----------
    path : Path
    lines : tuple of int
        The malformed lines (1-based, the header is line 1), if that is the problem.
    """

    def __init__(self, message: str, path: Path, lines: Sequence[int] = ()):
        super().__init__(message)
        self.path = Path(path)
        self.lines = tuple(lines)

    def __reduce__(self):
        return (type(self), (str(self), self.path, self.lines))


class SweepLockedError(RuntimeError):
    """Another sweep is writing the output file.

    Attributes
    ----------
    path : Path
    pid : int or None
        The process holding the file, where the platform says (Linux).
    """

    def __init__(self, path: Path, pid: int | None = None, command: str = ""):
        who = f" (process {pid}{': ' + command if command else ''})" if pid is not None else ""
        super().__init__(
            f"another sweep is writing {path}{who}; wait for it to finish or stop it, or write to another file "
            f"(out=... / -o)"
        )
        self.path = Path(path)
        self.pid = pid
        self.command = command

    def __reduce__(self):
        return (type(self), (self.path, self.pid, self.command))


class SweepSchedulerError(ConnectionError):
    """The Dask scheduler a sweep was given could not be reached (an ``OSError``).

    Raised before the sweep file is touched.  ``address`` is the scheduler's
    address; the message says how to check it.
    """

    def __init__(self, address: str, cause: str):
        self.address, self.cause = address, cause
        super().__init__(_scheduler_message(address, cause))

    def __str__(self) -> str:
        return _scheduler_message(self.address, self.cause)

    def __reduce__(self):
        return (type(self), (self.address, self.cause))


def _scheduler_message(address: str, cause: str) -> str:
    return (
        f"could not reach the Dask scheduler at {address} ({cause}); the sweep file was not touched. Check that "
        f"`dask scheduler` is running there and listening on that address and port (it prints 'Scheduler at: "
        f"tcp://HOST:PORT' when it starts), that a firewall lets you reach it, and that workers are attached "
        f"(`dask worker {address}`); or drop --scheduler / scheduler= to run on this machine"
    )
