# prompt=compact_fit: the compact prompt plus what fits each opening (headings, the best one's
# passage y) and each gap (a lever of the learning recipe: README "The learning recipe").
# Train and evaluate with the same prompt.
defaults:
  - compact
  - _self_
template: compact_fit.jinja   # conf/prompt/compact_fit.jinja
