# `narrowpass eval policy=expert scenes=FILE.jsonl out=DIR` (add -m and policy=a,b,... to
# evaluate several policies into one DIR; DIR/table.md then has a row for each).
defaults:
  - verifier: default      # exact collision test, 8 substeps (verifier=paper: the paper's literal checks)
  - reward: default        # cost weights and alpha of R = 1 / (1 + alpha C)
  - densify: local       # the densifier every waypoint answer goes through
  - expert: default        # settings of the expert and astar_full policies
  - prompt: default        # the prompt template (llm policy)
  - model: smollm2         # the model of the llm policy (model=hf model.path=DIR for any HF folder)
  - generation: default    # greedy decoding by default
  - decoding: plain        # plain: one answer per scene (Table 1) | guided: verifier-guided search over per-opening blocks (lmpolicy/guided.py)
  - engine: auto           # generation engine of policy=llm: auto (vllm on CUDA when installed, else hf) | hf | vllm
  - eval: default          # batch size, retries, figures, ...
  - policy: expert         # llm | expert | straight | prm_subgoal | astar_full | rrtconnect
  - runtime: default       # JAX compilation cache (runtime.compile_cache=null: off)
  - _self_
scenes: null               # required: JSONL of scenes (or demos records {"scene": ...}); may mix ID and OOD
out: eval_out              # DIR: DIR/<policy>/scenes.jsonl, metrics.json, figures; DIR/table.md
hydra:                     # used by -m only (a sweep: Hydra's sweeper and launcher run the command once per run)
  sweep:
    dir: ${out}/multirun   # Hydra's record of the sweep: multirun.yaml, and N/.hydra/overrides.yaml for run N
    subdir: ${hydra.job.num}
