"""Obstacles and workspaces: clearances against brute force, separating planes, piecewise plans, margins."""

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from hierflat import LinearSystem, simulation_function
from hierflat.planning import Ball, Box, Polytope, Workspace, constant_margin, design_margin
from hierflat.planning.piecewise import PiecewisePolynomialPlan, bezier_to_power


def _box_as_polytope(lo, hi):
    D = len(lo)
    A = np.vstack([np.eye(D), -np.eye(D)])
    return Polytope(A, np.r_[hi, -np.asarray(lo)])


def _surface_distance(obs, y, n=200_000, seed=0):
    """Distance from y to the obstacle by sampling the obstacle densely (an upper bound, tight)."""
    rng = np.random.default_rng(seed)
    if isinstance(obs, Ball):
        d = rng.normal(size=(n, obs.dim))
        pts = obs.center + obs.radius * d / np.linalg.norm(d, axis=1, keepdims=True)
    else:
        lo, hi = obs.lower, obs.upper
        pts = rng.uniform(lo, hi, size=(n, lo.size))
        # project a share onto faces (the nearest point outside is on the boundary)
        k = rng.integers(0, lo.size, n)
        side = rng.integers(0, 2, n).astype(bool)
        pts[np.arange(n), k] = np.where(side, hi[k], lo[k])
    return float(np.min(np.linalg.norm(pts - y, axis=1)))


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-5, 5), min_size=3, max_size=3), st.integers(0, 1))
def test_box_and_ball_clearance_is_the_distance_outside(y, which):
    y = np.array(y)
    obs = Box([-1.0, -0.5, 0.0], [1.0, 0.5, 2.0]) if which == 0 else Ball([0.3, -0.2, 0.5], 1.2)
    c = float(obs.clearance(y))
    if c > 0:
        assert c == pytest.approx(_surface_distance(obs, y), abs=2e-2)
    else:  # inside: minus the depth, never more than the distance to the boundary
        assert -c <= _surface_distance(obs, y) + 1e-9


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-4, 4), min_size=2, max_size=2), st.lists(st.floats(-4, 4), min_size=2, max_size=2))
@example([2.5, -2.054092622506315], [0.13754396221678267, 2.0])  # through the box's corner: a face knot
def test_segment_clearance_is_the_minimum_along_the_segment(p, q):  # (rounded to +2e-16 was taken as the minimum)
    p, q = np.array(p), np.array(q)
    s = np.linspace(0, 1, 20001)[:, None]
    pts = p + s * (q - p)
    for obs in (Box([-1, -1], [0.5, 2.0]), Ball([1.0, 0.5], 0.7), _box_as_polytope([-1, -1], [0.5, 2.0])):
        exact = float(np.min(obs.clearance(pts)))
        got = obs.segment_clearance(p, q)
        assert got <= exact + 1e-9  # never more than along the segment
        assert got >= exact - 1e-3 * max(1.0, float(np.linalg.norm(q - p)))


def test_polytope_clearance_is_a_lower_bound_and_exact_inside():
    tri = Polytope([[0, -1], [-1, 0], [1, 1]], [0, 0, 1])  # the triangle (0,0), (1,0), (0,1)
    rng = np.random.default_rng(1)
    y = rng.uniform(-2, 3, size=(2000, 2))
    c = tri.clearance(y)
    # the true distance: to the triangle's sampled boundary
    edge = np.linspace(0, 1, 4001)[:, None]
    bnd = np.vstack([edge * [1, 0], edge * [0, 1], [1, 0] + edge * [-1, 1]])
    true = np.min(np.linalg.norm(y[:, None, :] - bnd[None], axis=2), axis=1)
    outside = c > 0
    assert np.all(c[outside] <= true[outside] + 1e-9)
    assert np.allclose(-c[~outside], true[~outside], atol=1e-3)


