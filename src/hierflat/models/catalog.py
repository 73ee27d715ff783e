"""Other systems from the literature, written as hierflat models.

* :func:`flexible_joint` — Spong's single-link flexible-joint robot (SISO,
  relative degree 4, static feedback linearizable).
* :func:`unicycle` — the kinematic unicycle with flat outputs (x, y); static
  linearization fails, one integrator on the forward speed makes it
  linearizable (the classic dynamic extension).
* :func:`pvtol` — the planar vertical take-off and landing aircraft of Hauser,
  Sastry and Meyer (1992).  With ε = 0 it is the planar quadrotor and needs the
  thrust prolonged twice; with ε ≠ 0 the outputs (x, y) leave unstable zero
  dynamics and the model is *not* linearizable with them.
"""

from __future__ import annotations

import sympy as sp

from ..systems import ControlAffineSystem

__all__ = ["flexible_joint", "unicycle", "pvtol"]


def flexible_joint(
    inertia_link: float = 1.0,
    inertia_motor: float = 0.5,
    stiffness: float = 10.0,
    mgl: float = 2.0,
) -> ControlAffineSystem:
    """Single-link flexible-joint robot (Spong 1987).

    ``I q̈1 + MgL sin q1 + k (q1 − q2) = 0``, ``J q̈2 − k (q1 − q2) = u``,
    output the link angle ``q1`` (relative degree 4 = n).
    """
    q1, q1d, q2, q2d, u = sp.symbols("q1 q1_dot q2 q2_dot u", real=True)
    I, J, k, mgl_ = sp.symbols("I J k MgL", positive=True)
    f = [q1d, -(mgl_ * sp.sin(q1) + k * (q1 - q2)) / I, q2d, k * (q1 - q2) / J]
    g = [0, 0, 0, 1 / J]
    return ControlAffineSystem(
        states=[q1, q1d, q2, q2d],
        inputs=[u],
        f=f,
        g=g,
        outputs=[q1],
        params={I: inertia_link, J: inertia_motor, k: stiffness, mgl_: mgl},
        name="flexible joint",
    )


def unicycle() -> ControlAffineSystem:
    """Kinematic unicycle ``ẋ = v cos θ, ẏ = v sin θ, θ̇ = ω`` with outputs (x, y)."""
    x, y, th, v, om = sp.symbols("x y theta v omega", real=True)
    return ControlAffineSystem(
        states=[x, y, th],
        inputs=[v, om],
        f=[0, 0, 0],
        g=[[sp.cos(th), 0], [sp.sin(th), 0], [0, 1]],
        outputs=[x, y],
        name="unicycle",
    )


def pvtol(epsilon: float = 0.0, gravity: float = 1.0) -> ControlAffineSystem:
    """Planar VTOL aircraft (Hauser, Sastry & Meyer 1992), outputs (x, y).

    ``ẍ = −u1 sin θ + ε u2 cos θ``, ``ÿ = u1 cos θ + ε u2 sin θ − g``, ``θ̈ = u2``.
    """
    x, y, th, xd, yd, thd = sp.symbols("x y theta x_dot y_dot theta_dot", real=True)
    u1, u2 = sp.symbols("u1 u2", real=True)
    eps, g = sp.symbols("epsilon g", real=True)
    f = [xd, yd, thd, 0, -g, 0]
    G = [
        [0, 0],
        [0, 0],
        [0, 0],
        [-sp.sin(th), eps * sp.cos(th)],
        [sp.cos(th), eps * sp.sin(th)],
        [0, 1],
    ]
    return ControlAffineSystem(
        states=[x, y, th, xd, yd, thd],
        inputs=[u1, u2],
        f=f,
        g=G,
        outputs=[x, y],
        params={eps: epsilon, g: gravity},
        name=f"PVTOL (epsilon={epsilon:g})",
    )
