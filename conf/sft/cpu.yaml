# Reduced-scale SFT for a 2-core CPU (SmolLM2-135M), fast on a CPU without bf16 too: LoRA on the
# top 8 of 30 decoder layers with the 22 frozen layers below cached once per sequence
# (sft.lora_layers, lmpolicy/frozen_prefix.py: exact), and many small optimizer steps.
# Use with prompt=compact (about a quarter of the default prompt's tokens).
# Measured (60 demonstrations, greedy held-out parse on the demo's 20 ID + 10 OOD scenes,
# prompt=compact, AMD EPYC AVX2-only, fp32; README "Training: LoRA SFT"): what the row count
# needs is enough sequence passes at a rate that does not overshoot, and less gradient noise:
#   all 30 layers, batch 2, 240 steps, lr 2e-3 (an older preset): 96-100% parse, 6-8 s/step here
#   top 8, batch 2, 120 steps, lr 2e-3 / 5e-3 / 1e-2: 65% / 75% / 35% (ID); top 12, lr 3e-3: 60%
#   top 8, batch 1, 240 steps, lr 3e-3 (the previous preset): seed 0 / 1 / 2: 97% / 77% / 97%,
#     and its failure-driven twin 57%; with sft.structure_weight=5, seed 1: 67%
#   top 8, batch 2, 240 steps, lr 3e-3 (this preset): seed 1: 100%; ~1.9 s/step here
defaults:
  - default
  - _self_
limit: 60                  # first 60 demonstrations
epochs: 8                  # passes over them: 240 optimizer steps of two sequences each
batch_size: 2              # two sequences per step: batch 1 for 240 steps (half the passes) parsed 77-97% by seed
grad_accum: 1              # effective batch 2
lr: 3.0e-3                 # high for few steps (5e-3 at 120 steps did no better, 1e-2 overshot: 35% parse)
warmup_ratio: 0.05         # short warm-up
lora_dropout: 0.0          # no dropout at this scale
lora_layers: 8             # LoRA on the last 8 decoder layers; backward and the per-step forward stop there
frozen_cache: true         # the 22 frozen layers' states computed once per sequence (~45 s for 60 here)
base_dtype: auto           # bf16 where bf16 is fast (AMX: autocast no longer re-casts the weights), float32 on an AVX2-only CPU (bf16 there: 66x slower matmuls)
gradient_checkpointing: false  # compact sequences are ~300 tokens: memory is no issue, and recomputation costs ~30%
notes_max_prompts: 4       # re-answer 4 training prompts per refresh
checkpoint_keep: 1         # one checkpoint on disk
threads: 2                 # both cores; use 1 when another job shares the machine
