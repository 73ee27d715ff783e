"""The paper's hierarchical controllers: two-level (Fig. 1) and three-level (Fig. 2).

Each controller is a composition of visible parts, in the spirit of a block
diagram:

* the **abstract system** Σ2 (``ż = Fz + Gv``; the plan provides z(t) and v(t)),
* the **interface** of Theorem 2, eq. (4): ``u_v = Rv + Qz + K(ξ − Pz)``,
* for the three-level architecture, the **flat reference system** Σ1^d
  (``ξ̇_d = Aξ_d + Bu_v``) and the **tracking loop** u^F of eq. (12),
* **auxiliary tracking loops** for flat outputs that are not in the abstraction
  (the quadrotor's yaw φ, regulated by the paper's PD loop),
* the **input map** w = a(x) + b(x)u of the (design) linearization.

The parts can be used on their own; :func:`hierflat.simulate` runs a
controller against a plant.
"""

from __future__ import annotations

import abc
import copy
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from ._frozen import FrozenMap, ReadOnlyArrays
from .linearization import Linearization
from .systems import LinearSystem

__all__ = [
    "hurwitz_gains",
    "gains_from_poles",
    "gain_poles",
    "check_gain_order",
    "TrackingLoop",
    "Interface",
    "ChainLayout",
    "Hierarchy",
    "TwoLevelController",
    "ThreeLevelController",
    "DEFAULT_AUXILIARY_GAINS",
]


def _ro(a) -> np.ndarray:
    arr = np.array(a, dtype=float)
    arr.setflags(write=False)
    return arr


def hurwitz_gains(gains: Sequence[float], *, what: str = "gains") -> np.ndarray:
    """Check tracking gains, listed constant term first, for the Hurwitz property.

    ``[c0, c1, ..., c_{r-1}]`` stands for ``s^r + c_{r-1} s^{r-1} + ... + c0``
    (the paper's ``[k_i4 k_i3 k_i2 k_i1] = [40 70 50 12]`` is
    ``s⁴ + 12s³ + 50s² + 70s + 40``).

    Returns
    -------
    ndarray
        The gains as a read-only float array.

    Raises
    ------
    ValueError
        If the polynomial has a root with non-negative real part.

    Examples
    --------
    >>> hurwitz_gains([40, 70, 50, 12]).tolist()
    [40.0, 70.0, 50.0, 12.0]
    """
    c = np.asarray(gains, dtype=float).ravel()
    if c.size == 0 or not np.all(np.isfinite(c)):
        raise ValueError(f"{what} must be a non-empty list of finite numbers, got {gains!r}")
    roots = np.roots(np.concatenate([[1.0], c[::-1]]))
    if np.any(roots.real >= 0):
        r = c.size
        poly = " + ".join([f"s^{r}"] + [f"{c[k]:g} s^{k}" if k else f"{c[k]:g}" for k in range(r - 1, -1, -1)])
        example = [float(v) for v in np.poly(-2.0 * np.ones(r))[1:][::-1]]
        raise ValueError(
            f"{what} {c.tolist()} (constant term first) give {poly}, whose roots "
            f"{np.round(roots, 4).tolist()} are not all in the open left half-plane, so the loop is not "
            f"stable. Choose gains with a Hurwitz polynomial, e.g. all poles at -2: {example}."
        )
    return _ro(c)


def gain_poles(gains: Sequence[float]) -> np.ndarray:
    """The closed-loop poles that gains, listed constant term first, give.

    ``[c0, ..., c_{r-1}]`` stands for ``s^r + c_{r-1} s^{r-1} + ... + c0``
    (see :func:`hurwitz_gains`); the poles are its roots, sorted by real part.

    Examples
    --------
    >>> gain_poles([6, 11, 6]).real.round(9).tolist()
    [-3.0, -2.0, -1.0]
    """
    c = np.asarray(gains, dtype=float).ravel()
    roots = np.roots(np.concatenate([[1.0], c[::-1]])).astype(complex)
    return roots[np.lexsort((roots.imag, roots.real))]


