# `narrowpass verify input=cases.jsonl output=verdicts.jsonl`
defaults:
  - verifier: default  # verifier=paper selects the paper's literal checks
  - reward: default
  - densify: local      # the densifier for waypoint lines (densify=search: the A* densifier)
  - runtime: default       # JAX compilation cache (runtime.compile_cache=null: off)
  - _self_
input: ???             # JSONL: one {"scene": ..., "states": [[x, y, phi], ...]} per line
output: ???            # JSONL: one verdict per input line, same order
