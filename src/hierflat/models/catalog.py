"""Other systems from the literature, written as hierflat models.

* :func:`flexible_joint` — Spong's single-link flexible-joint robot (SISO,
  relative degree 4, static feedback linearizable).
* :func:`unicycle` — the kinematic unicycle with flat outputs (x, y); static
  linearization fails, one integrator on the forward speed makes it
  linearizable (the classic dynamic extension).
* :func:`pvtol` — the planar vertical take-off and landing aircraft of Hauser,
  Sastry and Meyer (1992).  With ε = 0 it is the planar quadrotor and needs the
  thrust prolonged twice; with ε ≠ 0 the outputs (x, y) leave unstable zero
  dynamics and the model is *not* linearizable with them, but its flat outputs
  (``outputs="flat"``) are, after an input transformation.
* :func:`car_trailer` — a car pulling one trailer (Rouchon et al. 1993); the
  trailer's position is flat, after the trailer's speed replaces the car's.

It also holds the **model registry**: the names a scenario file may use in
``model:`` and ``design_model:``.  These are the shipped models
(:data:`SHIPPED_MODELS`), the functions registered from Python with
:func:`register_model`, and those installed packages declare in the
entry-point group ``hierflat.models``.  A scenario file is data: it can only
name a registered model, never import code of its own choosing (the
``module:function`` form needs an explicit opt-in, see
:func:`hierflat.scenario.load_scenarios`).
"""

from __future__ import annotations

import importlib
import re
from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import TypeVar

import sympy as sp

from ..systems import ControlAffineSystem

__all__ = [
    "flexible_joint",
    "unicycle",
    "pvtol",
    "car_trailer",
    "car_trailers",
    "bicycle",
    "maglev",
    "planar_arm",
    "hovercraft",
    "SHIPPED_MODELS",
    "ENTRY_POINT_GROUP",
    "register_model",
    "registered_models",
    "get_model",
]

#: Models shipped with hierflat: scenario name -> "module:function" inside hierflat.models.
SHIPPED_MODELS: Mapping[str, str] = MappingProxyType(
    {
        "quadrotor.full": "hierflat.models.quadrotor:full_model",
        "quadrotor.simplified": "hierflat.models.quadrotor:simplified_model",
        "unicycle": "hierflat.models.catalog:unicycle",
        "pvtol": "hierflat.models.catalog:pvtol",
        "flexible_joint": "hierflat.models.catalog:flexible_joint",
        "car_trailer": "hierflat.models.catalog:car_trailer",
        "car_trailers": "hierflat.models.catalog:car_trailers",
        "bicycle": "hierflat.models.catalog:bicycle",
        "maglev": "hierflat.models.catalog:maglev",
        "planar_arm": "hierflat.models.catalog:planar_arm",
        "hovercraft": "hierflat.models.catalog:hovercraft",
    }
)

#: Entry-point group in which installed packages declare models (name = "package.module:function").
ENTRY_POINT_GROUP = "hierflat.models"

_MODEL_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*(?:[.-][A-Za-z0-9_]+)*$")

# The registration table of this process: names -> functions registered with register_model.  It only
# grows (a name cannot be re-bound to another function without replace=True), so a name that resolves
# once keeps resolving to the same function.
_REGISTERED: dict[str, Callable[..., ControlAffineSystem]] = {}

_F = TypeVar("_F", bound=Callable[..., ControlAffineSystem])


