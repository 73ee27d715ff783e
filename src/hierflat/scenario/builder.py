"""Building a scenario: plant, linearization, abstraction, simulation function, plan and controller."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, MutableMapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .._frozen import FrozenMap, ReadOnlyArrays
from ..abstraction import Abstraction, abstract
from ..controllers import ChainLayout, ThreeLevelController, TrackingLoop, TwoLevelController
from ..linearization import Linearization, feedback_linearize
from ..noise import noise_class
from ..simfunction import SimulationFunction, simulation_function
from ..simulation import Result, simulate
from ..systems import ControlAffineSystem, LinearSystem
from .errors import _At, _blame, _Source, _suggest
from .fields import _noise_object, _pole
from .model_refs import _call_model
from .values import _key, _params_key

if TYPE_CHECKING:
    from .schema import Scenario


def _cached(cache: MutableMapping, key: tuple, make: Callable[[], Any]):
    if key in cache:
        return cache[key]
    value = make()
    cache[key] = value
    return value


def _resolve_outputs(sc: Scenario, at: _At, lin: Linearization) -> tuple[str, ...]:
    names = tuple(lin.system.output_names)
    plan_out = sc.plan.get("outputs")
    if sc.outputs is not None and plan_out is not None and tuple(plan_out) != sc.outputs:
        raise (at / "plan" / "outputs").error(
            f"plans outputs {list(plan_out)} but the abstraction has outputs {list(sc.outputs)}; "
            f"they must agree (drop plan.outputs to use outputs)"
        )
    if sc.outputs is not None:
        chosen, where = sc.outputs, at / "outputs"
    elif plan_out is not None:
        chosen, where = tuple(plan_out), at / "plan" / "outputs"
    elif sc.plan["kind"] == "straight_line":
        p = len(sc.plan["z0"])
        if p > len(names):
            raise (at / "plan" / "z0").error(
                f"has {p} components but {lin.system.name} has only {len(names)} flat outputs {list(names)}"
            )
        return names[:p]  # the controllers' default: the leading outputs
    else:
        return names
    for i, o in enumerate(chosen):
        if o not in names:
            raise (where / i).error(
                f"{o!r} is not a flat output; {_suggest(o, names)}the flat outputs are {list(names)}"
            )
    return tuple(chosen)


def _build_K(sc: Scenario, at: _At, degrees: Sequence[int], n: int, m: int):
    if sc.K == "synthesize":
        return None
    if isinstance(sc.K, Mapping):
        gains = np.asarray(sc.K["per_chain"], dtype=float)
        if len(set(degrees)) != 1 or gains.size != degrees[0]:
            raise (at / "K" / "per_chain").error(
                f"has {gains.size} gains, but the abstracted chains have relative degrees {list(degrees)}; "
                f"per_chain needs chains of one length and one gain per state of a chain (else give a full "
                f"{m} x {n} matrix)"
            )
        Kb = sc.K["scale"] * gains
        return np.kron(np.eye(m), Kb[None, :])
    K = np.array(sc.K, dtype=float)
    if K.shape != (m, n):
        raise (at / "K").error(
            f"must be a {m} x {n} matrix (abstracted inputs x states), got {K.shape[0]} x {K.shape[1]}"
        )
    return K


def _build_R(sc: Scenario, at: _At, m: int, k: int):
    if isinstance(sc.R, str):
        return sc.R
    if isinstance(sc.R, float):
        return sc.R * np.eye(m, k)
    R = np.array(sc.R, dtype=float)
    if R.shape != (m, k):
        raise (at / "R").error(
            f"must be a {m} x {k} matrix (inputs x abstract inputs), got {R.shape[0]} x {R.shape[1]}"
        )
    return R


def _build_plan(sc: Scenario, at: _At, lin: Linearization, outputs: tuple[str, ...], layout: ChainLayout):
    from .. import planning

    p = sc.plan
    pat = at / "plan"
    t0 = sc.t_span[0] if p["t0"] is None else p["t0"]
    tf = sc.t_span[1] if p["tf"] is None else p["tf"]
    kind = p["kind"]
    with _blame(pat):
        if kind in ("straight_line", "reach_avoid"):  # (reach_avoid: replaced once the controller exists)
            if len(p["z0"]) != len(outputs):
                raise (pat / "z0").error(
                    f"has {len(p['z0'])} components for the {len(outputs)} abstracted outputs {list(outputs)}"
                )
            plan = planning.straight_line(p["z0"], p["zf"], t0, tf, names=outputs, hold=p["hold"])
        else:
            x0 = sc.x0 if p["x0"] is None else p["x0"]
            if kind == "polynomial_from_states":
                plan = planning.polynomial_from_states(lin, x0, p["xf"], t0, tf, outputs=outputs, hold=p["hold"])
            else:
                fixed = p["fixed"]
                if fixed is None:  # outputs outside the abstraction: held at their auxiliary reference
                    aux = sc.auxiliary or {}
                    fixed = {
                        layout.names[i]: float(aux[layout.names[i]]["reference"]) if layout.names[i] in aux else 0.0
                        for i in layout.auxiliary
                    }
                cons = []
                for c in p["constraints"]:
                    if "bounds" in c:
                        cons.append(planning.bounds_constraint(c["bounds"], c["lo"], c["hi"]))
                    else:
                        cons.append(
                            planning.tilt_constraint(c["tilt"], **{k: c[k] for k in ("pitch", "roll") if k in c})
                        )
                plan = planning.constrained(
                    lin,
                    x0,
                    p["xf"],
                    t0,
                    tf,
                    outputs=outputs,
                    fixed=dict(fixed),
                    constraints=cons,
                    singular_margin=p["singular_margin"],
                    grid=p["grid"],
                    degree=p["degree"],
                    tolerance=p["tolerance"],
                    max_iter=p["max_iter"],
                    hold=p["hold"],
                )
    if not plan.covers(sc.t_span):
        raise pat.error(
            f"the plan covers [{plan.t0:g}, {plan.tf:g}] but t_span is [{sc.t_span[0]:g}, {sc.t_span[1]:g}]; "
            f"drop plan.t0/plan.tf (they default to t_span), set hold: true, or shorten t_span"
        )
    return plan


def _shape(spec):
    from .. import planning

    data = {k: v for k, v in spec.items() if k != "kind"}
    return {"box": planning.Box, "ball": planning.Ball, "polytope": planning.Polytope}[spec["kind"]](**data)


def _workspace(sc: Scenario, at: _At, outputs: tuple[str, ...]):
    """The scenario's obstacles in a workspace: the reach-avoid plan's bounds, else an unbounded box."""
    from .. import planning

    obs = tuple(_shape(o) for o in (sc.obstacles or ()))
    for i, o in enumerate(obs):
        if o.dim != len(outputs):
            raise (at / "obstacles" / i).error(
                f"is {o.dim}-D; the abstracted outputs {list(outputs)} are {len(outputs)}-D"
            )
    if sc.plan["kind"] == "reach_avoid":
        lo, hi = sc.plan["workspace"]["lower"], sc.plan["workspace"]["upper"]
    else:
        lo, hi = (-1e12,) * len(outputs), (1e12,) * len(outputs)
    with _blame(at / "plan" / "workspace"):
        return planning.Workspace(lo, hi, obstacles=obs, names=outputs)


def _reach_avoid_plan(sc: Scenario, at: _At, ws, controller, x0, outputs):
    from .. import planning

    p = sc.plan
    t0 = sc.t_span[0] if p["t0"] is None else p["t0"]
    tf = sc.t_span[1] if p["tf"] is None else p["tf"]
    kw = {}
    if p["bound"] == "design":
        kw["bound"] = controller.simulation_function
        if p["start_value"] is not None:
            kw["start_value"] = p["start_value"]
        else:
            kw["xi0"] = controller.bound_start(x0, controller.initial_state(x0))
    else:
        kw["bound"] = p["bound"]
    vias = [planning.Via(_shape(v["region"]), window=v["window"]) for v in p["via"]]
    with _blame(at / "plan"):
        return planning.reach_avoid(
            ws, p["z0"], p["zf"], t0, tf, via=vias, max_speed=p["max_speed"], start_velocity=p["start_velocity"],
            goal_velocity=p["goal_velocity"], names=outputs, hold=p["hold"], cells=p["cells"], **kw,
        )  # fmt: skip


def _build_auxiliary(sc: Scenario, at: _At, layout: ChainLayout):
    if sc.auxiliary is None:
        return None
    loops = {}
    for name, spec in sc.auxiliary.items():
        a = at / "auxiliary" / name
        if name not in layout.names:
            raise a.error(
                f"{name!r} is not a flat output; {_suggest(name, layout.names)}"
                f"the flat outputs are {list(layout.names)}"
            )
        i = layout.names.index(name)
        if i in layout.abstracted:
            raise a.error(f"{name!r} is in the abstraction (outputs); auxiliary loops are for the other flat outputs")
        if len(spec["gains"]) != layout.degrees[i]:
            raise (a / "gains").error(
                f"has {len(spec['gains'])} gains, but the chain of {name!r} has relative degree "
                f"{layout.degrees[i]}: give {layout.degrees[i]} gains, constant term first"
            )
        loops[name] = TrackingLoop(gains=spec["gains"], reference=spec["reference"])
    return loops


def _tracking_gains(sc: Scenario, at: _At, layout: ChainLayout) -> dict[str, Any]:
    """Keyword arguments of ThreeLevelController: ``tracking_gains=`` or ``tracking_poles=``, checked per chain."""
    field_ = "tracking_gains" if sc.tracking_poles is None else "tracking_poles"
    word = "gains" if field_ == "tracking_gains" else "poles"
    a = at / field_
    names = [layout.names[i] for i in layout.abstracted]
    degs = [layout.degrees[i] for i in layout.abstracted]
    tg = getattr(sc, field_)
    if isinstance(tg, Mapping):
        for k in tg:
            if k not in names:
                raise (a / k).error(
                    f"is not an abstracted output; {_suggest(k, names)}the abstracted outputs are {names}"
                )
        missing = [n for n in names if n not in tg]
        if missing:
            raise a.error(f"has no {word} for abstracted outputs {missing}")
        per = [(a / n, tg[n]) for n in names]
    elif tg and isinstance(tg[0], tuple):
        if len(tg) != len(names):
            raise a.error(f"has {len(tg)} {word[:-1]} lists for the {len(names)} abstracted outputs {names}")
        per = [(a / i, g) for i, g in enumerate(tg)]
    else:
        per = [(a, tg)] * len(names)
    for (where, g), r, nm in zip(per, degs, names):
        if len(g) != r:
            raise where.error(f"has {len(g)} {word}, but the chain of {nm!r} has relative degree {r}: give {r} {word}")
    if word == "gains":
        return {"tracking_gains": tg if not isinstance(tg, Mapping) else dict(tg)}
    poles = {nm: [_pole(where, z) for z in g] for (where, g), nm in zip(per, names)}
    return {"tracking_poles": poles}


def _check_noise_lengths(sc: Scenario, at: _At, measured: int) -> None:
    """Every per-state parameter of the noise model (its declared ``size``/``offset`` parameters, its
    ``magnitude_parameter`` first) has one entry per measured state when it is given as a sequence."""
    cls = noise_class(sc.noise["kind"])
    per_state = [p.name for p in cls.parameters if p.form in ("size", "offset")]
    per_state.sort(key=lambda name: name != cls.magnitude_parameter)
    for name in per_state:
        val = sc.noise.get(name)
        if isinstance(val, (tuple, list)) and len(val) != measured:
            raise (at / "noise" / name).error(
                f"has {len(val)} entries; expected one number or one per measured state ({measured}: the plant "
                f"states{' and the compensator states' if sc.noise_on_compensator else ''})"
            )


def _build(sc: Scenario, cache: MutableMapping | None) -> BuiltScenario:
    t_start = time.perf_counter()
    if cache is None:
        cache = {}
    elif not isinstance(cache, MutableMapping):
        raise TypeError(f"cache must be a dict (or None), got {type(cache).__name__}")
    at = _At(("scenarios", sc.name), _Source(sc.source, {}))

    plant = _cached(
        cache,
        ("model", sc.model, _params_key(sc.model_params)),
        lambda: _call_model(at / "model", sc.model, sc.model_params, at / "model_params", sc.allow_import),
    )
    dparams_at = at / ("model_params" if sc.design_params is None else "design_params")
    dname = sc.design_model_name
    design = _cached(
        cache,
        ("model", dname, _params_key(sc.design_parameters)),
        lambda: _call_model(at / "design_model", dname, sc.design_parameters, dparams_at, sc.allow_import),
    )
    prolong = sc.prolong if not isinstance(sc.prolong, Mapping) else dict(sc.prolong)
    pkey = sc.prolong if not isinstance(sc.prolong, Mapping) else _params_key(sc.prolong)

    def linearize():
        with _blame(at / "prolong", f"linearizing {design.name}"):
            return feedback_linearize(design, prolong=prolong)

    lin = _cached(cache, ("linearization", dname, _params_key(sc.design_parameters), pkey), linearize)

    outputs = _resolve_outputs(sc, at, lin)
    idx = [lin.system.output_names.index(o) for o in outputs]
    degrees = tuple(lin.relative_degrees[i] for i in idx)
    with _blame(at / "outputs"):
        layout = ChainLayout.of(lin, list(outputs), sum(degrees))
        linear_system = layout.brunovsky()
        ab = abstract(linear_system)
    K = _build_K(sc, at, degrees, linear_system.n, linear_system.m)
    R = _build_R(sc, at, linear_system.m, ab.k)

    def synthesize():
        with _blame(at / "decay", "simulation function (Lemma 1)"):
            return simulation_function(linear_system, ab, decay=sc.decay, K=K, R=R, region=sc.region)

    sf_key = ("simulation_function", degrees, sc.decay, _key(sc.K), _key(sc.R), sc.region)
    sf = _cached(cache, sf_key, synthesize)

    x0 = np.array(sc.x0, dtype=float)
    if x0.size != lin.n:
        ext = list(lin.extended_system.state_names)
        extra = (
            f" (the {lin.system.n} plant states, then the compensator states {list(lin.compensator_states)} "
            f"of the prolongation {dict(lin.prolongation)})"
            if lin.compensator_states
            else ""
        )
        raise (at / "x0").error(f"has {x0.size} components; expected {lin.n}{extra}: {ext}")
    if bool(lin.is_singular(x0)):
        raise (at / "x0").error(
            f"the start state is on the singular set of the design's input map (singular where "
            f"{lin.singular_condition}); move x0 off it"
        )
    plan = _build_plan(sc, at, lin, outputs, layout)
    aux = _build_auxiliary(sc, at, layout)
    with _blame(at / "architecture"):
        if sc.architecture == "two-level":
            controller = TwoLevelController(lin, sf, plan, outputs=list(outputs), auxiliary=aux)
        else:
            tracking = _tracking_gains(sc, at, layout)
            if isinstance(sc.xi_d0, Mapping):
                xs = np.array(sc.xi_d0["T_of"], dtype=float)
                if xs.size != lin.n:
                    raise (at / "xi_d0" / "T_of").error(
                        f"has {xs.size} components; expected the {lin.n} extended states "
                        f"{list(lin.extended_system.state_names)}"
                    )
                with _blame(at / "xi_d0" / "T_of"):
                    xi_d0 = lin.T(xs)
            elif isinstance(sc.xi_d0, tuple):
                xi_d0 = np.array(sc.xi_d0, dtype=float)
                if xi_d0.size not in (lin.n, linear_system.n):
                    raise (at / "xi_d0").error(
                        f"has {xi_d0.size} components; expected {linear_system.n} (the abstracted chains) or "
                        f"{lin.n} (the whole flat state)"
                    )
            else:
                xi_d0 = "measured"
            with _blame(at / next(iter(tracking))):
                controller = ThreeLevelController(
                    lin, sf, plan, outputs=list(outputs), auxiliary=aux, xi_d0=xi_d0, **tracking
                )

    workspace = None
    certified = None
    if sc.obstacles is not None or sc.plan["kind"] == "reach_avoid":
        workspace = _workspace(sc, at, outputs)
    if sc.plan["kind"] == "reach_avoid":
        certified = _reach_avoid_plan(sc, at, workspace, controller, x0, outputs)
        controller = controller.with_plan(certified)
        plan = certified.plan
    measured = plant.n + (lin.n - lin.system.n if sc.noise_on_compensator else 0)
    noise = _noise_object(sc.noise)
    if sc.noise is not None:
        _check_noise_lengths(sc, at, measured)
    dist = None
    if sc.disturbance is not None:
        if len(sc.disturbance) != plant.m:
            raise (at / "disturbance").error(
                f"has {len(sc.disturbance)} entries; expected one per plant input {list(plant.input_names)}"
            )
        dist = np.array(sc.disturbance, dtype=float)
    s = sc.solver
    kwargs = FrozenMap(
        {
            "t_eval": s["t_eval"],
            "method": s["method"],
            "rtol": s["rtol"],
            "atol": s["atol"],
            "noise": noise,
            "noise_on_compensator": sc.noise_on_compensator,
            "disturbance": dist,
            "divergence_limit": s["divergence_limit"],
            "max_step": math.inf if s["max_step"] is None else s["max_step"],
        }
    )
    x0.setflags(write=False)
    return BuiltScenario(
        scenario=sc,
        plant=plant,
        design_model=design,
        linearization=lin,
        layout=layout,
        linear_system=linear_system,
        abstraction=ab,
        simulation_function=sf,
        plan=plan,
        controller=controller,
        workspace=workspace,
        reach_avoid=certified,
        x0=x0,
        t_span=sc.t_span,
        simulate_kwargs=kwargs,
        build_time=time.perf_counter() - t_start,
    )


@dataclass(frozen=True, eq=False)
class BuiltScenario(ReadOnlyArrays):
    """Everything a scenario describes, constructed: run it with :meth:`run`.

    Attributes
    ----------
    scenario : Scenario
    plant : ControlAffineSystem
        The true plant (``model``).
    design_model : ControlAffineSystem
        The model the controller is designed on.
    linearization : Linearization
        Of the design model (T, a, b).
    layout : ChainLayout
        Which flat outputs are abstracted and where their chains sit.
    linear_system : LinearSystem
        Σ1: the Brunovsky system of the abstracted chains.
    abstraction : Abstraction
        Σ2 (Theorem 3).
    simulation_function : SimulationFunction
        M, K, R, λ, γ (Lemma 1, Theorem 2).
    plan : Plan
    controller : TwoLevelController or ThreeLevelController
    workspace : Workspace or None
        The ``obstacles`` (and the reach-avoid plan's workspace) in the abstracted outputs' space.
    reach_avoid : ReachAvoidPlan or None
        The certified plan of ``plan: {kind: reach_avoid}`` (its clearance and margin).
    x0 : ndarray
        Extended start state (read-only).
    t_span : (float, float)
    simulate_kwargs : Mapping
        Keyword arguments of :func:`~hierflat.simulation.simulate`.
    build_time : float
        Seconds :meth:`Scenario.build` took.
    """

    scenario: Scenario
    plant: ControlAffineSystem
    design_model: ControlAffineSystem
    linearization: Linearization
    layout: ChainLayout
    linear_system: LinearSystem
    abstraction: Abstraction
    simulation_function: SimulationFunction
    plan: Any
    controller: TwoLevelController | ThreeLevelController
    workspace: Any
    reach_avoid: Any
    x0: np.ndarray
    t_span: tuple[float, float]
    simulate_kwargs: Mapping[str, Any]
    build_time: float = 0.0

    def run(self, **overrides: Any) -> Result:
        """Simulate: ``simulate(plant, controller, x0, t_span, **simulate_kwargs)``.

        Parameters
        ----------
        **overrides
            Replace ``x0``, ``t_span`` or any keyword of
            :func:`~hierflat.simulation.simulate` (``noise=ConstantBias(0.1)``,
            ``method="DOP853"``, ``t_eval=201``, ...) for this run only.

        Returns
        -------
        Result

        Examples
        --------
        >>> built = load_scenarios("paper_quadrotor")["two_level"].build()   # doctest: +SKIP
        >>> built.run(method="RK45", t_eval=201).ok                          # doctest: +SKIP
        True
        """
        allowed = ("x0", "t_span", *self.simulate_kwargs)
        for k in overrides:
            if k not in allowed:
                raise TypeError(
                    f"run() got an unknown option {k!r}; {_suggest(k, allowed)}options: {', '.join(allowed)}"
                )
        kw = dict(self.simulate_kwargs)
        kw.update(overrides)
        x0 = kw.pop("x0", self.x0)
        t_span = kw.pop("t_span", self.t_span)
        return simulate(self.plant, self.controller, x0, t_span, **kw)
