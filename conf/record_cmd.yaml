# `narrowpass record scenes=FILE.jsonl [out=DIR]`: record human demonstrations by keyboard.
defaults:
  - record: default    # step sizes and saving rules (narrowpass/settings.py: RecordConfig)
  - verifier: default  # checks behind the live C1/C2 status and the V verdict
  - reward: default    # reward shown with the V verdict
  - densify: local   # the densifier for plans given as waypoints (conf/densify/local.yaml)
  - runtime: default       # JAX compilation cache (runtime.compile_cache=null: off)
  - _self_
scenes: null           # required: JSONL (or .json) scene file to record demonstrations for
out: recordings        # directory for <scene id>.csv files and the demonstrations JSONL (never overwritten)
start: 0               # index (in the scenes shown) of the first scene
ids: null              # list of scene ids to record, in this order (default: every scene of the file)
backend: null          # matplotlib GUI backend, e.g. TkAgg or QtAgg (default: matplotlib's choice)
