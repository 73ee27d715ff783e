"""Certified reach-avoid planning in the abstraction: obstacles kept farther from the plan than the bound.

The plant's planned outputs stay within the bound (7) of the plan η(t) = z(t)
(:mod:`hierflat.simfunction`), so a plan whose clearance to every obstacle
exceeds the bound at every time keeps the plant off the obstacles.  The bound
decays from V(z0, ξ0) to γ(‖v‖∞) (:class:`~hierflat.planning.margins.Margin`):
obstacles met late need a smaller margin than those met early.

How :func:`reach_avoid` resolves that the bound depends on the plan's speed and
the plan on the bound:

1. **Speed limit first.**  A speed limit ``v_max`` (given, or chosen from the
   path's length and the horizon) fixes the margin ``m(t)`` before any path is
   sought; the plan is then built under ``‖v(t)‖ ≤ v_max``.
2. **Search** on a grid of the output space (Dijkstra, scipy's compiled
   ``csgraph``) through the cells whose clearance exceeds the margin they can be
   reached at (no earlier than their distance from the start at ``v_max``), then
   shortcut to a few segments, each checked against its margin exactly.
3. **Fit** one Bézier polynomial per segment (cvxpy, Clarabel): minimum jerk,
   continuous up to the third derivative, every control point inside the
   segment's *corridor* — the halfspaces that separate the segment from each
   obstacle, moved out by the margin over the piece's time interval — and every
   velocity control point inside ``‖·‖ ≤ v_max``.  A Bézier curve lies in the
   hull of its control points (and its velocity in theirs), so the whole piece,
   not only samples of it, keeps the margin and the speed limit.
4. **Verify** independently on a time grid: the certified clearance is
   ``min_t (clearance(η(t)) − m(t))`` with the margin computed from the plan's
   own speed bound; between grid points the clearance (1-Lipschitz in space)
   changes by at most ``v̄·h/2`` and the margin (monotone) is below its larger end
   value, so the grid's value minus that is a sound lower bound.  Only a plan whose
   certified clearance is ≥ 0 is returned.

A convex QP rather than mixed-integer programming: the search picks which side
of each obstacle the plan passes (the combinatorial part) in milliseconds, and
with the sides fixed the fit is convex.
"""

from __future__ import annotations

import functools
import itertools
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from math import comb, factorial

import numpy as np

from .errors import InfeasiblePlanError
from .geometry import Obstacle, Workspace
from .margins import Margin, as_margin
from .piecewise import PiecewisePolynomialPlan, bezier_to_power

__all__ = ["Via", "ReachAvoidPlan", "ClearanceCheck", "reach_avoid", "certify_clearance"]

#: Bézier degree of each piece, the derivatives kept continuous, and the one whose energy is minimised.
DEGREE, CONTINUITY, SMOOTHED = 7, 3, 3

#: Parts of each piece whose velocity control points the fit keeps under the speed limit.
SPEED_SPLITS = 4


@dataclass(frozen=True)
class Via:
    """A region the plan must pass through, optionally inside a time window.

    ``region`` is a Box, Ball or Polytope; the plan reaches a point of it that is
    at least the margin inside (so that the plant is inside too) at a time in
    ``window = (earliest, latest)``.
    """

    region: Obstacle
    window: tuple[float, float] | None = None

    def __post_init__(self):
        if not isinstance(self.region, Obstacle):
            raise TypeError(f"Via region must be a Box, Ball or Polytope, got {type(self.region).__name__}")
        if self.window is not None:
            if isinstance(self.window, str) or np.size(self.window) != 2:
                raise ValueError(f"Via window must be a pair (earliest, latest), got {self.window!r}")
            a, b = (float(v) for v in self.window)
            if not (np.isfinite(a) and np.isfinite(b) and a <= b):
                raise ValueError(f"Via window must be (earliest, latest) with earliest <= latest, got {self.window}")
            object.__setattr__(self, "window", (a, b))


@dataclass(frozen=True)
class ClearanceCheck:
    """A simulated run's distance to the obstacles next to the plan's certified clearance.

    Attributes
    ----------
    min_distance : float
        The smallest clearance of the plant's outputs over the run's output times.
    at_time : float
    nearest : str
        What it came nearest to.
    max_error : float
        The largest ``‖y(t) − η(t)‖`` of the run.
    within_margin : bool
        Whether ``‖y(t) − η(t)‖ ≤ m(t)`` at every output time (what the certificate assumes).
    touched : bool
        Whether the outputs came into an obstacle or left the workspace (clearance < 0).
    certified_clearance : float
    """

    min_distance: float
    at_time: float
    nearest: str
    max_error: float
    within_margin: bool
    touched: bool
    certified_clearance: float

    def summary(self) -> str:
        return (f"closest approach {self.min_distance:.4g} at t = {self.at_time:.3g} s ({self.nearest}); "
                f"certified clearance beyond the margin {self.certified_clearance:.4g}; max |y - eta| "
                f"{self.max_error:.3g}, {'within' if self.within_margin else 'NOT within'} the margin; "
                f"{'TOUCHED an obstacle' if self.touched else 'no obstacle touched'}")  # fmt: skip


