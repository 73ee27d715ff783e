"""Model mismatch as a disturbance (hierflat.robust.mismatch): a PVTOL with ε = 0.05 flown by its ε = 0 design.

Every run that stays in the region stays under its certified bound; a run that leaves it is reported so; bad
regions and infeasible certificates get errors that say which state, by how much, and what to change.
"""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

import hierflat as hf
from hierflat.robust import Region, mismatch_bound


def simulate(*args, **kw):
    """The runs of these tests on scipy's RK45: the bounds are under test here, not the engine (each new plant
    structure would cost a compile)."""
    return hf.simulate(*args, method="RK45", **kw)


REGION = {"theta": (-0.7, 0.7), "theta_dot": (-2.5, 2.5), "u1": (0.8, 1.6), "u1_dot": (-1.5, 1.5)}


@pytest.fixture(scope="module")
def design():
    lin = hf.feedback_linearize(hf.models.pvtol(0.0), prolong="auto")
    sf = hf.simulation_function(lin.linear_system, hf.abstract(lin.linear_system), decay=1.0)
    ctl = hf.TwoLevelController(lin, sf, hf.straight_line([0, 0], [2, 1], 0.0, 10.0))
    return ctl, mismatch_bound(ctl, hf.models.pvtol(0.05), REGION)


def test_the_certificate_is_checked_and_says_what_it_rests_on(design):
    ctl, mb = design
    assert mb.rate > 0 and len(mb.vertices) == 8  # cos²θ/u1, sin 2θ/u1, sin²θ/u1: three functions, 2³ vertices
    assert set(mb.variables) == {"theta", "theta_dot", "u1", "u1_dot"}
    # the decay M proves at every vertex, recomputed here from M alone
    from hierflat.robust.mismatch import _decay_at

    sf = ctl.simulation_function
    # and M ≽ CᵀC (the output factor is 1)
    assert np.linalg.eigvalsh(mb.M - sf.system.C.T @ sf.system.C).min() >= -1e-9 * np.abs(mb.M).max()
    assert mb.output_factor == pytest.approx(1.0, abs=1e-6)
    assert mb.w0.lower <= mb.w0.upper and all(c.lower <= c.upper for c in mb.c)
    # the decay holds at every vertex and so at every point of their hull (random convex combinations here)
    A, B, K = sf.system.A, sf.system.B, sf.K
    assert min(_decay_at(mb.M, A + (B + D) @ K) for D in mb.vertices) >= mb.rate
    rng = np.random.default_rng(3)
    for w in rng.dirichlet(np.ones(len(mb.vertices)), size=20):
        D = sum(wi * Di for wi, Di in zip(w, mb.vertices))
        assert _decay_at(mb.M, A + (B + D) @ K) >= mb.rate * (1 - 1e-9)


def test_every_run_that_stays_in_the_region_stays_under_its_bound(design):
    ctl, mb = design
    plant = hf.models.pvtol(0.05)
    rng = np.random.default_rng(7)
    held = ratios = 0
    out = []
    for _ in range(12):
        x0 = np.array([*rng.uniform(-0.2, 0.2, 2), rng.uniform(-0.1, 0.1), *rng.uniform(-0.1, 0.1, 3),
                       rng.uniform(0.9, 1.1), rng.uniform(-0.1, 0.1)])  # fmt: skip
        rb = mb.bound(x0, (0.0, 10.0))
        res = simulate(plant, ctl, x0, (0.0, 10.0))
        chk = rb.check(res)
        if chk.region_held:
            assert chk.held, chk.summary()  # the claim: under the bound whenever the region held
            assert res.max_output_error <= rb.value
            held += 1
            out.append(chk.max_ratio)
        else:
            assert not chk.held and chk.exit is not None
    assert held >= 10  # most of these starts stay in the region
    ratios = np.median(out)
    assert 0.05 < ratios <= 1.0  # not vacuous: the error reaches a good share of the envelope


def test_a_run_that_leaves_the_region_is_not_covered(design):
    ctl, mb = design
    plant = hf.models.pvtol(0.05)
    x0 = np.array([0.1, -0.1, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0])
    fast = hf.TwoLevelController(ctl.linearization, ctl.simulation_function, hf.straight_line([0, 0], [20, 10], 0, 10))
    mb_fast = mismatch_bound(fast, plant, REGION)
    res = simulate(plant, fast, x0, (0.0, 10.0))
    chk = mb_fast.bound(x0, (0.0, 10.0)).check(res)
    assert not chk.region_held and not chk.held
    assert "left the region" in chk.summary() and chk.exit[1] in REGION


def test_a_start_outside_the_region_says_which_state_and_by_how_much(design):
    _, mb = design
    with pytest.raises(ValueError, match=r"the start is outside the region: theta = 0.9 is 0.2 beyond \[-0.7, 0.7\]"):
        mb.bound(np.array([0, 0, 0.9, 0, 0, 0, 1.0, 0]), (0.0, 10.0))


