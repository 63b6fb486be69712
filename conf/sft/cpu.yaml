# Reduced-scale SFT that finishes in <= 10 minutes on a 2-core CPU (SmolLM2-135M, bf16 with AMX):
# fewer demonstrations, many passes, a high learning rate, a small note refresh.
# Use with prompt=compact (about a quarter of the default prompt's tokens).
# What moved the held-out parse rate (50 ID scenes, greedy, prompt=compact; bench/results/sft_learning.json)
# was optimizer steps: 96 steps (24 demos x 8 epochs) parsed 48%; 240 steps parsed 88% (120 x 4)
# and 96-100% (60 x 8, this preset, three runs). Speed buys the steps: 2 threads, no gradient
# checkpointing, both sequences in one micro-batch and a bf16-stored base take ~1.9 s per step
# on an idle 2-core box against ~4.4 s with 1 thread, checkpointing and gradient accumulation.
# Measured alone (`time narrowpass sft ... sft=cpu prompt=compact`): plain 8 min 4 s, 98% held-out parse;
# with sft.failure_notes=true 10 min 12 s (the refreshes add ~80 s), 86% (fp32 base: 90%).
defaults:
  - default
  - _self_
limit: 60                  # first 60 demonstrations
epochs: 8                  # passes over them (240 optimizer steps; repetition is what teaches the row count)
batch_size: 2              # two compact sequences per micro-batch (one matmul instead of two: ~20% faster)
grad_accum: 1              # effective batch 2
lr: 2.0e-3                 # high: few steps to learn the format (default prompt: 1e-3 x 4 epochs parsed 26%, 2e-3 x 5 epochs 42%)
warmup_ratio: 0.05         # short warm-up
lora_dropout: 0.0          # no dropout at this scale
base_dtype: bfloat16       # frozen base stored in bf16: autocast no longer re-casts 135M weights each step (1.89 vs 2.19 s/step) and note generation is faster
gradient_checkpointing: false  # compact sequences are ~330 tokens: memory is no issue, and recomputation costs ~30%
notes_max_prompts: 4       # re-answer 4 training prompts per refresh (~12 s each; 2 prompts measured 88% parse, no faster on a noisy box)
checkpoint_keep: 1         # one checkpoint on disk
threads: 2                 # both cores (idle box: 1.95 s/step vs 3.2 s with 1 thread); use 1 when another job shares the machine
