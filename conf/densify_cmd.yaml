# `narrowpass densify input=cases.jsonl output=dense.jsonl`
defaults:
  - densify: local   # lattice, windows and budgets (conf/densify/local.yaml)
  - verifier: default  # collision mode, substeps and dtype the plans are checked and verified with (its dtype is the densifier's too)
  - reward: default    # cost weights and alpha of the verdicts written
  - runtime: default       # JAX compilation cache (runtime.compile_cache=null: off)
  - _self_
input: ???             # JSONL: one {"scene": {...}, "waypoints": [[x, y, phi], ...]} per line
output: ???            # JSONL: per line the id, states, segment, fallback, method and the verdict
progress: auto         # tqdm progress bar: true, false, or auto (when stderr is a terminal)
