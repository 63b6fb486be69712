# policy=prm_subgoal: the paper's sub-goal-decomposed PRM (geomjax/baselines/prm.py)
defaults:
  - /baselines@planner: prm_subgoal
name: prm_subgoal      # the policy's registry name
