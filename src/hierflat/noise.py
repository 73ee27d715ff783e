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

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["ConstantBias", "UniformNoise", "GaussianNoise", "NoiseModel", "noise_schedule"]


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

    def describe(self) -> str:
        return f"constant bias {np.round(np.asarray(self.value, dtype=float), 6).tolist()} on every measured state"


@dataclass(frozen=True)
class UniformNoise:
    """Uniform noise in ``[−magnitude, magnitude]``, sampled at ``rate`` Hz and held (zero-order hold)."""

    magnitude: float | Sequence[float]
    rate: float = 100.0
    seed: int = 0

    def describe(self) -> str:
        return f"uniform noise of magnitude {self.magnitude} sampled and held at {self.rate:g} Hz (seed {self.seed})"


@dataclass(frozen=True)
class GaussianNoise:
    """Gaussian noise with standard deviation ``std``, sampled at ``rate`` Hz and held."""

    std: float | Sequence[float]
    rate: float = 100.0
    seed: int = 0

    def describe(self) -> str:
        return f"Gaussian noise with std {self.std} sampled and held at {self.rate:g} Hz (seed {self.seed})"


NoiseModel = ConstantBias | UniformNoise | GaussianNoise


def noise_schedule(noise, n: int, t0: float, tf: float, mask: np.ndarray | None = None):
    """Sample instants and offsets of a noise model on ``[t0, tf]``.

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
        count = int(np.ceil((tf - t0) * noise.rate - 1e-9))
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
