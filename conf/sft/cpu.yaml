# Reduced-scale SFT for a 2-core CPU (SmolLM2-135M), fast on a CPU without bf16 too: LoRA on the
# top 8 of 30 decoder layers with the 22 frozen layers below cached once per sequence
# (sft.lora_layers, trainer/frozen_prefix.py: exact), and many small optimizer steps.
# Use with prompt=compact (about a quarter of the default prompt's tokens).
# Measured (60 demonstrations, held-out parse on 20 ID scenes, greedy, prompt=compact,
# AMD EPYC AVX2-only, fp32; README "Training: LoRA SFT"): what teaches the row count is the number
# of optimizer steps at a learning rate that does not overshoot:
#   all 30 layers, batch 2, 240 steps, lr 2e-3 (the previous preset): 96-100% parse, 6-8 s/step here
#   top 8, batch 2, 120 steps, lr 2e-3 / 5e-3 / 1e-2: 65% / 75% / 35%; top 12, lr 3e-3: 60%
#   top 8, batch 1, 240 steps, lr 3e-3 (this preset): 95%, ~1 s/step with 2 threads
defaults:
  - default
  - _self_
limit: 60                  # first 60 demonstrations
epochs: 4                  # passes over them: 240 optimizer steps of one sequence each
batch_size: 1              # one sequence per step: twice the steps of batch 2 for the same tokens
grad_accum: 1              # effective batch 1
lr: 3.0e-3                 # high for few steps (5e-3 at batch 2 did no better, 1e-2 overshot: 35% parse)
warmup_ratio: 0.05         # short warm-up
lora_dropout: 0.0          # no dropout at this scale
lora_layers: 8             # LoRA on the last 8 decoder layers; backward and the per-step forward stop there
frozen_cache: true         # the 22 frozen layers' states computed once per sequence (~45 s for 60 here)
base_dtype: auto           # bf16 where bf16 is fast (AMX: autocast no longer re-casts the weights), float32 on an AVX2-only CPU (bf16 there: 66x slower matmuls)
gradient_checkpointing: false  # compact sequences are ~300 tokens: memory is no issue, and recomputation costs ~30%
notes_max_prompts: 4       # re-answer 4 training prompts per refresh
checkpoint_keep: 1         # one checkpoint on disk
threads: 2                 # both cores; use 1 when another job shares the machine
