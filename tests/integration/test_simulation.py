"""Closed-loop simulation: what the theory promises, failures kept, bad input refused."""

import numpy as np
import pytest

from hierflat.controllers import ThreeLevelController, TwoLevelController
from hierflat.errors import SingularityError
from hierflat.linearization import feedback_linearize
from hierflat.models import catalog, quadrotor
from hierflat.noise import ConstantBias, GaussianNoise, UniformNoise
from hierflat.planning import straight_line
from hierflat.simfunction import simulation_function
from hierflat.simulation import Status, simulate
from hierflat.systems import LinearSystem

PAPER_PLAN = straight_line([1, 2, 3], [5, 7, 8], 0.0, 20.0)


def lemma1_envelope(sf, res, z0, xi0, v_inf):
    """Pointwise bound of Lemma 1: ||y - eta|| <= e^{-λt} V0 + (1 - e^{-λt}) γ(||v||∞)."""
    lam = sf.decay
    decay = np.exp(-lam * (res.t - res.t[0]))
    return decay * sf.value(z0, xi0) + (1 - decay) * sf.gamma(v_inf)


@pytest.mark.parametrize("seed", range(5))
def test_bound_holds_on_exactly_linearized_model(seed, quad_exact, chains12):
    """Two-level on the full model with its exact linearization: (7) holds, randomized λ and start."""
    rng = np.random.default_rng(seed)
    sys12, ab = chains12
    lam = float(rng.uniform(0.8, 6.0))
    sf = simulation_function(sys12, ab, decay=lam)  # synthesized K, M, R
    assert sf.certificate().passed
    x0 = quadrotor.PAPER_X0.copy()
    x0[:3] += rng.uniform(-0.6, 0.6, 3)  # position error
    x0[3] = rng.uniform(-0.5, 0.5)  # nonzero yaw: only the exact model handles it
    x0[4:6] += rng.uniform(-0.05, 0.05, 2)
    x0[6:9] += rng.uniform(-0.2, 0.2, 3)
    x0[12] = rng.uniform(8.0, 12.0)  # thrust
    plan = straight_line([1, 2, 3], [5, 7, 8], 0.0, 10.0)
    ctl = TwoLevelController(quad_exact, sf, plan)
    res = simulate(quadrotor.full_model(), ctl, x0, (0.0, 10.0))
    assert res.status is Status.OK
    assert res.bound_held and res.max_output_error <= res.bound * (1 + 1e-6)
    env = lemma1_envelope(sf, res, plan.z(0.0), quad_exact.T(x0)[:12], np.linalg.norm(plan.v(0.0)))
    assert np.all(res.output_error <= env * (1 + 1e-6) + 1e-8)


def test_paper_two_level_scenario(quad_design, paper_sf3):
    """λ = 3 with the paper's K_b on the full model from x_e(t0): zero yaw keeps the design exact."""
    ctl = TwoLevelController(quad_design, paper_sf3, PAPER_PLAN)
    res = simulate(quadrotor.full_model(), ctl, quadrotor.PAPER_XE0, (0.0, 20.0))
    assert res.ok and res.bound_held
    assert np.max(np.abs(res.state("phi"))) < 1e-12  # yaw regulated at its zero start
    xi0 = quad_design.T(quadrotor.PAPER_XE0)[:12]
    v_inf = np.linalg.norm(PAPER_PLAN.v(0.0))
    final_bound = np.exp(-3.0 * 20.0) * paper_sf3.value(PAPER_PLAN.z(0.0), xi0) + paper_sf3.gamma(v_inf)
    assert res.final_output_error <= final_bound * (1 + 1e-6)
    np.testing.assert_allclose(res.y[-1, :3], [5, 7, 8], atol=final_bound + 1e-9)
    # the residual lag is the interface's steady error under a constant v
    lag = np.linalg.norm(paper_sf3.steady_output_error(PAPER_PLAN.v(0.0)))
    assert res.final_output_error == pytest.approx(lag, rel=1e-4)


