"""Figures of reach-avoid plans: the tube of the certified margin around the plan, and the plant's runs.

* :func:`plot_reach_avoid` — matplotlib, 2-D (the tube filled around the plan) or 3-D (obstacles as boxes,
  the plan and the runs; the tube as rings).
* :func:`reach_avoid_html` — an interactive 3-D view (plotly), written as one self-contained HTML file.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .geometry import Ball, Box, Polytope

__all__ = ["plot_reach_avoid", "reach_avoid_html"]


def _tube_2d(z, v, m):
    n = np.stack([-v[:, 1], v[:, 0]], axis=1)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    return z + m[:, None] * n, z - m[:, None] * n


def plot_reach_avoid(plan, results: Sequence = (), *, ax=None, title: str | None = None, constant=None):
    """Draw a :class:`ReachAvoidPlan`: obstacles, the plan, its certified tube, and simulated runs.

    Parameters
    ----------
    plan : ReachAvoidPlan
    results : sequence of Result
        Runs of the plant flying the plan (their planned outputs are drawn).
    ax : matplotlib Axes, optional
        2-D axes for a 2-D workspace, 3-D axes for a 3-D one (made when omitted).
    constant : ReachAvoidPlan, optional
        A plan under a constant tube of the same certificate, drawn dashed for comparison.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon, Rectangle

    ws = plan.workspace
    t = np.linspace(plan.plan.t0, plan.plan.tf, 1500)
    z, v, m = plan.plan.z(t), plan.plan.v(t), plan.margin_at(t)
    if ws.dim == 2:
        if ax is None:
            fig, ax = plt.subplots(figsize=(7.5, 6.0))
        fig = ax.figure
        for o in ws.obstacles:
            if isinstance(o, Box):
                ax.add_patch(Rectangle(o.lower, *(o.upper - o.lower), color="0.35"))
            elif isinstance(o, Ball):
                ax.add_patch(Circle(o.center, o.radius, color="0.35"))
            elif isinstance(o, Polytope):
                ax.add_patch(Polygon(_polygon_vertices(o), color="0.35"))
        left, right = _tube_2d(z, v, m)
        ax.fill(np.r_[left[:, 0], right[::-1, 0]], np.r_[left[:, 1], right[::-1, 1]], color="tab:blue", alpha=0.2,
                lw=0, label="certified tube (margin m(t))")  # fmt: skip
        ax.plot(z[:, 0], z[:, 1], color="tab:blue", lw=1.8, label="plan η(t)")
        if constant is not None:
            zc = constant.plan.z(t)
            ax.plot(zc[:, 0], zc[:, 1], "--", color="tab:orange", lw=1.4,
                    label=f"plan under a constant tube {constant.margin_start:.2g}")  # fmt: skip
        for k, res in enumerate(results):
            y = _outputs(plan, res)
            ax.plot(y[:, 0], y[:, 1], color="tab:red", lw=0.8, alpha=0.7, label="plant" if k == 0 else None)
        ax.set_xlim(ws.lower[0], ws.upper[0])
        ax.set_ylim(ws.lower[1], ws.upper[1])
        ax.set_aspect("equal")
        names = ws.names or ("z1", "z2")
        ax.set_xlabel(names[0])
        ax.set_ylabel(names[1])
        ax.legend(loc="best", fontsize=8)
    else:
        if ax is None:
            fig = plt.figure(figsize=(9.0, 6.0))
            ax = fig.add_subplot(projection="3d")
        fig = ax.figure
        for o in ws.obstacles:
            if isinstance(o, Box):
                d = o.upper - o.lower
                ax.bar3d(*o.lower, *d, color="0.55", alpha=0.35, shade=True)
            elif isinstance(o, Ball):
                u, w = np.meshgrid(np.linspace(0, 2 * np.pi, 16), np.linspace(0, np.pi, 9))
                ax.plot_surface(o.center[0] + o.radius * np.cos(u) * np.sin(w),
                                o.center[1] + o.radius * np.sin(u) * np.sin(w),
                                o.center[2] + o.radius * np.cos(w), color="0.55", alpha=0.35)  # fmt: skip
        ax.plot(*z.T, color="tab:blue", lw=2.0, label="plan η(t)")
        for k in range(0, t.size, 60):  # the tube as rings of radius m(t) across the direction of travel
            ring = _ring(z[k], v[k], m[k])
            ax.plot(*ring.T, color="tab:blue", lw=0.5, alpha=0.5)
        for k, res in enumerate(results):
            y = _outputs(plan, res)
            ax.plot(*y.T, color="tab:red", lw=0.8, alpha=0.7, label="plant" if k == 0 else None)
        ax.set_xlim(ws.lower[0], ws.upper[0])
        ax.set_ylim(ws.lower[1], ws.upper[1])
        ax.set_zlim(ws.lower[2], ws.upper[2])
        names = ws.names or ("z1", "z2", "z3")
        ax.set_xlabel(names[0])
        ax.set_ylabel(names[1])
        ax.set_zlabel(names[2])
        ax.legend(loc="upper left", fontsize=8)
    ax.set_title(title or f"certified clearance beyond the margin {plan.certified_clearance:.3g}; "
                 f"margin {plan.margin_start:.2g} → {plan.margin_end:.2g}", fontsize=9)  # fmt: skip
    return fig


