"""A GRPO run's history: ``history.jsonl`` kept consistent across resumes, and the run's summary
(the mean of the last steps: what a sweep's table compares)."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from trainer.grpo_config import GRPOConfig


def finite_or_none(value: Any) -> Any:
    """A non-finite float as None: JSON has no NaN, and a plot skips a missing point."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def read_history(path: Path, upto: int) -> list[dict]:
    """Rows of ``history.jsonl`` up to step ``upto`` (a resumed run rewrites the rest)."""
    rows = []
    if upto and path.is_file():
        rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        rows = [r for r in rows if r["step"] <= upto]
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    return rows


def truncate_jsonl(path: Path, upto: int) -> None:
    """Keep the records of steps <= ``upto`` (a resumed run writes the later ones again)."""
    if not path.is_file():
        return
    keep = [line for line in path.read_text().splitlines() if line.strip() and upto
            and json.loads(line)["step"] <= upto]
    path.write_text("".join(line + "\n" for line in keep))


def run_summary(history: Sequence[Mapping[str, Any]], gc: GRPOConfig, **extra: Any) -> dict:
    """Final reward / success / kl (mean over the last ``summary_steps`` steps), first reward."""
    last = list(history)[-gc.summary_steps:]

    def mean(key: str, rows: Sequence[Mapping[str, Any]]) -> float | None:
        vals = [r[key] for r in rows if r.get(key) is not None]
        return float(np.mean(vals)) if vals else None

    status = "finished" if extra.get("finished", True) else "stopped"
    return {"status": status, "reward": mean("reward", last), "success_rate": mean("success_rate", last),
            # without guided rollouts' found answers (the policy's own samples); older logs: None
            "success_rate_sampled": mean("success_rate/sampled", last),
            "parse_rate": mean("parse_rate", last), "kl": mean("kl", last),
            "reward_first": mean("reward", list(history)[:1]), "steps_logged": len(history),
            "summary_steps": len(last),
            "alpha": gc.alpha, "beta_kl": gc.beta_kl, "group_size": gc.group_size,
            **{k: (str(v) if isinstance(v, Path) else v) for k, v in extra.items()}}
