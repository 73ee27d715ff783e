"""The noise schedule of a run, which the engines call: sample instants and offsets, and their bytes."""

from __future__ import annotations

import numpy as np

from .base import NoiseModel
from .registry import _is_shipped, noise_kinds

__all__ = ["noise_schedule", "schedule_bytes"]


def schedule_bytes(noise, n: int, t0: float, tf: float) -> float:
    """Bytes the schedule of ``noise`` on ``[t0, tf]`` takes (sample instants and offsets)."""
    if isinstance(noise, NoiseModel):
        return float(noise.schedule_bytes(n, t0, tf))
    return 8.0 * 2 + 8.0 * n  # no noise: one segment


def noise_schedule(
    noise, n: int, t0: float, tf: float, mask: np.ndarray | None = None, *, memory_limit: float | None = None
):
    """Sample instants and offsets of a noise model on ``[t0, tf]``.

    Parameters
    ----------
    noise : NoiseModel (ConstantBias, UniformNoise, GaussianNoise, a registered model) or None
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

    Raises
    ------
    TypeError
        ``noise`` is not a noise model.
    ValueError
        The model's schedule needs more memory than ``memory_limit``, or is malformed (a model of your own
        whose instants do not run from ``t0`` to ``tf``, or whose offsets have another shape or are not finite).
    """
    mask = np.ones(n, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    if noise is None:
        return np.array([t0, tf]), np.zeros((1, n))
    if not isinstance(noise, NoiseModel):
        raise TypeError(
            f"noise must be None or a noise model of hierflat.noise (ConstantBias, UniformNoise, GaussianNoise, or "
            f"a registered NoiseModel subclass; kinds: {', '.join(noise_kinds())}), got {type(noise).__name__}"
        )
    breaks, offsets = noise.schedule(n, t0, tf, mask, memory_limit=memory_limit)
    if _is_shipped(type(noise)):
        return breaks, offsets  # a shipped model: its schedule is made as the engines need it
    return _checked(noise, breaks, offsets, n, t0, tf)


def _checked(noise, breaks, offsets, n: int, t0: float, tf: float):
    """The schedule as float arrays, refused when the engines could not run it (a model's own schedule)."""
    breaks = np.asarray(breaks, dtype=float)
    offsets = np.asarray(offsets, dtype=float)
    what = f"the schedule of {type(noise).__name__}"
    flat = breaks.ravel()
    if breaks.ndim != 1 or flat.size < 2 or flat[0] != t0 or flat[-1] != tf or np.any(np.diff(flat) < 0):
        ends = f" from {flat[0]:g} to {flat[-1]:g}" if flat.size else ""
        raise ValueError(
            f"{what}: its sample instants must run from t0 = {t0:g} to tf = {tf:g} in increasing order (a flat "
            f"array), got {flat.size} instants{ends}; fix the model's schedule()"
        )
    if offsets.shape != (breaks.size - 1, n):
        raise ValueError(
            f"{what}: expected offsets of shape {(breaks.size - 1, n)} (one row per segment, one column per "
            f"state), got {offsets.shape}; fix the model's schedule()"
        )
    if not np.all(np.isfinite(offsets)):
        raise ValueError(f"{what}: its offsets are not all finite; fix the model's schedule()")
    return breaks, offsets
