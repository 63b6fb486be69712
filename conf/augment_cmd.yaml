# `narrowpass augment data=DIR/train.jsonl out=DIR2`: mirror certified demonstrations (more scene
# variety at no expert cost); each mirror is densified and verified, and only feasible ones are kept
defaults:
  - densify: local     # the connector the mirrored plans must verify under (the demonstrations' own)
  - runtime: default   # JAX compilation cache (runtime.compile_cache=null: off)
  - _self_
data: ???              # a `narrowpass demos` train.jsonl
out: ???               # folder: train.jsonl (each demonstration, then its feasible mirrors) and manifest.json
transforms: [y, x, xy] # y: reflect across the horizontal midline; x: across the vertical one, run backwards; xy: both
canonical: false       # rewrite every demonstration written into canonical rows where they verify (narrowpass/data/canonical.py; transforms may then be [])
canonical_x: nearest   # canonical rows' x: nearest (the dense state nearest each anchor) | exact (the path's pose at the anchor x; pair with prompt=compact_rows, which prints them)
canonical_turns: joint  # turn rows on the passage: joint (all K rows or the middle one alone) | split (also the entry half or the exit half alone: fewer expert turn rows to guess)
limit: null            # the first N demonstrations only (null: all)
progress: auto         # tqdm progress bar: true, false, or auto (when stderr is a terminal)
