# `narrowpass pipeline out=DIR`: the learning recipe, one resumable command (README "The learning
# recipe"): certified data -> planners and heuristics -> base -> LoRA SFT -> failure-driven SFT ->
# GRPO (held-out success every grpo_eval_every steps) -> pass@k -> DIR/learning.json, DIR/table.md,
# DIR/learning.png. Run it again after a kill: finished steps are skipped (DIR/stages.json), training
# resumes from its newest checkpoint and evaluation scene by scene.
out: runs/learning          # folder for everything: data/, runs/, eval/, eval-val/, eval-curve/, passk/, learning.json
ship_to: null               # copy the best model row's adapter (chosen on the validation scenes) here in bf16 with a model card, e.g. models/narrowpass-smollm2-135m; kept when the one there does better on the same validation scenes
report_copy: null           # also copy learning.json here (the recipe's published run: bench/results/learning.json)
jobs: 2                     # worker processes for the expert (certifying the data)
n_train: 320                # expert demonstrations (ID, seed_train): SFT and GRPO train on them
n_val: 100                  # validation scenes (ID, seed_val): choose levers and the shipped adapter here, never on the held-out sets (100: one scene is 1 point; the old 40 are its first 40)
n_eval_id: 100              # held-out ID scenes (seed_eval_id): the table
n_eval_ood: 100             # held-out OOD scenes (seed_eval_ood): the table's OOD column
seed_train: 1000            # generator seed of the training scenes (demos' default: the demo's 60 are its first 60)
seed_val: 4000              # generator seed of the validation scenes (differs from every other set's)
seed_eval_id: 2000          # generator seed of the held-out ID scenes (demos' default)
seed_eval_ood: 3000         # generator seed of the held-out OOD scenes (demos' default)
llm_prompt: compact         # prompt of every model row (train and evaluate with the same one)
llm_engine: vllm            # generation engine of the model rows, GRPO's rollouts and pass@k: vllm | hf (vllm falls back to hf, with a message, where it is not installed)
model_overrides: []         # model settings of every model step (SFT, GRPO, rows, pass@k), e.g. [model=tiny] for a smoke run
threads: 2                  # torch threads of every evaluation and pass@k process (the steps run one at a time)
planners: [straight, opening_centres, opening_best_heading, prm_subgoal, certificate]  # planners and heuristics on every held-out and validation scene (certificate: the expert's stored plan, scored; `baselines` would clash with the group of that name)
base_row: true              # evaluate the untrained base model too
held_out: true              # false: a lever screen: every row, pass@k and guided row on the validation scenes only, no GRPO curve (the table needs true)
augment: []                 # mirror the training demonstrations for SFT (narrowpass augment; each mirror re-verified), e.g. [y,x,xy]: about 4x the scenes at no expert cost (GRPO keeps the train set)
canonical: false            # rewrite the training demonstrations into canonical rows where they verify (narrowpass augment canonical=true: anchored x, the prompt's passage pose; narrowpass/data/canonical.py); pair with llm_prompt=compact_anchor
canonical_x: nearest        # canonical rows' x: nearest (the dense state nearest each anchor) | exact (the anchors themselves, data/train-canon-exact; pair with llm_prompt=compact_rows, which prints them)
canonical_turns: joint      # turn rows on the passage: joint (all K or the middle row alone) | split (also each turn half alone; folder data/train-canon-exact-split)
curriculum_easy: 0          # curriculum: first SFT on this many demonstrations of easy scenes (conf/scene_ranges/easy.yaml, seed seed_train + 1), then SFT on the train set from that adapter (0: no curriculum)
curriculum_epochs: 2        # epochs of the easy SFT
sft_preset: cpu             # sft=<preset> of both SFT runs (conf/sft/)
sft_epochs: 4               # passes over n_train demonstrations (sft=cpu: batch 2)
sft_overrides: []           # more sft.* settings for both SFT runs, e.g. [sft.lr=2e-3]
failure_driven: true        # failure-driven SFT: the same run with the verifier's notes (false: skip it; GRPO then starts from plain SFT)
fd_branch_epoch: 2          # failure-driven SFT branches from the plain run at the start of this epoch (0: from scratch)
fd_note_prompts: 16         # training prompts re-answered at each note refresh
fd_notes_every: 1           # refresh the notes every N epochs
fd_notes_feasible: true     # a solved prompt gets the "feasible" note (the paper); false: notes only on failure
fd_notes_dropout: 0.5       # each epoch a note is left out with this probability (the note-free prompt is trained on too)
fd_notes_pair: false        # true: each noted example trains beside its note-free copy in the same micro-batch (sft.notes_pair; dropout then 0)
grpo_preset: cpu            # grpo=<preset> (conf/grpo/)
grpo_steps: 100             # GRPO steps from the last SFT adapter (0: no GRPO)
grpo_eval_every: 25         # held-out ID success of the GRPO checkpoints every N steps (the learning curve)
grpo_overrides: [grpo.lr=2.0e-5]  # more grpo.* / rollout.* settings (the preset's 1e-4 is for 3 steps)
curve_scenes: 50            # held-out ID scenes of each curve point (the first N; 50 keeps the curve's evaluations to ~5 min here)
pass_at_k_n: 16             # samples per scene for pass@k (0: skip)
pass_at_k_rows: [sft, grpo] # the model rows sampled for pass@k
pass_at_k_k: [1, 4, 16]     # the k of pass@k
pass_at_k_scenes: 25        # held-out ID scenes sampled for pass@k (the first N)
pass_at_k_temperature: 1.0  # sampling temperature of pass@k
guided_rows: []             # model rows also evaluated with verifier-guided decoding (decoding=guided), e.g. [sft, grpo]: rows "<row>+guided", beside plain decoding, never instead
guided_budget: 64           # sampled blocks per scene of a guided row (decoding.budget)
guided_scenes: 25           # held-out ID scenes of the guided rows (the first N: a search costs up to budget blocks a scene)
figures: 1                  # best / worst scenes drawn per evaluated row
hydra:                     # used by -m only (a sweep: Hydra's sweeper and launcher run the command once per run)
  sweep:
    dir: ${out}/multirun   # Hydra's record of the sweep: multirun.yaml, and N/.hydra/overrides.yaml for run N
    subdir: ${hydra.job.num}
