# GRPO on the SFT LoRA adapters (the paper's Level 2; trainer/grpo.py: GRPOConfig mirrors
# every field, tests hold the two equal). Names follow TRL's GRPOConfig where the meaning
# is the same; the paper's sweep axes are alpha, beta_kl and group_size.
# The logged loss carries no signal at num_iterations=1 while the gradient does (ratio 1:
# its value is the mean advantage, 0, or with sequence_sum the length-weighted one): see
# trainer/grpo_algos.py and trainer/grpo.py. Watch reward and kl instead.
# Presets: grpo=cpu (2 Ray workers, a few minutes on 2 cores), grpo=gpu (the paper's scale).
alpha: null                # paper: reward R = 1 / (1 + alpha * C) for the GRPO scorer; null: reward.alpha
beta_kl: 0.04              # paper beta_KL (TRL: beta): weight of the k3 KL to the reference; 0: no KL term
group_size: 8              # paper G (TRL: num_generations): completions sampled per prompt
prompts_per_step: 8        # prompts per GRPO step (batch = prompts_per_step x group_size completions)
steps: 200                 # GRPO steps (rollout + update); a step is num_iterations optimizer steps
lr: 1.0e-5                 # peak learning rate (AdamW) of the LoRA weights
weight_decay: 0.0          # AdamW weight decay
betas: [0.9, 0.999]        # AdamW betas
schedule: constant         # learning rate after warm-up: constant | cosine | linear (decay to 0)
warmup_steps: 0            # optimizer steps of linear warm-up (used when warmup_ratio is 0)
warmup_ratio: 0.0          # warm-up as a fraction of all optimizer steps (wins over warmup_steps when > 0)
temperature: 1.0           # sampling temperature; the learner divides logits by it too (ratio 1 at lag 0)
top_p: 1.0                 # nucleus sampling mass in (0, 1]; not reflected in log-probs (as TRL)
top_k: 0                   # keep the k most likely tokens when sampling; 0: off
max_new_tokens: auto       # TRL max_completion_length: auto (header + rows x tokens per row + 16) or an integer
epsilon: 0.2               # PPO / TRL epsilon: lower clip of the importance ratio (1 - epsilon)
epsilon_high: null         # TRL / DAPO clip-higher: upper clip 1 + epsilon_high (DAPO 0.28); null: epsilon
scale_rewards: group       # TRL: group (paper: A = (R - mean) / (std + eps)) | batch | none (Dr. GRPO)
adv_eps: 1.0e-4            # paper epsilon: stabiliser of the advantage's std division
loss_type: sequence_sum    # sequence_sum (paper: sum of log p over tokens) | grpo | token_mean (DAPO) | dr_grpo
num_iterations: 1          # TRL num_iterations (PPO epochs): updates per rollout batch (> 1: ratio and clipping act)
zero_std_groups: keep      # groups whose G rewards are equal: keep (advantage 0, KL still acts) | drop (DAPO filter)
mask_truncated_completions: false  # TRL / DAPO: completions cut at max_new_tokens leave the loss
max_version_lag: 0         # 0: refuse a group sampled with an older adapter version; N: accept lag <= N (ratio + clipping correct it)
reference: sft             # KL reference: sft (the frozen SFT adapter, the paper) | base (the bare base model)
init: sft                  # start from: sft (the adapter= folder, the paper) | fresh (new LoRA on the base; needs reference=base)
lora_r: 16                 # LoRA rank (init=fresh only; an SFT adapter keeps its own)
lora_alpha: 32             # LoRA alpha (init=fresh only)
target_modules: [q_proj, k_proj, v_proj, o_proj, gate_proj, up_proj, down_proj]  # LoRA targets (init=fresh only)
micro_batch: 4             # sequences per forward/backward (gradient accumulated over the whole step)
max_grad_norm: 1.0         # gradient clipping by global norm (0: off)
gradient_checkpointing: false  # recompute activations in backward (less memory, ~30% slower)
mixed_precision: auto      # auto (bf16 where bf16 is fast: a GPU with bf16, a CPU with AMX / AVX512_BF16; else no; lmpolicy/precision.py) | no | bf16 | fp16 (GPU only)
seed: 0                    # seed of the scene order (a permutation per epoch), rollout streams, fresh LoRA init
threads: 2                 # torch CPU threads of the learner (torch.set_num_threads); 0: leave torch's default
checkpoint_every: 50       # checkpoint every N steps (and at the end); 0: at the end only
checkpoint_keep: 2         # checkpoints kept (the newest)
log_every: 1               # steps per CSV / TensorBoard row
log_completions: 1         # groups per step whose answers (text, reward, verdict) go to completions.jsonl; 0: off
summary_steps: 10          # the run summary's final reward / success / kl: mean over the last N steps
progress: auto             # tqdm progress bar: true | false | auto (when stderr is a terminal)
