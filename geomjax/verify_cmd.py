"""``narrowpass verify input=cases.jsonl output=verdicts.jsonl``: verdicts of plans in a file."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from geomjax.compose import compose
from geomjax.errors import UsageError


def cmd_verify(overrides: Sequence[str]) -> None:
    """Verify trajectories: input=cases.jsonl output=verdicts.jsonl [verifier.*, reward.*]."""
    from geomjax.verifier import Verifier, kernel_config, verify_file

    cfg = compose("verify_cmd", overrides)
    try:
        kcfg = kernel_config(cfg.verifier, cfg.reward)
        verifier = Verifier(kcfg, dtype=str(cfg.verifier.dtype))
    except ValueError as err:
        raise UsageError(str(err)) from None
    batch = int(cfg.verifier.batch_size)
    if batch < 1:
        raise UsageError(f"verifier.batch_size={batch}: must be >= 1")
    count = verify_file(cfg.input, cfg.output, verifier, batch_size=batch,
                        progress=sys.stderr.isatty())
    print(f"wrote {count} verdicts to {cfg.output}")