def gains_from_poles(poles: Sequence[complex], *, what: str = "poles") -> np.ndarray:
    """Tracking gains, constant term first, that place a chain's closed-loop poles.

    The gains are the coefficients of ``Π (s − p_k)`` below the leading one,
    listed constant term first: the form :func:`hurwitz_gains` and eq. (12) use.

    Parameters
    ----------
    poles : sequence of complex
        One pole per state of the chain (its relative degree), every one with
        a negative real part, complex poles in conjugate pairs.
    what : str
        How to name the poles in error messages.

    Returns
    -------
    ndarray
        The gains (real, read-only).

    Raises
    ------
    ValueError
        For an empty list, a non-finite pole, a pole in the closed right
        half-plane, or a complex pole without its conjugate.

    Examples
    --------
    >>> gains_from_poles([-10, -10, -10]).tolist()
    [1000.0, 300.0, 30.0]
    >>> gains_from_poles([-1 + 2j, -1 - 2j]).tolist()
    [5.0, 2.0]
    """
    try:
        p = np.asarray(poles, dtype=complex).ravel()
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a list of numbers (complex allowed), got {poles!r}") from None
    if p.size == 0 or not np.all(np.isfinite(p)):
        raise ValueError(f"{what} must be a non-empty list of finite numbers, got {poles!r}")
    bad = [complex(z) for z in p if not z.real < 0]
    if bad:
        raise ValueError(
            f"{what} {_show_poles(p)} include {_show_poles(bad)}, not in the open left half-plane: the tracking "
            f"loop would not be stable; give poles with negative real parts, e.g. {[-2.0] * p.size}"
        )
    left = list(p[p.imag != 0])
    while left:
        z = left.pop(0)
        scale = max(abs(z), 1.0)
        k = next((i for i, w in enumerate(left) if abs(w - np.conj(z)) <= 1e-9 * scale), None)
        if k is None:
            raise ValueError(
                f"{what} {_show_poles(p)}: the complex pole {complex(z)} has no conjugate {complex(np.conj(z))}; "
                f"complex poles come in conjugate pairs (the gains are real)"
            )
        left.pop(k)
    coeffs = np.poly(p)
    return _ro(np.real(coeffs[1:])[::-1])


def _show_poles(poles) -> str:
    out = []
    for z in np.asarray(poles, dtype=complex).ravel():
        out.append(f"{z.real:.4g}" if abs(z.imag) < 1e-3 * abs(z) else f"{z.real:.4g}{z.imag:+.4g}j")  # 4 digits shown
    return "[" + ", ".join(out) + "]"


def _spread(poles: np.ndarray) -> float:
    mags = np.abs(poles)
    return float(mags.max() / mags.min()) if mags.min() > 0 else math.inf


#: A chain's poles may spread over this factor (fastest / slowest magnitude) before the order of its gains is
#: questioned, and the reversed order must bring them this much closer together to be taken as the intent.
GAIN_ORDER_SPREAD = 10.0


def check_gain_order(gains: Sequence[float], *, what: str = "gains") -> np.ndarray:
    """Refuse gains that look listed in reverse order (highest-order coefficient first).

    hierflat lists gains constant term first (see :func:`hurwitz_gains`).  A
    chain's gains are normally chosen to put its poles within a decade of each
    other; read in the wrong order, the same numbers give one pole near ``−c0``
    and the others slow (the reversed list of poles at −10 puts three of them
    near −0.15), and such a list may still be Hurwitz, so the stability check
    alone lets it pass.  The rule: the gains are refused when their poles
    spread (fastest/slowest magnitude) over more than
    :data:`GAIN_ORDER_SPREAD` while the reversed list is Hurwitz with a spread
    at least :data:`GAIN_ORDER_SPREAD` times smaller.  A deliberately spread
    design can always be given unambiguously as poles
    (``tracking_poles=``).

    Returns
    -------
    ndarray
        The gains (read-only), when they pass.

    Raises
    ------
    ValueError
        Naming the poles of both orders and how to fix the list.

    Examples
    --------
    >>> check_gain_order([1000, 300, 30]).tolist()
    [1000.0, 300.0, 30.0]
    >>> check_gain_order([30, 300, 1000])  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ValueError: gains [30.0, 300.0, 1000.0] (constant term first) give poles [-999.7, ...the list looks reversed...
    """
    c = np.asarray(gains, dtype=float).ravel()
    if c.size < 2 or not np.all(np.isfinite(c)):
        return _ro(c)
    given = gain_poles(c)
    rev = gain_poles(c[::-1])
    if np.all(given.real < 0) and np.all(rev.real < 0):
        s_given, s_rev = _spread(given), _spread(rev)
        if s_given > GAIN_ORDER_SPREAD and s_rev * GAIN_ORDER_SPREAD <= s_given:
            raise ValueError(
                f"{what} {c.tolist()} (constant term first) give poles {_show_poles(given)} (spread {s_given:.2g}x), "
                f"but in reverse order, {c[::-1].tolist()}, they give {_show_poles(rev)} (spread {s_rev:.2g}x): "
                f"the list looks reversed. Gains are listed constant term first ([c0, ..., c_{{r-1}}] for "
                f"s^r + c_{{r-1}} s^{{r-1}} + ... + c0): reverse the list, or give the poles you want with "
                f"tracking_poles=[...]"
            )
    return _ro(c)


#: Gains used for a flat output left out of the abstraction when none are given:
#: the paper's yaw PD ([k_phi2, k_phi1] = [2, 1]) for relative degree 2, and all
#: poles at -1 otherwise.
DEFAULT_AUXILIARY_GAINS = MappingProxyType({2: (2.0, 1.0)})


def _default_gains(r: int) -> tuple[float, ...]:
    if r in DEFAULT_AUXILIARY_GAINS:
        return DEFAULT_AUXILIARY_GAINS[r]
    return tuple(float(v) for v in np.poly(-np.ones(r))[1:][::-1])


