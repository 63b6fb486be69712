# decoding=plain (the default): one answer per scene from `generation` (greedy unless told
# otherwise), Table 1's metric. decoding=guided searches block by block (lmpolicy/guided.py);
# its settings (n, beam, budget, ...) are inherited here and unused while name is plain.
defaults:
  - guided
  - _self_
name: plain   # plain | guided
