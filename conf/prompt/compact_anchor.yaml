# prompt=compact_anchor: compact_fit plus each opening's passage pose x,y,phi (the row that
# canonical demonstrations write at the wall's centre: `narrowpass augment canonical=true`,
# pipeline `canonical=true llm_prompt=compact_anchor`). Train and evaluate with the same prompt.
defaults:
  - compact
  - _self_
template: compact_anchor.jinja   # conf/prompt/compact_anchor.jinja
