# LoRA SFT recipe (trainer/sft.py: SFTConfig mirrors every field; tests hold the two equal).
# Presets inherit from this file: sft=cpu (reduced scale, <= 10 min on 2 cores), sft=gpu.
lora_r: 16                 # LoRA rank
lora_alpha: 32             # LoRA alpha (scale = alpha / r)
lora_dropout: 0.05         # dropout on the LoRA input (0: off; deterministic by seed)
target_modules: [q_proj, k_proj, v_proj, o_proj, gate_proj, up_proj, down_proj]  # attention and MLP projections
lora_layers: null          # LoRA on the last N decoder layers only (null: every layer); backward stops at the first adapted layer
frozen_cache: true         # with lora_layers: cache the hidden states entering the first adapted layer once per sequence (exact: the layers below are frozen); one process only
save_frozen_cache: false   # write those states to out/frozen_cache.safetensors when the run ends (a branch of it, sft.branch_from, reuses them: ~40 s for 60 demonstrations on 2 cores)
init_adapter: null         # start from this LoRA adapter folder (same r / targets / layers), e.g. failure-driven SFT continuing a plain SFT run; with failure_notes its first notes come before training
branch_from: null          # another sft run folder: start from its checkpoint at the start of epoch branch_epoch (weights, Adam state, schedule, data order), e.g. failure-driven SFT sharing a plain run's first epochs; shapes and schedule must match
branch_epoch: null         # the epoch of branch_from to start at (its run needs sft.checkpoint_keep large enough to keep it)
lr: 2.0e-4                 # peak learning rate (AdamW)
weight_decay: 0.0          # AdamW weight decay on the LoRA weights
betas: [0.9, 0.999]        # AdamW betas
schedule: cosine           # learning-rate schedule after warm-up: cosine | linear | constant
warmup_steps: 0            # optimizer steps of linear warm-up (used when warmup_ratio is 0)
warmup_ratio: 0.03         # warm-up as a fraction of all optimizer steps (wins over warmup_steps when > 0)
batch_size: 1              # sequences per micro-batch per device
grad_accum: 4              # micro-batches per optimizer step (effective batch = batch_size x grad_accum x devices)
epochs: 3                  # passes over the training set
max_steps: null            # stop after this many optimizer steps (null: run all epochs; a checkpoint is written there)
max_length: 2048           # longest training sequence in tokens (prompt + note + completion)
on_truncate: error         # a sequence longer than max_length: error (fail loudly) | drop (skip it and count it)
limit: null                # use only the first N demonstrations (null: all)
max_grad_norm: 1.0         # gradient clipping by global norm (0: off)
gradient_checkpointing: false  # recompute activations in backward (less memory, ~30% slower)
base_dtype: auto           # storage dtype of the frozen base weights: auto (model.dtype, whose auto is bf16 where bf16 is fast, else float32) | float32 | bfloat16 | float16; LoRA weights stay float32
mixed_precision: auto      # auto (bf16 where bf16 is fast: a GPU with bf16, a CPU with AMX / AVX512_BF16; else no; lmpolicy/precision.py) | no | bf16 | fp16 (GPU only)
seed: 0                    # seed of LoRA init, data order (a permutation per epoch), dropout
threads: 2                 # torch CPU threads (torch.set_num_threads); 0: leave torch's default
structure_weight: 1.0      # loss weight of the token after each line break (another row or the end of turn: the row-count decision); 1: the plain loss
failure_notes: false       # true: failure-driven SFT (notes from the current model after each epoch); false: plain LoRA SFT
notes_max_prompts: null    # re-answer at most this many training prompts per refresh (a seeded subset; null: all)
notes_batch_size: 8        # sequences per generate call in the refresh
notes_autocast: auto       # refresh generation under the training autocast: auto (GPU yes, CPU no) | true | false. CPU, LoRA model, 2 threads, 4 answers: 22 s with autocast, 12 s without
notes_final: false         # also refresh after the last epoch (statistics of the final model; its notes train nothing)
notes_every: 1             # refresh the notes after every N-th epoch (1: each epoch, as the paper; 2 halves the refresh time of a many-epoch CPU run)
notes_dropout: 0.0         # each epoch, train each noted example without its note with this probability (0: the paper; the notes select the failed, mostly long answers, and evaluation shows no note)
checkpoint_every: 0        # also checkpoint every N optimizer steps (0: at the end of each epoch only)
checkpoint_keep: 2         # checkpoints kept (the newest)
log_every: 1               # optimizer steps per CSV / TensorBoard row
progress: auto             # tqdm progress bar: true | false | auto (when stderr is a terminal)
