# Reduced-scale SFT that finishes in <= 10 minutes on a 2-core CPU (SmolLM2-135M, bf16 with AMX):
# fewer demonstrations, more passes, a higher learning rate, a small note refresh.
# Use with prompt=compact (about a quarter of the default prompt's tokens: ~4 s per step).
# Measured on 50 held-out ID scenes, greedy, prompt=compact: 24 demos x 8 epochs (96 steps,
# 432 s) parse 48% (exact_rows decoding: 96%); 48 x 3 parse 36%; 16 x 12 parse 36%;
# 24 x 8 with sft.structure_weight=5 parse 30% (so it stays 1).
# The learning target (90% parse without structured decoding) is not reached at this scale.
defaults:
  - default
  - _self_
limit: 24                  # first 24 demonstrations (~4 s per optimizer step of 2 compact sequences, bf16, 1 core)
epochs: 8                  # passes over them (96 optimizer steps; repetition is what teaches the row shape)
batch_size: 1              # one sequence per micro-batch (memory and padding)
grad_accum: 2              # effective batch 2
lr: 2.0e-3                 # high: few steps to learn the format (default prompt: 1e-3 x 4 epochs parsed 26%, 2e-3 x 5 epochs 42%)
warmup_ratio: 0.05         # short warm-up
lora_dropout: 0.0          # no dropout at this scale
gradient_checkpointing: true  # keeps peak memory near 2 GB at ~900 tokens
notes_max_prompts: 4       # re-answer 4 training prompts per refresh (generation is the slow part on CPU)
checkpoint_keep: 1         # one checkpoint on disk
threads: 1                 # measured on the shared 2-core box: 1 thread 11 s/step, 2 threads 76 s/step (oversubscribed)
