# Verifier semantics (docs/design.md#verifier-semantics).
collision: exact      # exact: polygon/rectangle intersection; vertex: the paper's vertex-in-rectangle test
substeps: 8           # S: swept-check substeps between consecutive dense states (C3)
cost_substeps: true   # also sum C_b and C_o over the C3 substeps (so R == 1 iff feasible)
batch_size: 256       # trajectories verified per kernel call by the CLI
dtype: float32        # float32 or float64 (float64 enables JAX x64)
