"""Grids: the swept parameters, their values checked, and the runs of a sweep with their run keys."""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from .base import _base_fingerprint

_RUN_LEVEL = ("noise", "noise_kind", "noise_magnitude", "noise_rate", "seed", "x0", "x0_perturbation", "x0_seed")
_NOT_IN_GRID = ("name", "description", "noise_on_compensator", "solver", "model", "design_model", "robust")


#: Runs a sweep may have at most unless ``max_runs=`` (``--max-runs``) says otherwise: a larger grid is
#: refused before it is built (split it into several sweeps, or draw ``samples=`` runs from it).
MAX_RUNS = 1_000_000


def _noise_kinds() -> tuple[str, ...]:
    """The values of ``noise_kind``: ``none`` and the registered noise kinds (see :mod:`hierflat.noise`)."""
    from ..noise import noise_kinds

    return ("none", *noise_kinds())


def _fail(param: str, msg: str) -> ValueError:
    return ValueError(f"grid parameter {param!r}: {msg}")


def _is_num(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _plain(v):
    if isinstance(v, np.ndarray):
        return _plain(v.tolist())
    if isinstance(v, (np.floating,)):
        return float(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, Mapping):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


def _check_value(param: str, v, base):
    """Validate one grid value; returns it in plain form.  Design-level values are tried on ``base``."""
    v = _plain(v)
    if param == "decay":
        if not (_is_num(v) and math.isfinite(v) and v > 0):
            raise _fail(param, f"values must be positive numbers (λ of eq. 3), got {v!r}")
        return float(v)
    if param in ("noise_magnitude", "x0_perturbation"):
        if not (_is_num(v) and math.isfinite(v) and v >= 0):
            raise _fail(param, f"values must be numbers >= 0, got {v!r}")
        return float(v)
    if param == "noise_rate":
        if not (_is_num(v) and math.isfinite(v) and v > 0):
            raise _fail(param, f"values must be positive sample rates in Hz, got {v!r}")
        return float(v)
    if param in ("seed", "x0_seed"):
        if not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= 0):
            raise _fail(param, f"values must be integers >= 0, got {v!r}")
        return int(v)
    if param == "noise_kind":
        kinds = _noise_kinds()
        if v not in kinds:
            raise _fail(param, f"values must be one of {', '.join(kinds)}, got {v!r}")
        return v
    if param.startswith("x0_offset."):
        if not (_is_num(v) and math.isfinite(v)):
            raise _fail(param, f"values must be finite numbers, got {v!r}")
        return float(v)
    if param == "architecture" and isinstance(v, str):
        v = v.replace("_", "-")
    # a scenario field: let the scenario layer validate it
    from ..scenario import THREE_LEVEL_FIELDS, ScenarioError

    trial = {param: v}
    if param in THREE_LEVEL_FIELDS:  # valid for the three-level runs of the grid
        trial["architecture"] = "three-level"
    try:
        base.with_changes(**_design_changes(trial))
    except ScenarioError as exc:
        # reject the value itself; a clash with another field may be resolved by another swept
        # parameter, and otherwise becomes the status of the runs concerned
        if param in exc.path.replace("[", ".").split("."):
            raise _fail(param, f"value {v!r} is not valid: {exc}") from None
    return v


#: The grid keys named first (the others are the scenario's fields that may be swept).
_COMMON_KEYS = ("decay", "K", "architecture", "noise_kind", "noise_magnitude", "noise_rate", "seed", "noise",
                "x0_offset.<state>", "x0_perturbation", "x0_seed")  # fmt: skip


def grid_keys() -> tuple[str, ...]:
    """The parameters a grid may vary: run-level keys (noise, seeds, start offsets) and the scenario's fields.

    ``x0_offset.<state>`` stands for one key per state name (e.g. ``x0_offset.theta``).
    """
    from ..scenario import SCENARIO_FIELDS

    return _COMMON_KEYS + tuple(f for f in SCENARIO_FIELDS if f not in _COMMON_KEYS and f not in _NOT_IN_GRID)


def _check_param(param, base) -> None:
    from ..scenario import SCENARIO_FIELDS

    if not isinstance(param, str) or not param:
        raise ValueError(f"grid keys must be parameter names (strings), got {param!r}")
    if param in _RUN_LEVEL or param.startswith("x0_offset."):
        return
    if param in _NOT_IN_GRID or param not in SCENARIO_FIELDS:
        import difflib

        known, others = list(_COMMON_KEYS), [k for k in grid_keys() if k not in _COMMON_KEYS]
        close = difflib.get_close_matches(param, known + others, n=1)
        hint = f"did you mean {close[0]!r}? " if close else ""
        why = "cannot be swept" if param in _NOT_IN_GRID else "is not a sweep parameter"
        raise ValueError(f"grid parameter {param!r} {why}; {hint}parameters: {', '.join(known + others)}")


