"""Measurement noise models, stated explicitly.

The paper's robustness claims ("noise of magnitude up to 0.7 in all states")
do not say what noise means.  hierflat makes the model a value you pass:

* :class:`ConstantBias` — a constant offset per measured state;
* :class:`UniformNoise` — i.i.d. uniform in ``[−a, a]``, sampled at ``rate`` Hz and held;
* :class:`GaussianNoise` — i.i.d. normal with standard deviation σ, sampled and held.

Each model turns into a piecewise-constant offset sequence on the measured
state: a list of sample instants and one offset vector per interval.  The
integrators restart at the sample instants, so nothing is smoothed away.

A model of your own is one class: a subclass of :class:`NoiseModel` (or of
:class:`SampledNoise` for a sample-and-hold model, which only has to give
its samples) with its ``kind``, its ``parameters`` and its schedule,
registered with :func:`register_noise`.  :func:`~hierflat.simulate` and
:func:`~hierflat.engine.simulate_batch` take it as ``noise=``, scenario files
as ``noise: {kind: <kind>, ...}`` and sweeps as ``noise_kind: [<kind>]``::

    @register_noise
    @dataclass(frozen=True)
    class SineBias(SampledNoise):
        kind: ClassVar[str] = "sine_bias"
        parameters: ClassVar[tuple] = (NoiseParameter("magnitude", "size"),
                                       NoiseParameter("frequency", "positive"),
                                       NoiseParameter("rate", "positive", 100.0))
        magnitude_parameter: ClassVar[str] = "magnitude"
        magnitude: float
        frequency: float
        rate: float = 100.0

        def samples(self, times, nm):
            return np.repeat(self.magnitude * np.sin(2 * np.pi * self.frequency * times)[:, None], nm, axis=1)

One module per model (:mod:`~hierflat.noise.constant`, :mod:`~hierflat.noise.uniform`,
:mod:`~hierflat.noise.gaussian`); the base classes are in :mod:`~hierflat.noise.base`, the registry in
:mod:`~hierflat.noise.registry` and the schedule the engines call in :mod:`~hierflat.noise.schedule`.
"""

from __future__ import annotations

from .base import PARAMETER_FORMS, NoiseModel, NoiseParameter, SampledNoise
from .constant import ConstantBias
from .gaussian import GaussianNoise
from .registry import SHIPPED_NOISE_KINDS, noise_class, noise_from_data, noise_kinds, register_noise
from .schedule import noise_schedule, schedule_bytes
from .uniform import UniformNoise

__all__ = [
    "ConstantBias",
    "UniformNoise",
    "GaussianNoise",
    "NoiseModel",
    "SampledNoise",
    "NoiseParameter",
    "PARAMETER_FORMS",
    "SHIPPED_NOISE_KINDS",
    "register_noise",
    "noise_class",
    "noise_kinds",
    "noise_from_data",
    "noise_schedule",
    "schedule_bytes",
]
