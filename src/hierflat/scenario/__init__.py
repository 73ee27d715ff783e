"""Scenarios as data: a YAML file describes a plant, a hierarchy and a run.

A scenario file holds ``defaults:`` (deep-merged into every scenario) and
``scenarios:`` (a mapping name -> scenario)::

    defaults:
      model: quadrotor.full            # the plant (Section IV, eq. 13)
      design_model: quadrotor.simplified
      prolong: {w1: 2}
      outputs: [x, y, z]
      x0: [1.5, 2.5, 3.5, 0, 0.02, 0, 0.01, 0.01, 0.03, 0, 0, 0.1, 10, 0.1]
      t_span: [0, 20]
      plan: {kind: straight_line, z0: [1, 2, 3], zf: [5, 7, 8]}
    scenarios:
      two_level:
        architecture: two-level
        decay: 3
        K: {per_chain: [-3.129, -1.678, -0.3294, -0.025], scale: 1.0e3}

Every field is validated when the file is loaded; errors name the field path
and the expected form (``scenarios.two_level.decay: expected a positive
number, got 'three'``), and unknown fields get a did-you-mean suggestion.
The shipped file ``paper_quadrotor`` (``hierflat/scenarios/paper_quadrotor.yaml``)
holds the paper's two scenarios, commented field by field.

Fields of a scenario
--------------------
model, design_model
    A registered model name: a shipped one (see :data:`MODELS`), one registered
    from Python with :func:`hierflat.models.register_model`, or an entry point of
    the group ``hierflat.models``.  ``"package.module:function"`` (a function that
    returns a :class:`~hierflat.systems.ControlAffineSystem`) is accepted only
    with an explicit opt-in (``load_scenarios(..., allow_import=True)``,
    ``hierflat run --allow-import``), and never for the standard library,
    builtins or private modules: a scenario file is data and cannot choose
    code to run.  ``design_model`` (the model the controller is designed on)
    defaults to ``model``.
model_params, design_params
    Keyword arguments of the model functions (``{L: 3.0, g: 9.81}``); the
    design model gets ``model_params`` unless ``design_params`` is given.
prolong
    ``{input: integrators}``, ``"auto"`` or null (static), as for
    :func:`~hierflat.linearization.feedback_linearize`.
architecture
    ``two-level`` (Fig. 1) or ``three-level`` (Fig. 2).
outputs
    Flat outputs in the abstraction (default: the leading outputs that the
    plan's dimension covers, the controllers' rule).
decay, K, R, region
    λ of eq. (3); K: ``synthesize`` (default), ``{per_chain: [...], scale: s}``
    (the same gains on every abstracted chain, block diagonal, the paper's
    form) or a full matrix; R: ``auto`` (default: ``zero_lag`` where it exists,
    else ``min_gamma``), ``min_gamma`` (eq. 6, the paper's choice, which leaves
    a steady lag behind a moving plan), ``zero_lag``, a number (times the
    identity) or a matrix; ``region``: ``[centre, radius]``
    of the pole disk used when K is synthesized.
tracking_gains, tracking_poles, xi_d0
    Three-level only: the gains of eq. (12) (constant term first; one list for
    every chain, a list per chain, or a mapping output -> list), or instead
    the closed-loop poles of each tracking loop (same shapes; numbers or
    complex numbers written as text, ``"-2+1j"``, in conjugate pairs, all with
    negative real part), and the flat reference's start: ``measured``,
    ``{T_of: [state]}`` or a flat state.  Gains that look listed in reverse
    order (the reversed list places the poles far closer together) are
    refused; the report prints the poles the gains give.
auxiliary
    ``{output: {gains: [...], reference: r}}`` for flat outputs outside the
    abstraction (default: the paper's yaw PD, reference 0).
x0, t_span
    Extended start state (compensator states appended) and ``[t0, tf]``.
plan
    ``{kind: straight_line, z0, zf}``, ``{kind: polynomial_from_states, xf, ...}``
    or ``{kind: constrained, xf, constraints: [{bounds: w1, lo, hi}, {tilt: 0.3}], ...}``;
    ``t0``, ``tf`` default to ``t_span``.
noise, noise_on_compensator, disturbance
    ``{kind: constant, value}``, ``{kind: uniform, magnitude, rate, seed}``,
    ``{kind: gaussian, std, rate, seed}``, the kind of a model registered with
    :func:`hierflat.noise.register_noise` with its parameters, or null; a
    constant input disturbance.
robust
    ``{region: {state: [lower, upper], ...}, noise_bound: number}``: also compute the run's certified bound
    on the true plant (:func:`hierflat.robust.mismatch_bound`: a plant that differs from ``design_model``,
    and the noise's own bound, or ``noise_bound``), valid while the state stays in the region; the JSON
    record and the report say whether it held and whether the run stayed in the region.
solver
    ``{method, rtol, atol, t_eval, max_step, divergence_limit}`` of
    :func:`~hierflat.simulation.simulate`.

File limits: at most 1 MiB of UTF-8 text, nested at most 32 levels deep, and
no YAML anchors or aliases (``&name``, ``*name``: a 400-byte file of nested
aliases expands into gigabytes); put shared settings under ``defaults``.

Merging: ``defaults`` and a scenario are merged key by key, recursively for
mappings; a mapping with a ``kind`` (plan, noise) is replaced, not merged,
when the scenario changes its kind; ``null`` means "the default".  Fields
that only apply to the three-level architecture (``tracking_gains``,
``tracking_poles``, ``xi_d0``) may sit in ``defaults``: two-level scenarios ignore them there,
but refuse them when set in the scenario itself.

Examples
--------
>>> from hierflat.scenario import load_scenarios
>>> scen = load_scenarios("paper_quadrotor")
>>> sorted(scen)
['three_level', 'two_level']
>>> res = scen["two_level"].build().run()            # doctest: +SKIP
>>> res.ok, res.bound_held                           # doctest: +SKIP
(True, True)
"""

from __future__ import annotations

from .builder import BuiltScenario
from .command_line import add_allow_import_argument, add_run_arguments, cli_run
from .command_line import scenario_error_fix as scenario_error_fix
from .errors import ScenarioError
from .fields import _FIELDS as _FIELDS  # the former private name of SCENARIO_FIELDS
from .fields import MODELS, SCENARIO_FIELDS, THREE_LEVEL_FIELDS, to_scenario_data
from .fields import _as_data as _as_data  # the former private name of to_scenario_data
from .loader import load_scenarios, shipped_scenarios
from .model_refs import LIBRARIES_REFUSED as LIBRARIES_REFUSED
from .runner import run_file
from .schema import Scenario
from .yaml_reader import MAX_DEPTH, MAX_FILE_BYTES, read_yaml

__all__ = [
    "MODELS",
    "SCENARIO_FIELDS",
    "THREE_LEVEL_FIELDS",
    "to_scenario_data",
    "Scenario",
    "BuiltScenario",
    "ScenarioError",
    "load_scenarios",
    "shipped_scenarios",
    "run_file",
    "add_run_arguments",
    "add_allow_import_argument",
    "cli_run",
    "read_yaml",
    "MAX_FILE_BYTES",
    "MAX_DEPTH",
]
