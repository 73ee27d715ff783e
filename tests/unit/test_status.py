"""Statuses that cannot mislead (issue 9): one bound_held rule, integrator failure apart from
divergence, the singular-set crossing located, solver options and noise checked, memory bounded."""

import copy
import math

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import RK45
from scipy.linalg import expm
from scipy.optimize import brentq

import hierflat.simulation as simulation
from hierflat.controllers import TwoLevelController
from hierflat.engine import RunSpec, simulate_batch
from hierflat.linearization import feedback_linearize
from hierflat.models import catalog, quadrotor
from hierflat.noise import ConstantBias, GaussianNoise, UniformNoise, noise_schedule
from hierflat.planning import straight_line
from hierflat.sim import compiled_backend, scipy_backend
from hierflat.sim.kernels import _module_source
from hierflat.simfunction import simulation_function
from hierflat.simulation import simulate
from hierflat.status import ENGINE_CODES, Status, bound_held, check_solver_options
from hierflat.systems import ControlAffineSystem, LinearSystem

ENGINES = ("compiled", "RK45")


@pytest.fixture(scope="module")
def uni():
    """The unicycle with its speed prolonged (singular where v = 0) and a λ = 1 simulation function."""
    lin = feedback_linearize(catalog.unicycle(), prolong="auto")
    sys4 = LinearSystem.brunovsky([2, 2])
    sf = simulation_function(sys4, decay=1.0)
    return lin, sys4, sf


def _ctl(uni, goal):
    lin, _, sf = uni
    return TwoLevelController(lin, sf, straight_line([0.0, 0.0], goal, 0.0, 10.0))


# --------------------------------------------------------------------------- one status table, one rule
def test_the_status_table_is_one_table():
    assert [s.value for s in Status] == ["ok", "diverged", "singular", "integrator_failed"]
    assert Status.OK == "ok" and Status.DIVERGED == "diverged" and Status.SINGULAR == "singular"
    assert simulation.Status is Status  # the old import path is the same enum
    assert {ENGINE_CODES[c][0] for c in (3, 5)} == {Status.INTEGRATOR_FAILED}  # not divergence
    assert ENGINE_CODES[2][0] is Status.DIVERGED and ENGINE_CODES[4][0] is Status.SINGULAR


def test_bound_held_is_true_only_for_finished_runs():
    assert bound_held(Status.OK, 0.5, 1.0) is True
    assert bound_held("ok", 1.5, 1.0) is False
    assert bound_held("ok", math.nan, 1.0) is False  # no output
    for st in ("diverged", "singular", "integrator_failed", Status.SINGULAR):
        assert bound_held(st, 0.5, 1.0) is False
    held = bound_held([Status.OK, Status.DIVERGED, Status.OK], [0.1, 0.1, 2.0], [1.0, 1.0, 1.0])
    np.testing.assert_array_equal(held, [True, False, False])


# --------------------------------------------------------------------------- the singular set
def _analytic_crossing(uni, ctl, x0):
    """When v = ẋ reaches 0 for a run along the x axis (θ = 0, y = 0 stay exact): the closed loop
    ξ' = Aξ + B(Rv + Qz + K(ξ − Pz)), z' = Fz + Gv with a constant v is linear, solved by expm."""
    lin, sys4, sf = uni
    ab = sf.abstraction
    plan = ctl.plan
    n, p, k = sys4.n, ab.p, ab.k
    v = np.linalg.pinv(ab.G) @ (plan.v(0.0) - ab.F @ plan.z(0.0))
    M = np.zeros((n + p + k, n + p + k))
    M[:n, :n] = sys4.A + sys4.B @ sf.K
    M[:n, n : n + p] = sys4.B @ (ab.Q - sf.K @ ab.P)
    M[:n, n + p :] = sys4.B @ sf.R
    M[n : n + p, n : n + p] = ab.F
    M[n : n + p, n + p :] = ab.G
    X0 = np.concatenate([lin.T(x0), plan.z(0.0), v])
    assert lin.T(x0)[1] == x0[3]  # ξ_2 = ẋ = v cos θ = v on the axis
    return brentq(lambda t: (expm(M * t) @ X0)[1], 1e-3, 5.0, xtol=1e-14)


