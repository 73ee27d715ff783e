"""The result of one run: :class:`Result` (trajectories, the bound (7) and whether it held, the status)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import MISSING, dataclass, field, fields
from types import MappingProxyType

import numpy as np

from .._frozen import FrozenMap
from ..status import Status

__all__ = ["Result", "read_only"]


def frozen_all_the_way(a) -> bool:
    """A float array that nothing can write to: it and every array it views are read-only."""
    while isinstance(a, np.ndarray):
        if a.flags.writeable:
            return False
        a = a.base
    return a is None


def read_only(a):
    if a is None:
        return None
    if isinstance(a, np.ndarray) and a.dtype == np.float64 and frozen_all_the_way(a):
        return a  # (the compiled engine's own arrays: no copy)
    arr = np.array(a, dtype=float)
    arr.setflags(write=False)
    return arr.view()  # (a view of a read-only owner: its flag cannot be set back, the owner's could)


@dataclass(frozen=True, eq=False)
class Result:
    """Outcome of :func:`simulate`.  Arrays are read-only; time is the first axis.

    Attributes
    ----------
    t : (N,) ndarray
    x : (N, n) ndarray
        Extended plant state: the plant's states, then the compensator states
        of the prolongation (``w1, w1_dot`` for the quadrotor).
    y : (N, m) ndarray
        The plant's outputs h(x) (all flat outputs).
    eta : (N, p) ndarray or None
        The abstract output η = Hz(t) of the plan (a controller of the user's
        own: its ``reference(t)`` if it gives one, else None).
    xi : (N, n) ndarray or None
        ξ = T(x) of the true state, with the design model's T (None for a
        controller that is not a hierarchy).
    xi_d : (N, n_abs) ndarray or None
        The flat reference state (three-level only).
    y_d : (N, p) ndarray or None
        The flat reference output y_d = Cξ_d (three-level only).
    w : (N, m) ndarray
        The inputs that reached the plant (after the prolongation's integrators,
        disturbances included).  NaN where the input map is singular: the last
        row of a run stopped on the singular set (status ``singular``, the
        located crossing) and the other output times ``singular_outputs`` counts;
        ``peak_inputs`` skips them, ``np.nanmax`` does too.
    w_ext : (N, m) ndarray
        The controller's commands, inputs of the extended system (NaN where
        ``w`` is).
    output_error : (N,) ndarray or None
        ‖y − η‖ over the abstracted outputs (Euclidean norm, as in eq. 7);
        None for a controller with no reference.
    reference_error : (N,) ndarray or None
        Three-level: ‖y_d − η‖, the quantity bound (7) covers.
    tracking_error : (N,) ndarray or None
        Three-level: ‖y − y_d‖, the tracking loop's error on the true plant.
    bound : float
        max{V(z0, ξ0), γ(‖v‖∞)} of eq. (7), with ξ0 = T(x0) (two-level) or
        ξ_d(t0) (three-level) and ‖v‖∞ over the plan on the run's interval;
        NaN for a controller that is not a hierarchy (no bound is claimed).
    bound_held : bool
        True only when the run finished over its whole horizon (status ``ok``)
        and the bounded quantity (output_error for two-level, reference_error
        for three-level) stayed below ``bound`` at every output time (see
        :func:`hierflat.status.bound_held`).  A run that diverged, reached the
        singular set or failed to integrate never holds its bound.
    status : Status
        ``ok``, ``diverged``, ``singular`` or ``integrator_failed``.
    message : str
        Why the run stopped early, with the time and the condition (the state
        that diverged and its value; the option to change when the integrator
        failed).
    t_stop : float
        Time the integration reached; for a crossing of the singular set, the
        crossing (located to the integrator's tolerance), which is then also
        the last entry of ``t``.
    bound_initial : float
        V(z0, ξ0): the start's term of bound (7), which the error forgets at
        the rate λ.
    bound_gamma : float
        γ(‖v‖∞): the plan's term of bound (7), proportional to its speed.
    controller_states : (N, n_c) ndarray
        The controller's states (controller protocol: ξ_d for the three-level
        hierarchy, none for the two-level one).
    units : mapping of str to str
        The model's units of states and inputs by name (those it gives; see ``ControlAffineSystem.units``).
    model_inputs : (N, m) ndarray or None
        For a design with an input transformation ``w = α(x) + β(x) w̃`` (see
        ``Linearization.input_transform``): the model's own inputs w at each output time, while :attr:`w`
        holds the transformed inputs w̃ the design commands (the trailer's speed v_t; here the car's v).
        None for a design without one (:attr:`w` is then the model's inputs).
    model_input_names : tuple of str
        The names of :attr:`model_inputs` (empty when it is None).
    command_names : tuple of str
        The names of :attr:`w_ext`'s columns: the extended system's inputs (a prolonged input's highest
        derivative, ``v_dot`` for a unicycle; the plant's input names where nothing is prolonged).
    disturbance : str
        The disturbance of the plant's inputs the run had (``"none"``, ``"constant [...]"`` or ``"a function of
        time"``).
    robust : RobustCheck or None
        With ``simulate(..., robust=...)``: the run checked against its certified bound on the true plant
        (:mod:`hierflat.robust`: held, whether it stayed in the region, the bound); None otherwise.
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    eta: np.ndarray
    xi: np.ndarray
    xi_d: np.ndarray | None
    y_d: np.ndarray | None
    w: np.ndarray
    w_ext: np.ndarray
    output_error: np.ndarray
    reference_error: np.ndarray | None
    tracking_error: np.ndarray | None
    bound: float
    bound_held: bool
    status: Status
    message: str
    t_stop: float
    architecture: str
    state_names: tuple[str, ...]
    output_names: tuple[str, ...]
    abstracted_outputs: tuple[str, ...]
    input_names: tuple[str, ...]
    noise: str
    method: str
    bound_initial: float = math.nan
    bound_gamma: float = math.nan
    wall_time: float = field(compare=False, default=0.0)
    rhs_evaluations: int = field(compare=False, default=0)
    controller_states: np.ndarray | None = None
    units: Mapping[str, str] = field(compare=False, default_factory=dict)
    model_inputs: np.ndarray | None = None
    model_input_names: tuple[str, ...] = ()
    command_names: tuple[str, ...] = ()
    robust: object = field(compare=False, default=None)
    disturbance: str = "none"

    def __post_init__(self):
        for k in (
            "t",
            "x",
            "y",
            "eta",
            "xi",
            "xi_d",
            "y_d",
            "w",
            "w_ext",
            "output_error",
            "reference_error",
            "tracking_error",
            "controller_states",
            "model_inputs",
        ):
            object.__setattr__(self, k, read_only(getattr(self, k)))
        object.__setattr__(self, "units", FrozenMap(self.units or {}))  # (read-only, and it pickles)

    def __setstate__(self, state: dict) -> None:
        # (unpickled arrays are writeable: made read-only again, as __init__ makes them)
        self.__dict__.update(state)
        self.__post_init__()

    @classmethod
    def _of_engine(cls, **values) -> Result:
        """A Result of the compiled engine's own arrays, without the checks and copies of ``__init__``.

        For :mod:`hierflat.sim.compiled_backend` only: every array given is read-only all the way to its
        base already (views of what the kernel stored, frozen after the run) and ``units`` is a read-only
        mapping (a FrozenMap); every field without a default is given.  It saves about a third of the time a short run
        spends outside the kernel.
        """
        given = dict(_DEFAULTS)
        given.update(values)
        if len(given) != len(_FIELD_NAMES):
            missing = sorted(set(_FIELD_NAMES) - set(given))
            unknown = sorted(set(given) - set(_FIELD_NAMES))
            raise TypeError(f"Result._of_engine: missing fields {missing}, unknown fields {unknown}")
        out = object.__new__(cls)
        out.__dict__.update(given)
        return out

    @property
    def ok(self) -> bool:
        """True when the run reached the end of t_span."""
        return self.status is Status.OK

    @property
    def max_output_error(self) -> float:
        e = self.output_error
        return float(np.max(e)) if e is not None and e.size else math.nan

    @property
    def final_output_error(self) -> float:
        e = self.output_error
        return float(e[-1]) if e is not None and e.size else math.nan

    @property
    def max_tracking_error(self) -> float | None:
        if self.tracking_error is None:
            return None
        return float(np.max(self.tracking_error)) if self.tracking_error.size else math.nan

    # ------------------------------------------------ the figures a batch gives per run (same names)
    @property
    def max_reference_error(self) -> float:
        """max ‖y_d − η‖ (three-level; NaN otherwise)."""
        e = self.reference_error
        return float(np.max(e)) if e is not None and e.size else math.nan

    @property
    def final_tracking_error(self) -> float:
        """‖y − y_d‖ at the last output time (three-level; NaN otherwise)."""
        e = self.tracking_error
        return float(e[-1]) if e is not None and e.size else math.nan

    @property
    def t_final(self) -> float:
        """The last output time reached."""
        return float(self.t[-1]) if self.t.size else math.nan

    @property
    def x_final(self) -> np.ndarray:
        """The extended plant state at :attr:`t_final`."""
        return self.x[-1] if self.t.size else np.full(self.x.shape[1], np.nan)

    @property
    def xi_d_final(self) -> np.ndarray | None:
        """ξ_d at :attr:`t_final` (three-level; None otherwise)."""
        if self.xi_d is None:
            return None
        return self.xi_d[-1] if self.t.size else np.full(self.xi_d.shape[1], np.nan)

    @property
    def peak_inputs(self) -> np.ndarray:
        """max |w_j| of the inputs reaching the plant, over the output times (NaN samples skipped)."""
        if not self.t.size:
            return np.full(len(self.input_names), np.nan)
        w = np.abs(self.w)
        return np.where(np.all(np.isnan(w), axis=0), np.nan, np.nanmax(np.where(np.isnan(w), -np.inf, w), axis=0))

    @property
    def peak_states(self) -> np.ndarray:
        """max |x_i| of the extended plant state, over the output times."""
        return np.max(np.abs(self.x), axis=0) if self.t.size else np.full(len(self.state_names), np.nan)

    @property
    def singular_outputs(self) -> int:
        """Output times at which the commands are undefined (NaN: the input map was singular there)."""
        return int(np.count_nonzero(np.any(np.isnan(self.w_ext), axis=1))) if self.t.size else 0

    def state(self, name: str) -> np.ndarray:
        """The trajectory of one state by name."""
        try:
            return self.x[:, self.state_names.index(name)]
        except ValueError:
            raise KeyError(f"no state {name!r}; states: {list(self.state_names)}") from None

    def to_pandas(self):
        """A ``pandas.DataFrame`` indexed by time: states, outputs, η, inputs, commands, controller states, errors."""
        import pandas as pd

        cols = {}
        for i, nm in enumerate(self.state_names):
            cols[nm] = self.x[:, i]
        for i, nm in enumerate(self.output_names):
            cols[f"y_{nm}"] = self.y[:, i]
        if self.eta is not None:
            for i, nm in enumerate(self.abstracted_outputs):
                cols[f"eta_{nm}"] = self.eta[:, i]
        for i, nm in enumerate(self.input_names):
            cols[f"w_{nm}"] = self.w[:, i]
        names = self.command_names or self.input_names
        if self.w_ext is not None and self.w_ext.shape[1] == len(names):
            for i, nm in enumerate(names):
                cols[f"command_{nm}"] = self.w_ext[:, i]
        if self.model_inputs is not None:
            for i, nm in enumerate(self.model_input_names):
                cols[f"model_w_{nm}"] = self.model_inputs[:, i]
        if self.controller_states is not None:
            for i in range(self.controller_states.shape[1]):
                cols[f"controller_state_{i}"] = self.controller_states[:, i]
        if self.output_error is not None:
            cols["output_error"] = self.output_error
        if self.reference_error is not None:
            cols["reference_error"] = self.reference_error
            cols["tracking_error"] = self.tracking_error
        return pd.DataFrame(cols, index=pd.Index(self.t, name="t"))

    def plot(
        self, states: Sequence[str] | None = None, *, labels: dict | None = None, ax=None, title: str | None = None
    ):
        """The paper's figure style: chosen states against t, planned outputs dashed.

        Parameters
        ----------
        states : sequence of str, optional
            Which states to draw (default: the first six, e.g. x, y, z, φ, θ, ψ).
        labels : dict, optional
            Display names (default: Greek letters for phi, theta, psi).
        ax : matplotlib Axes, optional
        title : str, optional

        Returns
        -------
        matplotlib.figure.Figure
        """
        from ..plotting import plot_result

        return plot_result(self, states=states, labels=labels, ax=ax, title=title)

    @property
    def bound_term(self) -> str:
        """Which term of bound (7) is the larger: ``"initial"`` (V(z0, ξ0)) or ``"gamma"`` (γ(‖v‖∞))."""
        return "initial" if self.bound_initial > self.bound_gamma else "gamma"

    def summary(self) -> str:
        """One paragraph: status, bound and what dominates it, errors against it.

        Examples
        --------
        >>> print(res.summary())  # doctest: +SKIP
        two-level run: ok at t = 4; bound (7) = 9.5, held: True; bound dominated by gamma(||v||inf) = 9.5,
        the plan's speed term (V(z0, xi0) = 0.36, the start's term); final ||y - eta|| = 4.42 = 47% of
        the bound; max ||y - eta|| = 4.5 = 47% of the bound
        """
        if not math.isfinite(self.bound):  # a controller of the user's own: no bound is claimed
            parts = [f"{self.architecture} run: {self.status.value} at t = {self.t_stop:g}",
                     "no bound (7): the controller is not a hierarchy"]  # fmt: skip
            if self.output_error is not None:
                parts.append(f"final ||y - reference|| = {self.final_output_error:.4g}")
                parts.append(f"max ||y - reference|| = {self.max_output_error:.4g}")
            if self.message:
                parts.append(self.message)
            return "; ".join(parts)
        bounded = "||y_d - eta||" if self.reference_error is not None else "||y - eta||"
        err = self.reference_error if self.reference_error is not None else self.output_error
        fin = float(err[-1]) if err.size else math.nan
        mx = float(np.max(err)) if err.size else math.nan

        def share(e: float) -> str:
            if not (self.bound > 0 and math.isfinite(e)):
                return ""
            return f" = {100 * e / self.bound:.3g}% of the bound"

        parts = [
            f"{self.architecture} run: {self.status.value} at t = {self.t_stop:g}",
            f"bound (7) = {self.bound:.4g}, held: {self.bound_held}"
            + ("" if self.ok else " (a run that stopped early never holds its bound)"),
        ]
        if math.isfinite(self.bound_initial) and math.isfinite(self.bound_gamma):
            if self.bound_term == "initial":
                parts.append(
                    f"bound dominated by V(z0, xi0) = {self.bound_initial:.4g}, the start's term, forgotten at "
                    f"the rate lambda (gamma(||v||inf) = {self.bound_gamma:.4g}, the plan's speed term)"
                )
            else:
                parts.append(
                    f"bound dominated by gamma(||v||inf) = {self.bound_gamma:.4g}, the plan's speed term "
                    f"(V(z0, xi0) = {self.bound_initial:.4g}, the start's term)"
                )
        parts.append(f"final {bounded} = {fin:.4g}{share(fin)}")
        parts.append(f"max {bounded} = {mx:.4g}{share(mx)}")
        if self.tracking_error is not None:
            parts.append(f"final ||y - eta|| = {self.final_output_error:.4g}")
            parts.append(f"max ||y - y_d|| = {self.max_tracking_error:.4g}")
        if self.message:
            parts.append(self.message)
        if self.robust is not None:
            parts.append(self.robust.summary())
        return "; ".join(parts)


def _defaults(cls) -> MappingProxyType:
    """The fields of ``cls`` that have defaults, with them (a default factory's value made once, a dict read-only)."""
    out = {}
    for f in fields(cls):
        if f.default is not MISSING:
            out[f.name] = f.default
        elif f.default_factory is not MISSING:
            v = f.default_factory()
            out[f.name] = FrozenMap(v) if isinstance(v, dict) else v
    return MappingProxyType(out)


_FIELD_NAMES = tuple(f.name for f in fields(Result))
_DEFAULTS = _defaults(Result)
