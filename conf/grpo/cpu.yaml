# @package _global_
# Reduced-scale GRPO that finishes in a few minutes on a 2-core CPU (SmolLM2-135M, an
# sft=cpu adapter): 2 Ray workers sample, the learner updates (bf16 autocast with AMX).
# A global preset (it sets grpo.* and rollout.*): `grpo=cpu`; overrides of either win.
# At this scale the 135M model rarely writes a parseable answer at temperature 1, and a
# step whose rewards are all equal teaches nothing; a cooler temperature and the header
# as prefill give the groups a reward spread. Measured: see the report in trainer/grpo.py's
# history (out/history.jsonl, time/* columns).
defaults:
  - default@grpo
  - _self_
grpo:
  group_size: 4            # G = 4 completions per prompt
  prompts_per_step: 2      # one prompt per worker per step
  steps: 3                 # 3 steps x 8 completions
  lr: 1.0e-4               # high: a visible move in 3 steps (LoRA)
  temperature: 0.7         # cooler sampling: more answers parse (at 1.0 almost none does)
  micro_batch: 2           # 2 sequences of ~1100 tokens per backward
  gradient_checkpointing: false  # off: no recomputed forward (the learner peaks ~3.3 GB instead of ~2.5 GB)
  threads: 2               # the learner's torch threads: the rollout workers wait while it learns (max_version_lag 0)
                           # measured with threads 1 + checkpointing: 65 s of learning a step against 24 s (2.7x),
                           # step 76 against 35 s (bench/results/grpo_shipped.json speed; Zen 4, vLLM workers)
  checkpoint_every: 1      # a checkpoint after every step (resume=true continues there)
  summary_steps: 2         # final reward / success: mean of the last 2 steps
rollout:
  num_workers: 2           # two Ray actors, one per core
  threads: 1               # one torch thread each
  prefill: "x,y,phi\n"     # the answer's header as prefill (the SFT target starts with it)