@pytest.mark.parametrize("method", ENGINES)
@pytest.mark.parametrize("t_eval", [None, 7, "fine"])
def test_a_crossing_is_located_and_the_trajectory_ends_at_it(uni, method, t_eval):
    """The issue's 'stops at 1.11 instead of 1.0 and keeps an impossible state': the plan reverses, the
    speed v must pass 0 (the singular set); the run stops at the crossing, not a step after it."""
    ctl = _ctl(uni, [-6.0, 0.0])
    x0 = np.array([0.0, 0.0, 0.0, 1.0])
    tc = _analytic_crossing(uni, ctl, x0)
    te = np.linspace(0.0, 10.0, 1001) if t_eval == "fine" else t_eval
    res = simulate(catalog.unicycle(), ctl, x0, (0.0, 10.0), method=method, t_eval=te)
    assert res.status is Status.SINGULAR
    assert res.t_stop == pytest.approx(tc, abs=1e-8)  # to the integrator's tolerance (rtol 1e-8)
    assert res.t[-1] == res.t_stop  # the kept trajectory ends at the crossing ...
    assert np.all(res.t <= tc + 1e-8) and np.all(np.diff(res.t) > 0)  # ... and nothing after it
    v = res.state("v")
    assert abs(v[-1]) < 1e-8 and np.all(v[:-1] > 0)  # no state past the singular set
    assert np.all(np.isnan(res.w_ext[-1])) and np.all(np.isfinite(res.w_ext[:-1]))  # undefined there
    assert "crossed the singular set" in res.message and "v = 0" in res.message
    # the error stayed below the bound until then, yet a run that stopped never holds its bound
    assert res.max_output_error <= res.bound
    assert res.bound_held is False


def test_batch_locates_the_same_crossing_and_never_holds_a_stopped_run(uni):
    ctl = _ctl(uni, [-6.0, 0.0])
    plant = catalog.unicycle()
    x0 = np.array([0.0, 0.0, 0.0, 1.0])
    out = simulate_batch(plant, [RunSpec(ctl, x0), RunSpec(ctl, [0.0, 0.0, 0.0, 0.0])], (0.0, 10.0))
    res = simulate(plant, ctl, x0, (0.0, 10.0), method="compiled")
    assert out.status[0] is Status.SINGULAR and out.t_stop[0] == res.t_stop and out.t_final[0] == res.t[-1]
    np.testing.assert_allclose(out.x_final[0], res.x[-1], atol=1e-12)
    assert out.message[0] == res.message
    assert out.max_output_error[0] <= out.bound[0] and not out.bound_held[0]
    # stopped at t = 0 on the singular set: no bound held either
    assert out.status[1] is Status.SINGULAR and out.t_stop[1] == 0.0 and not out.bound_held[1]
    assert "start state is on the singular set" in out.message[1]


# --------------------------------------------------------------------------- divergence, integrator failure
@pytest.mark.parametrize("method", ENGINES)
def test_divergence_names_the_state_and_its_value(uni, method):
    ctl = _ctl(uni, [6.0, 0.0])
    res = simulate(catalog.unicycle(), ctl, [0.0, 0.5, 0.0, 1.0], (0.0, 10.0), method=method, divergence_limit=3.0)
    assert res.status is Status.DIVERGED and 0 < res.t_stop < 10
    value = float(res.message.split("state x = ")[1].split()[0])
    assert value >= 3.0 and "left |x| < divergence_limit = 3" in res.message
    assert res.bound_held is False


def test_too_many_steps_is_an_integrator_failure_not_divergence(uni, monkeypatch):
    # 1.5e6 steps at max_step: refused up front by simulate; bypass that check to reach the engine's own
    # limit, which still guards runs whose tolerances (not max_step) force more than MAX_STEPS steps
    monkeypatch.setattr(simulation, "check_step_budget", lambda *a: None)
    monkeypatch.setattr(compiled_backend, "check_step_budget", lambda *a: None)
    ctl = _ctl(uni, [6.0, 0.0])
    res = simulate(catalog.unicycle(), ctl, [0.0, 0.0, 0.0, 1.0], (0.0, 0.15), method="compiled", max_step=1e-7)
    assert res.status is Status.INTEGRATOR_FAILED and res.t_stop < 0.15
    assert "too many steps" in res.message and "max_step" in res.message and "diverged" not in res.message
    assert res.bound_held is False


