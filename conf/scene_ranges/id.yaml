# In-distribution scene ranges (the training distribution), made to demand sequential
# reasoning: corridors narrower than the object's heading-0 cross-section in thin walls
# (pass tilted or threaded), walls of mixed thickness, consecutive corridors offset in y by
# more than their width (zig-zag) and gaps shorter than the object's longest extent (no
# free turn between openings), so the pose at one opening decides whether the next can
# be passed. Every scene is certified by the expert (narrowpass scenes / demos) before it
# is written. Every continuous range is a list of [lo, hi] intervals and a value is drawn
# uniformly from their union; OOD (ood.yaml) uses intervals outside these where it can.
# The previous, easy distribution is conf/scene_ranges/easy.yaml.
split: id                        # written into every scene's "split" field
id_prefix: id                    # scene ids are "<id_prefix>-<index:06d>"
objects: [I, T, L, bar]          # object models (conf/objects) drawn uniformly per scene
num_openings: [2, 3]             # openings per scene, inclusive integer range
workspace_width: [[12.0, 15.0]]  # workspace x extent (m)
workspace_height: [[7.0, 9.0]]   # workspace y extent (m)
wall_thickness: [[0.05, 0.12], [0.3, 0.35]]  # x thickness of each wall (m): thin (threadable, 58%) or thick
thin_wall: 0.2                   # walls thinner than this (m) draw corridor_frac_thin, the others corridor_frac
corridor_reference: heading0     # corridor width = frac * the object's heading-0 cross-section (its y extent at heading 0)
corridor_frac_thin: [[0.8, 0.97]]  # thin walls: narrower than heading 0 needs (pass tilted / threaded)
corridor_frac: [[1.05, 1.3]]     # thick walls: a little wider than heading 0 needs
corridor_min_slack: 0.2          # a convex object (bar), which cannot thread, gets at least narrowest + this (m)
gap_frac: [[0.7, 1.0]]           # free x gap between consecutive walls / object's longest extent (< 1: no free turn)
corridor_shift_frac: [[0.9, 1.4]]  # |y shift| of consecutive corridor centres / corridor width (mostly > 1: offset beyond the width)
shift_alternate: true            # consecutive shifts alternate in sign (zig-zag), flipped where the workspace has no room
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
max_certify_attempts: 20         # layouts per scene the expert may reject before the config is declared impossible
decimals: 4                      # every number in the scene JSON is rounded to this many decimals
