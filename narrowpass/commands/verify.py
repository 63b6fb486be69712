"""``narrowpass verify input=cases.jsonl output=verdicts.jsonl``: verdicts of plans in a file."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from geomjax.errors import UsageError
from narrowpass.compose import compose_command


def cmd_verify(overrides: Sequence[str]) -> None:
    """Verify trajectories: input=cases.jsonl output=verdicts.jsonl [verifier.*, reward.*]."""
    from geomjax.scoring import PlanScorer, ScoringConfig
    from narrowpass.data.jsonl import verify_file

    cfg = compose_command("verify_cmd", overrides)
    try:
        scoring = ScoringConfig.from_cfg(cfg)
    except ValueError as err:
        raise UsageError(str(err)) from None
    count = verify_file(cfg.input, cfg.output, PlanScorer(scoring),
                        batch_size=scoring.verifier.batch_size, progress=sys.stderr.isatty())
    print(f"wrote {count} verdicts to {cfg.output}")
