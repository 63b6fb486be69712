# The previous default ID distribution (before the hard ranges of id.yaml), kept for smoke
# tests: corridors at least as wide as the narrowest extent, so heading 0 passes every
# opening. Every continuous range is a list of [lo, hi] intervals drawn uniformly.
split: id                        # written into every scene's "split" field
id_prefix: id                    # scene ids are "<id_prefix>-<index:06d>"
objects: [I, T, L, bar]          # object models (conf/objects) drawn uniformly per scene
num_openings: [2, 3]             # openings per scene, inclusive integer range
workspace_width: [[12.0, 15.0]]  # workspace x extent (m)
workspace_height: [[7.0, 9.0]]   # workspace y extent (m)
wall_thickness: [[0.3, 0.6]]     # x thickness of each door wall (m)
corridor_frac: [[0.3, 0.7]]      # corridor width = narrow + frac * (longest - narrow), object extents
gap_frac: [[0.75, 1.3]]          # free x gap between consecutive walls / object's longest extent (< 1: no free turn)
corridor_shift_frac: [[0.0, 0.5]]  # |y shift| of consecutive corridor centres / corridor width
corridor_margin: 0.3             # corridor edges stay this far from the workspace's top and bottom (m)
lead_frac: [[1.2, 1.8]]          # free x room before the first wall and after the last / longest extent
start_y_frac: [[0.3, 0.7]]       # start y as a fraction of the workspace height
start_phi: [[-0.35, 0.35]]       # start heading (rad)
goal_y_frac: [[0.3, 0.7]]        # goal y as a fraction of the workspace height
goal_phi: [[-0.35, 0.35]]        # goal heading (rad)
max_step_lin: 0.25               # C4 translation limit per dense step (m)
max_step_ang: 0.2618             # C4 rotation limit per dense step (rad, 15 degrees)
waypoints_per_opening: 3         # K: waypoints the model writes per opening
max_attempts: 200                # draws per scene before the config is declared impossible
max_certify_attempts: 20         # layouts per scene the expert may reject (narrowpass scenes certify=true)
decimals: 4                      # every number in the scene JSON is rounded to this many decimals