@dataclass(frozen=True, eq=False)
class ReachAvoidPlan:
    """A plan with its certificate: the plan keeps at least ``margin(t)`` from every obstacle.

    Attributes
    ----------
    plan : PiecewisePolynomialPlan
    workspace : Workspace
    margin : Margin
    speed_limit : float
        The ``v_max`` the plan was built under.
    speed_bound : float
        A certified bound on the plan's ``sup ‖v(t)‖`` (its velocity control points'); the margin
        below uses it.
    certified_clearance : float
        A sound lower bound on ``min_t (clearance(η(t)) − margin(t))`` (≥ 0).
    grid_times, grid_clearance, grid_margin : ndarray
        The verification grid: the plan's clearance and the margin there.
    path : ndarray, shape (segments + 1, dim)
        The waypoints the search found (the pieces' corridors are around its segments).
    control_points : ndarray, shape (pieces, degree + 1, dim)
    piece_margins : ndarray
        The margin each piece's corridor keeps (its largest over the piece's interval).
    timings : dict
        Seconds spent in ``search``, ``fit`` and ``certify`` (and ``cell``: the search grid's cell size).
    """

    plan: PiecewisePolynomialPlan
    workspace: Workspace
    margin: Margin
    speed_limit: float
    speed_bound: float
    certified_clearance: float
    grid_times: np.ndarray
    grid_clearance: np.ndarray
    grid_margin: np.ndarray
    path: np.ndarray
    control_points: np.ndarray
    piece_margins: np.ndarray
    timings: dict = field(default_factory=dict)
    #: With ``bound=`` a MismatchBound: the robust bound of this plan's run (its ``value`` is at most the
    #: constant margin the plan keeps; it holds while the run stays in its region: check the run with it).
    robust: object = None

    @property
    def margin_start(self) -> float:
        return float(self.grid_margin[0])

    @property
    def margin_end(self) -> float:
        return float(self.grid_margin[-1])

    def margin_at(self, t) -> np.ndarray:
        """The certified margin at times ``t`` (with this plan's speed bound)."""
        return self.margin.at(t, self.speed_bound)

    def check(self, result, outputs: Sequence[str] | None = None) -> ClearanceCheck:
        """The simulated run's closest approach to the obstacles, next to the certified clearance.

        ``result`` is a :class:`hierflat.Result` of a hierarchy flying this plan; its
        outputs named like the plan's components (or ``outputs``, or the first
        ``dim`` outputs) are compared with the workspace.
        """
        y = planned_outputs(result, self.plan, outputs)
        t = np.asarray(result.t, dtype=float)
        inside = (t >= self.plan.t0 - 1e-12) & (t <= self.plan.tf + 1e-9)
        if not np.any(inside):
            raise ValueError("the run has no output time inside the plan's interval")
        t, y = t[inside], y[inside]
        c = self.workspace.clearance(y)
        k = int(np.argmin(c))
        err = np.linalg.norm(y - self.plan.z(t), axis=-1)
        within = bool(np.all(err <= self.margin_at(t) * (1 + 1e-9) + 1e-12))
        return ClearanceCheck(float(c[k]), float(t[k]), self.workspace.nearest(y[k]), float(np.max(err)), within,
                              bool(np.min(c) < 0.0), self.certified_clearance)  # fmt: skip

    def plot(self, results=(), **kw):
        """The plan, its certified tube and the runs in ``results`` (see :func:`plot_reach_avoid`)."""
        from .figures import plot_reach_avoid

        return plot_reach_avoid(self, results, **kw)

    def to_html(self, path, results=(), **kw) -> str:
        """An interactive 3-D view (plotly) written to ``path`` (see :func:`reach_avoid_html`)."""
        from .figures import reach_avoid_html

        return reach_avoid_html(self, path, results, **kw)

    def summary(self) -> str:
        tm = ", ".join(f"{k} {v * 1e3:.0f} ms" for k, v in self.timings.items() if k != "cell")
        return (f"reach-avoid plan: {self.plan.pieces} pieces over [{self.plan.t0:g}, {self.plan.tf:g}] s, "
                f"speed <= {self.speed_bound:.3g} (limit {self.speed_limit:.3g}); margin {self.margin_start:.3g} "
                f"-> {self.margin_end:.3g}; certified clearance beyond it {self.certified_clearance:.3g} "
                f"({self.workspace.describe()}; {tm})")  # fmt: skip


def planned_outputs(result, plan, outputs=None) -> np.ndarray:
    """The outputs of a run that a plan plans, ``(N, plan.dim)``: those named ``outputs`` (default: the plan's
    ``names``; without names, the run's first ``plan.dim`` outputs)."""
    names = tuple(getattr(result, "output_names", ()) or ())
    want = outputs if outputs is not None else plan.names
    y = np.asarray(result.y, dtype=float)
    if want is not None and names:
        missing = [n for n in want if n not in names]
        if missing:
            raise ValueError(f"the run has no output named {missing} (its outputs: {list(names)})")
        return y[:, [names.index(n) for n in want]]
    return y[:, : plan.dim]


