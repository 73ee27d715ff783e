"""What :func:`~hierflat.sweeps.sweep` did (:class:`SweepResult`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .store import load_sweep


@dataclass(frozen=True)
class SweepResult:
    """What :func:`sweep` did.

    Attributes
    ----------
    path : Path
        The CSV file (one row per run).
    runs : int
        Distinct runs in the sweep.
    skipped : int
        Runs already in the file when the sweep started (not run again).
    computed : int
        Runs computed by this call.
    failed : int
        Of those, runs whose status is not ``ok``.
    executor : str
        How they ran.
    wall_time : float
        Seconds this call took.
    retried : int
        Run attempts repeated by this call because an attempt failed for a
        reason outside the run (a dead worker, an ``OSError``, ...); the rows
        are those of the attempt that finished.
    replaced : int
        Rows found in the file that recorded such a failure as their status
        (written by an older hierflat) or were malformed and repaired
        (``repair=True``); they were removed and their runs done again.
    """

    path: Path
    runs: int
    skipped: int
    computed: int
    failed: int
    executor: str
    wall_time: float
    retried: int = 0
    replaced: int = 0

    def to_pandas(self):
        """The whole sweep file as a ``pandas.DataFrame``."""
        return load_sweep(self.path)

    def __str__(self) -> str:
        extra = f", {self.retried} run attempts repeated after infrastructure failures" if self.retried else ""
        extra += f", {self.replaced} earlier rows replaced" if self.replaced else ""
        return (
            f"sweep {self.path}: {self.runs} runs ({self.skipped} already done, {self.computed} computed, "
            f"{self.failed} not ok{extra}) with {self.executor} in {self.wall_time:.2f} s"
        )
