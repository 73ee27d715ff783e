"""The compiled engine's batch path: the same numbers as simulate(), run for run, and a tight reference."""

import numpy as np
import pytest

import hierflat.noise as hierflat_noise
from hierflat.controllers import ThreeLevelController, TwoLevelController
from hierflat.engine import BatchResult, RunSpec, plan_polynomial, simulate_batch
from hierflat.linearization import feedback_linearize
from hierflat.models import catalog, quadrotor
from hierflat.noise import ConstantBias, GaussianNoise, UniformNoise
from hierflat.planning import straight_line
from hierflat.simfunction import simulation_function
from hierflat.simulation import Status, simulate
from hierflat.systems import LinearSystem

PLAN5 = straight_line([1, 2, 3], [5, 7, 8], 0.0, 5.0)
SPAN = (0.0, 5.0)


@pytest.fixture(scope="module")
def controllers(quad_design, paper_sf3, paper_sf10, chains12):
    sys12, ab = chains12
    sf_syn = simulation_function(sys12, ab, decay=2.0)  # synthesized K, M, R
    return {
        "two": TwoLevelController(quad_design, paper_sf3, PLAN5),
        "two_syn": TwoLevelController(quad_design, sf_syn, PLAN5),
        "three": ThreeLevelController(quad_design, paper_sf10, PLAN5, [40, 70, 50, 12]),
        "three_nominal": ThreeLevelController(
            quad_design, paper_sf10, PLAN5, [40, 70, 50, 12], xi_d0=quad_design.T(quadrotor.PAPER_X0)
        ),
    }


def _sample(controllers):
    """A mixed sample: both architectures, noise models, start perturbations, a disturbance, failures."""
    x0 = quadrotor.PAPER_XE0
    x0b = x0.copy()
    x0b[[0, 2, 3]] += [0.3, -0.2, 0.2]  # position error and nonzero yaw (the design is then inexact)
    c = controllers
    return [
        RunSpec(c["two"], x0),
        RunSpec(c["two"], x0b, noise=ConstantBias(0.05)),
        RunSpec(c["two"], x0, noise=UniformNoise(0.05, rate=20.0, seed=3)),
        RunSpec(c["two_syn"], x0b, noise=GaussianNoise(0.02, rate=10.0, seed=1), disturbance=[0.1, 0.0, 0.0, 0.01]),
        RunSpec(c["two"], x0, noise=ConstantBias(1.5)),  # diverges
        RunSpec(c["three"], x0),
        RunSpec(c["three_nominal"], x0b, noise=UniformNoise(0.02, rate=20.0, seed=5)),
    ]


def test_batch_equals_simulate_run_for_run(controllers):
    plant = quadrotor.full_model()
    runs = _sample(controllers)
    out = simulate_batch(plant, runs, SPAN, t_eval=251)
    assert isinstance(out, BatchResult) and len(out) == len(runs)
    assert out.status[4] is Status.DIVERGED and "diverged at t =" in out.message[4]
    for i, r in enumerate(runs):
        res = simulate(
            plant, r.controller, r.x0, SPAN, t_eval=251, noise=r.noise, disturbance=r.disturbance, method="compiled"
        )
        assert out.status[i] is res.status, i
        assert out.t_stop[i] == pytest.approx(res.t_stop, abs=1e-12)
        assert out.t_final[i] == res.t[-1]
        np.testing.assert_allclose(out.x_final[i], res.x[-1], rtol=0, atol=1e-8)
        assert out.max_output_error[i] == pytest.approx(res.max_output_error, abs=1e-8)
        assert out.final_output_error[i] == pytest.approx(res.final_output_error, abs=1e-8)
        assert out.bound[i] == pytest.approx(res.bound, rel=1e-12)
        assert bool(out.bound_held[i]) == res.bound_held
        np.testing.assert_allclose(out.peak_inputs[i], np.nanmax(np.abs(res.w), axis=0), atol=1e-8, rtol=1e-10)
        np.testing.assert_allclose(out.peak_states[i], np.max(np.abs(res.x), axis=0), atol=1e-8)
        assert out.rhs_evaluations[i] == res.rhs_evaluations
        if res.tracking_error is not None:
            np.testing.assert_allclose(out.xi_d_final[i], res.xi_d[-1], atol=1e-8)
            assert out.max_reference_error[i] == pytest.approx(float(np.max(res.reference_error)), abs=1e-8)
            assert out.max_tracking_error[i] == pytest.approx(res.max_tracking_error, abs=1e-8)
            assert out.architecture[i] == "three-level"
        else:
            assert np.isnan(out.max_tracking_error[i]) and np.all(np.isnan(out.xi_d_final[i]))


def test_batch_against_tight_reference_solution(controllers):
    """Whatever the batch integrates, scipy's DOP853 at rtol 1e-11 gives the same final states."""
    plant = quadrotor.full_model()
    sample = _sample(controllers)
    runs = [sample[1], sample[5]]  # two-level with a bias and a start error; three-level
    span = (0.0, 1.5)  # the three-level loop (λ = 10, gains ~1e5) is costly for the Python reference loop
    out = simulate_batch(plant, runs, span, t_eval=51)
    for i, r in enumerate(runs):
        ref = simulate(
            plant,
            r.controller,
            r.x0,
            span,
            t_eval=51,
            noise=r.noise,
            disturbance=r.disturbance,
            method="DOP853",
            rtol=1e-11,
            atol=1e-13,
        )
        assert ref.ok and out.status[i] is Status.OK
        np.testing.assert_allclose(out.x_final[i], ref.x[-1], atol=1e-6)
        assert out.max_output_error[i] == pytest.approx(ref.max_output_error, abs=1e-6)
        assert out.final_output_error[i] == pytest.approx(ref.final_output_error, abs=1e-6)


