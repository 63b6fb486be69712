# `narrowpass sft data=data/demos/train.jsonl out=runs/sft`: LoRA SFT of the planner policy
# on demonstrations (sft.failure_notes=true: failure-driven SFT, the paper's Level 1).
# Several GPUs: `accelerate launch -m narrowpass sft data=... out=...` (data parallel).
defaults:
  - verifier: default      # the verifier of the failure notes (same as eval and GRPO)
  - reward: default        # reward weights recorded in the notes' statistics
  - densify: local         # the densifier every answer goes through before verification (as eval)
  - prompt: default        # the prompt template (train with the prompt you evaluate with)
  - model: smollm2         # the frozen base model (model=hf model.path=DIR for any HF folder)
  - generation: default    # decoding of the failure-note refresh (greedy by default)
  - engine: auto           # engine of the note refresh: auto (vllm on CUDA when installed, else hf) | hf | vllm
  - sft: default           # the training recipe (sft=cpu: reduced scale, sft=gpu: the paper's scale)
  - runtime: default       # JAX compilation cache (runtime.compile_cache=null: off)
  - _self_
data: ???                  # required: demos JSONL (narrowpass demos: train.jsonl, records {scene, waypoints})
out: runs/sft              # DIR: DIR/adapter (peft, safetensors), DIR/checkpoints, DIR/notes, DIR/log.csv, DIR/tb
resume: false              # true: continue from the newest checkpoint in DIR/checkpoints (same adapter as an uninterrupted run)
hydra:                     # used by -m only (a sweep: Hydra's sweeper and launcher run the command once per run)
  sweep:
    dir: ${out}/multirun   # Hydra's record of the sweep: multirun.yaml, and N/.hydra/overrides.yaml for run N
    subdir: ${hydra.job.num}
