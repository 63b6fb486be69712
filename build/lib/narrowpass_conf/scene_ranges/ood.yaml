# Out-of-distribution scene ranges: gaps, corridor widths and start/goal poses are drawn
# from intervals outside the ID ranges of id.yaml; object models and limits stay the same.
split: ood                       # written into every scene's "split" field
id_prefix: ood                   # scene ids are "<id_prefix>-<index:06d>"
objects: [I, T, L, bar]          # same object models as ID
num_openings: [2, 3]             # openings per scene, inclusive integer range
workspace_width: [[12.0, 15.0]]  # workspace x extent (m), as ID
workspace_height: [[7.0, 9.0]]   # workspace y extent (m), as ID
wall_thickness: [[0.3, 0.6]]     # x thickness of each door wall (m), as ID
corridor_frac: [[0.18, 0.3], [0.7, 0.85]]  # tighter and looser corridors than ID's [0.3, 0.7]
gap_frac: [[0.55, 0.75], [1.3, 1.7]]       # shorter and longer gaps than ID's [0.75, 1.3]
corridor_shift_frac: [[0.0, 0.5]]  # |y shift| of consecutive corridor centres / corridor width
corridor_margin: 0.3             # corridor edges stay this far from the workspace's top and bottom (m)
lead_frac: [[1.2, 1.8]]          # free x room before the first wall and after the last / longest extent
start_y_frac: [[0.15, 0.3], [0.7, 0.85]]   # start y fraction outside ID's [0.3, 0.7]
start_phi: [[-0.9, -0.35], [0.35, 0.9]]    # start heading outside ID's [-0.35, 0.35]
goal_y_frac: [[0.15, 0.3], [0.7, 0.85]]    # goal y fraction outside ID's [0.3, 0.7]
goal_phi: [[-0.9, -0.35], [0.35, 0.9]]     # goal heading outside ID's [-0.35, 0.35]
max_step_lin: 0.25               # C4 translation limit per dense step (m)
max_step_ang: 0.2618             # C4 rotation limit per dense step (rad)
waypoints_per_opening: 3         # K: waypoints per opening
max_attempts: 200                # draws per scene before the config is declared impossible
decimals: 4                      # rounding of every number in the scene JSON