def test_a_region_that_does_not_bound_what_the_mismatch_uses_is_refused(design):
    ctl, _ = design
    with pytest.raises(ValueError, match=r"the mismatch depends on \['u1_dot'\], which the region does not bound"):
        mismatch_bound(ctl, hf.models.pvtol(0.05), {k: v for k, v in REGION.items() if k != "u1_dot"})
    with pytest.raises(ValueError, match="the region is empty for"):
        Region.box({"theta": (0.3, -0.3)})


def test_too_large_a_mismatch_has_no_certificate_and_says_so(design):
    ctl, _ = design
    wide = dict(REGION, u1=(0.1, 2.0), theta=(-1.2, 1.2))
    # it says by how much: the worst vertex's own loop (unstable: an eigenvalue's real part; or stable by how much)
    how = r"(at the worst vertex the loop itself is unstable \(an eigenvalue with real part \+[0-9.e+-]+\)"
    how += r"|every vertex)"
    with pytest.raises(ValueError, match=r"no robust bound: no matrix M proves a decay .*: " + how):
        mismatch_bound(ctl, hf.models.pvtol(0.6), wide)


def test_the_same_plant_has_no_mismatch(design):
    ctl, _ = design
    mb = mismatch_bound(ctl, hf.models.pvtol(0.0), REGION)
    assert mb.w0.upper == 0.0 and all(c.upper == 0.0 for c in mb.c) and mb.variables == ()
    x0 = np.array([0.1, -0.1, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0])
    rb = mb.bound(x0, (0.0, 10.0))
    res = simulate(hf.models.pvtol(0.0), ctl, x0, (0.0, 10.0))
    # the bound is then the design's own error, which the run follows to the integrator's accuracy
    assert rb.radius == 0.0
    np.testing.assert_allclose(res.output_error, rb.over_time(res.t), rtol=1e-6, atol=1e-8)


def test_a_gravity_mismatch_is_bounded_within_a_stated_factor(design):
    # design g = 1, plant g = 1.2: a constant mismatch of the vertical acceleration (δ0 constant, δ1 = 0); the
    # run's deviation from the design's own error reaches 46 % of the robust part of the bound (measured)
    ctl, _ = design
    plant = hf.models.pvtol(0.0, gravity=1.2)
    mb = mismatch_bound(ctl, plant, REGION)
    assert mb.variables == () and all(c.upper == 0.0 for c in mb.c) and len(mb.vertices) == 1
    x0 = np.array([0.1, -0.1, 0.05, 0.0, 0.0, 0.0, 1.0, 0.0])
    rb = mb.bound(x0, (0.0, 10.0))
    res = simulate(plant, ctl, x0, (0.0, 10.0))
    chk = rb.check(res)
    assert chk.held, chk.summary()
    deviation = np.abs(res.output_error - rb._nominal(res.t)).max()
    robust_part = (rb.over_time(res.t) - rb._nominal(res.t)).max()
    assert 0.3 * robust_part <= deviation <= robust_part


def test_three_level_end_to_end_the_bound_is_on_the_true_plant(design):
    # the three-level nominal bound (7) covers the flat reference system only: with g = 1.5 in the plant its
    # "held" is true while the plant's own error exceeds it; the robust bound covers ‖y − η‖ on the plant
    ctl, _ = design
    three = hf.ThreeLevelController(ctl.linearization, ctl.simulation_function, ctl.plan, tracking_poles=[-2] * 4)
    plant = hf.models.pvtol(0.0, gravity=1.5)
    region = dict(REGION, u1=(0.8, 2.2))
    mb = mismatch_bound(three, plant, region)
    x0 = np.array([0.1, -0.1, 0.05, 0.0, 0.0, 0.0, 1.0, 0.0])
    res = simulate(plant, three, x0, (0.0, 10.0))
    assert res.bound_held and res.max_output_error > res.bound  # the nominal claim says nothing of the plant
    chk = mb.bound(x0, (0.0, 10.0)).check(res)
    assert chk.held and chk.region_held, chk.summary()
    assert chk.max_error >= 0.4 * chk.bound  # and it is not vacuous (measured: 0.75 of 1.72)


FULL = dict(REGION, x=(-1, 3), y=(-1, 2), x_dot=(-1, 1), y_dot=(-1, 1))  # (noise on every state: all bounded)


@pytest.mark.parametrize("kind", ["bias", "sampled"])
def test_measurement_noise_is_bounded_through_the_same_route(design, kind):
    from hierflat.noise import ConstantBias, UniformNoise

    ctl, _ = design
    plant = hf.models.pvtol(0.0)
    mb = mismatch_bound(ctl, plant, FULL, noise=1e-3)
    x0 = np.array([0.1, -0.1, 0.05, 0.0, 0.0, 0.0, 1.0, 0.0])
    rb = mb.bound(x0, (0.0, 10.0))
    noise = ConstantBias(1e-3) if kind == "bias" else UniformNoise(1e-3, rate=100.0, seed=1)
    res = simulate(plant, ctl, x0, (0.0, 10.0), noise=noise)
    chk = rb.check(res)
    assert chk.held, chk.summary()
    deviation = np.abs(res.output_error - rb._nominal(res.t)).max()
    assert deviation <= rb.radius
    if kind == "bias":  # a constant bias is close to the worst case: 7.5 % of the noise's part (measured)
        assert deviation >= 0.03 * rb.radius