# ------------------------------------------------------------------------------------------------ the planner
def reach_avoid(
    workspace: Workspace,
    start,
    goal,
    t0: float,
    tf: float,
    *,
    bound,
    xi0=None,
    start_value: float | None = None,
    via: Sequence[Via] | None = None,
    max_speed: float | None = None,
    start_velocity=None,
    goal_velocity=None,
    names: Sequence[str] | None = None,
    hold: bool = False,
    cells: int | None = None,
    slack: float | None = None,
    grid: int = 4000,
    x0=None,
) -> ReachAvoidPlan:
    """A plan from ``start`` to ``goal`` whose clearance to every obstacle is at least the bound at every time.

    Parameters
    ----------
    workspace : Workspace
        Bounds and obstacles in the planned outputs' space.
    start, goal : array_like, shape (dim,)
        z(t0) and z(tf).
    t0, tf : float
        The horizon.
    bound : float, Margin or SimulationFunction
        The distance to keep: a number (constant tube), a :class:`Margin`
        (:func:`~hierflat.planning.design_margin`), or a design's simulation
        function with ``xi0=`` (the start of Σ1: ``controller.bound_start(x0)``)
        or ``start_value=`` (every start with ``V(z0, ξ0) ≤ start_value``); the
        latter two use the bound (7) decaying over time.
    via : sequence of Via, optional
        Regions to pass through, in order, each with an optional time window.
    max_speed : float, optional
        The speed limit ‖v‖ ≤ v_max the plan is built under (the bound's γ term
        uses it).  By default about 1.5 × the path's length over the horizon.
    start_velocity, goal_velocity : array_like, optional
        ż at the ends (zero by default; higher derivatives are zero there).
        ``goal_velocity="free"`` leaves it to the optimiser.
    names : sequence of str, optional
        The flat outputs the coordinates stand for (default: the workspace's names).
    hold : bool
        Hold z(tf) after tf (see :class:`Plan`).
    cells : int, optional
        Cells of the search grid (default 160,000 in 2-D, 64,000 in 3-D).
    slack : float, optional
        Extra clearance the search keeps beyond the margin, room for the fit to
        round corners (default half a grid cell).
    grid : int
        Times of the verification grid.
    x0 : array_like, optional
        With ``bound=`` a :class:`~hierflat.robust.MismatchBound` (a plant that differs from the design):
        the plant's extended start state.  The plan then keeps a constant margin at least the robust bound
        of its own run (planned, the robust bound recomputed for the plan, re-planned with a larger margin
        until it covers it); ``ReachAvoidPlan.robust`` holds that bound, valid while the run stays in the
        certificate's region (check the run with ``plan.robust.check(result)``).

    Returns
    -------
    ReachAvoidPlan

    Raises
    ------
    InfeasiblePlanError
        The start or the goal is inside an obstacle or closer to it than the bound;
        no path keeps the margin; the fit fails under the speed limit.  The message
        says the margin and what would give a plan (a faster-decaying design, a
        lower speed, a longer horizon).
    """
    from ..robust.mismatch import MismatchBound

    if isinstance(bound, MismatchBound):
        return _robust_reach_avoid(workspace, start, goal, t0, tf, bound, x0, xi0=xi0, start_value=start_value,
                                   via=via, max_speed=max_speed, start_velocity=start_velocity,
                                   goal_velocity=goal_velocity, names=names, hold=hold, cells=cells, slack=slack,
                                   grid=grid)  # fmt: skip
    if x0 is not None:
        raise ValueError("x0= goes with bound=MismatchBound (the robust bound of a run from x0)")
    clock = {"search": 0.0, "fit": 0.0, "certify": 0.0}
    for name, val in (("t0", t0), ("tf", tf)):
        if isinstance(val, bool) or not isinstance(val, (int, float, np.integer, np.floating)):
            raise TypeError(f"{name} must be a number (seconds), got {val!r}")
    if isinstance(grid, bool) or not isinstance(grid, (int, np.integer)) or grid < 2:
        raise ValueError(f"grid must be an integer >= 2 (times of the verification grid), got {grid!r}")
    numbers = (int, float, np.integer, np.floating)
    if max_speed is not None and (isinstance(max_speed, bool) or not isinstance(max_speed, numbers)):
        raise TypeError(f"max_speed must be a positive number or None, got {max_speed!r}")
    if isinstance(via, Via):
        raise TypeError("via must be a list of Via (in the order to visit them), e.g. via=[Via(region)]")
    if not isinstance(workspace, Workspace):
        raise TypeError(f"workspace must be a hierflat.planning.Workspace, got {type(workspace).__name__}")
    D = workspace.dim
    a = _point(start, "start", D)
    b = _point(goal, "goal", D)
    t0, tf = float(t0), float(tf)
    if not (np.isfinite(t0) and np.isfinite(tf) and tf > t0):
        raise ValueError(f"the horizon needs t0 < tf (finite), got t0 = {t0!r}, tf = {tf!r}")
    margin = as_margin(bound, t0=t0, z0=a, xi0=xi0, start_value=start_value)
    vias = tuple(via or ())
    for i, v in enumerate(vias):
        if not isinstance(v, Via):
            raise TypeError(f"via[{i}] must be a hierflat.planning.Via(region, window=None), got {type(v).__name__}")
        if v.region.dim != D:
            raise ValueError(f"via[{i}] is {v.region.dim}-D; the workspace is {D}-D")
    v_start = np.zeros(D) if start_velocity is None else _point(start_velocity, "start_velocity", D)
    free_goal = isinstance(goal_velocity, str) and goal_velocity == "free"
    if isinstance(goal_velocity, str) and not free_goal:
        raise ValueError(f"goal_velocity must be numbers or 'free', got {goal_velocity!r}")
    v_goal = None
    if not free_goal:
        v_goal = np.zeros(D) if goal_velocity is None else _point(goal_velocity, "goal_velocity", D)
    if max_speed is not None and not (np.isfinite(float(max_speed)) and float(max_speed) > 0):
        raise ValueError(f"max_speed must be a positive number, got {max_speed!r}")
    names = tuple(names) if names is not None else workspace.names
    T = tf - t0
    ncell = int(cells) if cells is not None else (160_000 if D == 2 else 64_000)
    if ncell < 4**D:
        raise ValueError(f"cells must be at least {4**D} (a 4-cell grid per axis), got {cells!r}")

    # the speed limit fixes the margin; without one, start from the straight line and adjust to the path found
    speed = float(max_speed) if max_speed is not None else max(1.5 * float(np.linalg.norm(b - a)) / T, 1e-9)
    floor = max(float(np.linalg.norm(v_start)), float(np.linalg.norm(v_goal)) if v_goal is not None else 0.0)
    speed = max(speed, 1.05 * floor) if max_speed is None else speed
    last_error = None
    adjusted = 0
    cells_grid = None
    for attempt in range(7):
        tic = time.perf_counter()
        try:
            _check_ends(workspace, margin, a, b, speed, t0, tf)
            # a moving start (end) leaves (arrives) along its velocity: a first (last) straight segment that way
            a_s = _launch(workspace, margin, a, v_start, +1.0, speed, t0, tf)
            b_s = _launch(workspace, margin, b, v_goal, -1.0, speed, t0, tf)
            cells_grid = _grid(workspace, ncell) if cells_grid is None else cells_grid
            t_launch = t0 + float(np.linalg.norm(a_s - a)) / speed
            path, legs, cell = _search(workspace, margin, a_s, b_s, vias, speed, t0, tf, ncell, slack,
                                       t_start=t_launch, grid=cells_grid)  # fmt: skip
        except InfeasiblePlanError as exc:
            if last_error is None:
                raise
            raise InfeasiblePlanError(
                f"{exc}. (This came after raising the speed limit to {speed:.3g}, which enlarges the margin, because "
                f"the fit had failed first: {last_error})"
            ) from None
        if a_s is not a:
            path = np.vstack([a, path])
            legs = (0,) + tuple(k + 1 for k in legs[1:])
        if b_s is not b:
            path = np.vstack([path, b])
            legs = legs[:-1] + (len(path) - 1,)
        clock["search"] += time.perf_counter() - tic
        length = float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))
        need = 1.5 * length / T
        if max_speed is None and need > speed * 1.001 and adjusted < 2:
            speed = need  # (the margin grows with it: search again under the new margin)
            adjusted += 1
            continue
        if length / T > speed:
            raise InfeasiblePlanError(
                f"the shortest path keeping the margin is {length:.3g} long: {length / T:.3g} on average over the "
                f"{T:g} s horizon, above the speed limit {speed:.3g}. To fix: a longer horizon (tf), a higher "
                f"max_speed (a larger margin), or a design whose bound is smaller"
            )
        tic = time.perf_counter()
        try:
            breaks = _allocate(path, legs, vias, t0, tf, speed)
            cps, piece_m = _fit(workspace, margin, path, breaks, speed, a, b, v_start, v_goal, legs)
        except InfeasiblePlanError as exc:
            clock["fit"] += time.perf_counter() - tic
            last_error = last_error or exc
            if max_speed is None and attempt < 6:
                speed *= 1.3  # (a faster plan rounds its corners more easily; its margin is larger)
                continue
            raise
        clock["fit"] += time.perf_counter() - tic
        break
    else:  # pragma: no cover - the loop raises or breaks
        raise last_error
    coeffs = np.stack([bezier_to_power(P) for P in cps])
    plan = PiecewisePolynomialPlan(breaks, coeffs, names=names, hold=hold)
    tic = time.perf_counter()
    vbar = _speed_bound(cps, breaks)
    cert = certify_clearance(plan, workspace, margin, vbar, n=grid)
    n = grid
    while cert[0] < 0 and n < 64 * grid:  # (only the between-points allowance can be negative: refine)
        n *= 4
        cert = certify_clearance(plan, workspace, margin, vbar, n=n)
    clock["certify"] = time.perf_counter() - tic
    certified, tg, cg, mg = cert
    if certified < 0:
        raise InfeasiblePlanError(
            f"the fitted plan's certified clearance is {certified:.3g} < 0 (min on the grid "
            f"{float(np.min(cg - mg)):.3g}); this should not happen with the corridors: please report it"
        )
    return ReachAvoidPlan(plan, workspace, margin, speed, vbar, certified, tg, cg, mg, path, cps, piece_m,
                          dict(clock, cell=cell))  # fmt: skip