def register_model(name: str, function: _F | None = None, *, replace: bool = False):
    """Register a model function under a name that scenario files can use (``model: name``).

    Use it as a decorator, or call it with the function::

        @hierflat.models.register_model("maglev")
        def maglev(mass: float = 0.05) -> ControlAffineSystem: ...

        register_model("maglev", maglev)

    The function must return a :class:`~hierflat.systems.ControlAffineSystem`;
    a scenario's ``model_params`` are passed to it as keyword arguments.
    Register the model in the process that loads the scenarios (worker
    processes of a sweep import the module that defines it, so put the
    decorator in an importable module), or declare it as an entry point in
    the group ``hierflat.models`` of an installed package.

    Parameters
    ----------
    name : str
        Letters, digits and ``_``, parts joined by ``.`` or ``-`` (``"lab.maglev"``).
        The names of shipped models are reserved.
    function : callable, optional
        The model function; omitted, a decorator is returned.
    replace : bool
        Re-bind a name already registered to another function (default: refuse).

    Returns
    -------
    callable
        The function (unchanged), or a decorator when ``function`` is omitted.

    Raises
    ------
    ValueError
        For a malformed or reserved name, or a name already bound to another function.
    TypeError
        When ``function`` is not callable.

    Examples
    --------
    >>> import sympy as sp
    >>> from hierflat import ControlAffineSystem
    >>> @register_model("doc.double_integrator", replace=True)
    ... def double_integrator():
    ...     x, v, u = sp.symbols("x v u")
    ...     return ControlAffineSystem([x, v], [u], [v, 0], [0, 1], [x], name="double integrator")
    >>> get_model("doc.double_integrator")().n
    2
    """
    if not isinstance(name, str) or not _MODEL_NAME_RE.match(name):
        raise ValueError(
            f"model name {name!r} is not accepted: use letters, digits and '_', parts joined by '.' or '-' "
            f"(e.g. 'lab.maglev')"
        )
    if name in SHIPPED_MODELS:
        raise ValueError(f"{name!r} is the name of a shipped model; register yours under another name")

    def decorate(fn: _F) -> _F:
        if not callable(fn):
            raise TypeError(f"register_model({name!r}) needs a function returning a ControlAffineSystem, got {fn!r}")
        old = _REGISTERED.get(name)
        if old is not None and old is not fn and not replace:
            raise ValueError(
                f"model name {name!r} is already registered (to {_describe(old)}); choose another name or pass "
                f"replace=True"
            )
        _REGISTERED[name] = fn
        return fn

    return decorate if function is None else decorate(function)


def _describe(fn) -> str:
    return f"{getattr(fn, '__module__', '?')}.{getattr(fn, '__qualname__', repr(fn))}"


def _entry_points() -> dict:
    from importlib.metadata import entry_points

    try:
        eps = entry_points(group=ENTRY_POINT_GROUP)
    except Exception:  # pragma: no cover - a broken installed distribution must not break hierflat
        return {}
    return {ep.name: ep for ep in eps}


def registered_models() -> Mapping[str, str]:
    """Every model name a scenario may use, with where its function comes from (read-only).

    Shipped models first, then those registered with :func:`register_model`,
    then entry points of the group ``hierflat.models`` (not loaded here).

    Examples
    --------
    >>> registered_models()["pvtol"]
    'hierflat.models.catalog:pvtol'
    """
    out: dict[str, str] = dict(SHIPPED_MODELS)
    for k, fn in _REGISTERED.items():
        out.setdefault(k, _describe(fn))
    for k, ep in _entry_points().items():
        out.setdefault(k, f"{ep.value} (entry point)")
    return MappingProxyType(out)


def get_model(name: str) -> Callable[..., ControlAffineSystem]:
    """The function of a registered model name (shipped, registered, or entry point).

    Raises
    ------
    KeyError
        When no model has this name; the message lists the known names and
        says how to register one.

    Examples
    --------
    >>> get_model("unicycle")().name
    'unicycle'
    """
    target = SHIPPED_MODELS.get(name)
    if target is not None:
        mod, fn = target.split(":")
        return getattr(importlib.import_module(mod), fn)
    if name in _REGISTERED:
        return _REGISTERED[name]
    ep = _entry_points().get(name) if isinstance(name, str) else None
    if ep is not None:
        fn = ep.load()
        if not callable(fn):
            raise KeyError(f"entry point {name!r} of group {ENTRY_POINT_GROUP!r} ({ep.value}) is not callable")
        return fn
    raise KeyError(
        f"no model named {name!r}; known: {', '.join(registered_models())}. Register yours with "
        f"@hierflat.models.register_model({name!r}) (or an entry point in the group {ENTRY_POINT_GROUP!r})"
    )


def flexible_joint(
    inertia_link: float = 1.0,
    inertia_motor: float = 0.5,
    stiffness: float = 10.0,
    mgl: float = 2.0,
) -> ControlAffineSystem:
    """Single-link flexible-joint robot (Spong 1987).

    ``I q̈1 + MgL sin q1 + k (q1 − q2) = 0``, ``J q̈2 − k (q1 − q2) = u``,
    output the link angle ``q1`` (relative degree 4 = n).
    """
    q1, q1d, q2, q2d, u = sp.symbols("q1 q1_dot q2 q2_dot u", real=True)
    I, J, k, mgl_ = sp.symbols("I J k MgL", positive=True)
    f = [q1d, -(mgl_ * sp.sin(q1) + k * (q1 - q2)) / I, q2d, k * (q1 - q2) / J]
    g = [0, 0, 0, 1 / J]
    return ControlAffineSystem(
        states=[q1, q1d, q2, q2d],
        inputs=[u],
        f=f,
        g=g,
        outputs=[q1],
        params={I: inertia_link, J: inertia_motor, k: stiffness, mgl_: mgl},
        name="flexible joint",
        units={"q1": "rad", "q1_dot": "rad/s", "q2": "rad", "q2_dot": "rad/s", "u": "N·m"},
    )


