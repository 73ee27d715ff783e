"""Primitive validators (numbers, strings, vectors, mappings, ...) and the data forms of scenario values."""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .._frozen import FrozenMap
from .errors import ScenarioError, _At, _suggest


def _is_number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _number(at: _At, v, *, positive=False, nonneg=False, finite=True, form=None) -> float:
    kind = "a positive number" if positive else "a number >= 0" if nonneg else "a number"
    if not _is_number(v):
        err = at.expected(form or kind, v)
        if isinstance(v, str) and re.fullmatch(r"[-+]?[0-9.]+[eE][0-9]+", v.strip()):
            err = ScenarioError(
                f"{err} (text, not a number: YAML 1.1 readers such as yaml.safe_load read {v} as a string; "
                f"write {v.lower().replace('e', 'e+')} or load the file with load_scenarios)",
                path=err.path,
            )
        raise err
    x = float(v)
    if finite and not math.isfinite(x):
        raise at.expected(form or f"a finite {kind.removeprefix('a ')}", v)
    if (positive and not x > 0) or (nonneg and not x >= 0):
        raise at.expected(form or kind, v)
    return x


def _integer(at: _At, v, *, minimum: int | None = None, form=None) -> int:
    ok = isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))
    if not ok or (minimum is not None and v < minimum):
        raise at.expected(form or ("an integer" if minimum is None else f"an integer >= {minimum}"), v)
    return int(v)


def _bool(at: _At, v) -> bool:
    if not isinstance(v, (bool, np.bool_)):
        raise at.expected("true or false", v)
    return bool(v)


def _string(at: _At, v, form="a string") -> str:
    if not isinstance(v, str) or not v:
        raise at.expected(form, v)
    return v


def _choice(at: _At, v, choices: Sequence[str], what: str = "one of") -> str:
    form = f"{what} " + ", ".join(repr(c) for c in choices)
    if not isinstance(v, str):
        raise at.expected(form, v)
    if v not in choices:
        hint = _suggest(v, choices).strip()
        raise at.error(f"expected {form}, got {v!r}" + (f"; {hint}" if hint else ""))
    return v


def _vector(at: _At, v, *, length: int | None = None, form=None, nonneg=False) -> tuple[float, ...]:
    form = form or (f"a list of {length} numbers" if length else "a list of numbers")
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if not isinstance(v, (list, tuple)) or not v:
        raise at.expected(form, v)
    if length is not None and len(v) != length:
        raise at.expected(form, v)
    return tuple(
        _number(at / i, x, nonneg=nonneg, form="a finite number" + (" >= 0" if nonneg else "")) for i, x in enumerate(v)
    )


def _matrix(at: _At, v, form="a matrix (a list of rows of numbers)") -> tuple[tuple[float, ...], ...]:
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if not isinstance(v, (list, tuple)) or not v or not all(isinstance(r, (list, tuple)) for r in v):
        raise at.expected(form, v)
    rows = tuple(_vector(at / i, r) for i, r in enumerate(v))
    if len({len(r) for r in rows}) != 1:
        raise at.error(f"expected {form} with rows of equal length, got row lengths {[len(r) for r in rows]}")
    return rows


def _mapping(at: _At, v, form: str) -> Mapping:
    if not isinstance(v, Mapping):
        raise at.expected(form, v)
    for k in v:
        if not isinstance(k, str):
            raise (at / str(k)).error(f"keys must be strings, got {k!r}")
    return v


def _check_keys(at: _At, m: Mapping, allowed: Sequence[str], *, what: str = "field") -> None:
    for k in m:
        if k not in allowed:
            hint = _suggest(k, allowed)
            raise (at / k).error(f"unknown {what}; {hint}allowed: {', '.join(allowed)}")


def _plain(v):
    """Immutable data -> JSON/YAML-ready data (lists, dicts, floats)."""
    if isinstance(v, Mapping):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return _plain(v.tolist())
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return v


def _param_value(at: _At, v):
    if _is_number(v) or isinstance(v, (str, bool)):
        return v.item() if isinstance(v, (np.floating, np.integer)) else v
    if isinstance(v, (list, tuple, np.ndarray)):
        return _vector(at, v)
    raise at.expected("a number, string, boolean or list of numbers", v)


def _params(at: _At, v) -> Mapping[str, Any]:
    if v is None:
        return FrozenMap()
    m = _mapping(at, v, "a mapping of parameter names to values, e.g. {L: 3.0, g: 9.81}")
    return FrozenMap({k: _param_value(at / k, x) for k, x in m.items()})


def _params_key(params: Mapping) -> tuple:
    return tuple(sorted((k, _key(v)) for k, v in params.items()))


def _key(v):
    """Hashable form of scenario data (for cache keys)."""
    if isinstance(v, Mapping):
        return tuple(sorted((k, _key(x)) for k, x in v.items()))
    if isinstance(v, (list, tuple)):
        return tuple(_key(x) for x in v)
    return v