def _robust_reach_avoid(workspace, start, goal, t0, tf, mb, x0, *, xi0, start_value, **kw) -> ReachAvoidPlan:
    """reach_avoid with the robust bound of a mismatched plant: a constant margin that covers the plan's own bound."""
    import dataclasses

    from .margins import constant_margin
    from .plans import straight_line

    if x0 is None:
        raise ValueError("bound=MismatchBound needs x0= (the plant's extended start state): the bound is of a run")
    if xi0 is not None or start_value is not None:
        raise ValueError("xi0= and start_value= go with bound=SimulationFunction; a MismatchBound takes x0=")
    if not isinstance(workspace, Workspace):
        raise TypeError(f"workspace must be a hierflat.planning.Workspace, got {type(workspace).__name__}")
    t0, tf = float(t0), float(tf)
    a = _point(start, "start", workspace.dim)
    line = straight_line(a, _point(goal, "goal", workspace.dim), t0, tf, names=kw.get("names") or workspace.names)
    margin = mb.with_plan(line).bound(x0, (t0, tf)).value  # (a first guess: the straight line's own bound)
    for _ in range(5):
        rap = reach_avoid(workspace, start, goal, t0, tf, bound=constant_margin(margin), **kw)
        rb = mb.with_plan(rap.plan).bound(x0, (t0, tf))
        if rb.value <= margin:
            return dataclasses.replace(rap, robust=rb)
        margin = 1.05 * rb.value
    raise InfeasiblePlanError(
        f"the robust bound of each plan exceeded the margin it was planned with (last: {rb.value:.3g} > "
        f"{margin / 1.05:.3g}); a smaller region, a design with a faster decay, or fewer obstacles may help"
    )


