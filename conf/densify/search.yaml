# Densifier `densify=search` (docs/densifier.md): A* on an SE(2) lattice per segment of
# P = [start, w1..wn, goal], checked with the verifier's kernels.
# Lattice
xy_resolution: 0.1        # lattice cell size in x and y (m); capped at the C4 step limit
headings: 32              # heading count (raised per scene if one heading step would exceed max_step_ang)
max_cells: 2              # primitive reach in cells per axis (moves also stay within step_fraction * max_step_lin)
max_heading_steps: 1      # heading steps a primitive may turn (also within step_fraction * max_step_ang)
step_fraction: 0.98       # primitives and exact connections use at most this fraction of the C4 limits
rotation_weight: 0.3      # path cost per radian turned (m/rad), on top of the distance travelled
step_penalty: 0.02        # path cost per dense step (m): prefers fewer, longer steps
clearance: 0.001          # lattice poses and edges keep this distance from walls (m): float32 can never flip a verdict
connector_clearance: 0.0  # distance kept by steps to / from the exact waypoints and straight segments (m)
batch_edges: 4000         # edges decided per kernel batch while searching (the node and the best open ones)
lookahead_nodes: 160      # open nodes scanned for that batch
row_states: 128           # states per kernel row (a fixed shape: one compile per batch size)
pad_verts: 12             # pad polygons to at least this many vertices (fewer compiled shapes)
pad_obstacles: 8          # pad obstacle lists to at least this many rectangles (fewer compiled shapes)
dtype: float32            # kernel precision, as the verifier's verifier.dtype
unreachable_penalty: 100.0  # heuristic added (m) for cells the 2-D free-space projection cannot reach
max_nodes: 6000000       # lattice size limit: larger workspaces get coarser cells (up to one C4 step), beyond that straight fallbacks
# Segment planning
window_margin: 1.5        # the search window is the segment's bounding box grown by this (m)
max_expansions: 5000      # A* expansion budget per segment; past it the segment falls back
heuristic_weight: 1.5     # weighted A* (1 = optimal on the lattice; larger = faster, less optimal)
straight_first: true      # use a segment's straight interpolation when it is free (no search)
straight_step_fraction: 0.95  # straight interpolation (and fallback) steps at this fraction of the C4 limits
cache_scenes: 8           # scenes whose lattice is kept (LRU): the G completions of a prompt share one
