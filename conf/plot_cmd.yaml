# `narrowpass plot scenes=FILE.jsonl out=FIG.png`            scenes only
# `narrowpass plot plans=FILE.jsonl out=FIG.pdf`              plans (eval / verify / record JSONL)
# `narrowpass plot plans=[sft.jsonl,grpo.jsonl] out=FIG.png`  policies side by side
defaults:
  - verifier: default  # checks for plans without a verdict (verifier=paper: the paper's)
  - reward: default    # cost weights and alpha for the reward shown in panel titles
  - densify: local   # the densifier for plans given as waypoints (conf/densify/local.yaml)
  - runtime: default       # JAX compilation cache (runtime.compile_cache=null: off)
  - _self_
scenes: null         # JSONL scene file: drawn alone, or (with plans=) looked up by a record's scene_id
plans: null          # JSONL plan file, or a list of them (one per policy); each line {"scene", "waypoints"|"states", "verdict"?, "label"?}
labels: null         # panel labels, one per plans= file (default: the file name when several)
compare: auto        # true: one row per scene id, one column per label; false: a plain grid; auto: true for several files or repeated scene ids
ids: null            # list of scene ids to draw, in this order (default: all, from the top)
out: scenes.png      # figure path; the suffix picks the format (.png or .pdf)
n: 6                 # how many panels (grid) or scene rows (compare), from the top
columns: 3           # grid columns (compare mode: one column per label instead)
every: 4             # draw the object's footprint at every this-many dense states
difficulty: false    # true: the difficulty figure (heading ranges that fit each opening, then each label's plan per scene)
dpi: 110             # resolution of PNG output (dots per inch)
