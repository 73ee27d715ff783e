"""The law description: it equals the controllers' own Python law, and only its structure is compiled."""

import numpy as np
import pytest

import hierflat as hf
from hierflat.engine import kernels_for, structure_key
from hierflat.models import catalog, quadrotor
from hierflat.sim.description import Affine, LawDescription, evaluate

KB3 = 1e3 * np.array([-3.129, -1.678, -0.3294, -0.025])


def _check_against_python_law(ctl, x_nominal, rng, trials=8):
    lin = ctl.linearization
    desc = ctl.describe()
    plan = ctl.plan
    for _ in range(trials):
        x = x_nominal + 0.05 * rng.standard_normal(x_nominal.size)
        c = ctl.initial_state(x) + 0.05 * rng.standard_normal(ctl.n_states)
        t = rng.uniform(plan.t0, plan.tf)
        env = evaluate(desc, {"xi": lin.T(x), "c": c, "z": plan.z(t), "zd": plan.v(t)})
        w = lin.w(x, env["u"])
        np.testing.assert_allclose(w, ctl.output(t, x, c), rtol=1e-13, atol=1e-12)
        if ctl.n_states:
            np.testing.assert_allclose(env["dc"], ctl.derivative(t, x, c), rtol=1e-13, atol=1e-12)


def test_description_equals_the_python_law_of_both_hierarchies(quad_design, paper_sf3):
    rng = np.random.default_rng(1)
    plan = hf.straight_line(np.zeros(3), np.array([3.0, 1.0, 2.0]), 0.0, 5.0)
    x0 = np.array(quadrotor.PAPER_XE0, dtype=float)
    yaw = hf.TrackingLoop(gains=[3.0, 2.0], reference=0.2)  # a set point: the auxiliary loop's constant term
    for ctl in (
        hf.TwoLevelController(quad_design, paper_sf3, plan, auxiliary={"phi": yaw}),
        hf.ThreeLevelController(quad_design, paper_sf3, plan, [40, 70, 50, 12], auxiliary={"phi": yaw}),
    ):
        _check_against_python_law(ctl, x0, rng)


def test_description_of_a_unicycle_design():
    uni = catalog.unicycle()
    lin = hf.feedback_linearize(uni, prolong="auto")
    sf = hf.simulation_function(lin.linear_system, decay=1.0)
    plan = hf.straight_line([0.0, 0.0], [5.0, 3.0], 0.0, 10.0)
    rng = np.random.default_rng(2)
    for ctl in (hf.TwoLevelController(lin, sf, plan), hf.ThreeLevelController(lin, sf, plan, [1.0, 2.0])):
        _check_against_python_law(ctl, np.array([0.0, 0.0, 0.3, 1.0]), rng)


def test_gains_and_plans_are_run_time_data_zero_patterns_are_structure(quad_design, paper_sf3, chains12):
    sys12, ab = chains12
    plant = quadrotor.full_model()
    plan = hf.straight_line(np.zeros(3), np.ones(3), 0.0, 5.0)
    a = hf.TwoLevelController(quad_design, paper_sf3, plan)
    sf_b = hf.simulation_function(sys12, ab, decay=3.0, K=np.kron(np.eye(3), 1.5 * KB3[None, :]), R="min_gamma")
    b = hf.TwoLevelController(quad_design, sf_b, hf.straight_line(np.ones(3), np.zeros(3), 0.0, 7.0))
    assert structure_key(a, plant) == structure_key(b, plant)
    assert kernels_for(a, plant) is kernels_for(b, plant)  # one compiled module for both
    assert not np.array_equal(kernels_for(a, plant).parameters(a), kernels_for(b, plant).parameters(b))
    three = hf.ThreeLevelController(quad_design, paper_sf3, plan, [40, 70, 50, 12])
    assert structure_key(three, plant) != structure_key(a, plant)  # another law: other code
    # gains are values, zero or not: a K with other zero entries reuses the code
    K = np.array(paper_sf3.K)
    K[0, 4] = K[1, 0] = -1.0  # couple the chains a little
    coupled = hf.simulation_function(sys12, ab, decay=3.0, K=K, R="min_gamma")
    c = hf.TwoLevelController(quad_design, coupled, plan)
    assert np.count_nonzero(coupled.K) != np.count_nonzero(paper_sf3.K)
    assert kernels_for(c, plant) is kernels_for(a, plant)
    np.testing.assert_allclose(c.describe().matrices["K"], K)


