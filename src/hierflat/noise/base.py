"""The base of every noise model (:class:`NoiseModel`), the sample-and-hold base (:class:`SampledNoise`),
the fields of a model's data form (:class:`NoiseParameter`) and the checks the shipped models share."""

from __future__ import annotations

import math
import numbers
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..status import check_memory

__all__ = ["NoiseModel", "NoiseParameter", "SampledNoise", "PARAMETER_FORMS"]

#: What each form of a :class:`NoiseParameter` accepts (the scenario layer checks a file's values with it).
PARAMETER_FORMS: Mapping[str, str] = {
    "size": "a number >= 0, or one number >= 0 per measured state",
    "offset": "a number, or one number per measured state (either sign)",
    "positive": "a positive number",
    "number": "a number",
    "count": "an integer >= 0",
}


@dataclass(frozen=True)
class NoiseParameter:
    """One field of a noise model's data form: a key of its ``noise:`` mapping in a scenario file.

    Parameters
    ----------
    name : str
        The key, and the keyword of the model's constructor.
    form : str
        What it accepts, one of :data:`PARAMETER_FORMS`: ``"size"`` (a number
        >= 0 or one per measured state), ``"offset"`` (the same, either sign),
        ``"positive"``, ``"number"`` or ``"count"`` (an integer >= 0).
    default : optional
        The value when the key is missing or null; None: the key is required.
    """

    name: str
    form: str = "number"
    default: Any = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.isidentifier() or self.name == "kind":
            raise ValueError(f"a noise parameter's name must be an identifier other than 'kind', got {self.name!r}")
        if self.form not in PARAMETER_FORMS:
            raise ValueError(
                f"noise parameter {self.name!r}: form must be one of {', '.join(PARAMETER_FORMS)}, got {self.form!r}"
            )

    @property
    def required(self) -> bool:
        """Whether the key must be given (it has no default)."""
        return self.default is None


def _plain(v):
    """A value of the data form: lists for sequences and arrays, Python numbers for numpy scalars."""
    if isinstance(v, np.ndarray):
        return _plain(v.tolist())
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return v


def _coerce(form: str, v):
    """A data value in the type the constructor takes (numbers as float or int; anything else passed on)."""
    if form in ("size", "offset"):
        return _plain(v)
    if isinstance(v, bool) or not isinstance(v, numbers.Real):
        return v  # the constructor says what is wrong
    if form == "count":
        return int(v) if isinstance(v, numbers.Integral) else v
    return float(v)