def _point(v, what: str, D: int) -> np.ndarray:
    try:
        p = np.array(v, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be {D} numbers, got {v!r}") from None
    if p.size != D or not np.all(np.isfinite(p)):
        raise ValueError(f"{what} must be {D} finite numbers (the workspace is {D}-D), got {v!r}")
    return p


def _check_ends(ws: Workspace, margin: Margin, a, b, speed, t0, tf) -> None:
    for what, p, t in (("start", a, t0), ("goal", b, tf)):
        c = float(ws.clearance(p))
        m = float(margin.at(t, speed))
        if c < 0:
            raise InfeasiblePlanError(f"the {what} {p.tolist()} is inside {ws.nearest(p)} (by {-c:.3g})")
        if c < m:
            raise InfeasiblePlanError(
                f"the {what} {p.tolist()} is {c:.3g} from {ws.nearest(p)}, closer than the margin {m:.3g} "
                f"({margin.describe(speed)}) at t = {t:g}. To fix: move the {what}, or use a design with a smaller "
                f"bound (a larger decay, a smaller start error, a lower speed)"
            )


# ------------------------------------------------------------------------------------------------ search
def _launch(ws, margin, p, vel, sign, speed, t0, tf):
    """The point a moving start leaves through (sign +1) or a moving goal is reached from (-1), or ``p`` itself.

    A straight segment along the velocity, about a tenth of the horizon at that speed long (halved until it
    keeps the margin), so that the fit's first (last) piece can start (end) with that velocity.
    """
    if vel is None or not np.any(vel):
        return p
    length = 0.1 * (tf - t0) * float(np.linalg.norm(vel))
    for _ in range(12):
        q = p + sign * length * vel / float(np.linalg.norm(vel))
        seg = (p, q) if sign > 0 else (q, p)
        t_seg = t0 if sign > 0 else tf - length / speed
        if _segment_ok(ws, margin, *seg, t_seg, speed, tf, 0.0, p):
            return q
        length *= 0.5
    return p


def _grid(ws, ncell: int):
    """The search grid: cell centres, their clearance, cells per axis and cell sizes (cached per workspace)."""
    D = ws.dim
    ext = ws.upper - ws.lower
    h = (float(np.prod(ext)) / ncell) ** (1.0 / D)
    n = np.maximum(np.ceil(ext / h).astype(int), 4)
    hs = ext / n
    axes = [ws.lower[i] + (np.arange(n[i]) + 0.5) * hs[i] for i in range(D)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, D)
    clear = np.concatenate([ws.clearance(chunk) for chunk in np.array_split(pts, max(1, pts.shape[0] // 8192))])
    return pts, clear, n, hs


def _search(ws, margin, a, b, vias, speed, t0, tf, ncell, slack, t_start, grid=None):
    """Waypoints start -> (a point of each via region) -> goal through cells that keep the margin."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    D = ws.dim
    pts, clear, n, hs = grid if grid is not None else _grid(ws, ncell)
    cell = float(np.max(hs))
    half_diag = 0.5 * float(np.linalg.norm(hs))
    sl = 0.5 * cell if slack is None else float(slack)
    if not (np.isfinite(sl) and sl >= 0):
        raise ValueError(f"slack must be a number >= 0, got {slack!r}")
    N = pts.shape[0]
    shape = tuple(int(k) for k in n)
    idx = np.arange(N).reshape(shape)
    offsets = [o for o in itertools.product((-1, 0, 1), repeat=D) if any(o) and o > (0,) * D]

    path = [a]
    legs = [0]
    here, t_lb = a, t_start
    targets = [(v.region, v.window, i) for i, v in enumerate(vias)] + [(None, None, -1)]
    for region, window, k in targets:
        # the earliest time a point y of this leg can be reached: its distance from the leg's start at the limit
        req = margin.after(t_lb + np.maximum(np.linalg.norm(pts - here, axis=1) - half_diag, 0.0) / speed, speed, tf)
        room = clear - req - sl  # a cell is free with room >= 0; an edge needs half its length more at both ends
        free = room >= 0.0
        rows, cols, wts = [], [], []
        for o in offsets:
            src = idx[tuple(slice(max(0, -d), n[i] - max(0, d)) for i, d in enumerate(o))].ravel()
            dst = idx[tuple(slice(max(0, d), n[i] - max(0, -d)) for i, d in enumerate(o))].ravel()
            length = float(np.linalg.norm(np.array(o) * hs))
            ok = np.minimum(room[src], room[dst]) >= 0.5 * length  # (clearance is 1-Lipschitz along the edge)
            rows.append(src[ok])
            cols.append(dst[ok])
            wts.append(np.full(int(ok.sum()), length))
        # the leg's start and its end (the goal, or the via region's cells deep enough inside) as extra nodes
        s_node, g_node = N, N + 1
        ok_s = _connect(
            pts, free, here, lambda j, p=here, t=t_lb: _segment_ok(ws, margin, p, pts[j], t, speed, tf, 0.0)
        )
        if not ok_s:
            raise InfeasiblePlanError(_blocked_message(ws, margin, here, speed, "leaves", t_lb))
        rows.append(np.full(len(ok_s), s_node))
        cols.append(np.array(ok_s, dtype=int))
        wts.append(np.linalg.norm(pts[ok_s] - here, axis=1))
        if region is None:

            def to_goal(j, p=here, t=t_lb):
                return _segment_ok(ws, margin, pts[j], b, t, speed, tf, 0.0, p)

            end_cells = _connect(pts, free, b, to_goal)
            if not end_cells:
                raise InfeasiblePlanError(_blocked_message(ws, margin, b, speed, "reaches", tf))
            wend = np.linalg.norm(pts[end_cells] - b, axis=1)
        else:
            deep = -region.clearance(pts)  # how far inside the region
            end_cells = np.nonzero(free & (deep >= req))[0]  # (the joint is the cell centre itself)
            if end_cells.size == 0:
                raise InfeasiblePlanError(
                    f"via[{k}] ({region!r}) has no point at least the margin ({float(np.min(req)):.3g} or more) "
                    f"inside it and clear of the obstacles. To fix: a larger region, or a smaller bound"
                )
            wend = np.full(end_cells.size, 1e-9)
        rows.append(np.asarray(end_cells, dtype=int))
        cols.append(np.full(len(end_cells), g_node))
        wts.append(wend)
        G = coo_matrix((np.concatenate(wts), (np.concatenate(rows), np.concatenate(cols))), shape=(N + 2, N + 2))
        dist, pred = dijkstra(G.tocsr(), directed=False, indices=s_node, return_predecessors=True)
        if not np.isfinite(dist[g_node]):
            what = "the goal" if region is None else f"via[{k}]"
            raise InfeasiblePlanError(
                f"no path from {here.tolist()} to {what} keeps the margin ({margin.describe(speed)}; the search "
                f"kept {sl:.3g} more for the fit, on cells of {cell:.3g}). To fix: a design with a smaller bound (a "
                f"larger decay or a smaller start error), a lower speed (a longer horizon), fewer obstacles in the "
                f"way, or, for a narrow passage, a finer search grid (cells=) and less slack (slack=)"
            )
        chain = []
        j = int(pred[g_node])
        while j != s_node and j >= 0:
            chain.append(j)
            j = int(pred[j])
        chain.reverse()
        cells_pts = [pts[j] for j in chain]
        end = b if region is None else pts[chain[-1]]
        leg = _shortcut(ws, margin, [here] + cells_pts + ([b] if region is None else []), t_lb, speed, tf, sl)
        path.extend(leg[1:])
        legs.append(len(path) - 1)
        t_lb = max(t_lb + float(np.sum(np.linalg.norm(np.diff(np.array(leg), axis=0), axis=1))) / speed,
                   window[0] if window is not None else t0)  # fmt: skip
        here = end
    return np.array(path), tuple(legs), cell


def _connect(pts, free, p, ok, tries: int = 64, keep: int = 8) -> list:
    """Up to ``keep`` of the ``tries`` free cells nearest to ``p`` that a checked segment joins to it."""
    cand = np.nonzero(free)[0]
    if cand.size == 0:
        return []
    dist = np.linalg.norm(pts[cand] - p, axis=1)
    k = min(tries, cand.size)
    near = cand[np.argpartition(dist, k - 1)[:k]]
    near = near[np.argsort(np.linalg.norm(pts[near] - p, axis=1))]
    out = []
    for j in near:
        if ok(int(j)):
            out.append(int(j))
            if len(out) >= keep:
                break
    return out


def _segment_ok(ws, margin, p, q, t_lb, speed, tf, slack, leg_start=None) -> bool:
    """Whether the segment [p, q] keeps the margin it may be reached at (plus ``slack``).

    Sound: the clearance at points ``δ`` apart along the segment, less ``δ/2`` (it is 1-Lipschitz), all
    obstacles at once; ``δ`` a twentieth of what is needed.
    """
    start = p if leg_start is None else leg_start
    need = float(margin.after(t_lb + _point_segment_distance(start, p, q) / speed, speed, tf)) + slack
    length = float(np.linalg.norm(q - p))
    step = max(0.05 * need, 1e-6 * max(1.0, length)) if need > 0 else 1e-3 * max(1.0, length)
    n = int(min(20_000, np.ceil(length / step))) + 1
    s = np.linspace(0.0, 1.0, n)[:, None]
    c = float(np.min(ws.clearance(p + s * (q - p)))) - 0.5 * length / (n - 1) if n > 1 else float(ws.clearance(p))
    return c >= need


def _point_segment_distance(c, p, q) -> float:
    d = q - p
    dd = float(d @ d)
    s = 0.0 if dd == 0 else min(1.0, max(0.0, float((c - p) @ d) / dd))
    return float(np.linalg.norm(p + s * d - c))


def _shortcut(ws, margin, pts, t_lb, speed, tf, slack) -> list:
    """Line of sight: from each kept point to a far next one whose segment keeps the margin (checked exactly).

    The farthest visible point is sought by doubling then bisection (visibility along a grid path is
    nearly monotone; whatever is chosen is checked), so a path of n cells costs O(log n) checks per segment.
    """
    out = [pts[0]]
    i = 0
    leg_start = pts[0]
    last = len(pts) - 1

    def room(k: int) -> float:
        # a leg's ends may be closer to an obstacle than margin + slack: their segments keep what there is
        t = t_lb if k == 0 else tf
        return max(0.0, float(ws.clearance(pts[k])) - float(margin.after(t, speed, tf)))

    end_room = {0: min(slack, room(0)), last: min(slack, room(last))}

    def ok(i: int, j: int) -> bool:
        sl = min(end_room.get(i, slack), end_room.get(j, slack))
        return _segment_ok(ws, margin, pts[i], pts[j], t_lb, speed, tf, sl, leg_start)

    while i < last:
        good, step = i + 1, 1
        while good + step <= last and ok(i, good + step):
            good += step
            step *= 2
        hi = min(good + step, last + 1)  # (first index not known to be visible)
        while hi - good > 1:
            mid = (good + hi) // 2
            if ok(i, mid):
                good = mid
            else:
                hi = mid
        out.append(pts[good])
        i = good
    return out


def _blocked_message(ws, margin, p, speed, verb, t) -> str:
    return (f"no free cell next to {p.tolist()}: the path {verb} it too close to {ws.nearest(p)} for the margin "
            f"{float(margin.at(t, speed)):.3g} ({margin.describe(speed)}). To fix: move the point, refine the "
            f"search grid (cells=), or use a design with a smaller bound")  # fmt: skip


# ------------------------------------------------------------------------------------------------ timing
def _allocate(path, legs, vias, t0, tf, speed) -> np.ndarray:
    """Break times: proportional to the segments' lengths, each via reached inside its window."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    seg = np.maximum(seg, 1e-9 * max(1.0, float(np.max(seg))))
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    times = t0 + (tf - t0) * cum / cum[-1]
    # the via arrivals (path index legs[k + 1]) moved into their windows, the legs between stretched to match
    anchors = [(0, t0)]
    for k, v in enumerate(vias):
        j = legs[k + 1]
        tj = times[j]
        if v.window is not None:
            lo, hi = v.window
            tj = min(max(tj, lo, anchors[-1][1]), hi)
            if tj <= anchors[-1][1] or tj >= tf:
                raise InfeasiblePlanError(
                    f"via[{k}]'s window {v.window} cannot be met in order inside [{t0:g}, {tf:g}] s"
                )
        anchors.append((j, tj))
    anchors.append((len(path) - 1, tf))
    out = times.copy()
    for (i, ti), (j, tj) in zip(anchors[:-1], anchors[1:]):
        if tj <= ti:
            raise InfeasiblePlanError(f"the path's waypoints {i} and {j} get no time between them; widen the windows")
        out[i : j + 1] = ti + (tj - ti) * (cum[i : j + 1] - cum[i]) / (cum[j] - cum[i])
        if (cum[j] - cum[i]) / (tj - ti) > speed:
            raise InfeasiblePlanError(
                f"the leg to waypoint {j} is {cum[j] - cum[i]:.3g} long in {tj - ti:.3g} s, faster than the speed "
                f"limit {speed:.3g}; widen the via windows or raise max_speed"
            )
    return out


# ------------------------------------------------------------------------------------------------ fit
def _bernstein_gram(n: int) -> np.ndarray:
    """∫_0^1 B_i,n(s) B_k,n(s) ds."""
    G = np.empty((n + 1, n + 1))
    for i in range(n + 1):
        for k in range(n + 1):
            G[i, k] = comb(n, i) * comb(n, k) / (comb(2 * n, i + k) * (2 * n + 1))
    return G


def _difference(d: int, k: int) -> np.ndarray:
    """Rows: the k-th derivative's control points (in s ∈ [0, 1]) from the d + 1 control points."""
    Dm = np.eye(d + 1)
    for r in range(k):
        Dm = (np.eye(d - r, d - r + 1, 1) - np.eye(d - r, d - r + 1)) @ Dm
    return Dm * (factorial(d) / factorial(d - k))


def _fit(ws, margin, path, breaks, speed, a, b, v_start, v_goal, legs):
    """Bézier control points of every piece (minimum jerk, C³, in the corridors, under the speed limit)."""
    import cvxpy as cp
    import scipy.sparse as sps

    D = ws.dim
    d = DEGREE
    npiece = path.shape[0] - 1
    Tj = np.diff(breaks)
    m_piece = np.asarray(margin.over(breaks[:-1], breaks[1:], speed), dtype=float)
    R = npiece * (d + 1)  # rows of X: the control points of piece j are rows j(d+1) .. j(d+1)+d
    X = cp.Variable((R, D))
    diff = [_difference(d, k) for k in range(CONTINUITY + 1)]

    def row(j: int, k: int, end: int) -> np.ndarray:
        # the k-th time derivative at the start (end=0) or end (end=-1) of piece j, as a row over X's rows
        r = np.zeros(R)
        r[j * (d + 1) : (j + 1) * (d + 1)] = diff[k][end] / Tj[j] ** k
        return r

    eq_rows, eq_vals = [row(0, 0, 0), row(npiece - 1, 0, -1)], [a, b]
    for k in range(1, CONTINUITY + 1):
        eq_rows.append(row(0, k, 0))
        eq_vals.append(v_start if k == 1 else np.zeros(D))
        if v_goal is not None or k > 1:
            eq_rows.append(row(npiece - 1, k, -1))
            eq_vals.append(v_goal if k == 1 else np.zeros(D))
    for j in range(npiece - 1):
        for k in range(CONTINUITY + 1):
            eq_rows.append(row(j, k, -1) - row(j + 1, k, 0))
            eq_vals.append(np.zeros(D))
    for j in legs[1:-1]:  # the via points: the joints the search put inside each region
        eq_rows.append(row(j - 1, 0, -1))
        eq_vals.append(path[j])
    cons = [sps.csr_matrix(np.array(eq_rows)) @ X == np.array(eq_vals)]
    # corridors: the halfspaces separating each segment from each obstacle, moved out by the piece's margin
    lo = np.repeat(ws.lower[None, :] + m_piece[:, None], d + 1, axis=0)
    hi = np.repeat(ws.upper[None, :] - m_piece[:, None], d + 1, axis=0)
    cons += [X >= lo, X <= hi]
    if ws.obstacles:
        G = [[] for _ in range(D)]
        h = []
        bad = None
        for j in range(npiece):
            p, q = path[j], path[j + 1]
            planes = [o.separating_plane(p, q) for o in ws.obstacles]
            A = np.array([pl[0] for pl in planes])
            off = np.array([pl[1] for pl in planes]) + m_piece[j]
            gap = float(np.min(A @ np.vstack([p, q]).T - off[:, None]))
            if bad is None and gap < -1e-9 * (1 + float(np.max(np.abs(off)))):
                bad = (j, gap)
            sel = sps.csr_matrix((np.ones(d + 1), (np.arange(d + 1), j * (d + 1) + np.arange(d + 1))),
                                 shape=(d + 1, R))  # fmt: skip
            for k in range(D):
                G[k].append(sps.kron(A[:, k : k + 1], sel))  # rows (plane, control point)
            h.append(np.repeat(off, d + 1))
        if bad is not None:
            j, gap = bad
            raise InfeasiblePlanError(
                f"segment {j} of the path is {-gap:.3g} closer to an obstacle than its piece's margin "
                f"{m_piece[j]:.3g} (its time interval [{breaks[j]:.3g}, {breaks[j + 1]:.3g}] s came out earlier than "
                f"the search assumed); a longer horizon or wider via windows give it more time"
            )
        lhs = sum(sps.vstack(G[k]).tocsr() @ X[:, k] for k in range(D))
        cons.append(lhs >= np.concatenate(h))
    # velocity control points of each quarter of each piece: ‖·‖ ≤ speed (the velocity stays in their hull;
    # a piece's own velocity control points alone overstate its speed by up to 3x)
    sub = _subdivision(d - 1, SPEED_SPLITS) @ diff[1]
    Dv = sps.block_diag([sub / Tj[j] for j in range(npiece)]).tocsr()
    cons.append(cp.SOC(np.full(Dv.shape[0], speed), Dv @ X, axis=1))
    # jerk energy: Σ_j T_j ∫_0^1 ‖jerk‖² ds, exact through the Bernstein Gram matrix
    Gm = _bernstein_gram(d - SMOOTHED)
    L = np.linalg.cholesky(Gm + 1e-14 * np.eye(Gm.shape[0]))
    W = sps.block_diag([np.sqrt(Tj[j]) * (L.T @ diff[SMOOTHED]) / Tj[j] ** SMOOTHED for j in range(npiece)]).tocsr()
    prob = cp.Problem(cp.Minimize(cp.sum_squares(W @ X)), cons)
    try:
        prob.solve(solver=cp.CLARABEL)
    except cp.error.SolverError as exc:
        raise InfeasiblePlanError(f"the fit's solver failed ({exc}); try a lower speed or a longer horizon") from None
    if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or X.value is None:
        raise InfeasiblePlanError(
            f"no smooth plan fits the corridors under the speed limit {speed:.3g} (solver: {prob.status}). "
            f"To fix: a higher max_speed or a longer horizon (tf), more slack for the corners (slack=)"
        )
    cps = np.asarray(X.value, dtype=float).reshape(npiece, d + 1, D)
    return cps, m_piece


@functools.lru_cache(maxsize=8)
def _subdivision(m: int, parts: int) -> np.ndarray:
    """Rows: the control points of the Bézier curve of degree m restricted to each of ``parts`` equal parts.

    The restriction of a Bézier curve to [a, b] is a Bézier curve of the same degree whose control points
    are linear in the original ones (found here by interpolation at Chebyshev points: exact up to rounding).
    """
    u = 0.5 - 0.5 * np.cos(np.pi * (np.arange(m + 1) + 0.5) / (m + 1))

    def bern(s):
        return np.array([[comb(m, k) * x**k * (1 - x) ** (m - k) for k in range(m + 1)] for x in s])

    Bu_inv = np.linalg.inv(bern(u))
    out = [Bu_inv @ bern(a + (b - a) * u) for a, b in zip(np.arange(parts) / parts, np.arange(1, parts + 1) / parts)]
    return np.vstack(out)


def _speed_bound(cps: np.ndarray, breaks: np.ndarray) -> float:
    """sup ‖ż‖ over the plan: the largest velocity control point of 32 equal parts of each piece.

    A Bézier curve lies in the convex hull of its control points, and so does each part of it, whose control
    points are those of the restriction; with 32 parts the bound is within a fraction of a percent of the peak.
    """
    d = cps.shape[1] - 1
    Tj = np.diff(breaks)
    V = d * np.diff(cps, axis=1) / Tj[:, None, None]  # (pieces, d, dim): each piece's velocity control points
    S = _subdivision(d - 1, 32)
    W = np.einsum("rk,pkd->prd", S, V)
    return float(np.max(np.linalg.norm(W, axis=-1))) * (1 + 1e-9)


# ------------------------------------------------------------------------------------------------ certificate
def certify_clearance(plan, workspace: Workspace, margin: Margin, speed_bound: float, n: int = 4000):
    """A sound lower bound on ``min_t (clearance(z(t)) − margin(t))`` over the plan's interval.

    On a grid of ``n`` times plus the plan's breaks: at grid points the clearance
    ``c_i`` and margin ``m_i`` are computed; between neighbours the clearance is
    at least ``(c_i + c_{i+1} − v̄ h)/2`` (it is 1-Lipschitz in space and ‖ż‖ ≤ v̄)
    and the margin at most ``max(m_i, m_{i+1})`` (it is monotone in time).

    Returns
    -------
    (certified, times, clearance, margin)
    """
    t = np.unique(np.concatenate([np.linspace(plan.t0, plan.tf, int(n)),
                                  np.asarray(getattr(plan, "breaks", []), dtype=float)]))  # fmt: skip
    z = plan.z(t)
    c = workspace.clearance(z)
    m = margin.at(t, speed_bound)
    h = np.diff(t)
    between = 0.5 * (c[:-1] + c[1:] - speed_bound * h) - np.maximum(m[:-1], m[1:])
    return float(min(np.min(between), np.min(c - m))), t, c, m
