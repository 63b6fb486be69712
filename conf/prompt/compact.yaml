# A compact prompt for CPU-scale training (prompt=compact): about a third of the default
# prompt's tokens (measured in bench/results/sft.json), same facts, same output format.
# Train and evaluate with the same prompt.
defaults:
  - default
  - _self_
template: compact.jinja   # conf/prompt/compact.jinja
decimals: 2               # numbers in the prompt at 2 decimals (cm): fewer digit tokens
answer_decimals: 2        # the model writes 2 decimals too (1 cm, far below the corridor slack)
system: "You plan paths. Answer CSV only."  # a short system message (null: SmolLM2 adds its own longer default)