def test_scipy_step_limit_is_an_integrator_failure(uni, monkeypatch):
    monkeypatch.setattr(scipy_backend, "MAX_STEPS", 50)
    ctl = _ctl(uni, [6.0, 0.0])
    res = simulate(catalog.unicycle(), ctl, [0.0, 0.0, 0.0, 1.0], (0.0, 1.0), method="RK45", max_step=1e-3)
    assert res.status is Status.INTEGRATOR_FAILED and 0 < res.t_stop <= 0.05 + 1e-12
    assert "more than 50" in res.message and not res.bound_held


class _UnderflowRK45(RK45):
    """RK45 that, past t = 0.05, fails as scipy's does when its step size underflows."""

    def _step_impl(self):
        if self.t > 0.05:
            return False, self.TOO_SMALL_STEP
        return super()._step_impl()


def test_scipy_step_underflow_is_an_integrator_failure(uni):
    ctl = _ctl(uni, [6.0, 0.0])
    res = simulate(catalog.unicycle(), ctl, [0.0, 0.0, 0.0, 1.0], (0.0, 1.0), method=_UnderflowRK45)
    assert res.status is Status.INTEGRATOR_FAILED
    assert "step size fell below machine precision" in res.message and "rtol" in res.message
    assert "diverged" not in res.message and not res.bound_held


# --------------------------------------------------------------------------- solver options
BAD_OPTIONS = [
    (dict(rtol=1.0), r"rtol = 1.0 is outside .* <= rtol <= 0.01"),
    (dict(rtol=5.0), r"rtol = 5.0 is outside"),
    (dict(rtol=1e-20), r"rtol = 1e-20 is outside .*double precision"),
    (dict(rtol=-1e-3), r"rtol = -0.001 is outside .*positive"),
    (dict(rtol=0.0), r"rtol = 0.0 is outside"),
    (dict(rtol=math.nan), r"rtol is NaN"),
    (dict(atol=0.0), r"atol = 0.0 is outside 0 < atol <= 0.01: an absolute tolerance of 0"),
    (dict(atol=-1e-9), r"atol = -1e-09 is outside 0 < atol <= 0.01"),
    (dict(atol=math.inf), r"atol = inf is outside 0 < atol <= 0.01: so loose"),
    (dict(atol=1e300), r"atol = 1e\+300 is outside 0 < atol <= 0.01: .*typical values are 1e-8 to 1e-12"),
    (dict(atol=1.0), r"atol = 1.0 is outside 0 < atol <= 0.01: .*decide the status"),
    (dict(atol=0.1), r"atol = 0.1 is outside 0 < atol <= 0.01"),
    (
        dict(max_step=1e-12),
        r"max_step = 1e-12 over t_span \(length 1\) needs at least 1e\+12 steps, more than "
        r"the integrator's limit of 1000000 steps.*raise max_step to at least 1e-06",
    ),
    (dict(atol=math.nan), r"atol is NaN"),
    (dict(max_step=0.0), r"max_step = 0.0 must be > 0"),
    (dict(max_step=-1.0), r"max_step = -1.0 must be > 0"),
    (dict(max_step=math.nan), r"max_step is NaN"),
    (dict(divergence_limit=0.0), r"divergence_limit = 0.0 must satisfy 0 < divergence_limit <= 1e\+150"),
    (dict(divergence_limit=math.nan), r"divergence_limit is NaN"),
    (dict(divergence_limit=math.inf), r"divergence_limit = inf must satisfy"),
]


@pytest.mark.parametrize("method", ["auto", "compiled", "RK45", "batch"])
@pytest.mark.parametrize("kw, match", BAD_OPTIONS, ids=[str(k) for k, _ in BAD_OPTIONS])
def test_solver_options_that_cannot_work_are_refused(uni, method, kw, match):
    ctl = _ctl(uni, [6.0, 0.0])
    x0 = [0.0, 0.0, 0.0, 1.0]
    with pytest.raises(ValueError, match=match):
        if method == "batch":
            simulate_batch(catalog.unicycle(), [RunSpec(ctl, x0)], (0.0, 1.0), **kw)
        else:
            simulate(catalog.unicycle(), ctl, x0, (0.0, 1.0), method=method, **kw)