@dataclass(frozen=True, eq=False)
class TrackingLoop(ReadOnlyArrays):
    """A chain tracker ``u = y_d^(r) − Σ_k c_k (y^(k) − y_d^(k))`` (the form of eq. 12).

    Used for the paper's yaw PD loop (``w4 = φ̈_d − k_φ1(φ̇ − φ̇_d) − k_φ2(φ − φ_d)``)
    and any flat output outside the abstraction.

    Parameters
    ----------
    gains : sequence of float
        ``[c0, ..., c_{r-1}]``, constant term first; must be Hurwitz.
    reference : float or callable
        A constant set point, or ``reference(t)`` returning ``[y_d, ẏ_d, ..., y_d^(r)]``.

    Examples
    --------
    >>> yaw = TrackingLoop(gains=[2, 1])          # the paper's PD on phi, reference 0
    >>> float(yaw(0.0, [0.1, 0.0]))
    -0.2
    """

    gains: np.ndarray
    reference: float | Callable[[float], np.ndarray] = 0.0

    def __post_init__(self):
        object.__setattr__(self, "gains", hurwitz_gains(self.gains, what="tracking gains"))
        if not callable(self.reference):
            try:
                ref = float(self.reference)
            except (TypeError, ValueError):
                raise ValueError(
                    f"reference must be a number or a callable t -> [y_d, y_d', ...], got {self.reference!r}"
                ) from None
            object.__setattr__(self, "reference", ref)

    @property
    def order(self) -> int:
        """Relative degree r of the chain this loop drives."""
        return self.gains.size

    def reference_derivatives(self, t: float) -> np.ndarray:
        """``[y_d, ẏ_d, ..., y_d^(r)]`` at time ``t``."""
        r = self.order
        if callable(self.reference):
            d = np.asarray(self.reference(t), dtype=float).ravel()
            if d.size != r + 1:
                raise ValueError(f"reference(t) must return {r + 1} values [y_d, ..., y_d^({r})], got {d.size}")
            return d
        out = np.zeros(r + 1)
        out[0] = self.reference
        return out

    def __call__(self, t: float, y_derivs) -> float:
        """The chain's pseudo-input from its measured ``[y, ẏ, ..., y^(r-1)]``."""
        d = self.reference_derivatives(t)
        e = np.asarray(y_derivs, dtype=float) - d[:-1]
        return float(d[-1] - self.gains @ e)


@dataclass(frozen=True, eq=False)
class Interface(ReadOnlyArrays):
    """The interface of Theorem 2, eq. (4): ``u_v(v, z, ξ) = Rv + Qz + K(ξ − Pz)``.

    Examples
    --------
    >>> itf = Interface(R=[[2.0]], Q=[[0.0]], K=[[-1.0, -2.0]], P=[[1.0], [0.0]])
    >>> itf([1.0], [0.5], [0.5, 0.0]).tolist()
    [2.0]
    """

    R: np.ndarray
    Q: np.ndarray
    K: np.ndarray
    P: np.ndarray

    def __post_init__(self):
        for k in ("R", "Q", "K", "P"):
            object.__setattr__(self, k, _ro(np.atleast_2d(getattr(self, k))))
        m, n = self.K.shape
        p = self.P.shape[1]
        if self.P.shape[0] != n or self.Q.shape != (m, p) or self.R.shape[0] != m:
            raise ValueError(
                f"inconsistent interface shapes: K {self.K.shape}, P {self.P.shape}, Q {self.Q.shape}, R {self.R.shape}"
            )

    @classmethod
    def from_simulation_function(cls, sf) -> Interface:
        """The interface of a :class:`~hierflat.simfunction.SimulationFunction`."""
        ab = sf.abstraction
        return cls(R=sf.R, Q=ab.Q, K=sf.K, P=ab.P)

    def __call__(self, v, z, xi) -> np.ndarray:
        v, z, xi = (np.asarray(a, dtype=float) for a in (v, z, xi))
        return v @ self.R.T + z @ self.Q.T + (xi - z @ self.P.T) @ self.K.T