def test_paper_three_level_scenario(quad_design, paper_sf10):
    """λ = 10, the paper's K_b and u^F gains [40 70 50 12], ξ_d(0) = T(x(t0))."""
    xi_d0 = quad_design.T(quadrotor.PAPER_X0)
    ctl = ThreeLevelController(quad_design, paper_sf10, PAPER_PLAN, [40, 70, 50, 12], xi_d0=xi_d0)
    res = simulate(quadrotor.full_model(), ctl, quadrotor.PAPER_XE0, (0.0, 20.0))
    assert res.ok and res.bound_held  # (7) covers ||y_d - eta||
    assert np.all(res.reference_error <= res.bound * (1 + 1e-6))
    # the tracking error obeys e^(4) + 12 e''' + 50 e'' + 70 e' + 40 e = 0 (exact at zero yaw)
    slowest = np.max(np.roots([1, 12, 50, 70, 40]).real)
    assert res.tracking_error[-1] <= res.max_tracking_error * 50 * np.exp(slowest * 15.0)
    assert np.linalg.norm(res.y[-1, :3] - [5, 7, 8]) <= res.bound + res.tracking_error[-1] + 1e-9


@pytest.mark.parametrize("three", [False, True])
def test_compiled_engine_agrees_with_scipy_reference(three, quad_design, paper_sf3, paper_sf10):
    if three:
        ctl = ThreeLevelController(quad_design, paper_sf10, PAPER_PLAN, [40, 70, 50, 12])
    else:
        ctl = TwoLevelController(quad_design, paper_sf3, PAPER_PLAN)
    kw = dict(t_eval=np.linspace(0, 20, 201), rtol=1e-10, atol=1e-12)
    fast = simulate(quadrotor.full_model(), ctl, quadrotor.PAPER_XE0, (0.0, 20.0), method="compiled", **kw)
    ref = simulate(quadrotor.full_model(), ctl, quadrotor.PAPER_XE0, (0.0, 20.0), method="DOP853", **kw)
    assert fast.method.startswith("compiled") and ref.method == "DOP853"
    np.testing.assert_allclose(fast.x, ref.x, atol=1e-6)
    np.testing.assert_allclose(fast.w, ref.w, atol=1e-5)
    assert fast.bound == ref.bound


@pytest.mark.parametrize(
    "noise", [ConstantBias(0.05), UniformNoise(0.05, rate=50.0, seed=3), GaussianNoise(0.02, rate=20.0, seed=4)]
)
def test_noise_is_applied_identically_by_both_engines(noise, quad_design, paper_sf3):
    ctl = TwoLevelController(quad_design, paper_sf3, straight_line([1, 2, 3], [5, 7, 8], 0.0, 2.0))
    kw = dict(t_eval=np.linspace(0, 2, 41), rtol=1e-10, atol=1e-12, noise=noise)
    fast = simulate(quadrotor.full_model(), ctl, quadrotor.PAPER_XE0, (0.0, 2.0), method="compiled", **kw)
    ref = simulate(quadrotor.full_model(), ctl, quadrotor.PAPER_XE0, (0.0, 2.0), method="RK45", **kw)
    np.testing.assert_allclose(fast.x, ref.x, atol=1e-6)
    clean = simulate(quadrotor.full_model(), ctl, quadrotor.PAPER_XE0, (0.0, 2.0), t_eval=41)
    assert np.max(np.abs(fast.x - clean.x)) > 1e-4  # the noise did something
    assert "noise" in fast.noise or "bias" in fast.noise


def test_divergence_keeps_the_partial_trajectory(quad_design, paper_sf3):
    ctl = TwoLevelController(quad_design, paper_sf3, PAPER_PLAN)
    res = simulate(quadrotor.full_model(), ctl, quadrotor.PAPER_XE0, (0.0, 20.0), noise=ConstantBias(0.7))
    assert res.status is Status.DIVERGED and not res.ok
    assert 0 < res.t_stop < 20 and res.t.size > 10 and res.t[-1] <= res.t_stop
    assert "diverged at t =" in res.message
    assert not res.bound_held


