"""Geometry in the planned outputs' space: a workspace box with convex obstacles.

Obstacles are :class:`Box` (axis-aligned), :class:`Ball` and :class:`Polytope`
(halfspace form ``A y ≤ b``) in 2-D or 3-D (any dimension works).  Every shape
answers two queries on points ``y`` of shape ``(..., dim)``:

* ``clearance(y)`` — a lower bound on the Euclidean distance from ``y`` to the
  shape, negative inside (minus the depth: the distance to the boundary).
  It is exact for boxes and balls, and inside polytopes; outside a polytope it is
  ``max_n (nᵀy − h(n))`` over the faces' normals and evenly spread directions (h the
  support function), never more than the distance and within a fraction of a percent
  of it.  Every clearance is 1-Lipschitz in ``y``, which is what the
  certificate of a plan uses between its grid points.
* ``segment_clearance(p, q)`` — the same bound for the whole segment [p, q]
  (its smallest value along the segment; the function is convex along it).

:class:`Workspace` adds the bounds of the free space (a box the outputs must stay
in) and reports the smallest clearance to all of it, and which part is nearest.
"""

from __future__ import annotations

import abc
import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["Obstacle", "Box", "Ball", "Polytope", "Workspace"]

# iterations of the golden-section search along a segment (each shrinks the interval by 0.618: 1e-26 of it)
_GOLDEN_ITERATIONS = 120


