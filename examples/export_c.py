"""The paper's two-level quadrotor controller as embedded C, tested in the loop.

Exports the design of Fig. 4 (λ = 3, the printed gains and R = 119.868, the straight-line plan) as C99
(``quad.h``, ``quad.c``, a Makefile, a CMakeLists.txt and a README with every array), which hierflat builds
with the system C compiler and checks against the Python controller.  Then the full quadrotor model is
flown with the C controller ticking at 500 Hz and at 50 Hz (sample and hold), beside the continuous-time
closed loop: the report says whether the bound (7) held and how far each run moved.

Run:  python examples/export_c.py [output folder]      (then: make -C <folder>/quad)
"""

import sys
from pathlib import Path

from hierflat import export_c
from hierflat.scenario import load_scenarios

out = Path(sys.argv[1] if len(sys.argv) > 1 else "results/export_c")
b = load_scenarios("paper_quadrotor")["two_level"].build()
exp = export_c(b.controller, out / "quad", name="quad", x0=b.x0)
print(exp.summary())
fast = exp.software_in_the_loop(b.plant, b.x0, rate=500.0)
slow = exp.software_in_the_loop(b.plant, b.x0, rate=50.0)
for run in (fast, slow):
    print(run.summary())
fast.plot(out / "software_in_the_loop.png", others=[slow])
print(f"wrote {out / 'quad'}/ and {out / 'software_in_the_loop.png'}; build the C with: make -C {out / 'quad'}")
