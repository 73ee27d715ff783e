"""The plant with the design's prolongation in front of it (the extended state the hierarchies read)."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from ..errors import ModelError
from ..linearization import prolong as prolong_system
from ..systems import ControlAffineSystem

__all__ = ["PlantLoop", "design_plant"]


def design_plant(plant: ControlAffineSystem, design) -> ControlAffineSystem:
    """The plant as the design drives it: with the design's input transformation applied.

    A linearization found with an input transformation ``w = α(x) + β(x) w̃`` (see
    :class:`~hierflat.linearization.InputTransform`) commands the new inputs w̃; a plant written with the
    model's own inputs w is transformed the same way (memoized on the design).  Any other plant is returned
    as it is (the usual checks then explain a mismatch).
    """
    tr = getattr(design, "input_transform", None)
    if tr is None or not isinstance(plant, ControlAffineSystem):
        return plant
    if tuple(plant.input_names) != tuple(str(w) for w in tr.inputs):
        return plant
    memo = getattr(design, "_engine_memo", None)
    key = ("design_plant", plant.fingerprint)
    if memo is not None and key in memo:
        return memo[key]
    out = tr.apply(plant)
    if memo is not None:
        memo[key] = out
    return out


@dataclass(frozen=True, eq=False)
class PlantLoop:
    """The plant with the design's prolongation in front of it.

    The extended state is ``[plant states, compensator states]``; the plant
    receives, for each prolonged input, the first compensator state of its
    chain, and the command for the others.
    """

    plant: ControlAffineSystem
    extended: ControlAffineSystem
    input_source: np.ndarray  # for each plant input: -1 (command) or the compensator state index
    chain_ends: np.ndarray  # for each command: -1, or the index of the state it drives

    @classmethod
    def build(cls, plant: ControlAffineSystem, design) -> PlantLoop:
        """The plant prolonged as ``design`` (a Linearization) was; memoized on the design (immutable)."""
        if not isinstance(plant, ControlAffineSystem):
            raise TypeError(f"plant must be a ControlAffineSystem, got {type(plant).__name__}")
        plant = design_plant(plant, design)
        memo = getattr(design, "_engine_memo", None)
        key = ("plant_loop", plant.fingerprint)
        if memo is not None and key in memo:
            return memo[key]
        loop = cls._build(plant, design)
        if memo is not None:
            memo[key] = loop
        return loop

    @classmethod
    def plain(cls, plant: ControlAffineSystem) -> PlantLoop:
        """The plant alone (no prolongation), for a controller of the user's own."""
        if not isinstance(plant, ControlAffineSystem):
            raise TypeError(f"plant must be a ControlAffineSystem, got {type(plant).__name__}")
        none = -np.ones(plant.m, dtype=int)
        return cls(plant, plant, none, none.copy())

    @classmethod
    def _build(cls, plant: ControlAffineSystem, design) -> PlantLoop:
        dsys = design.system
        if plant.state_names != dsys.state_names:
            raise ModelError(
                f"the plant's states {list(plant.state_names)} differ from the design model's "
                f"{list(dsys.state_names)}; the controller reads the plant's state in the design's order"
            )
        if plant.input_names != dsys.input_names:
            tr = getattr(design, "input_transform", None)
            if tr is not None:
                raise ModelError(
                    f"the plant's inputs {list(plant.input_names)} are not the design model's "
                    f"{[str(w) for w in tr.inputs]} (the design drives them through the input transformation "
                    f"{tr.describe()}); give the plant the design model's inputs"
                )
            raise ModelError(
                f"the plant's inputs {list(plant.input_names)} differ from the design model's {list(dsys.input_names)}"
            )
        spec = dict(design.prolongation)
        ext = prolong_system(plant, spec)
        n0 = plant.n
        src = -np.ones(plant.m, dtype=int)
        ends = -np.ones(plant.m, dtype=int)
        k = n0
        for j, w in enumerate(plant.input_names):
            kj = spec.get(w, 0)
            if kj:
                src[j] = k
                ends[j] = k + kj - 1
                k += kj
        return cls(plant, ext, src, ends)

    @property
    def n(self) -> int:
        return self.extended.n

    @functools.cached_property
    def _fed(self) -> tuple[tuple[int, int], ...]:
        """(plant input, compensator state feeding it) pairs, as ints (plain indexing: a short run notices)."""
        return tuple((j, int(s)) for j, s in enumerate(self.input_source) if s >= 0)

    def plant_inputs(self, x, w_ext, disturbance=None) -> np.ndarray:
        """Inputs reaching the plant: compensator states or commands, plus disturbance."""
        x = np.asarray(x, dtype=float)
        w = np.array(w_ext, dtype=float, copy=True)
        for j, s in self._fed:
            w[..., j] = x[..., s]
        if disturbance is not None:
            w = w + disturbance
        return w

    def derivative(self, x, w_ext, disturbance=None) -> np.ndarray:
        """ẋ of the extended state."""
        n0 = self.plant.n
        w = self.plant_inputs(x, w_ext, disturbance)
        out = np.empty(self.n)
        out[:n0] = self.plant.dynamics(x[:n0], w)
        if self.n > n0:
            out[n0:] = 0.0
            for j, s in enumerate(self.input_source):
                if s < 0:
                    continue
                e = self.chain_ends[j]
                out[s:e] = x[s + 1 : e + 1]
                out[e] = w_ext[j]
        return out
