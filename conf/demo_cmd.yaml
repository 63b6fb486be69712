# `narrowpass demo`: the main job at reduced scale on the CPU (budget: 25 minutes with set-up on a
# 2-core CPU without fast bf16; measured stage by stage in README.md and demo_out/timings.json).
out: demo_out            # folder for every file the demo writes (table.md, timings.json, figures, runs/, eval/)
data_source: shipped     # shipped: the data sets in conf/demo_data/ (byte for byte what `narrowpass demos` writes with the default seeds, 60 / 20 / 10), every certificate re-verified here in seconds; build: `narrowpass demos` certifies them here (~10 min more on 2 cores: 4.3 min for the 30 evaluation scenes alone)
n_train: 60              # expert demonstrations (ID) for SFT (data_source=shipped: at most 60, eval sets at most 20 / 10): sft=cpu's 60 (30 x 8 epochs parsed 80% against 95% for 60 x 4)
n_eval_id: 20            # ID evaluation scenes (certified)
n_eval_ood: 10           # OOD evaluation scenes (certified)
jobs: 2                  # worker processes for the expert
policies: [straight, prm_subgoal, opening_centres, opening_best_heading]  # planners and heuristics on every evaluation scene (the expert is left out: each scene's certificate already is its plan, and re-planning costs ~5 s a scene)
llm_rows: true           # the model rows: base SmolLM2, plain SFT, failure-driven SFT, + GRPO (false: planners only)
llm_scenes: null         # model rows on the first N evaluation scenes (null: all of them)
llm_batch: 30            # scenes per generate call in the model rows' evaluation (30: all in one; 8 was 1.3x slower)
sft_epochs: 8            # plain SFT: sft=cpu (batch 2) for this many epochs over n_train demonstrations (0: no trained rows)
failure_driven: true     # failure-driven SFT: the same sft=cpu run with the verifier's notes (false: skip). Continuing the finished plain adapter with a fresh Adam (sft.init_adapter) lost parse: 95% -> 45% at lr 1e-3
fd_branch_epoch: 5       # failure-driven SFT branches from the plain run after this many epochs (sft.branch_from: same weights, Adam state, schedule, data order and frozen-layer states; the shared epochs are trained once); 0: from scratch (~6 min more here)
sft_note_prompts: 4      # training prompts the failure-driven run re-answers after each epoch (sft=cpu's 4)
sft_notes_every: 2       # refresh the notes every N epochs (each refresh ~35 s here: 4 greedy answers)
sft_notes_dropout: 0.5   # each epoch a note is left out with this probability (sft.notes_dropout): branched at epoch 4 without it, fd-sft parsed 85% of ID scenes against plain SFT's 100%
grpo_steps: 2            # GRPO steps (grpo=cpu: 2 Ray workers, G=4) on the last SFT adapter (0: skip)
llm_prompt: compact      # prompt of every model row: SFT, GRPO and their evaluation (compact: ~1/4 of the default's tokens)
figures: 1               # best / worst scenes drawn per policy
plot_scenes: 4           # scenes in scenes.png
compare_scenes: 2        # scenes in comparison.png (every policy's plan side by side)
hydra:                     # used by -m only (a sweep: Hydra's sweeper and launcher run the command once per run)
  sweep:
    dir: ${out}/multirun   # Hydra's record of the sweep: multirun.yaml, and N/.hydra/overrides.yaml for run N
    subdir: ${hydra.job.num}