def test_solver_option_types_and_limits():
    with pytest.raises(TypeError, match="rtol must be a real number"):
        check_solver_options("1e-8", 1e-10)
    with pytest.raises(TypeError, match="atol must be a real number"):
        check_solver_options(1e-8, True)
    opts = check_solver_options(1e-8, 1e-10, None, 1e6)
    assert opts.max_step == math.inf and opts.rtol == 1e-8
    assert check_solver_options(1e-2, 1e-10).rtol == 1e-2  # the loosest accepted
    assert check_solver_options(1e-8, 1e-2).atol == 1e-2  # the loosest accepted
    with pytest.raises(ValueError, match="atol = 0.010000001 is outside"):
        check_solver_options(1e-8, 0.010000001)


def test_the_step_budget_counts_the_longest_noise_segment(uni):
    ctl = _ctl(uni, [6.0, 0.0])
    x0 = [0.0, 0.0, 0.0, 1.0]
    simulation.check_step_budget(1.0, 1e-6)  # exactly MAX_STEPS steps: accepted
    # 2e6 steps over the horizon, but the noise resamples every 0.1 s: 5e5 steps per segment, accepted
    res = simulate(
        catalog.unicycle(),
        ctl,
        x0,
        (0.0, 0.4),
        method="compiled",
        max_step=2e-7,
        t_eval=3,
        noise=UniformNoise(1e-6, rate=10.0, seed=1),
    )
    assert res.ok and res.t[-1] == 0.4
    with pytest.raises(ValueError, match="over the longest noise segment .*needs at least 2e\\+06 steps"):
        simulate(
            catalog.unicycle(),
            ctl,
            x0,
            (0.0, 1.0),
            method="RK45",
            max_step=1e-7,
            noise=UniformNoise(1e-6, rate=5.0, seed=1),
        )


@pytest.mark.parametrize("method", ENGINES)
def test_max_step_none_means_no_limit(uni, method):
    ctl = _ctl(uni, [6.0, 0.0])
    a = simulate(catalog.unicycle(), ctl, [0.0, 0.2, 0.0, 1.0], (0.0, 2.0), method=method, max_step=None, t_eval=5)
    b = simulate(catalog.unicycle(), ctl, [0.0, 0.2, 0.0, 1.0], (0.0, 2.0), method=method, t_eval=5)
    assert a.ok and a.bound_held
    np.testing.assert_array_equal(a.x, b.x)


@pytest.mark.parametrize("method", ["compiled", "RK45", "batch"])
@pytest.mark.parametrize(
    "x0, span, match",
    [
        ([0.0, 0.0, 0.0, 1e300], (0.0, 1.0), r"x0 starts outside the divergence limit: v \(x0\[3\]\) = 1e\+300"),
        ([0.0, math.nan, 0.0, 1.0], (0.0, 1.0), r"x0 has non-finite entries: y \(x0\[1\]\)"),
        ([0.0, 0.0, 0.0, 1.0], (0.0, math.nan), "t_span must be finite with tf > t0"),
        ([0.0, 0.0, 0.0, 1.0], (1.0, 0.5), "t_span must be finite with tf > t0"),
        ([[0.0, 0.0, 0.3, 1.0]], (0.0, 1.0), r"x0 has shape \(1, 4\); give it as a 1-D array of the 4 initial"),
        (np.zeros((4, 1)), (0.0, 1.0), r"x0 has shape \(4, 1\)"),
    ],
)
def test_start_states_and_spans_that_cannot_work_are_refused(uni, method, x0, span, match):
    ctl = _ctl(uni, [6.0, 0.0])
    with pytest.raises(ValueError, match=match):
        if method == "batch":
            simulate_batch(catalog.unicycle(), [RunSpec(ctl, x0)], span)
        else:
            simulate(catalog.unicycle(), ctl, x0, span, method=method)