@pytest.mark.parametrize(
    "obs",
    [Box([2, 2], [3, 4]), Ball([2.5, 3.0], 0.8), Polytope([[0, -1], [-1, 0], [1, 1]], [-2, -2, 6.5])],
    ids=["box", "ball", "polytope"],
)
def test_separating_plane_keeps_the_obstacle_on_one_side_and_the_segment_beyond_its_distance(obs):
    p, q = np.array([0.0, 0.0]), np.array([5.0, 0.5])
    n, c = obs.separating_plane(p, q)
    d = obs.segment_clearance(p, q)
    assert np.linalg.norm(n) == pytest.approx(1.0)
    # the obstacle's points all lie in n.y <= c (sampled densely)
    rng = np.random.default_rng(2)
    pts = rng.uniform(-1, 7, size=(200_000, 2))
    inside = pts[obs.clearance(pts) <= 0]
    assert inside.size and np.max(inside @ n) <= c + 1e-6
    # the segment lies in n.y >= c + d (d its distance for a box or ball; a lower bound for a polytope)
    seg = p + np.linspace(0, 1, 1001)[:, None] * (q - p)
    assert np.min(seg @ n) >= c + (d if not isinstance(obs, Polytope) else 0.0) - 1e-6


def test_bad_shapes_say_what_is_wrong():
    with pytest.raises(ValueError, match="lower < upper"):
        Box([0, 0], [1, 0])
    with pytest.raises(ValueError, match="positive"):
        Ball([0, 0], -1)
    with pytest.raises(ValueError, match="bounded"):
        Polytope([[1, 0], [0, 1], [1, 1]], [1, 1, 1])  # unbounded
    with pytest.raises(ValueError, match="2-D"):
        Workspace([0, 0], [1, 1], obstacles=[Ball([0, 0, 0], 1.0)])
    with pytest.raises(TypeError, match="Box, Ball or Polytope"):
        Workspace([0, 0], [1, 1], obstacles=[(0.5, 0.5)])


def test_workspace_clearance_is_the_smallest_part_and_names_it():
    ws = Workspace([0, 0], [10, 10], obstacles=[Ball([5, 5], 1.0), Box([8, 0], [9, 2])])
    assert float(ws.clearance([5.0, 7.5])) == pytest.approx(1.5)
    assert float(ws.clearance([0.2, 5.0])) == pytest.approx(0.2)
    assert "boundary" in ws.nearest([0.2, 5.0])
    assert "Ball" in ws.nearest([5.0, 6.5])


def test_bezier_pieces_match_their_control_polygon_ends_and_the_plan_reports_its_continuity():
    P = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [2.0, 1.0]])
    c = bezier_to_power(P)
    plan = PiecewisePolynomialPlan([0.0, 2.0], c[None])
    assert np.allclose(plan.z(0.0), P[0]) and np.allclose(plan.z(2.0), P[-1])
    assert np.allclose(plan.v(0.0), 3 * (P[1] - P[0]) / 2.0)  # d (P1 - P0) / T
    # two pieces joined with a kink: continuous position only
    Q = P[::-1] * [1, -1] + [4, 1]
    plan2 = PiecewisePolynomialPlan([0.0, 1.0, 2.0], np.stack([c, bezier_to_power(Q)]))
    assert plan2.continuity == (0 if np.allclose(P[-1], Q[0]) else -1)


def test_margins_decay_from_the_start_value_to_gamma():
    sf = simulation_function(LinearSystem.brunovsky([2]), decay=2.0)
    m = design_margin(sf, start_value=1.0)
    t = np.linspace(0, 10, 50)
    vals = m.at(t, 0.5)
    assert vals[0] == pytest.approx(1.0, rel=1e-6)
    assert vals[-1] == pytest.approx(float(sf.gamma(0.5)) * sf.decay / min(sf.decay, sf.certificate().certified_decay),
                                     rel=1e-3)  # fmt: skip
    assert np.all(np.diff(vals) <= 1e-12) or np.all(np.diff(vals) >= -1e-12)  # monotone
    assert float(m.over(1.0, 2.0, 0.5)) == pytest.approx(max(m.at(1.0, 0.5), m.at(2.0, 0.5)))
    assert float(constant_margin(0.3).at(5.0, 9.0)) == 0.3
    with pytest.raises(ValueError, match="either xi0"):
        design_margin(sf)
    with pytest.raises(ValueError, match=">= 0"):
        constant_margin(-1)