def test_measurement_noise_in_the_three_level_hierarchy(design):
    """The noise enters through the tracking loop (12): u = u_v(ξ_d) + K_t (T(x+n) − ξ_d); ξ_d is exact."""
    from hierflat.noise import ConstantBias

    ctl, _ = design
    three = hf.ThreeLevelController(ctl.linearization, ctl.simulation_function, ctl.plan, tracking_poles=[-2] * 4)
    plant = hf.models.pvtol(0.0)
    mb = mismatch_bound(three, plant, FULL, noise=1e-3)
    assert mb.noise is not None and 0 < mb.rate < 2 and mb.noise_headroom > 1
    x0 = np.array([0.1, -0.1, 0.05, 0.0, 0.0, 0.0, 1.0, 0.0])
    rb = mb.bound(x0, (0.0, 10.0))
    worst = 0.0
    for sign in np.array([[1, 1, 1, 1, 1, 1], [1, -1, 1, -1, 1, -1], [-1, 1, 1, -1, -1, 1]]):
        res = simulate(plant, three, x0, (0.0, 10.0), noise=ConstantBias(1e-3 * sign))
        chk = rb.check(res)
        assert chk.held and chk.region_held, chk.summary()
        worst = max(worst, float(np.abs(res.output_error - rb._nominal(res.t)).max()))
    assert 0.01 * rb.radius <= worst <= rb.radius  # covered, and the noise's part is not vacuous


def test_a_disturbance_of_the_plant_inputs_is_bounded(design):
    """w + d reaches the plant (a prolonged input too: the thrust u1 is a compensator state plus d)."""
    ctl, _ = design
    plant = hf.models.pvtol(0.0)
    x0 = np.array([0.1, -0.1, 0.05, 0.0, 0.0, 0.0, 1.0, 0.0])
    mb = mismatch_bound(ctl, plant, FULL, disturbance=[0.02, 0.02])
    assert mb.disturbance is not None and mb.disturbance.state_dependent  # J g_P depends on θ
    rb = mb.bound(x0, (0.0, 10.0))
    worst = 0.0
    for d in ([0.02, 0.02], [-0.02, 0.02], [0.02, -0.02], lambda t: 0.02 * np.array([np.sin(3 * t), np.cos(t)])):
        res = simulate(plant, ctl, x0, (0.0, 10.0), disturbance=d)
        chk = rb.check(res)
        assert chk.held and chk.region_held, chk.summary()
        worst = max(worst, float(np.abs(res.output_error - rb._nominal(res.t)).max()))
    assert 0.01 * rb.radius <= worst <= rb.radius
    # one bound per input, or a mapping; bad ones are refused with the fix
    assert mismatch_bound(ctl, plant, FULL, disturbance={"u1": 0.02}).bound(x0, (0.0, 10.0)).value < rb.value
    with pytest.raises(ValueError, match=r"disturbance names 'w9', which is not an input of the plant: \['u1', 'u2'\]"):
        mismatch_bound(ctl, plant, FULL, disturbance={"w9": 0.1})
    with pytest.raises(ValueError, match="disturbance has 3 bounds; give one per plant input"):
        mismatch_bound(ctl, plant, FULL, disturbance=[0.1, 0.1, 0.1])
    with pytest.raises(ValueError, match=r"the disturbance's effect depends on \['theta'\], which the region"):
        mismatch_bound(ctl, plant, {k: v for k, v in REGION.items() if k != "theta"}, disturbance=0.1)


def test_the_largest_certified_noise(design):
    from hierflat.robust import largest_noise

    ctl, _ = design
    plant = hf.models.pvtol(0.0)
    eps = largest_noise(ctl, plant, FULL, rtol=0.1)
    assert 1e-3 < eps < 1e-2  # (measured 4.4e-3 for this region)
    mismatch_bound(ctl, plant, FULL, noise=eps)
    with pytest.raises(ValueError, match="lowers the decay M proves over the region by") as err:
        mismatch_bound(ctl, plant, FULL, noise=2 * eps)
    # by how much: the factor it names scales 2 eps back to about the largest certified noise
    import re

    factor = float(re.search(r"about ([0-9.e+-]+) times this noise", str(err.value)).group(1))
    assert 0.3 < factor < 1.0 and factor * 2 * eps == pytest.approx(eps, rel=0.35)


