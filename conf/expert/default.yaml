# Expert demonstrations (docs/design.md#demonstrations): one whole-scene A* on the
# densifier's lattice, then K waypoints per opening, kept only if they verify feasible.
max_expansions: 60000           # A* expansion budget for the whole scene (start to goal)
heuristic_weights: [1.5, 1.0]   # weighted A* runs tried in turn (the second only if the first fails)
entry_distances: [1.0, 0.7, 1.3, 0.45]  # entry/exit waypoint distance from the opening, in object radii; tried in turn
opening_tolerance: 0.05         # the path's centre must come this close to every opening rectangle (m)
decimals: 4                     # waypoints are rounded like the text the model writes, then verified as rounded
verify_collision: exact         # collision mode of the final feasibility check (docs/design.md: exact)
dtype: float32                  # precision of the final verification
chain: true                     # first choose K waypoints per opening among the path's states so that every segment is free as the local connector's straight interpolation (a layered graph + DP); then the extractions above
chain_candidates: 28            # candidate path states per opening in that layered graph
chain_exact: false              # false: chain segments are checked with the lattice's clearance (rounding the waypoints cannot flip a verdict); true: against the exact scene
