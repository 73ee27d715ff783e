"""A constant measurement bias (``kind: constant``)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from .base import NoiseModel, NoiseParameter, _check_amplitude, _magnitude
from .registry import register_noise

__all__ = ["ConstantBias"]


@register_noise
@dataclass(frozen=True)
class ConstantBias(NoiseModel):
    """A constant measurement bias: the controller reads ``x + value``.

    Parameters
    ----------
    value : float or sequence of float
        One number for every measured state, or one per state.
    """

    kind: ClassVar[str] = "constant"
    parameters: ClassVar[tuple[NoiseParameter, ...]] = (NoiseParameter("value", "offset"),)
    magnitude_parameter: ClassVar[str] = "value"

    value: float | Sequence[float]

    def __post_init__(self):
        _check_amplitude(self.value, "ConstantBias.value", nonneg=False)

    def bound(self, n: int) -> np.ndarray:
        return np.abs(_magnitude(self.value, n, "ConstantBias.value"))

    def describe(self) -> str:
        return f"constant bias {np.round(np.asarray(self.value, dtype=float), 6).tolist()} on every measured state"

    def schedule(self, n, t0, tf, mask=None, *, memory_limit=None):
        mask = np.ones(n, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        off = np.zeros((1, n))
        off[0, mask] = _magnitude(self.value, int(mask.sum()), "ConstantBias.value")
        return np.array([t0, tf]), off
