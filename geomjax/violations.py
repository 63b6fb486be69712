"""The verifier's violation names, written once (docs/design.md#verdict).

In the order of the kernels' verdict codes (0 = feasible, then C1..C4), so
``VIOLATIONS[code]`` names a code. A module of its own, without JAX, so that the prompt,
the metrics and ``narrowpass plot`` name violations without importing the kernels
(:data:`geomjax.kernels.VIOLATIONS` is this tuple).
"""

from __future__ import annotations

VIOLATIONS: tuple[str | None, ...] = (
    None,
    "out_of_workspace",
    "collision",
    "swept_collision",
    "step_size",
)
VIOLATION_NAMES: tuple[str, ...] = tuple(v for v in VIOLATIONS if v is not None)