def unicycle() -> ControlAffineSystem:
    """Kinematic unicycle ``ẋ = v cos θ, ẏ = v sin θ, θ̇ = ω`` with outputs (x, y)."""
    x, y, th, v, om = sp.symbols("x y theta v omega", real=True)
    return ControlAffineSystem(
        states=[x, y, th],
        inputs=[v, om],
        f=[0, 0, 0],
        g=[[sp.cos(th), 0], [sp.sin(th), 0], [0, 1]],
        outputs=[x, y],
        name="unicycle",
        units={"x": "m", "y": "m", "theta": "rad", "v": "m/s", "omega": "rad/s"},
    )


def pvtol(epsilon: float = 0.0, gravity: float = 1.0, outputs: str = "xy") -> ControlAffineSystem:
    """Planar VTOL aircraft (Hauser, Sastry & Meyer 1992).

    ``ẍ = −u1 sin θ + ε u2 cos θ``, ``ÿ = u1 cos θ + ε u2 sin θ − g``, ``θ̈ = u2``.

    Parameters
    ----------
    epsilon : float
        Coupling of the rolling moment into the lateral force.
    gravity : float
        g (the model is normalised: hover takes u1 = g).
    outputs : {"xy", "flat"}
        ``"xy"``: the position (x, y), flat only for ε = 0 (with ε ≠ 0 it leaves unstable zero dynamics);
        ``"flat"``: the flat outputs (x − ε sin θ, y + ε cos θ) (Martin, Devasia & Paden 1996), the centre
        of oscillation, named ``x_c, y_c``, which :func:`~hierflat.linearization.feedback_linearize`
        linearizes with ``prolong="auto"`` for every ε (an input transformation, then the new thrust input
        prolonged twice).
    """
    if outputs not in ("xy", "flat"):
        raise ValueError(f"outputs must be 'xy' (the position) or 'flat' (x − ε sin θ, y + ε cos θ), got {outputs!r}")
    x, y, th, xd, yd, thd = sp.symbols("x y theta x_dot y_dot theta_dot", real=True)
    u1, u2 = sp.symbols("u1 u2", real=True)
    eps, g = sp.symbols("epsilon g", real=True)
    f = [xd, yd, thd, 0, -g, 0]
    G = [
        [0, 0],
        [0, 0],
        [0, 0],
        [-sp.sin(th), eps * sp.cos(th)],
        [sp.cos(th), eps * sp.sin(th)],
        [0, 1],
    ]
    flat = outputs == "flat"
    return ControlAffineSystem(
        states=[x, y, th, xd, yd, thd],
        inputs=[u1, u2],
        f=f,
        g=G,
        outputs=[x - eps * sp.sin(th), y + eps * sp.cos(th)] if flat else [x, y],
        params={eps: epsilon, g: gravity},
        name=f"PVTOL (epsilon={epsilon:g}{', flat outputs' if flat else ''})",
        output_names=("x_c", "y_c") if flat else None,
    )


def car_trailer(trailer_length: float = 1.0) -> ControlAffineSystem:
    """A car pulling one trailer, hitched at the car's rear axle (Rouchon, Fliess, Lévine & Martin 1993).

    States: the trailer's axle midpoint ``(x1, y1)``, the car's heading θ0 and the trailer's θ1; inputs the
    car's speed ``v`` and turn rate ``ω``::

        ẋ1 = v cos(θ0 − θ1) cos θ1,   ẏ1 = v cos(θ0 − θ1) sin θ1,   θ̇0 = ω,   θ̇1 = (v / d1) sin(θ0 − θ1).

    The trailer's position ``(x1, y1)`` is a flat output.  Prolonging the car's speed does not linearize it;
    the trailer's speed ``v cos(θ0 − θ1)`` does (an input transformation that
    :func:`~hierflat.linearization.feedback_linearize` finds with ``prolong="auto"``), singular where the
    trailer stands still or the hitch angle is ±90°.
    """
    x1, y1, t0, t1 = sp.symbols("x1 y1 theta0 theta1", real=True)
    v, om = sp.symbols("v omega", real=True)
    d1 = sp.Symbol("d1", positive=True)
    hitch = sp.cos(t0 - t1)
    return ControlAffineSystem(
        states=[x1, y1, t0, t1],
        inputs=[v, om],
        f=[0, 0, 0, 0],
        g=[[hitch * sp.cos(t1), 0], [hitch * sp.sin(t1), 0], [0, 1], [sp.sin(t0 - t1) / d1, 0]],
        outputs=[x1, y1],
        params={d1: trailer_length},
        name="car with one trailer",
        units={"x1": "m", "y1": "m", "theta0": "rad", "theta1": "rad", "v": "m/s", "omega": "rad/s"},
    )