def test_a_run_gives_the_same_numbers_alone_in_a_batch_and_on_one_thread(controllers):
    plant = quadrotor.full_model()
    runs = _sample(controllers)
    many = simulate_batch(plant, runs * 3, SPAN, t_eval=101, chunk_size=5)
    one = simulate_batch(plant, [runs[2]], SPAN, t_eval=101, threads=1)
    for k in (2, 2 + len(runs), 2 + 2 * len(runs)):
        np.testing.assert_array_equal(many.x_final[k], one.x_final[0])
        assert many.max_output_error[k] == one.max_output_error[0]
        assert many.rhs_evaluations[k] == one.rhs_evaluations[0]


def test_singular_runs_are_reported_not_raised():
    lin = feedback_linearize(catalog.unicycle(), prolong="auto")
    sf = simulation_function(LinearSystem.brunovsky([2, 2]), decay=1.0)
    ctl = TwoLevelController(lin, sf, straight_line([0.0, 0.0], [-6.0, 0.0], 0.0, 10.0))
    plant = catalog.unicycle()
    out = simulate_batch(plant, [RunSpec(ctl, [0.0, 0.0, 0.0, 1.0]), RunSpec(ctl, [0.0, 0.0, 0.0, 0.0])], (0.0, 10.0))
    ref = simulate(plant, ctl, [0.0, 0.0, 0.0, 1.0], (0.0, 10.0))
    assert out.status[0] is Status.SINGULAR and ref.status is Status.SINGULAR
    assert out.t_stop[0] == pytest.approx(ref.t_stop, abs=1e-12) and "v = 0" in out.message[0]
    assert out.status[1] is Status.SINGULAR and out.t_stop[1] == 0.0  # starts on the singular set
    assert "start state" in out.message[1]


def test_bad_batches_are_refused_clearly(controllers, quad_exact, paper_sf3):
    plant = quadrotor.full_model()
    x0 = quadrotor.PAPER_XE0
    with pytest.raises(ValueError, match="runs is empty"):
        simulate_batch(plant, [], SPAN)
    with pytest.raises(TypeError, match=r"runs\[0\] must be a RunSpec"):
        simulate_batch(plant, [(controllers["two"], x0)], SPAN)
    other = TwoLevelController(quad_exact, paper_sf3, PLAN5)  # another design linearization
    with pytest.raises(ValueError, match=r"runs\[1\] has a different model structure"):
        simulate_batch(plant, [RunSpec(controllers["two"], x0), RunSpec(other, x0)], SPAN)
    with pytest.raises(ValueError, match=r"runs\[0\]: x0 has 12 components"):
        simulate_batch(plant, [RunSpec(controllers["two"], x0[:12])], SPAN)
    with pytest.raises(ValueError, match=r"runs\[0\]: the compiled engine does not support a time-varying"):
        simulate_batch(plant, [RunSpec(controllers["two"], x0, disturbance=lambda t: np.zeros(4))], SPAN)
    with pytest.raises(ValueError, match=r"runs\[0\]: disturbance must be 4 finite numbers"):
        simulate_batch(plant, [RunSpec(controllers["two"], x0, disturbance=[1.0, 2.0])], SPAN)
    with pytest.raises(TypeError, match=r"runs\[0\]: noise must be"):
        simulate_batch(plant, [RunSpec(controllers["two"], x0, noise=0.1)], SPAN)


def test_plan_polynomial_reproduces_the_plan():
    plan = straight_line([0.0, 1.0], [2.0, -1.0], 1.0, 3.0)
    tc, hw, c = plan_polynomial(plan)
    t = np.linspace(1.0, 3.0, 7)
    np.testing.assert_allclose(np.polynomial.polynomial.polyval((t - tc) / hw, c.T).T, plan.z(t), atol=1e-14)


class _TwoPartError(ValueError):
    def __init__(self, what, fix):
        super().__init__(f"{what}; {fix}")


class _FailingNoise(hierflat_noise.NoiseModel):
    kind = "failing_for_test"
    parameters = ()
    magnitude_parameter = ""

    def schedule(self, n, t0, tf, mask=None, *, memory_limit=None):
        raise _TwoPartError("the sensor model failed", "check its calibration")


def test_a_batch_names_the_run_whose_input_is_bad(controllers):
    c, x0 = controllers["two"], quadrotor.PAPER_XE0
    ok = [RunSpec(c, x0)] * 3
    # a noise model of the user's raising its own exception: that exception, naming the run
    with pytest.raises(_TwoPartError, match="the sensor model failed; check its calibration") as info:
        simulate_batch(quadrotor.full_model(), [*ok, RunSpec(c, x0, noise=_FailingNoise())], (0.0, 0.5))
    assert "runs[3]" in str(info.value) + "".join(getattr(info.value, "__notes__", []))
    # what is not a noise model at all is refused before any run starts, named
    with pytest.raises(TypeError, match=r"runs\[1\]: noise must be None or a noise model"):
        simulate_batch(quadrotor.full_model(), [ok[0], RunSpec(c, x0, noise="uniform"), *ok], (0.0, 0.5))
    with pytest.raises(ValueError, match=r"runs\[2\]: disturbance must be 4 finite numbers"):
        simulate_batch(quadrotor.full_model(), [*ok[:2], RunSpec(c, x0, disturbance="abc")], (0.0, 0.5))