def _vector(a, what: str, dim: int | None = None) -> np.ndarray:
    try:
        v = np.array(a, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a list of numbers, got {a!r}") from None
    if v.size == 0 or not np.all(np.isfinite(v)):
        raise ValueError(f"{what} must be finite numbers, got {a!r}")
    if dim is not None and v.size != dim:
        raise ValueError(f"{what} must have {dim} entries (the workspace's dimension), got {v.size}")
    v.setflags(write=False)
    return v


def _points(y, dim: int) -> np.ndarray:
    p = np.asarray(y, dtype=float)
    if p.shape[-1:] != (dim,):
        raise ValueError(f"points must have shape (..., {dim}), got {p.shape}")
    return p


class Obstacle(abc.ABC):
    """A convex obstacle in output space (base of :class:`Box`, :class:`Ball`, :class:`Polytope`)."""

    dim: int

    @abc.abstractmethod
    def clearance(self, y) -> np.ndarray:
        """Lower bound on the distance from points ``y (..., dim)`` to the obstacle (negative inside)."""

    @abc.abstractmethod
    def closest_point(self, y) -> np.ndarray:
        """The obstacle's point nearest to ``y`` (one point, shape ``(dim,)``; ``y`` outside the obstacle)."""

    def segment_clearance(self, p, q) -> float:
        """The smallest :meth:`clearance` along the segment [p, q] (golden-section search: it is convex)."""
        p, q = _points(p, self.dim), _points(q, self.dim)
        return float(self.clearance(p + _segment_argmin(self, p, q) * (q - p)))

    def separating_plane(self, p, q) -> tuple[np.ndarray, float]:
        """A plane ``nᵀy = c`` (``‖n‖ = 1``) with the obstacle in ``nᵀy ≤ c`` and [p, q] in ``nᵀy ≥ c + d``.

        ``d`` is the segment's distance to the obstacle (through the closest pair
        of the two convex sets).  Refused when the segment meets the obstacle.
        """
        p, q = _points(p, self.dim), _points(q, self.dim)
        s = p + _segment_argmin(self, p, q) * (q - p)
        b = self.closest_point(s)
        gap = s - b
        d = float(np.linalg.norm(gap))
        if not d > 0.0:
            raise ValueError(f"the segment {p.tolist()} -> {q.tolist()} meets {self!r}: no plane separates them")
        n = gap / d
        # the closest pair's plane: the obstacle lies in n.y <= n.b, the segment in n.y >= n.s = n.b + d
        return n, float(n @ b)

    @abc.abstractmethod
    def expanded(self, margin: float) -> Obstacle:
        """The obstacle grown by ``margin`` (an outer approximation for polytopes: faces moved out)."""


def _segment_argmin(obs: Obstacle, p: np.ndarray, q: np.ndarray) -> float:
    """τ in [0, 1] minimising the obstacle's (convex) distance at p + τ(q − p)."""
    if np.allclose(p, q):
        return 0.0
    exact = getattr(obs, "_segment_tau", None)
    tau = exact(p, q) if exact is not None else None
    if tau is not None:
        return tau

    def f(y):  # the convex function minimised along the segment
        return float(obs.clearance(y))

    lo, hi = 0.0, 1.0
    g = 0.5 * (np.sqrt(5.0) - 1.0)
    a, b = hi - g * (hi - lo), lo + g * (hi - lo)
    fa, fb = f(p + a * (q - p)), f(p + b * (q - p))
    for _ in range(_GOLDEN_ITERATIONS):
        if fa <= fb:
            hi, b, fb = b, a, fa
            a = hi - g * (hi - lo)
            fa = f(p + a * (q - p))
        else:
            lo, a, fa = a, b, fb
            b = lo + g * (hi - lo)
            fb = f(p + b * (q - p))
        if hi - lo < 1e-15:
            break
    cands = [0.0, 1.0, 0.5 * (lo + hi)]
    vals = [f(p + c * (q - p)) for c in cands]
    return cands[int(np.argmin(vals))]


@dataclass(frozen=True)
class Box(Obstacle):
    """An axis-aligned box ``lower ≤ y ≤ upper`` (a column: a box as tall as the workspace).

    Examples
    --------
    >>> Box([0, 0], [1, 1]).clearance([[2.0, 0.5], [0.5, 0.5]]).tolist()
    [1.0, -0.5]
    """

    lower: np.ndarray
    upper: np.ndarray

    def __post_init__(self):
        lo = _vector(self.lower, "Box lower")
        hi = _vector(self.upper, "Box upper", lo.size)
        if np.any(hi <= lo):
            i = int(np.argmax(hi <= lo))
            raise ValueError(f"Box needs lower < upper in every coordinate; coordinate {i}: {lo[i]:g} >= {hi[i]:g}")
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)

    @property
    def dim(self) -> int:
        return int(self.lower.size)

    def clearance(self, y) -> np.ndarray:
        y = _points(y, self.dim)
        out = np.maximum(self.lower - y, y - self.upper)  # > 0 outside along that axis
        outside = np.linalg.norm(np.maximum(out, 0.0), axis=-1)
        inside = np.minimum(np.max(out, axis=-1), 0.0)
        return outside + inside

    def closest_point(self, y) -> np.ndarray:
        return np.clip(_points(y, self.dim), self.lower, self.upper)

    def _segment_tau(self, p, q) -> float:
        # the squared distance is piecewise quadratic in τ, with knots where a coordinate crosses a face
        d = q - p
        with np.errstate(divide="ignore", invalid="ignore"):
            knots = np.concatenate([(self.lower - p) / d, (self.upper - p) / d])
        knots = knots[np.isfinite(knots) & (knots > 0.0) & (knots < 1.0)]
        knots = np.unique(np.concatenate([[0.0, 1.0], knots]))
        cands = list(knots)
        for lo_t, hi_t in zip(knots[:-1], knots[1:]):
            y = p + 0.5 * (lo_t + hi_t) * d
            below, above = y < self.lower, y > self.upper
            tgt = np.where(below, self.lower, self.upper)
            act = below | above
            if not act.any():
                # this piece runs inside the box: the segment enters it (its knots, on the faces, may
                # round to a clearance just above zero and must not be taken for the minimum)
                return None
            den = float(d[act] @ d[act])
            if den > 0.0:
                cands.append(min(hi_t, max(lo_t, float(((tgt[act] - p[act]) @ d[act]) / den))))
        cands = np.array(cands)
        vals = self.clearance(p + cands[:, None] * d)
        if np.min(vals) <= 0.0:
            return None  # (the segment enters the box: its deepest point, by the general search)
        return float(cands[int(np.argmin(vals))])

    def expanded(self, margin: float) -> Box:
        return Box(self.lower - margin, self.upper + margin)

    def __repr__(self) -> str:
        return f"Box({self.lower.tolist()}, {self.upper.tolist()})"


