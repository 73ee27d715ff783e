"""Robust certified bounds: the bound (7) with disturbances, model mismatch and measurement noise.

* :mod:`hierflat.robust.iss` — input-to-state simulation functions: ``V̇ ≤ −λV + γ_v‖v‖ + γ_d‖d‖`` for
  ξ̇ = Aξ + Bu + E d, with certified gains and the bound as a function of ‖v‖∞, ‖d‖∞ and time.
"""

from .iss import ISSGains, gain_of, iss_gains

__all__ = ["ISSGains", "iss_gains", "gain_of"]