def test_bad_noise_bounds_are_refused(design):
    ctl, _ = design
    plant = hf.models.pvtol(0.0)
    with pytest.raises(ValueError, match="noise bounds must be finite and >= 0"):
        mismatch_bound(ctl, plant, FULL, noise=-1e-3)
    with pytest.raises(ValueError, match="noise names 'u1', which is not a measured state"):
        mismatch_bound(ctl, plant, FULL, noise={"u1": 1e-3})  # (a compensator state: the controller's own)
    with pytest.raises(ValueError, match=r"the noise bound depends on \[.*'theta'"):
        mismatch_bound(ctl, plant, {k: v for k, v in FULL.items() if k != "theta"}, noise=1e-3)


def test_a_plant_with_other_outputs_adds_their_gap(design):
    # the same dynamics, measured by a sensor 5 cm off the centre: y = (x + 0.05 sin θ, y); the bound covers the
    # design's C T(x) − η, and the output gap sup ‖h_P − h_D‖ over the region is added to it

    from hierflat.systems import ControlAffineSystem

    ctl, _ = design
    base = hf.models.pvtol(0.0)
    x, y, th = base.states[:3]
    plant = ControlAffineSystem(states=base.states, inputs=base.inputs, f=base.f, g=base.g,
                                outputs=[x + sp.Rational(1, 20) * sp.sin(th), y], params=dict(base.params),
                                name="pvtol, sensor off the centre", output_names=base.output_names)  # fmt: skip
    mb = mismatch_bound(ctl, plant, REGION)
    assert mb.output_gap is not None and mb.output_gap.upper >= 0.05 * np.sin(0.7)
    x0 = np.array([0.1, -0.1, 0.05, 0.0, 0.0, 0.0, 1.0, 0.0])
    chk = mb.bound(x0, (0.0, 10.0)).check(simulate(plant, ctl, x0, (0.0, 10.0)))
    assert chk.held, chk.summary()


def test_a_check_refuses_a_run_it_was_not_computed_for(design):
    from hierflat.noise import ConstantBias

    ctl, mb = design
    plant = hf.models.pvtol(0.05)
    x0 = np.array([0.1, -0.1, 0.05, 0.0, 0.0, 0.0, 1.0, 0.0])
    rb = mb.bound(x0, (0.0, 10.0))
    with pytest.raises(ValueError, match="computed for another run"):
        rb.check(simulate(plant, ctl, x0 + 0.01, (0.0, 10.0)))
    with pytest.raises(ValueError, match="assumes no measurement noise, and the run had constant bias"):
        rb.check(simulate(plant, ctl, x0, (0.0, 10.0), noise=ConstantBias(1e-3)))
    with pytest.raises(ValueError, match=r"too coarse to check .* simulate with t_eval=\d+ or more"):
        rb.check(simulate(plant, ctl, x0, (0.0, 10.0), t_eval=3))
    with pytest.raises(ValueError, match="assumes no disturbance of the plant's inputs, and the run had constant"):
        rb.check(simulate(plant, ctl, x0, (0.0, 10.0), disturbance=[0.5, 0.0]))
    other = hf.TwoLevelController(ctl.linearization, ctl.simulation_function, hf.straight_line([0, 0], [1, 2], 0, 10))
    with pytest.raises(ValueError, match="computed for another controller: the run's abstract output"):
        rb.check(simulate(plant, other, x0, (0.0, 10.0)))
    three = hf.ThreeLevelController(ctl.linearization, ctl.simulation_function, ctl.plan, tracking_poles=[-2] * 4)
    with pytest.raises(ValueError, match="computed for a two-level design, and the run is three-level"):
        rb.check(simulate(plant, three, x0, (0.0, 10.0)))
    with pytest.raises(TypeError, match="check takes the Result of a run"):
        rb.check(None)
    noisy = mb.with_noise(1e-3).bound(x0, (0.0, 10.0))
    with pytest.raises(ValueError, match="measured the compensator states with noise too"):
        noisy.check(simulate(plant, ctl, x0, (0.0, 10.0), noise=ConstantBias(1e-3), noise_on_compensator=True))
    # simulate(robust=MismatchBound) compares the run's own noise and disturbance with what the bound assumed
    with pytest.raises(ValueError, match=r"the run's noise \(constant bias.*\) is larger than the certificate"):
        simulate(plant, ctl, x0, (0.0, 10.0), noise=ConstantBias(0.2), robust=mb.with_noise(1e-3))
    dist = mismatch_bound(ctl, plant, REGION, disturbance=0.01)
    with pytest.raises(ValueError, match="the run's disturbance .* is larger than the certificate assumed"):
        simulate(plant, ctl, x0, (0.0, 10.0), disturbance=[0.5, 0.0], robust=dist)