@dataclass(frozen=True)
class ChainLayout(ReadOnlyArrays):
    """Where each flat output's chain sits in ξ and u (eq. 9 ordering)."""

    names: tuple[str, ...]
    degrees: tuple[int, ...]
    abstracted: tuple[int, ...]  # output indices in the abstraction, in order
    auxiliary: tuple[int, ...]  # the others

    @classmethod
    def of(cls, lin: Linearization, outputs: Sequence[str | int] | None, n_abstract_states: int) -> ChainLayout:
        names = tuple(lin.system.output_names)
        degs = tuple(lin.relative_degrees)
        if outputs is None:
            # the leading outputs whose chains fill the simulation function's system
            total, chosen = 0, []
            for i, r in enumerate(degs):
                if total == n_abstract_states:
                    break
                total += r
                chosen.append(i)
            if total != n_abstract_states:
                raise ValueError(
                    f"the simulation function has {n_abstract_states} states, which is not the size of the "
                    f"leading chains of outputs {names} (relative degrees {degs}); pass outputs=[...] to say "
                    f"which flat outputs it abstracts"
                )
            idx = tuple(chosen)
        else:
            idx = []
            for o in outputs:
                if isinstance(o, (int, np.integer)) and 0 <= o < len(names):
                    idx.append(int(o))
                elif isinstance(o, str) and o in names:
                    idx.append(names.index(o))
                else:
                    raise ValueError(f"unknown flat output {o!r}; the outputs are {list(names)}")
            idx = tuple(idx)
            if len(set(idx)) != len(idx):
                raise ValueError(f"outputs {list(outputs)} repeat an output")
            if sum(degs[i] for i in idx) != n_abstract_states:
                raise ValueError(
                    f"the chains of outputs {[names[i] for i in idx]} have {sum(degs[i] for i in idx)} states, "
                    f"but the simulation function was designed for {n_abstract_states}"
                )
        aux = tuple(i for i in range(len(names)) if i not in idx)
        return cls(names, degs, idx, aux)

    @property
    def offsets(self) -> tuple[int, ...]:
        return tuple(int(v) for v in np.cumsum((0,) + self.degrees[:-1]))

    def xi_index(self, outputs: Sequence[int]) -> np.ndarray:
        off = self.offsets
        return np.array([off[i] + k for i in outputs for k in range(self.degrees[i])], dtype=int)

    @property
    def abstract_xi(self) -> np.ndarray:
        """Indices in ξ of the abstracted chains."""
        return self.xi_index(self.abstracted)

    def brunovsky(self) -> LinearSystem:
        """The Brunovsky system of the abstracted chains (Σ1 of the simulation function)."""
        return LinearSystem.brunovsky([self.degrees[i] for i in self.abstracted])


def _check_sf_matches(sf, layout: ChainLayout) -> None:
    sys_ = sf.abstraction.system
    ref = layout.brunovsky()
    for nm in ("A", "B", "C"):
        a, b = getattr(sys_, nm), getattr(ref, nm)
        if a.shape != b.shape or not np.allclose(a, b):
            raise ValueError(
                f"the simulation function was designed for a system whose {nm} is not that of the "
                f"Brunovsky chains of outputs {[layout.names[i] for i in layout.abstracted]}; design it "
                f"for layout.brunovsky() (the linearization's chains)"
            )


def _auxiliary_loops(layout: ChainLayout, auxiliary) -> dict[int, TrackingLoop]:
    auxiliary = dict(auxiliary or {})
    loops: dict[int, TrackingLoop] = {}
    for key, loop in auxiliary.items():
        if key not in layout.names:
            raise ValueError(f"auxiliary names {key!r}, which is not a flat output; outputs: {list(layout.names)}")
        i = layout.names.index(key)
        if i in layout.abstracted:
            raise ValueError(f"output {key!r} is in the abstraction; give auxiliary loops only for the others")
        if not isinstance(loop, TrackingLoop):
            loop = TrackingLoop(gains=loop)
        if loop.order != layout.degrees[i]:
            raise ValueError(
                f"auxiliary loop for {key!r} has {loop.order} gains, but the chain has relative degree "
                f"{layout.degrees[i]}: give {layout.degrees[i]} gains, constant term first"
            )
        loops[i] = loop
    for i in layout.auxiliary:
        loops.setdefault(i, TrackingLoop(gains=_default_gains(layout.degrees[i])))
    return loops


def _plan_check(plan, dim: int) -> None:
    for attr in ("z", "v", "t0", "tf"):
        if not hasattr(plan, attr):
            inner = getattr(plan, "plan", None)
            hint = (
                f"; a {type(plan).__name__} carries its plan with a certificate: pass its .plan"
                if all(hasattr(inner, a) for a in ("z", "v", "t0", "tf"))
                else ""
            )
            raise TypeError(
                f"plan must provide z(t), v(t), t0 and tf (see hierflat.planning); got {type(plan).__name__}{hint}"
            )
    z0 = np.asarray(plan.z(plan.t0), dtype=float).ravel()
    if z0.size != dim:
        raise ValueError(f"the plan has {z0.size} components; the abstraction has {dim} abstract states")


