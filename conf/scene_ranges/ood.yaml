# Out-of-distribution scene ranges: the mechanisms of id.yaml (thin narrow slots, zig-zag
# offsets, short gaps, certified by the expert) with slot widths, wall thicknesses, gaps,
# offsets and start/goal poses drawn from intervals outside the ID ranges; object models
# and limits stay the same.
split: ood                       # written into every scene's "split" field
id_prefix: ood                   # scene ids are "<id_prefix>-<index:06d>"
objects: [I, T, L, bar]          # object models (conf/objects) drawn uniformly per scene
num_openings: [2, 3]             # openings per scene, inclusive integer range
workspace_width: [[12.0, 15.0]]  # workspace x extent (m)
workspace_height: [[7.0, 9.0]]   # workspace y extent (m)
wall_thickness: [[0.03, 0.05], [0.12, 0.16], [0.35, 0.42]]  # outside ID's [0.05, 0.12] u [0.3, 0.35]
thin_wall: 0.2                   # walls thinner than this (m) draw corridor_frac_thin, the others corridor_frac
corridor_reference: heading0     # corridor width = frac * the object's heading-0 cross-section (its y extent at heading 0)
corridor_frac_thin: [[0.75, 0.8], [0.97, 0.99]]  # outside ID's [0.8, 0.97]
corridor_frac: [[1.0, 1.05], [1.3, 1.45]]  # outside ID's [1.05, 1.3]
corridor_min_slack: 0.2          # a convex object (bar), which cannot thread, gets at least narrowest + this (m)
gap_frac: [[0.6, 0.7], [1.0, 1.2]]  # outside ID's [0.7, 1.0]
corridor_shift_frac: [[0.6, 0.9], [1.4, 1.6]]  # outside ID's [0.9, 1.4]
shift_alternate: true            # consecutive shifts alternate in sign (zig-zag), flipped where the workspace has no room
corridor_margin: 0.3             # corridor edges stay this far from the workspace's top and bottom (m)
lead_frac: [[1.2, 1.8]]          # free x room before the first wall and after the last / longest extent
start_y_frac: [[0.15, 0.3], [0.7, 0.85]]   # start y fraction outside ID's [0.3, 0.7]
start_phi: [[-0.9, -0.35], [0.35, 0.9]]    # start heading outside ID's [-0.35, 0.35]
goal_y_frac: [[0.15, 0.3], [0.7, 0.85]]    # goal y fraction outside ID's [0.3, 0.7]
goal_phi: [[-0.9, -0.35], [0.35, 0.9]]     # goal heading outside ID's [-0.35, 0.35]
max_step_lin: 0.25               # C4 translation limit per dense step (m)
max_step_ang: 0.2618             # C4 rotation limit per dense step (rad, 15 degrees)
waypoints_per_opening: 3         # K: waypoints the model writes per opening
max_attempts: 200                # draws per scene before the config is declared impossible
max_certify_attempts: 20         # layouts per scene the expert may reject before the config is declared impossible
decimals: 4                      # every number in the scene JSON is rounded to this many decimals
