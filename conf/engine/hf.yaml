# engine=hf: our own KV-cache sampler (rollouts) and transformers' generate (eval, notes).
# The vllm-only fields below are ignored.
defaults:
  - auto
  - _self_
name: hf                      # auto | hf | vllm
