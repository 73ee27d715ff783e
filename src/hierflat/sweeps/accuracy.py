"""The accuracy check: sweep rows against a tight-tolerance reference solution."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .base import _base_fingerprint, _resolve_base
from .grid import _design_changes, _split, run_key
from .runs import _noise_for, _x0_for
from .store import read_rows


@dataclass(frozen=True)
class AccuracyCheck:
    """Sweep rows compared with a tight-tolerance reference solution (see :func:`check_sample`).

    Attributes
    ----------
    run_keys : tuple of str
        The rows checked.
    max_final_error_deviation, max_max_error_deviation : float
        Largest ``|row − reference|`` of the final and the maximum output error.
    status_agrees : bool
        Whether every checked row has the reference's status.
    tolerance : float
    passed : bool
    reference : str
        The reference method and tolerances.
    """

    run_keys: tuple[str, ...]
    max_final_error_deviation: float
    max_max_error_deviation: float
    status_agrees: bool
    tolerance: float
    passed: bool
    reference: str

    def __str__(self) -> str:
        return (
            f"accuracy check on {len(self.run_keys)} runs against {self.reference}: "
            f"max |final error - ref| = {self.max_final_error_deviation:.2e}, "
            f"max |max error - ref| = {self.max_max_error_deviation:.2e}, statuses agree: {self.status_agrees} "
            f"-> {'passed' if self.passed else 'FAILED'} (tolerance {self.tolerance:g})"
        )


def check_sample(
    base,
    path,
    n: int = 5,
    *,
    scenario: str | None = None,
    seed: int = 0,
    rtol: float = 1e-11,
    atol: float = 1e-13,
    tolerance: float = 1e-6,
    keys: Sequence[str] | None = None,
) -> AccuracyCheck:
    """Re-run a sample of a sweep's rows with scipy's DOP853 at tight tolerances and compare.

    Parameters
    ----------
    base, scenario
        The sweep's base scenario (as for :func:`sweep`).
    path : path
        The sweep file.
    n : int
        How many rows (drawn with ``seed`` among the rows that did not fail
        to build).
    rtol, atol : float
        Tolerances of the reference solution.
    tolerance : float
        Largest accepted ``|row − reference|`` of the final and maximum
        output errors (relative to ``max(1, |reference|)``).
    keys : sequence of str, optional
        Check these run keys instead of a random sample.

    Returns
    -------
    AccuracyCheck

    Examples
    --------
    >>> print(check_sample("paper_quadrotor", "sweep.csv", n=3, scenario="two_level"))   # doctest: +SKIP
    """
    from ..errors import SingularityError

    base = _resolve_base(base, scenario)
    rows = read_rows(path)
    fp = _base_fingerprint(base)
    usable = [r for r in rows if r["status"] != "error"]
    if keys is None:
        rng = np.random.default_rng(seed)
        pick = rng.choice(len(usable), size=min(n, len(usable)), replace=False) if usable else []
        sel = [usable[int(i)] for i in sorted(pick)]
    else:
        want = set(keys)
        sel = [r for r in usable if r["run_key"] in want]
    dev_f = dev_m = 0.0
    agree = True
    cache: dict = {}
    for row in sel:
        p = row["params"]
        if run_key(fp, p) != row["run_key"]:
            raise ValueError(f"run {row['run_key']} of {path} does not come from this base scenario ({base.name})")
        design, run = _split(p)
        sc = base.with_changes(**_design_changes(design)) if design else base
        built = sc.build(cache)
        try:
            ref = built.run(x0=_x0_for(run, built), noise=_noise_for(run, built.simulate_kwargs["noise"]),
                            method="DOP853", rtol=rtol, atol=atol)  # fmt: skip
        except SingularityError:
            agree &= row["status"] == "singular"
            continue
        agree &= ref.status.value == row["status"]
        if ref.ok and row["status"] == "ok":
            dev_f = max(dev_f, abs(float(row["final_error"]) - ref.final_output_error)
                        / max(1.0, abs(ref.final_output_error)))  # fmt: skip
            dev_m = max(dev_m, abs(float(row["max_error"]) - ref.max_output_error)
                        / max(1.0, abs(ref.max_output_error)))  # fmt: skip
    passed = bool(agree and dev_f <= tolerance and dev_m <= tolerance)
    return AccuracyCheck(tuple(r["run_key"] for r in sel), dev_f, dev_m, bool(agree), tolerance, passed,
                         f"scipy DOP853 (rtol {rtol:g}, atol {atol:g})")  # fmt: skip
