"""The validated :class:`Scenario` and the validation of one scenario's data (:func:`_validate`)."""

from __future__ import annotations

from collections.abc import Mapping, MutableMapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from .._frozen import FrozenMap
from .builder import _build
from .errors import ScenarioError, _At, _Source, _suggest
from .fields import (
    _ARCHITECTURES,
    _FIELDS,
    _NAME_RE,
    _REQUIRED,
    _SOLVER_DEFAULTS,
    _THREE_LEVEL_ONLY,
    _as_data,
    _v_auxiliary,
    _v_K,
    _v_names,
    _v_noise,
    _v_obstacles,
    _v_plan,
    _v_prolong,
    _v_R,
    _v_robust,
    _v_solver,
    _v_t_span,
    _v_tracking,
    _v_tracking_poles,
    _v_xi_d0,
)
from .model_refs import _check_params, _resolve_model
from .values import _bool, _check_keys, _choice, _key, _mapping, _number, _params, _plain, _string, _vector

if TYPE_CHECKING:
    from .builder import BuiltScenario


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: plant, design, hierarchy, plan and run settings (see the module docs).

    Build it with :func:`load_scenarios` or :meth:`from_dict`; all values are
    immutable (tuples, read-only mappings) and in the data form of the file.

    Examples
    --------
    >>> from hierflat.scenario import load_scenarios
    >>> scen = load_scenarios("paper_quadrotor")["two_level"]
    >>> scen.decay, scen.architecture
    (3.0, 'two-level')
    >>> scen.with_changes(decay=2.0, noise={"kind": "constant", "value": 0.1}).decay
    2.0
    """

    name: str
    model: str
    architecture: str
    decay: float
    x0: tuple[float, ...]
    t_span: tuple[float, float]
    plan: Mapping[str, Any]
    description: str = ""
    model_params: Mapping[str, Any] = field(default_factory=FrozenMap)
    design_model: str | None = None
    design_params: Mapping[str, Any] | None = None
    prolong: Mapping[str, int] | str | None = None
    outputs: tuple[str, ...] | None = None
    K: Any = "synthesize"
    R: Any = "auto"
    region: tuple[float, float] | None = None
    tracking_gains: Any = None
    tracking_poles: Any = None
    xi_d0: Any = None
    auxiliary: Mapping[str, Mapping[str, Any]] | None = None
    noise: Mapping[str, Any] | None = None
    noise_on_compensator: bool = False
    disturbance: tuple[float, ...] | None = None
    robust: Mapping[str, Any] | None = None
    obstacles: tuple | None = None
    solver: Mapping[str, Any] = field(default_factory=lambda: _SOLVER_DEFAULTS)
    source: str = field(default="<dict>", compare=False)
    #: Whether ``model: "package.module:function"`` was allowed (an opt-in of the caller, never of the file).
    allow_import: bool = field(default=False, compare=False)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_dict(
        cls, name: str, data: Mapping[str, Any], *, source: str = "<dict>", allow_import: bool = False
    ) -> Scenario:
        """Validate one scenario given as plain data (no ``defaults`` merging).

        ``allow_import`` as for :func:`load_scenarios`.

        Examples
        --------
        >>> s = Scenario.from_dict("hover", {"model": "pvtol", "prolong": "auto", "architecture": "two-level",
        ...     "decay": 1.0, "x0": [0, 0, 0, 0, 0, 0, 1, 0], "t_span": [0, 5],
        ...     "plan": {"kind": "straight_line", "z0": [0, 0], "zf": [1, 1]}})
        >>> s.plan["zf"]
        (1.0, 1.0)
        """
        src = _Source(source, {})
        at = _At(("scenarios", name), src, ("scenarios", name))
        return _validate(name, data, at, frozenset(), source, allow_import=bool(allow_import))

    def to_dict(self) -> dict[str, Any]:
        """The scenario as plain data (lists and dicts), every field present: ``from_dict`` gives it back."""
        return {k: _plain(getattr(self, k)) for k in _FIELDS}

    def with_changes(self, **changes: Any) -> Scenario:
        """A validated copy with some fields replaced (for sweeps over λ, noise, ...).

        Values are given in the data form of the file; numpy arrays and the
        noise models of :mod:`hierflat.noise` are accepted too.  A field is
        replaced whole (mappings are not merged); ``name=`` renames.

        Examples
        --------
        >>> from hierflat.noise import ConstantBias
        >>> from hierflat.scenario import load_scenarios
        >>> base = load_scenarios("paper_quadrotor")["two_level"]
        >>> sweep = [base.with_changes(name=f"lam{lam}", decay=lam) for lam in (1.0, 2.0)]
        >>> base.with_changes(noise=ConstantBias(0.1)).noise["value"]
        0.1
        """
        data = self.to_dict()
        name = self.name
        for k, v in changes.items():
            if k == "name":
                name = v
                continue
            if k not in _FIELDS:
                raise ScenarioError(
                    f"with_changes: unknown field {k!r}; {_suggest(k, _FIELDS)}fields: {', '.join(_FIELDS)}",
                    path=k,
                )
            data[k] = _as_data(v)
        if not isinstance(name, str) or not _NAME_RE.match(name):
            raise ScenarioError(
                f"with_changes: name must be letters, digits, '_', '-' or '.', got {name!r}", path="name"
            )
        return Scenario.from_dict(name, data, source=self.source, allow_import=self.allow_import)

    # ------------------------------------------------------------------ helpers
    def __hash__(self) -> int:
        return hash((self.name, _key(self.to_dict())))

    def __repr__(self) -> str:
        design = f", design_model={self.design_model!r}" if self.design_model else ""
        noise = f", noise={self.noise['kind']!r}" if self.noise else ""
        return (
            f"Scenario(name={self.name!r}, architecture={self.architecture!r}, model={self.model!r}{design}, "
            f"decay={self.decay:g}, plan={self.plan['kind']!r}, t_span={list(self.t_span)}{noise})"
        )

    @property
    def design_model_name(self) -> str:
        """The design model (``design_model``, or ``model`` when not given)."""
        return self.design_model or self.model

    @property
    def design_parameters(self) -> Mapping[str, Any]:
        """Keyword arguments of the design model (``design_params``, else ``model_params``)."""
        return self.model_params if self.design_params is None else self.design_params

    def build(self, cache: MutableMapping | None = None) -> BuiltScenario:
        """Construct plant, linearization, abstraction, simulation function, plan and controller.

        Parameters
        ----------
        cache : dict, optional
            Pass the same dict to several builds to reuse expensive objects:
            models (keyed on name and parameters), linearizations (design
            model, parameters, prolongation) and simulation functions (chains,
            λ, K, R, region).  Every cached object is a deterministic function
            of its key, so a cache never changes results.

        Returns
        -------
        BuiltScenario

        Raises
        ------
        ScenarioError
            When a step fails; the message names the field responsible and
            the original error is chained (``__cause__``).

        Examples
        --------
        >>> cache = {}
        >>> built = load_scenarios("paper_quadrotor")["two_level"].build(cache)   # doctest: +SKIP
        >>> built.run().summary()                                                   # doctest: +SKIP
        """
        return _build(self, cache)


def _validate(name, data, at: _At, inherited: frozenset, source: str, *, allow_import: bool = False) -> Scenario:
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise at.error("scenario names may hold letters, digits, '_', '-' and '.' (they name output files)")
    m = _mapping(at, data, "a mapping of scenario fields")
    _check_keys(at, m, _FIELDS)
    for k, form in _REQUIRED.items():
        if m.get(k) is None:
            raise (at / k).error(f"missing required field; expected {form}")
    kw: dict[str, Any] = {"name": name, "source": source, "allow_import": allow_import}
    desc = m.get("description")
    if desc is not None and not isinstance(desc, str):
        raise (at / "description").expected("a string", desc)
    kw["description"] = desc or ""
    kw["architecture"] = _choice(at / "architecture", m["architecture"], _ARCHITECTURES)
    three = kw["architecture"] == "three-level"

    # models: resolved (imported) now so that a wrong name fails at load time
    kw["model"] = _string(at / "model", m["model"], _REQUIRED["model"])
    model_fn = _resolve_model(at / "model", kw["model"], allow_import)
    kw["model_params"] = _params(at / "model_params", m.get("model_params"))
    _check_params(at / "model_params", model_fn, kw["model_params"], f"model {kw['model']!r}")
    dm = m.get("design_model")
    kw["design_model"] = None if dm is None else _string(at / "design_model", dm, _REQUIRED["model"])
    design_fn = model_fn if dm is None else _resolve_model(at / "design_model", dm, allow_import)
    dp = m.get("design_params")
    kw["design_params"] = None if dp is None else _params(at / "design_params", dp)
    if kw["design_params"] is None:
        if dm is not None:
            _check_params(
                at / "model_params",
                design_fn,
                kw["model_params"],
                f"design model {dm!r}",
                "; give design_params for the design model",
            )
    else:
        _check_params(at / "design_params", design_fn, kw["design_params"], f"design model {dm or kw['model']!r}")

    kw["prolong"] = _v_prolong(at / "prolong", m.get("prolong"))
    kw["outputs"] = None if m.get("outputs") is None else _v_names(at / "outputs", m["outputs"])
    kw["decay"] = _number(at / "decay", m["decay"], positive=True, form="a positive number (λ of eq. 3)")
    kw["K"] = _v_K(at / "K", m.get("K"))
    kw["R"] = _v_R(at / "R", m.get("R"))
    if m.get("region") is not None:
        if kw["K"] != "synthesize":
            raise (at / "region").error(
                "region (the pole disk) applies only when K is synthesized; remove it or set K: synthesize"
            )
        r = m["region"]
        if not isinstance(r, (list, tuple)) or len(r) != 2:
            raise (at / "region").expected("a pair [centre, radius] (centre < 0, radius > 0)", r)
        c = _number(at / "region" / 0, r[0])
        rad = _number(at / "region" / 1, r[1], positive=True)
        kw["region"] = (c, rad)

    for k in _THREE_LEVEL_ONLY:
        if m.get(k) is not None and not three:
            if k in inherited:
                continue  # a three-level setting in defaults: two-level scenarios ignore it
            raise (at / k).error(
                "applies only to architecture: three-level (the flat reference system and the tracking "
                "loop of eq. 12); remove it or set architecture: three-level"
            )
    if three:
        has_g, has_p = m.get("tracking_gains") is not None, m.get("tracking_poles") is not None
        if has_g and has_p:  # one set in the scenario overrides the other inherited from defaults
            g_inh, p_inh = "tracking_gains" in inherited, "tracking_poles" in inherited
            if g_inh != p_inh:
                has_g, has_p = p_inh, g_inh
            else:
                raise (at / "tracking_poles").error(
                    "give tracking_gains or tracking_poles, not both (the poles determine the gains)"
                )
        if not (has_g or has_p):
            raise (at / "tracking_gains").error(
                "missing required field for architecture: three-level; expected the gains of eq. (12), "
                "constant term first, e.g. tracking_gains: [40, 70, 50, 12], or the poles of the tracking "
                "loops, e.g. tracking_poles: [-2, -2, -3, -3]"
            )
        if has_g:
            kw["tracking_gains"] = _v_tracking(at / "tracking_gains", m["tracking_gains"])
        else:
            kw["tracking_poles"] = _v_tracking_poles(at / "tracking_poles", m["tracking_poles"])
        kw["xi_d0"] = _v_xi_d0(at / "xi_d0", m.get("xi_d0"))
    kw["auxiliary"] = _v_auxiliary(at / "auxiliary", m.get("auxiliary"))
    kw["x0"] = _vector(at / "x0", m["x0"], form="a list of numbers (the extended start state)")
    kw["t_span"] = _v_t_span(at / "t_span", m["t_span"])
    kw["plan"] = _v_plan(at / "plan", m["plan"])
    kw["noise"] = _v_noise(at / "noise", m.get("noise"))
    noc = m.get("noise_on_compensator")
    kw["noise_on_compensator"] = False if noc is None else _bool(at / "noise_on_compensator", noc)
    d = m.get("disturbance")
    kw["disturbance"] = (
        None if d is None else _vector(at / "disturbance", d, form="a list of numbers (one per plant input)")
    )
    kw["robust"] = _v_robust(at / "robust", m.get("robust"))
    kw["obstacles"] = _v_obstacles(at / "obstacles", m.get("obstacles"))
    kw["solver"] = _v_solver(at / "solver", m.get("solver"))
    return Scenario(**kw)
