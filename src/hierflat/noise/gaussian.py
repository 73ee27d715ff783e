"""Gaussian noise, sampled and held (``kind: gaussian``)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from .base import NoiseParameter, SampledNoise, _check_amplitude, _check_sampling, _magnitude
from .registry import register_noise

__all__ = ["GaussianNoise"]


@register_noise
@dataclass(frozen=True)
class GaussianNoise(SampledNoise):
    """Gaussian noise with standard deviation ``std``, sampled at ``rate`` Hz and held."""

    kind: ClassVar[str] = "gaussian"
    parameters: ClassVar[tuple[NoiseParameter, ...]] = (
        NoiseParameter("std", "size"),
        NoiseParameter("rate", "positive", 100.0),
        NoiseParameter("seed", "count", 0),
    )
    magnitude_parameter: ClassVar[str] = "std"

    std: float | Sequence[float]
    rate: float = 100.0
    seed: int = 0

    def __post_init__(self):
        _check_amplitude(self.std, "GaussianNoise.std", nonneg=True)
        _check_sampling("GaussianNoise", self.rate, self.seed)

    def describe(self) -> str:
        return f"Gaussian noise with std {self.std} sampled and held at {self.rate:g} Hz (seed {self.seed})"

    def samples(self, times, nm):
        s = _magnitude(self.std, nm, "GaussianNoise.std")
        rng = np.random.default_rng(self.seed)
        return rng.normal(size=(times.size, nm)) * s
