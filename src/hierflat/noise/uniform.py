"""Uniform noise, sampled and held (``kind: uniform``)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from .base import NoiseParameter, SampledNoise, _check_amplitude, _check_sampling, _magnitude
from .registry import register_noise

__all__ = ["UniformNoise"]


@register_noise
@dataclass(frozen=True)
class UniformNoise(SampledNoise):
    """Uniform noise in ``[−magnitude, magnitude]``, sampled at ``rate`` Hz and held (zero-order hold)."""

    kind: ClassVar[str] = "uniform"
    parameters: ClassVar[tuple[NoiseParameter, ...]] = (
        NoiseParameter("magnitude", "size"),
        NoiseParameter("rate", "positive", 100.0),
        NoiseParameter("seed", "count", 0),
    )
    magnitude_parameter: ClassVar[str] = "magnitude"

    magnitude: float | Sequence[float]
    rate: float = 100.0
    seed: int = 0

    def __post_init__(self):
        _check_amplitude(self.magnitude, "UniformNoise.magnitude", nonneg=True)
        _check_sampling("UniformNoise", self.rate, self.seed)

    def bound(self, n: int) -> np.ndarray:
        return np.asarray(_magnitude(self.magnitude, n, "UniformNoise.magnitude"), dtype=float)

    def describe(self) -> str:
        return f"uniform noise of magnitude {self.magnitude} sampled and held at {self.rate:g} Hz (seed {self.seed})"

    def samples(self, times, nm):
        a = _magnitude(self.magnitude, nm, "UniformNoise.magnitude")
        rng = np.random.default_rng(self.seed)
        return rng.uniform(-1.0, 1.0, size=(times.size, nm)) * a
