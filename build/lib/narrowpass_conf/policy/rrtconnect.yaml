# policy=rrtconnect: OMPL RRT-Connect on SE(2) (geomjax/baselines/rrt.py); needs the ompl wheel
defaults:
  - /baselines@planner: rrtconnect
name: rrtconnect       # the policy's registry name
