# The paper's literal verifier: vertex test, cost on dense states only. Everything else
# (substeps, batch size, dtype) comes from verifier=default (VerifierConfig), so the two cannot drift apart.
defaults:
  - default
  - _self_
collision: vertex     # vertex-in-rectangle test after the AABB broad phase
cost_substeps: false  # C_b and C_o on dense states only, as printed
