# engine=vllm: vLLM serves the policy (needs the [vllm] extra: README, "Installing vLLM").
defaults:
  - auto
  - _self_
name: vllm                    # auto | hf | vllm
