# Out-of-distribution scene ranges: the mechanisms of id.yaml (thin narrow slots, zig-zag
# offsets, short gaps, certified by the expert) with slot widths, wall thicknesses, gaps,
# offsets and start/goal poses drawn from intervals outside the ID ranges; object models
# and limits stay the same.
# Only what differs from id.yaml is written here; everything else is inherited.
defaults:
  - id                           # conf/scene_ranges/id.yaml, then the overrides below
  - _self_
split: ood                       # written into every scene's "split" field
id_prefix: ood                   # scene ids are "<id_prefix>-<index:06d>"
wall_thickness: [[0.03, 0.05], [0.12, 0.16], [0.35, 0.42]]  # outside ID's [0.05, 0.12] u [0.3, 0.35]
corridor_frac_thin: [[0.75, 0.8], [0.97, 0.99]]  # outside ID's [0.8, 0.97]
corridor_frac: [[1.0, 1.05], [1.3, 1.45]]  # outside ID's [1.05, 1.3]
gap_frac: [[0.6, 0.7], [1.0, 1.2]]  # outside ID's [0.7, 1.0]
corridor_shift_frac: [[0.6, 0.9], [1.4, 1.6]]  # outside ID's [0.9, 1.4]
start_y_frac: [[0.15, 0.3], [0.7, 0.85]]   # start y fraction outside ID's [0.3, 0.7]
start_phi: [[-0.9, -0.35], [0.35, 0.9]]    # start heading outside ID's [-0.35, 0.35]
goal_y_frac: [[0.15, 0.3], [0.7, 0.85]]    # goal y fraction outside ID's [0.3, 0.7]
goal_phi: [[-0.9, -0.35], [0.35, 0.9]]     # goal heading outside ID's [-0.35, 0.35]
