"""Rows of a sweep file: the row of a run (a result or a failure), the file's columns and the CSV cells."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from .grid import _plain


def _statuses() -> tuple[str, ...]:
    """Every status a row can have: the run statuses of :class:`~hierflat.simulation.Status`, then ``error``."""
    from ..simulation import Status

    return (*(s.value for s in Status), "error")


def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return "True" if v else "False"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, str):
        return v
    return json.dumps(_plain(v), sort_keys=True)


def _fmt_param(v) -> str:
    """A parameter value as a CSV cell: JSON, except a word that JSON would not read back as itself."""
    v = _plain(v)
    if isinstance(v, str) and not any(c in v for c in "\r\n"):  # a line break would split the row
        try:
            json.loads(v)
        except ValueError:
            return v
    return json.dumps(v, sort_keys=True)


def _parse_param(cell: str):
    try:
        return json.loads(cell)
    except ValueError:
        return cell


def _error_row(key, params, exc: BaseException, wall: float) -> dict:
    cause = exc.__cause__ if exc.__cause__ is not None else exc
    return {
        "run_key": key,
        "params": params,
        "status": "error",
        "error_type": type(cause).__name__,
        "message": f"{type(exc).__name__}: {exc}".replace("\r", " ").replace("\n", " "),
        "wall_time": wall,
    }


class _Figures(NamedTuple):
    """What a row records of a run that ran, read from a ``Result`` or from one entry of a ``BatchResult``."""

    status: str
    message: str
    architecture: str
    final_error: float
    max_error: float
    bound: float
    bound_held: bool
    max_tracking_error: float
    final_tracking_error: float
    t_stop: float
    peak_inputs: np.ndarray
    peak_states: np.ndarray
    rhs_evaluations: int


def _batch_figures(res, i: int, n_plant: int) -> _Figures:
    """The figures of run ``i`` of a :class:`~hierflat.engine.BatchResult` (peaks of the plant's states)."""
    return _Figures(
        res.status[i].value, res.message[i], res.architecture[i], res.final_output_error[i],
        res.max_output_error[i], res.bound[i], res.bound_held[i], res.max_tracking_error[i],
        res.final_tracking_error[i], res.t_stop[i], res.peak_inputs[i], res.peak_states[i, :n_plant],
        res.rhs_evaluations[i],
    )  # fmt: skip


def _run_figures(r, n_plant: int) -> _Figures:
    """The figures of a :class:`~hierflat.simulation.Result`: tracking errors and peaks from its trajectories."""
    three = r.tracking_error is not None
    return _Figures(
        r.status.value, r.message, r.architecture, r.final_output_error, r.max_output_error, r.bound,
        r.bound_held, r.max_tracking_error if three else math.nan,
        float(r.tracking_error[-1]) if three and r.tracking_error.size else math.nan,
        r.t_stop,
        np.nanmax(np.abs(r.w), axis=0) if r.w.shape[0] else np.full(r.w.shape[1], math.nan),
        np.max(np.abs(r.x[:, :n_plant]), axis=0) if r.x.shape[0] else np.full(n_plant, math.nan),
        r.rhs_evaluations,
    )  # fmt: skip


def _result_row(key: str, params: dict, result, *, n_plant: int, wall: float, index: int | None = None) -> dict:
    """The row of a run that ran, from a ``Result`` or (with ``index``) from that entry of a ``BatchResult``.

    Both give the same figures (status, message, architecture, final and maximum output error, bound (7)
    and whether it held, tracking errors, peaks of the inputs and of the plant's ``n_plant`` states,
    right-hand-side evaluations), so a run's row is the same whichever way it was integrated.
    """
    f = _run_figures(result, n_plant) if index is None else _batch_figures(result, index, n_plant)
    return {
        "run_key": key,
        "params": params,
        "status": f.status,
        "error_type": "",
        "message": f.message.replace("\r", " ").replace("\n", " "),
        "architecture": f.architecture,
        "final_error": f.final_error,
        "max_error": f.max_error,
        "bound": f.bound,
        "bound_held": bool(f.bound_held) and f.status == "ok",
        "max_tracking_error": f.max_tracking_error,
        "final_tracking_error": f.final_tracking_error,
        "t_stop": f.t_stop,
        "peak_inputs": [float(v) for v in f.peak_inputs],
        "peak_states": [float(v) for v in f.peak_states],
        "rhs_evaluations": int(f.rhs_evaluations),
        "wall_time": wall,
    }


_RESULT_COLUMNS = ("status", "error_type", "message", "architecture", "final_error", "max_error", "bound",
                   "bound_held", "max_tracking_error", "final_tracking_error", "t_stop")  # fmt: skip


def _result_columns(params: Sequence[str]) -> list[str]:
    # a swept architecture is already a parameter column
    return [c for c in _RESULT_COLUMNS if c not in params]


#: The columns of a sweep whose scenario has a ``robust`` field (its runs' certified bounds on the true plant).
ROBUST_COLUMNS = ("robust_bound", "robust_held", "robust_region_held", "robust_error")


#: The columns of a sweep whose scenario has ``obstacles`` (each run's closest approach; the certified clearance
#: and whether the run stayed within its margin for a ``reach_avoid`` plan, blank otherwise).
OBSTACLE_COLUMNS = ("min_distance", "certified_clearance", "within_margin", "touched")


def _columns(params: list[str], input_names, state_names, robust: bool = False, obstacles: bool = False) -> list[str]:
    cols = ["run_key", "scenario", *params, *_result_columns(params), *(ROBUST_COLUMNS if robust else ())]
    cols += list(OBSTACLE_COLUMNS) if obstacles else []
    cols += [f"peak_{nm}" for nm in input_names]
    cols += [f"peak_abs_{nm}" for nm in state_names]
    cols += ["rhs_evaluations", "wall_time"]
    return cols


def _cells(row: dict, scen_name: str, params: list[str], n_in: int, n_st: int, robust: bool = False,
           obstacles: bool = False) -> list[str]:  # fmt: skip
    p = row["params"]
    out = [row["run_key"], scen_name, *[_fmt_param(p.get(k)) for k in params]]
    failed = "architecture" not in row  # the run failed before it could run
    vals = {"status": row["status"], "error_type": row["error_type"], "message": row["message"]}
    if not failed:
        vals.update(
            architecture=row["architecture"], final_error=_fmt(row["final_error"]), max_error=_fmt(row["max_error"]),
            bound=_fmt(row["bound"]), bound_held=_fmt(row["bound_held"]),
            max_tracking_error=_fmt(row["max_tracking_error"]),
            final_tracking_error=_fmt(row["final_tracking_error"]), t_stop=_fmt(row["t_stop"]),
        )  # fmt: skip
    out += [vals.get(c, "") for c in _result_columns(params)]
    if robust:  # (blank for a run that failed before its bound, or whose bound stopped: robust_error says why)
        cells = {c: _fmt(row[c]) for c in ROBUST_COLUMNS if c in row and row[c] is not None}
        out += [cells.get(c, "").replace("\r", " ").replace("\n", " ") for c in ROBUST_COLUMNS]
    if obstacles:
        out += [_fmt(row[c]) if row.get(c) is not None else "" for c in OBSTACLE_COLUMNS]
    out += [""] * (n_in + n_st) if failed else [_fmt(v) for v in (*row["peak_inputs"], *row["peak_states"])]
    out += ["" if failed else _fmt(row["rhs_evaluations"]), _fmt(row["wall_time"])]
    return out
