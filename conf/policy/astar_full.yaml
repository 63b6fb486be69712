# policy=astar_full (narrowpass/eval/policies.py)
name: astar_full               # the policy's registry name
planner:
  heuristic_weight: 1.5   # weighted A* (1: optimal on the lattice); budget and lattice from expert / densify