@dataclass(frozen=True)
class Ball(Obstacle):
    """A ball ``‖y − center‖ ≤ radius`` (a circle in 2-D)."""

    center: np.ndarray
    radius: float

    def __post_init__(self):
        object.__setattr__(self, "center", _vector(self.center, "Ball center"))
        r = float(self.radius)
        if not (np.isfinite(r) and r > 0.0):
            raise ValueError(f"Ball radius must be a positive number, got {self.radius!r}")
        object.__setattr__(self, "radius", r)

    @property
    def dim(self) -> int:
        return int(self.center.size)

    def clearance(self, y) -> np.ndarray:
        return np.linalg.norm(_points(y, self.dim) - self.center, axis=-1) - self.radius

    def _segment_tau(self, p, q) -> float:
        d = q - p
        dd = float(d @ d)
        return 0.0 if dd == 0.0 else min(1.0, max(0.0, float((self.center - p) @ d) / dd))

    def closest_point(self, y) -> np.ndarray:
        d = _points(y, self.dim) - self.center
        n = float(np.linalg.norm(d))
        return self.center.copy() if n == 0.0 else self.center + d * (min(n, self.radius) / n)

    def expanded(self, margin: float) -> Ball:
        return Ball(self.center, self.radius + margin)

    def __repr__(self) -> str:
        return f"Ball({self.center.tolist()}, {self.radius:g})"


