"""`narrowpass densify input=cases.jsonl output=dense.jsonl`: waypoints to dense states.

Input lines: ``{"scene": {...}, "waypoints": [[x, y, phi], ...]}``. Output lines, in the
same order: ``{"id", "states", "segment", "fallback", "method", "feasible", "violation",
"first_fail_state", "first_fail_waypoint", "cost", "reward"}`` (the verdict fields as
``narrowpass verify`` writes them). Lines are scored in batches through the shared
pipeline (geomjax.scoring) and each batch is flushed once written, so a bad line ends
the run with a one-line error naming file:line:field after everything before it is on disk.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path


def dense_record(scene, record, score) -> dict:
    """The output line of one densified plan."""
    dense = score.dense
    return {"id": scene.id, "states": dense.states.tolist(), "segment": dense.segment.tolist(),
            "fallback": dense.fallback.tolist(), "method": list(dense.method), **score.verdict}


def densify_file(input_path: str | Path, output_path: str | Path, scorer,
                 batch_size: int = 64, progress: bool = False) -> int:
    """Densify and verify every line of ``input_path``; returns the number of lines written."""
    from narrowpass.data.jsonl import stream_scored

    return stream_scored(input_path, output_path, scorer, dense_record, batch_size=batch_size,
                         progress=progress, desc="densify", kinds=("waypoints",))


def cmd_densify(overrides: Sequence[str]) -> None:
    """Densify waypoints: input=cases.jsonl output=dense.jsonl [densify.*, verifier.*]."""
    from geomjax.errors import UsageError
    from geomjax.scoring import PlanScorer, ScoringConfig
    from narrowpass.compose import compose_command

    cfg = compose_command("densify_cmd", overrides)
    try:
        scoring = ScoringConfig.from_cfg(cfg)
    except ValueError as err:
        raise UsageError(str(err)) from None
    progress = sys.stderr.isatty() if str(cfg.progress) == "auto" else bool(cfg.progress)
    count = densify_file(cfg.input, cfg.output, PlanScorer(scoring), progress=progress)
    print(f"wrote {count} dense trajectories to {cfg.output}")