def test_quadrotor_refuses_bad_options_on_both_paths(quad_design, paper_sf3):
    ctl = TwoLevelController(quad_design, paper_sf3, straight_line([1, 2, 3], [5, 7, 8], 0.0, 20.0))
    plant = quadrotor.full_model()
    x0 = quadrotor.PAPER_XE0.copy()
    for method in ENGINES:
        with pytest.raises(ValueError, match="rtol = 1.0 is outside"):
            simulate(plant, ctl, x0, (0.0, 20.0), method=method, rtol=1.0)
        with pytest.raises(ValueError, match="atol = 0.0"):
            simulate(plant, ctl, x0, (0.0, 20.0), method=method, atol=0.0)
        big = x0.copy()
        big[0] = 1e300
        with pytest.raises(ValueError, match=r"x0 starts outside the divergence limit: x \(x0\[0\]\)"):
            simulate(plant, ctl, big, (0.0, 20.0), method=method)
        with pytest.raises(ValueError, match="t_eval must be finite"):
            simulate(plant, ctl, x0, (0.0, 20.0), method=method, t_eval=[0.0, math.nan, 1.0])


# --------------------------------------------------------------------------- noise and memory
@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: UniformNoise(-0.1), "UniformNoise.magnitude must be >= 0"),
        (lambda: UniformNoise([0.1, -0.1]), "UniformNoise.magnitude must be >= 0"),
        (lambda: GaussianNoise(-0.02), "GaussianNoise.std must be >= 0"),
        (lambda: UniformNoise(math.nan), "UniformNoise.magnitude must be finite"),
        (lambda: GaussianNoise(math.inf), "GaussianNoise.std must be finite"),
        (lambda: ConstantBias(math.nan), "ConstantBias.value must be finite"),
        (lambda: UniformNoise(0.1, rate=0.0), "UniformNoise.rate must be a positive, finite"),
        (lambda: GaussianNoise(0.1, rate=math.inf), "GaussianNoise.rate must be a positive, finite"),
        (lambda: UniformNoise(0.1, rate=math.nan), "UniformNoise.rate must be a positive, finite"),
        (lambda: UniformNoise(0.1, seed=-1), "UniformNoise.seed must be an integer >= 0"),
    ],
)
def test_noise_magnitudes_are_checked_in_the_api(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_a_constant_bias_may_be_negative():
    _, off = noise_schedule(ConstantBias(-0.1), 3, 0.0, 1.0)
    np.testing.assert_array_equal(off, [[-0.1, -0.1, -0.1]])
    assert UniformNoise(0.0).magnitude == 0.0  # zero noise is a valid size


def test_output_grids_and_noise_rates_beyond_the_memory_limit_are_refused(uni):
    ctl = _ctl(uni, [6.0, 0.0])
    plant = catalog.unicycle()
    x0 = [0.0, 0.0, 0.0, 1.0]
    with pytest.raises(ValueError, match=r"output grid of 10000000000 times .* would need .* GiB.*fewer output times"):
        simulate(plant, ctl, x0, (0.0, 1.0), t_eval=10**10)
    with pytest.raises(ValueError, match=r"UniformNoise sampled at 1e\+10 Hz .*lower the rate"):
        simulate(plant, ctl, x0, (0.0, 1.0), noise=UniformNoise(0.01, rate=1e10))
    with pytest.raises(ValueError, match=r"noise schedules of 2 runs .*smaller batches"):
        runs = [RunSpec(ctl, x0, noise=UniformNoise(0.01, rate=1e3))] * 2
        simulate_batch(plant, runs, (0.0, 1.0), memory_limit=2e4)
    # the limit is one keyword: a grid that fits the default is refused under a small limit
    with pytest.raises(ValueError, match=r"more than the memory limit of 1000 bytes"):
        simulate(plant, ctl, x0, (0.0, 1.0), t_eval=11, memory_limit=1000)
    assert simulate(plant, ctl, x0, (0.0, 1.0), t_eval=11).t.size == 11


# --------------------------------------------------------------------------- summary: what dominates the bound
@pytest.mark.parametrize(
    "x0, term",
    [([0.0, 0.0, 0.0, 0.6], "gamma"), ([0.0, 2.0, 0.0, 0.6], "initial")],
    ids=["on the plan: gamma of the plan's speed", "far off: V at the start"],
)
def test_summary_says_what_dominates_the_bound_and_how_the_error_compares(uni, x0, term):
    lin, _, sf = uni
    ctl = _ctl(uni, [6.0, 0.0])
    res = simulate(catalog.unicycle(), ctl, x0, (0.0, 10.0))
    assert res.ok
    v0 = float(sf.value(ctl.plan.z(0.0), lin.T(np.array(x0))))
    g = float(sf.gamma(np.linalg.norm(ctl.plan.v(0.0))))
    assert res.bound_initial == pytest.approx(v0, rel=1e-12) and res.bound_gamma == pytest.approx(g, rel=1e-9)
    assert res.bound == max(res.bound_initial, res.bound_gamma)
    assert res.bound_term == term == ("initial" if v0 > g else "gamma")
    text = res.summary()
    assert ("dominated by V(z0, xi0)" if term == "initial" else "dominated by gamma(||v||inf)") in text
    final = text.split("final ||y - eta|| = ")[1]
    assert float(final.split(" = ")[0]) == pytest.approx(res.final_output_error, rel=1e-3)
    pct = float(final.split(" = ")[1].split("%")[0])
    assert pct == pytest.approx(100 * res.final_output_error / res.bound, rel=1e-2)


def test_summary_of_a_stopped_run_says_the_bound_did_not_hold(uni):
    res = simulate(catalog.unicycle(), _ctl(uni, [-6.0, 0.0]), [0.0, 0.0, 0.0, 1.0], (0.0, 10.0))
    assert "held: False (a run that stopped early never holds its bound)" in res.summary()


# --------------------------------------------------------------------------- names in generated code
def test_a_model_name_with_a_newline_stays_in_a_comment(uni, tmp_path):
    """Names are validated by ControlAffineSystem; the generator escapes them anyway."""
    lin, _, sf = uni
    ctl = _ctl(uni, [6.0, 0.0])
    marker = tmp_path / "ran"
    evil = f"uni\nopen({str(marker)!r}, 'w').close()\n#"
    design = copy.copy(lin.system)
    object.__setattr__(design, "name", evil)  # bypass the constructor's check, as a pickled object could
    lin_evil = copy.copy(lin)
    object.__setattr__(lin_evil, "system", design)
    src, _ = _module_source(lin_evil, catalog.unicycle(), ctl.describe(), sf.abstraction.p)
    hits = [ln for ln in src.splitlines() if "close()" in ln]
    assert hits and all(ln.lstrip().startswith("#") for ln in hits)
    exec(compile(src.split("import math", 1)[0], "<header>", "exec"), {})  # the header is comments only
    assert not marker.exists()


def test_a_noise_sample_that_throws_the_measured_state_across_is_a_crossing_at_that_instant(uni):
    """The measured speed changes sign at a sample instant (a new noise draw): both engines stop there."""
    ctl = _ctl(uni, [6.0, 0.0])
    plant = catalog.unicycle()
    x0 = [0.0, 0.0, 0.0, 0.1]
    nz = UniformNoise(0.3, rate=10.0, seed=0)
    breaks, off = noise_schedule(nz, 4, 0.0, 10.0, np.array([True] * 4))
    kw = dict(noise=nz, noise_on_compensator=True)
    runs = [simulate(plant, ctl, x0, (0.0, 10.0), method=m, **kw) for m in ENGINES]
    out = simulate_batch(plant, [RunSpec(ctl, x0, noise=nz)], (0.0, 10.0), noise_on_compensator=True)
    for res in runs:
        assert res.status is Status.SINGULAR and res.t_stop == breaks[1] and res.t[-1] == breaks[1]
        v = res.state("v")
        assert np.all((v[:-1] + off[0, 3]) * (x0[3] + off[0, 3]) > 0)  # measured v kept its sign until then
        assert (v[-1] + off[1, 3]) * (x0[3] + off[0, 3]) < 0  # and the draw at t = 0.1 flips it
        assert not res.bound_held
    assert out.status[0] is Status.SINGULAR and out.t_stop[0] == breaks[1] and not out.bound_held[0]


@pytest.mark.parametrize("method", ["compiled", "RK45", "batch"])
@pytest.mark.parametrize(
    "t_eval, exc, match",
    [
        (2.5, TypeError, r"t_eval = 2.5 is a single float: give a count of output times as an integer"),
        (5.0, TypeError, r"t_eval = 5.0 is a single float"),
        (np.array(0.5), TypeError, r"t_eval = array\(0.5\) is a single ndarray"),
        (True, TypeError, "not a bool"),
        (np.zeros((2, 2)), ValueError, r"t_eval has shape \(2, 2\); give the output times as a 1-D array"),
    ],
)
def test_output_times_must_be_an_integer_count_or_a_1d_array(uni, method, t_eval, exc, match):
    ctl = _ctl(uni, [6.0, 0.0])
    x0 = [0.0, 0.0, 0.0, 1.0]
    with pytest.raises(exc, match=match):
        if method == "batch":
            simulate_batch(catalog.unicycle(), [RunSpec(ctl, x0)], (0.0, 1.0), t_eval=t_eval)
        else:
            simulate(catalog.unicycle(), ctl, x0, (0.0, 1.0), method=method, t_eval=t_eval)


@pytest.mark.parametrize("t_eval", [np.int32(3), 3, [0.0, 0.5, 1.0]])
def test_integer_counts_and_1d_times_are_accepted(uni, t_eval):
    res = simulate(catalog.unicycle(), _ctl(uni, [6.0, 0.0]), [0.0, 0.0, 0.0, 1.0], (0.0, 1.0), t_eval=t_eval)
    np.testing.assert_array_equal(res.t, [0.0, 0.5, 1.0])


def test_a_model_without_a_real_value_on_the_path_is_a_status_not_a_type_error():
    p, u = sp.symbols("p u", real=True)
    plant = ControlAffineSystem(states=[p], inputs=[u], f=[sp.cbrt(p)], g=[1], outputs=[p])
    lin = feedback_linearize(plant)
    sf = simulation_function(lin.linear_system, decay=1.0)
    ctl = TwoLevelController(lin, sf, straight_line([1.0], [-1.0], 0.0, 2.0))
    res = simulate(plant, ctl, [1.0], (0.0, 2.0), method="RK45")
    assert res.status is Status.DIVERGED and 0 < res.t_stop < 2 and not res.bound_held
    assert res.t[-1] <= res.t_stop and np.all(np.isfinite(res.x))
    assert "has no real value" in res.message
    assert "left the model's domain" in res.message and "complex" in res.message
    # the state named in the message is where cbrt(p) stops being real: p < 0
    p_bad = float(res.message.split("state p = ")[1].split(",")[0])
    assert p_bad < 0 <= res.x[-1, 0]


@pytest.mark.parametrize("method", ["compiled", "RK45"])
def test_a_trial_stage_outside_the_domain_is_retried_not_called_divergence(method):
    """cbrt(p) with a plan from p = 1 to −1 over 2 s: the model stops being real only at t ≈ 1 (p = 0).

    A large trial step earlier evaluates a stage at p < 0; both engines retry it with a smaller step
    (as the compiled engine does for a stage on the singular set) instead of stopping at t ≈ 0.11.
    """
    p, u = sp.symbols("p u", real=True)
    plant = ControlAffineSystem(states=[p], inputs=[u], f=[sp.cbrt(p)], g=[1], outputs=[p])
    lin = feedback_linearize(plant)
    sf = simulation_function(lin.linear_system, decay=1.0)
    down = simulate(plant, TwoLevelController(lin, sf, straight_line([1.0], [-1.0], 0.0, 2.0)), [1.0], (0.0, 2.0),
                    method=method)  # fmt: skip
    assert down.status is Status.DIVERGED and not down.bound_held
    assert abs(down.t[-1] - 1.0) < 0.02 and np.all(down.x[:, 0] >= 0.0)
    inside = simulate(plant, TwoLevelController(lin, sf, straight_line([1.0], [0.2], 0.0, 2.0)), [1.0], (0.0, 2.0),
                      method=method)  # fmt: skip
    assert inside.status == "ok" and inside.bound_held