def test_singular_status_when_the_unicycle_must_stop():
    """The unicycle's flat controller is singular at v = 0: reversing direction hits it."""
    lin = feedback_linearize(catalog.unicycle(), prolong="auto")
    sys4 = LinearSystem.brunovsky([2, 2])
    sf = simulation_function(sys4, decay=1.0)
    plan = straight_line([0.0, 0.0], [-6.0, 0.0], 0.0, 10.0)
    ctl = TwoLevelController(lin, sf, plan)
    for method in ("compiled", "RK45"):
        res = simulate(catalog.unicycle(), ctl, [0.0, 0.0, 0.0, 1.0], (0.0, 10.0), method=method)
        assert res.status is Status.SINGULAR, method
        assert 0 < res.t_stop < 10 and "v = 0" in res.message
        assert abs(res.state("v")[-1]) < 0.2  # it stopped close to the singular set


def test_bad_input_is_refused_clearly(quad_design, paper_sf3):
    ctl = TwoLevelController(quad_design, paper_sf3, PAPER_PLAN)
    plant = quadrotor.full_model()
    with pytest.raises(ValueError, match="x0 has 12 components; expected 14.*w1_dot"):
        simulate(plant, ctl, quadrotor.PAPER_XE0[:12], (0.0, 20.0))
    with pytest.raises(ValueError, match="the plan covers \\[0, 20\\] but t_span is \\[0, 25\\]"):
        simulate(plant, ctl, quadrotor.PAPER_XE0, (0.0, 25.0))
    x0 = quadrotor.PAPER_XE0.copy()
    x0[12] = 0.0
    with pytest.raises(SingularityError, match="start state.*w1 = 0"):
        simulate(plant, ctl, x0, (0.0, 20.0))
    with pytest.raises(ValueError, match="tf > t0"):
        simulate(plant, ctl, quadrotor.PAPER_XE0, (5.0, 1.0))
    with pytest.raises(ValueError, match="method must be one of"):
        simulate(plant, ctl, quadrotor.PAPER_XE0, (0.0, 1.0), method="euler")
    with pytest.raises(TypeError, match="noise must be"):
        simulate(plant, ctl, quadrotor.PAPER_XE0, (0.0, 1.0), noise=0.1)
    with pytest.raises(ValueError, match="one entry per measured state"):
        simulate(plant, ctl, quadrotor.PAPER_XE0, (0.0, 1.0), noise=ConstantBias([0.1, 0.2]))
    with pytest.raises(ValueError, match="compiled engine does not support a time-varying"):
        simulate(plant, ctl, quadrotor.PAPER_XE0, (0.0, 1.0), method="compiled", disturbance=lambda t: np.zeros(4))
    with pytest.raises(ValueError, match="4 finite numbers"):
        simulate(plant, ctl, quadrotor.PAPER_XE0, (0.0, 1.0), disturbance=[1.0])
    other = catalog.unicycle()
    with pytest.raises(ValueError, match="states"):
        simulate(other, ctl, quadrotor.PAPER_XE0, (0.0, 1.0))


def test_disturbance_falls_back_to_scipy_and_changes_the_run(quad_design, paper_sf3):
    ctl = TwoLevelController(quad_design, paper_sf3, straight_line([1, 2, 3], [5, 7, 8], 0.0, 2.0))
    plant = quadrotor.full_model()
    d = np.array([0.0, 0.01, 0.0, 0.0])
    a = simulate(plant, ctl, quadrotor.PAPER_XE0, (0.0, 2.0), disturbance=d, t_eval=21)
    b = simulate(plant, ctl, quadrotor.PAPER_XE0, (0.0, 2.0), disturbance=lambda t: d, t_eval=21)
    assert a.method.startswith("compiled") and b.method == "RK45"
    np.testing.assert_allclose(a.x, b.x, atol=1e-6)
    assert np.allclose(a.w[:, 1] - a.w_ext[:, 1], 0.01)