def test_bad_arguments_of_the_bound_say_what_to_change(design):
    from hierflat.noise import ConstantBias, GaussianNoise

    ctl, mb = design
    x0 = np.array([0.1, -0.1, 0.05, 0.0, 0.0, 0.0, 1.0, 0.0])
    with pytest.raises(ValueError, match="t_span must be"):
        mb.bound(x0, (10.0, 0.0))
    with pytest.raises(ValueError, match="leaves the plan's interval"):
        mb.bound(x0, (0.0, 20.0))
    with pytest.raises(ValueError, match="x0 must be finite; theta = nan"):
        mb.bound(np.where(np.arange(8) == 2, np.nan, x0), (0.0, 10.0))
    with pytest.raises(ValueError, match=r"the region names 'thetta' \(did you mean 'theta'\?\)"):
        mismatch_bound(ctl, hf.models.pvtol(0.05), dict(REGION, thetta=(0, 1)))
    with pytest.raises(TypeError, match="region must be a Region or a mapping"):
        mismatch_bound(ctl, hf.models.pvtol(0.05), [(-1, 1)] * 8)
    # a noise model gives its own bound (a Gaussian has none)
    assert mismatch_bound(ctl, hf.models.pvtol(0.0), FULL, noise=ConstantBias(1e-3)).noise is not None
    with pytest.raises(ValueError, match="has no bound"):
        mismatch_bound(ctl, hf.models.pvtol(0.0), FULL, noise=GaussianNoise(1e-3))


def _coupled(eps: float):
    """Two double integrators; the plant couples them where the design does not: y1'' = w1 + ε sin(y2) and
    y2'' = (1 + ε cos y1) w2 (a mismatch that the auxiliary chain y2 feeds and receives)."""

    y1, y2, v1, v2 = sp.symbols("y1 y2 v1 v2", real=True)
    w1, w2 = sp.symbols("w1 w2", real=True)
    e = sp.Symbol("epsilon", real=True)
    return hf.ControlAffineSystem(
        states=(y1, y2, v1, v2), inputs=(w1, w2), f=[v1, v2, e * sp.sin(y2), 0],
        g=[[0, 0], [0, 0], [1, 0], [0, 1 + e * sp.cos(y1)]], outputs=[y1, y2], params={e: eps}, name="coupled",
    )  # fmt: skip


@pytest.mark.parametrize("reference", ["constant", "moving"])
def test_auxiliary_loops_are_part_of_the_bound(reference):
    """y2 is left to an auxiliary loop (as the quadrotor's yaw): its error drives the mismatch of y1, and the
    mismatch of its own input gain perturbs it; every run in the region stays under the bound."""
    from hierflat.controllers import ChainLayout, TrackingLoop

    lin = hf.feedback_linearize(_coupled(0.0))

    layout = ChainLayout.of(lin, ["y1"], 2)
    sys1 = layout.brunovsky()
    sf = hf.simulation_function(sys1, hf.abstract(sys1), decay=1.0)
    ref = 0.3 if reference == "constant" else (lambda t: np.array([0.3 * np.sin(t), 0.3 * np.cos(t), -0.3 * np.sin(t)]))
    plan = hf.straight_line([0.0], [1.0], 0.0, 8.0)
    ctl = hf.TwoLevelController(lin, sf, plan, outputs=["y1"], auxiliary={"y2": TrackingLoop([2.0, 2.0], ref)})
    plant = _coupled(0.2)
    region = {"y1": (-1.0, 2.0), "y2": (-1.0, 1.0)}
    mb = mismatch_bound(ctl, plant, region)
    assert mb.M.shape == (4, 4) and len(mb.c) == 2  # both chains, both inputs
    assert mb.c[1].upper > 0  # the auxiliary input's gain mismatch is counted
    rng = np.random.default_rng(5)
    for _ in range(6):
        x0 = np.array([*rng.uniform(-0.3, 0.3, 2), *rng.uniform(-0.3, 0.3, 2)])
        rb = mb.bound(x0, (0.0, 8.0))
        res = simulate(plant, ctl, x0, (0.0, 8.0), t_eval=int(8 / rb.max_step) + 2)
        chk = rb.check(res)
        assert chk.region_held and chk.held, chk.summary()
        # not vacuous: the coupling moves y1 away from the design's own error, and the bound covers the move
        assert float(np.max(np.abs(res.output_error - rb._nominal(res.t)))) > 1e-3


