"""The chains of a linearization that a plan fills: which flat outputs are planned, which are fixed, and the
ξ (N, n) and u = y^(r) (N, m) that a plan and the fixed outputs give on a time grid."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..linearization import Linearization
from .plans import Plan, _finite_vector


def _resolve_outputs(lin: Linearization, outputs) -> tuple[int, ...]:
    names = tuple(lin.system.output_names)
    if outputs is None:
        return tuple(range(len(names)))
    if isinstance(outputs, (str, int, np.integer)):
        outputs = (outputs,)
    idx = []
    for o in outputs:
        if isinstance(o, (int, np.integer)) and not isinstance(o, bool):
            if not 0 <= int(o) < len(names):
                raise ValueError(f"output index {o} out of range: the flat outputs are {list(names)}")
            idx.append(int(o))
        elif str(o) in names:
            idx.append(names.index(str(o)))
        else:
            raise ValueError(f"{o!r} is not a flat output of {lin.system.name}; the flat outputs are {list(names)}")
    if len(set(idx)) != len(idx):
        raise ValueError(f"outputs lists a flat output twice: {list(outputs)}")
    if not idx:
        raise ValueError("outputs is empty: plan at least one flat output")
    return tuple(idx)


def _offsets(lin: Linearization) -> tuple[int, ...]:
    return tuple(int(v) for v in np.concatenate([[0], np.cumsum(lin.relative_degrees)[:-1]]))


def _state_vector(lin: Linearization, x, what: str) -> np.ndarray:
    x = _finite_vector(x, what)
    n = lin.n
    if x.size != n:
        names = list(lin.extended_system.state_names)
        raise ValueError(
            f"{what} must have the {n} components of the extended state {names} "
            f"(compensator states of the prolongation appended), got {x.size}"
        )
    return x


def _fixed_specs(lin: Linearization, planned: tuple[int, ...], fixed) -> dict[int, Any]:
    names = tuple(lin.system.output_names)
    spec: dict[int, Any] = {}
    for key, val in dict(fixed or {}).items():
        (i,) = _resolve_outputs(lin, (key,))
        if i in planned:
            raise ValueError(f"flat output {names[i]!r} is both planned and fixed; drop it from one of them")
        if isinstance(val, Plan):
            if val.dim != 1:
                raise ValueError(f"fixed[{names[i]!r}] must be a plan of dimension 1, got dimension {val.dim}")
            spec[i] = val
        else:
            try:
                v = float(val)
            except (TypeError, ValueError) as exc:
                raise ValueError(
                    f"fixed[{names[i]!r}] must be a number (held constant, zero derivatives) or a Plan of "
                    f"dimension 1, got {val!r}"
                ) from exc
            if not math.isfinite(v):
                raise ValueError(f"fixed[{names[i]!r}] must be finite")
            spec[i] = v
    missing = [names[i] for i in range(len(names)) if i not in planned and i not in spec]
    if missing:
        example = ", ".join(f"{n!r}: 0.0" for n in missing)
        raise ValueError(
            f"flat output(s) {missing} are neither planned nor fixed; the concrete state needs every chain "
            f"of xi. Plan them (outputs=...) or fix them, e.g. fixed={{{example}}} (held at 0 with zero "
            f"derivatives, like the paper's yaw with its own tracking loop)."
        )
    return spec


def _fixed_xi_u(lin: Linearization, spec: Mapping[int, Any], t: np.ndarray):
    """Contributions of the fixed chains to ξ (N, n) and u (N, m)."""
    offs, rs = _offsets(lin), lin.relative_degrees
    xi = np.zeros((t.size, lin.n))
    u = np.zeros((t.size, lin.m))
    for i, val in spec.items():
        if isinstance(val, Plan):
            d = val.derivatives(t, rs[i])[:, :, 0]
            xi[:, offs[i] : offs[i] + rs[i]] = d[:, : rs[i]]
            u[:, i] = d[:, rs[i]]
        else:
            xi[:, offs[i]] = val
    return xi, u


def _planned_columns(lin: Linearization, plan: Plan, outputs) -> tuple[int, ...]:
    names = tuple(lin.system.output_names)
    if outputs is not None:
        idx = _resolve_outputs(lin, outputs)
    elif plan.names is not None:
        idx = _resolve_outputs(lin, plan.names)
    elif plan.dim == len(names):
        idx = tuple(range(len(names)))
    else:
        raise ValueError(
            f"the plan has dimension {plan.dim} and no names, and {lin.system.name} has {len(names)} flat "
            f"outputs {list(names)}: say which ones it plans with outputs=(...) (or give the plan names)"
        )
    if len(idx) != plan.dim:
        raise ValueError(
            f"the plan has dimension {plan.dim} but {len(idx)} outputs were named: {[names[i] for i in idx]}"
        )
    return idx


def _plan_xi_u(lin: Linearization, plan: Plan, idx, fixed_spec, t: np.ndarray):
    offs, rs = _offsets(lin), lin.relative_degrees
    xi, u = _fixed_xi_u(lin, fixed_spec, t)
    rmax = max(rs[i] for i in idx)
    d = plan.derivatives(t, rmax)  # (N, rmax+1, dim)
    for col, i in enumerate(idx):
        xi[:, offs[i] : offs[i] + rs[i]] = d[:, : rs[i], col]
        u[:, i] = d[:, rs[i], col]
    return xi, u