def _distribution(param: str, spec: Mapping, rng, n: int):
    if len(spec) != 1:
        raise _fail(param, f"a distribution is one of {{'uniform': [lo, hi]}}, {{'loguniform': [lo, hi]}}, "
                           f"{{'randint': [lo, hi]}}, got {dict(spec)!r}")  # fmt: skip
    ((kind, lim),) = spec.items()
    if kind not in ("uniform", "loguniform", "randint") or not (isinstance(lim, (list, tuple)) and len(lim) == 2):
        raise _fail(param, f"unknown distribution {dict(spec)!r}; use uniform, loguniform or randint with [lo, hi]")
    lo, hi = lim
    if not (_is_num(lo) and _is_num(hi) and hi >= lo):
        raise _fail(param, f"distribution limits must be numbers with hi >= lo, got {lim!r}")
    if kind == "uniform":
        return [float(x) for x in rng.uniform(lo, hi, n)]
    if kind == "loguniform":
        if lo <= 0:
            raise _fail(param, f"loguniform needs lo > 0, got {lim!r}")
        return [float(x) for x in np.exp(rng.uniform(np.log(lo), np.log(hi), n))]
    return [int(x) for x in rng.integers(int(lo), int(hi) + 1, n)]


def _check_max_runs(max_runs) -> None:
    if max_runs is not None and (isinstance(max_runs, bool) or not isinstance(max_runs, (int, np.integer))
                                 or max_runs < 1):  # fmt: skip
        raise ValueError(f"max_runs must be a positive integer or None (no limit), got {max_runs!r}")


def _too_many(n: int, what: str, max_runs: int) -> ValueError:
    return ValueError(
        f"{what} has {n:,} runs, more than max_runs={max_runs:,} (hierflat refuses it before building it: "
        f"the runs alone would take memory and time beyond one sweep). Split the sweep into several smaller "
        f"ones (e.g. one per value of a parameter; they may append to the same file in turn, as rows already "
        f"in it are not run again), draw a random subset with samples=N (--samples N), or raise the limit "
        f"with max_runs= (--max-runs) if you mean it"
    )


def expand_grid(
    base,
    grid: Mapping[str, Any] | None = None,
    samples: int | None = None,
    *,
    seed: int = 0,
    max_runs: int | None = MAX_RUNS,
    controller=None,
):
    """The runs of a sweep: ``[(run_key, params), ...]`` in a deterministic order, duplicates removed.

    Parameters
    ----------
    base : Scenario
    grid : mapping of parameter name to a list of values
        A full factorial grid (the product of the lists), or with ``samples``,
        the values to draw from: a list (uniform choice) or a distribution
        ``{"uniform": [lo, hi]}``, ``{"loguniform": [lo, hi]}``,
        ``{"randint": [lo, hi]}``.
    samples : int, optional
        Draw this many runs at random instead of the full grid.
    seed : int
        Seed of the random sample.
    max_runs : int or None
        Refuse a sweep of more runs than this (the product of the lists'
        lengths, or ``samples``) before building it; default
        :data:`MAX_RUNS`.  None: no limit.
    controller : callable, optional
        The sweep's ``controller=`` factory: its qualified name is part of
        the run keys (the runs of a user's controller are not those of the
        hierarchy).

    Raises
    ------
    ValueError
        A bad grid (the message names the parameter), or more runs than
        ``max_runs``.
    TypeError
        ``controller`` is not a module-level function or class.

    Examples
    --------
    >>> runs = expand_grid(base, {"decay": [1.0, 3.0], "noise_magnitude": [0.0, 0.1]})   # doctest: +SKIP
    >>> len(runs), runs[0][1]                                                            # doctest: +SKIP
    (4, {'decay': 1.0, 'noise_magnitude': 0.0})
    """
    from .user import _factory_name

    fp = _base_fingerprint(base, None if controller is None else _factory_name(controller))
    grid = {} if grid is None else grid
    if not isinstance(grid, Mapping):
        raise TypeError(f"grid must be a mapping of parameter name to a list of values, got {type(grid).__name__}")
    params = list(grid)
    _check_params(grid, base)
    _check_max_runs(max_runs)
    _check_size(grid, samples, max_runs)
    rng = np.random.default_rng(seed)  # drawn from parameter by parameter, in the grid's order
    columns = {p: _column(p, grid[p], base, samples, rng, max_runs) for p in params}
    if samples is not None:
        combos = [tuple(columns[p][i] for p in params) for i in range(int(samples))]
    else:
        combos = list(itertools.product(*(columns[p] for p in params))) if params else [()]
    return _keyed(fp, params, combos)


