"""Rows of a sweep file: the row of a run (a result or a failure), the file's columns and the CSV cells."""

from __future__ import annotations

import json
from collections.abc import Sequence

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


def _result_row(key, params, *, status, message, arch, final, mx, bound, held, max_trk, fin_trk, t_stop,
                peaks_w, peaks_x, nfev, wall) -> dict:  # fmt: skip
    return {
        "run_key": key,
        "params": params,
        "status": status,
        "error_type": "",
        "message": message.replace("\r", " ").replace("\n", " "),
        "architecture": arch,
        "final_error": final,
        "max_error": mx,
        "bound": bound,
        "bound_held": bool(held) and status == "ok",
        "max_tracking_error": max_trk,
        "final_tracking_error": fin_trk,
        "t_stop": t_stop,
        "peak_inputs": [float(v) for v in peaks_w],
        "peak_states": [float(v) for v in peaks_x],
        "rhs_evaluations": int(nfev),
        "wall_time": wall,
    }


_RESULT_COLUMNS = ("status", "error_type", "message", "architecture", "final_error", "max_error", "bound",
                   "bound_held", "max_tracking_error", "final_tracking_error", "t_stop")  # fmt: skip


def _result_columns(params: Sequence[str]) -> list[str]:
    # a swept architecture is already a parameter column
    return [c for c in _RESULT_COLUMNS if c not in params]


def _columns(params: list[str], input_names, state_names) -> list[str]:
    cols = ["run_key", "scenario", *params, *_result_columns(params)]
    cols += [f"peak_{nm}" for nm in input_names]
    cols += [f"peak_abs_{nm}" for nm in state_names]
    cols += ["rhs_evaluations", "wall_time"]
    return cols


def _cells(row: dict, scen_name: str, params: list[str], n_in: int, n_st: int) -> list[str]:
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
    out += [""] * (n_in + n_st) if failed else [_fmt(v) for v in (*row["peak_inputs"], *row["peak_states"])]
    out += ["" if failed else _fmt(row["rhs_evaluations"]), _fmt(row["wall_time"])]
    return out