def _outputs(plan, res) -> np.ndarray:
    from .reach_avoid import planned_outputs

    return planned_outputs(res, plan.plan, None)


def _ring(c, v, r, n: int = 24) -> np.ndarray:
    d = v / max(float(np.linalg.norm(v)), 1e-12)
    a = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(d, a)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    s = np.linspace(0, 2 * np.pi, n)
    return c + r * (np.cos(s)[:, None] * e1 + np.sin(s)[:, None] * e2)


def _polygon_vertices(p: Polytope) -> np.ndarray:
    # the vertices of a 2-D polytope: pairwise intersections of its faces that satisfy every face
    pts = []
    for i in range(len(p.b)):
        for j in range(i + 1, len(p.b)):
            M = p.A[[i, j]]
            if abs(np.linalg.det(M)) < 1e-12:
                continue
            x = np.linalg.solve(M, p.b[[i, j]])
            if np.all(p.A @ x <= p.b + 1e-9):
                pts.append(x)
    pts = np.array(pts)
    c = pts.mean(axis=0)
    return pts[np.argsort(np.arctan2(pts[:, 1] - c[1], pts[:, 0] - c[0]))]


def reach_avoid_html(plan, path, results: Sequence = (), *, title: str | None = None) -> str:
    """Write an interactive 3-D view of a 3-D :class:`ReachAvoidPlan` (plotly) to ``path``; returns the path.

    The file is self-contained (plotly's JavaScript included): obstacles, the plan, its tube of the
    certified margin, and the runs in ``results``.
    """
    try:
        import plotly.graph_objects as go
    except ImportError:  # pragma: no cover - plotly is in the test and viz extras
        raise ImportError("the interactive view needs plotly: pip install 'hierflat[viz]' (or plotly)") from None
    ws = plan.workspace
    if ws.dim != 3:
        raise ValueError(f"reach_avoid_html draws 3-D workspaces; this one is {ws.dim}-D (use plot_reach_avoid)")
    data = []
    for o in ws.obstacles:
        if isinstance(o, Box):
            lo, hi = o.lower, o.upper
            xs = [lo[0], hi[0], hi[0], lo[0], lo[0], hi[0], hi[0], lo[0]]
            ys = [lo[1], lo[1], hi[1], hi[1], lo[1], lo[1], hi[1], hi[1]]
            zs = [lo[2], lo[2], lo[2], lo[2], hi[2], hi[2], hi[2], hi[2]]
            data.append(go.Mesh3d(x=xs, y=ys, z=zs, alphahull=0, color="gray", opacity=0.5, showlegend=False))
        elif isinstance(o, Ball):
            u, w = np.meshgrid(np.linspace(0, 2 * np.pi, 24), np.linspace(0, np.pi, 12))
            data.append(go.Surface(x=o.center[0] + o.radius * np.cos(u) * np.sin(w),
                                   y=o.center[1] + o.radius * np.sin(u) * np.sin(w),
                                   z=o.center[2] + o.radius * np.cos(w), showscale=False, opacity=0.5,
                                   colorscale=[[0, "gray"], [1, "gray"]]))  # fmt: skip
    t = np.linspace(plan.plan.t0, plan.plan.tf, 400)
    z, v, m = plan.plan.z(t), plan.plan.v(t), plan.margin_at(t)
    rings = np.stack([_ring(z[k], v[k], m[k], 20) for k in range(t.size)])  # (time, around, 3)
    data.append(go.Surface(x=rings[..., 0], y=rings[..., 1], z=rings[..., 2], opacity=0.25, showscale=False,
                           colorscale=[[0, "royalblue"], [1, "royalblue"]], name="certified tube"))  # fmt: skip
    data.append(go.Scatter3d(x=z[:, 0], y=z[:, 1], z=z[:, 2], mode="lines", line=dict(color="royalblue", width=5),
                             name="plan η(t)"))  # fmt: skip
    for k, res in enumerate(results):
        y = _outputs(plan, res)
        data.append(go.Scatter3d(x=y[:, 0], y=y[:, 1], z=y[:, 2], mode="lines", line=dict(color="crimson", width=2),
                                 name="plant" if k == 0 else f"plant {k}", showlegend=k == 0))  # fmt: skip
    names = ws.names or ("z1", "z2", "z3")
    fig = go.Figure(data=data)
    fig.update_layout(title=title or plan.summary().split(" (")[0],
                      scene=dict(xaxis_title=names[0], yaxis_title=names[1], zaxis_title=names[2],
                                 aspectmode="data"))  # fmt: skip
    fig.write_html(str(path), include_plotlyjs=True, full_html=True)
    return str(path)
