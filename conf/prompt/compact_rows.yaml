# prompt=compact_rows: compact_anchor plus the x of each opening's K rows (entry, wall centre, exit:
# the anchors of canonical rows written with `narrowpass augment canonical=true canonical_x=exact`).
# Train and evaluate with the same prompt.
defaults:
  - compact
  - _self_
template: compact_rows.jinja   # conf/prompt/compact_rows.jinja
