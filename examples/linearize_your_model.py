"""Feedback-linearize a model of your own: the kinematic unicycle.

Run:  python examples/linearize_your_model.py
"""

import sympy as sp

import hierflat as hf

x, y, th, v, om = sp.symbols("x y theta v omega")
unicycle = hf.ControlAffineSystem(
    states=[x, y, th],
    inputs=[v, om],
    f=[0, 0, 0],
    g=[[sp.cos(th), 0], [sp.sin(th), 0], [0, 1]],
    outputs=[x, y],  # candidate flat outputs
    name="unicycle",
)

try:
    hf.feedback_linearize(unicycle)  # static only: refused, with a suggestion
except hf.NotLinearizableError as err:
    print("static:", err)

lin = hf.feedback_linearize(unicycle, prolong="auto")
print(lin)
print("extended states:", lin.extended_system.state_names, "inputs:", lin.extended_system.input_names)
state = [0.0, 0.0, 0.3, 1.0]  # x, y, theta, v
print("xi = T(x) =", lin.T(state), "  names:", lin.xi_names)
a, b = lin.input_map(state)
print("a(x) =", a, "\nb(x) =\n", b)
print("verified:", lin.verify(symbolic=True))