@pytest.mark.parametrize("reference", ["constant", "moving"])
def test_the_nominal_loop_follows_the_auxiliary_chains_as_the_controller_does(reference):
    """With no mismatch, the linear loop the bound integrates is the run itself: its error and its inputs on
    every chain (the auxiliary loop's from its own start error and reference) are the controller's."""
    from hierflat.controllers import ChainLayout, TrackingLoop
    from hierflat.robust.mismatch import _loop_of, _nominal_loop

    lin = hf.feedback_linearize(_coupled(0.0))
    sys1 = ChainLayout.of(lin, ["y1"], 2).brunovsky()
    sf = hf.simulation_function(sys1, hf.abstract(sys1), decay=1.0)
    ref = 0.3 if reference == "constant" else (lambda t: np.array([0.3 * np.sin(t), 0.3 * np.cos(t), -0.3 * np.sin(t)]))
    ctl = hf.TwoLevelController(lin, sf, hf.straight_line([0.0], [1.0], 0.0, 8.0), outputs=["y1"],
                                auxiliary={"y2": TrackingLoop([2.0, 2.0], ref)})  # fmt: skip
    x0 = np.array([0.2, -0.25, 0.1, 0.15])
    res = hf.simulate(_coupled(0.0), ctl, x0, (0.0, 8.0), method="DOP853", rtol=1e-10, atol=1e-12, t_eval=801)
    loop = _loop_of(ctl)
    assert loop.xi.tolist() == [0, 1, 2, 3] and loop.inputs.tolist() == [0, 1]  # ξ = (y1, ẏ1, y2, ẏ2)
    xi0 = lin.T(x0)
    e_aux0 = xi0[2:] - TrackingLoop([2.0, 2.0], ref).reference_derivatives(0.0)[:2]
    e0 = xi0[:2] - sf.abstraction.P @ ctl.abstract_state(0.0)
    nominal, grid, U = _nominal_loop(ctl, e0, 0.0, 8.0, None, e_aux0)
    assert np.allclose(nominal(res.t), res.output_error, atol=1e-7)
    w = np.column_stack([np.interp(grid, res.t, res.w[:, j]) for j in range(2)])
    assert np.max(np.abs(U - w)) < 1e-3 * max(1.0, np.max(np.abs(w)))


def test_simulate_reports_the_robust_bound_of_its_run(design):
    """simulate(..., robust=region) certifies, flies on a grid fine enough to check, and reports the check."""
    from hierflat.noise import ConstantBias

    ctl, mb = design
    x0 = np.array([0.1, -0.1, 0.05, 0.0, 0.0, 0.0, 1.0, 0.0])
    res = simulate(hf.models.pvtol(0.05), ctl, x0, (0.0, 10.0), robust=REGION)
    assert res.robust.held and res.robust.region_held and res.robust.bound == pytest.approx(
        mb.bound(x0, (0.0, 10.0)).value, rel=1e-9)  # fmt: skip
    assert "robust bound" in res.summary() and "the run stayed in the region" in res.summary()
    # with noise and a constant disturbance: their bounds are taken from the run's own
    res = simulate(hf.models.pvtol(0.0), ctl, x0, (0.0, 10.0), robust=FULL, noise=ConstantBias(1e-3),
                   disturbance=[0.01, -0.01])  # fmt: skip
    assert res.robust.held, res.robust.summary()
    assert res.robust.bound > simulate(hf.models.pvtol(0.0), ctl, x0, (0.0, 10.0), robust=FULL).robust.bound
    with pytest.raises(ValueError, match="cannot bound a disturbance given as a function of time"):
        simulate(hf.models.pvtol(0.0), ctl, x0, (0.0, 10.0), robust=FULL, disturbance=lambda t: [0.0, 0.0])
    with pytest.raises(TypeError, match="robust must be a hierflat.robust.MismatchBound, a Region or a mapping"):
        simulate(hf.models.pvtol(0.0), ctl, x0, (0.0, 10.0), robust=0.1)
    with pytest.raises(ValueError, match="the start is outside the region: theta = 0.9"):
        simulate(hf.models.pvtol(0.05), ctl, [0.1, -0.1, 0.9, 0, 0, 0, 1, 0], (0.0, 10.0), robust=mb)


def test_the_noise_terms_follow_the_loops_input_order():
    """Abstracting y2 and leaving y1 to an auxiliary loop puts u2 first in the loop: the noise's change of b
    (here only in u2's column, 1/(1 + 0.1 cos y1)) must sit in the column K's first row multiplies."""
    from hierflat.controllers import ChainLayout, TrackingLoop
    from hierflat.robust.mismatch import _loop_of

    lin = hf.feedback_linearize(_coupled(0.1))
    sys1 = ChainLayout.of(lin, ["y2"], 2).brunovsky()
    sf = hf.simulation_function(sys1, hf.abstract(sys1), decay=1.0)
    ctl = hf.TwoLevelController(lin, sf, hf.straight_line([0.0], [0.5], 0.0, 6.0), outputs=["y2"],
                                auxiliary={"y1": TrackingLoop([2.0, 2.0], 0.0)})  # fmt: skip
    assert _loop_of(ctl).inputs.tolist() == [1, 0]
    plant = _coupled(0.2)
    mb = mismatch_bound(ctl, plant, {"y1": (-1.0, 1.0), "y2": (-1.0, 1.5), "v1": (-2, 2), "v2": (-2, 2)}, noise=1e-3)
    N1 = mb.noise.N1
    assert np.any(N1[:, 0] > 0) and np.all(N1[:, 1] == 0)  # u2's column first
    x0 = np.array([0.1, -0.1, 0.0, 0.1])
    res = simulate(plant, ctl, x0, (0.0, 6.0), noise=hf.noise.ConstantBias(1e-3), robust=mb)
    assert res.robust.held, res.robust.summary()


