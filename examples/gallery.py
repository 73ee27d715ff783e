"""The gallery: every shipped system linearized from its textbook form and flown by both hierarchies.

For each system the shipped scenario file (``hierflat run <name>`` runs it too) gives the start state, the
plan and the design; this prints, per system, how ``prolong="auto"`` linearized it (the input
transformation and the prolongation it found), its singular set, and for each hierarchy the status,
whether the bound (7) held and the final output error.

Run:  python examples/gallery.py
"""

from hierflat.scenario import load_scenarios

GALLERY = ("bicycle", "car_trailer", "planar_arm", "maglev", "hovercraft", "pvtol", "unicycle", "flexible_joint")

for name in GALLERY:
    scenarios = load_scenarios(name)
    for label, scenario in scenarios.items():
        built = scenario.build()
        lin = built.linearization
        res = built.run()
        how = dict(lin.prolongation) or "static"
        where = lin.singular_condition
        sing = "singular nowhere" if where.startswith("nowhere") else f"singular where {where}"
        if lin.input_transform is not None:
            how = f"{how} after {lin.input_transform.describe()}"
        print(f"{name:12s} {label:20s} {res.status.value:8s} bound (7) {res.bound:8.4g} held {res.bound_held!s:5s} "
              f"final ‖y − η‖ {res.final_output_error:9.2e}   linearized: {how}; {sing}")  # fmt: skip
