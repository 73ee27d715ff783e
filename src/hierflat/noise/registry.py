"""The noise-model registry: the kinds a scenario file's ``noise: {kind: ...}`` and a sweep's ``noise_kind`` may name.

The shipped models (:data:`SHIPPED_NOISE_KINDS`) register themselves when :mod:`hierflat.noise` is imported;
a user's model class registers with :func:`register_noise`.  The registration table of a process only grows
(a kind cannot be re-bound to another class without ``replace=True``, and shipped kinds never), so a kind
that resolves once keeps resolving to the same class.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any, TypeVar

from .base import NoiseModel, NoiseParameter

__all__ = ["SHIPPED_NOISE_KINDS", "register_noise", "noise_class", "noise_kinds", "noise_from_data"]

#: The kinds of the models shipped with hierflat (reserved: they cannot be re-bound).
SHIPPED_NOISE_KINDS = ("constant", "uniform", "gaussian")

_KIND_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*(?:[.-][A-Za-z0-9_]+)*$")

# kind -> class (noise_kinds() lists the shipped kinds first, then the others in the order of registration)
_REGISTERED: dict[str, type[NoiseModel]] = {}

_C = TypeVar("_C", bound=type)


def register_noise(cls: _C | None = None, *, replace: bool = False):
    """Register a noise model class under its ``kind``, for scenario files and sweeps.

    Use it as a class decorator, or call it with the class::

        @register_noise
        @dataclass(frozen=True)
        class SineBias(SampledNoise):
            kind: ClassVar[str] = "sine_bias"
            ...

    Register the model in the process that loads the scenarios, in an importable module: worker
    processes of a sweep import the module of every registered kind the sweep uses.

    Parameters
    ----------
    cls : type
        A subclass of :class:`~hierflat.noise.NoiseModel` with ``kind``, ``parameters`` and
        ``magnitude_parameter``;
        omitted, a decorator is returned.
    replace : bool
        Re-bind a kind already registered to another class (default: refuse).  Shipped kinds are reserved.

    Returns
    -------
    type
        The class (unchanged), or a decorator when ``cls`` is omitted.

    Raises
    ------
    TypeError
        ``cls`` is not a NoiseModel subclass, or its ``parameters`` are not NoiseParameter.
    ValueError
        A malformed, reserved or taken kind, a ``magnitude_parameter`` that is not one of
        its parameters, or a parameter named like an attribute of the class (``kind``, ``parameters``, ...).
    """

    def decorate(c: _C) -> _C:
        _check_class(c)
        kind = c.kind
        old = _REGISTERED.get(kind)
        if old is c:
            return c
        if old is not None and (kind in SHIPPED_NOISE_KINDS or not replace):
            why = "is the kind of a shipped model" if kind in SHIPPED_NOISE_KINDS else "is already registered"
            fix = "" if kind in SHIPPED_NOISE_KINDS else " or pass replace=True"
            raise ValueError(f"noise kind {kind!r} {why} (to {_describe(old)}); give {c.__name__} another kind{fix}")
        _REGISTERED[kind] = c
        return c

    return decorate if cls is None else decorate(cls)


def _is_shipped(c: type) -> bool:
    """Whether ``c`` is the class of a shipped kind (not a subclass or a model of a user's)."""
    kind = getattr(c, "kind", None)
    return kind in SHIPPED_NOISE_KINDS and _REGISTERED.get(kind) is c


def _describe(c: type) -> str:
    return f"{c.__module__}.{c.__qualname__}"


def _check_class(c) -> None:
    if not (isinstance(c, type) and issubclass(c, NoiseModel)):
        raise TypeError(f"register_noise needs a subclass of hierflat.noise.NoiseModel, got {c!r}")
    kind = getattr(c, "kind", None)
    if not isinstance(kind, str) or not _KIND_RE.match(kind) or kind == "none":
        raise ValueError(
            f"{c.__name__}.kind must be a name of letters, digits and '_', parts joined by '.' or '-' (e.g. "
            f"'sine_bias'), other than 'none'; got {kind!r}"
        )
    params = getattr(c, "parameters", None)
    if not isinstance(params, tuple) or not all(isinstance(p, NoiseParameter) for p in params):
        raise TypeError(f"{c.__name__}.parameters must be a tuple of NoiseParameter, got {params!r}")
    names = [p.name for p in params]
    if len(set(names)) != len(names):
        raise ValueError(f"{c.__name__}.parameters names a parameter twice: {names}")
    clash = [n for n in names if n in ("kind", "parameters", "magnitude_parameter")]
    if clash:
        raise ValueError(f"{c.__name__}.parameters: {clash[0]!r} is an attribute of every noise model; rename it")
    if getattr(c, "magnitude_parameter", None) not in names:
        raise ValueError(
            f"{c.__name__}.magnitude_parameter must name the parameter that sets its size (one of {names}), got "
            f"{getattr(c, 'magnitude_parameter', None)!r}"
        )


def noise_kinds() -> tuple[str, ...]:
    """The registered kinds: the shipped ones, then those registered with :func:`register_noise`.

    Examples
    --------
    >>> noise_kinds()[:3]
    ('constant', 'uniform', 'gaussian')
    """
    shipped = [k for k in SHIPPED_NOISE_KINDS if k in _REGISTERED]
    return (*shipped, *(k for k in _REGISTERED if k not in SHIPPED_NOISE_KINDS))


def noise_class(kind: str) -> type[NoiseModel]:
    """The model class registered under ``kind``.

    Raises
    ------
    ValueError
        No model has this kind; the message lists the known kinds and says how to register one.

    Examples
    --------
    >>> noise_class("uniform").__name__
    'UniformNoise'
    """
    cls = _REGISTERED.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise ValueError(
            f"unknown noise kind {kind!r}; known kinds: {', '.join(noise_kinds())} (a model of your own: a "
            f"NoiseModel subclass registered with hierflat.noise.register_noise)"
        )
    return cls


def noise_from_data(data: Mapping[str, Any] | None) -> NoiseModel | None:
    """The model of a data form ``{kind: ..., <parameters>}`` (None for None).

    Raises
    ------
    ValueError
        An unknown kind (the message lists the known ones), an unknown or missing field, or a bad value.

    Examples
    --------
    >>> noise_from_data({"kind": "uniform", "magnitude": 0.1, "rate": 20})
    UniformNoise(magnitude=0.1, rate=20.0, seed=0)
    """
    if data is None:
        return None
    if not isinstance(data, Mapping) or "kind" not in data:
        raise ValueError(f"a noise specification is a mapping with a kind (one of {', '.join(noise_kinds())}), "
                         f"got {data!r}")  # fmt: skip
    return noise_class(data["kind"]).from_data(data)