def test_a_three_level_reference_started_from_the_measured_state_is_covered():
    """xi_d0="measured" starts ξ_d at T(x0 + n0): the reference carries the start's noise, and the command
    (K − K_t) Φ(t) ΔT0 more than the nominal one (a review found the envelope broken at 451 % without it)."""
    from hierflat.noise import ConstantBias

    x, xd, u = sp.symbols("x x_dot u", real=True)
    dbl = hf.ControlAffineSystem(states=[x, xd], inputs=[u], f=[xd, 0], g=[[0], [1]], outputs=[x], name="dbl")
    lin = hf.feedback_linearize(dbl)
    sf = hf.simulation_function(lin.linear_system, hf.abstract(lin.linear_system), decay=5.0)
    plan = hf.straight_line([0.0], [1.0], 0.0, 10.0)
    region = {"x": (-2, 3), "x_dot": (-2, 2)}
    for xi_d0 in ("measured", [0.0, 0.0]):
        ctl = hf.ThreeLevelController(lin, sf, plan, tracking_poles=[-0.5, -0.5], xi_d0=xi_d0)
        for bias in ([0.01, 0.0], [0.0, 0.01], [0.01, -0.01]):
            mb = mismatch_bound(ctl, dbl, region, noise=np.abs(bias))
            res = simulate(dbl, ctl, [0.0, 0.0], (0.0, 10.0), noise=ConstantBias(bias), robust=mb)
            assert res.robust.held, (xi_d0, bias, res.robust.summary())


def test_a_disturbance_through_an_input_transformation_is_enclosed_as_it_acts():
    """With an input transformation the disturbance is added to the transformed inputs: it reaches ξ̇ as
    J g β d.  G must dominate |J g β| at every point of the region (sampled here)."""
    from hierflat.robust.mismatch import _loop_of
    from hierflat.sim.plant_loop import design_plant

    lin = hf.feedback_linearize(hf.models.pvtol(0.05, outputs="flat"), prolong="auto")
    assert lin.input_transform is not None
    sf = hf.simulation_function(lin.linear_system, hf.abstract(lin.linear_system), decay=1.0)
    ctl = hf.TwoLevelController(lin, sf, hf.straight_line([0, 0.05], [2, 1.05], 0.0, 10.0))
    plant = hf.models.pvtol(0.05, outputs="flat")
    ext = lin.extended_system
    region = {"theta": (-0.7, 0.7), "theta_dot": (-2.5, 2.5)}
    region.update({n: (-1.0, 1.0) for n in ext.state_names if n not in region})
    mb = mismatch_bound(ctl, plant, region, disturbance=[0.05, 0.05])
    driven = design_plant(plant, lin)
    pv = {k: float(v) for k, v in driven.params.items()}
    dv = {k: float(v) for k, v in ext.params.items()}
    J = sp.Matrix(lin.T_expr).xreplace(dv).jacobian(list(ext.states))
    table = {str(s): s for s in ext.states}
    g = sp.Matrix(driven.g).xreplace(pv).applyfunc(lambda e: e.xreplace({s: table[str(s)] for s in e.free_symbols
                                                                          if str(s) in table}))  # fmt: skip
    Gd = sp.zeros(ext.n, g.shape[1])
    Gd[: g.shape[0], :] = g
    f = sp.lambdify(list(ext.states), (J * Gd)[list(_loop_of(ctl).xi), :], "numpy")
    rng = np.random.default_rng(0)
    lo = np.array([region[n][0] for n in ext.state_names])
    hi = np.array([region[n][1] for n in ext.state_names])
    for _ in range(200):
        assert np.all(np.abs(np.asarray(f(*rng.uniform(lo, hi)), dtype=float)) <= mb.disturbance.G + 1e-12)


def test_a_region_where_the_plant_is_undefined_is_refused_at_the_certificate():
    x, v, u = sp.symbols("x v u", real=True)
    k = sp.Symbol("k", real=True)

    def model(kv):
        return hf.ControlAffineSystem(states=[x, v], inputs=[u], f=[v, k / x], g=[[0], [1]], outputs=[x],
                                      params={k: kv}, name="gap")  # fmt: skip

    lin = hf.feedback_linearize(model(0.0))
    sf = hf.simulation_function(lin.linear_system, hf.abstract(lin.linear_system), decay=1.0)
    ctl = hf.TwoLevelController(lin, sf, hf.straight_line([0.5], [1.0], 0.0, 5.0))
    with pytest.raises(ValueError, match="the mismatch is unbounded over the region"):
        mismatch_bound(ctl, model(0.1), {"x": (-1.0, 1.0)})
    from hierflat.robust import largest_noise

    with pytest.raises(ValueError, match="the mismatch is unbounded over the region"):
        largest_noise(ctl, model(0.1), {"x": (-1.0, 1.0), "v": (-1, 1)})
    with pytest.raises(ValueError, match="allowed must be a finite number > 0"):
        largest_noise(ctl, model(0.1), {"x": (0.2, 1.0), "v": (-1, 1)}, allowed=float("nan"), x0=[0.5, 0],
                      t_span=(0, 5))  # fmt: skip
    with pytest.raises(ValueError, match="the noise bound of x must be a number >= 0, got 'abc'"):
        mismatch_bound(ctl, model(0.1), {"x": (0.2, 1.0), "v": (-1, 1)}, noise={"x": "abc"})


