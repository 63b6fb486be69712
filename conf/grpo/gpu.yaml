# @package _global_
# The paper's scale on one GPU (Llama-3.1-8B-Instruct: model=hf model.path=DIR), bf16.
# The paper gives no GRPO hyperparameters beyond G, alpha and beta_KL being the knobs;
# these are common LoRA-GRPO values (TRL / DeepSeekMath), to be swept.
# Generation runs in the learner's process on the same GPU (rollout.num_workers=0):
# Ray actors ask for no GPU here, so they would sample on the CPU.
defaults:
  - default@grpo
  - _self_
grpo:
  group_size: 8            # G = 8 (TRL num_generations default)
  prompts_per_step: 16     # 128 completions per step
  steps: 500               # 500 steps x 16 prompts = 8000 prompts
  lr: 1.0e-5               # LoRA learning rate
  warmup_ratio: 0.02       # short warm-up
  beta_kl: 0.04            # DeepSeekMath / TRL's former default
  micro_batch: 8           # sequences per backward
  gradient_checkpointing: true  # 8B model: activations recomputed
  mixed_precision: auto    # bf16 autocast on a GPU with bf16 (fp16 on an older one)
  threads: 0               # torch's default CPU threads
  checkpoint_every: 25     # a checkpoint every 25 steps
rollout:
  num_workers: 0           # in-process generation on the GPU
  batch_size: 64           # 8 tasks x G = 8 per decode batch
