# `narrowpass scenes split=id n=500 seed=0 out=data/scenes_id.jsonl`
defaults:
  - scene_ranges: id  # which range file of conf/scene_ranges/ (set by split=...)
  - objects: default  # object model sizes
  - densify: local    # the densifier certificates are verified under (conf/densify/local.yaml)
  - expert: default   # the expert that certifies each scene
  - verifier: default # substeps of the checks (certificates verify in exact mode)
  - reward: default   # cost weights (unused by the certificate, kept for one kernel config)
  - runtime: default       # JAX compilation cache (runtime.compile_cache=null: off)
  - _self_
split: id             # id or ood: selects conf/scene_ranges/<split>.yaml
n: 500                # number of scenes to write
seed: 0               # same seed, same scenes, byte for byte
certify: true         # keep a scene only if the expert solves it; record its "certificate"
out: data/scenes_${split}.jsonl  # output JSONL path