def test_a_batch_mixing_architectures_runs_each_on_its_own_kernels(quad_design, paper_sf3):
    plant = quadrotor.full_model()
    plan = hf.straight_line(np.zeros(3), np.ones(3), 0.0, 3.0)
    x0 = np.array(quadrotor.PAPER_XE0, dtype=float)
    ctls = [hf.TwoLevelController(quad_design, paper_sf3, plan),
            hf.ThreeLevelController(quad_design, paper_sf3, plan, [40, 70, 50, 12])]  # fmt: skip
    out = hf.simulate_batch(plant, [hf.RunSpec(c, x0) for c in ctls], (0.0, 3.0))
    for i, c in enumerate(ctls):
        res = hf.simulate(plant, c, x0, (0.0, 3.0))
        assert out.architecture[i] == res.architecture
        assert out.max_output_error[i] == pytest.approx(res.max_output_error, abs=1e-12)
        np.testing.assert_allclose(out.x_final[i], res.x[-1], atol=1e-12)
    assert np.isnan(out.max_tracking_error[0]) and np.isfinite(out.max_tracking_error[1])


def test_a_bad_description_is_refused():
    with pytest.raises(ValueError, match="unknown matrix"):
        LawDescription(1, (Affine("u", 1, (("K", "xi"),)),), {}, frozenset(), (), "output_error")
    with pytest.raises(ValueError, match="bounded figure"):
        LawDescription(0, (Affine("u", 1, (("K", "xi"),)),), {"K": np.ones((1, 2))}, frozenset(), (), "x")


def test_model_parameter_values_are_run_time_data_not_compiled():
    """Changing a mass or a stiffness reuses the compiled module; each run uses its own values."""
    plan = hf.straight_line([0.0], [0.5], 0.0, 4.0)
    runs = []
    for stiffness in (10.0, 25.0):
        plant = catalog.flexible_joint(stiffness=stiffness)
        lin = hf.feedback_linearize(plant)
        sf = hf.simulation_function(lin.linear_system, decay=2.0)
        ctl = hf.TwoLevelController(lin, sf, plan)
        compiled = hf.simulate(plant, ctl, [0.0, 0.0, 0.0, 0.0], (0.0, 4.0), method="compiled")
        scipy_run = hf.simulate(plant, ctl, [0.0, 0.0, 0.0, 0.0], (0.0, 4.0), method="RK45", rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(compiled.x, scipy_run.x, atol=1e-6)
        runs.append((kernels_for(ctl, plant), compiled))
    (k1, r1), (k2, r2) = runs
    assert k1.source == k2.source and k1.module is k2.module  # one compiled module for both stiffnesses
    assert not np.allclose(k1.model_values, k2.model_values)
    assert np.max(np.abs(r1.x[:, 2] - r2.x[:, 2])) > 1e-3  # the motor angle differs: the values took effect


def test_a_mixed_batch_applies_each_runs_disturbance_to_its_own_law():
    """Two- and three-level runs of one design in one batch, each with its own disturbance, equal simulate."""
    plant = catalog.flexible_joint()
    lin = hf.feedback_linearize(plant)
    sf = hf.simulation_function(lin.linear_system, decay=2.0)
    plan = hf.straight_line([0.0], [0.5], 0.0, 4.0)
    two = hf.TwoLevelController(lin, sf, plan)
    three = hf.ThreeLevelController(lin, sf, plan, tracking_poles=[-5, -6, -7, -8])
    specs = [(two, None), (three, [0.5]), (three, None), (two, [-0.3])]
    out = hf.simulate_batch(plant, [hf.RunSpec(c, np.zeros(4), disturbance=d) for c, d in specs], (0.0, 4.0))
    for i, (c, d) in enumerate(specs):
        res = hf.simulate(plant, c, np.zeros(4), (0.0, 4.0), disturbance=d)
        np.testing.assert_allclose(out.x_final[i], res.x[-1], atol=1e-12, err_msg=f"run {i}")
        assert out.max_output_error[i] == pytest.approx(res.max_output_error, abs=1e-12)


def test_a_batch_may_mix_designs_that_differ_in_parameter_values():
    plan = hf.straight_line([0.0], [0.5], 0.0, 3.0)
    ctls = []
    for stiffness in (10.0, 20.0):
        lin = hf.feedback_linearize(catalog.flexible_joint(stiffness=stiffness))
        ctls.append(hf.TwoLevelController(lin, hf.simulation_function(lin.linear_system, decay=2.0), plan))
    plant = catalog.flexible_joint()
    out = hf.simulate_batch(plant, [hf.RunSpec(c, np.zeros(4)) for c in ctls], (0.0, 3.0))
    for i, c in enumerate(ctls):
        np.testing.assert_allclose(out.x_final[i], hf.simulate(plant, c, np.zeros(4), (0.0, 3.0)).x[-1], atol=1e-12)
    with pytest.raises(ValueError, match="threads must be a positive integer"):
        hf.simulate_batch(plant, [hf.RunSpec(ctls[0], np.zeros(4))], (0.0, 3.0), threads=0)