@dataclass(frozen=True)
class Polytope(Obstacle):
    """A bounded convex polytope in halfspace form ``A y ≤ b`` (one row per face).

    ``clearance`` is ``max_n (nᵀy − h(n))`` over the faces' normals and evenly
    spread unit directions (h the support function, from the vertices): exact
    inside, a lower bound on the distance outside (sound for certification), within
    a fraction of a percent of it near edges and corners.
    """

    A: np.ndarray
    b: np.ndarray

    def __post_init__(self):
        try:
            A = np.array(self.A, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"Polytope A must be a matrix of numbers, got {self.A!r}") from None
        if A.ndim != 2 or A.shape[0] < A.shape[1] + 1 or not np.all(np.isfinite(A)):
            raise ValueError(
                f"Polytope A must be a finite (faces, dim) matrix with at least dim + 1 faces (a bounded polytope), "
                f"got shape {A.shape}"
            )
        b = _vector(self.b, "Polytope b", A.shape[0])
        norms = np.linalg.norm(A, axis=1)
        if np.any(norms == 0.0):
            raise ValueError(f"Polytope A has a zero row ({int(np.argmin(norms))}): every face needs a normal")
        A, b = A / norms[:, None], b / norms  # unit normals: b_i is then the face's offset
        A.setflags(write=False)
        b.setflags(write=False)
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "b", b)
        if not self._bounded_and_nonempty():
            raise ValueError("Polytope {A y <= b} must be bounded and have an interior (check the signs of b)")

    def _bounded_and_nonempty(self) -> bool:
        from scipy.optimize import linprog

        n = self.dim
        # a Chebyshev ball of positive radius (interior), and every direction bounded
        res = linprog(np.r_[np.zeros(n), -1.0], A_ub=np.c_[self.A, np.ones(len(self.b))], b_ub=self.b,
                      bounds=[(None, None)] * n + [(0, None)], method="highs")  # fmt: skip
        if res.status != 0 or not res.x[-1] > 1e-12:
            return False
        for d in np.vstack([np.eye(n), -np.eye(n)]):
            r = linprog(-d, A_ub=self.A, b_ub=self.b, bounds=[(None, None)] * n, method="highs")
            if r.status != 0:
                return False
        return True

    @property
    def dim(self) -> int:
        return int(self.A.shape[1])

    @functools.cached_property
    def vertices(self) -> np.ndarray:
        """The polytope's vertices (from its halfspaces, around its Chebyshev centre)."""
        from scipy.optimize import linprog
        from scipy.spatial import HalfspaceIntersection

        n = self.dim
        res = linprog(np.r_[np.zeros(n), -1.0], A_ub=np.c_[self.A, np.ones(len(self.b))], b_ub=self.b,
                      bounds=[(None, None)] * n + [(0, None)], method="highs")  # fmt: skip
        hs = HalfspaceIntersection(np.c_[self.A, -self.b], res.x[:n])
        v = np.asarray(hs.intersections, dtype=float)
        v.setflags(write=False)
        return v

    @functools.cached_property
    def _directions(self) -> tuple[np.ndarray, np.ndarray]:
        # unit directions n (the faces' normals, then evenly spread ones) and the support h(n) = max over the
        # polytope of n.y (at a vertex): for every unit n, the distance from y is at least n.y - h(n)
        n = self.dim
        k = 360 if n == 2 else 1200 if n == 3 else 64 * n
        if n == 2:
            ang = np.linspace(0.0, 2 * np.pi, k, endpoint=False)
            spread = np.c_[np.cos(ang), np.sin(ang)]
        elif n == 3:  # a Fibonacci sphere
            i = np.arange(k) + 0.5
            phi = np.arccos(1 - 2 * i / k)
            th = np.pi * (1 + 5**0.5) * i
            spread = np.c_[np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)]
        else:
            spread = np.random.default_rng(0).normal(size=(k, n))
            spread /= np.linalg.norm(spread, axis=1, keepdims=True)
        N = np.vstack([self.A, spread])
        h = np.max(self.vertices @ N.T, axis=0)
        h[: len(self.b)] = np.minimum(h[: len(self.b)], self.b)  # (a face's support is its offset)
        return N, h

    def clearance(self, y) -> np.ndarray:
        # max over the directions of n.y - h(n): exact inside (the faces give minus the depth, and no direction
        # gives more), a lower bound outside that the spread directions bring within a fraction of a percent of
        # the distance near edges and corners
        y = _points(y, self.dim)
        N, h = self._directions
        return np.max(y @ N.T - h, axis=-1)

    def closest_point(self, y) -> np.ndarray:
        from scipy.optimize import minimize

        y = _points(y, self.dim)
        x0 = np.clip(y, np.min(self.vertices, axis=0), np.max(self.vertices, axis=0))
        res = minimize(lambda x: 0.5 * float((x - y) @ (x - y)), x0, jac=lambda x: x - y, method="SLSQP",
                       constraints=[{"type": "ineq", "fun": lambda x: self.b - self.A @ x, "jac": lambda x: -self.A}],
                       options={"ftol": 1e-14, "maxiter": 200})  # fmt: skip
        x = res.x
        viol = float(np.max(self.A @ x - self.b))
        if viol > 0:  # (pull it onto the polytope: SLSQP may leave it outside by its tolerance)
            x = x - viol * (x - y) / max(np.linalg.norm(x - y), 1e-300)
        return x

    def separating_plane(self, p, q) -> tuple[np.ndarray, float]:
        # the direction of the set that separates the segment best: the plane n.y = h(n) has the polytope on
        # one side and the segment beyond it by the returned gap; a point beyond the plane by m has clearance
        # >= m in the sense of clearance() above (the same directions): the fit's corridor and the certificate
        # measure alike
        p, q = _points(p, self.dim), _points(q, self.dim)
        N, h = self._directions
        gap = np.minimum(N @ p, N @ q) - h
        k = int(np.argmax(gap))
        if not gap[k] > 0.0:
            raise ValueError(f"the segment {p.tolist()} -> {q.tolist()} meets {self!r}: no plane separates them")
        return N[k].copy(), float(h[k])

    def expanded(self, margin: float) -> Polytope:
        return Polytope(self.A, self.b + margin)

    def __repr__(self) -> str:
        return f"Polytope({len(self.b)} faces in {self.dim}-D)"


def _as_obstacle(o, i: int, dim: int) -> Obstacle:
    if not isinstance(o, Obstacle):
        raise TypeError(f"obstacles[{i}] must be a Box, Ball or Polytope of hierflat.planning, got {type(o).__name__}")
    if o.dim != dim:
        raise ValueError(f"obstacles[{i}] ({o!r}) is {o.dim}-D; the workspace is {dim}-D")
    return o


