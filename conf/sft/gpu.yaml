# The paper's scale on one GPU (Llama-3.1-8B-Instruct: model=hf model.path=DIR), bf16.
defaults:
  - default
  - _self_
lora_r: 16                 # LoRA rank
lora_alpha: 32             # LoRA alpha
lora_dropout: 0.05         # LoRA dropout
epochs: 3                  # passes over all demonstrations
batch_size: 4              # sequences per micro-batch
grad_accum: 4              # effective batch 16 per device
lr: 2.0e-4                 # peak learning rate
warmup_ratio: 0.03         # warm-up fraction
gradient_checkpointing: true  # 8B model: activations recomputed
mixed_precision: auto      # bf16 autocast on a GPU with bf16 (fp16 on an older one)
threads: 0                 # torch's default CPU threads
notes_max_prompts: null    # every training prompt re-answered each epoch
notes_batch_size: 32       # generation batch on the GPU
checkpoint_every: 500      # mid-epoch checkpoints
