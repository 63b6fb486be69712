# Sub-goal-decomposed PRM (geomjax/baselines/prm.py): plans start -> region of opening 1
# -> ... -> goal one leg at a time, greedily (the paper's baseline).
name: prm_subgoal        # planner id (geomjax.baselines.make_planner)
seed: 0                  # default sampling seed (plan(scene, seed=...) overrides it)
time_budget_s: 20.0      # wall-clock planning budget per scene (s); past it: reason "timeout"
samples_per_round: 500   # free poses sampled per round in a leg's window (invalid ones dropped)
region_samples: 80       # sub-goal region poses sampled per round (leg targets)
max_rounds: 6            # sampling rounds per leg before the leg (and the plan) fails: "no path"
opening_fraction: 0.35   # share of each round's free samples drawn in the opening (grown by half the object)
k_neighbors: 12          # roadmap: connect each node to its k nearest neighbours ...
radius: 1.5              # ... within this SE(2) distance (m, heading counted via heading_weight)
heading_weight: 0.5      # metres per radian of heading in the SE(2) distance
window_margin: 1.0       # sampling window: leg start and target box grown by this many object diameters ...
window_back: 0.5         # ... but reaching at most this many diameters behind the leg's start region (legs do not go back)
region_depth: [0.05, 0.6]  # sub-goal region past an opening's exit face, in object diameters [near, far]
step_fraction: 0.98      # edges are interpolated at this fraction of the C4 step limits
clearance: 0.0001        # planning margin (m) around obstacles and inside the workspace (float32 safety)
fallback: straight       # when not ok: straight = the part found + a straight line to the goal; none = no states
row_states: 128          # kernel batch shape: states per row ...
rows_per_call: 64        # ... and rows per kernel call (the densifier's shape: compiled once for both)
