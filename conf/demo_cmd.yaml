# `narrowpass demo`: the main job at reduced scale on the CPU.
defaults:
  - verifier: default
  - reward: default
  - objects: default
  - _self_
out: demo_out        # folder for every file the demo writes
n_id: 12             # ID scenes to generate
n_ood: 12            # OOD scenes to generate
seed: 0              # scene seed
plot_scenes: 6       # scenes drawn in the figure
