# Densifier `densify=local`, the default (docs/densifier.md): a local connector.
# Each segment of P = [start, w1..wn, goal] is the straight SE(2) interpolation at the step
# limits (shortest-way heading) when that is free; otherwise a small, bounded repair: A* on
# the lattice inside the segment's own bounding box (grown by window_margin only) with a
# small expansion budget; otherwise the straight interpolation (the failure shows in
# verification). The waypoints, not the densifier, must carry the strategy.
# `densify=search` is the previous default (1.5 m window, 5000 expansions).
defaults:
  - search                # every other field as densify=search (the defaults of DensifyConfig, geomjax/densify_config.py)
  - _self_
window_margin: 0.05       # repair window: the segment's own bounding box grown by this (m)
max_expansions: 25        # repair budget per segment (A* expansions), then straight fallback; measured on 16 hard
                          # ID scenes, heading-0 corridor centres pass 1/16 at 25, 5/16 at 50, 9/16 at 300
