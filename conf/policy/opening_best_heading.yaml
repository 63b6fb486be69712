# policy=opening_best_heading (narrowpass/eval/policies.py, geomjax/baselines/openings.py): per
# opening, independently, the heading that fits it best (centre of the widest heading run
# in which the object can pass that wall alone) and K waypoints on a passage of it at that
# heading: locally feasible, globally blind (the turns between openings are left to the densifier).
name: opening_best_heading  # the policy's registry name
planner: {}
