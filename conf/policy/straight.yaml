# policy=straight (narrowpass/eval/policies.py)
name: straight               # the policy's registry name
planner:
  through_densifier: false  # false: the dense straight line, verified as is; true: K x openings waypoints on it, densified
