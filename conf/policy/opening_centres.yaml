# policy=opening_centres (narrowpass/eval/policies.py, geomjax/baselines/openings.py): K waypoints
# across each opening's x-interval at the corridor's y-centre, one fixed heading. Reads the
# openings, ignores their sequence: a scene set it solves asks only to copy corridor centres.
name: opening_centres    # the policy's registry name
planner:
  heading: 0.0           # the one heading of every waypoint (rad)
