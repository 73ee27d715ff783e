"""The paper's two-level quadrotor scenario (Section IV-A, Fig. 4) in ten lines.

Design on the small-yaw model, run on the full model (13), from the perturbed
start x_e(t0), along the straight line z: (1, 2, 3) -> (5, 7, 8) over 20 s,
with λ = 3 and the paper's K_b.

Run:  python examples/quadrotor_in_ten_lines.py [figure.png]

The same scenario as data: ``hierflat run paper_quadrotor`` or
``hierflat.scenario.load_scenarios("paper_quadrotor")["two_level"].build().run()``.
"""

import sys

import numpy as np

import hierflat as hf
from hierflat.models import quadrotor as quad

lin = hf.feedback_linearize(quad.simplified_model(), prolong={"w1": 2})  # ξ = T(x), w = a(x) + b(x)u  (eq. 9)
sigma1 = hf.LinearSystem.brunovsky([4, 4, 4])  # the x, y, z chains; yaw keeps its own PD loop
Kb = 1e3 * np.array([-3.129, -1.678, -0.3294, -0.025])  # the paper's gains for λ = 3
sf = hf.simulation_function(
    sigma1, hf.abstract(sigma1), decay=3.0, K=np.kron(np.eye(3), Kb), R="min_gamma"
)  # Lemma 1, Thm 2, eq. (6)
plan = hf.straight_line([1, 2, 3], [5, 7, 8], 0.0, 20.0)  # z(t) in the abstraction ż = v (eq. 11)
controller = hf.TwoLevelController(lin, sf, plan)  # Fig. 1
result = hf.simulate(quad.full_model(), controller, quad.PAPER_XE0, (0.0, 20.0))
print(result.summary())
path = sys.argv[1] if len(sys.argv) > 1 else "quadrotor_two_level.png"
result.plot().savefig(path, dpi=110)
print(f"figure: {path}")