class Hierarchy(ReadOnlyArrays, abc.ABC):
    """Shared parts of the two- and three-level controllers.

    Both follow the controller protocol (:mod:`hierflat.sim.protocol`): ``n_states``,
    ``initial_state(x_measured)``, ``output(t, x_measured, c)`` and ``derivative(t,
    x_measured, c)``.  What a hierarchy adds is what its guarantee needs: the
    linearization, the simulation function, the plan, and the two figures of the
    bound (7) that depend on the architecture, :meth:`bound_start` (the ξ0 of V(z0, ξ0))
    and :meth:`flat_reference` (the output the bound covers).
    """

    #: Name of the architecture, as results and reports show it.
    architecture = "hierarchy"

    def __init__(self, linearization, simulation_function, plan, outputs, auxiliary):
        if not isinstance(linearization, Linearization):
            raise TypeError(f"expected a hierflat Linearization, got {type(linearization).__name__}")
        self.linearization = linearization
        self.simulation_function = simulation_function
        ab = simulation_function.abstraction
        self.layout = ChainLayout.of(linearization, outputs, ab.n)
        _check_sf_matches(simulation_function, self.layout)
        _plan_check(plan, ab.p)
        self.plan = plan
        self.interface = Interface.from_simulation_function(simulation_function)
        self.abstract_system = ab.abstract_system
        self.auxiliary = FrozenMap(_auxiliary_loops(self.layout, auxiliary))
        self._G_pinv = np.linalg.pinv(ab.G)
        self._F = np.array(ab.F)
        self._xi_abs = self.layout.abstract_xi

    def with_plan(self, plan):
        """The same hierarchy (design, gains, auxiliary loops) flying another plan of the same outputs.

        For example the plan of :func:`hierflat.planning.reach_avoid`::

            flying = controller.with_plan(reach_avoid(workspace, start, goal, t0, tf, bound=...).plan)
        """
        plan = getattr(plan, "plan", plan)  # (a ReachAvoidPlan gives its plan)
        _plan_check(plan, self.simulation_function.abstraction.p)
        out = copy.copy(self)
        out.plan = plan
        return out

    # ---------------------------------------------------------- abstract level
    def abstract_input(self, t: float) -> np.ndarray:
        """v(t) driving Σ2 so that it follows the plan: ż = Fz + Gv."""
        z = np.asarray(self.plan.z(t), dtype=float)
        zdot = np.asarray(self.plan.v(t), dtype=float)
        if not np.any(self._F):
            return zdot @ self._G_pinv.T
        return (zdot - z @ self._F.T) @ self._G_pinv.T

    def abstract_state(self, t: float) -> np.ndarray:
        """z(t) of Σ2 (the plan)."""
        return np.asarray(self.plan.z(t), dtype=float)

    def _aux_inputs(self, t: float, xi: np.ndarray, u: np.ndarray) -> None:
        off = self.layout.offsets
        for i, loop in self.auxiliary.items():
            r = self.layout.degrees[i]
            u[i] = loop(t, xi[off[i] : off[i] + r])

    @property
    def n_states(self) -> int:
        """Number of internal controller states (beyond the prolongation's)."""
        return 0

    @abc.abstractmethod
    def bound_start(self, x0, c) -> np.ndarray:
        """ξ0 of the bound (7), from the true start state ``x0`` and the controller's start state ``c``."""

    def flat_reference(self, c) -> np.ndarray | None:
        """The output the bound (7) covers when it is not the plant's: y_d = Cξ_d (None: the plant's own y)."""
        return None

    # ---------------------------------------------------------- the law as data (hierflat.sim.description)
    def _law_matrices(self) -> dict:
        """The matrices both hierarchies share, composed so that each law step is one affine operation.

        With v = G⁺(ż − Fz), the interface (4) on a flat state ξ_a is
        ``u_v = K e + (Q − RG⁺F) z + RG⁺ ż`` with ``e = ξ_a − Pz`` (kept apart: K is
        large where λ is, and K ξ_a − KPz would cancel digits); the auxiliary loops give
        ``u_i = y_d^(r) + Σ_k g_k y_d^(k) − Σ_k g_k ξ_{o+k}``.
        """
        sf = self.simulation_function
        ab = sf.abstraction
        lin, lay = self.linearization, self.layout
        n, m = lin.n, lin.m
        K, R = np.asarray(sf.K, dtype=float), np.asarray(sf.R, dtype=float)
        GP = self._G_pinv
        Mz = np.asarray(ab.Q, dtype=float) - R @ GP @ self._F
        Sabs = np.zeros((self._xi_abs.size, n))
        Sabs[np.arange(self._xi_abs.size), self._xi_abs] = 1.0
        Su = np.zeros((m, len(lay.abstracted)))
        Su[list(lay.abstracted), np.arange(len(lay.abstracted))] = 1.0
        Sy = np.zeros((len(lay.abstracted), len(lay.names)))
        Sy[np.arange(len(lay.abstracted)), list(lay.abstracted)] = 1.0
        Gaux, aux0 = np.zeros((m, n)), np.zeros(m)
        Gmask, amask = np.zeros((m, n), dtype=bool), np.zeros((m, 1), dtype=bool)
        off = lay.offsets
        for i, loop in self.auxiliary.items():
            if callable(loop.reference):
                raise ValueError("a time-varying auxiliary reference has no constant description")
            r, g = lay.degrees[i], loop.gains
            ref = loop.reference_derivatives(0.0)
            Gaux[i, off[i] : off[i] + r] = -g
            aux0[i] = ref[r] + g @ ref[:r]
            Gmask[i, off[i] : off[i] + r] = True
            amask[i] = True
        mP = -np.asarray(ab.P, dtype=float)
        # which entries the compiled law reads: the gains' entries all (a gain that is zero by chance is a
        # value, not a structure), the auxiliary loops' by their chains; the abstraction's maps by their nonzeros
        patterns = {"K": np.ones(K.shape, bool), "Mz": np.ones(Mz.shape, bool),
                    "Mzd": np.ones((K.shape[0], GP.shape[1]), bool), "Gaux": Gmask, "aux0": amask}  # fmt: skip
        return {"K": K, "mP": mP, "Mz": Mz, "Mzd": R @ GP, "Sabs": Sabs, "Su": Su, "Sy": Sy, "Gaux": Gaux,
                "aux0": aux0, "H": np.asarray(ab.H, dtype=float), "patterns": patterns}  # fmt: skip

    @abc.abstractmethod
    def describe(self):
        """The law as a :class:`~hierflat.sim.description.LawDescription` (what the compiled engine emits)."""

    @property
    def n_inputs(self) -> int:
        """Length of the measured state the controller reads (extended state)."""
        return self.linearization.n

    @property
    def n_outputs(self) -> int:
        """Number of commands (inputs of the extended system)."""
        return self.linearization.m


