# Keyboard recorder (`narrowpass record`): step sizes and saving rules.
step_lin: 0.05          # arrow keys: translation per key press (m)
step_ang: 0.0872665     # A/D: rotation per key press (rad, 5 degrees)
fine: 0.2               # shift + key multiplies the step by this, for fine positioning
exact_count: true       # S saves only K x openings waypoints (the model's fixed output length)
verify_on_save: true    # S densifies + verifies first and stores states and verdict in the record
demos_file: demonstrations.jsonl  # file in out= that every save appends one demonstration record to
every: 2                # footprint of the densified trajectory at every this-many states (V)
decimals: 6             # numbers in the CSV and JSONL are rounded to this many decimals