@dataclass(frozen=True)
class Workspace:
    """The box the planned outputs must stay in, with convex obstacles inside it.

    Parameters
    ----------
    lower, upper : array_like, shape (dim,)
        The workspace's bounds (the outputs' units, for example m).
    obstacles : sequence of Box, Ball or Polytope
    names : sequence of str, optional
        The flat outputs the coordinates stand for (``("x", "y", "z")``); checked
        against a plan's names.

    Examples
    --------
    >>> ws = Workspace([0, 0], [10, 10], obstacles=[Ball([5, 5], 1.0)])
    >>> float(ws.clearance([5.0, 7.0]))
    1.0
    """

    lower: np.ndarray
    upper: np.ndarray
    obstacles: tuple[Obstacle, ...] = ()
    names: tuple[str, ...] | None = None

    def __post_init__(self):
        lo = _vector(self.lower, "Workspace lower")
        hi = _vector(self.upper, "Workspace upper", lo.size)
        if np.any(hi <= lo):
            i = int(np.argmax(hi <= lo))
            raise ValueError(f"Workspace needs lower < upper; coordinate {i}: {lo[i]:g} >= {hi[i]:g}")
        if isinstance(self.obstacles, Obstacle) or not isinstance(self.obstacles, Sequence):
            raise TypeError("obstacles must be a list of Box, Ball or Polytope")
        obs = tuple(_as_obstacle(o, i, lo.size) for i, o in enumerate(self.obstacles))
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)
        object.__setattr__(self, "obstacles", obs)
        if self.names is not None:
            names = tuple(str(n) for n in self.names)
            if len(names) != lo.size:
                raise ValueError(f"names must have {lo.size} entries (one per coordinate), got {len(names)}")
            object.__setattr__(self, "names", names)

    @property
    def dim(self) -> int:
        return int(self.lower.size)

    def boundary_clearance(self, y) -> np.ndarray:
        """Distance from ``y`` to the workspace's boundary (negative outside it)."""
        y = _points(y, self.dim)
        return np.min(np.minimum(y - self.lower, self.upper - y), axis=-1)

    def clearances(self, y) -> np.ndarray:
        """Per part, shape ``(..., 1 + len(obstacles))``: the boundary first, then each obstacle's clearance."""
        y = _points(y, self.dim)
        cols = [self.boundary_clearance(y)] + [o.clearance(y) for o in self.obstacles]
        return np.stack(cols, axis=-1)

    def clearance(self, y) -> np.ndarray:
        """The smallest clearance to the boundary and every obstacle (a lower bound on the free distance)."""
        y = _points(y, self.dim)
        out = self.boundary_clearance(y)
        lo, hi, others = self._grouped
        if lo.shape[0]:  # every box at once: the same formula as Box.clearance
            flat = y.reshape(-1, 1, self.dim)
            d = np.maximum(lo - flat, flat - hi)  # (points, boxes, dim)
            box = np.linalg.norm(np.maximum(d, 0.0), axis=-1) + np.minimum(np.max(d, axis=-1), 0.0)
            out = np.minimum(out, np.min(box, axis=-1).reshape(y.shape[:-1]))
        for o in others:
            out = np.minimum(out, o.clearance(y))
        return out

    @functools.cached_property
    def _grouped(self) -> tuple[np.ndarray, np.ndarray, tuple[Obstacle, ...]]:
        boxes = [o for o in self.obstacles if isinstance(o, Box)]
        lo = np.array([b.lower for b in boxes]).reshape(-1, self.dim)
        hi = np.array([b.upper for b in boxes]).reshape(-1, self.dim)
        return lo, hi, tuple(o for o in self.obstacles if not isinstance(o, Box))

    def nearest(self, y) -> str:
        """What is nearest to the point ``y`` (for messages): ``"the workspace boundary"`` or the obstacle."""
        c = self.clearances(np.asarray(y, dtype=float).reshape(self.dim))
        k = int(np.argmin(c))
        return "the workspace boundary" if k == 0 else f"obstacles[{k - 1}] {self.obstacles[k - 1]!r}"

    def segment_clearance(self, p, q) -> float:
        """The smallest clearance along the segment [p, q] (boundary and obstacles)."""
        p, q = _points(p, self.dim), _points(q, self.dim)
        c = min(float(self.boundary_clearance(p)), float(self.boundary_clearance(q)))  # (concave: ends)
        for o in self.obstacles:
            c = min(c, o.segment_clearance(p, q))
        return c

    def describe(self) -> str:
        return (f"{self.dim}-D workspace {self.lower.tolist()} .. {self.upper.tolist()} with "
                f"{len(self.obstacles)} obstacle(s)")  # fmt: skip