def test_a_fast_moving_auxiliary_reference_is_not_lost_between_the_grid_points():
    """A reference at the bound's grid's Nyquist frequency is ~0 at every grid point: its y_d^(r) is sampled
    within each step too, so its bound stays of the size of a slightly slower one's (a review found 4e-13)."""
    from hierflat.controllers import ChainLayout, TrackingLoop
    from hierflat.robust.mismatch import _time_grid

    y1, y2, v1, v2 = sp.symbols("y1 y2 v1 v2", real=True)
    w1, w2 = sp.symbols("w1 w2", real=True)
    e = sp.Symbol("e", real=True)

    def model(ev):
        return hf.ControlAffineSystem(states=(y1, y2, v1, v2), inputs=(w1, w2), f=[v1, v2, 0, 0],
                                      g=[[0, 0], [0, 0], [1, e * sp.sin(y2)], [0, 2]], outputs=[y1, y2],
                                      params={e: ev}, name="fast reference")  # fmt: skip

    lin = hf.feedback_linearize(model(0.0))
    sys1 = ChainLayout.of(lin, ["y1"], 2).brunovsky()
    sf = hf.simulation_function(sys1, hf.abstract(sys1), decay=1.0)
    plan = hf.straight_line([0.0], [0.0], 0.0, 8.0)

    def bound(omega):
        a = min(1.0 / omega, 0.015)

        def ref(t):
            return np.array([a * np.sin(omega * t), a * omega * np.cos(omega * t), -a * omega**2 * np.sin(omega * t)])

        ctl = hf.TwoLevelController(lin, sf, plan, outputs=["y1"], auxiliary={"y2": TrackingLoop([3.0, 3.0], ref)})
        mb = mismatch_bound(ctl, model(0.3), {"y1": (-0.5, 0.5), "y2": (-0.02, 0.02), "v1": (-1, 1), "v2": (-1.5, 1.5)})
        return mb.bound([0.0, 0.0, 0.0, a * omega], (0.0, 8.0)).value, ctl

    slower, ctl = bound(1.0)
    step = float(np.diff(_time_grid(ctl, 0.0, 8.0))[0])
    near, _ = bound(0.97 * np.pi / step)
    at, _ = bound(np.pi / step)
    assert at >= 0.3 * near > 0.1 * slower


def test_a_mismatch_of_many_state_functions_is_enclosed_in_a_ball(design, monkeypatch):
    # beyond MAX_VERTEX_FUNCTIONS functions (2^k vertices) the mismatch is enclosed in the ball around the centre
    # of their intervals (was NotImplementedError); forced here on the PVTOL's three functions
    from hierflat.robust import mismatch as mm

    ctl, mb = design
    monkeypatch.setattr(mm, "MAX_VERTEX_FUNCTIONS", 0)
    ball = mismatch_bound(ctl, hf.models.pvtol(0.05), REGION)
    assert ball.vertices == () and ball.mismatch_radius > 0 and 0 < ball.rate
    # the ball holds the vertices' hull, so M's decay holds at every vertex, recomputed here from M alone
    sf = ctl.simulation_function
    A, B, K = sf.system.A, sf.system.B, sf.K
    assert min(mm._decay_at(ball.M, A + (B + D) @ K) for D in mb.vertices) >= ball.rate
    centre = sum(mb.vertices) / len(mb.vertices)
    assert max(np.linalg.norm(D - centre, 2) for D in mb.vertices) <= ball.mismatch_radius
    # and every run that stays in the region stays under its (more conservative) bound
    plant = hf.models.pvtol(0.05)
    x0 = np.array([0.1, -0.1, 0.05, 0.0, 0.05, -0.05, 1.0, 0.0])
    res = simulate(plant, ctl, x0, (0.0, 10.0))
    chk_ball, chk = ball.bound(x0, (0.0, 10.0)).check(res), mb.bound(x0, (0.0, 10.0)).check(res)
    assert chk_ball.region_held and chk_ball.held and chk.held
    assert ball.bound(x0, (0.0, 10.0)).value >= mb.bound(x0, (0.0, 10.0)).value * (1 - 1e-9)


def test_an_error_above_a_tiny_bound_but_within_the_slack_is_not_called_a_small_share():
    from hierflat.robust import RobustCheck

    text = RobustCheck(True, True, None, 3.6e-4, 3.609e-12, 2.602e-12).summary()  # (a start on the plan)
    assert "above the bound by 1.01e-12, within the check's slack" in text and "% of the envelope" not in text
    assert "at most 50% of the envelope" in RobustCheck(True, True, None, 0.5, 0.5, 1.0).summary()