def car_trailers(lengths=(1.0, 1.0)) -> ControlAffineSystem:
    """A car pulling n trailers, each hitched at the axle of the one before (Rouchon et al. 1993).

    States: the last trailer's axle midpoint ``(x_n, y_n)`` and the headings θ0 (the car), …, θn; inputs the
    car's speed ``v`` and turn rate ``ω``.  With ``v_0 = v`` and ``v_i = v_{i−1} cos(θ_{i−1} − θ_i)`` (the
    speed of trailer i)::

        θ̇0 = ω,   θ̇_i = (v_{i−1} / d_i) sin(θ_{i−1} − θ_i),   ẋ_n = v_n cos θ_n,   ẏ_n = v_n sin θ_n.

    The last trailer's position is a flat output; ``prolong="auto"`` linearizes it after scaling the speed to
    the last trailer's, ``v_n``, and prolonging that n + 1 times.

    Parameters
    ----------
    lengths : sequence of float
        The hitch lengths d_1, …, d_n (m), n ≥ 1.
    """
    lengths = [float(d) for d in lengths]
    if not lengths or not all(d > 0 for d in lengths):
        raise ValueError(f"lengths must be one or more positive hitch lengths (m), got {lengths!r}")
    n = len(lengths)
    xn, yn = sp.symbols(f"x{n} y{n}", real=True)
    th = sp.symbols(" ".join(f"theta{i}" for i in range(n + 1)), real=True)
    d = sp.symbols(" ".join(f"d{i}" for i in range(1, n + 1)), positive=True)
    d = d if isinstance(d, tuple) else (d,)
    v, om = sp.symbols("v omega", real=True)
    speed = [sp.Integer(1)]  # v_i / v
    for i in range(1, n + 1):
        speed.append(speed[-1] * sp.cos(th[i - 1] - th[i]))
    g = [[speed[n] * sp.cos(th[n]), 0], [speed[n] * sp.sin(th[n]), 0], [0, 1]]
    g += [[speed[i - 1] * sp.sin(th[i - 1] - th[i]) / d[i - 1], 0] for i in range(1, n + 1)]
    return ControlAffineSystem(
        states=[xn, yn, *th],
        inputs=[v, om],
        f=[0] * (n + 3),
        g=g,
        outputs=[xn, yn],
        params=dict(zip(d, lengths)),
        name=f"car with {n} trailer{'s' if n > 1 else ''}",
        units={f"x{n}": "m", f"y{n}": "m", **{f"theta{i}": "rad" for i in range(n + 1)}, "v": "m/s", "omega": "rad/s"},
    )


def bicycle(wheelbase: float = 2.5) -> ControlAffineSystem:
    """The kinematic bicycle about its rear axle, with the steering angle as a state (Rajamani 2012, §2.2).

    ``ẋ = v cos θ, ẏ = v sin θ, θ̇ = (v / L) tan δ, δ̇ = ω``: inputs the speed ``v`` (m/s) and the steering rate
    ``ω`` (rad/s); states the rear axle's position (m), the heading θ and the steering angle δ (rad).  The
    rear axle's position ``(x, y)`` is a flat output; prolonging the speed twice linearizes it, singular
    where the car stands still (the model itself is undefined at ``cos δ = 0``, the wheel at 90°).
    """
    x, y, th, de = sp.symbols("x y theta delta", real=True)
    v, om = sp.symbols("v omega", real=True)
    L = sp.Symbol("L", positive=True)
    return ControlAffineSystem(
        states=[x, y, th, de],
        inputs=[v, om],
        f=[0, 0, 0, 0],
        g=[[sp.cos(th), 0], [sp.sin(th), 0], [sp.tan(de) / L, 0], [0, 1]],
        outputs=[x, y],
        params={L: wheelbase},
        name="kinematic bicycle",
        units={"x": "m", "y": "m", "theta": "rad", "delta": "rad", "v": "m/s", "omega": "rad/s"},
    )


