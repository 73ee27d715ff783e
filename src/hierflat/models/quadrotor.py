"""The paper's quadrotor (Section IV, eq. 13) and its small-yaw simplification.

Angle names follow the paper's Fig. 3: ψ = roll (about x), θ = pitch (about
y), φ = yaw (about z).  States, in the paper's order::

    [x, y, z, phi, theta, psi, x_dot, y_dot, z_dot, phi_dot, theta_dot, psi_dot]

Inputs ``w = (w1, w2, w3, w4)``: collective thrust (per unit mass) and the
three angular accelerations (pitch and roll scaled by the arm length L).
Outputs (flat outputs): ``(x, y, z, phi)``.

The paper's flat linearization prolongs the thrust twice (states ``w1,
w1_dot`` appended, new input ``w1_ddot``)::

    from hierflat import feedback_linearize
    lin = feedback_linearize(simplified_model(), prolong={"w1": 2})
"""

from __future__ import annotations

from types import MappingProxyType

import numpy as np
import sympy as sp

from ..systems import ControlAffineSystem

__all__ = [
    "full_model",
    "simplified_model",
    "STATE_NAMES",
    "UNITS",
    "PAPER_X0",
    "PAPER_XF",
    "PAPER_XE0",
    "PAPER_XI0",
    "PAPER_XIF",
]

STATE_NAMES = (
    "x", "y", "z", "phi", "theta", "psi",
    "x_dot", "y_dot", "z_dot", "phi_dot", "theta_dot", "psi_dot",
)  # fmt: skip

#: Units of the states and inputs: SI, with L in m (w1 is the thrust per unit mass; θ̈ = L w2, ψ̈ = L w3).
UNITS = MappingProxyType({
    **{k: "m" for k in ("x", "y", "z")},
    **{k: "rad" for k in ("phi", "theta", "psi")},
    **{k: "m/s" for k in ("x_dot", "y_dot", "z_dot")},
    **{k: "rad/s" for k in ("phi_dot", "theta_dot", "psi_dot")},
    "w1": "m/s²", "w2": "rad/(m·s²)", "w3": "rad/(m·s²)", "w4": "rad/s²",
})  # fmt: skip

#: The paper's desired initial state x(t0), 14 components (12 states, then w1, w1_dot).
PAPER_X0 = np.array([1, 2, 3, 0, 0.02, 0.1, 0.1, 0.1, 0.3, 0.1, 0.1, 0.1, 1, 0.1])
#: The paper's desired final state x(tf).
PAPER_XF = np.array([5, 7, 8, 0, 0.02, 0, 0.02, 0.03, 0.03, 0, 0, 0.1, 2, 0.1])
#: The paper's actual (perturbed) initial state x_e(t0) of Section IV-A.
PAPER_XE0 = np.array([1.5, 2.5, 3.5, 0, 0.02, 0, 0.01, 0.01, 0.03, 0, 0, 0.1, 10, 0.1])
#: ξ(t0) as printed in the paper (x, y, z blocks only; truncated digits).
PAPER_XI0 = np.array([1, 0.1, 0.02, 0.10, 2, 0.1, -0.09, -0.11, 3, 0.3, -8.82, 0.09])
#: ξ(tf) as printed in the paper.
PAPER_XIF = np.array([5, 0.02, 0.04, 0, 7, 0.03, 0, -0.2, 8, 0.03, -7.81, 0.1])


def _symbols():
    states = sp.symbols(" ".join(STATE_NAMES), real=True)
    inputs = sp.symbols("w1 w2 w3 w4", real=True)
    L, g = sp.symbols("L g", positive=True)
    return states, inputs, L, g


def _build(accel_xy, name: str, L_value: float, g_value: float) -> ControlAffineSystem:
    states, inputs, L, g = _symbols()
    x, y, z, phi, th, psi, xd, yd, zd, phid, thd, psid = states
    w1, w2, w3, w4 = inputs
    ax, ay = accel_xy(phi, th, psi)
    az = sp.cos(th) * sp.cos(psi)
    zero = sp.Integer(0)
    f = [xd, yd, zd, phid, thd, psid, zero, zero, -g, zero, zero, zero]
    G = sp.zeros(12, 4)
    G[6, 0], G[7, 0], G[8, 0] = ax, ay, az
    G[9, 3] = 1  # phi_ddot = w4 (yaw)
    G[10, 1] = L  # theta_ddot = w2 L (pitch)
    G[11, 2] = L  # psi_ddot = w3 L (roll)
    return ControlAffineSystem(
        states=states,
        inputs=inputs,
        f=f,
        g=G,
        outputs=[x, y, z, phi],
        params={L: L_value, g: g_value},
        name=name,
        units=dict(UNITS),
    )


def full_model(L: float = 3.0, g: float = 9.81) -> ControlAffineSystem:
    """The quadrotor of eq. (13), with the full yaw dependence.

    Parameters
    ----------
    L : float
        Arm length (centre to rotor); the paper uses 3.
    g : float
        Gravity; 9.81.
    """

    def acc(phi, th, psi):
        c, s = sp.cos, sp.sin
        return (
            c(phi) * s(th) * c(psi) + s(phi) * s(psi),
            s(phi) * s(th) * c(psi) - c(phi) * s(psi),
        )

    return _build(acc, "quadrotor", L, g)


def simplified_model(L: float = 3.0, g: float = 9.81) -> ControlAffineSystem:
    """The paper's small-yaw model Σ̃0 (cos φ ≈ 1, sin φ ≈ 0 in the translational equations)."""

    def acc(phi, th, psi):
        return sp.sin(th) * sp.cos(psi), -sp.sin(psi)

    return _build(acc, "quadrotor (small yaw)", L, g)
