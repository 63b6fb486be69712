# `narrowpass demo`: the main job at reduced scale on the CPU (a few minutes).
out: demo_out            # folder for every file the demo writes
n_train: 4               # expert demonstrations (ID)
n_eval_id: 2             # ID evaluation scenes
n_eval_ood: 2            # OOD evaluation scenes
jobs: 2                  # worker processes for the expert
policies: [expert, straight, prm_subgoal, opening_centres, opening_best_heading]  # evaluated side by side on every evaluation scene
llm_scenes: 2            # the base SmolLM2 (policy=llm) on the first N scenes (0: skip it)
sft_epochs: 2             # short plain and failure-driven SFT runs (sft=cpu, this many epochs; 0: skip them)
sft_note_prompts: 2       # training prompts the failure-driven run re-answers per epoch
grpo_steps: 2            # GRPO steps (grpo=cpu: 2 Ray workers, G=4) on the failure-driven SFT adapter (0: skip)
llm_prompt: compact      # prompt of every model row: SFT, GRPO and their evaluation (compact: ~1/4 of the default's tokens)
figures: 1               # best / worst scenes drawn per policy
plot_scenes: 4           # scenes in scenes.png
compare_scenes: 2        # scenes in comparison.png (every policy's plan side by side)