class TwoLevelController(Hierarchy):
    """The two-level hierarchy of Fig. 1 (Section III-B-1).

    With ξ = T(x) of the measured (extended) state, the interface of eq. (4)
    gives ``u_v = Rv + Qz + K(ξ − Pz)`` for the abstracted flat outputs, the
    auxiliary loops give the pseudo-inputs of the other outputs, and the plant
    receives ``w = a(x) + b(x) u``.

    Parameters
    ----------
    linearization : Linearization
        The (design) linearization whose T, a, b the controller uses.
    simulation_function : SimulationFunction
        Designed for the Brunovsky chains of the abstracted outputs.
    plan : plan object
        Provides ``z(t)``, ``v(t)`` on ``[t0, tf]`` (see :mod:`hierflat.planning`).
    outputs : sequence of str or int, optional
        The flat outputs in the abstraction; default: the leading outputs whose
        chains have the simulation function's dimension (x, y, z for the quadrotor).
    auxiliary : mapping of output name to TrackingLoop or gains, optional
        Loops for the other outputs.  Default: reference 0 with
        :data:`DEFAULT_AUXILIARY_GAINS` (the paper's yaw PD ``[2, 1]`` for
        relative degree 2).
    """

    def __init__(self, linearization, simulation_function, plan, *, outputs=None, auxiliary=None):
        super().__init__(linearization, simulation_function, plan, outputs, auxiliary)

    def flat_input(self, t: float, xi) -> np.ndarray:
        """The Σ1 input u (all chains) from the flat state ξ."""
        xi = np.asarray(xi, dtype=float)
        u = np.empty(self.linearization.m)
        z = self.abstract_state(t)
        v = self.abstract_input(t)
        u[list(self.layout.abstracted)] = self.interface(v, z, xi[self._xi_abs])
        self._aux_inputs(t, xi, u)
        return u

    architecture = "two-level"

    def __call__(self, t: float, x_measured) -> np.ndarray:
        """The command w (inputs of the extended system) from the measured extended state."""
        xi = self.linearization.T(x_measured)
        return self.linearization.w(x_measured, self.flat_input(t, xi))

    def initial_state(self, x_measured) -> np.ndarray:
        """No states: an empty array."""
        return np.zeros(0)

    def output(self, t: float, x_measured, c=None) -> np.ndarray:
        """The command w (controller protocol; the two-level law has no state ``c``)."""
        return self(t, x_measured)

    def derivative(self, t: float, x_measured, c=None) -> np.ndarray:
        """No states: an empty array (controller protocol)."""
        return np.zeros(0)

    def bound_start(self, x0, c=None) -> np.ndarray:
        """ξ0 = T(x0) of the true start, on the abstracted chains."""
        return self.linearization.T(x0)[self._xi_abs]

    def describe(self):
        """The law of Fig. 1 as data: the interface (4) on the measured ξ, then the input map."""
        from .sim.description import Affine, LawDescription

        M = self._law_matrices()
        mabs, m = M["Su"].shape[1], self.linearization.m
        ops = (
            Affine("e", self._xi_abs.size, (("Sabs", "xi"), ("mP", "z"))),
            Affine("uv", mabs, (("K", "e"), ("Mz", "z"), ("Mzd", "zd"))),
            Affine("u", m, (("Su", "uv"), ("Gaux", "xi")), const="aux0"),
            Affine("eta", mabs, (("H", "z"),), observe=True),
            Affine("y_abs", mabs, (("Sy", "y"),), observe=True),
        )
        keep = ("Sabs", "mP", "K", "Mz", "Mzd", "Su", "Gaux", "aux0", "H", "Sy")
        return LawDescription(
            n_states=0,
            ops=ops,
            matrices={k: M[k] for k in keep},
            structural={"Sabs", "Su", "Sy"},
            figures=(("output_error", "y_abs", "eta"),),
            bounded="output_error",
            patterns=M["patterns"],
        )