def test_result_views(quad_design, paper_sf10):
    ctl = ThreeLevelController(quad_design, paper_sf10, PAPER_PLAN, [40, 70, 50, 12])
    res = simulate(quadrotor.full_model(), ctl, quadrotor.PAPER_XE0, (0.0, 20.0), t_eval=101)
    df = res.to_pandas()
    assert df.shape[0] == 101 and {"x", "psi", "w1", "eta_x", "reference_error", "tracking_error"} <= set(df.columns)
    fig = res.plot()
    assert len([a for a in fig.axes if a.get_visible()]) == 6
    assert any("plan" in t.get_text() for a in fig.axes for t in a.get_legend().get_texts())
    with pytest.raises(KeyError):
        res.state("altitude")
    with pytest.raises(ValueError):
        res.x[0, 0] = 1.0  # read-only
    assert "three-level run: ok" in res.summary()
    import matplotlib.pyplot as plt

    plt.close(fig)


def test_polynomial_plan_runs_compiled_and_matches_reference(quad_exact, chains12):
    """A plan honouring xi(t0), xi(tf): the compiled engine evaluates it exactly (centred basis)."""
    from hierflat.engine import plan_polynomial
    from hierflat.planning import polynomial_from_states

    x0 = quadrotor.PAPER_XE0.copy()
    xf = quadrotor.PAPER_XF.copy()
    plan = polynomial_from_states(quad_exact, x0, xf, 0.0, 20.0, outputs=["x", "y", "z"])
    tc, hw, coef = plan_polynomial(plan)
    assert coef.shape == (3, 8)  # degree 7 for 4 + 4 boundary conditions
    sys12, ab = chains12
    sf = simulation_function(sys12, ab, decay=2.0)
    ctl = TwoLevelController(quad_exact, sf, plan)
    kw = dict(t_eval=np.linspace(0, 20, 101), rtol=1e-10, atol=1e-12)
    fast = simulate(quadrotor.full_model(), ctl, x0, (0.0, 20.0), method="compiled", **kw)
    ref = simulate(quadrotor.full_model(), ctl, x0, (0.0, 20.0), method="DOP853", **kw)
    np.testing.assert_allclose(fast.x, ref.x, atol=1e-6)
    assert fast.ok and fast.bound_held
    # starting on the plan's flat state, V(z0, xi0) = 0 and the error stays within gamma's ramp lag
    assert fast.max_output_error <= fast.bound * (1 + 1e-6)


def test_held_plan_beyond_its_end_runs_compiled(quad_design, paper_sf3):
    # (held plans used to fall back to the reference loop; the compiled engine now holds z(tf) itself)
    plan = straight_line([1, 2, 3], [5, 7, 8], 0.0, 2.0, hold=True)
    ctl = TwoLevelController(quad_design, paper_sf3, plan)
    res = simulate(quadrotor.full_model(), ctl, quadrotor.PAPER_XE0, (0.0, 3.0), t_eval=31)
    assert res.method.startswith("compiled") and res.ok
    ref = simulate(quadrotor.full_model(), ctl, quadrotor.PAPER_XE0, (0.0, 3.0), t_eval=31, method="RK45")
    assert ref.ok
    np.testing.assert_allclose(res.x, ref.x, atol=1e-5 * np.abs(ref.x).max())


def test_kernels_numba_cannot_compile_fall_back_with_a_warning(monkeypatch, quad_design, paper_sf3):
    import numba

    import hierflat.sim.compiled_backend as compiled_backend

    def broken(*args, **kwargs):
        raise numba.core.errors.TypingError("cannot type this model")

    monkeypatch.setattr(compiled_backend, "kernels_for", broken)
    ctl = TwoLevelController(quad_design, paper_sf3, straight_line([1, 2, 3], [5, 7, 8], 0.0, 1.0))
    with pytest.warns(RuntimeWarning, match="could not compile"):
        res = simulate(quadrotor.full_model(), ctl, quadrotor.PAPER_XE0, (0.0, 1.0), t_eval=11)
    assert res.method == "RK45" and res.ok
    with pytest.raises(RuntimeError, match="method='RK45'"):
        simulate(quadrotor.full_model(), ctl, quadrotor.PAPER_XE0, (0.0, 1.0), method="compiled")


