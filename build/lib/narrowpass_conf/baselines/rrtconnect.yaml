# OMPL RRT-Connect on SE(2) (geomjax/baselines/rrt.py); needs the ompl wheel
# (pip install ompl==2.0.1, the 'planners' extra), else the baseline is skipped.
name: rrtconnect         # planner id (geomjax.baselines.make_planner)
seed: 0                  # default seed for OMPL's process-global RNG (plan(scene, seed=...) overrides it)
time_budget_s: 20.0      # wall-clock budget for solve (s); simplification runs after it
range: 0.0               # RRT-Connect extension length (SE(2) distance); 0 = OMPL's default (0.2 x space extent)
simplify: max            # path simplification: max (until no change; deterministic), timed (rest of budget), none
step_fraction: 0.98      # motions are interpolated at this fraction of the C4 step limits
clearance: 0.0001        # planning margin (m) around obstacles and inside the workspace (float32 safety)
fallback: straight       # when not ok: straight = a straight line start -> goal; none = no states