def _check_params(grid: Mapping[str, Any], base) -> None:
    """Every key a sweep parameter, and no two forms of one thing (``noise`` and ``noise_kind``, ...)."""
    for p in grid:
        _check_param(p, base)
    if ("noise" in grid) and any(k in grid for k in ("noise_kind", "noise_magnitude", "noise_rate")):
        raise ValueError("grid parameter 'noise' cannot be combined with noise_kind/noise_magnitude/noise_rate; "
                         "use one form")  # fmt: skip
    if "x0" in grid and ("x0_perturbation" in grid or any(p.startswith("x0_offset.") for p in grid)):
        raise ValueError("grid parameter 'x0' cannot be combined with x0_offset.* or x0_perturbation; use one form")


def _check_size(grid: Mapping[str, Any], samples, max_runs) -> None:
    """Refuse ``samples`` that is no positive integer, and more runs than ``max_runs``, before a run is built."""
    if samples is not None:
        if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
            raise ValueError(f"samples must be a positive integer (the number of random runs), got {samples!r}")
        if not grid:
            raise ValueError("samples needs a grid to draw from: give grid={'decay': {'uniform': [1, 5]}, ...}")
        if max_runs is not None and samples > max_runs:
            raise _too_many(int(samples), f"samples={samples:,}", int(max_runs))
    elif max_runs is not None:  # the grid's size, before a value is checked or a run is built
        sizes = {
            p: len(v) for p, v in grid.items() if not isinstance(v, (str, bytes, Mapping)) and hasattr(v, "__len__")
        }
        n = math.prod(sizes.values())
        if n > max_runs:
            axes = " x ".join(f"{p}: {k:,}" for p, k in sizes.items())
            raise _too_many(n, f"the grid ({axes})", int(max_runs))


def _column(p: str, vals, base, samples, rng, max_runs) -> list:
    """The checked values of parameter ``p``: its list, or ``samples`` draws from its list or distribution."""
    if isinstance(vals, Mapping) and samples is not None:
        return [_check_value(p, v, base) for v in _distribution(p, vals, rng, int(samples))]
    if isinstance(vals, Mapping):
        raise _fail(p, f"a distribution ({dict(vals)!r}) needs samples=N (random sampling); a full grid "
                       f"takes a list of values")  # fmt: skip
    if isinstance(vals, (str, bytes)) or not isinstance(vals, (list, tuple, np.ndarray, range)):
        raise _fail(p, f"expected a list of values, got {vals!r}; write {p}: [{vals!r}] for one value")
    if max_runs is not None and len(vals) > max_runs:  # e.g. range(10**12): never made a list
        raise _fail(p, f"{len(vals):,} values, more than max_runs={max_runs:,}; give fewer values, or "
                       f"raise max_runs= (--max-runs)")  # fmt: skip
    vals = list(vals)
    if not vals:
        raise _fail(p, "the list of values is empty; give at least one value")
    checked = []
    memo: dict[str, Any] = {}
    for v in vals:
        k = json.dumps(_plain(v), sort_keys=True, default=str)
        if k not in memo:
            memo[k] = _check_value(p, v, base)
        checked.append(memo[k])
    if samples is not None:
        idx = rng.integers(0, len(checked), int(samples))
        return [checked[i] for i in idx]
    return checked


def _keyed(fp: str, params: list[str], combos) -> list[tuple[str, dict]]:
    """``[(run_key, params), ...]`` of the combinations, in their order, each run once (``fp``: the base's
    fingerprint)."""
    out, seen = [], set()
    for combo in combos:
        prm = dict(zip(params, combo))
        key = run_key(fp, prm)
        if key in seen:
            continue
        seen.add(key)
        out.append((key, prm))
    return out


def run_key(base_fingerprint: str, params: Mapping[str, Any]) -> str:
    """The stable key of a run: a hash of the base scenario's fingerprint and the run's parameters."""
    text = json.dumps({"base": base_fingerprint, "params": _plain(dict(params))}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _split(params: Mapping[str, Any]) -> tuple[dict, dict]:
    design, run = {}, {}
    for k, v in params.items():
        if k in _RUN_LEVEL or k.startswith("x0_offset."):
            run[k] = v
        else:
            design[k] = v
    return design, run


def _design_changes(design: Mapping[str, Any]) -> dict:
    """The scenario changes of a design: swept tracking poles replace the scenario's gains (and swept gains
    its poles: the one determines the other); a two-level design drops every three-level-only field."""
    from ..scenario import THREE_LEVEL_FIELDS

    changes = dict(design)
    for given, other in (("tracking_poles", "tracking_gains"), ("tracking_gains", "tracking_poles")):
        if design.get(given) is not None:
            changes.setdefault(other, None)
    if changes.get("architecture") == "two-level":
        for f in THREE_LEVEL_FIELDS:  # (swept for the three-level runs, or the scenario's: unused here)
            changes[f] = None
    return changes