class _ComponentsFirst:
    """PAPER_PLAN, but z(t) and v(t) of an array t come components first, shape (dim, N) (not the documented
    t.shape + (dim,)); at one time they are right."""

    t0, tf, dim, names, hold = 0.0, 20.0, 3, None, False

    def z(self, t):
        return np.moveaxis(np.asarray(PAPER_PLAN.z(t)), -1, 0)

    def v(self, t):
        return np.moveaxis(np.asarray(PAPER_PLAN.v(t)), -1, 0)


@pytest.mark.parametrize("method", ["compiled", "RK45"])
def test_a_plan_answering_components_first_is_never_reshaped_into_wrong_values(quad_design, paper_sf3, method):
    # (3, N) reshaped to (N, 3) gave eta[0] = [1, 1.01, 1.02] for z(0) = [1, 2, 3]: wrong errors and bound
    plant, x0 = quadrotor.full_model(), quadrotor.PAPER_XE0
    kw = dict(t_eval=11, method=method) if method == "RK45" else dict(t_eval=11)
    good = simulate(plant, TwoLevelController(quad_design, paper_sf3, PAPER_PLAN), x0, (0.0, 5.0), **kw)
    odd = simulate(plant, TwoLevelController(quad_design, paper_sf3, _ComponentsFirst()), x0, (0.0, 5.0), **kw)
    np.testing.assert_allclose(odd.eta, good.eta, rtol=0, atol=1e-12)
    np.testing.assert_allclose(odd.eta[0], [1, 2, 3])
    assert odd.max_output_error == pytest.approx(good.max_output_error, rel=1e-9)
    assert odd.bound == pytest.approx(good.bound, rel=1e-9) and odd.bound_held == good.bound_held
    # as many output times as components (3): (3, N) and (N, 3) have the same shape
    times = np.array([0.0, 1.0, 2.0])
    kw3 = dict(kw, t_eval=times)
    good = simulate(plant, TwoLevelController(quad_design, paper_sf3, PAPER_PLAN), x0, (0.0, 2.0), **kw3)
    odd = simulate(plant, TwoLevelController(quad_design, paper_sf3, _ComponentsFirst()), x0, (0.0, 2.0), **kw3)
    np.testing.assert_allclose(odd.eta, good.eta, rtol=0, atol=1e-12)
    assert odd.max_output_error == pytest.approx(good.max_output_error, rel=1e-9)


def test_t_span_that_is_not_a_pair_of_times_is_refused(quad_design, paper_sf3):
    ctl = TwoLevelController(quad_design, paper_sf3, PAPER_PLAN)
    for bad in [
        (0.0, 1.0, 2.0),
        (0.0, 5.0, "junk"),
        (0.0,),
        "02",
        {0: 0.0, 1: 2.0},
        {0.0, 2.0},
        (False, True),
        ["0", "2"],
        np.array([False, True]),
        (0, 5 + 0j),
    ]:
        with pytest.raises(ValueError, match=r"t_span must be a pair of real numbers \(t0, tf\)"):
            simulate(quadrotor.full_model(), ctl, quadrotor.PAPER_XE0, bad)


def test_a_certified_plan_passed_whole_is_told_to_pass_its_plan(quad_design, paper_sf3):
    class Certified:  # what reach_avoid returns: the plan with its certificate
        plan = PAPER_PLAN
        margin = None

    with pytest.raises(TypeError, match=r"got Certified; a Certified carries its plan .*pass its \.plan"):
        TwoLevelController(quad_design, paper_sf3, Certified())
