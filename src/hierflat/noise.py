"""Measurement noise models, stated explicitly.

The paper's robustness claims ("noise of magnitude up to 0.7 in all states")
do not say what noise means.  hierflat makes the model a value you pass:

* :class:`ConstantBias` — a constant offset per measured state;
* :class:`UniformNoise` — i.i.d. uniform in ``[−a, a]``, sampled at ``rate`` Hz and held;
* :class:`GaussianNoise` — i.i.d. normal with standard deviation σ, sampled and held.

Each model turns into a piecewise-constant offset sequence on the measured
state: a list of sample instants and one offset vector per interval.  The
integrators restart at the sample instants, so nothing is smoothed away.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .status import check_memory

__all__ = ["ConstantBias", "UniformNoise", "GaussianNoise", "NoiseModel", "noise_schedule", "schedule_bytes"]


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


@dataclass(frozen=True)
class ConstantBias:
    """A constant measurement bias: the controller reads ``x + value``.

    Parameters
    ----------
    value : float or sequence of float
        One number for every measured state, or one per state.
    """

    value: float | Sequence[float]

    def __post_init__(self):
        _check_amplitude(self.value, "ConstantBias.value", nonneg=False)

    def describe(self) -> str:
        return f"constant bias {np.round(np.asarray(self.value, dtype=float), 6).tolist()} on every measured state"


@dataclass(frozen=True)
class UniformNoise:
    """Uniform noise in ``[−magnitude, magnitude]``, sampled at ``rate`` Hz and held (zero-order hold)."""

    magnitude: float | Sequence[float]
    rate: float = 100.0
    seed: int = 0

    def __post_init__(self):
        _check_amplitude(self.magnitude, "UniformNoise.magnitude", nonneg=True)
        _check_sampling("UniformNoise", self.rate, self.seed)

    def describe(self) -> str:
        return f"uniform noise of magnitude {self.magnitude} sampled and held at {self.rate:g} Hz (seed {self.seed})"


@dataclass(frozen=True)
class GaussianNoise:
    """Gaussian noise with standard deviation ``std``, sampled at ``rate`` Hz and held."""

    std: float | Sequence[float]
    rate: float = 100.0
    seed: int = 0

    def __post_init__(self):
        _check_amplitude(self.std, "GaussianNoise.std", nonneg=True)
        _check_sampling("GaussianNoise", self.rate, self.seed)

    def describe(self) -> str:
        return f"Gaussian noise with std {self.std} sampled and held at {self.rate:g} Hz (seed {self.seed})"


NoiseModel = ConstantBias | UniformNoise | GaussianNoise


def _sample_count(noise, t0: float, tf: float) -> int:
    """Number of noise segments on ``[t0, tf]``: one per sample of sampled noise, else one."""
    if isinstance(noise, (UniformNoise, GaussianNoise)):
        return math.ceil((tf - t0) * float(noise.rate) - 1e-9)
    return 1


def schedule_bytes(noise, n: int, t0: float, tf: float) -> float:
    """Bytes the schedule of ``noise`` on ``[t0, tf]`` takes (sample instants and offsets)."""
    count = _sample_count(noise, t0, tf)
    return 8.0 * (count + 1) + 8.0 * count * n


def noise_schedule(
    noise, n: int, t0: float, tf: float, mask: np.ndarray | None = None, *, memory_limit: float | None = None
):
    """Sample instants and offsets of a noise model on ``[t0, tf]``.

    Parameters
    ----------
    noise : ConstantBias, UniformNoise, GaussianNoise or None
    n : int
        Number of states the offsets act on.
    t0, tf : float
    mask : (n,) bool array, optional
        The measured states (default all).
    memory_limit : float, optional
        Bytes the schedule may take (default :data:`hierflat.status.MEMORY_LIMIT`,
        2 GiB); a sample rate that needs more is refused with the number.

    Returns
    -------
    breaks : (k+1,) ndarray
        ``t0 = breaks[0] < ... < breaks[k] = tf``.
    offsets : (k, n) ndarray
        The offset added to the measured state on ``[breaks[i], breaks[i+1])``.
    """
    mask = np.ones(n, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    nm = int(mask.sum())
    if noise is None:
        return np.array([t0, tf]), np.zeros((1, n))
    if isinstance(noise, ConstantBias):
        off = np.zeros((1, n))
        off[0, mask] = _magnitude(noise.value, nm, "ConstantBias.value")
        return np.array([t0, tf]), off
    if isinstance(noise, (UniformNoise, GaussianNoise)):
        if not (np.isfinite(noise.rate) and noise.rate > 0):
            raise ValueError(f"noise rate must be a positive number of samples per second, got {noise.rate!r}")
        count = _sample_count(noise, t0, tf)
        check_memory(
            schedule_bytes(noise, n, t0, tf) + 8.0 * count * nm,  # + the random draws
            f"{type(noise).__name__} sampled at {noise.rate:g} Hz over [{t0:g}, {tf:g}] ({count} samples "
            f"of {n} states)",
            "lower the rate or shorten t_span",
            memory_limit,
        )
        breaks = t0 + np.arange(count + 1) / noise.rate
        breaks[-1] = tf
        if count > 1 and breaks[-1] - breaks[-2] <= 0:
            breaks = breaks[:-1]
            breaks[-1] = tf
        k = breaks.size - 1
        rng = np.random.default_rng(noise.seed)
        off = np.zeros((k, n))
        if isinstance(noise, UniformNoise):
            a = _magnitude(noise.magnitude, nm, "UniformNoise.magnitude")
            off[:, mask] = rng.uniform(-1.0, 1.0, size=(k, nm)) * a
        else:
            s = _magnitude(noise.std, nm, "GaussianNoise.std")
            off[:, mask] = rng.normal(size=(k, nm)) * s
        return breaks, off
    raise TypeError(
        f"noise must be None, ConstantBias, UniformNoise or GaussianNoise (hierflat.noise), got {type(noise).__name__}"
    )