class NoiseModel(ABC):
    """A measurement-noise model: what the controller reads is the state plus a piecewise-constant offset.

    A model is one class: set :attr:`kind` (its name in scenario files) and :attr:`parameters` (the keys of
    its data form, which are the keywords of its constructor; a frozen dataclass gives both the constructor
    and equality), implement :meth:`schedule` (or derive from :class:`SampledNoise` and implement
    :meth:`SampledNoise.samples`), and register it with :func:`hierflat.noise.register_noise`.  Scenario
    files then accept ``noise: {kind: <kind>, ...}`` and sweeps ``noise_kind: [<kind>]``.

    Attributes
    ----------
    kind : str
        The model's name in the ``kind`` key of its data form.
    parameters : tuple of NoiseParameter
        The other keys of its data form, in order.
    magnitude_parameter : str
        The parameter that sets its size (what a sweep's ``noise_magnitude`` sets).
    """

    kind: ClassVar[str]
    parameters: ClassVar[tuple[NoiseParameter, ...]]
    magnitude_parameter: ClassVar[str]

    @abstractmethod
    def schedule(
        self, n: int, t0: float, tf: float, mask: np.ndarray | None = None, *, memory_limit: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Sample instants and offsets on ``[t0, tf]`` (see :func:`hierflat.noise.noise_schedule`).

        Returns ``breaks`` (``t0 = breaks[0] <= ... <= breaks[k] = tf``) and ``offsets`` (``(k, n)``: the offset
        added to the measured states, those of ``mask``, on ``[breaks[i], breaks[i+1])``; zero elsewhere).
        """

    def segments(self, t0: float, tf: float) -> int:
        """Number of offset segments on ``[t0, tf]`` (one: constant in time)."""
        return 1

    def schedule_bytes(self, n: int, t0: float, tf: float) -> float:
        """Bytes the schedule on ``[t0, tf]`` takes (sample instants and offsets), before it is made."""
        count = self.segments(t0, tf)
        return 8.0 * (count + 1) + 8.0 * count * n

    def bound(self, n: int) -> np.ndarray | None:
        """``sup |offset_i|`` for each of ``n`` measured states, or None when the model has no bound (Gaussian):
        what a robust bound (:func:`hierflat.robust.mismatch_bound`, ``noise=``) takes."""
        return None

    def describe(self) -> str:
        """One line for reports (``Result.noise``)."""
        fields = ", ".join(f"{k}={v}" for k, v in self.to_data().items() if k != "kind")
        return f"{self.kind} noise ({fields})"

    @classmethod
    def from_data(cls, data: Mapping[str, Any]) -> NoiseModel:
        """The model of a data form ``{kind: ..., <parameters>}``; a missing or null key takes its default.

        Raises
        ------
        ValueError
            Another kind, an unknown key, or a missing required key (the message names it); the
            constructor's own ``ValueError``/``TypeError`` for a bad value.
        """
        kind = data.get("kind", cls.kind)
        if kind != cls.kind:
            raise ValueError(f"{cls.__name__}.from_data: kind {kind!r} is not {cls.kind!r}")
        names = [p.name for p in cls.parameters]
        unknown = [k for k in data if k != "kind" and k not in names]
        if unknown:
            raise ValueError(
                f"noise kind {cls.kind!r}: unknown field {unknown[0]!r}; allowed: {', '.join(['kind', *names])}"
            )
        kwargs = {}
        for p in cls.parameters:
            v = data.get(p.name)
            if v is None:
                if p.required:
                    raise ValueError(
                        f"noise kind {cls.kind!r}: missing required field {p.name!r} ({PARAMETER_FORMS[p.form]})"
                    )
                v = p.default
            kwargs[p.name] = _coerce(p.form, v)
        return cls(**kwargs)

    def to_data(self) -> dict[str, Any]:
        """The data form ``{kind: ..., <parameters>}`` (plain lists and numbers): ``from_data`` gives it back."""
        return {"kind": self.kind, **{p.name: _plain(getattr(self, p.name)) for p in self.parameters}}


class SampledNoise(NoiseModel):
    """A noise model sampled at ``rate`` Hz and held between samples (zero-order hold).

    Subclasses have a ``rate`` attribute (samples per second) and implement :meth:`samples`; the
    schedule (its sample instants, the memory check, the measured states) is made here.
    """

    rate: float

    @abstractmethod
    def samples(self, times: np.ndarray, nm: int) -> np.ndarray:
        """The ``(k, nm)`` offsets of the ``nm`` measured states held from each sample instant ``times[i]``."""

    def segments(self, t0: float, tf: float) -> int:
        """Number of samples on ``[t0, tf]``."""
        return math.ceil((tf - t0) * float(self.rate) - 1e-9)

    def schedule(self, n, t0, tf, mask=None, *, memory_limit=None):
        mask = np.ones(n, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        nm = int(mask.sum())
        if not (np.isfinite(self.rate) and self.rate > 0):
            raise ValueError(f"noise rate must be a positive number of samples per second, got {self.rate!r}")
        count = self.segments(t0, tf)
        check_memory(
            self.schedule_bytes(n, t0, tf) + 8.0 * count * nm,  # + the samples of the measured states
            f"{type(self).__name__} sampled at {self.rate:g} Hz over [{t0:g}, {tf:g}] ({count} samples of {n} states)",
            "lower the rate or shorten t_span",
            memory_limit,
        )
        breaks = t0 + np.arange(count + 1) / self.rate
        breaks[-1] = tf
        if count > 1 and breaks[-1] - breaks[-2] <= 0:
            breaks = breaks[:-1]
            breaks[-1] = tf
        k = breaks.size - 1
        off = np.zeros((k, n))
        off[:, mask] = self.samples(breaks[:-1], nm)
        return breaks, off


# ----------------------------------------------------------------------------------- checks of the shipped models
def _check_amplitude(value, what: str, nonneg: bool) -> None:
    """A number or a sequence of numbers, finite (and >= 0 when ``nonneg``); raise a ValueError if not."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"{what} must be a number or a sequence of numbers, got {value!r}") from None
    if arr.ndim > 1 or arr.size == 0:
        raise ValueError(f"{what} must be a number or a flat, non-empty sequence of numbers, got {value!r}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be finite, got {value!r}")
    if nonneg and np.any(arr < 0):
        raise ValueError(
            f"{what} must be >= 0 (it is a size, not a signed offset), got {value!r}; for a signed constant "
            "offset use ConstantBias"
        )


def _check_sampling(cls: str, rate, seed) -> None:
    if isinstance(rate, bool) or not isinstance(rate, numbers.Real) or not (0 < float(rate) < float("inf")):
        raise ValueError(f"{cls}.rate must be a positive, finite number of samples per second, got {rate!r}")
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise ValueError(f"{cls}.seed must be an integer >= 0, got {seed!r}")


def _magnitude(value, n: int, what: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ValueError(f"{what} must be a number or have one entry per measured state ({n}), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be finite")
    return arr
