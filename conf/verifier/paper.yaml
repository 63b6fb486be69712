# The paper's literal verifier: vertex test, cost on dense states only.
collision: vertex     # vertex-in-rectangle test after the AABB broad phase
substeps: 8           # S: swept-check substeps (C3)
cost_substeps: false  # C_b and C_o on dense states only, as printed
batch_size: 256       # trajectories per kernel call
dtype: float32        # float32 or float64
