# `narrowpass grpo data=data/demos/train.jsonl adapter=runs/sft/adapter out=runs/grpo`:
# GRPO refinement of the SFT LoRA adapters with the verifier's reward (the paper's Level 2).
# Sweeps go through Hydra's sweeper and launcher, one folder per run and a summary table:
# `narrowpass grpo -m grpo.alpha=0.5,1 grpo.beta_kl=0.01,0.04 ...` (hydra/launcher=joblib,
# hydra/sweeper=optuna with the `sweeps` extra installed).
defaults:
  - verifier: default      # the verifier of the reward (same as eval and SFT)
  - reward: default        # reward weights; grpo.alpha (when set) replaces reward.alpha
  - densify: local         # the densifier every answer goes through before verification (as eval)
  - prompt: default        # the prompt template (the one the SFT adapter was trained with)
  - model: smollm2         # the frozen base model (model=hf model.path=DIR for any HF folder)
  - rollout: default       # the rollout workers (rollout.num_workers=0: in-process, no Ray)
  - engine: auto           # rollout engine: auto (vllm on CUDA when installed, else hf) | hf | vllm
  - ray: default           # the Ray instance (ray.address=auto|host:port joins a cluster)
  - grpo: default          # the recipe (grpo=cpu: 2 workers, a few minutes on 2 cores; grpo=gpu: the paper's scale); after rollout, so presets may set rollout.*
  - runtime: default       # JAX compilation cache (runtime.compile_cache=null: off)
  - _self_
data: ???                  # required: training scenes JSONL (scene lines, or demos records {scene, ...})
adapter: null              # the SFT adapter folder (narrowpass sft ... out=DIR -> DIR/adapter); required unless grpo.init=fresh
out: runs/grpo             # DIR: DIR/adapter (peft, safetensors), DIR/checkpoints, DIR/log.csv, DIR/tb, DIR/summary.json; -m: the sweep's root
resume: false              # true: continue from the newest checkpoint in DIR/checkpoints (same adapter as an uninterrupted run)
hydra:                     # used by -m only (a single run composes without Hydra's run machinery)
  sweep:
    dir: ${out}            # the sweep's root: summary.csv, summary.md, multirun.yaml
    subdir: ${hydra.job.num}  # one folder per run: DIR/0, DIR/1, ... (its overrides in DIR/N/.hydra/overrides.yaml)
  job:
    chdir: false           # runs keep the working directory (relative paths mean the same in every run)
  callbacks:
    grpo_summary:          # writes DIR/summary.csv and DIR/summary.md when the sweep ends
      _target_: narrowpass.multirun.SweepSummary
