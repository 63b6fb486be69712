# Violation cost C(tau) weights and reward R = 1 / (1 + alpha * C) (docs/design.md#violation-cost-and-reward).
w_b: 1.0     # weight of the boundary term C_b (C1)
w_o: 1.0     # weight of the obstacle term C_o (C2; exact mode adds edge and corner terms)
w_s: 1.0     # weight of the step-size term C_s (C4)
alpha: 1.0   # reward sensitivity: how fast R decays with the cost