class ThreeLevelController(Hierarchy):
    """The three-level hierarchy of Fig. 2 (Section III-B-2).

    A flat reference system Σ1^d, ``ξ̇_d = Aξ_d + Bu_v`` with the interface
    ``u_v = Rv + Qz + K(ξ_d − Pz)`` evaluated on ξ_d, produces the reference;
    the pseudo-input of eq. (12),
    ``u_i^F = y_{i,d}^(r_i) − Σ_k k_ik e_i^(k)`` with ``e = y − y_d`` and
    ``y_{i,d}^(r_i) = u_v(i)``, tracks it on the true plant through the
    *design* model's ``w = a(x) + b(x) u^F``.

    Parameters
    ----------
    design_linearization : Linearization
        Linearization of the (simplified) design model.
    simulation_function : SimulationFunction
    plan : plan object
    tracking_gains : sequence, or sequence of sequences, or mapping name -> sequence
        Gains of eq. (12) per abstracted output, constant term first (the
        paper's ``[40, 70, 50, 12]``); one sequence is used for every output.
        Each must give a Hurwitz polynomial, and gains that look listed in
        reverse order are refused (see :func:`check_gain_order`).
    tracking_poles : sequence, or sequence of sequences, or mapping name -> sequence
        Instead of ``tracking_gains``: the closed-loop poles of each tracking
        loop (one per state of the chain; negative real parts, complex poles
        in conjugate pairs); the gains are computed from them
        (:func:`gains_from_poles`).  Give exactly one of the two.
    outputs, auxiliary
        As for :class:`TwoLevelController`.
    xi_d0 : array_like or "measured"
        Initial state of the flat reference system.  ``"measured"`` (the
        default) starts it at T of the measured start state, so the tracking
        loop starts with zero error; the paper's study starts it at T of its
        *nominal* x(t0), which makes the tracking loop absorb the initial
        error.  Results depend on this choice; pass an array to reproduce a
        study.
    """

    architecture = "three-level"

    def __init__(
        self,
        design_linearization,
        simulation_function,
        plan,
        tracking_gains=None,
        *,
        tracking_poles=None,
        outputs=None,
        auxiliary=None,
        xi_d0="measured",
    ):
        super().__init__(design_linearization, simulation_function, plan, outputs, auxiliary)
        self.reference_system = simulation_function.abstraction.system
        lay = self.layout
        abstracted_names = [lay.names[i] for i in lay.abstracted]
        if (tracking_gains is None) == (tracking_poles is None):
            degrees = [lay.degrees[i] for i in lay.abstracted]
            raise TypeError(
                f"ThreeLevelController needs tracking_gains=[c0, ..., c_(r-1)] (constant term first) or "
                f"tracking_poles=[p1, ..., pr], with r the relative degree of each output (here {degrees} for "
                f"{abstracted_names}; one list for all, or one list per output), e.g. tracking_poles="
                f"{[[-2.0] * r for r in degrees] if len(set(degrees)) > 1 else [-2.0] * degrees[0]}; give exactly one"
            )
        label = "tracking_gains" if tracking_poles is None else "tracking_poles"
        spec = tracking_gains if tracking_poles is None else tracking_poles
        if isinstance(spec, Mapping):
            missing = set(abstracted_names) - set(spec)
            if missing:
                raise ValueError(f"{label} has no entries for outputs {sorted(missing)}")
            per = [spec[nm] for nm in abstracted_names]
        else:
            arr = list(spec)
            if arr and np.ndim(arr[0]) == 0:
                per = [arr] * len(abstracted_names)
            else:
                per = arr
                if len(per) != len(abstracted_names):
                    raise ValueError(
                        f"{label} has {len(per)} lists for {len(abstracted_names)} outputs {abstracted_names}"
                    )
        gains = []
        for nm, g, i in zip(abstracted_names, per, lay.abstracted):
            if tracking_poles is not None:
                g = gains_from_poles(g, what=f"tracking poles for {nm}")
            else:
                g = hurwitz_gains(g, what=f"tracking gains for {nm}")
                check_gain_order(g, what=f"tracking gains for {nm}")
            if g.size != lay.degrees[i]:
                word = "gains, constant term first" if tracking_poles is None else "poles"
                degrees = [lay.degrees[j] for j in lay.abstracted]
                per_output = (
                    ""
                    if len(set(degrees)) == 1
                    else (
                        f" (the outputs {abstracted_names} have relative degrees {degrees}: give one list per output, "
                        f"e.g. {[[-2.0] * r for r in degrees]})"
                    )
                )
                raise ValueError(
                    f"{label} for {nm} have {g.size} entries; its chain has relative degree "
                    f"{lay.degrees[i]}: give {lay.degrees[i]} {word}{per_output}"
                )
            gains.append(g)
        self.tracking_gains = tuple(gains)
        if isinstance(xi_d0, str):
            if xi_d0 != "measured":
                raise ValueError(f"xi_d0 must be an array or 'measured', got {xi_d0!r}")
            self.xi_d0 = "measured"
        else:
            arr = np.asarray(xi_d0, dtype=float).ravel()
            n_abs = self.reference_system.n
            if arr.size == design_linearization.n:
                arr = arr[self._xi_abs]
            if arr.size != n_abs:
                raise ValueError(
                    f"xi_d0 must have {n_abs} components (the abstracted chains) or {design_linearization.n} "
                    f"(the whole flat state), got {arr.size}"
                )
            self.xi_d0 = _ro(arr)

    @property
    def tracking_poles(self) -> tuple[np.ndarray, ...]:
        """The closed-loop poles the tracking gains give, one array per abstracted chain."""
        return tuple(gain_poles(g) for g in self.tracking_gains)

    @property
    def n_states(self) -> int:
        """Dimension of ξ_d, the flat reference system's state."""
        return self.reference_system.n

    def initial_state(self, x_measured) -> np.ndarray:
        """ξ_d(t0): ``xi_d0``, or T of the measured start state for ``"measured"``."""
        if isinstance(self.xi_d0, str):
            return self.linearization.T(x_measured)[self._xi_abs]
        return np.array(self.xi_d0)

    def reference_input(self, t: float, xi_d) -> np.ndarray:
        """u_v of the interface, evaluated on the flat reference state ξ_d."""
        return self.interface(self.abstract_input(t), self.abstract_state(t), xi_d)

    def reference_derivative(self, t: float, xi_d) -> np.ndarray:
        """ξ̇_d = Aξ_d + B u_v (the flat reference system Σ1^d)."""
        xi_d = np.asarray(xi_d, dtype=float)
        rs = self.reference_system
        return rs.A @ xi_d + rs.B @ self.reference_input(t, xi_d)

    def flat_input(self, t: float, xi, xi_d) -> np.ndarray:
        """u^F of eq. (12) for the abstracted chains, auxiliary loops for the others."""
        xi = np.asarray(xi, dtype=float)
        xi_d = np.asarray(xi_d, dtype=float)
        lay = self.layout
        u = np.empty(self.linearization.m)
        uv = self.reference_input(t, xi_d)
        e = xi[self._xi_abs] - xi_d
        k = 0
        for j, (i, g) in enumerate(zip(lay.abstracted, self.tracking_gains)):
            r = lay.degrees[i]
            u[i] = uv[j] - g @ e[k : k + r]
            k += r
        self._aux_inputs(t, xi, u)
        return u

    def __call__(self, t: float, x_measured, xi_d) -> np.ndarray:
        """The command w from the measured extended state and ξ_d."""
        xi = self.linearization.T(x_measured)
        return self.linearization.w(x_measured, self.flat_input(t, xi, xi_d))

    def output(self, t: float, x_measured, c) -> np.ndarray:
        """The command w from the measured extended state and ξ_d (controller protocol)."""
        return self(t, x_measured, c)

    def derivative(self, t: float, x_measured, c) -> np.ndarray:
        """ξ̇_d of the flat reference system (controller protocol)."""
        return self.reference_derivative(t, c)

    def bound_start(self, x0, c) -> np.ndarray:
        """ξ0 = ξ_d(t0): the bound (7) covers the flat reference system."""
        return np.asarray(c, dtype=float)

    def flat_reference(self, c) -> np.ndarray:
        """y_d = Cξ_d of the flat reference system (rows: times), the output the bound (7) covers."""
        return np.asarray(c, dtype=float) @ self.reference_system.C.T

    def describe(self):
        """The law of Fig. 2 as data: the interface on ξ_d, Σ1^d, the tracking loop (12), the input map."""
        from .sim.description import Affine, LawDescription

        M = self._law_matrices()
        mabs, nabs, m = M["Su"].shape[1], self._xi_abs.size, self.linearization.m
        trk = np.zeros((mabs, nabs))
        tmask = np.zeros((mabs, nabs), dtype=bool)
        k = 0
        for j, g in enumerate(self.tracking_gains):
            trk[j, k : k + g.size] = g
            tmask[j, k : k + g.size] = True
            k += g.size
        rs = self.reference_system
        M["Uc"] = M["Su"] @ trk  # u^F = u_v - TRK (xi_abs - xi_d), eq. (12)
        M["Ux"] = M["Gaux"] - M["Su"] @ trk @ M["Sabs"]
        M["AD"], M["BD"], M["CR"], M["Ic"] = rs.A, rs.B, rs.C, np.eye(nabs)
        pat = dict(M["patterns"])
        pat["Uc"] = (M["Su"] @ tmask) != 0
        pat["Ux"] = M["patterns"]["Gaux"] | ((M["Su"] @ tmask @ M["Sabs"]) != 0)
        ops = (
            Affine("e", nabs, (("Ic", "c"), ("mP", "z"))),
            Affine("uv", mabs, (("K", "e"), ("Mz", "z"), ("Mzd", "zd"))),
            Affine("u", m, (("Su", "uv"), ("Ux", "xi"), ("Uc", "c")), const="aux0"),
            Affine("dc", nabs, (("AD", "c"), ("BD", "uv"))),
            Affine("eta", mabs, (("H", "z"),), observe=True),
            Affine("y_abs", mabs, (("Sy", "y"),), observe=True),
            Affine("yd", mabs, (("CR", "c"),), observe=True),
        )
        keep = ("Ic", "mP", "K", "Mz", "Mzd", "Su", "Ux", "Uc", "aux0", "AD", "BD", "CR", "H", "Sy")
        figures = ("output_error", "y_abs", "eta"), ("reference_error", "yd", "eta"), ("tracking_error", "y_abs", "yd")
        return LawDescription(
            n_states=nabs,
            ops=ops,
            matrices={k_: M[k_] for k_ in keep},
            structural={"Ic", "Su", "Sy"},
            figures=figures,
            bounded="reference_error",
            patterns=pat,
        )
