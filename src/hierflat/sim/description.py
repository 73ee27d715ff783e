"""One description of a hierarchy's control law, from which every backend's code is emitted.

A hierarchy (two-level, Fig. 1, or three-level, Fig. 2) computes, from the
measured extended state x_m, its own state c and the plan's z(t), ż(t):

* ξ = T(x_m) and the input map [det D, D, adj D, L_f^r h] of the design
  linearization (the only nonlinear part, generated from the model's
  symbolic expressions by :mod:`hierflat.codegen`);
* a short sequence of **affine operations** ``dst = Σ_k M_k src_k + b``,
  whose matrices are the design's numbers (K, R, Q, P, G⁺, F, the tracking
  gains, the auxiliary loops, ...), ending with the flat input ``u`` and the
  rate ``dc`` of the controller's state;
* the command ``w = adj D (u − L_f^r h) / det D`` (eq. (9)).

and, at an output time, the figures its guarantee speaks of (``‖y − η‖``, and
for the three-level hierarchy ``‖y_d − η‖`` and ``‖y − y_d‖``).

:class:`LawDescription` holds exactly that, as data: the operations, the
matrices' values for one run, and which matrices are *structural* (selections
whose values are part of the compiled code) rather than *parameters* (whose
values travel at run time, while their zero pattern is compiled, so that the
generated code skips every structural zero and a change of gains, λ or plan
never recompiles).  The compiled engine emits numba code from it
(:mod:`hierflat.engine`); :func:`evaluate` is the plain numpy reading of the
same description, used to check it against the controller's own Python law.

Vectors an operation may read: ``xi`` (n, T of the measured state), ``c``
(the controller's states), ``z`` and ``zd`` (the plan and its derivative),
``y`` (the plant's outputs, at output times only), and the destination of any
earlier operation.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .._frozen import FrozenMap
from .._provenance import import_digest

#: The digest of this file as imported (part of the kernel cache's key: :mod:`hierflat._provenance`).
SOURCE_DIGEST = import_digest(__file__)

__all__ = ["Affine", "LawDescription", "evaluate", "FIGURES"]

#: The figures of merit a description may name, in the order the kernels store them.
FIGURES = ("output_error", "reference_error", "tracking_error")

#: Vectors every description may read (sizes from the structure).
INPUTS = ("xi", "c", "z", "zd", "y")


@dataclass(frozen=True)
class Affine:
    """``dst = Σ_k matrices[M_k] @ src_k (+ matrices[const])``: one step of a control law.

    Parameters
    ----------
    dst : str
        Name of the vector it writes.
    size : int
        Its length.
    terms : tuple of (matrix name, source vector name)
    const : str or None
        Name of a constant vector added (a (size,) entry of ``matrices``).
    observe : bool
        Computed at output times only (η, y_d), not in the right-hand side.
    """

    dst: str
    size: int
    terms: tuple[tuple[str, str], ...]
    const: str | None = None
    observe: bool = False


def _pattern(mask: np.ndarray) -> tuple:
    return tuple(map(tuple, np.argwhere(mask).tolist()))


@dataclass(frozen=True, eq=False)
class LawDescription:
    """A hierarchy's law as data (see the module documentation).

    Attributes
    ----------
    n_states : int
        Length of the controller's state ``c``.
    ops : tuple of Affine
        In order; they must write ``u`` (the flat input, one entry per command)
        and, when ``n_states > 0``, ``dc``.
    matrices : mapping of str to ndarray
        Values of this run.
    structural : frozenset of str
        Matrices whose values are compiled into the code (selections).
    figures : tuple of (figure, a, b)
        ``‖a − b‖`` at output times, ``figure`` one of :data:`FIGURES`.
    bounded : str
        The figure the bound (7) covers.
    patterns : mapping of str to bool ndarray, optional
        Which entries of a parameter matrix the compiled code reads (the others are
        structural zeros, skipped).  A matrix without a pattern uses its nonzero
        entries.  Give a pattern for design values that may be zero by chance (gains):
        a K that happens to be sparse is then not another structure.
    """

    n_states: int
    ops: tuple[Affine, ...]
    matrices: Mapping[str, np.ndarray]
    structural: frozenset
    figures: tuple[tuple[str, str, str], ...]
    bounded: str
    patterns: Mapping[str, np.ndarray] | None = None

    def __post_init__(self):
        mats = {}
        for k, v in self.matrices.items():
            a = np.array(v, dtype=float)
            if a.ndim == 1:
                a = a[:, None]
            a.setflags(write=False)
            mats[k] = a
        object.__setattr__(self, "matrices", FrozenMap(mats))
        masks = {}
        for k, a in mats.items():
            given = (self.patterns or {}).get(k)
            mask = (a != 0.0) if given is None else np.array(given, dtype=bool).reshape(a.shape)
            if given is not None and np.any(a[~mask] != 0.0):
                raise ValueError(f"matrix {k}: nonzero entries outside its pattern")
            mask.setflags(write=False)
            masks[k] = mask
        object.__setattr__(self, "patterns", FrozenMap(masks))
        object.__setattr__(self, "structural", frozenset(self.structural))
        names = set(INPUTS)
        for op in self.ops:
            for m, src in op.terms:
                if m not in mats or src not in names:
                    raise ValueError(f"operation {op.dst}: unknown matrix {m!r} or source {src!r}")
            if op.const is not None and op.const not in mats:
                raise ValueError(f"operation {op.dst}: unknown constant {op.const!r}")
            names.add(op.dst)
        for fig, a, b in self.figures:
            if fig not in FIGURES or a not in names or b not in names:
                raise ValueError(f"figure {fig}: unknown figure or vectors {a!r}, {b!r}")
        if self.bounded not in {f for f, _, _ in self.figures}:
            raise ValueError(f"the bounded figure {self.bounded!r} is not among the figures")

    @cached_property
    def _structure(self) -> tuple:
        pats = tuple(
            (k, a.shape, tuple(a.ravel().tolist()) if k in self.structural else _pattern(self.patterns[k]))
            for k, a in sorted(self.matrices.items())
        )
        return (self.n_states, self.ops, pats, self.figures, self.bounded)

    def structure(self) -> tuple:
        """What the compiled code depends on: the operations, zero patterns and structural values."""
        return self._structure

    def parameter_entries(self) -> tuple[tuple[str, int, int], ...]:
        """(matrix, row, column) of every run-time number, in the order of :meth:`parameters`."""
        out = []
        for k in sorted(self.matrices):
            if k in self.structural:
                continue
            out.extend((k, int(i), int(j)) for i, j in np.argwhere(self.patterns[k]))
        return tuple(out)

    @cached_property
    def _parameters(self) -> np.ndarray:
        vals = [a[self.patterns[k]] for k, a in sorted(self.matrices.items()) if k not in self.structural]
        out = np.concatenate(vals) if vals else np.zeros(0)
        out.setflags(write=False)
        return out

    def parameters(self) -> np.ndarray:
        """The run-time numbers: the nonzero entries of the parameter matrices, in a fixed order (read-only)."""
        return self._parameters


def evaluate(desc: LawDescription, inputs: Mapping[str, np.ndarray], *, observe: bool = False) -> dict:
    """The plain numpy reading of a description: every vector it computes from ``inputs``.

    Parameters
    ----------
    desc : LawDescription
    inputs : mapping
        ``xi``, ``c``, ``z``, ``zd`` (and ``y`` with ``observe=True``).
    observe : bool
        Also compute the output-time vectors (η, y_d).

    Returns
    -------
    dict
        The inputs and every destination, by name.
    """
    env = {k: np.asarray(v, dtype=float).ravel() for k, v in inputs.items()}
    for op in desc.ops:
        if op.observe and not observe:
            continue
        acc = np.zeros(op.size)
        for m, src in op.terms:
            acc = acc + desc.matrices[m] @ env[src]
        if op.const is not None:
            acc = acc + desc.matrices[op.const][:, 0]
        env[op.dst] = acc
    return env
