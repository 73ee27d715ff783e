"""Robust certified bounds: the bound (7) with disturbances, model mismatch and measurement noise.

* :mod:`hierflat.robust.iss` — input-to-state simulation functions: ``V̇ ≤ −λV + γ_v‖v‖ + γ_d‖d‖`` for
  ξ̇ = Aξ + Bu + E d, with certified gains and the bound as a function of ‖v‖∞, ‖d‖∞ and time.
* :mod:`hierflat.robust.mismatch` — a plant that differs from the design model: the mismatch in the design's
  coordinates, bounded soundly over a region by interval arithmetic (:mod:`hierflat.robust.enclosure`),
  and the bound of each run with a check of whether the run stayed in the region; measurement noise
  ``|n| ≤ ε`` through the same route (``mismatch_bound(..., noise=ε)``, :func:`largest_noise`).
"""

from .enclosure import SupBound, sup_norm
from .iss import ISSGains, gain_of, iss_gains
from .mismatch import (
    MismatchBound,
    NoiseTerms,
    Region,
    RobustBound,
    RobustCheck,
    UncertifiedNoise,
    largest_noise,
    mismatch_bound,
)

__all__ = [
    "ISSGains",
    "iss_gains",
    "gain_of",
    "SupBound",
    "sup_norm",
    "Region",
    "MismatchBound",
    "RobustBound",
    "RobustCheck",
    "mismatch_bound",
    "NoiseTerms",
    "largest_noise",
    "UncertifiedNoise",
]