def maglev(mass: float = 0.05, coil: float = 1e-4, resistance: float = 10.0, inductance: float = 0.5,
           gravity: float = 9.81) -> ControlAffineSystem:  # fmt: skip
    """A steel ball levitated under an electromagnet (Khalil, *Nonlinear Systems*, 3rd ed., Exercise 1.18).

    States: the gap ``p`` below the magnet (m, p > 0), the ball's velocity ``p_dot`` (m/s) and the coil current
    ``i`` (A); input the coil voltage ``u`` (V)::

        ṗ = p_dot,   p̈ = g − (c / m) i² / p²,   i̇ = (u − R i) / L0.

    The gap is a flat output of relative degree 3 (static feedback linearizable), singular where the current
    vanishes (the magnet then exerts no force to steer with).
    """
    p, pd, i = sp.symbols("p p_dot i", real=True)
    u = sp.Symbol("u", real=True)
    m, c, R, L0, g = sp.symbols("m c R L0 g", positive=True)
    return ControlAffineSystem(
        states=[p, pd, i],
        inputs=[u],
        f=[pd, g - c / m * i**2 / p**2, -R * i / L0],
        g=[[0], [0], [1 / L0]],
        outputs=[p],
        params={m: mass, c: coil, R: resistance, L0: inductance, g: gravity},
        name="magnetic levitation",
        units={"p": "m", "p_dot": "m/s", "i": "A", "u": "V"},
    )


def planar_arm(m1: float = 1.0, m2: float = 1.0, l1: float = 1.0, l2: float = 1.0, gravity: float = 9.81
               ) -> ControlAffineSystem:  # fmt: skip
    """A two-link planar arm with point masses at the link ends (Spong, Hutchinson & Vidyasagar 2006, §7.4).

    States the joint angles ``q1, q2`` (rad) and rates; inputs the joint torques ``tau1, tau2`` (N·m);
    outputs the joint angles.  ``M(q) q̈ + C(q, q̇) q̇ + G(q) = τ`` with M invertible everywhere: static feedback
    linearizable (computed torque), its singular set empty.
    """
    q1, q2, q1d, q2d = sp.symbols("q1 q2 q1_dot q2_dot", real=True)
    t1, t2 = sp.symbols("tau1 tau2", real=True)
    a1, a2, b1, b2, g = sp.symbols("m1 m2 l1 l2 g", positive=True)
    c2 = sp.cos(q2)
    M = sp.Matrix(
        [
            [(a1 + a2) * b1**2 + a2 * b2**2 + 2 * a2 * b1 * b2 * c2, a2 * b2**2 + a2 * b1 * b2 * c2],
            [a2 * b2**2 + a2 * b1 * b2 * c2, a2 * b2**2],
        ]
    )
    h = a2 * b1 * b2 * sp.sin(q2)
    Cqd = sp.Matrix([-h * (2 * q1d * q2d + q2d**2), h * q1d**2])
    G = sp.Matrix(
        [
            (a1 + a2) * g * b1 * sp.cos(q1) + a2 * g * b2 * sp.cos(q1 + q2),
            a2 * g * b2 * sp.cos(q1 + q2),
        ]
    )
    Minv = M.inv().applyfunc(sp.simplify)
    acc = (-Minv * (Cqd + G)).applyfunc(sp.simplify)
    return ControlAffineSystem(
        states=[q1, q2, q1d, q2d],
        inputs=[t1, t2],
        f=[q1d, q2d, acc[0], acc[1]],
        g=[[0, 0], [0, 0], [Minv[0, 0], Minv[0, 1]], [Minv[1, 0], Minv[1, 1]]],
        outputs=[q1, q2],
        params={a1: m1, a2: m2, b1: l1, b2: l2, g: gravity},
        name="two-link planar arm",
        units={"q1": "rad", "q2": "rad", "q1_dot": "rad/s", "q2_dot": "rad/s", "tau1": "N·m", "tau2": "N·m"},
    )


def hovercraft() -> ControlAffineSystem:
    """A planar hovercraft with one thruster along its axis and a turning moment (Sira-Ramírez 2002).

    ``ẍ = u1 cos θ, ÿ = u1 sin θ, θ̈ = u2`` (unit mass and inertia): the planar rigid body with a body-fixed
    force through its centre.  The position ``(x, y)`` is a flat output; prolonging the thrust twice
    linearizes it, singular where the thrust vanishes.
    """
    x, y, th, xd, yd, thd = sp.symbols("x y theta x_dot y_dot theta_dot", real=True)
    u1, u2 = sp.symbols("u1 u2", real=True)
    return ControlAffineSystem(
        states=[x, y, th, xd, yd, thd],
        inputs=[u1, u2],
        f=[xd, yd, thd, 0, 0, 0],
        g=[[0, 0], [0, 0], [0, 0], [sp.cos(th), 0], [sp.sin(th), 0], [0, 1]],
        outputs=[x, y],
        name="hovercraft",
        units={"x": "m", "y": "m", "theta": "rad", "x_dot": "m/s", "y_dot": "m/s", "theta_dot": "rad/s"},
    )
