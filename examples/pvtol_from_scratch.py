"""A model of your own, end to end: the planar VTOL aircraft (ε = 0), from sympy to a guaranteed run.

The planar vertical take-off and landing aircraft of Hauser, Sastry & Meyer
(1992) with zero coupling ε (a planar quadrotor):

    ẍ = −u1 sin θ,    ÿ = u1 cos θ − g,    θ̈ = u2,

flat outputs (x, y).  Nothing here comes from hierflat.models: the model is
written below, hierflat finds the prolongation (thrust u1 twice), builds the
abstraction ż = v (Theorem 3), synthesizes a simulation function (Lemma 1),
plans a straight line and checks bound (7) along the closed-loop run.

Run:  python examples/pvtol_from_scratch.py [figure.png]
"""

import sys

import sympy as sp

import hierflat as hf

# 1. The model Σ0 (eq. 8): ẋ = f(x) + g(x) w, y = h(x)
x, y, th, xd, yd, thd = sp.symbols("x y theta x_dot y_dot theta_dot", real=True)
u1, u2 = sp.symbols("u1 u2", real=True)
grav = sp.Symbol("g", positive=True)
pvtol = hf.ControlAffineSystem(
    states=[x, y, th, xd, yd, thd],
    inputs=[u1, u2],
    f=[xd, yd, thd, 0, -grav, 0],
    g=[[0, 0], [0, 0], [0, 0], [-sp.sin(th), 0], [sp.cos(th), 0], [0, 1]],
    outputs=[x, y],
    params={grav: 9.81},
    name="planar VTOL",
)

# 2. Feedback linearization (eq. 9): not static; hierflat searches the dynamic extension
lin = hf.feedback_linearize(pvtol, prolong="auto")
print(
    f"prolongation {dict(lin.prolongation)}, relative degrees {lin.relative_degrees}, "
    f"singular where {lin.singular_condition}"
)
print("extended states:", lin.extended_system.state_names)

# 3. Abstraction Σ2 (ż = v, one integrator per flat output) and simulation function (Lemma 1, Thm 2)
sigma1 = lin.linear_system  # Brunovsky form of both chains
abstraction = hf.abstract(sigma1)
# R="zero_lag" removes the constant lag behind a straight line that the γ-minimising R of eq. (6) leaves
sf = hf.simulation_function(sigma1, abstraction, decay=1.0, R="zero_lag")
print(sf, "certificate passed:", sf.certificate().passed)

# 4. Plan in the abstraction: a straight line in (x, y) over 10 s
plan = hf.straight_line([0.0, 0.0], [4.0, 2.0], 0.0, 10.0, names=("x", "y"))

# 5. The two-level hierarchy (Fig. 1) on the model, from a start off the plan (hovering: u1 = g)
controller = hf.TwoLevelController(lin, sf, plan)
x0 = [0.3, -0.2, 0.0, 0.0, 0.0, 0.0, 9.81, 0.0]  # x, y, θ, ẋ, ẏ, θ̇, then u1, u1_dot
result = hf.simulate(pvtol, controller, x0, (0.0, 10.0))
print(result.summary())
print(f"bound (7) held: {result.bound_held} (max ||y - eta|| = {result.max_output_error:.4f} <= {result.bound:.4f})")

# 6. The figure: position, attitude and thrust, the plan dashed
path = sys.argv[1] if len(sys.argv) > 1 else "pvtol_two_level.png"
fig = result.plot(states=["x", "y", "theta", "u1"], labels={"theta": "θ [rad]", "u1": "thrust u1"})
fig.savefig(path, dpi=110)
print(f"figure: {path}")
