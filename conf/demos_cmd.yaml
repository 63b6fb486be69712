# `narrowpass demos out=DIR`: expert training set plus ID and OOD evaluation sets.
defaults:
  - scene_ranges@scenes_id: id    # ID scene ranges, conf/scene_ranges/id.yaml (train and eval_id)
  - scene_ranges@scenes_ood: ood  # OOD scene ranges, conf/scene_ranges/ood.yaml (eval_ood)
  - objects: default         # object model sizes
  - densify: local         # densifier used by the expert and for its checks
  - expert: default          # whole-scene planner and waypoint extraction
  - verifier: default        # substeps and dtype of the checks (the expert verifies in exact mode)
  - reward: default          # cost weights of the recorded verdicts
  - runtime: default       # JAX compilation cache (runtime.compile_cache=null: off)
  - _self_
out: ???                # output folder: train.jsonl, eval_id.jsonl, eval_ood.jsonl, manifest.json
n_train: 2000           # expert demonstrations in train.jsonl (ID scenes are drawn until this many are solved)
n_eval_id: 500          # ID evaluation scenes
n_eval_ood: 1000        # OOD evaluation scenes
seed_train: 1000        # generator seed of the training scenes
seed_eval_id: 2000      # generator seed of the ID evaluation scenes (must differ from seed_train)
seed_eval_ood: 3000     # generator seed of the OOD evaluation scenes
max_draw_factor: 1.5    # train: give up after drawing n_train * this + 20 scenes
jobs: 2                 # worker processes (1: in this process); output is the same for any value
chunk: 4                # scenes per task sent to a worker
progress: auto          # tqdm progress bar: true, false, or auto (when stderr is a terminal)
hydra:                     # used by -m only (a sweep: Hydra's sweeper and launcher run the command once per run)
  sweep:
    dir: ${out}/multirun   # Hydra's record of the sweep: multirun.yaml, and N/.hydra/overrides.yaml for run N
    subdir: ${hydra.job.num}
